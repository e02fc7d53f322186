"""Errors the estimator raises for bad input; the CLI prints them as one line and exits with code 2."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path


class EstimatorError(ValueError):
    """Base of every estimator error: a problem with the input that the user can fix."""


class MaskSizeError(EstimatorError):
    """A mask (organ, ROI or tool) whose size differs from the frames it is applied to."""

    def __init__(self, what: str, mask_hw: tuple[int, int], frame_hw: tuple[int, int]) -> None:
        self.what, self.mask_hw, self.frame_hw = what, mask_hw, frame_hw
        super().__init__(
            f"{what} is {mask_hw[1]}x{mask_hw[0]} (WxH) but the frames are {frame_hw[1]}x{frame_hw[0]}; "
            "draw the mask on a frame of this clip"
        )


class EmptyRegionError(EstimatorError):
    """A mask or region of interest that selects no pixels (or none inside the organ mask)."""

    def __init__(self, what: str, detail: str = "") -> None:
        self.what = what
        extra = f" ({detail})" if detail else ""
        super().__init__(f"{what} selects no pixels{extra}")


class ClipTooShortError(EstimatorError):
    """A clip with fewer frames than the mode extraction or the solver needs."""

    def __init__(self, n_frames: int, needed: int, why: str) -> None:
        self.n_frames, self.needed = n_frames, needed
        super().__init__(f"clip has {n_frames} frames but needs at least {needed} ({why})")


class NoCameraTopicError(EstimatorError):
    """A session file with no readable camera topic."""

    def __init__(self, path: Path | str, wanted: Iterable[str], present: Iterable[str]) -> None:
        self.path = str(path)
        present = sorted(present)
        super().__init__(
            f"{path}: no camera topic (looked for {', '.join(wanted)}; "
            f"the file has {', '.join(present) if present else 'no topics'})"
        )


class SegmentError(EstimatorError):
    """A time range or phase selection that matches no frames."""


class InputFileError(EstimatorError):
    """An input file that is missing or cannot be decoded."""

    def __init__(self, path: Path | str, problem: str) -> None:
        self.path = str(path)
        super().__init__(f"{path}: {problem}")


class MissingDependencyError(EstimatorError):
    """An optional package or local weights file that a chosen option needs."""

    def __init__(self, feature: str, missing: str, fix: str) -> None:
        self.feature, self.missing = feature, missing
        super().__init__(f"{feature} needs {missing}; {fix}")


class ConfigError(EstimatorError):
    """A configuration value outside its allowed set or range."""

    def __init__(self, field: str, value: object, allowed: str) -> None:
        self.field, self.value = field, value
        super().__init__(f"{field} must be {allowed}, got {value!r}")


class ModesFileError(EstimatorError):
    """A modes file that is missing fields or does not fit the clip."""


class DamagedSessionError(InputFileError):
    """A session whose damaged or torn records held frames or events; the CLI exits with code 4.

    :param damaged: one line per such record (byte range, time span, topics, cause).
    """

    exit_code = 4

    def __init__(self, path: Path | str, damaged: Iterable[str]) -> None:
        self.damaged = list(damaged)
        more = f" (and {len(self.damaged) - 1} more)" if len(self.damaged) > 1 else ""
        super().__init__(
            path,
            f"damaged: {self.damaged[0]}{more}; pass --allow-damaged to read the intact "
            "part, or rebuild the file with `rig recover`",
        )


class NoMotionError(EstimatorError):
    """A natural-motion clip with no motion to build mode shapes from."""
