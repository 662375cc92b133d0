"""Test fixtures of the runtime: an analytic ONNX model that satisfies the contract.

TEST FIXTURE ONLY, never shipped: ``build_fixture_model`` writes a tiny graph (made with
``onnx.helper``, no torch) whose outputs are exact for a simple scene: constant depth
``Z = DEPTH_PER_BASELINE * baseline`` and one rigid translation ``TRANSLATION`` (no rotation).
Its rigidity output is frame 1's red channel, so channel order is observable. The metadata is
real (contract version, input size, output list), so the Predictor's checks run against it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from emr_infer.contract import CONTRACT_VERSION, INPUTS, OUTPUTS

#: Fixture scene: depth of every pixel per metre of baseline, and the camera-1 -> camera-2
#: translation in metres.
DEPTH_PER_BASELINE = 20.0
TRANSLATION = (0.2, 0.05, 0.8)
FIXTURE_WH = (320, 96)


def fixture_transform() -> np.ndarray:
    """The fixture's (4, 4) transform camera 1 -> camera 2 (pure translation)."""
    T = np.eye(4)
    T[:3, 3] = TRANSLATION
    return T


def fixture_metadata(width: int, height: int) -> dict[str, str]:
    """Real emr metadata for the fixture graph."""
    return {
        "emr.contract_version": str(CONTRACT_VERSION),
        "emr.iters": "0",
        "emr.input_width": str(width),
        "emr.input_height": str(height),
        "emr.outputs_json": json.dumps([{"name": o.name, "shape": o.shape, "unit": o.unit} for o in OUTPUTS]),
        "emr.config_json": json.dumps({"model": "TEST FIXTURE: analytic constant depth + translation"}),
        "emr.training_json": json.dumps("untrained (test fixture)"),
        "emr.precision": "fp32",
    }


def _nodes(width: int, height: int):
    from onnx import TensorProto, helper, numpy_helper

    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    T = fixture_transform().astype(np.float32)
    t = np.asarray(TRANSLATION, np.float32)
    consts = {
        "U": u[None], "V": v[None], "ones": np.ones((1, height, width), np.float32),
        "k_depth": np.array([DEPTH_PER_BASELINE], np.float32), "tx": t[:1], "ty": t[1:2], "tz": t[2:],
        "T1": T[None], "T_field": np.broadcast_to(T, (1, height, width, 4, 4)).copy(),
        "S_field": np.broadcast_to(t, (1, height, width, 3)).copy(),
        "i0": np.array([0], np.int64), "i1": np.array([1], np.int64), "i2": np.array([2], np.int64),
        "i3": np.array([3], np.int64), "shape111": np.array([1, 1, 1], np.int64), "axis_last": np.array([-1], np.int64),
    }
    inits = [numpy_helper.from_array(value, name) for name, value in consts.items()]
    n = helper.make_node
    nodes = [
        n("Gather", ["intrinsics", "i0"], ["fx0"], axis=1), n("Gather", ["intrinsics", "i1"], ["fy0"], axis=1),
        n("Gather", ["intrinsics", "i2"], ["cx0"], axis=1), n("Gather", ["intrinsics", "i3"], ["cy0"], axis=1),
        *[n("Reshape", [f"{k}0", "shape111"], [k]) for k in ("fx", "fy", "cx", "cy")],
        n("Mul", ["baseline", "k_depth"], ["z0"]), n("Reshape", ["z0", "shape111"], ["Z"]),
        n("Mul", ["Z", "ones"], ["depth1"]),
        n("Add", ["Z", "tz"], ["Z2"]), n("Mul", ["Z2", "ones"], ["depth2"]),
        n("Mul", ["tz", "ones"], ["depth_change"]),
        n("Reshape", ["baseline", "shape111"], ["B"]), n("Mul", ["fx", "B"], ["fxB"]),
        n("Div", ["fxB", "depth1"], ["disparity1"]), n("Div", ["fxB", "depth2"], ["disparity2"]),
    ]
    for axis, f, c, grid, tr in (("u", "fx", "cx", "U", "tx"), ("v", "fy", "cy", "V", "ty")):
        nodes += [
            n("Sub", [grid, c], [f"{axis}_c"]), n("Div", [f"{axis}_c", f], [f"{axis}_n"]),
            n("Mul", [f"{axis}_n", "Z"], [f"{axis}_X"]), n("Add", [f"{axis}_X", tr], [f"{axis}_X2"]),
            n("Div", [f"{axis}_X2", "Z2"], [f"{axis}_p"]), n("Mul", [f"{axis}_p", f], [f"{axis}_q"]),
            n("Add", [f"{axis}_q", c], [f"{axis}_2"]), n("Sub", [f"{axis}_2", grid], [f"flow_{axis}"]),
            n("Unsqueeze", [f"flow_{axis}", "axis_last"], [f"flow_{axis}_e"]),
        ]
    nodes += [
        n("Concat", ["flow_u_e", "flow_v_e"], ["flow"], axis=-1),
        n("Identity", ["T_field"], ["se3_field"]), n("Identity", ["T1"], ["ego_motion"]),
        n("Identity", ["S_field"], ["scene_flow"]),
        n("Gather", ["image1", "i0"], ["red"], axis=1), n("Reshape", ["red", "shape111_hw"], ["rigidity"]),
    ]
    inits.append(numpy_helper.from_array(np.array([1, height, width], np.int64), "shape111_hw"))
    f32 = TensorProto.FLOAT
    inputs = [helper.make_tensor_value_info(name, f32, shape) for name, shape in
              zip(INPUTS, ([1, 3, height, width], [1, 3, height, width], [1, 4], [1]))]
    shapes = {"H,W": [1, height, width], "H,W,2": [1, height, width, 2], "H,W,3": [1, height, width, 3],
              "H,W,4,4": [1, height, width, 4, 4], "4,4": [1, 4, 4]}
    outputs = [helper.make_tensor_value_info(o.name, f32, shapes[o.shape]) for o in OUTPUTS]
    return nodes, inits, inputs, outputs


def build_fixture_model(path: Path, width: int = FIXTURE_WH[0], height: int = FIXTURE_WH[1], *,
                        metadata: dict[str, str] | None = None, drop_output: str | None = None) -> Path:
    """Write the TEST FIXTURE model (see the module docstring) to ``path``.

    Args:
        metadata: keys to override (a value of None removes the key).
        drop_output: leave this contract output out of the graph (to test refusal).
    """
    import onnx
    from onnx import helper

    nodes, inits, inputs, outputs = _nodes(width, height)
    outputs = [o for o in outputs if o.name != drop_output]
    graph = helper.make_graph(nodes, "emr_test_fixture_analytic", inputs, outputs, inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="emr-tests")
    model.ir_version = 8
    meta = fixture_metadata(width, height)
    for key, value in (metadata or {}).items():
        if value is None:
            meta.pop(key, None)
        else:
            meta[key] = value
    helper.set_model_props(model, meta)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    """Saved optimised graphs go to a per-session temporary cache, never ~/.cache."""
    monkeypatch.setenv("EMR_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "emr-cache"))


@pytest.fixture(scope="session")
def fixture_model(tmp_path_factory) -> Path:
    """Path of the TEST FIXTURE contract model at 320x96."""
    pytest.importorskip("onnx")
    return build_fixture_model(tmp_path_factory.mktemp("model") / "emr_test_fixture_320x96.onnx")


@pytest.fixture(scope="session")
def predictor(fixture_model, tmp_path_factory):
    """A Predictor on the fixture model (one thread)."""
    from emr_infer.runtime.predictor import Predictor

    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("EMR_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "emr-cache"))
        return Predictor(fixture_model, threads=1)
