"""Calibration errors: each message says what went wrong and what to capture next."""

from __future__ import annotations


class CalibrationError(ValueError):
    """Base of every calibration error; the message names the fix (what to capture or redo)."""


class BoardNotFoundError(CalibrationError):
    """No usable board was found in any of the images."""

    def __init__(self, *, n_images: int, board: str):
        self.n_images = n_images
        self.board = board
        super().__init__(
            f"board {board} not found in any of {n_images} image(s): check that the board definition "
            "matches the printed board (squares counted across × down, dictionary), then capture views "
            "with the whole board in focus, evenly lit and filling 20-60 % of the frame"
        )


class TooFewViewsError(CalibrationError):
    """Fewer usable views than the solver needs."""

    def __init__(self, *, found: int, required: int, what: str, reason: str = ""):
        self.found = found
        self.required = required
        why = f" ({reason})" if reason else ""
        super().__init__(
            f"{what}: only {found} usable view(s){why}, need at least {required}: capture "
            f"{required - found} more view(s) with the whole board visible, tilted 20-45° "
            "in different directions and placed over different parts of the image"
        )


class DegeneratePosesError(CalibrationError):
    """The views or poses do not constrain the unknowns (all parallel, one rotation axis, ...)."""

    def __init__(self, *, what: str, detail: str, capture: str):
        self.what = what
        self.detail = detail
        super().__init__(f"{what}: {detail}; capture next: {capture}")


class BundleError(CalibrationError):
    """A calibration bundle is missing, unreadable, tampered with or out of date."""


class MissingBundleError(BundleError):
    """No bundle at the given path, or a required section is absent."""


class BundleIntegrityError(BundleError):
    """The bundle does not parse, has an unknown version, or its hash does not match its content."""


class StaleBundleError(BundleError):
    """The bundle (or one of its sections) is older than the allowed age."""
