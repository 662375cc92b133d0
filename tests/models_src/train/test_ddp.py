"""DistributedDataParallel: two CPU processes (gloo) under torchrun end with identical weights."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import torch

from models_src.train.log import LOG_NAME, read_log

WORKER = Path(__file__).with_name("ddp_worker.py")


def test_two_gloo_ranks_train_to_identical_weights(raw_root, tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node",
               "2", str(WORKER), str(raw_root), str(tmp_path)]
    run = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    ranks = [torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in (0, 1)]
    start = torch.load(tmp_path / "last.pt", weights_only=True)["state_dict"]
    for name, value in ranks[0].items():
        assert torch.equal(value, ranks[1][name]), name
        assert torch.equal(value, start[name]), name
    # two pairs over two ranks: one step per epoch, so one step of each stage, logged once
    assert [(r["step"], r["stage"]) for r in read_log(tmp_path / LOG_NAME)] == [(1, 1), (2, 2)]
    assert any(not torch.equal(ranks[0][k], v) for k, v in _initial().items())


def _initial() -> dict[str, torch.Tensor]:
    """The weights before training (the trainer seeds with the config's seed, 0)."""
    from models_src.build import build_model
    from tests.models_src.train.helpers import tiny_model

    torch.manual_seed(0)
    return build_model(tiny_model()).state_dict()
