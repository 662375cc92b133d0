"""The runtime package and its torch-free commands must work without importing torch."""

import subprocess
import sys

import pytest

CHECK = """
import sys
from click.testing import CliRunner
import emr_infer, emr_infer.cli, emr_infer.geometry.motion, emr_infer.contract
from emr_infer.cli import main
runner = CliRunner()
for args in ({args}):
    result = runner.invoke(main, list(args))
    assert result.exit_code == 0, (args, result.output)
print('torch' in sys.modules)
"""


@pytest.mark.parametrize("args", [
    ("--help",), ("--version",), ("eval", "--help"), ("synth", "--help"), ("infer", "--help"),
    ("odometry", "--help"), ("bench", "--help"), ("card", "--help"),
    ("curves", "--help"),
])
def test_cli_does_not_import_torch(args):
    code = CHECK.format(args=repr((args,)))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "False", out.stdout + out.stderr


def test_from_real_runs_without_torch(tmp_path):
    """``emr synth from-real`` end to end, the bundled model's depth included, in a process
    that never imports torch."""
    from pathlib import Path

    frames = Path(__file__).parents[2] / "samples" / "real_frames" / "kitti_raw_2011_09_26_unknown_drive"
    args = ("synth", "from-real", "--images", str(frames), "--calib", str(frames / "intrinsics.txt"),
            "--out", str(tmp_path / "tree"), "--pairs", "1")
    code = CHECK.format(args=repr((args,)))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "False", out.stdout + out.stderr
    assert (tmp_path / "tree" / "2001_01_01" / "2001_01_01_drive_0000_sync" / "emr_pair.json").is_file()
