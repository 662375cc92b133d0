"""``emr eval kitti --model`` and :mod:`emr_infer.report.evaluate_model` on the TEST FIXTURE model.

The fixture's predictions are known in closed form (``fixture_trees.expected_motion``), so fake
trees whose GT is that prediction plus planted errors have exact, hand-countable scores.
"""

import json

import cv2
import numpy as np
import pytest

from emr_infer.errors import EmrError
from emr_infer.report.evaluate_model import evaluate_sceneflow_model
from emr_infer.geometry.se3 import chain_trajectory
from emr_infer.kitti import png
from emr_infer.kitti.evaluate import evaluate_sceneflow_dir
from emr_infer.kitti.npz import load_depth_npz, save_depth_npz
from emr_infer.kitti.poses import read_poses
from tests.cli_checks import assert_user_error
from tests.emr_infer.cli.test_eval_cli import run, run_json

from tests.emr_infer.conftest import DEPTH_PER_BASELINE, FIXTURE_WH, fixture_transform
from tests.emr_infer.fixture_trees import (RAW_DRIVE, expected_motion, write_odometry_sequence, write_raw_drive,
                                          write_sceneflow_frames)

W, H = FIXTURE_WH
OCC_PIXELS = (H - 1) * W  # row 0 has no GT
NOC_PIXELS = (H - 1) * (W - 10)  # noc also drops columns 0..9
FG_PIXELS = (H - 1) * 40  # obj_map: columns >= 280 are a car


def _write_gt(split, idx, planted):
    """GT of image ``idx`` = the fixture's prediction, plus ``planted`` errors on image 1."""
    motion = expected_motion()
    disp0, disp1, flow = motion.disparity1.copy(), motion.disparity2.copy(), motion.flow.copy()
    if planted:
        disp0[10:12, 100:103] += 10.0  # 6 bg pixels
        disp1[50, 300:304] += 10.0  # 4 fg pixels
        flow[20, 0:5, 0] += 6.0  # 5 bg pixels, outside noc
    valid = np.ones((H, W), bool)
    valid[0] = False
    noc = valid.copy()
    noc[:, :10] = False
    name = f"{idx:06d}_10.png"
    for kind, mask in (("occ", valid), ("noc", noc)):
        png.write_disp_png(split / f"disp_{kind}_0" / name, disp0, mask)
        png.write_disp_png(split / f"disp_{kind}_1" / name, disp1, mask)
        png.write_flow_png(split / f"flow_{kind}" / name, flow, mask)
    obj = np.zeros((H, W), np.uint8)
    obj[:, 280:] = 1
    (split / "obj_map").mkdir(exist_ok=True)
    cv2.imwrite(str(split / "obj_map" / name), obj)


@pytest.fixture(scope="module")
def sceneflow_tree(tmp_path_factory):
    root = tmp_path_factory.mktemp("kitti2015")
    write_sceneflow_frames(root, (0, 1))
    for idx in (0, 1):
        _write_gt(root / "training", idx, planted=idx == 1)
    return root


@pytest.fixture(scope="module")
def training_metrics(sceneflow_tree, fixture_model, tmp_path_factory):
    out = tmp_path_factory.mktemp("training")
    result = run("eval", "kitti", "--split", "training", "--data", sceneflow_tree, "--model", fixture_model,
                 "--threads", "1", "--write-pred", out / "pred", "--json", out / "m.json")
    assert result.exit_code == 0, result.output
    return json.loads((out / "m.json").read_text()), out / "pred"


@pytest.mark.parametrize(
    "key, expected",
    [
        ("D1-all", 100 * 6 / (2 * OCC_PIXELS)),
        ("D1-bg", 100 * 6 / (2 * (OCC_PIXELS - FG_PIXELS))),
        ("D1-fg", 0.0),
        ("D2-all", 100 * 4 / (2 * OCC_PIXELS)),
        ("D2-fg", 100 * 4 / (2 * FG_PIXELS)),
        ("Fl-all", 100 * 5 / (2 * OCC_PIXELS)),
        ("SF-all", 100 * 15 / (2 * OCC_PIXELS)),  # three disjoint sets
        ("D1-noc", 100 * 6 / (2 * NOC_PIXELS)),
        ("Fl-noc", 0.0),  # the flow errors sit in columns 0..4
        ("SF-noc", 100 * 10 / (2 * NOC_PIXELS)),
        ("D1-all-pixels", 2 * OCC_PIXELS),
        ("density", 1.0),
    ],
)
def test_training_scores_the_planted_errors(training_metrics, key, expected):
    metrics, _ = training_metrics
    assert metrics[key] == pytest.approx(expected, rel=1e-12)


def test_training_records_the_model(training_metrics, fixture_model):
    metrics, _ = training_metrics
    assert metrics["ids"] == [0, 1] and metrics["baseline"] == 0.54
    assert metrics["model"]["path"] == str(fixture_model) and metrics["model"]["iters"] == 0


def test_written_submission_scores_the_same_through_pred(training_metrics, sceneflow_tree):
    metrics, pred = training_metrics
    assert sorted(p.name for p in pred.iterdir()) == ["disp_0", "disp_1", "flow"]
    from_files = evaluate_sceneflow_dir(sceneflow_tree, pred).metrics
    for key in ("D1-all", "D2-fg", "Fl-all", "SF-all", "SF-noc", "D1-all-pixels"):
        assert from_files[key] == metrics[key], key
    assert from_files["EPE"] == pytest.approx(metrics["EPE"], abs=1 / 64)  # PNG quantisation


def test_training_ids_subset(sceneflow_tree, predictor):
    result = evaluate_sceneflow_model(predictor, sceneflow_tree, ids=[0])
    assert result.ids == (0,) and result.metrics["SF-all"] == 0.0
    assert result.metrics["EPE"] < np.sqrt(2) / 64  # the GT's PNG quantisation only


def test_training_frames_of_another_size_than_the_gt(tmp_path, predictor):
    write_sceneflow_frames(tmp_path, (0,), size_wh=(160, 48))
    _write_gt(tmp_path / "training", 0, planted=False)
    with pytest.raises(EmrError, match="image 000000 is 160x48, its ground truth 320x96"):
        evaluate_sceneflow_model(predictor, tmp_path)


@pytest.fixture(scope="module")
def raw_tree(tmp_path_factory):
    root = tmp_path_factory.mktemp("raw")
    write_raw_drive(root, {2: (0, 1, 2), 3: (0, 1)})
    split = root / "test_files.txt"
    # frame 2 is the drive's last (paired with frame 1); the r line reads camera 3
    lines = (f"{RAW_DRIVE[:10]}/{RAW_DRIVE} {n:010d} {side}\n" for n, side in ((0, "l"), (2, "l"), (1, "r")))
    split.write_text("".join(lines))
    gt = [np.full((H, W), 12.0) for _ in range(3)]
    gt[1][:50] = 0.0  # no GT in the top rows of one map
    save_depth_npz(root / "gt.npz", gt)
    return root, split


def eigen(tmp_path, raw_tree, model, *extra):
    root, split = raw_tree
    return run_json(tmp_path, "eval", "kitti", "--split", "eigen", "--data", root, "--split-file", split,
                    "--gt", root / "gt.npz", "--model", model, "--threads", "1", *extra)


def test_eigen_metric_depth_golden(tmp_path, raw_tree, fixture_model):
    metrics = eigen(tmp_path, raw_tree, fixture_model)  # predicted depth 20 * 0.54 = 10.8 m, GT 12 m
    assert metrics["images"] == 3
    assert metrics["abs_rel"] == pytest.approx(0.1, rel=1e-5)
    assert metrics["sq_rel"] == pytest.approx(1.2**2 / 12, rel=1e-5)
    assert metrics["rmse"] == pytest.approx(1.2, rel=1e-5)
    assert metrics["a1"] == 1.0 and "ratio_median" not in metrics


@pytest.mark.parametrize("extra, ratio", [(("--median-scaling",), 12 / 10.8), (("--baseline", "0.6"), None)])
def test_eigen_exact_after_scaling_or_baseline(tmp_path, raw_tree, fixture_model, extra, ratio):
    metrics = eigen(tmp_path, raw_tree, fixture_model, *extra)
    assert metrics["abs_rel"] == pytest.approx(0.0, abs=1e-6)
    assert metrics.get("ratio_median") == (None if ratio is None else pytest.approx(ratio, rel=1e-6))


def test_eigen_writes_a_prediction_archive(tmp_path, raw_tree, fixture_model):
    eigen(tmp_path, raw_tree, fixture_model, "--write-pred", tmp_path / "pred.npz")
    maps = load_depth_npz(tmp_path / "pred.npz")
    assert len(maps) == 3 and maps[0].shape == (H, W)
    np.testing.assert_allclose(maps[2], DEPTH_PER_BASELINE * 0.54, rtol=1e-6)


@pytest.fixture(scope="module")
def odometry_tree(tmp_path_factory):
    root = tmp_path_factory.mktemp("odometry")
    gt_step = fixture_transform()
    gt_step[:3, 3] *= 1.1  # GT moves 10 % further than the fixture's ego-motion
    write_odometry_sequence(root, "09", 5, gt_step=gt_step)
    write_odometry_sequence(root, "08", 3, gt_step=fixture_transform())
    write_odometry_sequence(root, "10", 3, camera=0, gt_step=fixture_transform())
    write_odometry_sequence(root, "11", 3)  # no poses/11.txt
    return root


def odometry(tmp_path, root, model, *extra):
    return run_json(tmp_path, "eval", "kitti", "--split", "odometry", "--data", root, "--model", model,
                    "--threads", "1", *extra)


@pytest.mark.parametrize("align, ate", [("none", 0.1 * np.linalg.norm(fixture_transform()[:3, 3]) * np.sqrt(6)),
                                        ("scale", 0.0)])
def test_odometry_chained_trajectory_golden(tmp_path, odometry_tree, fixture_model, align, ate):
    metrics = odometry(tmp_path, odometry_tree, fixture_model, "--seq", "09", "--align", align)
    seq = metrics["sequences"]["09"]
    assert seq["frames"] == 5 and seq["segments"] == 0 and seq["t_err"] is None  # no 100 m segment
    assert seq["ate"] == pytest.approx(ate, abs=1e-6)


def test_odometry_writes_the_chained_poses(tmp_path, odometry_tree, fixture_model):
    odometry(tmp_path, odometry_tree, fixture_model, "--seq", "09", "--write-pred", tmp_path / "est")
    expected = chain_trajectory(np.repeat(fixture_transform()[None], 4, axis=0))
    np.testing.assert_allclose(read_poses(tmp_path / "est" / "09.txt"), expected, atol=1e-6)


def test_odometry_grey_camera_without_warnings(tmp_path, odometry_tree, fixture_model):
    out = tmp_path / "m.json"
    result = run("eval", "kitti", "--split", "odometry", "--data", odometry_tree, "--model", fixture_model,
                 "--seq", "10", "--camera", "0", "--json", out)
    assert result.exit_code == 0, result.output
    assert result.stderr == ""
    assert json.loads(out.read_text())["sequences"]["10"]["ate"] == pytest.approx(0.0, abs=1e-6)


def test_odometry_two_sequences_after_one_seq_flag(tmp_path, odometry_tree, fixture_model):
    metrics = odometry(tmp_path, odometry_tree, fixture_model, "--seq", "09", "8")
    assert sorted(metrics["sequences"]) == ["08", "09"] and metrics["frames"] == 8
    ate_09 = metrics["sequences"]["09"]["ate"]
    assert metrics["sequences"]["08"]["ate"] == pytest.approx(0.0, abs=1e-6)
    assert metrics["ate"] == pytest.approx(np.sqrt(5 * ate_09**2 / 8), rel=1e-6)  # RMSE over all frames


def test_without_pred_or_model_the_bundled_model_is_scored(tmp_path, sceneflow_tree):
    out = tmp_path / "m.json"
    result = run("eval", "kitti", "--split", "training", "--data", sceneflow_tree, "--threads", "1",
                 "--ids", "0", "--json", out)
    assert result.exit_code == 0, result.output
    assert "emr_compact_n12" in json.loads(out.read_text())["model"]["path"]


@pytest.mark.parametrize(
    "args, fragment",
    [
        (("--split", "training", "--data", "{tree}", "--model", "{tmp}/absent.onnx"), "model not found"),
        (("--split", "training", "--data", "{tree}", "--model", "{model}", "--pred", "{tmp}"), "not both"),
        (("--split", "eigen", "--gt", "{tmp}/gt.npz"), "needs --data RAW_ROOT, --split-file"),  # bundled model
        (("--split", "training", "--model", "{model}"), "--split training with --model needs --data ROOT"),
        (("--split", "training", "--data", "{tree}", "--model", "{model}", "--seq", "09"), "--seq is not used"),
        (("--split", "training", "--data", "{tree}", "--pred", "{tmp}", "--write-pred", "{tmp}/w"),
         "--write-pred is not used with --split training --pred"),
        (("--split", "eigen", "--data", "{tree}", "--model", "{model}"), "needs --data RAW_ROOT, --split-file"),
        (("--split", "odometry", "--data", "{odom}", "--model", "{model}", "--seq", "11"),
         "odometry pose file not found"),
        (("--split", "odometry", "--data", "{odom}", "--model", "{model}", "--seq", "12"),
         "odometry pose file not found"),
        (("--split", "odometry", "--data", "{odom}", "--model", "{model}"), "needs --data ODOM_ROOT and --seq"),
        (("--split", "training", "--data", "{tree}", "--model", "{model}", "stray"), "unexpected argument 'stray'"),
    ],
)
def test_model_mode_usage_errors(tmp_path, sceneflow_tree, odometry_tree, fixture_model, args, fragment):
    values = {"tree": sceneflow_tree, "odom": odometry_tree, "model": fixture_model, "tmp": tmp_path}
    assert_user_error(run("eval", "kitti", *(a.format(**values) for a in args)), fragment)


@pytest.mark.slow
@pytest.mark.torch
def test_untrained_compact_export_end_to_end(tmp_path):
    """A RANDOMLY INITIALISED (untrained) compact export through eval and odometry: the machinery
    only (finite scores in range, valid rigid poses); the numbers mean nothing."""
    torch = pytest.importorskip("torch")
    from export.onnx_export import export_onnx
    from models_src.build import build_model
    from models_src.config import preset

    torch.manual_seed(0)
    model = export_onnx(build_model(preset("compact")), tmp_path / "compact_untrained.onnx", iters=1, size_wh=(128, 64))
    size = (160, 80)  # frames of another size than the model: the resize rules run too
    write_sceneflow_frames(tmp_path / "kitti", (0,), size_wh=size)
    split = tmp_path / "kitti" / "training"
    png.write_disp_png(split / "disp_occ_0" / "000000_10.png", np.full(size[::-1], 20.0))
    png.write_flow_png(split / "flow_occ" / "000000_10.png", np.zeros((*size[::-1], 2)))
    metrics = run_json(tmp_path, "eval", "kitti", "--split", "training", "--data", tmp_path / "kitti",
                       "--model", model, "--threads", "1")
    assert metrics["model"]["training"] == "untrained" and metrics["D1-all-pixels"] == size[0] * size[1]
    assert 0 <= metrics["D1-all"] <= 100 and 0 <= metrics["Fl-all"] <= 100 and np.isfinite(metrics["EPE"])
    sequence = write_odometry_sequence(tmp_path / "odometry", "00", 3, size_wh=size)
    result = run("odometry", sequence, "--model", model, "--threads", "1", "-o", tmp_path / "poses.txt")
    assert result.exit_code == 0, result.output
    poses = read_poses(tmp_path / "poses.txt")
    assert poses.shape == (3, 4, 4) and np.isfinite(poses).all()
    for R in poses[:, :3, :3]:
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-4)


def test_a_failure_mid_run_leaves_no_prediction_file(tmp_path, sceneflow_tree, fixture_model):
    import shutil

    tree = tmp_path / "tree"
    shutil.copytree(sceneflow_tree, tree)
    broken = tree / "training" / "image_2" / "000001_11.png"
    broken.write_bytes(broken.read_bytes()[:300])  # truncated: image 1 fails after image 0 is scored
    out = tmp_path / "out"
    result = run("eval", "kitti", "--split", "training", "--data", tree, "--model", fixture_model,
                 "--threads", "1", "--write-pred", out / "pred")
    assert_user_error(result, "truncated")
    assert not out.exists() or list(out.iterdir()) == []
