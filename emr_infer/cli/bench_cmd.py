"""``emr bench``: time the onnxruntime path (and torch eager on the same weights) and print a table.

Parses the options, calls :func:`emr_infer.report.bench.run_bench` and prints; the measuring happens
in worker subprocesses, so this command imports torch in none of its own code paths.
"""

from __future__ import annotations

from pathlib import Path

import click
from rich.console import Console
from rich.table import Table

from emr_infer.errors import EmrError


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
    for name in ("backend", "model", "size", "N", "threads", "median ms", "p90 ms", "pairs/s",
                 "start-up s (cold / cached)", "peak RSS MiB", "file MiB"):
        table.add_column(name, justify="left" if name in ("backend", "model") else "right")
    for row in rows:
        startup = _fmt(row.startup_s, 2) + ("" if row.startup_cached_s is None else f" / {row.startup_cached_s:.2f}")
        table.add_row(row.backend, _label(row.model, row.training), row.size, str(row.iters),
                      str(row.threads), _fmt(row.median_ms), _fmt(row.p90_ms), _fmt(row.throughput_pairs_s, 2),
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
@click.option("--json", "json_path", type=click.Path(path_type=Path, dir_okay=False),
              help="Write the rows (one per measurement) to this JSON file.")
def bench(model: str | None, size_text: str | None, iters: int | None, runs: int, warmup: int, threads: int | None,
          providers: str | None, torch_checkpoint: str | None, torch_config: str | None, seed: int, profile: bool,
          json_path: Path | None) -> None:
    """Latency, throughput, start-up time and peak memory of emr inference."""
    from emr_infer.report.bench import BenchRequest, parse_size, rows_json, run_bench
    from emr_infer.atomic import atomic_write_text

    provider_list = tuple(p.strip() for p in providers.split(",") if p.strip()) if providers else None
    request = BenchRequest(model=model, size_wh=parse_size(size_text) if size_text else None, iters=iters, runs=runs,
                           warmup=warmup, threads=threads, providers=provider_list, torch_checkpoint=torch_checkpoint,
                           torch_config=torch_config, seed=seed, profile=profile)
    console = Console()
    if not console.is_terminal:  # a log or a pipe: keep every column readable
        console = Console(width=160)
    err = Console(stderr=True)
    notes = (lambda message: err.print(f"emr bench: {message}", highlight=False, soft_wrap=True)
             ) if err.is_terminal else (lambda message: None)
    rows = run_bench(request, note=notes)
    if not rows:
        raise EmrError("nothing was measured")
    console.print(bench_table(rows))
    for row in rows:
        if row.stages:
            console.print(stages_table(row.stages))
    if json_path is not None:
        atomic_write_text(json_path, rows_json(rows))
