"""Output resizing rules, checked against the numpy geometry."""

import numpy as np
import pytest

from emr_infer.geometry.camera import Intrinsics
from emr_infer.geometry.motion import motion_from_se3_field
from emr_infer.geometry.se3 import se3_exp, so3_log
from emr_infer.runtime.resize import (
    OUTPUT_RULES, resize_disparity, resize_flow, resize_image, resize_map, resize_outputs, resize_se3_field,
    resize_twist,
)
from emr_infer.contract import OUTPUT_NAMES

MODEL_WH = (320, 96)


@pytest.mark.parametrize("size_wh, expected", [
    ((640, 192), (8.0, 4.0)),
    ((1242, 375), (4.0 * 1242 / 320, 2.0 * 375 / 96)),
    ((160, 48), (2.0, 1.0)),
])
def test_constant_flow_scales_by_the_width_and_height_ratios(size_wh, expected):
    flow = np.broadcast_to(np.array([4.0, 2.0], np.float32), (96, 320, 2)).copy()
    out = resize_flow(flow, size_wh)
    assert out.shape == (size_wh[1], size_wh[0], 2)
    np.testing.assert_allclose(out.reshape(-1, 2).min(0), expected, rtol=1e-6)
    np.testing.assert_allclose(out.reshape(-1, 2).max(0), expected, rtol=1e-6)


def test_disparity_scales_by_the_width_ratio_and_depth_not_at_all():
    disparity = np.full((96, 320), 10.0, np.float32)
    np.testing.assert_allclose(resize_disparity(disparity, (640, 300)), 20.0)
    np.testing.assert_allclose(resize_map(disparity, (640, 300)), 10.0)


def test_every_contract_output_has_a_rule():
    assert set(OUTPUT_RULES) == set(OUTPUT_NAMES)


@pytest.mark.parametrize("size_wh", [(640, 192), (1242, 375)])
def test_rigid_field_resized_through_its_twist_matches_geometry_at_input_size(size_wh):
    """Flow computed by the geometry at the input size from the resized depth and field equals
    the model-size flow resized and rescaled, within interpolation error."""
    K_in = Intrinsics(721.5377 * size_wh[0] / 1242, 721.5377 * size_wh[0] / 1242, 0.49 * size_wh[0], 0.46 * size_wh[1])
    K_model = K_in.resize(size_wh, MODEL_WH)
    v = np.arange(96, dtype=np.float64)[:, None]
    depth_model = np.broadcast_to(8.0 + 0.05 * v, (96, 320)).copy()  # a slanted plane
    T = se3_exp(np.array([0.15, 0.03, 0.6, 0.01, 0.02, -0.005]))
    field = np.broadcast_to(T, (96, 320, 4, 4)).copy()
    flow_model = motion_from_se3_field(depth_model, field, K_model, 0.54).flow

    resized = resize_outputs({"flow": flow_model, "se3_field": field, "depth1": depth_model}, size_wh)
    direct = motion_from_se3_field(resized["depth1"], resized["se3_field"], K_in, 0.54).flow
    margin = int(np.ceil(size_wh[0] / MODEL_WH[0]))
    inner = (slice(margin, -margin), slice(margin, -margin))
    assert np.abs(direct).max() > 10.0  # the motion is not trivial
    np.testing.assert_allclose(resized["flow"][inner], direct[inner], atol=0.02)
    np.testing.assert_allclose(resized["se3_field"], np.broadcast_to(T, resized["se3_field"].shape), atol=1e-9)


def test_se3_field_interpolates_rotations_in_the_twist_not_the_matrices():
    rz = se3_exp(np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0]))
    field = np.stack([np.eye(4), rz])[None]  # (1, 2, 4, 4)
    out = resize_se3_field(field, (4, 1))[0]
    # half-pixel sample positions -0.25, 0.25, 0.75, 1.25 clamp to 0, 0.25, 0.75, 1 (of 1 rad)
    np.testing.assert_allclose(so3_log(out[:, :3, :3])[:, 2], [0.0, 0.25, 0.75, 1.0], atol=1e-12)
    R = out[:, :3, :3]
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), (4, 3, 3)), atol=1e-12)


def test_twist_resized_in_float32_is_the_float64_resize_rounded():
    """The float32 path (the runtime's twist_field) takes the logarithm in float64 and only
    resizes in float32: a linear twist ramp is reproduced exactly in float64 and to float32
    rounding in float32."""
    u = np.arange(4, dtype=np.float64)
    twists = np.zeros((1, 4, 6))
    twists[0, :, 2] = 0.5 * u  # tz 0, 0.5, 1, 1.5 m
    twists[0, :, 4] = 0.1 * u  # a yaw ramp, radians
    field = se3_exp(twists)
    wide = resize_twist(field, (8, 1))
    narrow = resize_twist(field, (8, 1), np.float32)
    assert wide.dtype == np.float64 and narrow.dtype == np.float32 and narrow.shape == (1, 8, 6)
    # half-pixel sample positions -0.25, 0.25, ..., 3.25 clamp to 0 and 3 at the ends
    expected_u = np.clip((np.arange(8) + 0.5) / 2 - 0.5, 0, 3)
    np.testing.assert_allclose(wide[0, :, 2], 0.5 * expected_u, atol=1e-12)
    np.testing.assert_allclose(wide[0, :, 4], 0.1 * expected_u, atol=1e-12)
    np.testing.assert_allclose(narrow, wide, rtol=1e-6, atol=1e-7)


def test_ego_motion_is_unchanged():
    T = se3_exp(np.array([0.1, 0.2, 0.3, 0.01, 0.02, 0.03]))
    np.testing.assert_array_equal(resize_outputs({"ego_motion": T}, (640, 192))["ego_motion"], T)


@pytest.mark.parametrize("src_wh, dst_wh", [((1242, 375), (320, 96)), ((200, 60), (320, 96)), ((64, 200), (320, 96))])
def test_resize_image_keeps_a_constant_image_constant(src_wh, dst_wh):
    image = np.full((src_wh[1], src_wh[0], 3), 0.25, np.float32)
    out = resize_image(image, dst_wh)
    assert out.shape == (dst_wh[1], dst_wh[0], 3)
    np.testing.assert_allclose(out, 0.25, atol=1e-6)


def test_resize_map_handles_more_than_four_channels():
    values = np.random.default_rng(0).normal(size=(6, 8, 6))
    out = resize_map(values, (16, 12))
    for c in range(6):
        np.testing.assert_allclose(out[..., c], resize_map(values[..., c], (16, 12)), atol=1e-12)
