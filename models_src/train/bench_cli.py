"""``emr train-bench``: time training steps (phases, samples/s, memory) of one or more checkouts.

Parses, calls :func:`models_src.train.bench.run_train_bench` and prints a table (and JSON). The
measuring runs in worker subprocesses; this module needs neither torch nor a model.

Examples::

    emr train-bench                                   # this checkout, compact, stages 1 and 2
    git worktree add /tmp/old HEAD~1
    emr train-bench --tree /tmp/old --tree . --rounds 2 --json bench.json
    emr train-bench --stage 2 --variant train.iters=4 --profile
"""

from __future__ import annotations

import sys
from pathlib import Path

import click
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from emr_infer.errors import EmrError


def _label(row) -> str:
    """The tree's folder name, with a variant's overrides (escaped: rich reads [...] as markup)."""
    name = Path(row.tree).name or row.tree
    if row.overrides:
        name += " [" + ", ".join(f"{s}.{k}={v}" for s, kv in row.overrides.items() for k, v in kv.items()) + "]"
    return escape(name)


def bench_table(rows) -> Table:
    """One line per measurement; ``x`` is samples/s against the first row of the same stage and batch."""
    table = Table(title="emr train-bench (median over the timed steps; seconds a step)")
    for name in ("tree", "stage", "batch", "N", "samples/s", "x", "median", "p90", "data", "forward", "loss",
                 "backward", "optim", "peak RSS MiB"):
        table.add_column(name, justify="left" if name == "tree" else "right")
    first: dict[tuple[int, int], float] = {}
    for row in rows:
        base = first.setdefault((row.stage, row.batch_size), row.samples_per_s)
        phases = [f"{row.phases[p]:.2f}" for p in ("data", "forward", "loss", "backward", "optimizer")]
        table.add_row(_label(row), str(row.stage), str(row.batch_size), str(row.iters),
                      f"{row.samples_per_s:.3f}", f"{row.samples_per_s / base:.2f}", f"{row.median_s:.2f}",
                      f"{row.p90_s:.2f}", *phases, f"{row.peak_rss_mb:.0f}")
    return table


def profile_table(row) -> Table:
    """Top ops of the profiled step and the achieved convolution/matmul rate."""
    prof = row.profile
    rate = prof["gflop"] / row.median_s
    table = Table(title=f"{_label(row)} stage {row.stage} batch {row.batch_size}: {prof['gflop']:.1f} "
                        f"GFLOP a step (conv + matmul, fwd + bwd) = {rate:.1f} GFLOP/s at the median step; "
                        f"float32 matmul {prof['matmul_gflops']:.1f} GFLOP/s ({100 * rate / prof['matmul_gflops']:.0f} %)")
    for name in ("op (self CPU time)", "ms", "share %", "calls"):
        table.add_column(name, justify="left" if name.startswith("op") else "right")
    for op in prof["top_ops"]:
        table.add_row(op["op"], f"{op['ms']:.0f}", f"{100 * op['share']:.1f}", str(op["calls"]))
    return table


@click.command("train-bench")
@click.option("--tree", "trees", multiple=True, type=click.Path(file_okay=False, exists=True),
              help="emr checkout to time (repeatable, e.g. a worktree of an older commit); default: this one.")
@click.option("--config", "preset", type=click.Choice(["compact", "paper"]), default="compact",
              show_default=True, help="Model preset and its training sizes.")
@click.option("--stage", type=click.Choice(["1", "2", "both"]), default="both", show_default=True)
@click.option("--batch-size", "batch_sizes", multiple=True, type=click.IntRange(min=1),
              help="Batch size (repeatable; default 4 for stage 1 and 2 for stage 2).")
@click.option("--iters", type=click.IntRange(min=1), default=6, show_default=True,
              help="Refinement iterations N of stage 2.")
@click.option("--steps", type=click.IntRange(min=1), default=10, show_default=True, help="Timed steps.")
@click.option("--warmup", type=click.IntRange(min=0), default=2, show_default=True, help="Untimed steps first.")
@click.option("--threads", type=click.IntRange(min=1), default=2, show_default=True, help="torch threads.")
@click.option("--workers", type=click.IntRange(min=0), default=2, show_default=True,
              help="Data-loading processes (as emr train's --workers).")
@click.option("--rounds", type=click.IntRange(min=1), default=1, show_default=True,
              help="Repeat every measurement, trees interleaved (drift of a shared machine averages out).")
@click.option("--variant", "variants", multiple=True,
              help="Also time the last --tree with config overrides, e.g. train.iters=4,loss.zeta=0.8 (repeatable).")
@click.option("--profile", is_flag=True, help="Also profile one step: top ops, GFLOP and the matmul rate.")
@click.option("--data", type=click.Path(file_okay=False, exists=True),
              help="A synthetic raw tree to read (default: a small one generated for the run).")
@click.option("--json", "json_path", type=click.Path(path_type=Path, dir_okay=False),
              help="Write the rows to this JSON file.")
def train_bench_cmd(trees, preset, stage, batch_sizes, iters, steps, warmup, threads, workers, rounds, variants,
                    profile, data, json_path) -> None:
    """Time training steps: samples/s, phases (data/forward/loss/backward/optimiser), peak RSS."""
    from emr_infer.atomic import atomic_write_text
    from models_src.train.bench import TrainBenchRequest, parse_variant, rows_json, run_train_bench

    stages = {"1": (1,), "2": (2,), "both": (1, 2)}[stage]
    default = {1: (4,), 2: (2,)}
    sizes = {s: tuple(batch_sizes) if batch_sizes else default[s] for s in stages}
    here = str(Path(__file__).resolve().parents[2])
    request = TrainBenchRequest(trees=tuple(trees) or (here,), preset=preset, stages=stages, batch_sizes=sizes,
                                iters=iters, steps=steps, warmup=warmup, threads=threads, workers=workers,
                                rounds=rounds, variants=tuple(parse_variant(v) for v in variants),
                                profile=profile, data=data)
    console = Console(stderr=True)
    rows = run_train_bench(request, note=lambda message: console.print(f"[dim]{message}[/dim]"))
    out = Console() if sys.stdout.isatty() else Console(width=200)  # a log or pipe gets every column
    out.print(bench_table(rows))
    for row in rows:
        if row.profile:
            out.print(profile_table(row))
    if json_path is not None:
        try:
            atomic_write_text(json_path, rows_json(rows))
        except OSError as err:
            raise EmrError(f"cannot write {json_path}: {err.strerror}") from None


if __name__ == "__main__":  # a source checkout without an install (no entry point)
    from emr_infer.cli import standalone

    standalone(train_bench_cmd)
