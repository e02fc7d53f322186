"""Recording one session of a dataset: the task a worker runs (in this process or on a Dask worker).

The session is recorded under a temporary name (a ``.tmp-…`` folder next to its final place, or a
local temporary folder when the dataset is an fsspec URL) and renamed into place once the
recorder has closed it; its manifest entry, with the file's hashes (:mod:`rig.dataset.digest`),
is the task's value. The simulated clock starts at the dataset's fixed epoch, so a session is a
function of its spec and seed alone, whichever worker records it.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import uuid
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from rig.dataset.digest import content_sha256, file_sha256
from rig.dataset.plan import SessionSpec, load_spec_protocol
from rig.execution.storage import TMP_PREFIX, Storage

__all__ = ["SessionJob", "record_session"]

os.environ.setdefault("MUJOCO_GL", "egl")


@dataclass(frozen=True, kw_only=True)
class SessionJob:
    """Everything a worker needs to record one session (picklable; paths as text).

    :param out: the dataset root (path or fsspec URL); ``folder``: the session's folder under it
        ("" for a flat dataset); ``calibration``: the environment's bundle, relative to ``out``.
    :param phantom: PhantomConfig overrides of the environment (image size included).
    :param epoch_utc_ns: UTC time of simulated time 0 (the dataset's fixed epoch), ns since 1970.
    :param spec_sha256: hash of the request (:func:`rig.dataset.digest.spec_sha256`), kept in the entry.
    :param realism: the simulated camera's realism preset. :param depth: record its depth too.
    """

    spec: SessionSpec
    out: str
    folder: str
    calibration: str
    phantom: dict[str, Any]
    dataset_seed: int
    epoch_utc_ns: int
    spec_sha256: str
    realism: str = "realistic"
    depth: bool = True

    @property
    def file(self) -> str:
        """The session file, relative to the dataset root."""
        return f"{self.folder}/{self.spec.name}.mcap" if self.folder else f"{self.spec.name}.mcap"


def record_session(job: SessionJob) -> dict[str, Any]:
    """Record ``job``'s session into place; its manifest entry (status, pushes, hashes)."""
    from rig.bench_config import load_bench_config
    from rig.protocol.run import run_protocol

    spec = job.spec
    storage = Storage.at(job.out)
    protocol = load_spec_protocol(spec, job.realism)
    if storage.is_local:
        work = storage.local_path(job.folder) / f"{TMP_PREFIX}{uuid.uuid4().hex[:8]}-{spec.name}"
        work.mkdir(parents=True)
        calibration = storage.local_path(job.calibration)
    else:
        work = Path(tempfile.mkdtemp(prefix="rig-dataset-"))
        calibration = storage.fetch([job.calibration], work / "env") / job.calibration
    tags = {"environment": spec.environment, "dataset_role": spec.role, "variant": spec.variant,
            "force_type": spec.force_type or "", "experiment": spec.experiment, "dataset_seed": job.dataset_seed}  # fmt: skip
    try:
        bench = with_camera_realism(replace(load_bench_config(None), calibration=calibration), job.realism,
                                    depth=job.depth)  # fmt: skip
        result = run_protocol(protocol, bench, work, seed=spec.seed, phantom_overrides=job.phantom, tags=tags,
                              name=spec.name, anchor_utc_ns=job.epoch_utc_ns)  # fmt: skip
        entry = _session_entry(spec, protocol, result, job.file)
        entry |= {"spec_sha256": job.spec_sha256, "file_sha256": file_sha256(result.path),
                  "content_sha256": content_sha256(result.path)}  # fmt: skip
        storage.put_file(result.path, job.file)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return entry


def with_camera_realism(bench: Any, realism: str, *, depth: bool = True) -> Any:
    """The bench with its sim camera on the realism preset ``realism``, with depth or not (a bench without a
    camera as is)."""
    spec = bench.devices.get("camera")
    if spec is None or not spec.is_sim:
        return bench
    options = {**spec.options, "realism": realism, "depth": depth}
    return replace(bench, devices={**bench.devices, "camera": replace(spec, options=options)})


def _session_entry(spec: SessionSpec, protocol: Any, result: Any, file: str) -> dict[str, Any]:
    """The manifest entry of a recorded session (what it was asked, what it did; no wall-clock times)."""
    points = [list(t.point_mm) for _, _, t in protocol.iter_trials()]
    return {
        **asdict(spec),
        "overrides": list(spec.overrides),
        "file": file,
        "protocol_summary": protocol.summary(),
        "pumping": protocol.pumping.enabled,
        "pump_hz": protocol.pumping.freq_hz if protocol.pumping.enabled else None,
        "lead_in_s": protocol.lead_in_s,
        "rest_s": protocol.rest_s,
        "contact_points_mm": points,
        "trials": [t.to_mapping() for _, _, t in protocol.iter_trials()],
        "status": result.status,
        "session_s": round(result.session_s, 6),
        "pushes": [
            {
                "trial": p.trial,
                "force_n": round(p.force_n, 4),
                "depth_mm": round(p.depth_mm, 4),
                "settled": p.settled,
            }
            for p in result.pushes
        ],
    }
