"""``emr bench``: time the onnxruntime path (and torch eager on the same weights) and print a table.

Parses the options, calls :func:`emr_infer.report.bench.run_bench` and prints; the measuring happens
in worker subprocesses, so this command imports torch in none of its own code paths.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import click
from rich.console import Console
from rich.table import Table

from emr_infer.errors import EmrError

if TYPE_CHECKING:
    from emr_infer.report.bench import BenchRequest
    from emr_infer.report.bench_folder import FolderSpec


def _fmt(value: float | None, digits: int = 1) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _label(model: str, training: object) -> str:
    """The model's file name (or label), marked untrained when its weights are."""
    name = Path(model).name if model.endswith(".onnx") else model
    untrained = isinstance(training, str) and "untrained" in training
    return f"{name} (untrained)" if untrained and "untrained" not in name else name


def bench_table(rows) -> Table:
    """One line per measurement."""
    table = Table(title="emr bench (per pair, batch 1)")
    for name in ("backend", "model", "size", "N", "threads", "session", "median ms", "p90 ms", "pairs/s",
                 "start-up s (cold / cached)", "peak RSS MiB", "file MiB"):
        table.add_column(name, justify="left" if name in ("backend", "model", "session") else "right")
    for row in rows:
        startup = _fmt(row.startup_s, 2) + ("" if row.startup_cached_s is None else f" / {row.startup_cached_s:.2f}")
        session = row.session if row.backend == "onnxruntime" else "-"
        table.add_row(row.backend, _label(row.model, row.training), row.size, str(row.iters), str(row.threads),
                      session, _fmt(row.median_ms), _fmt(row.p90_ms), _fmt(row.throughput_pairs_s, 2),
                      startup, _fmt(row.peak_rss_mb, 0), _fmt(row.model_mb))
    return table


def stages_table(stages) -> Table:
    """The onnxruntime per-stage kernel times."""
    table = Table(title="onnxruntime kernel time per stage (profiled)", min_width=48)
    for name in ("stage", "ms", "share %"):
        table.add_column(name, justify="left" if name == "stage" else "right")
    for stage in stages:
        table.add_row(str(stage["stage"]), _fmt(stage["ms"], 2), _fmt(100 * stage["share"]))
    return table


def folder_table(rows) -> Table:
    """One line per folder run, the model-only rate of the same process beside it."""
    table = Table(title="emr infer on a folder (end to end, default outputs unless --format)")
    for name in ("frames", "pairs", "formats", "prefetch", "threads", "wall s", "pairs/s", "model-only pairs/s",
                 "share %", "peak RSS MiB", "MB a pair"):
        table.add_column(name, justify="left" if name in ("frames", "formats") else "right")
    for row in rows:
        table.add_row(row.frame_size, str(row.pairs), row.formats, str(row.depth), str(row.threads), _fmt(row.wall_s, 2),
                      _fmt(row.pairs_s, 2), _fmt(row.model_pairs_s, 2), _fmt(100 * row.share_of_model_rate),
                      _fmt(row.peak_rss_mb, 0), _fmt(row.output_mb_per_pair))
    return table


@click.command("bench")
@click.option("--model", help="ONNX file to time (default: the export of the torch source, else the bundled model).")
@click.option("--size", "size_text", help="Model size WIDTHxHEIGHT for an export (default 640x192); with --model "
                                          "it must match the file.")
@click.option("--iters", type=click.IntRange(min=1), help="Iterations N for an export (default 12); with --model "
                                                          "it must match the file.")
@click.option("--runs", type=click.IntRange(min=1), default=10, show_default=True, help="Timed runs per backend.")
@click.option("--warmup", type=click.IntRange(min=0), default=1, show_default=True, help="Untimed runs before them.")
@click.option("--threads", type=click.IntRange(min=1),
              help="Intra-op threads of both backends (default: the usable cores).")
@click.option("--providers", help="onnxruntime execution providers in priority order, e.g. cuda,cpu.")
@click.option("--torch-checkpoint", type=click.Path(dir_okay=False),
              help="Also time torch eager on this checkpoint (the one --model was exported from).")
@click.option("--torch-config", type=click.Choice(("compact", "paper")),
              help="Time a randomly initialised preset (untrained) on both backends.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of --torch-config's weights.")
@click.option("--profile", is_flag=True, help="Also profile onnxruntime per stage (node-name prefix).")
@click.option("--session", "sessions", multiple=True,
              help="onnxruntime session settings, one row each (repeat to compare): key=value pairs of mode "
                   "(sequential|parallel), inter_op, mem_pattern (0|1), arena (0|1), opt "
                   "(disabled|basic|extended|all), quick_start (0|1: a cold cache's first runs on the "
                   "unoptimised graph; the cold start-up is timed without it); default: the Predictor's.")
@click.option("--folder", type=click.Path(exists=True, path_type=Path),
              help="Also run emr infer end to end on this folder of frames (or pair list), once per --prefetch.")
@click.option("--pairs", type=click.IntRange(min=1), default=10, show_default=True,
              help="How many pairs of --folder (the first ones).")
@click.option("--format", "format_text", default="npz,kitti", show_default=True, help="--folder's output groups.")
@click.option("--prefetch", "prefetch_text", default="0,2", show_default=True,
              help="--folder's prefetch depths to compare (comma separated).")
@click.option("--intrinsics", help="fx,fy,cx,cy of --folder's frames (default: the KITTI-like camera).")
@click.option("--json", "json_path", type=click.Path(path_type=Path, dir_okay=False),
              help="Write the rows (one per measurement) to this JSON file.")
def bench(model: str | None, size_text: str | None, iters: int | None, runs: int, warmup: int, threads: int | None,
          providers: str | None, torch_checkpoint: str | None, torch_config: str | None, seed: int, profile: bool,
          sessions: tuple[str, ...], folder: Path | None, pairs: int, format_text: str, prefetch_text: str, intrinsics: str | None,
          json_path: Path | None) -> None:
    """Latency, throughput, start-up time and peak memory of emr inference."""
    from emr_infer.report.bench import BenchRequest, parse_size, rows_json, run_bench
    from emr_infer.runtime.tuning import parse_tuning
    from emr_infer.atomic import atomic_write_text

    provider_list = tuple(p.strip() for p in providers.split(",") if p.strip()) if providers else None
    request = BenchRequest(model=model, size_wh=parse_size(size_text) if size_text else None, iters=iters, runs=runs,
                           warmup=warmup, threads=threads, providers=provider_list, torch_checkpoint=torch_checkpoint,
                           torch_config=torch_config, seed=seed, profile=profile,
                           sessions=tuple(parse_tuning(text).text() for text in sessions) or ("default",))
    console = Console()
    if not console.is_terminal:  # a log or a pipe: keep every column readable
        console = Console(width=160)
    err = Console(stderr=True)
    notes = (lambda message: err.print(f"emr bench: {message}", highlight=False, soft_wrap=True)
             ) if err.is_terminal else (lambda message: None)
    folder_spec = _folder_spec(request, folder, pairs, format_text, intrinsics) if folder is not None else None
    depths = _depths(prefetch_text)
    rows = run_bench(request, note=notes)
    if not rows:
        raise EmrError("nothing was measured")
    console.print(bench_table(rows))
    for row in rows:
        if row.stages:
            console.print(stages_table(row.stages))
    folder_rows = []
    if folder_spec is not None:
        from emr_infer.report.bench_folder import run_folder_bench

        folder_rows = run_folder_bench(folder_spec, depths, note=notes)
        console.print(folder_table(folder_rows))
    if json_path is not None:
        import json
        from dataclasses import asdict

        text = rows_json(rows) if folder_spec is None else json.dumps(
            {"bench": json.loads(rows_json(rows)), "folder": [asdict(r) for r in folder_rows]}, indent=2) + "\n"
        atomic_write_text(json_path, text)


def _depths(text: str) -> tuple[int, ...]:
    """``--prefetch "0,2"`` -> (0, 2)."""
    from emr_infer.runtime.pipeline import MAX_DEPTH

    try:
        depths = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        depths = ()
    if not depths or min(depths) < 0 or max(depths) > MAX_DEPTH:
        raise EmrError(f"--prefetch expects depths >= 0 and at most {MAX_DEPTH} such as 0,2; got {text!r}")
    return depths


def _folder_spec(request: BenchRequest, folder: Path, pairs: int, format_text: str,
                 intrinsics: str | None) -> FolderSpec:
    """The folder run's spec: the ONNX file the bench times (not a temporary export)."""
    from emr_infer.cli.infer_cmd import parse_intrinsics
    from emr_infer.report.bench import default_threads
    from emr_infer.report.bench_folder import FolderSpec
    from emr_infer.runtime.outputs import parse_formats
    from emr_infer.runtime.predictor import resolve_model_path

    if request.model is None and (request.torch_checkpoint or request.torch_config):
        raise EmrError("--folder times an ONNX file: give it as --model (with --torch-checkpoint for torch)")
    K = parse_intrinsics(intrinsics).as_array().tolist() if intrinsics else None
    return FolderSpec(model=str(resolve_model_path(request.model)), folder=str(folder), pairs=pairs,
                      formats=parse_formats(format_text), depth=0, threads=request.threads or default_threads(),
                      runs=request.runs, intrinsics=None if K is None else tuple(K))
