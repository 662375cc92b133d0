"""The onnxruntime worker of ``emr bench`` and what every worker shares (timing, inputs, the
one-line JSON protocol), run in its own interpreter by :func:`emr_infer.report.bench.run_worker`.

``python -m emr_infer.report.bench_workers onnxruntime SPEC_JSON`` measures the runtime and
prints one JSON line: the result, or ``{"error": ...}`` with exit code 2 for an
:class:`~emr_infer.errors.EmrError`. The torch-side workers (``torch``, ``export``) live in
:mod:`export.bench_workers` and speak the same protocol (:func:`worker_main`).

- ``onnxruntime``: opens the :class:`~emr_infer.runtime.predictor.Predictor` twice, first with
  an empty optimised-graph cache (``startup_s``, cold: hashing, optimising, saving; without the
  quick start, whose time to the first output ``docs/perf/cold_start.py`` measures), then from
  the saved graph (``startup_cached_s``); times ``warmup`` + ``runs`` graph runs at the model
  size; optionally profiles two runs (``enable_profiling``) and sums kernel time per stage.

Inputs are one fixed random pair at the model size (:func:`bench_inputs`) with the KITTI-like
default intrinsics and a 0.54 m baseline.
"""

from __future__ import annotations

import json
import os
import platform
import re
import resource
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, is_dataclass, replace
from pathlib import Path

import numpy as np

from emr_infer.conventions import KITTI_BASELINE as BASELINE
from emr_infer.errors import EmrError
from emr_infer.report.bench import BenchRow, BenchSpec
from emr_infer.runtime.tuning import parse_tuning


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, MiB (ru_maxrss is KiB on Linux, bytes on macOS)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (2**20 if sys.platform == "darwin" else 2**10)


def timing_stats(times_s: list[float], first_s: float | None = None) -> dict[str, float | None]:
    """median/p90/mean/min in ms and throughput (runs / total seconds) of timed runs, and the
    first (warm-up) run in ms (None when there was none).

    p90 is numpy's linear-interpolation percentile.
    """
    ms = np.asarray(times_s, np.float64) * 1e3
    return {"median_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90)), "mean_ms": float(ms.mean()),
            "min_ms": float(ms.min()), "throughput_pairs_s": float(len(ms) / max(ms.sum() / 1e3, 1e-12)),
            "first_run_ms": None if first_s is None else first_s * 1e3}


def time_calls(call: Callable[[], object], warmup: int, runs: int) -> tuple[float | None, list[float]]:
    """Run ``call`` ``warmup`` times (the first timed as the first run) then ``runs`` timed times.

    Returns:
        (first-run seconds, None without warm-up; the timed runs' seconds).
    """
    first = None
    for k in range(warmup):
        start = time.perf_counter()
        call()
        if k == 0:
            first = time.perf_counter() - start
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return first, times


def bench_inputs(size_wh: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The fixed random pair, (1, 3, H, W) float32 in [0, 1] each."""
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (2, 1, 3, size_wh[1], size_wh[0]), dtype=np.uint8)
    return images[0].astype(np.float32) / 255.0, images[1].astype(np.float32) / 255.0


def _module_path(name: str) -> tuple[str, ...] | None:
    """Module components of a node name written by torch's exporter (``/model/fnet/conv1/Conv``
    -> ``("model", "fnet", "conv1")``), None for a name without them.

    The path ends before the first component that starts with a capital letter: that is an op
    (``MatMul_10``), and what follows it was appended by onnxruntime's fusions."""
    if not name.startswith("/"):
        return None
    path = []
    for part in name.split("/")[1:-1]:
        if not part or part[0].isupper():
            break
        path.append(part)
    return tuple(path) or None


def profile_stages(profile_path: str | os.PathLike, runs: int) -> tuple[dict[str, object], ...]:
    """Kernel time per stage from an onnxruntime profile (Chrome trace JSON).

    A node's stage is its module path (:func:`_module_path`) cut one component below the
    prefix every module path shares (``/model/depth_net``, ``/model/update_block``; nodes of
    the shared prefix itself are ``/model (own ops)``), with the exporter's call counter of a
    module run several times dropped (``update_block_3`` -> ``update_block``: the N
    iterations add up); a node without a module path (an unnamed node, or one onnxruntime
    inserted) is grouped by its op type.

    Returns:
        ``{"stage", "ms" (per run), "share"}`` rows, largest first.
    """
    kernels = [(e["name"][: -len("_kernel_time")], e.get("args", {}).get("op_name", "?"), e["dur"])
               for e in json.loads(Path(profile_path).read_text())
               if e.get("cat") == "Node" and str(e.get("name", "")).endswith("_kernel_time")]
    paths = [p for p in (_module_path(name) for name, _, _ in kernels) if p is not None]
    depth = len(os.path.commonprefix(paths)) if paths else 0
    totals: dict[str, float] = {}
    for name, op, dur in kernels:
        path = _module_path(name)
        if path is None:
            stage = op
        elif len(path) > depth:
            stage = "/" + "/".join((*path[:depth], re.sub(r"_\d+$", "", path[depth])))
        else:
            stage = "/" + "/".join(path[:depth]) + " (own ops)"
        totals[stage] = totals.get(stage, 0.0) + dur / 1e3 / runs
    whole = sum(totals.values()) or 1.0
    return tuple({"stage": s, "ms": ms, "share": ms / whole} for s, ms in sorted(totals.items(), key=lambda kv: -kv[1]))


def versions() -> dict[str, str]:
    """Versions of the interpreter, numpy and onnxruntime, and the machine, for a row."""
    import onnxruntime

    return {"python": platform.python_version(), "numpy": np.__version__, "onnxruntime": onnxruntime.__version__,
            "machine": platform.machine(), "cpus": str(os.cpu_count())}


def _profile_run(path: Path, feed: dict[str, np.ndarray], threads: int, providers: list[str]
                 ) -> tuple[dict[str, object], ...]:
    import onnxruntime as ort

    with tempfile.TemporaryDirectory(prefix="emr-profile-") as tmp:
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.log_severity_level = 3
        options.enable_profiling = True
        options.profile_file_prefix = str(Path(tmp) / "emr")
        session = ort.InferenceSession(str(path), options, providers=providers)
        session.run(None, feed)
        session.run(None, feed)
        return profile_stages(session.end_profiling(), runs=2)


def _open_twice(spec: BenchSpec):
    """The Predictor opened with an empty cache of optimised graphs, then from the saved graph.

    Returns:
        (the second Predictor, cold start-up seconds, cached start-up seconds).
    """
    from emr_infer.runtime.predictor import Predictor

    tuning = parse_tuning(spec.session)
    with tempfile.TemporaryDirectory(prefix="emr-bench-cache-") as cache:
        os.environ["EMR_CACHE_DIR"] = cache
        seconds = []
        for first in (True, False):
            predictor = None  # let the first session go before the second opens
            start = time.perf_counter()
            predictor = Predictor(spec.model, providers=spec.providers, threads=spec.threads,
                                  tuning=replace(tuning, quick_start=False) if first else tuning)
            seconds.append(time.perf_counter() - start)
    return predictor, seconds[0], seconds[1]


def _check_model(spec: BenchSpec, info) -> None:
    """The model has the size and N the request named (both are fixed at export)."""
    if spec.size_wh is not None and tuple(spec.size_wh) != info.input_wh:
        raise EmrError(f"model {info.path} is {info.input_wh[0]}x{info.input_wh[1]}; --size "
                       f"{spec.size_wh[0]}x{spec.size_wh[1]} differs (a graph's size is fixed at export)")
    if spec.iters is not None and spec.iters != info.iters:
        raise EmrError(f"model {info.path} unrolls N = {info.iters}; --iters {spec.iters} differs "
                       f"(N is fixed at export)")


def onnxruntime_worker(spec: BenchSpec) -> BenchRow:
    """Measure the onnxruntime Predictor (see the module docstring)."""
    from emr_infer.runtime.predictor import default_intrinsics

    predictor, cold, cached = _open_twice(spec)
    info = predictor.info
    _check_model(spec, info)
    image1, image2 = bench_inputs(info.input_wh)
    K = default_intrinsics(*info.input_wh)
    first, times = time_calls(lambda: predictor.run(image1, image2, K, BASELINE), spec.warmup, spec.runs)
    stages = ()
    if spec.profile:
        feed = {"image1": image1, "image2": image2, "intrinsics": K.as_array().astype(np.float32)[None],
                "baseline": np.array([BASELINE], np.float32)}
        stages = _profile_run(info.path, feed, spec.threads, predictor.providers)
    return BenchRow(backend="onnxruntime", model=str(info.path), size=f"{info.input_wh[0]}x{info.input_wh[1]}",
                    iters=info.iters, threads=spec.threads, **timing_stats(times, first), startup_s=cold,
                    startup_cached_s=cached, peak_rss_mb=peak_rss_mb(), model_mb=info.path.stat().st_size / 2**20,
                    runs=spec.runs, training=info.training, providers=tuple(predictor.providers),
                    versions=versions(), stages=stages, session=parse_tuning(spec.session).text())


WORKERS: dict[str, Callable[[BenchSpec], object]] = {"onnxruntime": onnxruntime_worker}


def worker_main(workers: dict[str, Callable], argv: list[str], spec_type: type = BenchSpec) -> int:
    """``python -m MODULE KIND SPEC_JSON`` for a module of ``workers``: build the spec (a
    dataclass, JSON lists read back as tuples), print one JSON line (the result, or
    ``{"error": ...}`` with exit code 2 for an :class:`EmrError`)."""
    kind, data = argv
    payload = {key: tuple(value) if isinstance(value, list) else value for key, value in json.loads(data).items()}
    try:
        result = workers[kind](spec_type(**payload))
    except EmrError as err:
        print(json.dumps({"error": str(err)}))
        return 2
    print(json.dumps(asdict(result) if is_dataclass(result) else result))
    return 0


if __name__ == "__main__":
    sys.exit(worker_main(WORKERS, sys.argv[1:]))
