"""The basic-level pre-optimised export: standard ONNX, fewer nodes, the same outputs, and the
broadcast constants that folding materialises stored small again."""

from __future__ import annotations

import json

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper, numpy_helper

pytest.importorskip("torch")

from emr_infer.errors import EmrError  # noqa: E402
from export import onnx_export  # noqa: E402
from export.metadata import read_metadata  # noqa: E402
from export.onnx_export import export_model  # noqa: E402
from export.parity import onnx_session, run_onnx  # noqa: E402
from export.preoptimise import (  # noqa: E402
    BOUND, minimal_source, prune_opset_imports, share_equal_initializers, unbroadcast_initializers,
)
from tests.export.helpers import FAST_ITERS, FAST_SIZE  # noqa: E402


def test_minimal_source_cuts_each_repeated_axis_to_one():
    grid = np.broadcast_to(np.arange(5, dtype=np.float32)[None, :], (3, 5))  # a column index
    assert minimal_source(grid).shape == (1, 5)
    bias = np.broadcast_to(np.array([1.5, -2.0], np.float32)[None, :, None, None], (1, 2, 4, 6))
    source = minimal_source(bias)
    assert source.shape == (1, 2, 1, 1) and source.ravel().tolist() == [1.5, -2.0]
    signed = np.array([[0.0, -0.0], [0.0, -0.0]], np.float32)  # 0 and -0: equal numbers, other bits
    assert minimal_source(signed).shape == (1, 2)  # the rows repeat; the columns do not
    assert minimal_source(signed.T.copy()).shape == (2, 1)
    varied = np.arange(12, dtype=np.int64).reshape(3, 4)
    assert minimal_source(varied).shape == (3, 4)


def _graph_model(inits, nodes, out_shape):
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, out_shape)
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, out_shape)
    graph = helper.make_graph(nodes, "g", [x], [y], [numpy_helper.from_array(a, n) for n, a in inits])
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17), helper.make_opsetid("com.microsoft", 1)])


def _run(model, x):
    session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    return session.run(None, {"x": x})[0]


def test_unbroadcast_and_sharing_keep_the_outputs_bit_for_bit():
    rows = np.broadcast_to(np.arange(40, dtype=np.float32)[:, None], (40, 50)).copy()  # 8,000 bytes
    noise = np.random.default_rng(0).standard_normal((40, 50)).astype(np.float32)
    small = np.full((2, 3), 7.0, np.float32)  # under MIN_BYTES: left alone
    model = _graph_model(
        [("rows", rows), ("noise", noise), ("noise_copy", noise.copy())],
        [helper.make_node("Add", ["x", "rows"], ["a"]), helper.make_node("Mul", ["a", "noise"], ["b"]),
         helper.make_node("Sub", ["b", "noise_copy"], ["y"])], [40, 50])
    x = np.random.default_rng(1).standard_normal((40, 50)).astype(np.float32)
    before = _run(model, x)
    assert unbroadcast_initializers(model) == 8000 - 40 * 4
    assert share_equal_initializers(model) == 1
    names = {i.name: tuple(i.dims) for i in model.graph.initializer}
    assert names == {"rows/source": (40, 1), "rows/shape": (2,), "noise": (40, 50)}
    assert model.graph.node[0].op_type == "Expand" and model.graph.node[0].output[0] == "rows"
    assert model.graph.node[-1].input[:] == ["b", "noise"]
    onnx.checker.check_model(model, full_check=True)
    assert np.array_equal(_run(model, x), before)
    untouched = _graph_model([("s", small)], [helper.make_node("Add", ["x", "s"], ["y"])], [2, 3])
    assert unbroadcast_initializers(untouched) == 0 and share_equal_initializers(untouched) == 0
    prune_opset_imports(untouched)
    assert [o.domain for o in untouched.opset_import] == [""]


@pytest.fixture(scope="module")
def preoptimised(fast_export, compact_model, tmp_path_factory):
    """The shared N = 2 export pre-optimised through export_model (tracing reused)."""
    out = tmp_path_factory.mktemp("preopt") / "m.onnx"
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(onnx_export, "trace_to_onnx", lambda *a, **k: onnx.load(str(fast_export.path)))
        patch.setattr(onnx_export, "CHECK_SEEDS", (0,))
        return export_model(compact_model, out, iters=FAST_ITERS, size_wh=FAST_SIZE, preoptimised=True)


def test_preoptimised_export_is_standard_smaller_and_the_same(preoptimised, fast_export, feeds):
    plain = onnx.load(str(fast_export.path))
    model = onnx.load(str(preoptimised.path))
    assert {n.domain for n in model.graph.node} == {""}
    assert [o.domain for o in model.opset_import] == [""]
    assert not any(n.op_type == "Constant" for n in model.graph.node)
    assert preoptimised.node_count < 0.7 * len(plain.graph.node)
    # what folding adds beyond the broadcasts it keeps small: stacked coordinate grids (2 % here)
    assert preoptimised.size_bytes <= 1.05 * fast_export.size_bytes
    assert max(preoptimised.preoptimised_change.values()) <= BOUND
    meta, plain_meta = read_metadata(model), read_metadata(plain)
    assert {k: meta[k] for k in plain_meta} == plain_meta
    assert json.loads(meta["emr.preoptimised"])["level"] == "basic"
    ref, new = onnx_session(fast_export.path), onnx_session(preoptimised.path)
    for feed in feeds.values():
        a, b = run_onnx(ref, feed), run_onnx(new, feed)
        for name in a:
            np.testing.assert_allclose(b[name], a[name], rtol=1e-5, atol=1e-6)


def test_preoptimise_takes_fp32_only(compact_model, tmp_path):
    with pytest.raises(EmrError, match="only an fp32 export can be pre-optimised"):
        export_model(compact_model, tmp_path / "m.onnx", iters=1, size_wh=FAST_SIZE, precision="fp16",
                     preoptimised=True)
    assert not (tmp_path / "m.onnx").exists()


def test_a_change_beyond_the_bound_is_refused(fast_export, compact_model, tmp_path, monkeypatch):
    from export import preoptimise

    monkeypatch.setattr(onnx_export, "trace_to_onnx", lambda *a, **k: onnx.load(str(fast_export.path)))
    monkeypatch.setattr(onnx_export, "CHECK_SEEDS", (0,))
    monkeypatch.setattr(preoptimise, "max_change", lambda *a: {"flow": 0.5, "depth1": 0.0})
    out = tmp_path / "m.onnx"
    out.write_bytes(b"kept")
    with pytest.raises(EmrError, match=r"beyond 1e-05 \(flow rel. L2 0.5\)"):
        export_model(compact_model, out, iters=FAST_ITERS, size_wh=FAST_SIZE, preoptimised=True)
    assert out.read_bytes() == b"kept"
