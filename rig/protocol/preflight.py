"""Preflight: check every target of a protocol against a bench's limits before anything moves.

A protocol file is written once and run on several benches; what is a fine target on one (a force,
a speed, a contact point) can be out of reach or unsafe on another. The session runner calls
:func:`check_protocol_fits` in its constructor, so a bad combination fails with one line naming the
protocol file, the key and the bench limit, and no device is opened.

Last, every trial's path (home → hover above the point → deepest push → [shear stroke] → hover →
home) is walked through the arm's kinematics (:func:`drivers.elfin.reach.follow_path`, every 2 mm,
each sample solved from the last as the controller would): a sample out of reach, or closer than the
bench's ``reach_margins`` (default 5° from every joint limit, 5° from the wrist and elbow
singularities, 50 mm from the shoulder singularity) refuses the protocol, naming the trial and point.
"""

from __future__ import annotations

from typing import Any

from drivers.base import SafetyError
from rig.bench_config import BenchConfig
from rig.protocol.spec import Protocol
from rig.toml_reader import ProtocolError

__all__ = ["check_protocol_fits"]


def check_protocol_fits(
    protocol: Protocol, bench: BenchConfig, *, contact_z: float, hover_z: float, home: tuple[float, ...]
) -> None:
    """Raise :class:`ProtocolError` for the first target of ``protocol`` that ``bench`` cannot run safely.

    :param contact_z: flange height (mm) at rest-surface contact; ``hover_z`` at the hover pose;
        ``home`` the home pose, whose orientation every checked pose keeps.
    """
    p, b = protocol, bench

    def fail(key: str, expected: str, got: Any) -> ProtocolError:
        return ProtocolError(p.source, key, expected, got)

    if p.pumping.enabled and p.pumping.max_bar > b.limits.max_pressure_bar:
        raise fail("pumping.amplitude_bar", f"offset + amplitude <= the bench's max_pressure_bar = "
                   f"{b.limits.max_pressure_bar:g} bar", p.pumping.amplitude_bar)  # fmt: skip
    for key in ("approach_speed_mm_s", "push_speed_mm_s", "release_speed_mm_s", "retract_speed_mm_s"):
        if getattr(p.motion, key) > b.max_speed_mm_s:
            raise fail(f"motion.{key}", f"at most the bench's max_speed_mm_s = {b.max_speed_mm_s:g}",
                       getattr(p.motion, key))  # fmt: skip
    if p.motion.acc_mm_s2 > b.max_acc_mm_s2:
        raise fail(
            "motion.acc_mm_s2",
            f"at most the bench's max_acc_mm_s2 = {b.max_acc_mm_s2:g}",
            p.motion.acc_mm_s2,
        )
    x0, x1, y0, y1 = b.geometry.contact_region_mm
    limits = b.motion_limits()
    for i, t in enumerate(p.trials):
        if t.force_n is not None and t.force_n >= 0.8 * b.limits.max_force_n:
            raise fail(f"trials[{i}].force_n", f"below 80 % of the bench's max_force_n = "
                       f"{b.limits.max_force_n:g} N", t.force_n)  # fmt: skip
        points = [("point_mm", t.point_mm)] + ([("shear", t.shear.end_point(t.point_mm))] if t.shear else [])
        deepest = contact_z - (t.depth_mm if t.depth_mm is not None else p.force_control.max_depth_mm)
        for key, (x, y) in points:
            if not (x0 <= x <= x1 and y0 <= y <= y1):
                raise fail(f"trials[{i}].{key}", f"a contact point inside the bench's contact region "
                           f"x [{x0:g}, {x1:g}], y [{y0:g}, {y1:g}] mm", [round(x, 3), round(y, 3)])  # fmt: skip
            for z in (hover_z, deepest):
                try:
                    limits.check_pose((x, y, z, *home[3:]), what="pose")
                except SafetyError as exc:
                    raise fail(
                        f"trials[{i}].{key}", f"poses inside the bench workspace ({exc})", [x, y]
                    ) from None
    _check_reach(p, b, contact_z=contact_z, hover_z=hover_z, home=home)


def _check_reach(
    p: Protocol, b: BenchConfig, *, contact_z: float, hover_z: float, home: tuple[float, ...]
) -> None:
    """Every trial's path within the arm's reach, with the bench's margins (see the module docstring)."""
    from drivers.elfin.reach import ReachError, follow_path

    mount = b.geometry.arm_mount()
    if mount is None:
        return
    margins, rot, start = b.geometry.margins(), tuple(home[3:]), tuple(home)
    for i, t in enumerate(p.trials):
        x, y = t.point_mm
        deepest = contact_z - (t.depth_mm if t.depth_mm is not None else p.force_control.max_depth_mm)
        legs = [("point_mm", [x, y], [start, (x, y, hover_z, *rot), (x, y, deepest, *rot)])]
        if t.shear is not None:
            ex, ey = t.shear.end_point(t.point_mm)
            legs.append(
                ("shear", [round(ex, 3), round(ey, 3)], [(x, y, deepest, *rot), (ex, ey, deepest, *rot)])
            )
            x, y = (x, y) if t.shear.return_stroke else (ex, ey)
        legs.append(("point_mm", list(t.point_mm), [(x, y, deepest, *rot), (x, y, hover_z, *rot), start]))
        for key, point, path in legs:
            try:
                follow_path(mount, path, limits=margins)
            except ReachError as exc:
                raise ProtocolError(
                    p.source, f"trials[{i}].{key}", f"a point the arm reaches on its way in and out, with "
                    f"margins ({exc})", point,
                ) from None  # fmt: skip
