"""``emr train``: a compact smoke run, refusals, the missing-torch message, lazy imports."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from emr_infer.cli import main
from emr_infer.errors import EmrError
from models_src.train.cli import (build_config, parse_duration, parse_epochs,
                                  parse_loss_settings, parse_size, parse_stages)
from models_src.train.data import build_dataset
from models_src.train.log import LOG_NAME, read_log
from models_src.train.state import load_training_checkpoint
from tests.models_src.train.fake_raw import make_textured_raw_tree

ROOT = Path(__file__).resolve().parents[3]
TINY = ["--resize", "80x72", "--crop", "64x64", "--iters", "2", "--batch-size", "1",
        "--workers", "0", "--quiet"]


def _invoke(*args: str):
    return CliRunner().invoke(main, ["train", *args])


def test_compact_smoke_run_exits_0_and_writes_the_run(raw_root, tmp_path):
    out = tmp_path / "run"
    result = _invoke("--config", "compact", "--data", str(raw_root), "--epochs", "1,1",
                     "--out", str(out), *TINY, "--batch-size", "2")
    assert result.exit_code == 0, result.output
    assert "trained 2 steps" in result.output
    assert {"final.pt", "last.pt", LOG_NAME} <= {p.name for p in out.iterdir()}
    assert [r["stage"] for r in read_log(out / LOG_NAME)] == [1, 2]


def test_non_empty_out_without_resume_is_refused(raw_root, tmp_path):
    (tmp_path / "something").write_text("x")
    result = _invoke("--data", str(raw_root), "--out", str(tmp_path), *TINY)
    assert result.exit_code == 2 and "is not empty; use --resume" in result.output


def test_a_run_that_wrote_only_its_log_starts_again(raw_root, tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / LOG_NAME).write_text('{"step": 1, "stage": 1, "loss": 9.0}\n')  # stopped before its first checkpoint
    result = _invoke("--config", "compact", "--data", str(raw_root), "--max-steps", "1", "--out", str(out), *TINY)
    assert result.exit_code == 0, result.output
    assert "holds only the log of a run that wrote no checkpoint; starting again" in result.output
    assert [r["step"] for r in read_log(out / LOG_NAME)] == [1] and (out / "last.pt").is_file()
    assert read_log(out / LOG_NAME)[0]["loss"] != 9.0


def test_a_log_beside_other_files_is_still_refused(raw_root, tmp_path):
    (tmp_path / LOG_NAME).write_text("")
    (tmp_path / "notes.txt").write_text("mine")
    result = _invoke("--data", str(raw_root), "--out", str(tmp_path), *TINY)
    assert result.exit_code == 2 and "is not empty; use --resume" in result.output
    assert (tmp_path / LOG_NAME).is_file()


def test_resume_refuses_to_change_the_config(tmp_path):
    result = _invoke("--out", str(tmp_path), "--resume", "--iters", "3")
    assert result.exit_code == 2 and "cannot change ['iters']" in result.output


def test_resume_takes_the_same_data_at_another_place_and_refuses_other_data(raw_root, tmp_path):
    """A run moved to another machine: --data may point at a copy of its tree (the stored
    config then names the copy); a tree with another number of pairs is refused."""
    straight, moved = tmp_path / "straight", tmp_path / "moved"
    for out in (straight, moved):
        steps = "3" if out is straight else "1"
        result = _invoke("--data", str(raw_root), "--epochs", "2,0", "--max-steps", steps,
                         "--out", str(out), *TINY)
        assert result.exit_code == 0, result.output
    copy = shutil.copytree(raw_root, tmp_path / "elsewhere")
    other = make_textured_raw_tree(tmp_path / "other", frames=4)
    result = _invoke("--out", str(moved), "--resume", "--data", str(other), "--max-steps", "3")
    assert result.exit_code == 2 and "hold [3] samples per part, the run was trained on [2]" \
        in result.output
    result = _invoke("--out", str(moved), "--resume", "--data", str(copy), "--max-steps", "3")
    assert result.exit_code == 0, result.output
    losses = [[r["loss"] for r in read_log(out / LOG_NAME)] for out in (straight, moved)]
    assert len(losses[1]) == 3 and losses[0] == pytest.approx(losses[1], rel=1e-5)
    assert load_training_checkpoint(moved / "last.pt").config.data.raw_root == str(copy)


def test_resume_lengthens_the_cycle_and_refuses_a_shorter_one(raw_root, tmp_path):
    out = tmp_path / "run"
    result = _invoke("--data", str(raw_root), "--epochs", "0,20", "--stage", "2",
                     "--cycle-steps", "2", "--out", str(out), *TINY)
    assert result.exit_code == 0 and "trained 2 steps" in result.output, result.output
    result = _invoke("--out", str(out), "--resume", "--cycle-steps", "1")
    assert result.exit_code == 2 and "--cycle-steps" in result.output
    result = _invoke("--out", str(out), "--resume", "--cycle-steps", "3")
    assert result.exit_code == 0 and "trained 3 steps" in result.output, result.output
    result = _invoke("--out", str(out), "--resume", "--cycle-steps", "2")
    assert result.exit_code == 2 and "the run's is 3 steps, 2 given" in result.output


def test_resume_of_an_empty_folder_is_an_error(tmp_path):
    result = _invoke("--out", str(tmp_path), "--resume")
    assert result.exit_code == 2 and "training checkpoint not found" in result.output


@pytest.mark.parametrize("args, message", [
    (["--crop", "100x64"], "multiple of 8"),
    (["--crop", "64"], "expects WxH"),
    (["--epochs", "a,b"], "--epochs expects"),
    (["--real-frames", "/nowhere"], "real_intrinsics"),
])
def test_bad_options_end_in_one_line(raw_root, tmp_path, args, message):
    result = _invoke("--data", str(raw_root), "--out", str(tmp_path / "r"), *args)
    assert result.exit_code == 2 and message in result.output


@pytest.mark.parametrize("text, stages, epochs", [
    ("3", (1, 2), {1: 3, 2: 3}), ("3", (2,), {2: 3}), ("2,5", (1,), {1: 2, 2: 5}),
    ("5,10", (0, 2), {0: 5, 2: 10}), ("1,2,3", (0, 1, 2), {0: 1, 1: 2, 2: 3}), ("4", (0,), {0: 4})])
def test_parse_epochs(text, stages, epochs):
    assert parse_epochs(text, stages) == epochs


@pytest.mark.parametrize("text, stages", [("0", (0,)), ("1,2", (1, 2)), ("0,2", (0, 2)),
                                          ("both", (1, 2)), ("ALL", (0, 1, 2)), ("2", (2,))])
def test_parse_stages(text, stages):
    assert parse_stages(text) == stages


@pytest.mark.parametrize("text", ["3", "2,1", "1,1", "", "zero"])
def test_parse_stages_refuses(text):
    with pytest.raises(EmrError, match="--stage"):
        parse_stages(text)


def test_epochs_of_the_wrong_count_are_refused():
    with pytest.raises(EmrError, match="3 counts for the stages"):
        parse_epochs("1,2,3", (0, 2))


@pytest.mark.parametrize("text, seconds", [("90", 90.0), ("90s", 90.0), ("8m", 480.0),
                                           ("1.5h", 5400.0)])
def test_parse_duration(text, seconds):
    assert parse_duration(text) == seconds


@pytest.mark.parametrize("text", ["0", "-5m", "m", "8 minutes", "inf"])
def test_parse_duration_refuses(text):
    with pytest.raises(EmrError, match="--time-limit expects"):
        parse_duration(text)


def test_stage_0_and_the_mix_read_the_exact_ground_truth(raw_root):
    config = build_config(_options("--data", str(raw_root), "--stage", "0,2", "--epochs", "3,4",
                                   "--sup-mix", "0.1"))
    assert config.schedule.stages == (0, 2) and config.schedule.stage0_epochs == 3
    assert config.schedule.stage_epochs == (0, 4)
    assert config.data.exact_gt and config.loss.sup_mix == 0.1
    paper = build_config(_options("--data", str(raw_root)))
    assert not paper.data.exact_gt and paper.loss.sup_mix == 0.0 and paper.schedule.stages == (1, 2)


def test_one_cycle_and_clipping_options_reach_the_schedule(raw_root):
    config = build_config(_options("--data", str(raw_root), "--stage", "0", "--cycle-steps", "1400",
                                   "--warmup", "0.1", "--grad-clip", "1"))
    schedule = config.schedule
    assert (schedule.cycle_steps, schedule.warmup, schedule.grad_clip) == (1400, 0.1, 1.0)
    plain = build_config(_options("--data", str(raw_root))).schedule
    assert (plain.cycle_steps, plain.warmup, plain.grad_clip) == (None, 0.05, None)


def test_loss_settings_switch_terms_and_bad_ones_are_refused(raw_root):
    config = build_config(_options("--data", str(raw_root), "--stage", "0", "--loss", "sup_twist_r=0",
                                   "--loss", "l_g=0.25"))
    assert config.loss.sup_twist_r == 0.0 and config.loss.l_g == 0.25
    mixed = build_config(_options("--data", str(raw_root), "--loss", "sup_mix=0.2"))
    assert mixed.loss.sup_mix == 0.2 and mixed.data.exact_gt
    for bad, message in (("emr=0", "--loss expects NAME=VALUE"), ("sup_flow", "--loss expects"),
                         ("sup_flow=x", "is not a number")):
        with pytest.raises(EmrError, match=message):
            parse_loss_settings((bad,))


def test_real_intrinsics_can_be_given_per_folder(raw_root):
    left = str(raw_root / "2011_09_26" / "2011_09_26_drive_0001_sync" / "image_02" / "data")
    config = build_config(_options("--real-frames", left, "--real-frames", left,
                                   "--real-intrinsics", "100,100,50,40",
                                   "--real-intrinsics", "200,200,80,40"))
    assert config.data.folder_intrinsics() == ((100, 100, 50, 40), (200, 200, 80, 40))
    with pytest.raises(ValueError, match="one per real frame folder"):
        build_config(_options("--real-frames", left, "--real-intrinsics", "1,1,1,1",
                              "--real-intrinsics", "2,2,2,2"))


def test_camera_heights_and_dense_targets_reach_the_data_config(raw_root):
    left = str(raw_root / "2011_09_26" / "2011_09_26_drive_0001_sync" / "image_02" / "data")
    config = build_config(_options("--real-frames", left, "--real-frames", left,
                                   "--real-intrinsics", "100,100,50,40",
                                   "--real-camera-height", "1.65", "--real-camera-height", "0",
                                   "--dense-targets", "--loss", "l_h=0.5"))
    assert config.data.real_camera_heights == (1.65, 0.0) and config.data.dense_targets
    assert config.loss.l_h == 0.5
    assert not build_config(_options("--data", str(raw_root))).data.dense_targets
    with pytest.raises(ValueError, match="one height per real frame folder"):
        build_config(_options("--real-frames", left, "--real-frames", left,
                              "--real-intrinsics", "1,1,1,1", "--real-camera-height", "1.65"))


def test_real_frame_gaps_reach_the_datasets(raw_root):
    from models_src.train.data import build_dataset

    left = str(raw_root / "2011_09_26" / "2011_09_26_drive_0001_sync" / "image_02" / "data")
    config = build_config(_options("--real-frames", left, "--real-frames", left,
                                   "--real-intrinsics", "100,100,50,40",
                                   "--real-max-gap", "3", "--real-max-gap", "1"))
    assert config.data.real_max_gaps == (3, 1)
    parts = build_dataset(config.data, seed=0).datasets
    assert [part.max_gap for part in parts] == [3, 1]
    assert build_config(_options("--real-frames", left, "--real-intrinsics", "1,1,1,1")).data.folder_max_gaps() == (1,)


def test_saturation_reaches_the_data_config_and_the_augmentation(raw_root):
    config = build_config(_options("--data", str(raw_root), "--saturation", "0,1.5"))
    assert config.data.saturation == (0.0, 1.5)
    assert build_config(_options("--data", str(raw_root))).data.saturation is None
    assert build_dataset(config.data, seed=0).augment.saturation == (0.0, 1.5)
    for text in ("1.5", "a,b", "1,0.5"):
        with pytest.raises(EmrError, match="--saturation"):
            build_config(_options("--data", str(raw_root), "--saturation", text))


def test_grey_p_reaches_the_data_config_and_the_augmentation(raw_root):
    config = build_config(_options("--data", str(raw_root), "--grey-p", "0.2"))
    assert config.data.grey_p == 0.2
    assert build_config(_options("--data", str(raw_root))).data.grey_p == 0.0
    assert build_dataset(config.data, seed=0).augment.grey_p == 0.2


def test_disp_ref_width_reaches_the_model_config(raw_root):
    config = build_config(_options("--data", str(raw_root), "--disp-ref-width", "1600"))
    assert config.model.depth.disp_ref_width == 1600
    assert build_config(_options("--data", str(raw_root))).model.depth.disp_ref_width == 1280


def test_stage_0_on_a_tree_without_exact_ground_truth_fails_in_one_line(raw_root, tmp_path):
    result = _invoke("--data", str(raw_root), "--stage", "0", "--out", str(tmp_path / "r"), *TINY)
    assert result.exit_code == 2, result.output
    assert "emr_exact is missing" in result.output and "emr synth raw --exact" in result.output
    assert len(result.output.strip().splitlines()) == 1
    assert not (tmp_path / "r" / "final.pt").exists()


def test_parse_size():
    assert parse_size("640x192", "--crop") == (640, 192)
    with pytest.raises(EmrError):
        parse_size("0x192", "--crop")


def test_missing_torch_is_reported_in_one_line(tmp_path):
    code = (
        "import sys; sys.modules['torch'] = None\n"
        "from emr_infer.cli import main\n"
        f"main(['train', '--out', {str(tmp_path / 'r')!r}])\n")
    run = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 2
    assert run.stderr.strip() == "emr: error: emr train needs torch: pip install 'emr[train]'"


def test_cli_module_imports_no_torch():
    code = "import sys, models_src.train.cli; print('torch' in sys.modules)"
    run = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert run.stdout.strip() == "False", run.stderr


def _options(*args: str) -> dict:
    """The options ``emr train`` parses from ``args`` (every other option at its default)."""
    from models_src.train.cli import train_cmd

    return train_cmd.make_context("train", ["--out", "unused", *args]).params


@pytest.mark.parametrize("recipe, iters, teacher", [("paper", None, True), ("fast", None, False),
                                                    ("fast", 6, False)])
def test_recipe_sets_the_training_iterations_and_the_depth_teacher(recipe, iters, teacher):
    config = build_config(_options("--recipe", recipe, *(["--iters", str(iters)] if iters else [])))
    expected = iters if iters is not None else {"paper": 12, "fast": 4}[recipe]
    assert config.iters == expected and config.loss.stage2_teacher is teacher
