"""The training objective: which parameters each stage trains, gradient detachment, finite terms."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from torch.utils.data import default_collate

from models_src.build import build_model
from models_src.geometry.projective import backproject
from models_src.geometry.se3 import se3_exp_act
from models_src.losses.config import LossConfig
from models_src.losses.emr import ITERATION_TERMS, identity_error, iteration_terms, term_weights
from models_src.model import IterationEstimate
from models_src.train.data import build_dataset
from models_src.train.objective import (TENSOR_KEYS, TrainingObjective, iteration_outputs,
                                        supervised_motion_loss, temporal_inputs)
from tests.models_src.train.helpers import tiny_config, tiny_model


@pytest.fixture(scope="module")
def batch(raw_root):
    dataset = build_dataset(tiny_config(raw_root).data, seed=0)
    collated = default_collate([dataset[0]])
    return {k: collated[k] for k in TENSOR_KEYS}


def _grads(module: torch.nn.Module) -> list[torch.Tensor | None]:
    return [p.grad for p in module.parameters()]


def _model(seed: int = 0):
    torch.manual_seed(seed)
    return build_model(tiny_model()).train()


def test_stage1_trains_only_the_depth_network(batch):
    model = _model()
    total, terms = TrainingObjective(model, LossConfig(), 2)(batch, 1)
    total.backward()
    names = {"d", "d_smooth", "d_raw", "d_smooth_raw", "s_d"}
    assert torch.isfinite(total) and set(terms) == names | {f"w_{n}" for n in names}
    assert float(sum(terms[f"w_{n}"] for n in names)) == pytest.approx(total.item(), rel=1e-5)
    assert all(g is not None for g in _grads(model.depth_net))
    assert all(g is None for g in _grads(model.update_block) + _grads(model.fnet))


def test_stage2_gives_every_term_and_finite_gradients(batch):
    model = _model()
    total, terms = TrainingObjective(model, LossConfig(), 2)(batch, 2)
    total.backward()
    assert set(ITERATION_TERMS) | {"d", "d_raw"} <= set(terms)
    weighted = [v for k, v in terms.items() if k.startswith("w_")]
    assert float(sum(weighted)) == pytest.approx(total.item(), rel=1e-5)
    assert all(torch.isfinite(v) for v in terms.values())
    grads = [g for g in _grads(model) if g is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    assert _grads(model.update_block)[0] is not None


@pytest.mark.parametrize("gd, expect_zero", [(True, True), (False, False)])
def test_intermediate_iteration_loss_reaches_the_depth_network_only_without_gd(batch, gd, expect_zero):
    """GD: the depth network gets no gradient from the losses of iterations i < N."""
    cfg = LossConfig(gd=gd)
    model = _model()
    out = model(batch["left1"], batch["left2"], batch["intrinsics"], batch["baseline"], 2,
                train_mode=True, with_backward=True, gradient_detach=gd)
    estimates = iteration_outputs(out.iterations, out.backward[0].iterations, cfg)
    terms = iteration_terms(temporal_inputs(out, batch), estimates[0], cfg, final=False)
    weights = term_weights(cfg)
    sum(weights[name] * terms[name] for name in ITERATION_TERMS).backward()
    grads = [g for g in _grads(model.depth_net) if g is not None]
    magnitude = sum(float(g.abs().sum()) for g in grads)
    assert (magnitude == 0.0) == expect_zero
    assert any(g is not None and g.abs().sum() > 0 for g in _grads(model.update_block))


def _estimate(twist: torch.Tensor, depth: torch.Tensor) -> IterationEstimate:
    """The estimate the model builds from a twist field on ``depth`` (flow left at zero)."""
    intrinsics = torch.tensor([[10.0, 10.0, 3.5, 3.5]])
    moved = se3_exp_act(twist, backproject(depth, intrinsics))
    return IterationEstimate(twist, torch.zeros(1, 8, 8, 2), moved, torch.ones(1, 8, 8),
                             torch.eye(4)[None])


def test_depth1_bar_of_the_identity_field_is_depth1():
    depth = torch.full((1, 8, 8), 5.0)
    depth[0, 2, 3] = 9.0
    estimate = _estimate(torch.zeros(1, 8, 8, 6), depth)
    (out,) = iteration_outputs((estimate,), (estimate,), LossConfig())
    assert torch.allclose(out.depth1_bar[:, 0], depth)
    assert out.flow.shape == (1, 2, 8, 8) and out.log_field.abs().max() < 1e-6


def test_depth1_bar_of_a_forward_translation_adds_its_z():
    depth = torch.full((1, 8, 8), 5.0)
    twist = torch.zeros(1, 8, 8, 6)
    twist[..., 2] = -1.5  # the camera moves 1.5 m forward: points come 1.5 m closer
    estimate = _estimate(twist, depth)
    (out,) = iteration_outputs((estimate,), (estimate,), LossConfig())
    assert torch.allclose(out.depth1_bar, torch.full((1, 1, 8, 8), 3.5))
    assert torch.equal(out.log_field, twist.permute(0, 3, 1, 2))


@pytest.mark.parametrize("emr", [True, False])
def test_ego_and_rigidity_are_passed_only_with_emr(emr):
    estimate = _estimate(torch.zeros(1, 8, 8, 6), torch.full((1, 8, 8), 5.0))
    cfg = dataclasses.replace(LossConfig(), emr=emr)
    (out,) = iteration_outputs((estimate,), (estimate,), cfg)
    assert (out.ego is not None, out.rigidity is not None) == (emr, emr)


@pytest.mark.parametrize("switch, zero_terms", [("emr", {"w_p_ego", "w_c", "w_m"}), ("mrl", {"w_m"}),
                                                ("gd", set()), ("ivs", set())])
def test_each_ablation_switch_trains_and_drops_its_terms(batch, switch, zero_terms):
    cfg = dataclasses.replace(LossConfig(), **{switch: False})
    total, terms = TrainingObjective(_model(), cfg, 2)(batch, 2)
    total.backward()
    assert torch.isfinite(total)
    assert {k for k, v in terms.items() if k.startswith("w_") and float(v) == 0.0} >= zero_terms
    assert float(terms["w_d"]) > 0 and float(terms["w_s_f"]) > 0


def test_stage2_without_the_teacher_path_drops_only_the_raw_depth_terms(batch):
    cfg = dataclasses.replace(LossConfig(), stage2_teacher=False)
    _, with_teacher = TrainingObjective(_model(), LossConfig(), 2)(batch, 2)
    total, terms = TrainingObjective(_model(), cfg, 2)(batch, 2)
    assert {"d_raw", "d_smooth_raw"} <= set(with_teacher) and "d_raw" not in terms
    assert set(with_teacher) - set(terms) == {"d_raw", "d_smooth_raw", "w_d_raw", "w_d_smooth_raw"}
    # The distilled output keeps its own smoothness weight.
    torch.testing.assert_close(terms["w_d_smooth"], LossConfig().l_d_smooth_fine * terms["d_smooth"])
    # The distilled path runs as at inference (no flipped features), so its terms differ a little.
    assert abs(float(terms["d"]) - float(with_teacher["d"])) < 0.01 * float(with_teacher["d"])


def test_identity_error_once_a_step_equals_once_an_iteration(batch):
    model = _model()
    cfg = LossConfig()
    out = model(batch["left1"], batch["left2"], batch["intrinsics"], batch["baseline"], 2,
                train_mode=True, with_backward=True)
    (first, _) = iteration_outputs(out.iterations, out.backward[0].iterations, cfg)
    inputs = temporal_inputs(out, batch)
    shared = iteration_terms(inputs, first, cfg, final=False, identity=identity_error(inputs, cfg))
    own = iteration_terms(inputs, first, cfg, final=False)
    assert shared.keys() == own.keys()
    for name in shared:
        torch.testing.assert_close(shared[name], own[name], atol=0, rtol=0)
    assert identity_error(inputs, dataclasses.replace(cfg, dipe_identity=False)) is None


@pytest.mark.parametrize("stage", [1, 2])
def test_the_camera_height_term_joins_stages_1_and_2_for_known_heights(batch, stage):
    model = _model()
    known = {**batch, "camera_height": torch.full_like(batch["camera_height"], 1.65)}
    total, terms = TrainingObjective(model, LossConfig(l_h=0.5), 2)(known, stage)
    assert terms["height"] > 0 and torch.isfinite(terms["height"])
    assert terms["w_height"].item() == pytest.approx(0.5 * terms["height"].item(), rel=1e-6)
    weighted = [v for k, v in terms.items() if k.startswith("w_")]
    assert float(sum(weighted)) == pytest.approx(total.item(), rel=1e-5)
    # The raw stereo data's height is unknown: the term is there but is 0.
    _, unknown = TrainingObjective(model, LossConfig(l_h=0.5), 2)(batch, stage)
    assert float(batch["camera_height"].max()) == 0.0 and unknown["height"].item() == 0.0
    _, off = TrainingObjective(model, LossConfig(), 2)(known, stage)
    assert "height" not in off


def _supervised_batch() -> dict[str, torch.Tensor]:
    """One 1x2 sample with exact targets: pixel 0 static, pixel 1 moving; all motion zero."""
    return {"has_gt": torch.tensor([True]), "gt_depth1": torch.full((1, 1, 2), 5.0),
            "gt_flow_valid": torch.ones(1, 1, 2, dtype=torch.bool),
            "gt_flow": torch.zeros(1, 2, 1, 2), "gt_twist": torch.zeros(1, 6, 1, 2),
            "gt_static": torch.tensor([[[True, False]]]), "gt_ego": torch.eye(4)[None]}


@pytest.mark.parametrize("mover", [1.0, 3.0])
def test_sup_mover_weighs_the_moving_pixels_of_flow_field_and_rigidity(mover):
    flow = torch.tensor([[[[1.0, 0.0], [3.0, 0.0]]]])  # L1 over both channels: 0.5, 1.5
    twist = torch.zeros(1, 1, 2, 6)
    twist[0, 0, 0, 0], twist[0, 0, 1, 0] = 0.2, 0.6  # translation errors 0.2 m, 0.6 m
    estimate = IterationEstimate(twist, flow, torch.zeros(1, 1, 2, 3),
                                 torch.tensor([[[0.8, 0.5]]]), torch.eye(4)[None])
    cfg = LossConfig(sup_mover=mover)
    terms = supervised_motion_loss((estimate,), _supervised_batch(), cfg).terms
    share = mover / (1 + mover)  # the moving pixel's share of each weighted mean
    assert float(terms["sup_flow"]) == pytest.approx(0.5 + share * 1.0, rel=1e-5)
    assert float(terms["sup_twist_t"]) == pytest.approx(0.2 + share * 0.4, rel=1e-5)
    assert float(terms["sup_rigidity"]) == pytest.approx(
        -math.log(0.8) + share * (math.log(2) + math.log(0.8)), rel=1e-5)
    assert float(terms["sup_ego_t"]) == pytest.approx(0.0, abs=1e-5)
