"""What an exported file says about itself, and that the runtime accepts it."""

from __future__ import annotations

import json

import numpy as np
import onnx
import pytest

pytest.importorskip("torch")

from emr_infer.contract import (CONTRACT_VERSION, INPUTS, METADATA_KEYS, OUTPUT_NAMES,  # noqa: E402
                                OUTPUTS)
from emr_infer.geometry.camera import Intrinsics  # noqa: E402
from emr_infer.geometry.motion import motion_from_se3_field  # noqa: E402
from emr_infer.runtime.predictor import Predictor  # noqa: E402
from export.metadata import UNTRAINED, build_metadata, is_untrained  # noqa: E402
from export.onnx_export import describe  # noqa: E402
from models_src.contract_wrapper import contract_shape  # noqa: E402
from models_src.config import compact, config_from_dict  # noqa: E402
from tests.export.helpers import FAST_ITERS, FAST_SIZE, PAIR, kitti_intrinsics  # noqa: E402


@pytest.fixture(scope="module")
def meta(fast_export):
    return describe(fast_export.path)


def test_every_contract_key_is_present(meta):
    assert set(METADATA_KEYS) <= set(meta)


@pytest.mark.parametrize(("key", "value"), [
    ("emr.contract_version", str(CONTRACT_VERSION)),
    ("emr.iters", str(FAST_ITERS)),
    ("emr.input_width", str(FAST_SIZE[0])),
    ("emr.input_height", str(FAST_SIZE[1])),
    ("emr.precision", "fp32"),
    ("emr.opset", "17"),
])
def test_scalar_metadata(meta, key, value):
    assert meta[key] == value


def test_outputs_listed_with_units(meta):
    listed = json.loads(meta["emr.outputs_json"])
    expected = [(o.name, o.shape, o.unit) for o in OUTPUTS]
    assert [(o["name"], o["shape"], o["unit"]) for o in listed] == expected


def test_config_round_trips(meta):
    assert config_from_dict(json.loads(meta["emr.config_json"])) == compact()


def test_random_init_is_labelled_untrained(meta):
    assert json.loads(meta["emr.training_json"]) == UNTRAINED
    assert is_untrained(meta)


def test_training_record_is_stored():
    info = {"data": "kitti_raw kitti_train split", "steps": 1000, "loss": {"alpha": 0.15}}
    meta = build_metadata(config={"name": "compact"}, iters=4, size_wh=(64, 32), precision="fp16",
                          training_info=info, opset=17, exporter="test")
    assert json.loads(meta["emr.training_json"]) == info and not is_untrained(meta)
    assert meta["emr.precision"] == "fp16"


def test_unknown_precision_is_refused():
    with pytest.raises(ValueError, match="precision"):
        build_metadata(config={}, iters=1, size_wh=(8, 8), precision="bf16", training_info=None,
                       opset=17, exporter="test")


def test_graph_io_follows_the_contract(fast_export):
    graph = onnx.load(str(fast_export.path)).graph

    def dims(value):
        return tuple(d.dim_value for d in value.type.tensor_type.shape.dim)

    width, height = FAST_SIZE
    assert [(i.name, dims(i)) for i in graph.input] == [
        ("image1", (1, 3, height, width)), ("image2", (1, 3, height, width)),
        ("intrinsics", (1, 4)), ("baseline", (1,))]
    assert [i.name for i in graph.input] == list(INPUTS)
    expected = [(n, contract_shape(n, FAST_SIZE)) for n in OUTPUT_NAMES]
    assert [(o.name, dims(o)) for o in graph.output] == expected


def test_export_result_describes_the_file(fast_export):
    assert fast_export.size_bytes == fast_export.path.stat().st_size
    assert fast_export.node_count == len(onnx.load(str(fast_export.path)).graph.node)
    assert fast_export.precision == "fp32" and fast_export.precision_report is None


def test_predictor_serves_the_export(fast_export, tmp_path, monkeypatch):
    monkeypatch.setenv("EMR_CACHE_DIR", str(tmp_path))
    predictor = Predictor(fast_export.path, threads=2)
    assert predictor.model_size == FAST_SIZE and predictor.info.iters == FAST_ITERS
    pred = predictor.predict(*PAIR, intrinsics=kitti_intrinsics())
    assert pred.flow.shape == (375, 1242, 2) and np.isfinite(pred.flow).all()


@pytest.mark.parametrize("name", ["scene_flow", "depth_change", "disparity2", "flow"])
def test_outputs_agree_with_numpy_geometry(onnx_outputs, feeds, name):
    """flow, dD, scene flow and the registered disparity follow from D1 and the SE3 field by
    the runtime's own numpy geometry (the contract's definitions)."""
    feed, out = feeds["kitti"], {k: v[0] for k, v in onnx_outputs["kitti"].items()}
    K = Intrinsics(*map(float, feed["intrinsics"][0]))
    oracle = motion_from_se3_field(out["depth1"], out["se3_field"], K, float(feed["baseline"][0]))
    assert oracle.valid.all()
    np.testing.assert_allclose(out[name], getattr(oracle, name), rtol=1e-3, atol=1e-3)
