"""TrainConfig: the learning-rate schedule, the stage plan, the dict round trip, validation."""

from __future__ import annotations

import dataclasses
import json

import pytest

from emr_infer.errors import EmrError
from models_src.train.config import (DataConfig, ScheduleConfig, TrainConfig, cycle_factor,
                                     from_dict, learning_rate, stage_plan, step_limit, to_dict,
                                     train_preset, warmup_steps)


@pytest.mark.parametrize("epoch, lr", [(0, 1e-4), (19, 1e-4), (20, 5e-5), (24, 5e-5),
                                       (25, 2.5e-5), (29, 2.5e-5), (30, 1.25e-5),
                                       (39, 1.25e-5), (40, 6.25e-6), (49, 6.25e-6)])
def test_paper_learning_rate_is_halved_at_global_epochs_20_25_30_40(epoch, lr):
    assert learning_rate(ScheduleConfig(), epoch) == pytest.approx(lr, rel=1e-12)


@pytest.mark.parametrize("stages, plan", [
    ((1, 2), [(1, 0, 20), (2, 20, 30)]),
    ((1,), [(1, 0, 20)]),
    ((2,), [(2, 20, 30)]),  # stage 2 alone still starts at global epoch 20
])
def test_stage_plan_counts_epochs_over_both_stages(stages, plan):
    assert stage_plan(ScheduleConfig(stages=stages)) == plan


@pytest.mark.parametrize("stages, plan", [
    ((0, 1, 2), [(0, 0, 3), (1, 3, 20), (2, 23, 30)]),
    ((0, 2), [(0, 0, 3), (2, 23, 30)]),
    ((0,), [(0, 0, 3)]),
])
def test_stage_0_comes_first_and_the_paper_epochs_count_from_its_end(stages, plan):
    assert stage_plan(ScheduleConfig(stages=stages, stage0_epochs=3)) == plan


@pytest.mark.parametrize("epoch, lr", [(0, 3e-4), (2, 3e-4), (3, 1e-4), (22, 1e-4), (23, 5e-5),
                                       (28, 2.5e-5), (52, 6.25e-6)])
def test_stage_0_has_its_own_rate_and_the_paper_milestones_shift_by_its_epochs(epoch, lr):
    schedule = ScheduleConfig(stages=(0, 1, 2), stage0_epochs=3, stage0_lr=3e-4)
    assert learning_rate(schedule, epoch) == pytest.approx(lr, rel=1e-12)


@pytest.mark.parametrize("step, factor", [(0, 0.1), (4, 0.5), (9, 1.0), (10, 1.0), (55, 0.5),
                                          (99, 1 / 90), (100, 0.0)])
def test_one_cycle_warms_up_over_its_first_tenth_then_falls_linearly(step, factor):
    """100 steps, warm-up 0.1: W = 10; step s < 10 gets (s + 1) / 10, then (100 - s) / 90."""
    schedule = ScheduleConfig(cycle_steps=100, warmup=0.1)
    assert warmup_steps(schedule) == 10
    assert cycle_factor(schedule, step) == pytest.approx(factor, rel=1e-12)


def test_without_a_cycle_the_factor_is_one_and_the_cycle_ends_the_run():
    assert cycle_factor(ScheduleConfig(), 12345) == 1.0
    assert step_limit(ScheduleConfig()) is None
    assert step_limit(ScheduleConfig(cycle_steps=50)) == 50
    assert step_limit(ScheduleConfig(cycle_steps=50, max_steps=20)) == 20
    assert warmup_steps(ScheduleConfig(cycle_steps=2, warmup=0.0)) == 1


def test_real_intrinsics_are_one_for_every_folder_or_one_per_folder():
    shared = DataConfig(real_frames=("/a", "/b"), real_intrinsics=(1.0, 2.0, 3.0, 4.0))
    assert shared.folder_intrinsics() == ((1.0, 2.0, 3.0, 4.0),) * 2
    each = DataConfig(real_frames=("/a", "/b"), real_intrinsics=((1, 2, 3, 4), (5, 6, 7, 8)))
    assert each.folder_intrinsics() == ((1, 2, 3, 4), (5, 6, 7, 8))
    config = dataclasses.replace(TrainConfig(), data=each)
    assert from_dict(json.loads(json.dumps(to_dict(config)))) == config


def test_camera_heights_are_one_per_folder_and_not_negative():
    data = DataConfig(real_frames=("/a", "/b"), real_intrinsics=(1.0, 2.0, 3.0, 4.0),
                      real_camera_heights=(1.65, 0.0))
    config = dataclasses.replace(TrainConfig(), data=data)
    assert from_dict(json.loads(json.dumps(to_dict(config)))) == config
    for heights in ((1.65,), (1.65, -1.0)):
        with pytest.raises(ValueError, match="height"):
            DataConfig(real_frames=("/a", "/b"), real_intrinsics=(1.0, 2.0, 3.0, 4.0),
                       real_camera_heights=heights)


def test_frame_gaps_are_one_for_all_folders_or_one_per_folder():
    folders = {"real_frames": ("/a", "/b", "/c"), "real_intrinsics": (1.0, 2.0, 3.0, 4.0)}
    assert DataConfig(**folders).folder_max_gaps() == (1, 1, 1)
    assert DataConfig(**folders, real_max_gaps=(3,)).folder_max_gaps() == (3, 3, 3)
    data = DataConfig(**folders, real_max_gaps=(3, 1, 6))
    assert data.folder_max_gaps() == (3, 1, 6)
    config = dataclasses.replace(TrainConfig(), data=data)
    assert from_dict(json.loads(json.dumps(to_dict(config)))) == config
    for gaps, message in (((3, 1), "one per real frame folder"), ((0,), "at least 1")):
        with pytest.raises(ValueError, match=message):
            DataConfig(**folders, real_max_gaps=gaps)


def test_stage_0_epochs_do_not_shift_a_run_without_stage_0():
    schedule = ScheduleConfig(stages=(1, 2), stage0_epochs=7)
    assert stage_plan(schedule) == [(1, 0, 20), (2, 20, 30)]
    assert learning_rate(schedule, 20) == pytest.approx(5e-5, rel=1e-12)


@pytest.mark.parametrize("name, resize, crop", [("paper", (800, 240), (640, 192)),
                                                ("compact", (400, 120), (320, 96))])
def test_presets_crop_ten_percent_of_every_side(name, resize, crop):
    config = train_preset(name)
    assert (config.data.resize_wh, config.data.crop_wh) == (resize, crop)
    assert config.model.name == name and config.iters == 12
    assert config.schedule.betas == (0.5, 0.999) and config.loss.alpha == 0.15


@pytest.mark.parametrize("name", ["paper", "compact"])
def test_json_round_trip_gives_the_same_config(name):
    config = dataclasses.replace(
        train_preset(name), data=DataConfig(raw_root="/r", real_frames=("/a", "/b"),
                                            real_intrinsics=(1.0, 2.0, 3.0, 4.0)),
        schedule=ScheduleConfig(stages=(2,), max_steps=7))
    assert from_dict(json.loads(json.dumps(to_dict(config)))) == config


def test_a_config_saved_before_grey_p_existed_loads_without_grey():
    data = to_dict(TrainConfig())
    del data["data"]["grey_p"]
    assert from_dict(data).data.grey_p == 0.0


def test_saturation_round_trips_and_an_older_config_has_none():
    config = dataclasses.replace(TrainConfig(), data=DataConfig(saturation=(0.0, 1.5)))
    assert from_dict(json.loads(json.dumps(to_dict(config)))).data.saturation == (0.0, 1.5)
    data = to_dict(TrainConfig())
    del data["data"]["saturation"]
    assert from_dict(data).data.saturation is None


def test_from_dict_refuses_another_version():
    data = to_dict(TrainConfig())
    data["version"] = 99
    with pytest.raises(EmrError, match="version 99"):
        from_dict(data)


def test_from_dict_refuses_unknown_keys():
    data = to_dict(TrainConfig())
    data["schedule"]["restarts"] = 3
    with pytest.raises(EmrError, match="restarts"):
        from_dict(data)


@pytest.mark.parametrize("make", [
    lambda: ScheduleConfig(stages=(2, 1)),
    lambda: ScheduleConfig(stages=(3,)),
    lambda: ScheduleConfig(stages=()),
    lambda: ScheduleConfig(stages=(0, 0)),
    lambda: ScheduleConfig(stage0_epochs=-1),
    lambda: ScheduleConfig(stage0_lr=0.0),
    lambda: DataConfig(exact_gt=True),
    lambda: DataConfig(raw_root="/x", real_ratio=0.5),
    lambda: DataConfig(raw_root="/x", real_frames=("/y",), real_intrinsics=(1, 1, 1, 1),
                       real_ratio=1.5),
    lambda: DataConfig(real_frames=("/y", "/z"), real_intrinsics=((1, 1, 1, 1),)),
    lambda: DataConfig(real_frames=("/y",), real_intrinsics=(1, 1, 1)),
    lambda: DataConfig(grey_p=1.5),
    lambda: DataConfig(saturation=(-0.1, 1.0)),
    lambda: ScheduleConfig(batch_size=0),
    lambda: ScheduleConfig(max_steps=0),
    lambda: ScheduleConfig(cycle_steps=1),
    lambda: ScheduleConfig(warmup=1.0),
    lambda: ScheduleConfig(grad_clip=0.0),
    lambda: DataConfig(crop_wh=(100, 64)),
    lambda: DataConfig(resize_wh=(320, 96), crop_wh=(640, 192)),
    lambda: DataConfig(real_frames=("/x",)),
    lambda: TrainConfig(iters=0),
])
def test_invalid_configs_raise(make):
    with pytest.raises(ValueError):
        make()
