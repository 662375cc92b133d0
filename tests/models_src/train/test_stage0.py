"""Stage 0 (supervised warm start), the mixed supervised term, the real-frame ratio and the
wall-clock limit of the training loop."""

from __future__ import annotations

import dataclasses
import math
from collections import Counter

import pytest
import torch
from torch.utils.data import ConcatDataset, default_collate

from emr_infer.synth.layouts import write_raw_tree
from models_src.build import build_model
from models_src.train.data import (ResumableSampler, build_dataset, sampler_for, set_epoch,
                                   targets_stage)
from models_src.train.log import LOG_NAME, read_log
from models_src.train.objective import TrainingObjective, batch_tensors
from models_src.train.state import load_training_checkpoint
from models_src.train.trainer import FINAL, LAST, train
from tests.models_src.train.helpers import tiny_config, tiny_model

SUPERVISED = {"sup_disp", "sup_disp_ce", "sup_flow", "sup_twist_t", "sup_twist_r", "sup_rigidity",
              "sup_ego_t", "sup_ego_r"}


@pytest.fixture(scope="module")
def exact_root(tmp_path_factory):
    """One synthetic drive of three frames at 96x72 with exact ground truth (two pairs)."""
    root = tmp_path_factory.mktemp("exact") / "raw"
    write_raw_tree(root, drives=1, frames=3, seed=21, size_wh=(96, 72), exact=True)
    return root


def _supervised(raw_root, stages=(0, 2), sup_mix=0.0, **fields):
    config = tiny_config(raw_root, **fields)
    return dataclasses.replace(
        config, data=dataclasses.replace(config.data, exact_gt=True),
        schedule=dataclasses.replace(config.schedule, stages=stages, stage0_epochs=1),
        loss=dataclasses.replace(config.loss, sup_mix=sup_mix))


def test_stage_0_then_2_logs_every_supervised_term_and_the_mix_only_when_asked(exact_root, tmp_path):
    train(_supervised(exact_root, batch_size=2, max_steps=None), tmp_path / "plain")
    first, second = read_log(tmp_path / "plain" / LOG_NAME)
    assert (first["stage"], second["stage"]) == (0, 2)
    assert SUPERVISED <= set(first) and "p" not in first and first["lr"] == 2e-4
    assert not SUPERVISED & set(second) and "p" in second
    assert all(math.isfinite(v) for v in first.values() if isinstance(v, float))
    train(_supervised(exact_root, batch_size=2, max_steps=None, sup_mix=0.1), tmp_path / "mixed")
    mixed = read_log(tmp_path / "mixed" / LOG_NAME)[1]
    assert SUPERVISED <= set(mixed)
    assert mixed["w_sup_flow"] == pytest.approx(0.1 * mixed["sup_flow"], rel=1e-5)


def test_one_cycle_sets_the_rate_every_step_and_ends_the_run(exact_root, tmp_path):
    """4 steps, warm-up 0.25 (W = 1): the peak 2e-4 at step 1, then 3/3, 2/3, 1/3 of it."""
    config = _supervised(exact_root, stages=(0,), batch_size=1, max_steps=None)
    config = dataclasses.replace(config, schedule=dataclasses.replace(
        config.schedule, stage0_epochs=10, cycle_steps=4, warmup=0.25))
    result = train(config, tmp_path)
    records = read_log(tmp_path / LOG_NAME)
    assert result.steps == 4 and [r["step"] for r in records] == [1, 2, 3, 4]
    assert [r["lr"] for r in records] == pytest.approx([2e-4, 2e-4, 2e-4 * 2 / 3, 2e-4 / 3])
    assert all(r["grad_norm"] > 0 for r in records)


def test_gradient_clipping_scales_the_gradient_to_the_bound(exact_root, tmp_path):
    """A clip of 1e-9 scales the first step's gradient by 1e-9 / |g|: Adam's second moment is
    the unclipped run's times that ratio squared, and the logged norm is |g| in both runs."""
    runs = {}
    for name, clip in (("plain", None), ("clipped", 1e-9)):
        config = _supervised(exact_root, stages=(0,), batch_size=1, max_steps=1)
        config = dataclasses.replace(config, schedule=dataclasses.replace(config.schedule,
                                                                          grad_clip=clip))
        train(config, tmp_path / name)
        runs[name] = (read_log(tmp_path / name / LOG_NAME)[0],
                      load_training_checkpoint(tmp_path / name / LAST))
    (plain, plain_state), (clipped, clipped_state) = runs["plain"], runs["clipped"]
    assert clipped["grad_norm"] == pytest.approx(plain["grad_norm"], rel=1e-6)
    assert plain["grad_norm"] > 1e-6
    ratio = 1e-9 / plain["grad_norm"]
    name = next(iter(plain_state.optimizer["state"]))
    v_plain = plain_state.optimizer["state"][name]["exp_avg_sq"]
    v_clipped = clipped_state.optimizer["state"][name]["exp_avg_sq"]
    torch.testing.assert_close(v_clipped, v_plain * ratio ** 2, rtol=1e-3, atol=1e-30)


def test_stage_1_mix_adds_only_the_depth_terms(exact_root, tmp_path):
    train(_supervised(exact_root, stages=(1,), batch_size=2, max_steps=1, sup_mix=0.5), tmp_path)
    (record,) = read_log(tmp_path / LOG_NAME)
    assert {"sup_disp", "sup_disp_ce", "d"} <= set(record) and "sup_flow" not in record


def test_stage_0_learns_the_ground_truth_of_a_fixed_batch(exact_root):
    config = _supervised(exact_root)
    dataset = build_dataset(config.data, seed=0)
    batch = batch_tensors(default_collate([dataset[0], dataset[1]]))
    torch.manual_seed(0)
    model = build_model(tiny_model()).train()
    objective = TrainingObjective(model, config.loss, 2)
    optimiser = torch.optim.Adam(model.parameters(), lr=2e-3, betas=(0.5, 0.999))
    history = []
    for _ in range(25):
        optimiser.zero_grad()
        total, terms = objective(batch, 0)
        total.backward()
        optimiser.step()
        history.append({k: float(v) for k, v in terms.items()} | {"total": float(total.detach())})
    assert history[-1]["total"] < 0.5 * history[0]["total"]
    for name in ("sup_disp", "sup_flow", "sup_rigidity"):
        assert history[-1][name] < history[0][name], name


@pytest.mark.parametrize("stage", [0, 1, 2])
def test_every_stage_gives_the_crops_the_bins_of_the_uncropped_frame(exact_root, stage):
    # The 64-wide crops of 80-wide frames: the disparity unit is the frame's, as at inference
    # on the whole 80-wide frame (a crop's own width would make it 64/80 of that).
    config = _supervised(exact_root)
    batch = batch_tensors(default_collate([build_dataset(config.data, seed=0)[0]]))
    assert (batch["left1"].shape[3], batch["full_left1"].shape[3]) == (64, 80)
    torch.manual_seed(0)
    model = build_model(tiny_model()).train()
    seen: dict[str, list[int | None]] = {"forward": [], "bins_at": []}
    forward, bins_at = model.depth_net.forward, model.depth_net.bins_at
    model.depth_net.forward = lambda *a, **kw: (seen["forward"].append(kw.get("frame_width")),
                                                forward(*a, **kw))[1]
    model.depth_net.bins_at = lambda width: (seen["bins_at"].append(width), bins_at(width))[1]
    TrainingObjective(model, config.loss, 2)(batch, stage)
    assert seen["forward"] and set(seen["forward"]) == {80}
    assert seen["bins_at"] and set(seen["bins_at"]) == {80}


def test_stage_0_on_a_batch_without_targets_is_an_error(raw_root):
    config = tiny_config(raw_root)
    batch = batch_tensors(default_collate([build_dataset(config.data, seed=0)[0]]))
    objective = TrainingObjective(build_model(tiny_model()).train(), config.loss, 2)
    with pytest.raises(ValueError, match="stage 0 needs samples with exact ground truth"):
        objective(batch, 0)


def test_a_run_out_of_time_stops_cleanly_and_resumes(exact_root, tmp_path):
    config = _supervised(exact_root, max_steps=2)
    result = train(config, tmp_path, time_limit=1e-9)
    assert result.steps == 0 and (tmp_path / FINAL).is_file()
    assert load_training_checkpoint(tmp_path / LAST).progress.step == 0
    resumed = train(None, tmp_path, resume=True)
    assert resumed.steps == 2
    records = read_log(tmp_path / LOG_NAME)
    assert [r["step"] for r in records] == [1, 2]
    assert all(r["cpu_seconds"] > 0 for r in records)


class _Sized(torch.utils.data.Dataset):
    def __init__(self, n):
        self.n = n

    def __len__(self):
        return self.n

    def __getitem__(self, index):
        return index


def test_real_ratio_draws_that_share_of_every_epoch_the_same_way_each_time():
    dataset = ConcatDataset([_Sized(6), _Sized(2)])  # raw 0..5, real 6..7
    sampler = ResumableSampler(dataset, 1, 0, seed=3, real_ratio=0.5, real_start=6)
    sampler.set_epoch(4)
    order = list(sampler)
    assert len(order) == 8 and sum(i >= 6 for i in order) == 4
    assert Counter(i for i in order if i >= 6) == {6: 2, 7: 2}  # each real sample cycled twice
    assert len({i for i in order if i < 6}) == 4  # 4 distinct raw samples
    again = ResumableSampler(dataset, 1, 0, seed=3, real_ratio=0.5, real_start=6)
    again.set_epoch(4)
    again.set_start(3)
    assert list(again) == order[3:]
    halves = [ResumableSampler(dataset, 2, r, seed=3, real_ratio=0.5, real_start=6) for r in (0, 1)]
    for half in halves:
        half.set_epoch(4)
    assert sorted(list(halves[0]) + list(halves[1])) == sorted(order)


def test_sampler_for_a_run_without_a_ratio_is_the_plain_sampler(raw_root):
    config = tiny_config(raw_root)
    dataset = build_dataset(config.data, seed=0)
    sampler = sampler_for(dataset, config.data, 1, 0, seed=0)
    sampler.set_epoch(2)
    plain = ResumableSampler(dataset, 1, 0, seed=0)
    plain.set_epoch(2)
    assert list(sampler) == list(plain) and sampler.real_ratio is None


def test_dense_targets_keep_every_supervised_sample_in_stage_2(exact_root):
    config = _supervised(exact_root, stages=(2,), sup_mix=0.5)
    dense = dataclasses.replace(config.data, dense_targets=True)
    assert (targets_stage(config.data, 2), targets_stage(dense, 2)) == (2, 0)
    dataset = build_dataset(dense, seed=0)

    def draws(stage):
        samples = []
        for epoch in range(8):
            set_epoch(dataset, epoch, stage)
            samples += [dataset[i] for i in range(len(dataset))]
        return samples

    plain = draws(targets_stage(config.data, 2))
    assert not all(bool(s["has_gt"]) for s in plain)  # 16 draws: some flip or swap
    kept = draws(targets_stage(dense, 2))
    assert all(bool(s["has_gt"]) for s in kept)
    assert any(bool(s["flipped"]) for s in kept) and not any(bool(s["time_swapped"]) for s in kept)
    assert all(not bool(s["has_stereo"]) for s in kept if bool(s["flipped"]))
