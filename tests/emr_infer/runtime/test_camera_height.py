"""Metric scale from a known camera height: Prediction.rescaled / at_camera_height and the
Predictor's ``camera_height``, on the analytic TEST FIXTURE model (constant depth, one translation)."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from emr_infer.errors import EmrError
from emr_infer.geometry.camera import Intrinsics
from emr_infer.geometry.motion import motion_from_se3_field
from emr_infer.geometry.road import road_height
from emr_infer.runtime.predictor import Predictor, resolve_camera_height

from tests.emr_infer.conftest import DEPTH_PER_BASELINE, TRANSLATION, fixture_transform

SIZE = (640, 192)
K = Intrinsics(371.2, 371.2, 313.6, 88.3)
B = 0.5


def _frames():
    image = np.zeros((SIZE[1], SIZE[0], 3), np.uint8)
    image[:, : SIZE[0] // 2, 0] = 255
    return image, image.copy()


@pytest.fixture(scope="module")
def plain(predictor):
    return predictor.predict(*_frames(), K, B)


def test_rescaled_scales_every_metric_output_and_keeps_the_flow(plain):
    big = plain.rescaled(2.5)
    assert big.scale == 2.5 and big.camera_height is None and plain.scale == 1.0
    np.testing.assert_allclose(big.depth1, 2.5 * plain.depth1, rtol=1e-6)
    np.testing.assert_allclose(big.depth2, 2.5 * plain.depth2, rtol=1e-6)
    np.testing.assert_allclose(big.disparity1, plain.disparity1 / 2.5, rtol=1e-6)
    np.testing.assert_allclose(big.disparity2, plain.disparity2 / 2.5, rtol=1e-6)
    np.testing.assert_allclose(big.scene_flow, 2.5 * plain.scene_flow, rtol=1e-6)
    np.testing.assert_allclose(big.depth_change, 2.5 * plain.depth_change, rtol=1e-6)
    np.testing.assert_allclose(big.ego_motion[:3, 3], 2.5 * np.asarray(TRANSLATION), rtol=1e-6)
    np.testing.assert_allclose(big.ego_motion[:3, :3], np.eye(3), atol=1e-7)
    np.testing.assert_allclose(big.se3_field[..., :3, 3], 2.5 * plain.se3_field[..., :3, 3], rtol=1e-6)
    np.testing.assert_allclose(big.twist_field[..., :3], 2.5 * plain.twist_field[..., :3], rtol=1e-5)
    assert big.flow is plain.flow and big.rigidity is plain.rigidity
    assert big.rescaled(0.4).scale == pytest.approx(1.0)


def test_the_rescaled_scene_projects_to_the_same_flow(plain):
    big = plain.rescaled(3.0)
    T = fixture_transform()
    T[:3, 3] *= 3.0
    motion = motion_from_se3_field(big.depth1.astype(np.float64), T, K, B)
    m = 4  # the resized border (test_predictor's bound)
    np.testing.assert_allclose(motion.flow[m:-m, m:-m], plain.flow[m:-m, m:-m], atol=1e-3)


def test_at_camera_height_puts_the_road_at_that_height(plain):
    # the fixture's depth is 20 B = 10 m everywhere: the bottom eighth of the rows (168-191) lies
    # (v - 88.3) 10 / 371.2 = 2.15 to 2.77 m below, so 1.65 m is a scale under one
    z = DEPTH_PER_BASELINE * B
    expected = 1.65 / road_height(np.full((SIZE[1], SIZE[0]), z), K)
    assert 0.6 < expected < 0.8
    scaled = plain.at_camera_height(1.65)
    assert scaled.scale == pytest.approx(expected, rel=1e-6) and scaled.camera_height == 1.65
    assert road_height(scaled.depth1, K) == pytest.approx(1.65, rel=1e-6)
    np.testing.assert_allclose(scaled.depth1, expected * z, rtol=1e-6)


def test_a_predictor_with_a_camera_height_rescales_each_pair(fixture_model, plain):
    rig = Predictor(fixture_model, threads=1, camera_height=1.65)
    pred = rig.predict(*_frames(), K, B)
    reference = plain.at_camera_height(1.65)
    assert pred.camera_height == 1.65 and pred.scale == pytest.approx(reference.scale)
    np.testing.assert_allclose(pred.depth1, reference.depth1, rtol=1e-6)
    np.testing.assert_allclose(pred.ego_motion, reference.ego_motion, rtol=1e-6, atol=1e-7)
    copy = pickle.loads(pickle.dumps(rig))
    assert copy.camera_height == 1.65
    np.testing.assert_allclose(copy.predict(*_frames(), K, B).depth1, pred.depth1, rtol=1e-6)


@pytest.mark.parametrize("value", [0.0, -1.65, float("nan"), float("inf"), 165.0])
def test_bad_camera_heights_are_refused(fixture_model, value):
    with pytest.raises(EmrError, match="camera height"):
        resolve_camera_height(value)
    with pytest.raises(EmrError, match="camera height"):
        Predictor(fixture_model, threads=1, camera_height=value)


def test_a_principal_point_below_the_road_region_is_an_error(fixture_model):
    rig = Predictor(fixture_model, threads=1, camera_height=1.65)
    with pytest.raises(EmrError, match="cannot place the road"):
        rig.predict(*_frames(), Intrinsics(371.2, 371.2, 313.6, 191.0), B)
