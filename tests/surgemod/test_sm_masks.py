"""Masks and regions of interest."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from surgemod.errors import ConfigError, EmptyRegionError, MaskSizeError
from surgemod.masks import Roi, check_mask, load_mask, parse_mask_arg, polygon_mask


def test_box_and_polygon_rois() -> None:
    roi = Roi.parse("3,2,4,5")
    m = roi.mask((10, 12))
    assert m.sum() == 20 and m[2, 3] and m[6, 6] and not m[7, 6]
    assert roi.area_px == 20.0 and roi.centre_xy == (4.5, 4.0)
    poly = Roi.parse("2,2;9,2;9,7;2,7")
    pm = poly.mask((10, 12))
    assert pm[4, 5] and not pm[0, 0]
    np.testing.assert_array_equal(pm, polygon_mask([(2, 2), (9, 2), (9, 7), (2, 7)], (10, 12)))


def test_roi_errors() -> None:
    organ = np.zeros((10, 12), bool)
    organ[:5] = True
    with pytest.raises(EmptyRegionError, match="width 0"):
        Roi.parse("1,1,0,4")
    with pytest.raises(EmptyRegionError, match="outside the 12x10 image"):
        Roi.parse("50,50,4,4").pixels_in(organ)
    with pytest.raises(EmptyRegionError, match="does not overlap the organ mask"):
        Roi.parse("0,6,4,4").pixels_in(organ)
    with pytest.raises(ConfigError, match="x,y,w,h"):
        Roi.parse("1,2,3")


def test_mask_file_size_is_checked(tmp_path: Path) -> None:
    img = np.zeros((10, 12), np.uint8)
    img[2:5, 3:9] = 255
    cv2.imwrite(str(tmp_path / "m.png"), img)
    assert load_mask(tmp_path / "m.png", (10, 12)).sum() == 18
    with pytest.raises(MaskSizeError, match=r"is 12x10 \(WxH\) but the frames are 64x48"):
        load_mask(tmp_path / "m.png", (48, 64))
    with pytest.raises(EmptyRegionError):
        check_mask(np.zeros((4, 4)), (4, 4))
    assert parse_mask_arg("1,1;8,1;8,8", (10, 12)).any()
