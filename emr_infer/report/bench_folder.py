"""``emr bench --folder``: the end-to-end rate of ``emr infer`` on a folder of frames, beside the
model-only rate measured in the same process (the session settings ``emr infer`` gives such a
run, :func:`emr_infer.runtime.batch.batch_tuning`).

Each prefetch depth runs in a fresh interpreter (``python -m emr_infer.report.bench_folder
folder SPEC_JSON``, the protocol of :func:`emr_infer.report.bench_workers.worker_main`), so its
peak RSS is its own. The worker opens the Predictor (graph cache as ``emr infer`` uses it),
times ``runs`` model-only graph runs at the model size after one warm-up (the rate ``emr bench``
reports), then runs :func:`emr_infer.runtime.batch.run_batch` on the first ``pairs`` pairs of the
folder into a temporary output root and times it from the first decode to the last file
written. The frames' intrinsics are the KITTI-like default unless given (they do not change
the work done); the fallback warning is silenced.
"""

from __future__ import annotations

import sys
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

from emr_infer.conventions import KITTI_BASELINE
from emr_infer.errors import EmrError
from emr_infer.report.bench_workers import bench_inputs, peak_rss_mb, time_calls, timing_stats, worker_main


@dataclass(frozen=True)
class FolderSpec:
    """One folder run (JSON-able; the worker's command-line argument).

    Attributes:
        model: ONNX file.
        folder: a folder of frames, or a pair list.
        pairs: how many of its pairs (the first ones); at least 1.
        formats: output groups, as ``emr infer --format``.
        depth: ``--prefetch`` depth (0: one pair at a time).
        threads: onnxruntime intra-op threads.
        runs: model-only timed runs.
        intrinsics: fx, fy, cx, cy of the frames (None: the default camera).
    """

    model: str
    folder: str
    pairs: int
    formats: tuple[str, ...]
    depth: int
    threads: int
    runs: int = 5
    intrinsics: tuple[float, float, float, float] | None = None


@dataclass(frozen=True)
class FolderRow:
    """One measured folder run; rates in pairs per second."""

    model: str
    frame_size: str
    pairs: int
    formats: str
    depth: int
    threads: int
    wall_s: float
    pairs_s: float
    model_pairs_s: float
    share_of_model_rate: float
    peak_rss_mb: float
    output_mb_per_pair: float
    startup_s: float


def _folder_bytes(root: Path) -> int:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file())


def folder_worker(spec: FolderSpec) -> FolderRow:
    """Measure one folder run (module docstring)."""
    from emr_infer.geometry.camera import Intrinsics
    from emr_infer.runtime.batch import batch_tuning, run_batch
    from emr_infer.runtime.images import FileSource, open_source
    from emr_infer.runtime.predictor import IntrinsicsFallbackWarning, Predictor, default_intrinsics

    source = open_source([spec.folder])
    if not isinstance(source, FileSource):
        raise EmrError(f"--folder {spec.folder}: give a folder of frames or a pair list, not a video")
    source = source.head(spec.pairs)
    start = time.perf_counter()
    predictor = Predictor(spec.model, threads=spec.threads, tuning=batch_tuning(len(source), spec.depth))
    predictor.wait_optimised()  # a cold cache: the optimised graph before anything is timed
    startup = time.perf_counter() - start
    image1, image2 = bench_inputs(predictor.model_size)
    K = default_intrinsics(*predictor.model_size)
    _, times = time_calls(lambda: predictor.run(image1, image2, K, KITTI_BASELINE), 1, spec.runs)
    model_rate = timing_stats(times)["throughput_pairs_s"]
    intrinsics = Intrinsics(*spec.intrinsics) if spec.intrinsics else None
    height, width = next(iter(source.pairs())).load()[0].shape[:2]  # before the clock starts
    with tempfile.TemporaryDirectory(prefix="emr-bench-folder-") as out, warnings.catch_warnings():
        warnings.simplefilter("ignore", IntrinsicsFallbackWarning)
        start = time.perf_counter()
        summary = run_batch(source, out, predictor, intrinsics=intrinsics, formats=spec.formats, depth=spec.depth)
        wall = time.perf_counter() - start
        written = _folder_bytes(Path(out))
    if summary.written != len(source):
        raise EmrError(f"--folder {spec.folder}: {summary.written} of {len(source)} pairs written "
                       f"({'; '.join(summary.failed) or 'none failed'})")
    rate = len(source) / wall
    return FolderRow(model=str(predictor.info.path), frame_size=f"{width}x{height}", pairs=len(source),
                     formats=",".join(spec.formats), depth=spec.depth, threads=spec.threads, wall_s=wall,
                     pairs_s=rate, model_pairs_s=model_rate, share_of_model_rate=rate / model_rate,
                     peak_rss_mb=peak_rss_mb(), output_mb_per_pair=written / len(source) / 2**20, startup_s=startup)


def run_folder_bench(spec: FolderSpec, depths: tuple[int, ...], note=lambda message: None) -> list[FolderRow]:
    """One :class:`FolderRow` per prefetch depth, each measured in a fresh interpreter."""
    from dataclasses import replace

    from emr_infer.report.bench import run_worker

    rows = []
    for depth in depths:
        note(f"emr infer on {spec.pairs} pair(s) of {spec.folder}, --prefetch {depth}")
        rows.append(FolderRow(**run_worker("folder", replace(spec, depth=depth))))
    return rows


if __name__ == "__main__":
    sys.exit(worker_main({"folder": folder_worker}, sys.argv[1:], FolderSpec))
