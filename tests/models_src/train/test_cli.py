"""``emr train``: a compact smoke run, refusals, the missing-torch message, lazy imports."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from emr_infer.cli import SUBCOMMANDS, main
from emr_infer.errors import EmrError
from models_src.train.cli import build_config, parse_epochs, parse_size
from models_src.train.log import LOG_NAME, read_log

ROOT = Path(__file__).resolve().parents[3]
TINY = ["--resize", "80x72", "--crop", "64x64", "--iters", "2", "--batch-size", "1",
        "--workers", "0", "--quiet"]


@pytest.fixture(autouse=True)
def registered(monkeypatch):
    """``train`` in the CLI group (the lead registers it in emr_infer/cli/__init__.py)."""
    monkeypatch.setitem(SUBCOMMANDS, "train", "models_src.train.cli:train_cmd")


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


def test_resume_refuses_to_change_the_config(tmp_path):
    result = _invoke("--out", str(tmp_path), "--resume", "--iters", "3")
    assert result.exit_code == 2 and "cannot change ['iters']" in result.output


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


@pytest.mark.parametrize("text, stages, epochs", [("3", (1, 2), (3, 3)), ("3", (2,), (0, 3)),
                                                  ("2,5", (1,), (2, 5))])
def test_parse_epochs(text, stages, epochs):
    assert parse_epochs(text, stages) == epochs


def test_parse_size():
    assert parse_size("640x192", "--crop") == (640, 192)
    with pytest.raises(EmrError):
        parse_size("0x192", "--crop")


def test_missing_torch_is_reported_in_one_line(tmp_path):
    code = (
        "import sys; sys.modules['torch'] = None\n"
        "from emr_infer.cli import SUBCOMMANDS, main\n"
        "SUBCOMMANDS['train'] = 'models_src.train.cli:train_cmd'\n"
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
