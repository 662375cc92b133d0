"""``emr train-bench``: how fast a training step is, split into its phases, for one or more checkouts.

Each measurement (one checkout, one stage, one batch size) runs in a fresh interpreter
(:mod:`models_src.train.bench_worker`) that imports that checkout's training code, builds the
real objective of a preset and times K steps after a warm-up on a small generated synthetic
tree, so an older commit (a worktree) and this one are timed side by side on the same machine
in one run. This module imports only the standard library and click at the top; torch is
imported by the workers.

Rows (:class:`TrainBenchRow`): samples/s (batch / median step), median and p90 step seconds, the
median of each phase (data, forward, loss, backward, optimiser) and the worker's peak RSS.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

from emr_infer.errors import EmrError

WORKER = Path(__file__).with_name("bench_worker.py")
PHASES = ("data", "forward", "loss", "backward", "optimizer")
#: Training sizes of the presets (resized frame, crop), as ``train_preset`` sets them (a copy:
#: importing that module imports torch; a test keeps the two equal).
SIZES = {"compact": ((400, 120), (320, 96)), "paper": ((800, 240), (640, 192))}
DATA_SEED = 424242
FRAMES_PER_DRIVE = 10


@dataclass(frozen=True)
class TrainBenchRow:
    """One measurement; times in seconds (medians over the timed steps)."""

    tree: str
    stage: int
    batch_size: int
    iters: int
    threads: int
    steps: int
    samples_per_s: float
    median_s: float
    p90_s: float
    phases: dict[str, float]
    peak_rss_mb: float
    overrides: dict[str, Any] = field(default_factory=dict)
    profile: dict[str, Any] | None = None


def parse_variant(text: str) -> dict[str, dict[str, Any]]:
    """``"train.iters=4,loss.zeta=0.8"`` -> ``{"train": {"iters": 4}, "loss": {"zeta": 0.8}}``.

    Values are JSON (numbers, true/false), else strings. Sections: ``loss`` (LossConfig),
    ``model`` (ModelConfig), ``train`` (TrainConfig).
    """
    variant: dict[str, dict[str, Any]] = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        key, sep, value = item.partition("=")
        section, dot, name = key.strip().partition(".")
        if not (sep and dot and name) or section not in ("loss", "model", "train"):
            raise EmrError(f"--variant expects loss.NAME=VALUE, model.NAME=VALUE or train.NAME=VALUE "
                           f"items separated by commas; got {item!r}")
        try:
            parsed = json.loads(value)
        except json.JSONDecodeError:
            parsed = value
        variant.setdefault(section, {})[name] = parsed
    if not variant:
        raise EmrError("--variant needs at least one loss/model/train.NAME=VALUE item")
    return variant


def ensure_data(root: Path, pairs: int, size_wh: tuple[int, int]) -> Path:
    """A synthetic raw tree with at least ``pairs`` training pairs at ``size_wh`` (reused if there)."""
    from emr_infer.synth.layouts import write_raw_tree

    drives = -(-pairs // (FRAMES_PER_DRIVE - 1))
    marker = root / f"bench_{size_wh[0]}x{size_wh[1]}_{drives}.done"
    if not marker.exists():
        write_raw_tree(root, drives, FRAMES_PER_DRIVE, DATA_SEED, size_wh)
        marker.write_text("ok\n")
    return root


def run_worker(spec: dict[str, Any], timeout_s: float | None = None) -> dict[str, Any]:
    """One measurement in a fresh interpreter; EmrError with the worker's one-line reason."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    try:
        done = subprocess.run([sys.executable, str(WORKER), json.dumps(spec)], capture_output=True,
                              text=True, env=env, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        raise EmrError(f"the training benchmark of {spec['tree']} ran past {timeout_s:g} s") from None
    lines = done.stdout.strip().splitlines()
    result = json.loads(lines[-1]) if lines and lines[-1].startswith("{") else None
    if result is None or "error" in result or done.returncode != 0:
        reason = result["error"] if result and "error" in result else \
            (done.stderr.strip().splitlines() or ["no output"])[-1]
        raise EmrError(f"training benchmark of {spec['tree']} (stage {spec['stage']}) failed: {reason}")
    return result


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    position = (len(ordered) - 1) * q
    low = int(position)
    high = min(low + 1, len(ordered) - 1)
    return ordered[low] + (ordered[high] - ordered[low]) * (position - low)


def summarise(tree: str, spec: dict[str, Any], results: list[dict[str, Any]]) -> TrainBenchRow:
    """One row from the results of one or more rounds of the same measurement."""
    steps = [s for r in results for s in r["steps"]]
    median = statistics.median(s["step"] for s in steps)
    profile = next((r for r in results if "top_ops" in r), None)
    return TrainBenchRow(
        tree=tree, stage=spec["stage"], batch_size=spec["batch_size"],
        iters=results[0].get("iters", spec["iters"]),
        threads=results[0]["threads"], steps=len(steps), samples_per_s=spec["batch_size"] / median,
        median_s=median, p90_s=_percentile([s["step"] for s in steps], 0.9),
        phases={p: statistics.median(s[p] for s in steps) for p in PHASES},
        peak_rss_mb=max(r["peak_rss_mb"] for r in results), overrides=spec.get("overrides") or {},
        profile=None if profile is None else {k: profile[k] for k in
                                              ("top_ops", "gflop", "flop_step_s", "matmul_gflops")})


@dataclass(frozen=True)
class TrainBenchRequest:
    """What ``emr train-bench`` measures (see the command's help).

    ``trees`` are measured as they are; each of ``variants`` (config overrides,
    ``{"loss": {...}, "train": {...}, "model": {...}}``) is measured on the last tree (list the
    older checkouts first: the table's speed-ups are against the first row).
    """

    trees: tuple[str, ...]
    preset: str = "compact"
    stages: tuple[int, ...] = (1, 2)
    batch_sizes: dict[int, tuple[int, ...]] = field(default_factory=lambda: {1: (4,), 2: (2,)})
    iters: int = 6
    steps: int = 10
    warmup: int = 2
    threads: int = 2
    workers: int = 2
    rounds: int = 1
    variants: tuple[dict[str, dict[str, Any]], ...] = ()
    profile: bool = False
    data: str | None = None
    seed: int = 0


def run_train_bench(request: TrainBenchRequest,
                    note: Callable[[str], None] = lambda message: None) -> list[TrainBenchRow]:
    """Every (tree, stage, batch) measurement, trees interleaved round by round."""
    for tree in request.trees:
        if not (Path(tree) / "models_src" / "train").is_dir():
            raise EmrError(f"{tree} is not an emr checkout (no models_src/train)")
    if request.steps < 1 or request.warmup < 0 or request.rounds < 1:
        raise EmrError("need --steps >= 1, --warmup >= 0 and --rounds >= 1")
    resize_wh, crop_wh = SIZES[request.preset]
    largest = max(b for sizes in request.batch_sizes.values() for b in sizes)
    pairs = largest * (request.warmup + request.steps + (2 if request.profile else 0))
    with tempfile.TemporaryDirectory(prefix="emr-train-bench-data-") as tmp:
        if request.data is None:
            note(f"generating a synthetic tree with {pairs} pairs at {resize_wh[0]}x{resize_wh[1]}")
        root = Path(request.data) if request.data else ensure_data(Path(tmp), pairs, resize_wh)
        subjects = [(tree, {}) for tree in request.trees]
        subjects += [(request.trees[-1], variant) for variant in request.variants]
        specs = [dict(tree=str(Path(tree).resolve()), preset=request.preset, stage=stage,
                      batch_size=batch, iters=request.iters, threads=request.threads,
                      workers=request.workers, warmup=request.warmup, steps=request.steps,
                      seed=request.seed, data=str(root), resize_wh=list(resize_wh),
                      crop_wh=list(crop_wh), overrides=overrides)
                 for stage in request.stages for batch in request.batch_sizes[stage]
                 for tree, overrides in subjects]
        results: dict[int, list[dict[str, Any]]] = {i: [] for i in range(len(specs))}
        for round_index in range(request.rounds):
            for index, spec in enumerate(specs):
                profile = request.profile and round_index == 0
                note(f"round {round_index + 1}/{request.rounds}: {spec['tree']} stage {spec['stage']} "
                     f"batch {spec['batch_size']}")
                results[index].append(run_worker({**spec, "profile": profile}))
    return [summarise(spec["tree"], spec, results[i]) for i, spec in enumerate(specs)]


def rows_json(rows: list[TrainBenchRow]) -> str:
    return json.dumps([asdict(r) for r in rows], indent=2, allow_nan=False) + "\n"
