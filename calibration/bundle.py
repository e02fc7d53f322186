"""The calibration bundle: one versioned JSON file with every calibration, its hash and dates.

File layout (UTF-8 JSON, keys sorted, 2-space indent, trailing newline, so the same bundle is
always the same bytes)::

    {"format": "surgebench-calibration", "version": 1, "created_utc": "2025-05-01T09:30:00Z",
     "notes": "", "sha256": "<hex>",
     "sections": {"intrinsics": {"calibrated_utc": "...", "data": {...}}, "extrinsics": ...,
                  "ft_payload": ..., "projection": ...}}

``sha256`` is the SHA-256 of the compact canonical JSON (sorted keys, no spaces) of everything
else, so an edited or corrupted file is caught on load. Each recorded session carries the file
as an MCAP attachment (:func:`attachment`); :func:`check_bundle` is the pre-run check.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import hashlib
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from calibration.errors import BundleIntegrityError, MissingBundleError, StaleBundleError
from calibration.ft_payload import PayloadResult
from calibration.handeye import HandEyeResult
from calibration.intrinsics import IntrinsicsResult
from calibration.projection import (
    ImageForce,
    ProjectionConfig,
    contact_from_point,
    force_to_camera,
    image_force,
)

__all__ = [
    "BUNDLE_FORMAT",
    "BUNDLE_VERSION",
    "MEDIA_TYPE",
    "SECTIONS",
    "BundleAttachment",
    "BundleCheck",
    "CalibrationBundle",
    "attachment",
    "check_bundle",
    "load_or_new",
    "project_forces",
    "utc_now",
]

BUNDLE_FORMAT = "surgebench-calibration"
BUNDLE_VERSION = 1
MEDIA_TYPE = "application/json"
SECTIONS: dict[str, type] = {
    "intrinsics": IntrinsicsResult,
    "extrinsics": HandEyeResult,
    "ft_payload": PayloadResult,
    "projection": ProjectionConfig,
}
_HOW = {
    "intrinsics": "rig calibrate intrinsics --images DIR --out BUNDLE",
    "extrinsics": "rig calibrate extrinsics --views DIR --out BUNDLE",
    "ft_payload": "rig calibrate ft --readings FILE --out BUNDLE",
    "projection": "rig calibrate projection --sensor-axes +x,+y,+z --out BUNDLE",
}


def utc_now() -> str:
    """Now as ISO 8601 UTC with second resolution, e.g. ``2025-05-01T09:30:00Z``."""
    return dt.datetime.now(dt.UTC).replace(microsecond=0).isoformat().replace("+00:00", "Z")


def _parse_utc(text: str, where: str) -> dt.datetime:
    try:
        value = dt.datetime.fromisoformat(text)
    except (TypeError, ValueError):
        raise BundleIntegrityError(f"{where}: {text!r} is not an ISO 8601 UTC time") from None
    if value.tzinfo is None:
        raise BundleIntegrityError(f"{where}: {text!r} has no time zone (write it with a trailing Z)")
    return value


@dataclass(frozen=True, kw_only=True, eq=False)
class CalibrationBundle:
    """All calibrations of one rig; any section may be absent.

    :param created_utc: when this version of the bundle was written (ISO 8601 UTC).
    :param calibrated_utc: section name → when that section was calibrated.
    """

    created_utc: str
    intrinsics: IntrinsicsResult | None = None
    extrinsics: HandEyeResult | None = None
    ft_payload: PayloadResult | None = None
    projection: ProjectionConfig | None = None
    calibrated_utc: Mapping[str, str] = field(default_factory=dict)
    notes: str = ""

    def __post_init__(self) -> None:
        _parse_utc(self.created_utc, "bundle.created_utc")
        for name, when in self.calibrated_utc.items():
            if name not in SECTIONS:
                raise ValueError(f"calibrated_utc: unknown section {name!r}, allowed {sorted(SECTIONS)}")
            _parse_utc(when, f"bundle.sections.{name}.calibrated_utc")
        for name in SECTIONS:
            if (getattr(self, name) is None) != (name not in self.calibrated_utc):
                raise ValueError(
                    f"section {name!r}: give a calibrated_utc exactly when the section is present"
                )

    @classmethod
    def new(cls, *, now: str | None = None) -> CalibrationBundle:
        """An empty bundle."""
        return cls(created_utc=now or utc_now())

    def with_section(self, name: str, value: object, *, now: str | None = None) -> CalibrationBundle:
        """A copy with section ``name`` replaced by ``value``, dated now."""
        if name not in SECTIONS or not isinstance(value, SECTIONS[name]):
            raise ValueError(
                f"with_section: {name!r} must be one of {sorted(SECTIONS)} with a matching result"
            )
        stamp = now or utc_now()
        dates = dict(self.calibrated_utc)
        dates[name] = stamp
        return dataclasses.replace(self, created_utc=stamp, calibrated_utc=dates, **{name: value})

    @property
    def present(self) -> tuple[str, ...]:
        """Names of the sections this bundle holds."""
        return tuple(name for name in SECTIONS if getattr(self, name) is not None)

    # -- bytes
    def _document(self) -> dict[str, Any]:
        sections = {
            name: {"calibrated_utc": self.calibrated_utc[name], "data": getattr(self, name).to_dict()}
            for name in self.present
        }
        return {
            "format": BUNDLE_FORMAT,
            "version": BUNDLE_VERSION,
            "created_utc": self.created_utc,
            "notes": self.notes,
            "sections": sections,
        }

    @property
    def sha256(self) -> str:
        """SHA-256 (hex) of the canonical content, as stored in the file."""
        return _content_hash(self._document())

    def to_bytes(self) -> bytes:
        """The file's bytes: deterministic, so equal bundles give identical bytes."""
        doc = self._document()
        doc["sha256"] = _content_hash(doc)
        return (json.dumps(doc, indent=2, sort_keys=True, allow_nan=False, ensure_ascii=True) + "\n").encode()

    @classmethod
    def from_bytes(cls, data: bytes, *, source: str = "bundle") -> CalibrationBundle:
        """Parse and verify (format, version, hash) a bundle file's bytes."""
        try:
            doc = json.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise BundleIntegrityError(f"{source}: not a JSON calibration bundle ({exc})") from None
        if not isinstance(doc, dict) or doc.get("format") != BUNDLE_FORMAT:
            raise BundleIntegrityError(f"{source}: not a {BUNDLE_FORMAT} file (missing or wrong 'format')")
        if doc.get("version") != BUNDLE_VERSION:
            raise BundleIntegrityError(
                f"{source}: bundle version {doc.get('version')!r}, this code reads version {BUNDLE_VERSION}; "
                "recalibrate or use the matching release"
            )
        stored = doc.pop("sha256", None)
        actual = _content_hash(doc)
        if stored != actual:
            raise BundleIntegrityError(
                f"{source}: content hash {actual[:12]}… does not match the stored {str(stored)[:12]}…: the file "
                "was edited or corrupted; recalibrate or restore it from a session's MCAP attachment"
            )
        values: dict[str, Any] = {}
        dates: dict[str, str] = {}
        sections = doc.get("sections")
        if not isinstance(sections, dict):
            raise BundleIntegrityError(f"{source}: no 'sections' object")
        for name, section in sections.items():
            if name not in SECTIONS:
                raise BundleIntegrityError(f"{source}: unknown section {name!r}")
            try:
                values[name] = SECTIONS[name].from_dict(section["data"])
            except (KeyError, TypeError, ValueError) as exc:
                raise BundleIntegrityError(f"{source}: section {name!r} is malformed ({exc})") from None
            dates[name] = section["calibrated_utc"]
        try:
            return cls(created_utc=doc["created_utc"], calibrated_utc=dates, notes=doc["notes"], **values)
        except (KeyError, ValueError) as exc:
            raise BundleIntegrityError(f"{source}: {exc}") from None

    def save(self, path: str | Path) -> Path:
        """Write atomically (temporary file, fsync, rename)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        with open(tmp, "wb") as fh:
            fh.write(self.to_bytes())
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> CalibrationBundle:
        """Read and verify a bundle file."""
        path = Path(path)
        if not path.is_file():
            raise MissingBundleError(
                f"no calibration bundle at {path}: create one with `{_HOW['intrinsics']}` (then extrinsics, ft)"
            )
        return cls.from_bytes(path.read_bytes(), source=str(path))

    def age_days(self, name: str, *, now: dt.datetime | None = None) -> float:
        """Days since section ``name`` was calibrated."""
        when = _parse_utc(self.calibrated_utc[name], f"sections.{name}.calibrated_utc")
        return ((now or dt.datetime.now(dt.UTC)) - when).total_seconds() / 86400.0


def load_or_new(path: str | Path) -> CalibrationBundle:
    """The bundle at ``path``, or a new empty one when there is no file yet (for ``--out``)."""
    path = Path(path)
    return CalibrationBundle.load(path) if path.exists() else CalibrationBundle.new()


class BundleAttachment(NamedTuple):
    """What ``rec.add_attachment(name, data, media_type)`` takes."""

    name: str
    data: bytes
    media_type: str


def attachment(bundle: CalibrationBundle) -> BundleAttachment:
    """The bundle as an MCAP attachment: exactly the file's bytes."""
    return BundleAttachment(
        name=f"calibration/bundle-{bundle.sha256[:12]}.json", data=bundle.to_bytes(), media_type=MEDIA_TYPE
    )


@dataclass(frozen=True, kw_only=True, eq=False)
class BundleCheck:
    """Outcome of :func:`check_bundle`; ``problems`` is empty when the bundle is fine."""

    path: Path
    bundle: CalibrationBundle | None
    problems: tuple[str, ...]
    overridden: bool

    @property
    def ok(self) -> bool:
        """True when there is nothing to complain about."""
        return not self.problems

    def metadata(self) -> dict[str, str]:
        """Key/values for the session's MCAP metadata record."""
        out = {"calibration_path": str(self.path), "calibration_overridden": str(self.overridden).lower()}
        if self.bundle is not None:
            out["calibration_sha256"] = self.bundle.sha256
            out["calibration_created_utc"] = self.bundle.created_utc
            for name in self.bundle.present:
                out[f"calibration_{name}_utc"] = self.bundle.calibrated_utc[name]
        if self.problems:
            out["calibration_problems"] = "; ".join(self.problems)
        return out


def check_bundle(
    path: str | Path,
    *,
    max_age_days: float = 7.0,
    require: Sequence[str] = ("intrinsics", "extrinsics"),
    override: bool = False,
    now: dt.datetime | None = None,
) -> BundleCheck:
    """Pre-run check: refuse a missing bundle, missing sections or stale ones unless ``override``.

    A corrupt or edited bundle is refused even with ``override``: recording it would attach a
    calibration nobody can trust. With ``override`` the problems are returned instead of raised,
    for the session to log.
    """
    path = Path(path)
    unknown = [name for name in require if name not in SECTIONS]
    if unknown:
        raise ValueError(f"check_bundle: require has unknown sections {unknown}, allowed {sorted(SECTIONS)}")
    if not max_age_days > 0:
        raise ValueError(f"check_bundle: max_age_days must be > 0, got {max_age_days!r}")
    try:
        bundle = CalibrationBundle.load(path)
    except MissingBundleError as exc:
        if not override:
            raise
        return BundleCheck(path=path, bundle=None, problems=(str(exc),), overridden=True)
    missing = [name for name in require if getattr(bundle, name) is None]
    stale = [
        (name, bundle.age_days(name, now=now))
        for name in require
        if name not in missing and bundle.age_days(name, now=now) > max_age_days
    ]
    problems = [f"{path}: no {name} section; run `{_HOW[name]}`" for name in missing]
    problems += [
        f"{path}: {name} calibrated {_age(age)} ago (limit {max_age_days:g} days); recalibrate with `{_HOW[name]}`"
        for name, age in stale
    ]
    if problems and not override:
        cls = MissingBundleError if missing else StaleBundleError
        raise cls("; ".join(problems))
    return BundleCheck(path=path, bundle=bundle, problems=tuple(problems), overridden=bool(problems))


def project_forces(
    bundle: CalibrationBundle,
    force_sensor_n: np.ndarray,
    *,
    R_base_tool: np.ndarray,
    contact_base_m: np.ndarray | None = None,
    contact_px: tuple[float, float] | None = None,
    depth_m: float | None = None,
) -> ImageForce:
    """Sensor forces → image space (u right, v up) with the bundle's calibrations (estimator spec §6).

    Give the contact either as a base-frame point (e.g. the tool tip; pixel and depth follow from
    the extrinsics) or as ``contact_px`` plus ``depth_m``.

    :param force_sensor_n: gravity-compensated forces in the sensor frame, (N, 3) or (3,), N.
    :param R_base_tool: tool orientation, (3, 3) or per sample (N, 3, 3).
    """
    missing = [name for name in ("intrinsics", "extrinsics", "projection") if getattr(bundle, name) is None]
    if missing:
        raise MissingBundleError(
            f"force projection needs the {', '.join(missing)} section(s): run "
            + "; ".join(f"`{_HOW[name]}`" for name in missing)
        )
    k, dist = bundle.intrinsics.camera_matrix, bundle.intrinsics.dist_coeffs
    t_base_cam = bundle.extrinsics.T_base_cam
    if contact_base_m is not None:
        contact_px, depth_m = contact_from_point(
            contact_base_m, T_base_cam=t_base_cam, camera_matrix=k, dist_coeffs=dist
        )
    if contact_px is None or depth_m is None:
        raise ValueError("project_forces: give contact_base_m, or contact_px and depth_m")
    f_cam = force_to_camera(
        force_sensor_n, T_base_cam=t_base_cam, R_base_tool=R_base_tool, config=bundle.projection
    )
    return image_force(
        f_cam,
        contact_px=contact_px,
        depth_m=depth_m,
        camera_matrix=k,
        dist_coeffs=dist,
        model=bundle.projection.model,
    )


def _age(days: float) -> str:
    return f"{days:.1f} days" if days >= 1 else f"{days * 24:.1f} hours"


def _content_hash(doc: Mapping[str, Any]) -> str:
    canonical = json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=False, ensure_ascii=True)
    return hashlib.sha256(canonical.encode()).hexdigest()
