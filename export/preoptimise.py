"""A graph pre-optimised at onnxruntime's basic level, for a shorter first session ([fast-infer]).

onnxruntime rewrites a graph each time it opens one from an ONNX file. The basic level's
rewrites (constant folding, removal of redundant nodes, Conv fusions with Add, Mul and
BatchNormalization) give standard ONNX operators only and run before the graph is placed on
providers, so their result is valid for every execution provider and machine. Doing them at
export time halves the compact N = 12 graph (18,359 nodes since the one-table correlation lookup,
against 9,732 with the Expand nodes of step 2; 22,318 against 11,651 before it) and shortens the
first session of a fresh install; the extended and all levels add
onnxruntime- and CPU-specific nodes and are left to the runtime's graph cache
(:mod:`emr_infer.runtime.session`).

:func:`preoptimise`:

1. onnxruntime (CPU provider) saves the graph at ``ORT_ENABLE_BASIC``; a node outside the
   standard domain is refused.
2. Constant folding materialises broadcasts: coordinate grids, a per-channel bias added to a
   whole feature map (2.4 MiB of the compact N = 12 graph at 400x120).
   :func:`unbroadcast_initializers` stores each such initializer as its smallest source and an
   ``Expand`` node (the same bits); :func:`share_equal_initializers` keeps one of each set of
   equal ones.
3. The opset imports are cut to the domains the nodes use, and the model checked (full
   checker, strict shape inference); the metadata is the source's plus
   ``emr.preoptimised``.
4. Both files run as written (optimisation off) on synthetic pairs; a relative L2 change above
   :data:`BOUND` on any contract output is refused.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence

import numpy as np
import onnx
import onnxruntime as ort
from onnx import helper, numpy_helper

from emr_infer.contract import OUTPUT_NAMES
from emr_infer.errors import EmrError
from export.frames import Feed
from export.metadata import set_metadata
from export.parity import onnx_session, rel_l2, run_onnx

#: Largest relative L2 change of any contract output against the plain graph (fused Convs
#: only reorder float sums).
BOUND = 1e-5
#: Initializers smaller than this (bytes) are left as they are.
MIN_BYTES = 4096


def minimal_source(array: np.ndarray) -> np.ndarray:
    """The smallest array that broadcasts to ``array`` bit for bit: each axis whose slices
    all equal the first is cut to length 1 (kept as an axis)."""
    bits = array.view(f"u{array.itemsize}") if array.dtype.kind == "f" else array
    keep = [slice(None)] * array.ndim
    for axis in range(array.ndim):
        if bits.shape[axis] > 1:
            first = np.take(bits, [0], axis=axis)
            if np.array_equal(bits, np.broadcast_to(first, bits.shape)):
                bits = first
                keep[axis] = slice(0, 1)
    return array[tuple(keep)]


def unbroadcast_initializers(model: onnx.ModelProto, min_bytes: int = MIN_BYTES) -> int:
    """Replace each initializer of at least ``min_bytes`` that is a broadcast of a source four
    or more times smaller by that source and an ``Expand`` node with the initializer's name,
    in place.

    Returns:
        Bytes of initializer data saved.
    """
    graph = model.graph
    outputs = {o.name for o in graph.output}
    kept, nodes, saved = [], [], 0
    for init in graph.initializer:
        array = numpy_helper.to_array(init)
        source = minimal_source(array) if array.nbytes >= min_bytes and init.name not in outputs else array
        if source.nbytes * 4 > array.nbytes:
            kept.append(init)
            continue
        small, shape = f"{init.name}/source", f"{init.name}/shape"
        kept.append(numpy_helper.from_array(np.ascontiguousarray(source), small))
        kept.append(numpy_helper.from_array(np.asarray(array.shape, np.int64), shape))
        nodes.append(helper.make_node("Expand", [small, shape], [init.name], name=f"{init.name}/Expand"))
        saved += array.nbytes - source.nbytes
    del graph.initializer[:]
    graph.initializer.extend(kept)
    rest = list(graph.node)
    del graph.node[:]
    graph.node.extend(nodes + rest)  # their inputs are initializers: first is in order
    return saved


def share_equal_initializers(model: onnx.ModelProto) -> int:
    """Point the consumers of initializers equal to an earlier one (type, shape and bytes) at
    that one and drop the copies, in place; graph outputs are left alone.

    Returns:
        The number of initializers dropped.
    """
    graph = model.graph
    outputs = {o.name for o in graph.output}
    first: dict[tuple, str] = {}
    alias: dict[str, str] = {}
    for init in graph.initializer:
        array = numpy_helper.to_array(init)
        key = (init.data_type, tuple(init.dims), array.tobytes())
        if key in first and init.name not in outputs:
            alias[init.name] = first[key]
        else:
            first.setdefault(key, init.name)
    if not alias:
        return 0
    for node in graph.node:
        node.input[:] = [alias.get(name, name) for name in node.input]
    kept = [i for i in graph.initializer if i.name not in alias]
    del graph.initializer[:]
    graph.initializer.extend(kept)
    return len(alias)


def prune_opset_imports(model: onnx.ModelProto) -> None:
    """Keep the opset imports of the domains the nodes use (and the standard one), in place."""
    used = {node.domain or "" for node in model.graph.node} | {""}
    kept = [o for o in model.opset_import if (o.domain or "") in used]
    del model.opset_import[:]
    model.opset_import.extend(kept)


def basic_level_graph(source: str | os.PathLike, target: str | os.PathLike) -> onnx.ModelProto:
    """onnxruntime's basic-level rewrite of ``source`` (CPU provider), saved as ``target``.

    Raises:
        EmrError: a node of the result is outside the standard ONNX domain.
    """
    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_BASIC
    options.optimized_model_filepath = str(target)
    options.log_severity_level = 3
    ort.InferenceSession(str(source), options, providers=["CPUExecutionProvider"])
    model = onnx.load(str(target))
    foreign = sorted({n.domain for n in model.graph.node if n.domain not in ("", "ai.onnx")})
    if foreign:
        raise EmrError(f"onnxruntime {ort.__version__}'s basic level produced nodes of {', '.join(foreign)}; "
                       f"the pre-optimised graph must stay standard ONNX")
    return model


def max_change(plain: str | os.PathLike, optimised: str | os.PathLike, feeds: Sequence[Feed]
               ) -> dict[str, float]:
    """Relative L2 change of each contract output of ``optimised`` against ``plain``, the worst
    over ``feeds``. Both graphs run as written (no runtime optimisation), so the check covers
    the rewrite itself and not what onnxruntime would make of either file."""
    ref_session = onnx_session(plain, optimised=False)
    new_session = onnx_session(optimised, optimised=False)
    worst = dict.fromkeys(OUTPUT_NAMES, 0.0)
    for feed in feeds:
        ref, new = run_onnx(ref_session, feed), run_onnx(new_session, feed)
        for name in OUTPUT_NAMES:
            worst[name] = max(worst[name], rel_l2(new[name], ref[name]))
    return worst


def preoptimise(source: str | os.PathLike, target: str | os.PathLike, feeds: Sequence[Feed]
                ) -> dict[str, float]:
    """Write the basic-level pre-optimised copy of the export ``source`` to ``target``.

    Args:
        source: an fp32 export.
        target: the file to write (not atomically: the caller's temporary folder).
        feeds: synthetic pairs on which both files must agree within :data:`BOUND`.

    Returns:
        The worst relative L2 change of each contract output.

    Raises:
        EmrError: a non-standard node, or a change beyond :data:`BOUND`.
    """
    model = basic_level_graph(source, target)
    unbroadcast_initializers(model)
    share_equal_initializers(model)
    prune_opset_imports(model)
    set_metadata(model, {"emr.preoptimised": json.dumps(
        {"level": "basic", "onnxruntime": ort.__version__, "bound_rel_l2": BOUND})})
    onnx.checker.check_model(model, full_check=True)
    onnx.shape_inference.infer_shapes(model, strict_mode=True)
    onnx.save(model, str(target))
    change = max_change(source, target, feeds)
    bad = {k: v for k, v in change.items() if not v <= BOUND}
    if bad:
        detail = ", ".join(f"{k} rel. L2 {v:.3g}" for k, v in bad.items())
        raise EmrError(f"the pre-optimised graph changes the outputs beyond {BOUND:g} ({detail})")
    return change

