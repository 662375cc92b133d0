"""Torch SE3: golden values, round trips, Taylor branches, gradients, numpy agreement."""

import math

import numpy as np
import pytest
import torch

from emr_infer.geometry import se3 as np_se3
from models_src.geometry import se3
from tests.models_src.geometry.helpers import random_twists, twists_at_angle

#: Rotation angles that exercise every branch: zero, inside and just outside the Taylor
#: threshold, moderate, large, and close to pi (where Log switches its atan form).
ANGLES = [0.0, 1e-7, 0.999e-3, 1.001e-3, 0.3, 2.0, 3.0, math.pi - 1e-4]


def test_skew_is_cross_product():
    v = torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)
    x = torch.tensor([-4.0, 0.5, 2.0], dtype=torch.float64)
    torch.testing.assert_close(se3.skew(v) @ x, torch.linalg.cross(v, x))


def test_so3_exp_golden_quarter_turn_about_z():
    rot = se3.so3_exp(torch.tensor([0.0, 0.0, math.pi / 2], dtype=torch.float64))
    expected = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    torch.testing.assert_close(rot, expected, atol=1e-15, rtol=0)


def test_se3_exp_golden_translation_goes_through_v():
    # phi = pi/2 about z, tau = (1, 0, 0): t = V tau with V = I + b W + c W^2,
    # b = (1 - cos)/t^2 = 4/pi^2, c = (t - sin)/t^3 = 8 (pi/2 - 1)/pi^3, W^2 e_x = -t^2 e_x.
    transform = se3.se3_exp(torch.tensor([1.0, 0.0, 0.0, 0.0, 0.0, math.pi / 2], dtype=torch.float64))
    b, c = 4 / math.pi**2, 8 * (math.pi / 2 - 1) / math.pi**3
    expected = torch.tensor([1 - c * (math.pi / 2) ** 2, b * math.pi / 2, 0.0], dtype=torch.float64)
    torch.testing.assert_close(transform[:3, 3], expected, atol=1e-15, rtol=0)
    torch.testing.assert_close(transform[3], torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64))


def test_se3_log_golden_pure_translation():
    transform = torch.eye(4, dtype=torch.float64)
    transform[:3, 3] = torch.tensor([0.5, -2.0, 3.0], dtype=torch.float64)
    torch.testing.assert_close(se3.se3_log(transform), torch.tensor([0.5, -2.0, 3.0, 0, 0, 0], dtype=torch.float64))


@pytest.mark.parametrize("angle", ANGLES)
def test_exp_log_round_trip(angle):
    xi = twists_at_angle(32, seed=1, angle=angle)
    torch.testing.assert_close(se3.se3_log(se3.se3_exp(xi)), xi, atol=1e-9, rtol=0)


@pytest.mark.parametrize("angle", ANGLES)
def test_exp_is_rigid(angle):
    rot = se3.se3_exp(twists_at_angle(32, seed=2, angle=angle))[:, :3, :3]
    torch.testing.assert_close(rot.transpose(1, 2) @ rot, torch.eye(3, dtype=torch.float64).expand(32, 3, 3))
    torch.testing.assert_close(torch.linalg.det(rot), torch.ones(32, dtype=torch.float64))


def test_log_at_pi_gives_angle_pi():
    rot = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64))  # pi about x
    torch.testing.assert_close(se3.so3_log(rot).abs(), torch.tensor([math.pi, 0.0, 0.0], dtype=torch.float64))


def test_log_exp_round_trip_float32():
    xi = random_twists(256, seed=3, max_angle=3.0, dtype=torch.float32)
    torch.testing.assert_close(se3.se3_log(se3.se3_exp(xi)), xi, atol=5e-5, rtol=0)


@pytest.mark.parametrize("angle", [0.0, 1e-5, 0.5, 3.0, math.pi - 1e-3])
def test_exp_gradcheck(angle):
    xi = twists_at_angle(3, seed=4, angle=angle).requires_grad_()
    assert torch.autograd.gradcheck(se3.se3_exp, (xi,))


@pytest.mark.parametrize("angle", [0.0, 1e-5, 0.5, 3.0, math.pi - 1e-3])
def test_log_gradcheck(angle):
    # Perturbs all 16 matrix entries, so also off the manifold: Log must stay smooth there.
    transform = se3.se3_exp(twists_at_angle(3, seed=5, angle=angle)).requires_grad_()
    assert torch.autograd.gradcheck(se3.se3_log, (transform,))


@pytest.mark.parametrize("fn", [se3.se3_exp, lambda x: se3.se3_log(se3.se3_exp(x))], ids=["exp", "log_exp"])
def test_gradients_finite_at_zero_rotation_float32(fn):
    xi = torch.zeros(4, 6, requires_grad=True)
    fn(xi).square().sum().backward()
    assert torch.isfinite(xi.grad).all()


def test_log_of_identity_has_finite_unit_gradient():
    transform = torch.eye(4).repeat(2, 1, 1).requires_grad_()
    se3.se3_log(transform)[:, 3].sum().backward()  # phi_x ~ (R21 - R12) / 2
    assert torch.isfinite(transform.grad).all()
    torch.testing.assert_close(transform.grad[0, 2, 1], torch.tensor(0.5))
    torch.testing.assert_close(transform.grad[0, 1, 2], torch.tensor(-0.5))


def test_inverse_composes_to_identity():
    transform = se3.se3_exp(random_twists(16, seed=6))
    eye = torch.eye(4, dtype=torch.float64).expand(16, 4, 4)
    torch.testing.assert_close(se3.se3_inverse(transform) @ transform, eye)
    torch.testing.assert_close(transform @ se3.se3_inverse(transform), eye)


def test_act_matches_homogeneous_product():
    transform = se3.se3_exp(random_twists(16, seed=7))
    points = torch.randn(16, 3, dtype=torch.float64)
    homogeneous = transform @ torch.cat([points, torch.ones(16, 1, dtype=torch.float64)], -1)[..., None]
    torch.testing.assert_close(se3.se3_act(transform, points), homogeneous[:, :3, 0])


@pytest.mark.parametrize("points_shape", [(3, 5, 7, 3), (3, 1, 1, 3), (3, 11, 3)])
def test_act_of_one_transform_per_sample_equals_the_broadcast_product(points_shape):
    transform = se3.se3_exp(random_twists(3, seed=15))
    lead = (3,) + (1,) * (len(points_shape) - 2)
    points = torch.randn(points_shape, dtype=torch.float64)
    expected = (transform.reshape(*lead, 4, 4)[..., :3, :3] @ points[..., None])[..., 0] \
        + transform.reshape(*lead, 4, 4)[..., :3, 3]
    torch.testing.assert_close(se3.se3_act(transform.reshape(*lead, 4, 4), points), expected)


def test_adjoint_conjugates_exp():
    transform = se3.se3_exp(random_twists(8, seed=8))
    xi = random_twists(8, seed=9, max_angle=1.0)
    lhs = transform @ se3.se3_exp(xi) @ se3.se3_inverse(transform)
    rhs = se3.se3_exp((se3.se3_adjoint(transform) @ xi[..., None])[..., 0])
    torch.testing.assert_close(lhs, rhs)


def test_left_perturbation_derivative_of_act():
    # d/dxi (Exp(xi) p) at 0 is [I | -[p]x]: the convention the Dense-SE3 Jacobians rest on.
    point = torch.tensor([0.3, -1.2, 4.0], dtype=torch.float64)
    jac = torch.autograd.functional.jacobian(lambda x: se3.se3_act(se3.se3_exp(x), point),
                                             torch.zeros(6, dtype=torch.float64))
    expected = torch.cat([torch.eye(3, dtype=torch.float64), -se3.skew(point)], 1)
    torch.testing.assert_close(jac, expected)


@pytest.mark.parametrize("angle", ANGLES)
def test_exp_act_equals_act_of_exp(angle):
    xi = twists_at_angle(32, seed=12, angle=angle)
    points = torch.randn(32, 3, dtype=torch.float64)
    torch.testing.assert_close(se3.se3_exp_act(xi, points), se3.se3_act(se3.se3_exp(xi), points),
                               atol=1e-12, rtol=0)


def test_exp_act_golden_quarter_turn_then_translation():
    # R = Rz(pi/2), tau = (1, 0, 0): t = V tau = (2/pi, 2/pi, 0); R (1, 0, 0) = (0, 1, 0).
    xi = torch.tensor([1.0, 0.0, 0.0, 0.0, 0.0, math.pi / 2], dtype=torch.float64)
    moved = se3.se3_exp_act(xi, torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64))
    torch.testing.assert_close(moved, torch.tensor([2 / math.pi, 1 + 2 / math.pi, 0.0], dtype=torch.float64))


@pytest.mark.parametrize("angle", [0.0, 1e-5, 0.5, 3.0])
def test_exp_act_gradients_equal_those_of_act_of_exp(angle):
    xi = twists_at_angle(8, seed=13, angle=angle).requires_grad_()
    points = torch.randn(8, 3, dtype=torch.float64, requires_grad=True)
    weights = torch.randn(8, 3, dtype=torch.float64)
    fast = torch.autograd.grad((se3.se3_exp_act(xi, points) * weights).sum(), (xi, points))
    slow = torch.autograd.grad((se3.se3_act(se3.se3_exp(xi), points) * weights).sum(), (xi, points))
    for a, b in zip(fast, slow):
        torch.testing.assert_close(a, b, atol=1e-10, rtol=0)
        assert torch.isfinite(a).all()


def test_exp_act_broadcasts_points_against_twists():
    xi = random_twists(1, seed=14).reshape(1, 1, 6)
    points = torch.randn(5, 7, 3, dtype=torch.float64)
    torch.testing.assert_close(se3.se3_exp_act(xi, points), se3.se3_act(se3.se3_exp(xi), points))


@pytest.mark.parametrize("max_angle", [1e-6, 1.0, 3.1])
def test_agrees_with_numpy_exp_log(max_angle):
    xi = random_twists(64, seed=10, max_angle=max_angle)
    transform = se3.se3_exp(xi)
    np.testing.assert_allclose(transform.numpy(), np_se3.se3_exp(xi.numpy()), atol=1e-12)
    np.testing.assert_allclose(se3.se3_log(transform).numpy(), np_se3.se3_log(transform.numpy()), atol=1e-10)


def test_agrees_with_numpy_so3_inverse_act():
    xi = random_twists(64, seed=11)
    transform = se3.se3_exp(xi)
    points = torch.randn(64, 3, dtype=torch.float64)
    np.testing.assert_allclose(se3.so3_exp(xi[:, 3:]).numpy(), np_se3.so3_exp(xi[:, 3:].numpy()), atol=1e-12)
    np.testing.assert_allclose(se3.se3_inverse(transform).numpy(), np_se3.se3_inverse(transform.numpy()), atol=1e-12)
    np.testing.assert_allclose(se3.se3_act(transform, points).numpy(),
                               np_se3.se3_act(transform.numpy(), points.numpy()), atol=1e-12)


@pytest.mark.parametrize(("fn", "shape"), [
    (se3.se3_exp, (4, 3)), (se3.se3_log, (4, 3, 4)), (se3.so3_exp, (6,)), (se3.so3_log, (4, 4)),
    (lambda t: se3.se3_act(t, torch.zeros(3)), (3, 4)),
    (lambda t: se3.se3_exp_act(t, torch.zeros(3)), (4, 5)),
], ids=["se3_exp", "se3_log", "so3_exp", "so3_log", "se3_act", "se3_exp_act"])
def test_bad_shapes_raise(fn, shape):
    with pytest.raises(ValueError, match="must have shape"):
        fn(torch.zeros(shape))
