"""Bad frames give a typed error or an explicit "frame unusable" result with the reason."""

from __future__ import annotations

import numpy as np
import pytest

from vision.params import SelectionParams
from vision.selection import draw_overlay, select_sites
from vision.types import BadFrameError

P = SelectionParams(footprint_length_m=4.0, footprint_width_m=2.0, buffer_m=0.5)


@pytest.mark.parametrize(
    "frame,words",
    [
        (np.zeros((0, 0, 3), np.uint8), "non-empty"),
        (np.zeros((48, 64, 3), np.float32), "uint8"),
        (np.full((48, 64, 3), np.nan, np.float32), "non-finite"),
        (np.zeros((1, 1, 3), np.uint8), ">= 8 px"),
        (np.zeros((48, 64, 5), np.uint8), "shape"),
        ([[1, 2], [3, 4]], "ndarray"),
    ],
)
def test_bad_arrays_raise_typed_error(frame, words):
    with pytest.raises(BadFrameError) as err:
        select_sites(frame, 0.1, P)
    assert words in str(err.value)
    assert err.value.want and err.value.got


def _noisy(mean: float, std: float, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.clip(rng.normal(mean, std, (96, 128, 3)), 0, 255).astype(np.uint8)


@pytest.mark.parametrize(
    "frame,reason",
    [
        (np.zeros((96, 128, 3), np.uint8), "frame unusable: black"),
        (_noisy(4, 2), "frame unusable: black"),
        (np.full((96, 128, 3), 255, np.uint8), "frame unusable: saturated"),
        (np.full((96, 128, 3), 128, np.uint8), "frame unusable: featureless"),
    ],
)
def test_unusable_frames_are_reported_not_safe(frame, reason):
    res = select_sites(frame, 0.1, P)
    assert not res.usable
    assert res.reason.startswith(reason)
    assert res.sites == ()
    assert draw_overlay(frame, res).shape == frame.shape


def test_truncated_frame_is_broken():
    frame = _noisy(120, 20)
    frame[40:] = 128  # a truncated JPEG: the rest of the rows is flat grey
    res = select_sites(frame, 0.1, P)
    assert not res.usable and res.reason.startswith("frame unusable: broken")


def test_bad_gsd_and_params_raise_value_error():
    with pytest.raises(ValueError, match="gsd_m"):
        select_sites(_noisy(120, 20), float("nan"), P)
    with pytest.raises(ValueError, match="footprint_width_m"):
        SelectionParams(footprint_length_m=1.0, footprint_width_m=2.0)
    with pytest.raises(ValueError, match="buffer_m"):
        SelectionParams(buffer_m=-1.0)


def test_footprint_larger_than_frame_gives_no_site_with_reason():
    res = select_sites(_noisy(120, 20), 0.01, SelectionParams(footprint_length_m=5.0,
                                                               footprint_width_m=5.0))
    assert res.usable and res.sites == () and "does not fit" in res.reason


def test_grey_frame_accepted():
    res = select_sites(_noisy(120, 20)[:, :, 0], 0.1, P)
    assert res.usable
