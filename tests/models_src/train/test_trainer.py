"""The training loop: a smoke run, exact resume, overfitting two samples, validation."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from torch.utils.data import default_collate

from emr_infer.errors import EmrError
from emr_infer.kitti.calib import write_calib_cam_to_cam
from models_src.checkpoint import load_checkpoint
from models_src.build import build_model
from models_src.train.data import build_dataset
from models_src.train.log import LOG_NAME, read_log
from models_src.train.objective import TENSOR_KEYS, TrainingObjective
from models_src.train.state import load_training_checkpoint
from models_src.train.trainer import FINAL, LAST, train
from models_src.train.validate import validate
from tests.emr_infer.kitti.fake_kitti import make_sceneflow_tree
from tests.models_src.train.helpers import tiny_config, tiny_model


def _with_steps(config, max_steps):
    return dataclasses.replace(config, schedule=dataclasses.replace(config.schedule, max_steps=max_steps))


def test_smoke_run_logs_finite_terms_and_writes_both_checkpoints(raw_root, tmp_path):
    """Two pairs, batch 2, one epoch per stage: one step of stage 1 and one of stage 2."""
    result = train(tiny_config(raw_root, batch_size=2, max_steps=None), tmp_path)
    records = read_log(tmp_path / LOG_NAME)
    assert [(r["step"], r["stage"]) for r in records] == [(1, 1), (2, 2)]
    assert all(math.isfinite(v) for r in records for v in r.values() if isinstance(v, float))
    assert {"p", "p_ego", "g", "c", "m", "d"} <= set(records[1])
    model, config, info = load_checkpoint(result.final)
    assert config.name == "tiny" and info["alpha"] == 0.15 and info["steps"] == 2
    assert info["data"]["samples"] == 2 and info["ablation"]["gd"] is True
    state = load_training_checkpoint(tmp_path / LAST)
    assert (state.progress.step, state.progress.epoch, state.progress.batch) == (2, 2, 0)
    saved = model.state_dict()
    assert all(torch.equal(saved[k], v) for k, v in state.state_dict.items())


def test_resume_continues_exactly(raw_root, tmp_path):
    """3 steps (2 of stage 1, 1 of stage 2) == 1 step, resume, 2 more (mid-epoch, then a stage change)."""
    config = tiny_config(raw_root, max_steps=3)
    straight = train(config, tmp_path / "straight")
    train(_with_steps(config, 1), tmp_path / "split")
    resumed = train(None, tmp_path / "split", resume=True, max_steps=3)
    first, _, _ = load_checkpoint(straight.final)
    second, _, _ = load_checkpoint(resumed.final)
    for (name, a), b in zip(first.state_dict().items(), second.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6, msg=name)
    losses = [[r["loss"] for r in read_log(tmp_path / run / LOG_NAME)] for run in ("straight", "split")]
    np.testing.assert_allclose(losses[0], losses[1], rtol=1e-5)


def test_a_resumed_run_may_lengthen_its_cycle(raw_root, tmp_path):
    """A 3-step cycle (warm-up 1 step) resumed after step 2 with a 5-step cycle: the run goes
    on to step 5, steps 3-5 at the rates of the 5-step cycle, 1-2 as logged before."""
    config = tiny_config(raw_root, max_steps=None, stage_epochs=(0, 20))
    config = dataclasses.replace(config, schedule=dataclasses.replace(
        config.schedule, stages=(2,), cycle_steps=3, warmup=0.2))
    train(_with_steps(config, 2), tmp_path)
    result = train(None, tmp_path, resume=True, max_steps=10, cycle_steps=5)
    rates = [r["lr"] for r in read_log(tmp_path / LOG_NAME) if "lr" in r]
    peak = config.schedule.lr
    # 3 steps, W = round(0.6) = 1: step s (from 0) at 1 for s = 0, then (3 - s) / 2 (s = 1: 1);
    # the 5-step cycle, W = 1: (5 - s) / 4 for s = 2, 3, 4
    assert rates == pytest.approx([peak, peak, peak * 3 / 4, peak * 2 / 4, peak * 1 / 4],
                                  rel=1e-9)
    assert result.steps == 5
    assert load_training_checkpoint(tmp_path / LAST).config.schedule.cycle_steps == 5


@pytest.mark.parametrize("cycle, resume, given, match", [
    (4, True, 3, "can only be lengthened: the run's is 4 steps, 3 given"),
    (None, True, 6, "no one-cycle schedule"),
    (4, False, 6, "for a resumed run"),
])
def test_a_cycle_length_is_refused_unless_it_lengthens_a_resumed_runs_cycle(
        raw_root, tmp_path, cycle, resume, given, match):
    config = tiny_config(raw_root, max_steps=1)
    config = dataclasses.replace(config, schedule=dataclasses.replace(
        config.schedule, cycle_steps=cycle))
    if resume:
        train(config, tmp_path)
    with pytest.raises(EmrError, match=match):
        train(None if resume else config, tmp_path, resume=resume, cycle_steps=given)


def test_resume_without_a_checkpoint_is_an_error(tmp_path):
    with pytest.raises(EmrError, match="training checkpoint not found"):
        train(None, tmp_path, resume=True)


def _overfit(raw_root, stage: int, steps: int) -> list[float]:
    """Adam (lr 1e-3) on one fixed batch of the two samples; the total loss per step."""
    dataset = build_dataset(tiny_config(raw_root).data, seed=0)
    collated = default_collate([dataset[0], dataset[1]])
    batch = {k: collated[k] for k in TENSOR_KEYS}
    torch.manual_seed(0)
    model = build_model(tiny_model()).train()
    objective = TrainingObjective(model, tiny_config(raw_root).loss, 2)
    optimiser = torch.optim.Adam(model.parameters(), lr=1e-3, betas=(0.5, 0.999))
    losses = []
    for _ in range(steps):
        optimiser.zero_grad()
        total, _ = objective(batch, stage)
        total.backward()
        optimiser.step()
        losses.append(total.item())
    return losses


def test_overfit_stage1_halves_the_loss_within_15_steps(raw_root):
    losses = _overfit(raw_root, stage=1, steps=15)
    assert min(losses) < 0.5 * losses[0]


@pytest.mark.slow
def test_overfit_stage2_halves_the_total_loss_within_20_steps(raw_root):
    losses = _overfit(raw_root, stage=2, steps=20)
    assert min(losses) < 0.5 * losses[0]


@pytest.fixture()
def sceneflow_root(tmp_path):
    make_sceneflow_tree(tmp_path, ids=(0, 3))
    K = np.array([[8.0, 0.0, 3.5], [0.0, 8.0, 1.5], [0.0, 0.0, 1.0]])
    for idx in (0, 3):
        write_calib_cam_to_cam(tmp_path / "training" / "calib_cam_to_cam" / f"{idx:06d}.txt",
                               np.hstack([K, np.zeros((3, 1))]), np.hstack([K, [[-4.32], [0], [0]]]),
                               (8, 4))
    return tmp_path


def test_validation_scores_every_metric_and_restores_train_mode(sceneflow_root):
    torch.manual_seed(0)
    model = build_model(tiny_model()).train()
    scores = validate(model, sceneflow_root, (64, 64), iters=2)
    assert scores["images"] == 2 and model.training
    for metric in ("D1-all", "D2-all", "Fl-all", "SF-all"):
        assert 0.0 <= scores[metric] <= 100.0
    assert scores["D1-all-pixels"] == 2 * 31  # every GT pixel but (0, 0) of both images


def test_training_with_validation_logs_a_validation_record(raw_root, sceneflow_root, tmp_path):
    config = tiny_config(raw_root, batch_size=2, max_steps=None, stage_epochs=(1, 0))
    config = dataclasses.replace(config, data=dataclasses.replace(config.data, val_root=str(sceneflow_root)))
    train(config, tmp_path / "run")
    records = read_log(tmp_path / "run" / LOG_NAME)
    assert records[-1]["kind"] == "validation" and "SF-all" in records[-1]
    assert (tmp_path / "run" / FINAL).is_file()


def test_training_on_the_synthetic_layouts_with_its_split_list(tmp_path):
    """``emr synth raw`` and ``emr synth`` scene-flow trees read through the same code."""
    from emr_infer.synth.layouts import write_raw_tree, write_scene_flow_tree

    raw = write_raw_tree(tmp_path / "raw", drives=1, frames=3, seed=0, size_wh=(80, 72))
    sceneflow = write_scene_flow_tree(tmp_path / "sf", count=1, seed=0, size_wh=(80, 40))
    config = tiny_config(raw, batch_size=2, max_steps=None, stage_epochs=(0, 1))
    config = dataclasses.replace(config, data=dataclasses.replace(
        config.data, split=str(raw / "kitti_train.txt"), val_root=str(sceneflow)))
    result = train(config, tmp_path / "run")
    records = read_log(tmp_path / "run" / LOG_NAME)
    assert [r.get("stage") for r in records] == [2, None]
    assert records[1]["kind"] == "validation" and records[1]["images"] == 1
    assert math.isfinite(records[0]["loss"]) and result.steps == 1


def test_resume_with_another_number_of_processes_is_refused(raw_root, tmp_path):
    from models_src.train.trainer import Trainer

    train(tiny_config(raw_root, max_steps=1), tmp_path)
    checkpoint = load_training_checkpoint(tmp_path / LAST)
    trainer = Trainer(tiny_config(raw_root), tmp_path / "other")
    with pytest.raises(EmrError, match="trained with 2 processes"):
        trainer._restore(dataclasses.replace(checkpoint, training_info={"world_size": 2}))
