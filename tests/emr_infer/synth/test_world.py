"""World description, rig, random generation: poses, motions, determinism, clearance, trajectories."""

import numpy as np
import pytest

from emr_infer.geometry.se3 import relative_motions, se3_exp
from emr_infer.synth.generate import CLEARANCE, MOVER_CLEARANCE, clearance, drive_world, scene_flow_world
from emr_infer.synth.traffic import body_trajectory
from emr_infer.synth.trajectory import MAX_ACCEL, SPEED_RANGE, ego_trajectory, speed_profile
from emr_infer.synth.world import REFERENCE_INTRINSICS, REFERENCE_SIZE, Body, World, rig_intrinsics


def test_rig_intrinsics_scale_exactly():
    assert rig_intrinsics(REFERENCE_SIZE) == REFERENCE_INTRINSICS
    half = rig_intrinsics((621, 187.5))
    assert half.fx == pytest.approx(REFERENCE_INTRINSICS.fx / 2, rel=1e-12)
    assert half.cx == pytest.approx((REFERENCE_INTRINSICS.cx + 0.5) / 2 - 0.5, rel=1e-12)


def test_body_pose_follows_its_twist():
    twist = np.array([0.1, 0.0, 1.0, 0.0, 0.05, 0.0])
    start = se3_exp(np.array([1.0, 2.0, 3.0, 0.0, 0.3, 0.0]))
    body = Body(1, (), start, twist)
    np.testing.assert_allclose(body.pose(0), start, atol=1e-15)
    np.testing.assert_allclose(body.pose(2), start @ se3_exp(twist) @ se3_exp(twist), atol=1e-12)
    np.testing.assert_allclose(body_trajectory(body, 3)[2], body.pose(2), atol=1e-12)


@pytest.fixture(scope="module")
def world():
    return drive_world(2, 0, 30)


def test_right_camera_sits_baseline_along_left_x(world):
    left, right = world.camera_pose(7, "left"), world.camera_pose(7, "right")
    np.testing.assert_allclose(right[:3, 3], left[:3, 3] + 0.54 * left[:3, 0], atol=1e-12)
    np.testing.assert_allclose(right[:3, :3], left[:3, :3])


def test_ego_and_background_motion_agree_with_the_trajectory(world):
    expected = relative_motions(world.camera_poses)
    for k in (0, 10, 28):
        np.testing.assert_allclose(world.ego_motion(k), expected[k], atol=1e-12)
        np.testing.assert_allclose(world.body_motion(0, k), expected[k], atol=1e-12)


@pytest.mark.parametrize("bodies, poses", [
    ((Body(1, ()),), np.eye(4)[None]),
    ((Body(0, ()), Body(0, ())), np.eye(4)[None]),
    ((Body(0, ()),), np.eye(4)),
])
def test_world_rejects_bad_descriptions(bodies, poses):
    with pytest.raises(ValueError):
        World(bodies=bodies, camera_poses=poses)


def test_same_seed_same_world_other_index_other_world():
    a, b, c = scene_flow_world(9, 4), scene_flow_world(9, 4), scene_flow_world(9, 5)
    np.testing.assert_array_equal(a.table.size, b.table.size)
    np.testing.assert_array_equal(a.camera_poses, b.camera_poses)
    assert a.table.size.shape != c.table.size.shape or not np.array_equal(a.table.size, c.table.size)


def test_raw_and_odometry_streams_differ():
    assert not np.array_equal(drive_world(1, 0, 5, "raw").camera_poses, drive_world(1, 0, 5, "odometry").camera_poses)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_nothing_comes_too_close_to_the_cameras(seed):
    w = drive_world(seed, 0, 60)
    left = w.camera_poses[:, :3, 3]
    centres = np.concatenate([left, left + 0.54 * w.camera_poses[:, :3, 0]])
    assert clearance(w.bodies[0].primitives, np.eye(4)[None], centres[None])[1:].min() >= CLEARANCE
    per_frame = centres.reshape(2, 60, 3).transpose(1, 0, 2)
    for body in w.bodies[1:]:
        assert clearance(body.primitives, body_trajectory(body, 60), per_frame).min() >= MOVER_CLEARANCE
    assert len(w.bodies) > 3


@pytest.mark.parametrize("seed", range(4))
def test_speed_profile_is_smooth_and_bounded(seed):
    v = speed_profile(np.random.default_rng(seed), 400)
    assert v.min() >= 0 and v.max() <= SPEED_RANGE[1]
    assert np.abs(np.diff(v)).max() <= MAX_ACCEL + 1e-12


def test_drives_stop_occasionally():
    stops = [speed_profile(np.random.default_rng(s), 300).min() == 0 for s in range(12)]
    assert 0 < sum(stops) < len(stops)


def test_ego_keeps_its_lane_with_small_yaw_and_pitch():
    poses = ego_trajectory(np.random.default_rng(5), 300, lane_x=2.0)
    assert np.abs(poses[:, 0, 3] - 2.0).max() < 1.0
    forward = poses[:, :3, 2]
    assert np.abs(np.arcsin(forward[:, 0])).max() < 0.08  # yaw
    assert np.abs(np.arcsin(forward[:, 1])).max() < 0.02  # pitch
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    assert steps.max() <= SPEED_RANGE[1] + 0.01


@pytest.mark.parametrize("seed", range(4))
def test_speed_profile_keeps_to_a_given_range(seed):
    v = speed_profile(np.random.default_rng(seed), 400, (2.0, 3.0))
    moving = v[v > 0]
    assert moving.max() <= 3.0 and np.abs(np.diff(v)).max() <= MAX_ACCEL + 1e-12
    assert np.median(moving) > 2.0  # cruising in the range, not on the way to it


def test_the_default_speed_range_draws_what_it_always_drew():
    """Values of the speed profile before it took a range (commit 4337e60), seed 3."""
    v = speed_profile(np.random.default_rng(3), 200)
    np.testing.assert_allclose(v[[0, 50, 100, 199]],
                               [0.5841726079153196, 1.4681523297196952, 0.738439759262119, 0.9727909497116047],
                               rtol=0, atol=1e-15)
