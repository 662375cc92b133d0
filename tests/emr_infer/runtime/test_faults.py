"""A batch ``emr infer`` killed mid-run (SIGTERM, SIGKILL), then rerun: the same bytes as an
uninterrupted run, and no work folder left behind."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from emr_infer.runtime.outputs import MARKER

FRAMES = 8
#: Results that must be complete before the signal is sent (so it lands mid-run).
BEFORE_SIGNAL = 2


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("frames")
    rng = np.random.default_rng(0)
    for i in range(FRAMES):
        assert cv2.imwrite(str(root / f"{i:03d}.png"), rng.integers(0, 256, (192, 640, 3), dtype=np.uint8))
    return root


def _command(folder: Path, out: Path, model: Path) -> list[str]:
    return [sys.executable, "-m", "emr_infer.cli", "infer", str(folder), "-o", str(out),
            "--model", str(model), "--threads", "1", "--intrinsics", "700,700,320,96"]


def _env(tmp_path: Path) -> dict[str, str]:
    return {**os.environ, "EMR_CACHE_DIR": str(tmp_path / "cache"), "OMP_NUM_THREADS": "1"}


def _files(out: Path) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


def _complete(out: Path) -> int:
    return sum(1 for _ in out.glob(f"*/{MARKER}")) if out.is_dir() else 0


@pytest.fixture(scope="module")
def reference(folder, fixture_model, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("reference")
    subprocess.run(_command(folder, tmp / "out", fixture_model), env=_env(tmp), check=True,
                   capture_output=True)
    return _files(tmp / "out")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_a_killed_batch_reruns_to_the_same_bytes_and_leaves_no_work_folder(
        folder, fixture_model, reference, tmp_path, sig):
    out = tmp_path / "out"
    child = subprocess.Popen(_command(folder, out, fixture_model), env=_env(tmp_path),
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while _complete(out) < BEFORE_SIGNAL and child.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    child.send_signal(sig)
    _, stderr = child.communicate(timeout=60)
    if child.returncode == 0:
        pytest.skip("the run ended before the signal landed")
    if sig == signal.SIGTERM:
        assert child.returncode == 143 and stderr.decode().strip().endswith("emr: terminated")
        assert not list(out.glob(".*partial-*"))  # unwound: its work folder went with it
    else:
        assert child.returncode == -signal.SIGKILL
    assert _complete(out) < FRAMES - 1
    rerun = subprocess.run(_command(folder, out, fixture_model), env=_env(tmp_path),
                           capture_output=True)
    assert rerun.returncode == 0, rerun.stderr
    assert not [p for p in out.rglob("*partial-*")]
    assert _files(out) == reference
