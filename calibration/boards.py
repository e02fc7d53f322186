"""Calibration boards: definitions, detection with OpenCV 5 and printable/renderable images.

Board frame (both kinds): origin at the top-left outer corner of the square grid as printed,
x to the right, y down the printed page, z into the board (right-handed), metres. This is
OpenCV's ChArUco convention; the chessboard corners use it too, so one frame serves both.

Use ChArUco for hand-eye work: each corner has an id, so the corner order never flips. A plain
chessboard's corner order can turn by 180° between views, which is fine for intrinsics only.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import cv2
import numpy as np

__all__ = ["BoardImage", "BoardKind", "BoardSpec", "Detection", "detect_board", "render_board", "to_gray"]

_DICTIONARIES = frozenset(n for n in dir(cv2.aruco) if n.startswith("DICT_") and n.upper() == n)


class BoardKind(StrEnum):
    """Which pattern is printed."""

    CHESSBOARD = "chessboard"
    CHARUCO = "charuco"


@dataclass(frozen=True, kw_only=True)
class BoardSpec:
    """A printed board, counted in squares (not inner corners).

    :param kind: chessboard or ChArUco.
    :param squares_x: squares across the board (left to right as printed), >= 3.
    :param squares_y: squares down the board, >= 3.
    :param square_m: side of one square as printed (measure it), metres.
    :param marker_m: side of one ArUco marker (ChArUco only), metres, < square_m.
    :param dictionary: OpenCV ArUco dictionary name (ChArUco only), e.g. ``"DICT_5X5_100"``.
    """

    kind: BoardKind = BoardKind.CHARUCO
    squares_x: int = 7
    squares_y: int = 5
    square_m: float = 0.03
    marker_m: float = 0.022
    dictionary: str = "DICT_5X5_100"

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", _enum(BoardKind, self.kind, "kind"))
        for name in ("squares_x", "squares_y"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 3:
                raise ValueError(
                    f"BoardSpec.{name} must be an int >= 3 (squares, not corners), got {value!r}"
                )
        if not self.square_m > 0:
            raise ValueError(f"BoardSpec.square_m must be > 0 m, got {self.square_m!r}")
        if self.kind is BoardKind.CHARUCO:
            if not 0 < self.marker_m < self.square_m:
                raise ValueError(
                    f"BoardSpec.marker_m must be in (0, square_m={self.square_m}) m, got {self.marker_m!r}"
                )
            if self.dictionary not in _DICTIONARIES:
                raise ValueError(
                    f"BoardSpec.dictionary must be one of {sorted(_DICTIONARIES)}, got {self.dictionary!r}"
                )
            n_markers = (self.squares_x * self.squares_y) // 2
            if n_markers > _dictionary_size(self.dictionary):
                raise ValueError(
                    f"BoardSpec.dictionary {self.dictionary} has too few markers for "
                    f"{self.squares_x}x{self.squares_y} squares ({n_markers} needed)"
                )

    @property
    def inner_corners(self) -> tuple[int, int]:
        """Inner corners (across, down), the pattern size OpenCV's chessboard finder wants."""
        return (self.squares_x - 1, self.squares_y - 1)

    @property
    def n_corners(self) -> int:
        """Number of inner corners."""
        return (self.squares_x - 1) * (self.squares_y - 1)

    @property
    def size_m(self) -> tuple[float, float]:
        """Width and height of the square grid, metres."""
        return (self.squares_x * self.square_m, self.squares_y * self.square_m)

    def describe(self) -> str:
        """One-line human description for messages."""
        base = f"{self.kind.value} {self.squares_x}x{self.squares_y} squares of {self.square_m * 1e3:g} mm"
        if self.kind is BoardKind.CHARUCO:
            base += f" ({self.dictionary}, markers {self.marker_m * 1e3:g} mm)"
        return base

    def object_points(self) -> np.ndarray:
        """All inner corners in the board frame, shape (N, 3), float32, m; row by row, id order."""
        nx, ny = self.inner_corners
        jj, ii = np.mgrid[0:ny, 0:nx]
        pts = np.stack(
            [(ii.ravel() + 1) * self.square_m, (jj.ravel() + 1) * self.square_m, np.zeros(nx * ny)]
        )
        return pts.T.astype(np.float32)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict for the bundle file."""
        return {
            "kind": self.kind.value,
            "squares_x": self.squares_x,
            "squares_y": self.squares_y,
            "square_m": self.square_m,
            "marker_m": self.marker_m,
            "dictionary": self.dictionary,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> BoardSpec:
        """Inverse of :meth:`to_dict`."""
        return cls(**data)

    def cv_board(self) -> cv2.aruco.CharucoBoard:
        """The OpenCV ChArUco board object (ChArUco only)."""
        if self.kind is not BoardKind.CHARUCO:
            raise ValueError(f"{self.describe()} is not a ChArUco board")
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(
            (self.squares_x, self.squares_y), self.square_m, self.marker_m, dictionary
        )


@dataclass(frozen=True, kw_only=True, eq=False)
class Detection:
    """Board corners found in one image.

    :param image_points: shape (N, 2), float32, px (OpenCV: origin at the centre of the top-left
        pixel, u right, v down).
    :param object_points: the same corners in the board frame, shape (N, 3), float32, m.
    :param ids: corner ids (index into :meth:`BoardSpec.object_points`), shape (N,), int32.
    :param image_size: (width, height) of the image, px.
    """

    image_points: np.ndarray
    object_points: np.ndarray
    ids: np.ndarray
    image_size: tuple[int, int]

    @property
    def n(self) -> int:
        """Number of corners."""
        return int(self.ids.shape[0])


def to_gray(image: np.ndarray) -> np.ndarray:
    """Grey uint8 view of an (H, W) or (H, W, 3) RGB image."""
    if image.ndim == 2:
        gray = image
    elif image.ndim == 3 and image.shape[2] in (3, 4):
        gray = cv2.cvtColor(np.ascontiguousarray(image[..., :3]), cv2.COLOR_RGB2GRAY)
    else:
        raise ValueError(f"image must have shape (H, W) or (H, W, 3), got {image.shape}")
    if gray.dtype != np.uint8:
        raise ValueError(f"image dtype must be uint8, got {gray.dtype}")
    return gray


def detect_board(image: np.ndarray, board: BoardSpec, *, min_corners: int = 8) -> Detection | None:
    """Find the board's inner corners with sub-pixel accuracy; None when not found or too few.

    :param image: shape (H, W) or (H, W, 3) RGB, uint8.
    :param min_corners: ChArUco views with fewer corners (or collinear ones) are dropped.
    """
    gray = to_gray(image)
    size = (gray.shape[1], gray.shape[0])
    if board.kind is BoardKind.CHESSBOARD:
        flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
        found, corners = cv2.findChessboardCornersSB(gray, board.inner_corners, flags=flags)
        if not found or corners is None or len(corners) != board.n_corners:
            return None
        ids = np.arange(board.n_corners, dtype=np.int32)
        return Detection(
            image_points=corners.reshape(-1, 2).astype(np.float32),
            object_points=board.object_points(),
            ids=ids,
            image_size=size,
        )
    cv_board = board.cv_board()
    detector = cv2.aruco.CharucoDetector(cv_board)
    corners, ids, _marker_corners, _marker_ids = detector.detectBoard(gray)
    if ids is None or len(ids) < max(min_corners, 4):
        return None
    if cv_board.checkCharucoCornersCollinear(ids):
        return None
    ids = ids.reshape(-1).astype(np.int32)
    return Detection(
        image_points=corners.reshape(-1, 2).astype(np.float32),
        object_points=board.object_points()[ids],
        ids=ids,
        image_size=size,
    )


@dataclass(frozen=True, kw_only=True, eq=False)
class BoardImage:
    """A rendered board for printing or texturing.

    :param pixels: shape (H, W), uint8, white margin around the grid.
    :param width_m: physical width of the whole image, m.
    :param height_m: physical height of the whole image, m.
    :param origin_m: (x, y) of the board-frame origin from the image's top-left edge, x right,
        y down, m.
    """

    pixels: np.ndarray
    width_m: float
    height_m: float
    origin_m: tuple[float, float]


def render_board(board: BoardSpec, *, px_per_square: int = 80, margin_squares: float = 0.5) -> BoardImage:
    """Draw the board with exact pixel geometry (square edges on pixel edges).

    ChArUco markers sit in the white squares in OpenCV's (non-legacy) layout and id order, so
    OpenCV's detector reads this image as ``board.cv_board()``.
    """
    if px_per_square < 8:
        raise ValueError(f"px_per_square must be >= 8, got {px_per_square}")
    if margin_squares < 0:
        raise ValueError(f"margin_squares must be >= 0, got {margin_squares}")
    margin = round(margin_squares * px_per_square)
    sx, sy, s = board.squares_x, board.squares_y, px_per_square
    img = np.full((sy * s + 2 * margin, sx * s + 2 * margin), 255, np.uint8)
    if board.kind is BoardKind.CHESSBOARD:
        for j in range(sy):
            for i in range(sx):
                if (i + j) % 2 == 0:
                    img[margin + j * s : margin + (j + 1) * s, margin + i * s : margin + (i + 1) * s] = 0
    else:
        cv_board = board.cv_board()
        white = np.zeros((sy, sx), bool)
        marker_px = round(s * board.marker_m / board.square_m)
        offset = (s - marker_px) // 2
        for marker_id, corners in zip(cv_board.getIds().ravel(), cv_board.getObjPoints(), strict=True):
            i, j = (int(v) for v in np.floor(corners[0, :2] / board.square_m))
            white[j, i] = True
            marker = cv2.aruco.generateImageMarker(cv_board.getDictionary(), int(marker_id), marker_px)
            y0, x0 = margin + j * s + offset, margin + i * s + offset
            img[y0 : y0 + marker_px, x0 : x0 + marker_px] = marker
        for j in range(sy):
            for i in range(sx):
                if not white[j, i]:
                    img[margin + j * s : margin + (j + 1) * s, margin + i * s : margin + (i + 1) * s] = 0
    scale = board.square_m / s
    return BoardImage(
        pixels=img,
        width_m=img.shape[1] * scale,
        height_m=img.shape[0] * scale,
        origin_m=(margin * scale, margin * scale),
    )


def _dictionary_size(name: str) -> int:
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
    return int(dictionary.bytesList.shape[0])


def _enum(cls: type[StrEnum], value: object, field: str) -> Any:
    try:
        return cls(value)
    except ValueError:
        allowed = ", ".join(m.value for m in cls)
        raise ValueError(f"BoardSpec.{field} must be one of {{{allowed}}}, got {value!r}") from None
