"""``emr bench``: rows and statistics on the TEST FIXTURE model, the per-stage profile parser, the
subprocess workers' torch-freedom, and usage errors; one slow run against torch eager on an
untrained compact export."""

import json
import subprocess
import sys

import pytest
from click.testing import CliRunner

from emr_infer.cli import main
from emr_infer.report.bench import BenchSpec, parse_size
from emr_infer.report.bench_workers import _module_path, profile_stages, time_calls, timing_stats
from tests.emr_infer.cli.test_eval_cli import TORCH_FREE

REQUIRED_KEYS = ("backend", "model", "size", "iters", "threads", "median_ms", "p90_ms", "peak_rss_mb", "startup_s")


def run(*args):
    return CliRunner().invoke(main, ["bench", *map(str, args)])


@pytest.fixture(scope="module")
def fixture_rows(fixture_model, tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "rows.json"
    result = run("--model", fixture_model, "--runs", 5, "--threads", 1, "--profile", "--json", out)
    assert result.exit_code == 0, result.output
    return json.loads(out.read_text()), result.output


def test_fixture_row_keys_and_values(fixture_rows, fixture_model):
    (row,) = fixture_rows[0]
    assert all(key in row for key in REQUIRED_KEYS)
    assert (row["backend"], row["model"], row["size"], row["iters"], row["threads"]) == (
        "onnxruntime", str(fixture_model), "320x96", 0, 1)
    assert 0 < row["min_ms"] <= row["median_ms"] <= row["p90_ms"] and row["runs"] == 5
    assert row["startup_s"] > 0 and row["startup_cached_s"] > 0 and row["peak_rss_mb"] > 10
    assert row["model_mb"] == pytest.approx(fixture_model.stat().st_size / 2**20)
    assert row["training"] == "untrained (test fixture)" and row["providers"] == ["CPUExecutionProvider"]


def test_fixture_profile_groups_unnamed_nodes_by_op(fixture_rows):
    (row,) = fixture_rows[0]
    stages = {s["stage"]: s for s in row["stages"]}
    assert {"Div", "Mul", "Concat"} <= set(stages)  # the fixture's nodes carry no names
    assert sum(s["share"] for s in row["stages"]) == pytest.approx(1.0)


def test_fixture_table_is_printed(fixture_rows):
    output = fixture_rows[1]
    assert "emr bench" in output and "onnxruntime" in output and "kernel time per stage" in output


def test_one_onnxruntime_row_per_session_setting(fixture_model, tmp_path):
    out = tmp_path / "rows.json"
    result = run("--model", fixture_model, "--runs", 2, "--threads", 1, "--session", "default",
                 "--session", "mode=parallel, mem_pattern=0", "--json", out)
    assert result.exit_code == 0, result.output
    rows = json.loads(out.read_text())
    assert [row["session"] for row in rows] == ["default", "mode=parallel,mem_pattern=0"]
    assert "mode=parallel" in result.output


def test_timing_stats_golden():
    stats = timing_stats([0.001, 0.002, 0.003, 0.004, 0.005])
    assert stats["median_ms"] == pytest.approx(3.0) and stats["p90_ms"] == pytest.approx(4.6)
    assert stats["mean_ms"] == pytest.approx(3.0) and stats["min_ms"] == pytest.approx(1.0)
    assert stats["throughput_pairs_s"] == pytest.approx(5 / 0.015)


@pytest.mark.parametrize("warmup, calls, first_is_none", [(0, 3, True), (2, 5, False)])
def test_time_calls_counts_warmup_and_runs(warmup, calls, first_is_none):
    count = []
    first, times = time_calls(lambda: count.append(1), warmup, 3)
    assert len(count) == calls and len(times) == 3 and (first is None) == first_is_none


@pytest.mark.parametrize(
    "name, path",
    [
        ("/model/depth_net/encoder/conv1/Conv", ("model", "depth_net", "encoder", "conv1")),
        ("/model/MatMul_10/MatMulScaleFusion/", ("model",)),
        ("/model/Constant_3", ("model",)),
        ("/Concat_1", None),
        ("Constant_1800", None),
        ("ReorderInput", None),
    ],
)
def test_module_path(name, path):
    assert _module_path(name) == path


def test_profile_stages_cut_below_the_shared_prefix(tmp_path):
    def node(name, op, dur):
        return {"cat": "Node", "name": f"{name}_kernel_time", "dur": dur, "args": {"op_name": op}}

    events = [node("/model/depth_net/enc/Conv", "Conv", 3000), node("/model/depth_net/dec/Conv", "Conv", 1000),
              node("/model/update/Conv", "Conv", 1500), node("/model/update_1/Conv", "Conv", 500),
              node("/model/MatMul_2", "MatMul", 1000),
              node("reorder_1", "ReorderInput", 1000), {"cat": "Session", "name": "model_run", "dur": 99999}]
    (tmp_path / "p.json").write_text(json.dumps(events))
    stages = profile_stages(tmp_path / "p.json", runs=2)
    assert [(s["stage"], s["ms"]) for s in stages] == [
        ("/model/depth_net", 2.0), ("/model/update", 1.0), ("/model (own ops)", 0.5), ("ReorderInput", 0.5)]
    assert stages[0]["share"] == pytest.approx(0.5)


@pytest.mark.parametrize("text, size", [("640x192", (640, 192)), ("128X64", (128, 64))])
def test_parse_size(text, size):
    assert parse_size(text) == size


@pytest.mark.parametrize("text, message", [("100000x100000", "larger than 8192 pixels on a side"),
                                           ("0x10", "must be positive"), ("big", "expects WIDTHxHEIGHT")])
def test_parse_size_refuses(text, message):
    from emr_infer.errors import EmrError

    with pytest.raises(EmrError, match=message):
        parse_size(text)


def test_bench_without_a_torch_source_never_imports_torch(fixture_model):
    args = ["bench", "--model", str(fixture_model), "--runs", "2", "--threads", "1"]
    out = subprocess.run([sys.executable, "-c", TORCH_FREE.format(args=args)], capture_output=True, text=True)
    assert "EXIT 0" in out.stdout and "onnxruntime" in out.stdout, out.stdout + out.stderr
    assert out.stdout.strip().splitlines()[-1] == "TORCH False"


def test_onnxruntime_worker_never_imports_torch(fixture_model):
    spec = BenchSpec(model=str(fixture_model), runs=1, threads=1)
    code = ("import sys\nfrom emr_infer.report.bench import BenchSpec\n"
            "from emr_infer.report.bench_workers import onnxruntime_worker\n"
            f"onnxruntime_worker(BenchSpec(**{spec.__dict__!r}))\nprint('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.stdout.strip().splitlines()[-1] == "False", out.stdout + out.stderr


@pytest.mark.parametrize(
    "args, fragment",
    [
        (("--model", "{tmp}/absent.onnx"), "model not found"),
        (("--model", "{model}", "--size", "640x192"), "is 320x96; --size 640x192 differs"),
        (("--model", "{model}", "--iters", "12"), "unrolls N = 0; --iters 12 differs"),
        (("--model", "{model}", "--size", "640"), "--size expects WIDTHxHEIGHT"),
        (("--model", "{model}", "--torch-config", "compact"), "--torch-config builds new random weights"),
        (("--torch-config", "compact", "--torch-checkpoint", "{tmp}/c.pt"), "not both"),
        (("--model", "{model}", "--torch-checkpoint", "{tmp}/c.pt"), "checkpoint not found"),
    ],
)
def test_usage_errors(tmp_path, fixture_model, args, fragment):
    result = run(*(a.format(tmp=tmp_path, model=fixture_model) for a in args), "--runs", 1, "--threads", 1)
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("emr: error: ") and fragment in lines[0], result.stderr


@pytest.mark.slow
@pytest.mark.torch
def test_untrained_compact_against_torch_eager(tmp_path):
    pytest.importorskip("torch")
    out = tmp_path / "rows.json"
    result = run("--torch-config", "compact", "--size", "128x64", "--iters", 1, "--runs", 2, "--threads", 1,
                 "--json", out)
    assert result.exit_code == 0, result.output
    rows = json.loads(out.read_text())
    assert [r["backend"] for r in rows] == ["onnxruntime", "torch"]
    assert {r["model"] for r in rows} == {"compact (random init, seed 0, untrained)"}
    for row in rows:
        assert (row["size"], row["iters"]) == ("128x64", 1) and row["median_ms"] > 0 and row["peak_rss_mb"] > 0
    assert rows[1]["training"] == "untrained" and rows[0]["training"] == "untrained"
    assert rows[1]["versions"]["torch"] and rows[0]["model_mb"] > 0
