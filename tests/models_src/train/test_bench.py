"""``emr train-bench``: a real (tiny) measurement through the CLI, variants, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from emr_infer.cli import main
from emr_infer.errors import EmrError
from models_src.train.bench import PHASES, SIZES, parse_variant
from models_src.train.config import train_preset

ROOT = Path(__file__).resolve().parents[3]


def test_one_stage1_step_of_this_checkout_gives_a_complete_row(tmp_path):
    out = tmp_path / "bench.json"
    result = CliRunner().invoke(main, ["train-bench", "--tree", str(ROOT), "--stage", "1", "--batch-size", "1",
                                       "--steps", "1", "--warmup", "0", "--workers", "0", "--threads", "1",
                                       "--variant", "train.channels_last=false", "--json", str(out)])
    assert result.exit_code == 0, result.output
    rows = json.loads(out.read_text())
    assert [r["overrides"] for r in rows] == [{}, {"train": {"channels_last": False}}]
    for row in rows:
        assert row["stage"] == 1 and row["batch_size"] == 1 and row["steps"] == 1
        assert row["median_s"] > 0 and row["samples_per_s"] == pytest.approx(1 / row["median_s"])
        assert set(row["phases"]) == set(PHASES) and row["phases"]["forward"] > 0
        assert sum(row["phases"].values()) == pytest.approx(row["median_s"], rel=1e-6)
        assert row["peak_rss_mb"] > 100
    assert "emr train-bench" in result.output and "samples/s" in result.output
    assert "[train.channels_last=False]" in result.output  # the variant's label survives rich markup


def test_a_folder_that_is_not_a_checkout_is_refused(tmp_path):
    result = CliRunner().invoke(main, ["train-bench", "--tree", str(tmp_path)])
    assert result.exit_code == 2 and "is not an emr checkout" in result.output


def test_a_variant_the_tree_does_not_know_is_reported_in_one_line():
    result = CliRunner().invoke(main, ["train-bench", "--stage", "1", "--batch-size", "1", "--steps", "1",
                                       "--warmup", "0", "--workers", "0", "--variant", "loss.no_such_weight=1"])
    assert result.exit_code == 2
    assert "has no field(s) ['no_such_weight']" in result.output


@pytest.mark.parametrize("text, expected", [
    ("train.iters=4", {"train": {"iters": 4}}),
    ("train.iters=4, loss.stage2_teacher=false", {"train": {"iters": 4}, "loss": {"stage2_teacher": False}}),
    ("loss.ssim_padding=reflect", {"loss": {"ssim_padding": "reflect"}}),
])
def test_parse_variant(text, expected):
    assert parse_variant(text) == expected


@pytest.mark.parametrize("text", ["iters=4", "optim.lr=1", "", "train.iters"])
def test_bad_variants_raise(text):
    with pytest.raises(EmrError):
        parse_variant(text)


@pytest.mark.parametrize("preset", sorted(SIZES))
def test_the_benchmark_sizes_are_the_presets_training_sizes(preset):
    data = train_preset(preset).data
    assert SIZES[preset] == (data.resize_wh, data.crop_wh)
