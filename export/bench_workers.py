"""The torch-side workers of ``emr bench``, each run in its own interpreter by
:func:`emr_infer.report.bench.run_worker` with the protocol of
:func:`emr_infer.report.bench_workers.worker_main`.

``python -m export.bench_workers KIND SPEC_JSON``, KIND one of:

- ``torch``: loads the checkpoint (``startup_s``) and times
  :class:`models_src.contract_wrapper.ContractWrapper` (the module the graph is traced from)
  under ``torch.inference_mode`` on the onnxruntime worker's inputs
  (:func:`~emr_infer.report.bench_workers.bench_inputs`).
- ``export``: exports a checkpoint, or a randomly initialised preset saved as a checkpoint
  (labelled untrained), so that both backends run the same weights.

torch is imported inside the workers, so that a machine without it gets the one-line
:data:`~emr_infer.report.bench.TORCH_MISSING` error rather than a traceback.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from emr_infer.conventions import KITTI_BASELINE as BASELINE
from emr_infer.errors import EmrError
from emr_infer.report.bench import TORCH_MISSING, BenchRow, BenchSpec
from emr_infer.report.bench_workers import (bench_inputs, peak_rss_mb, time_calls, timing_stats,
                                            versions, worker_main)


def _import_torch():
    try:
        import torch
    except ImportError:
        raise EmrError(TORCH_MISSING) from None
    return torch


def torch_worker(spec: BenchSpec) -> BenchRow:
    """Measure torch eager on the checkpoint's weights (see the module docstring)."""
    torch = _import_torch()
    torch.set_num_threads(spec.threads)
    start = time.perf_counter()
    from models_src.checkpoint import load_checkpoint
    from models_src.contract_wrapper import ContractWrapper

    model, _config, training = load_checkpoint(spec.checkpoint)
    wrapper = ContractWrapper(model.eval(), spec.iters).eval()
    startup = time.perf_counter() - start
    from emr_infer.runtime.predictor import default_intrinsics

    image1, image2 = (torch.from_numpy(x) for x in bench_inputs(spec.size_wh))
    intrinsics = torch.from_numpy(default_intrinsics(*spec.size_wh).as_array().astype(np.float32)[None])
    baseline = torch.tensor([BASELINE])
    with torch.inference_mode():
        first, times = time_calls(lambda: wrapper(image1, image2, intrinsics, baseline), spec.warmup, spec.runs)
    return BenchRow(backend="torch", model=spec.model, size=f"{spec.size_wh[0]}x{spec.size_wh[1]}", iters=spec.iters,
                    threads=spec.threads, **timing_stats(times, first), startup_s=startup, startup_cached_s=None,
                    peak_rss_mb=peak_rss_mb(), model_mb=None, runs=spec.runs,
                    training="untrained" if training is None else training,
                    versions={**versions(), "torch": torch.__version__})


def export_worker(spec: BenchSpec) -> dict[str, str]:
    """Export ``spec.checkpoint`` (or a random ``spec.preset``, saved as a checkpoint) to ONNX.

    Returns:
        {"model": ONNX path, "checkpoint": checkpoint path} under ``spec.out_dir``.
    """
    torch = _import_torch()
    from export.onnx_export import export_onnx

    out = Path(spec.out_dir)
    checkpoint = spec.checkpoint
    if checkpoint is None:
        from models_src.build import build_model
        from models_src.checkpoint import save_checkpoint
        from models_src.config import preset

        torch.manual_seed(spec.seed)
        checkpoint = str(save_checkpoint(out / f"{spec.preset}_untrained_seed{spec.seed}.pt",
                                         build_model(preset(spec.preset))))
    name = f"{Path(checkpoint).stem}_{spec.size_wh[0]}x{spec.size_wh[1]}_n{spec.iters}.onnx"
    model = export_onnx(checkpoint, out / name, iters=spec.iters, size_wh=tuple(spec.size_wh))
    return {"model": str(model), "checkpoint": checkpoint}


WORKERS: dict[str, Callable[[BenchSpec], object]] = {"torch": torch_worker, "export": export_worker}


if __name__ == "__main__":
    sys.exit(worker_main(WORKERS, sys.argv[1:]))
