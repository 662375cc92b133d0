"""The Predictor on a real export: a RANDOMLY INITIALISED (untrained) compact model.

Tests the machinery only (metadata, shapes, resizing, CLI files); the numbers mean nothing.
Needs torch for the export (the Predictor itself stays torch-free); the one export at 128x64,
N = 1 is shared by the module and takes ~10 s.
"""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from emr_infer.cli import main
from emr_infer.runtime.predictor import Predictor, default_intrinsics

pytestmark = [pytest.mark.torch]

SAMPLES = Path(__file__).resolve().parents[3] / "samples" / "kitti" / "scene_flow_2015" / "training"

MODEL_WH = (128, 64)


@pytest.fixture(scope="module")
def untrained_model(tmp_path_factory):
    torch = pytest.importorskip("torch")
    from export.onnx_export import export_onnx
    from models_src.build import build_model
    from models_src.config import preset

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("export") / "compact_untrained_128x64_n1.onnx"
    return export_onnx(build_model(preset("compact")), path, iters=1, size_wh=MODEL_WH)


def test_untrained_export_serves_every_output_at_the_input_size(untrained_model):
    predictor = Predictor(untrained_model, threads=1)
    assert predictor.model_size == MODEL_WH and predictor.info.iters == 1
    assert json.loads(predictor.info.training_json) == "untrained"
    image = np.random.default_rng(0).integers(0, 256, (80, 200, 3), dtype=np.uint8)
    pred = predictor.predict(image, image[:, ::-1].copy(), default_intrinsics(200, 80))
    for name, tail in [("depth1", ()), ("flow", (2,)), ("se3_field", (4, 4)), ("scene_flow", (3,))]:
        values = getattr(pred, name)
        assert values.shape == (80, 200, *tail) and np.isfinite(values).all(), name
    assert (pred.depth1 > 0).all() and ((pred.rigidity >= 0) & (pred.rigidity <= 1)).all()
    R = pred.ego_motion[:3, :3].astype(np.float64)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-4)


def test_untrained_export_through_the_cli(untrained_model, tmp_path):
    frames = []
    for i in range(2):
        path = tmp_path / f"{i}.png"
        cv2.imwrite(str(path), np.random.default_rng(i).integers(0, 256, (80, 200, 3), dtype=np.uint8))
        frames.append(str(path))
    result = CliRunner().invoke(main, ["infer", *frames, "-o", str(tmp_path / "out"), "--model", str(untrained_model),
                                       "--threads", "1", "--format", "npz,kitti"])
    assert result.exit_code == 0, result.output
    record = json.loads((tmp_path / "out" / "emr_result.json").read_text())
    assert record["model"]["training"] == "untrained" and record["image_size"] == [200, 80]


def _real_pair(tmp_path):
    return [SAMPLES / "image_2" / f"000000_{t}.png" for t in (10, 11)], 1242, 375


def _synthetic_pair(tmp_path):
    from emr_infer.synth import render_pair, scene_flow_world

    sample = render_pair(scene_flow_world(seed=7, index=0), frame=0, size_wh=(320, 96))
    paths = [tmp_path / "s1.png", tmp_path / "s2.png"]
    for path, image in zip(paths, (sample.left1, sample.left2)):
        cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    return paths, 320, 96


@pytest.mark.parametrize("pair", [_real_pair, _synthetic_pair], ids=["kitti_000000", "synthetic"])
def test_cli_end_to_end_on_real_and_synthetic_pairs(untrained_model, tmp_path, pair):
    frames, width, height = pair(tmp_path)
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["infer", *map(str, frames), "-o", str(out), "--model", str(untrained_model),
                                       "--threads", "1", "--format", "npz,se3,kitti,png,ply"])
    assert result.exit_code == 0, result.output
    for name, tail in [("depth1", ()), ("depth2", ()), ("scene_flow", (3,)), ("twist_field", (6,)),
                       ("se3_field", (4, 4)), ("rigidity", ())]:
        values = np.load(out / f"{name}.npy")
        assert values.shape == (height, width, *tail) and np.isfinite(values).all(), name
    for name in ("disp_0.png", "disp_1.png", "flow.png", "flow_color.png", "points.ply"):
        assert (out / name).stat().st_size > 0, name
    T = np.array(json.loads((out / "ego_motion.json").read_text())["T_ego"])
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-4)
    np.testing.assert_allclose(np.linalg.det(T[:3, :3]), 1.0, atol=1e-4)
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1])
