"""Board definitions, the rendered board, and OpenCV 5 detection on it."""

import numpy as np
import pytest

from calibration.boards import BoardKind, BoardSpec, detect_board, render_board


@pytest.mark.parametrize("kind", ["charuco", "chessboard"])
def test_rendered_board_is_detected_at_the_exact_corners(kind):
    board = BoardSpec(kind=kind)
    image = render_board(board, px_per_square=60, margin_squares=0.5)
    detection = detect_board(image.pixels, board)
    assert detection is not None and detection.n == board.n_corners == 24
    px_per_m = 60 / board.square_m
    expected = (detection.object_points[:, :2] + image.origin_m) * px_per_m - 0.5  # pixel centres
    assert np.abs(detection.image_points - expected).max() < 0.05
    assert image.width_m == pytest.approx(8 * board.square_m)


def test_object_points_are_row_major_from_the_top_left_corner():
    board = BoardSpec(squares_x=4, squares_y=3, square_m=0.02, marker_m=0.015)
    pts = board.object_points()
    assert pts.shape == (6, 3) and pts.dtype == np.float32
    assert pts[0] == pytest.approx([0.02, 0.02, 0]) and pts[1] == pytest.approx([0.04, 0.02, 0])
    assert pts[3] == pytest.approx([0.02, 0.04, 0])


def test_charuco_ids_index_the_object_points():
    board = BoardSpec()
    pixels = render_board(board, px_per_square=60).pixels.copy()
    pixels[:, :200] = 255  # blank the left part of the board: a partial view
    detection = detect_board(pixels, board)
    assert detection is not None and 8 <= detection.n < 24
    assert np.array_equal(detection.object_points, board.object_points()[detection.ids])


def test_no_board_gives_none():
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 255, (480, 640), dtype=np.uint8)
    assert detect_board(noise, BoardSpec()) is None
    assert detect_board(noise, BoardSpec(kind=BoardKind.CHESSBOARD)) is None


def test_wrong_board_definition_is_not_detected():
    printed = render_board(BoardSpec(squares_x=7, squares_y=5), px_per_square=60).pixels
    assert detect_board(printed, BoardSpec(kind="chessboard", squares_x=9, squares_y=6)) is None


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"squares_x": 2}, "squares_x"),
        ({"square_m": 0.0}, "square_m"),
        ({"marker_m": 0.05}, "marker_m"),
        ({"dictionary": "DICT_9X9"}, "dictionary"),
        ({"kind": "circles"}, "kind"),
        ({"squares_x": 20, "squares_y": 20, "dictionary": "DICT_4X4_50"}, "too few markers"),
    ],
)
def test_bad_board_names_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        BoardSpec(**kwargs)


def test_board_dict_round_trip():
    board = BoardSpec(kind="chessboard", squares_x=10, squares_y=7, square_m=0.025)
    assert BoardSpec.from_dict(board.to_dict()) == board
