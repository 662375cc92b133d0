"""Supervised terms: hand-checkable values, masks, the sequence weights, finite gradients."""

from __future__ import annotations

import math

import pytest
import torch

from models_src.geometry.se3 import se3_exp
from models_src.losses import supervised as sup


def _rz(angle: float) -> torch.Tensor:
    """A rotation of ``angle`` radians about z as a (4, 4) float64 transform."""
    return se3_exp(torch.tensor([0.0, 0.0, 0.0, 0.0, 0.0, angle], dtype=torch.float64))


def test_sequence_weights_are_gamma_powers_ending_in_1():
    assert sup.sequence_weights(3, 0.8) == pytest.approx([0.64, 0.8, 1.0])
    with pytest.raises(ValueError):
        sup.sequence_weights(0, 0.8)


def test_masked_mean_keeps_the_weighted_pixels_and_is_0_without_any():
    value = torch.tensor([[1.0, 2.0, 3.0, 4.0]])
    assert float(sup.masked_mean(value, torch.tensor([[1.0, 0.0, 1.0, 0.0]]))) == 2.0
    assert float(sup.masked_mean(value, torch.zeros(1, 4))) == 0.0


def test_target_disparity_is_fx_b_over_z_clamped_to_the_bins_and_sky_is_the_smallest_bin():
    bins = torch.tensor([1.0, 2.0, 4.0, 8.0])
    depth = torch.tensor([[[10.0, 0.0, 1.0, 100.0]]])  # d = 5, sky, 50 -> 8, 0.5 -> 1
    target = sup.target_disparity(depth, torch.tensor([100.0]), torch.tensor([0.5]), bins)
    assert target.tolist() == [[[5.0, 1.0, 8.0, 1.0]]]


def test_two_bin_target_is_linear_in_disparity():
    bins = torch.tensor([1.0, 2.0, 4.0, 8.0])
    k, upper = sup.two_bin_target(torch.tensor([3.0, 8.0, 1.0, 2.0]), bins)
    assert k.tolist() == [1, 2, 0, 1] and upper.tolist() == [0.5, 1.0, 0.0, 0.0]
    # the target's expectation is the disparity itself
    expected = (1 - upper) * bins[k] + upper * bins[k + 1]
    assert expected.tolist() == [3.0, 8.0, 1.0, 2.0]


def test_bin_cross_entropy_of_uniform_logits_is_log_k_and_of_the_target_its_entropy():
    bins = torch.tensor([1.0, 2.0, 4.0, 8.0])
    target = torch.full((1, 1, 1), 3.0)  # half bin 1, half bin 2
    weight = torch.ones(1, 1, 1)
    uniform = torch.zeros(1, 4, 1, 1)
    assert float(sup.disparity_bin_ce(uniform, target, bins, weight)) == pytest.approx(math.log(4))
    matched = torch.log(torch.tensor([1e-12, 0.5, 0.5, 1e-12])).reshape(1, 4, 1, 1)
    assert float(sup.disparity_bin_ce(matched, target, bins, weight)) == pytest.approx(math.log(2))


def test_disparity_l1_is_the_mean_absolute_pixel_error():
    weight = torch.tensor([[[1.0, 1.0, 0.0]]])
    value = sup.disparity_l1(torch.tensor([[[1.0, 5.0, 100.0]]]), torch.tensor([[[2.0, 2.0, 0.0]]]), weight)
    assert float(value) == 2.0


def test_flow_sequence_loss_weights_iterations_and_skips_invalid_and_huge_flows():
    target = torch.zeros(1, 2, 1, 3)
    target[0, 0, 0, 2] = 500.0  # longer than MAX_FLOW: not supervised
    valid = torch.tensor([[[True, False, True]]])
    flows = [target + 1.0, target + 2.0]
    flows[1][0, :, 0, 1] = 1e6  # invalid pixel: ignored
    assert float(sup.flow_sequence_loss(flows, target, valid, gamma=0.5)) == pytest.approx(0.5 * 1 + 2)


def test_mover_weight_multiplies_only_the_moving_pixels():
    weight = torch.tensor([[[1.0, 1.0, 0.0]]])
    static = torch.tensor([[[True, False, False]]])
    assert sup.mover_weight(weight, static, 4.0).tolist() == [[[1.0, 4.0, 0.0]]]


def test_flow_sequence_loss_weighted_mean_of_the_valid_pixels():
    target = torch.zeros(1, 2, 1, 3)
    flow = target.clone()
    flow[0, :, 0, 0], flow[0, :, 0, 1], flow[0, :, 0, 2] = 1.0, 3.0, 100.0
    valid = torch.tensor([[[True, True, False]]])
    weight = torch.tensor([[[1.0, 3.0, 5.0]]])  # pixel 2 is invalid: its weight does not count
    plain = sup.flow_sequence_loss([flow], target, valid, gamma=0.8)
    weighted = sup.flow_sequence_loss([flow], target, valid, gamma=0.8, weight=weight)
    assert float(plain) == pytest.approx(2.0)
    assert float(weighted) == pytest.approx((1 * 1 + 3 * 3) / 4)


def test_relative_motion_error_splits_translation_and_rotation():
    gt = _rz(0.3)
    gt[:3, 3] = torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)
    shifted = gt.clone()
    shifted[:3, 3] += gt[:3, :3] @ torch.tensor([0.3, 0.0, 0.4], dtype=torch.float64)
    t, r = sup.relative_motion_error(shifted, gt)
    assert float(t) == pytest.approx(0.5, abs=1e-6) and float(r) == pytest.approx(0.0, abs=1e-6)
    t, r = sup.relative_motion_error(gt @ _rz(0.1), gt)
    assert float(t) == pytest.approx(0.0, abs=1e-6) and float(r) == pytest.approx(0.1, abs=1e-6)


def test_twist_field_loss_is_the_weighted_per_pixel_error_with_a_gradient_at_0():
    target = torch.zeros(1, 6, 2, 2, dtype=torch.float64)
    off = torch.zeros(1, 2, 2, 6, dtype=torch.float64)
    off[..., 0], off[..., 2] = 0.3, 0.4
    exact = target.permute(0, 2, 3, 1).clone().requires_grad_(True)
    t, r = sup.twist_field_loss([off, exact], target, torch.ones(1, 2, 2), gamma=0.8)
    assert float(t.detach()) == pytest.approx(0.4, abs=1e-6) and float(r.detach()) == pytest.approx(0.0, abs=1e-6)
    (t + r).backward()
    assert torch.isfinite(exact.grad).all()


def test_ego_motion_loss_ignores_samples_without_ground_truth():
    gt = torch.stack([torch.eye(4, dtype=torch.float64)] * 2)
    pred = gt.clone()
    pred[0, 0, 3] = 0.6
    pred[1, 0, 3] = 50.0  # no ground truth for sample 1
    t, r = sup.ego_motion_loss([pred], gt, torch.tensor([True, False]), gamma=0.8)
    assert float(t) == pytest.approx(0.6, abs=1e-6) and float(r) == pytest.approx(0.0, abs=1e-6)


def test_rigidity_bce_values():
    static = torch.tensor([[[True, False]]])
    weight = torch.ones(1, 1, 2)
    half = torch.full((1, 1, 2), 0.5)
    assert float(sup.rigidity_bce([half], static, weight, 0.8)) == pytest.approx(math.log(2))
    sure = torch.tensor([[[0.9, 0.2]]])
    expected = -(math.log(0.9) + math.log(0.8)) / 2
    assert float(sup.rigidity_bce([half, sure], static, weight, 0.8)) == pytest.approx(
        0.8 * math.log(2) + expected)


def test_pixels_without_a_depth_target_do_not_count_in_the_supervised_depth_loss():
    from models_src.losses.config import LossConfig
    from models_src.nets.depth import DepthVolume
    from models_src.train.objective import supervised_depth_loss

    bins = torch.linspace(1.0, 40.0, 8)
    logits = torch.zeros(2, 8, 2, 3)
    logits[:, 3] = 2.0
    prob = logits.softmax(1)
    volume = DepthVolume(logits, prob, (prob * bins[None, :, None, None]).sum(1))
    depth = torch.full((1, 2, 3), 5.0)
    batch = {"gt_depth1": depth, "gt_depth2": depth.clone(), "intrinsics": torch.tensor([[100.0, 100.0, 1.0, 1.0]]),
             "baseline": torch.tensor([0.5]), "has_gt": torch.tensor([True])}
    base = supervised_depth_loss((volume,), bins, batch, LossConfig()).terms["sup_disp"]
    # The target disparity is 100 * 0.5 / 5 = 10 px on every pixel; marking frame t+1's pixel
    # (0, 0) as "no target" and giving it a wild depth changes nothing, giving it 2 m does.
    batch["gt_depth2"][0, 0, 0] = -1.0
    assert supervised_depth_loss((volume,), bins, batch, LossConfig()).terms["sup_disp"] == pytest.approx(float(base))
    batch["gt_depth2"][0, 0, 0] = 2.0
    assert supervised_depth_loss((volume,), bins, batch, LossConfig()).terms["sup_disp"] != pytest.approx(float(base))
