"""Ego-motion aggregation: constant fields, static-region masks, the numpy weighted mean."""

import numpy as np
import torch

from emr_infer.geometry.se3 import se3_weighted_mean
from models_src.geometry import se3
from models_src.geometry.ego import aggregate_ego_motion, mean_twist
from tests.models_src.geometry.helpers import random_twists

#: The eps in the denominator shrinks the mean twist by eps / sum(M) (about 3e-8 here).
TOL = 1e-7
STATIC = torch.tensor([0.1, -0.05, 0.9, 0.01, -0.02, 0.005], dtype=torch.float64)
MOVING = torch.tensor([-0.5, 0.2, 1.5, 0.0, 0.3, -0.1], dtype=torch.float64)


def test_constant_field_returns_its_transform():
    transform = se3.se3_exp(STATIC)
    field = transform.expand(2, 6, 8, 4, 4)
    mask = torch.rand(2, 6, 8, dtype=torch.float64) + 0.1
    torch.testing.assert_close(aggregate_ego_motion(field, mask), transform.expand(2, 4, 4), atol=TOL, rtol=0)


def test_static_region_mask_returns_the_static_motion():
    field = se3.se3_exp(STATIC).repeat(1, 6, 8, 1, 1)
    field[:, 2:5, 3:7] = se3.se3_exp(MOVING)  # a moving object
    mask = torch.ones(1, 6, 8, dtype=torch.float64)
    mask[:, 2:5, 3:7] = 0.0
    torch.testing.assert_close(aggregate_ego_motion(field, mask)[0], se3.se3_exp(STATIC), atol=TOL, rtol=0)
    # Weighting everything instead gives neither motion.
    everything = aggregate_ego_motion(field, torch.ones(1, 6, 8, dtype=torch.float64))[0]
    assert (everything - se3.se3_exp(STATIC)).abs().max() > 0.05


def test_matches_numpy_weighted_mean():
    field = se3.se3_exp(random_twists(48, seed=1, max_angle=0.5)).reshape(1, 6, 8, 4, 4)
    weights = torch.rand(1, 6, 8, dtype=torch.float64)
    expected = se3_weighted_mean(field.reshape(48, 4, 4).numpy(), weights.reshape(48).numpy())
    np.testing.assert_allclose(aggregate_ego_motion(field, weights)[0].numpy(), expected, atol=1e-12)


def test_empty_mask_gives_identity_and_finite_gradients():
    field = se3.se3_exp(random_twists(12, seed=2)).reshape(1, 3, 4, 4, 4)
    mask = torch.zeros(1, 3, 4, dtype=torch.float64, requires_grad=True)
    ego = aggregate_ego_motion(field, mask)
    torch.testing.assert_close(ego[0], torch.eye(4, dtype=torch.float64))
    ego.sum().backward()
    assert torch.isfinite(mask.grad).all()


def test_mean_twist_golden_weighted_mean():
    twist = torch.zeros(1, 1, 2, 6, dtype=torch.float64)
    twist[0, 0, 0, 2], twist[0, 0, 1, 2] = 1.0, 4.0
    weights = torch.tensor([[[3.0, 1.0]]], dtype=torch.float64)
    # (3 * 1 + 1 * 4) / (4 + eps) = 1.75
    torch.testing.assert_close(mean_twist(twist, weights, eps=0.0)[0, 2], torch.tensor(1.75, dtype=torch.float64))


def test_aggregate_is_exp_of_the_mean_twist_of_the_log_field():
    twists = random_twists(48, seed=3, max_angle=0.5).reshape(1, 6, 8, 6)
    weights = torch.rand(1, 6, 8, dtype=torch.float64)
    torch.testing.assert_close(aggregate_ego_motion(se3.se3_exp(twists), weights),
                               se3.se3_exp(mean_twist(twists, weights)), atol=1e-12, rtol=0)
