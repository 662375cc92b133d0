"""Numpy SE3: golden values, round trips, Taylor branches, trajectories, bad shapes."""

import numpy as np
import pytest

from emr_infer.geometry import se3


def random_twists(n, seed, max_angle=3.0):
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    phi = axis * rng.uniform(0, max_angle, size=(n, 1))
    return np.concatenate([rng.normal(size=(n, 3)), phi], axis=1)


def test_skew_is_cross_product():
    v, w = np.array([1.0, 2.0, 3.0]), np.array([-4.0, 0.5, 2.0])
    np.testing.assert_allclose(se3.skew(v) @ w, np.cross(v, w))


def test_so3_exp_golden_quarter_turn_about_z():
    R = se3.so3_exp([0.0, 0.0, np.pi / 2])
    np.testing.assert_allclose(R, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)


def test_se3_exp_golden_translation_uses_v_matrix():
    # Rotation pi/2 about z with tau = (1, 0, 0): t = V tau, V = I + b W + c W^2 with
    # b = (1 - cos t)/t^2 = 4/pi^2, c = (t - sin t)/t^3 = (pi/2 - 1) 8 / pi^3.
    T = se3.se3_exp([1.0, 0.0, 0.0, 0.0, 0.0, np.pi / 2])
    b, c = 4 / np.pi**2, (np.pi / 2 - 1) * 8 / np.pi**3
    theta = np.pi / 2
    expected_t = [1 - c * theta**2, b * theta, 0.0]
    np.testing.assert_allclose(T[:3, 3], expected_t, atol=1e-15)


@pytest.mark.parametrize("max_angle", [1e-9, 1e-4, 0.5, 3.1])
def test_exp_log_round_trip(max_angle):
    xi = random_twists(64, seed=1, max_angle=max_angle)
    np.testing.assert_allclose(se3.se3_log(se3.se3_exp(xi)), xi, atol=1e-10)


def test_log_exp_round_trip_on_matrices():
    T = se3.se3_exp(random_twists(32, seed=2))
    np.testing.assert_allclose(se3.se3_exp(se3.se3_log(T)), T, atol=1e-10)


def test_log_translation_is_not_t():
    T = se3.se3_exp([0.3, -0.2, 1.0, 0.1, 0.4, -0.2])
    xi = se3.se3_log(T)
    assert not np.allclose(xi[:3], T[:3, 3])
    np.testing.assert_allclose(xi, [0.3, -0.2, 1.0, 0.1, 0.4, -0.2], atol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-6, 0.999e-3, 1.001e-3])
def test_taylor_branch_is_continuous(angle):
    xi = np.array([0.5, -1.0, 2.0, angle, 0.0, 0.0])
    T = se3.se3_exp(xi)
    assert np.all(np.isfinite(T))
    # Compare with a direct series sum of the matrix exponential of the 4x4 twist matrix.
    A = np.zeros((4, 4))
    A[:3, :3] = se3.skew(xi[3:])
    A[:3, 3] = xi[:3]
    expm, term = np.eye(4), np.eye(4)
    for k in range(1, 30):
        term = term @ A / k
        expm = expm + term
    np.testing.assert_allclose(T, expm, atol=1e-13)
    np.testing.assert_allclose(se3.se3_log(T), xi, atol=1e-12)


def test_log_at_pi_rotation():
    xi = np.array([0.0, 0.0, 0.0, np.pi, 0.0, 0.0])
    np.testing.assert_allclose(np.abs(se3.se3_log(se3.se3_exp(xi))[3]), np.pi, atol=1e-7)


@pytest.mark.parametrize("axis", range(3))
@pytest.mark.parametrize("angle", [0.3, 3.0])
def test_quaternion_golden_on_every_branch(axis, angle):
    """A rotation by ``angle`` about a coordinate axis is (sin(angle/2) e_axis, cos(angle/2)):
    at 0.3 rad Shepperd's method takes the trace branch, at 3.0 rad the axis's own branch."""
    phi = np.zeros(3)
    phi[axis] = angle
    expected = np.zeros(4)
    expected[axis], expected[3] = np.sin(angle / 2), np.cos(angle / 2)
    np.testing.assert_allclose(se3._rotation_to_quaternion(se3.so3_exp(phi)), expected, atol=1e-15)


def test_log_of_a_field_is_the_log_of_each_transform():
    """Leading axes (a (3, 5) field) come back in place: each entry as if logged alone."""
    xi = random_twists(15, seed=7).reshape(3, 5, 6)
    field = se3.se3_exp(xi)
    logged = se3.se3_log(field)
    assert logged.shape == (3, 5, 6)
    for i, j in np.ndindex(3, 5):
        np.testing.assert_array_equal(logged[i, j], se3.se3_log(field[i, j]))
    np.testing.assert_allclose(logged, xi, atol=1e-10)


def test_inverse_and_compose():
    T = se3.se3_exp(random_twists(16, seed=3))
    np.testing.assert_allclose(se3.se3_compose(T, se3.se3_inverse(T)), np.broadcast_to(np.eye(4), T.shape), atol=1e-12)


def test_act_matches_matrix_product():
    T = se3.se3_exp(random_twists(8, seed=4))
    X = np.random.default_rng(4).normal(size=(8, 3))
    Xh = np.concatenate([X, np.ones((8, 1))], axis=1)
    np.testing.assert_allclose(se3.se3_act(T, X), (T @ Xh[..., None])[:, :3, 0], atol=1e-12)


def test_act_broadcasts_one_transform_over_a_field():
    T = se3.se3_exp([1.0, 2.0, 3.0, 0.0, 0.0, 0.0])
    X = np.zeros((5, 7, 3))
    np.testing.assert_allclose(se3.se3_act(T, X), np.broadcast_to([1.0, 2.0, 3.0], (5, 7, 3)))


def test_3x4_round_trip():
    T = se3.se3_exp(random_twists(4, seed=5))
    np.testing.assert_array_equal(se3.from_3x4(se3.to_3x4(T)), T)


def test_weighted_mean_of_constant_field_is_that_transform():
    T = se3.se3_exp([0.1, 0.0, 0.9, 0.0, 0.02, 0.0])
    field = np.broadcast_to(T, (6, 8, 4, 4))
    np.testing.assert_allclose(se3.se3_weighted_mean(field, np.full((6, 8), 0.7)), T, atol=1e-6)


def test_weighted_mean_selects_masked_region():
    static = se3.se3_exp([0.0, 0.0, 1.0, 0.0, 0.01, 0.0])
    moving = se3.se3_exp([2.0, 0.0, -1.0, 0.0, 0.3, 0.0])
    field = np.stack([static] * 3 + [moving] * 2)
    w = np.array([1.0, 1.0, 1.0, 0.0, 0.0])
    np.testing.assert_allclose(se3.se3_weighted_mean(field, w, eps=0.0), static, atol=1e-12)


def test_weighted_mean_is_mean_of_twists():
    xi = np.array([[1.0, 0, 0, 0, 0, 0], [3.0, 0, 0, 0, 0, 0]])
    mean = se3.se3_weighted_mean(se3.se3_exp(xi), np.array([1.0, 3.0]), eps=0.0)
    np.testing.assert_allclose(mean[:3, 3], [2.5, 0, 0], atol=1e-12)


def test_chain_trajectory_forward_motion():
    # The camera moves 1 m forward each frame: static points come 1 m closer, T_ego = (0,0,-1).
    T_ego = np.broadcast_to(se3.from_rt(np.eye(3), np.array([0.0, 0.0, -1.0])), (3, 4, 4))
    poses = se3.chain_trajectory(T_ego)
    np.testing.assert_allclose(poses[:, 2, 3], [0.0, 1.0, 2.0, 3.0])


def test_chain_and_relative_motions_are_inverse():
    T_ego = se3.se3_exp(random_twists(5, seed=6))
    start = se3.se3_exp(random_twists(1, seed=7))[0]
    poses = se3.chain_trajectory(T_ego, start=start)
    np.testing.assert_allclose(poses[0], start)
    np.testing.assert_allclose(se3.relative_motions(poses), T_ego, atol=1e-10)


@pytest.mark.parametrize("fn, arg", [
    (se3.se3_exp, np.zeros(5)),
    (se3.se3_log, np.eye(3)),
    (se3.so3_exp, np.zeros((2, 4))),
    (se3.se3_act, None),
    (se3.from_3x4, np.zeros((4, 4))),
])
def test_bad_shapes_raise(fn, arg):
    with pytest.raises(ValueError):
        fn(np.eye(4), np.zeros(2)) if arg is None else fn(arg)


def test_weighted_mean_rejects_mismatched_weights():
    with pytest.raises(ValueError):
        se3.se3_weighted_mean(np.broadcast_to(np.eye(4), (3, 4, 4)), np.ones(4))
