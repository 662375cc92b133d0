"""``emr bench``: latency, throughput, start-up time and memory of the onnxruntime path, against
torch eager on the same weights.

Every measurement runs in a fresh interpreter (:mod:`emr_infer.report.bench_workers` for
onnxruntime, :mod:`export.bench_workers` for torch and the export), so peak RSS
(``resource.getrusage``) belongs to one backend alone, and torch is imported only by the torch
and export workers: this module, and ``emr bench`` without a torch source, never import it.

What is measured (:func:`run_bench`):

- ``--model M`` alone: onnxruntime on M (its size and N are fixed in the file).
- ``--model M --torch-checkpoint CKPT``: onnxruntime on M and torch on CKPT (the checkpoint M was
  exported from) at M's size and N.
- ``--torch-checkpoint CKPT`` or ``--torch-config compact|paper`` without ``--model``: the
  checkpoint, or a randomly initialised preset (labelled untrained), is first exported to a
  temporary ONNX at ``--size``/``--iters`` (default 640x192, N = 12); then both backends run.
- nothing: onnxruntime on the bundled default model.

Latency is per pair at batch 1 (median, p90 over ``runs`` after ``warmup``); throughput is
runs / total time of the timed runs.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from emr_infer.errors import EmrError

TORCH_MISSING = "the torch backend needs torch, which is not installed; install it with pip install 'emr[train]'"
DEFAULT_SIZE_WH = (640, 192)
DEFAULT_ITERS = 12


@dataclass(frozen=True)
class BenchSpec:
    """What one worker measures (JSON-able; the worker's command-line argument).

    Attributes:
        model: ONNX file (onnxruntime) or label of the weights (torch).
        checkpoint: emr checkpoint for the torch worker, or to export.
        preset: model preset to build with random weights and export (``export`` worker).
        size_wh: model input size (W, H); for onnxruntime None = the model's own.
        iters: refinement iterations N; for onnxruntime None = the model's own.
        runs: timed runs.
        warmup: untimed runs before them (the first one is reported as ``first_run_ms``).
        threads: intra-op threads.
        providers: onnxruntime execution providers (None = the Predictor's default).
        profile: also profile one onnxruntime run per stage.
        seed: seed of the random preset weights.
        out_dir: where the export worker writes.
        session: onnxruntime session settings in :func:`emr_infer.runtime.tuning.parse_tuning`'s
            text form.
    """

    model: str
    checkpoint: str | None = None
    preset: str | None = None
    size_wh: tuple[int, int] | None = None
    iters: int | None = None
    runs: int = 10
    warmup: int = 1
    threads: int = 1
    providers: tuple[str, ...] | None = None
    profile: bool = False
    seed: int = 0
    out_dir: str | None = None
    session: str = "default"


@dataclass(frozen=True)
class BenchRow:
    """One measurement (one backend, model, size, N, thread count); times per pair, batch 1."""

    backend: str
    model: str
    size: str
    iters: int
    threads: int
    median_ms: float
    p90_ms: float
    mean_ms: float
    min_ms: float
    throughput_pairs_s: float
    first_run_ms: float | None
    startup_s: float
    startup_cached_s: float | None
    peak_rss_mb: float
    model_mb: float | None
    runs: int
    training: object
    providers: tuple[str, ...] = ()
    versions: dict[str, str] = field(default_factory=dict)
    stages: tuple[dict[str, object], ...] = ()
    session: str = "default"


def default_threads() -> int:
    """CPU cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


#: Largest side of a ``--size`` of the bench, card and curves commands, pixels.
MAX_SIDE = 8192


def parse_size(text: str) -> tuple[int, int]:
    """``"640x192"`` -> (640, 192), W x H, both positive and at most :data:`MAX_SIDE`."""
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise EmrError(f"--size expects WIDTHxHEIGHT such as 640x192, got {text!r}") from None
    if width <= 0 or height <= 0:
        raise EmrError(f"--size must be positive, got {text!r}")
    if max(width, height) > MAX_SIDE:
        raise EmrError(f"--size {text} is larger than {MAX_SIDE} pixels on a side")
    return width, height


#: The module each worker runs in (``python -m MODULE KIND SPEC_JSON``). The torch side lives
#: on the export floor and is only ever started as a subprocess: this package never imports it.
WORKER_MODULES = {"onnxruntime": "emr_infer.report.bench_workers", "torch": "export.bench_workers",
                  "export": "export.bench_workers", "folder": "emr_infer.report.bench_folder"}


def run_worker(kind: str, spec: object, timeout_s: float | None = None) -> dict:
    """Run one worker in a fresh interpreter and return its JSON result.

    Raises:
        EmrError: the worker's own one-line error, or its last stderr line when it crashed.
    """
    root = str(Path(__file__).resolve().parents[2])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)}
    command = [sys.executable, "-m", WORKER_MODULES[kind], kind, json.dumps(asdict(spec))]
    try:
        done = subprocess.run(command, capture_output=True, text=True, env=env, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        raise EmrError(f"the {kind} benchmark worker ran past {timeout_s:g} s") from None
    lines = done.stdout.strip().splitlines()
    result = json.loads(lines[-1]) if lines and lines[-1].startswith("{") else None
    if done.returncode != 0 or result is None or "error" in result:
        if result is not None and "error" in result:
            raise EmrError(result["error"])
        tail = (done.stderr.strip().splitlines() or ["no output"])[-1]
        raise EmrError(f"the {kind} benchmark worker failed (exit {done.returncode}): {tail}")
    return result


@dataclass(frozen=True)
class BenchRequest:
    """What ``emr bench`` was asked to measure (see the module docstring).

    Attributes:
        model: ONNX file; None = export the torch source, or the bundled model without one.
        size_wh: model size (W, H) for an export (checked against ``model`` when both given).
        iters: N for an export (checked against ``model`` when both given).
        runs, warmup: timed and untimed runs per backend.
        threads: intra-op threads of both backends (None = :func:`default_threads`).
        providers: onnxruntime execution providers.
        torch_checkpoint: checkpoint for the torch backend (and the export).
        torch_config: preset to build with random weights instead (``compact``, ``paper``).
        seed: seed of those weights.
        profile: per-stage breakdown of the onnxruntime run.
        sessions: onnxruntime session settings to compare, one row each (text form of
            :func:`emr_infer.runtime.tuning.parse_tuning`).
    """

    model: str | None = None
    size_wh: tuple[int, int] | None = None
    iters: int | None = None
    runs: int = 10
    warmup: int = 1
    threads: int | None = None
    providers: tuple[str, ...] | None = None
    torch_checkpoint: str | None = None
    torch_config: str | None = None
    seed: int = 0
    profile: bool = False
    sessions: tuple[str, ...] = ("default",)


def _check_request(request: BenchRequest) -> None:
    import importlib.util

    if request.torch_checkpoint and request.torch_config:
        raise EmrError("give either --torch-checkpoint or --torch-config, not both")
    if request.model and request.torch_config:
        raise EmrError("--torch-config builds new random weights, not the model's; give --torch-checkpoint "
                       "(the checkpoint the model was exported from), or drop --model to export the config")
    if request.torch_checkpoint and not Path(request.torch_checkpoint).is_file():
        raise EmrError(f"checkpoint not found: {request.torch_checkpoint}")
    if (request.torch_checkpoint or request.torch_config) and importlib.util.find_spec("torch") is None:
        raise EmrError(TORCH_MISSING)
    if request.runs < 1 or request.warmup < 0:
        raise EmrError(f"need --runs >= 1 and --warmup >= 0, got {request.runs} and {request.warmup}")


def _row(result: dict, label: str) -> BenchRow:
    return BenchRow(**{**result, "model": label, "providers": tuple(result["providers"]),
                       "stages": tuple(result["stages"])})


def _export(request: BenchRequest, out_dir: str, note: Callable[[str], None]) -> tuple[str, str, str]:
    """Export the torch source in a worker; returns (ONNX path, checkpoint, label)."""
    size_wh, iters = request.size_wh or DEFAULT_SIZE_WH, request.iters or DEFAULT_ITERS
    label = request.torch_checkpoint or f"{request.torch_config} (random init, seed {request.seed}, untrained)"
    note(f"exporting {label} at {size_wh[0]}x{size_wh[1]}, N = {iters}")
    spec = BenchSpec(model="", checkpoint=request.torch_checkpoint, preset=request.torch_config, size_wh=size_wh,
                     iters=iters, seed=request.seed, out_dir=out_dir)
    exported = run_worker("export", spec)
    return exported["model"], exported["checkpoint"], label


def run_bench(request: BenchRequest, note: Callable[[str], None] = lambda message: None) -> list[BenchRow]:
    """Measure onnxruntime (and torch, given a torch source), each in a fresh interpreter.

    Args:
        request: what to measure.
        note: called with a one-line message before each step (export, each backend).

    Returns:
        One :class:`BenchRow` per backend, onnxruntime first; both carry the same ``model`` label.

    Raises:
        EmrError: conflicting options, a missing file, torch absent for a torch source, or a
            worker's own error (a model of another size or N than asked, ...).
    """
    from emr_infer.runtime.predictor import resolve_model_path

    _check_request(request)
    common = {"runs": request.runs, "warmup": request.warmup, "threads": request.threads or default_threads()}
    with tempfile.TemporaryDirectory(prefix="emr-bench-") as tmp:
        if request.model is None and (request.torch_checkpoint or request.torch_config):
            model, checkpoint, label = _export(request, tmp, note)
        else:
            model = label = str(resolve_model_path(request.model))
            checkpoint = request.torch_checkpoint
        rows = []
        for session in request.sessions:
            note(f"onnxruntime on {label}, session {session}")
            ort_spec = BenchSpec(model=model, size_wh=request.size_wh, iters=request.iters,
                                 providers=request.providers, profile=request.profile, session=session, **common)
            rows.append(_row(run_worker("onnxruntime", ort_spec), label))
        if checkpoint is not None:
            note(f"torch eager on {label}")
            size_wh = tuple(int(v) for v in rows[0].size.split("x"))
            torch_spec = BenchSpec(model=label, checkpoint=checkpoint, size_wh=size_wh, iters=rows[0].iters, **common)
            rows.append(_row(run_worker("torch", torch_spec), label))
    return rows


def rows_json(rows: list[BenchRow]) -> str:
    """The rows as a JSON list (one object per measurement)."""
    return json.dumps([asdict(row) for row in rows], indent=2, allow_nan=False) + "\n"
