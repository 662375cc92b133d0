"""``emr export``: argument errors end in one line, and without torch it says how to install it."""

from __future__ import annotations

import subprocess
import sys

import click
import pytest
from click.testing import CliRunner

from emr_infer.cli import main
from export.cli import INSTALL_HINT, parse_size

NO_TORCH = """
import sys
sys.modules['torch'] = None  # import torch now raises ImportError
from emr_infer.cli import main
main(['export', '--config', 'compact', '--random-init', '--out', sys.argv[1]])
"""

NOTHING = ("nothing to export: give --checkpoint CKPT, or --config compact|paper --random-init "
           "(a config alone has no weights)")


@pytest.fixture
def emr():
    """The emr group; ``export`` joins it through its entry point."""
    return main


def test_without_torch_says_how_to_install(tmp_path):
    out = tmp_path / "m.onnx"
    run = subprocess.run([sys.executable, "-c", NO_TORCH, str(out)], capture_output=True, text=True)
    assert run.returncode == 2, run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("emr: error: emr export needs torch")
    assert INSTALL_HINT in lines[0]
    assert not out.exists()


@pytest.mark.parametrize(("args", "message"), [
    (["--fp16", "--int8"], "--fp16 and --int8 exclude each other"),
    (["--config", "compact"], NOTHING),
    (["--random-init"], NOTHING),
    (["--checkpoint", "c.pt", "--config", "compact", "--random-init"],
     "give either --checkpoint or --config with --random-init, not both"),
    (["--checkpoint", "missing.pt"], "checkpoint not found: missing.pt"),
])
def test_bad_arguments_end_in_one_line(emr, tmp_path, args, message):
    pytest.importorskip("torch")
    result = CliRunner().invoke(emr, ["export", *args, "--out", str(tmp_path / "m.onnx")])
    assert result.exit_code == 2
    assert result.output.strip().splitlines()[-1] == f"emr: error: {message}"
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(("text", "size"), [("640x192", (640, 192)), ("320X96", (320, 96))])
def test_parse_size(text, size):
    assert parse_size(None, None, text) == size


@pytest.mark.parametrize("text", ["640", "640x", "axb", "1x2x3", "100000x100000", "4x192", "640x0"])
def test_parse_size_refuses(text):
    with pytest.raises(click.BadParameter, match="WIDTHxHEIGHT"):
        parse_size(None, None, text)


def test_iters_beyond_the_cap_are_refused(emr, tmp_path):
    result = CliRunner().invoke(emr, ["export", "--iters", "100000", "--out", str(tmp_path / "m.onnx")])
    assert result.exit_code == 2 and "100000 is not in the range 1<=x<=100" in result.output
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_export_command_end_to_end(emr, tmp_path):
    pytest.importorskip("torch")
    out = tmp_path / "m.onnx"
    result = CliRunner().invoke(emr, ["export", "--config", "compact", "--random-init", "--iters", "1",
                                      "--size", "128x64", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "untrained" in result.output and f"wrote {out}" in result.output
    assert out.is_file()
