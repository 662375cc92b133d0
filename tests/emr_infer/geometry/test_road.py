"""The road height a depth map gives: hand numbers, robustness, errors, and the training term."""

from __future__ import annotations

import numpy as np
import pytest

from emr_infer.errors import EmrError
from emr_infer.geometry.camera import Intrinsics
from emr_infer.geometry.road import COLS, ROWS, TRIM, road_height, road_log_heights, trimmed_mean

K = Intrinsics(100.0, 80.0, 20.0, 10.0)  # a 40x32 image: the region is rows 28-31, columns 10-29


def _flat_road(height_m: float, shape=(32, 40)) -> np.ndarray:
    """Depth of a flat road ``height_m`` below a level camera: Z = h fy / (v - cy) below cy."""
    v = np.arange(shape[0], dtype=np.float64)[:, None]
    depth = np.where(v > K.cy, height_m * K.fy / np.maximum(v - K.cy, 1e-9), 50.0)
    return np.broadcast_to(depth, shape).copy()


@pytest.mark.parametrize("values, expected", [
    ([1.0, 2.0, 3.0, 4.0, 100.0], 3.0),  # floor(0.25 * 5) = 1 dropped at each end: mean(2, 3, 4)
    ([5.0, 1.0, 3.0, 7.0], 4.0),  # one dropped at each end of 1, 3, 5, 7: mean(3, 5)
    ([2.0], 2.0),
    ([1.0, 9.0], 5.0),  # floor(0.5) = 0 dropped
])
def test_trimmed_mean_by_hand(values, expected):
    assert trimmed_mean(np.array(values)) == pytest.approx(expected)


def test_trimmed_mean_of_nothing_is_nan():
    assert np.isnan(trimmed_mean(np.array([])))


def test_region_by_hand():
    # rows 28..31 (the bottom 1/8 of 32) and columns 10..29 (the middle half of 40): 4 x 20 pixels,
    # Y = (v - 10) Z / 80, with Z = 8 m: Y = 1.8, 1.9, 2.0, 2.1 m
    log_y = road_log_heights(np.full((32, 40), 8.0), K)
    assert log_y.shape == (80,)
    np.testing.assert_allclose(np.unique(np.round(np.exp(log_y), 9)), [1.8, 1.9, 2.0, 2.1])
    # the middle half of the 80 sorted values: rows 29 and 30 -> exp(mean(log 1.9, log 2.0))
    assert road_height(np.full((32, 40), 8.0), K) == pytest.approx(np.sqrt(1.9 * 2.0))


@pytest.mark.parametrize("h", [1.65, 0.4, 12.0])
def test_a_flat_road_gives_its_height(h):
    assert road_height(_flat_road(h), K) == pytest.approx(h, rel=1e-12)


def test_the_estimate_scales_with_the_depth():
    depth = _flat_road(1.65) * np.random.default_rng(0).uniform(0.9, 1.1, (32, 40))
    assert road_height(3.0 * depth, K) == pytest.approx(3.0 * road_height(depth, K), rel=1e-12)


def test_a_car_on_part_of_the_region_moves_it_little():
    depth = _flat_road(1.65)
    depth[28:, 10:14] = 3.0  # a car's back 3 m ahead over a fifth of the region's columns
    assert road_height(depth, K) == pytest.approx(1.65, rel=0.02)


def test_unusable_pixels_are_left_out():
    depth = _flat_road(1.65)
    depth[28:, 10:12] = 0.0
    depth[28:, 12:14] = np.nan
    assert road_height(depth, K) == pytest.approx(1.65, rel=1e-12)


@pytest.mark.parametrize("depth, camera", [
    (np.full((32, 40), 8.0), Intrinsics(100.0, 80.0, 20.0, 31.0)),  # principal point at the bottom row
    (np.zeros((32, 40)), K),
])
def test_no_road_region_is_an_error(depth, camera):
    with pytest.raises(EmrError, match="cannot place the road"):
        road_height(depth, camera)


def test_the_training_term_uses_the_same_estimator():
    torch = pytest.importorskip("torch")
    from models_src.losses import height

    assert (height.ROWS, height.COLS, height.TRIM) == (ROWS, COLS, TRIM)
    rng = np.random.default_rng(1)
    depth = _flat_road(1.5, (96, 320)) * rng.uniform(0.7, 1.3, (96, 320))
    camera = Intrinsics(186.0, 186.0, 158.0, 44.0)
    log_y, valid = height.region_log_heights(torch.from_numpy(depth)[None],
                                             torch.tensor([[camera.fx, camera.fy, camera.cx, camera.cy]],
                                                          dtype=torch.float64))
    expected = float(height.trimmed_mean(log_y, valid).exp())
    assert road_height(depth, camera) == pytest.approx(expected, rel=1e-12)
