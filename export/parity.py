"""Parity of an exported graph: onnxruntime against torch eager (or another graph) on one feed.

The measure is the relative L2 error of each contract output,
``||actual - expected||_2 / max(||expected||_2, tiny)``. The torch side runs the model's own
eager loop (``EMRModel.forward`` with ``iters`` from the file's metadata), so a match also shows
that the traced graph unrolled exactly that many iterations.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import numpy as np
import onnx
import onnxruntime as ort
import torch
from torch import nn

from emr_infer.contract import INPUTS, OUTPUT_NAMES
from export.frames import Feed
from export.metadata import read_metadata
from models_src.contract_wrapper import ContractWrapper

#: Floor of the denominator of :func:`rel_l2` (an all-zero reference).
TINY = 1e-12


def rel_l2(actual: np.ndarray, expected: np.ndarray) -> float:
    """Relative L2 error ``||actual - expected|| / max(||expected||, TINY)``, in float64."""
    actual, expected = np.asarray(actual, np.float64), np.asarray(expected, np.float64)
    if actual.shape != expected.shape:
        raise ValueError(f"shapes differ: {actual.shape} vs {expected.shape}")
    return float(np.linalg.norm(actual - expected) / max(np.linalg.norm(expected), TINY))


def compare(actual: Mapping[str, np.ndarray], expected: Mapping[str, np.ndarray]) -> dict[str, float]:
    """:func:`rel_l2` of every contract output, in :data:`OUTPUT_NAMES` order."""
    return {name: rel_l2(actual[name], expected[name]) for name in OUTPUT_NAMES}


def onnx_session(onnx_path: str | os.PathLike, threads: int | None = None, *,
                 optimised: bool = True) -> ort.InferenceSession:
    """A CPU onnxruntime session of an exported file: all graph optimisations on, or with
    ``optimised=False`` none (the file's own graph runs as written)."""
    options = ort.SessionOptions()
    options.intra_op_num_threads = 0 if threads is None else threads
    options.log_severity_level = 3
    if not optimised:
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    return ort.InferenceSession(str(onnx_path), options, providers=["CPUExecutionProvider"])


def run_onnx(session: ort.InferenceSession, feed: Feed) -> dict[str, np.ndarray]:
    """Contract outputs of one feed through an onnxruntime session."""
    values = session.run(list(OUTPUT_NAMES), dict(feed))
    return dict(zip(OUTPUT_NAMES, values))


def run_torch(model: nn.Module, feed: Feed, iters: int) -> dict[str, np.ndarray]:
    """Contract outputs of one feed through the torch model in eval mode (eager loop)."""
    wrapper = ContractWrapper(model.eval(), iters)
    with torch.no_grad():
        values = wrapper(*(torch.from_numpy(feed[name]) for name in INPUTS))
    return {name: v.numpy() for name, v in zip(OUTPUT_NAMES, values)}


def graph_iters(onnx_path: str | os.PathLike) -> int:
    """Unrolled iterations N recorded in an exported file's metadata."""
    model = onnx.load(str(onnx_path), load_external_data=False)
    return int(read_metadata(model)["emr.iters"])


def parity_report(model: nn.Module, onnx_path: str | os.PathLike, inputs: Feed) -> dict[str, float]:
    """Relative L2 error of onnxruntime against torch eager for every contract output.

    Args:
        model: the torch model the file was exported from.
        onnx_path: the exported file.
        inputs: one feed (:mod:`export.frames`).

    Returns:
        output name -> relative L2 error (onnxruntime vs torch).
    """
    expected = run_torch(model, inputs, graph_iters(onnx_path))
    actual = run_onnx(onnx_session(onnx_path), inputs)
    return compare(actual, expected)
