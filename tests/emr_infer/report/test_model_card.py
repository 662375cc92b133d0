"""The model card's evaluation: the TEST FIXTURE model (constant depth 20 B, one translation) and
the trivial baselines on a tiny synthetic tree and on the shipped real KITTI samples; every
expected number is derived here by hand from the GT files."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from emr_infer.cli import main
from emr_infer.errors import EmrError
from emr_infer.kitti import png
from emr_infer.kitti.calib import read_calib_cam_to_cam
from emr_infer.kitti.poses import read_poses
from emr_infer.report.card_scores import dis_flow, ego_errors, trajectory_drift
from emr_infer.report.card_sets import (evaluate_real_disparity, evaluate_real_drift, evaluate_real_flow,
                                        evaluate_real_odometry, evaluate_synthetic)
from emr_infer.report.model_card import PREDICTORS, CardResult, build_card, to_markdown
from emr_infer.synth.exact import read_exact
from emr_infer.synth.layouts import write_scene_flow_tree

from tests.emr_infer.conftest import DEPTH_PER_BASELINE, FIXTURE_WH, TRANSLATION

SAMPLES = Path(__file__).resolve().parents[3] / "samples" / "kitti"
B = 0.54
FX_1242 = 721.5377  # P_rect_02 of 2011_09_26 (000000, 000046)


def _rz(degrees: float, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    a = np.radians(degrees)
    T = np.eye(4)
    T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    T[:3, 3] = t
    return T


def _translation_error(t_pred, T_gt) -> float:
    """Hand formula: |t_pred - t_gt| / |t_gt| percent (R_gt orthonormal keeps the norm)."""
    return 100 * np.linalg.norm(np.asarray(t_pred) - T_gt[:3, 3]) / np.linalg.norm(T_gt[:3, 3])


def _angle(R: np.ndarray) -> float:
    """Rotation angle, degrees: atan2(|vee(R - R^T)| / 2, (tr R - 1) / 2), well conditioned near 0."""
    sine = np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2
    return float(np.degrees(np.arctan2(sine, (np.trace(R) - 1) / 2)))


def _d1(disp, valid, pred) -> float:
    """KITTI D1 by hand: err > 3 px and err > 5 % of the GT, over valid GT pixels."""
    err = np.abs(disp - pred)[valid]
    return 100 * np.count_nonzero((err > 3) & (err > 0.05 * disp[valid])) / np.count_nonzero(valid)


@pytest.mark.parametrize("pred, gt, expected", [
    (np.eye(4), _rz(0, (1, 0, 0)), (100.0, 0.0)),
    (_rz(0, (2, 0, 0)), _rz(0, (1, 0, 0)), (100.0, 0.0)),
    (_rz(0, (1, 0, 0)), _rz(90, (1, 0, 0)), (0.0, 90.0)),
    (_rz(10, (0, 0, 1.1)), _rz(0, (0, 0, 1)), (10.0, 10.0)),
])
def test_ego_errors_golden(pred, gt, expected):
    t_pct, r_deg = ego_errors(pred[None], gt[None])
    assert (t_pct[0], r_deg[0]) == pytest.approx(expected, abs=1e-9)


def test_ego_errors_refuse_a_motion_without_translation():
    with pytest.raises(EmrError, match="no translation"):
        ego_errors(np.eye(4)[None], _rz(5)[None])


@pytest.fixture(scope="module")
def tree(tmp_path_factory) -> Path:
    """Two held-out synthetic pairs at the fixture model's size."""
    return write_scene_flow_tree(tmp_path_factory.mktemp("card_tree"), 2, 900000, FIXTURE_WH)


@pytest.fixture(scope="module")
def synthetic(predictor, tree) -> dict[str, float]:
    return evaluate_synthetic(predictor, tree)


def _tree_gt(tree: Path, idx: int):
    disp, valid = png.read_disp_png(tree / "training" / "disp_occ_0" / f"{idx:06d}_10.png")
    fx = read_calib_cam_to_cam(tree / "training" / "calib_cam_to_cam" / f"{idx:06d}.txt")["P_rect_02"][0]
    return disp, valid, float(fx)


def test_synthetic_ego_of_fixture_and_identity(synthetic, tree):
    gts = [read_exact(tree / "training" / "emr_exact" / f"{i:06d}.npz")["T_ego"] for i in (0, 1)]
    expected = [_translation_error(TRANSLATION, T) for T in gts]
    assert synthetic["synthetic.model.t_err_pct_mean"] == pytest.approx(np.mean(expected), rel=1e-5)
    assert synthetic["synthetic.model.r_err_deg_median"] == pytest.approx(np.median([_angle(T[:3, :3]) for T in gts]),
                                                                          abs=1e-4)
    assert synthetic["synthetic.zero_flow.t_err_pct_mean"] == pytest.approx(100.0, abs=1e-9)


def test_synthetic_constant_depth_by_hand(synthetic, tree):
    maps = [_tree_gt(tree, i) for i in (0, 1)]
    depth = float(np.median(np.concatenate([fx * B / d[v] for d, v, fx in maps])))
    outliers = [_d1(d, v, fx * B / depth) * np.count_nonzero(v) for d, v, fx in maps]
    assert synthetic["synthetic.constant_depth_m"] == pytest.approx(depth, rel=1e-6)
    assert synthetic["synthetic.constant_depth.D1-all"] == pytest.approx(
        sum(outliers) / sum(np.count_nonzero(v) for _, v, _ in maps), abs=1e-6)


def test_synthetic_model_d1_is_that_of_its_constant_disparity(synthetic, tree):
    maps = [_tree_gt(tree, i) for i in (0, 1)]
    counted = [(_d1(d, v, fx / DEPTH_PER_BASELINE), np.count_nonzero(v)) for d, v, fx in maps]
    expected = sum(p * n for p, n in counted) / sum(n for _, n in counted)
    assert synthetic["synthetic.model.D1-all"] == pytest.approx(expected, abs=1e-3)


def test_synthetic_keys(synthetic):
    regions = [f"{m}-{r}" for m in ("D1", "D2", "Fl", "SF") for r in ("bg", "fg", "all")]
    assert {f"synthetic.model.{k}" for k in regions} <= synthetic.keys()
    assert "synthetic.zero_flow.D1-all" not in synthetic and "synthetic.constant_depth.Fl-all" not in synthetic
    assert {f"synthetic.dis_flow.{k}" for k in ("Fl-bg", "Fl-fg", "Fl-all", "EPE")} <= synthetic.keys()
    assert "synthetic.dis_flow.D1-all" not in synthetic and "synthetic.dis_flow.t_err_pct_mean" not in synthetic
    assert synthetic["synthetic.pairs"] == 2


def test_dis_flow_recovers_a_whole_pixel_shift(tmp_path):
    """A smooth texture moved 3 px right and 2 px up: DIS finds (3, -2) away from the border."""
    rng = np.random.default_rng(0)
    texture = cv2.GaussianBlur(rng.integers(0, 256, (140, 220, 3)).astype(np.uint8), (0, 0), 2.0)
    texture = cv2.normalize(texture, None, 0, 255, cv2.NORM_MINMAX)
    first, second = texture[10:130, 10:210], texture[12:132, 7:207]
    for name, image in (("a.png", first), ("b.png", second)):
        cv2.imwrite(str(tmp_path / name), image)
    flow = dis_flow(tmp_path / "a.png", tmp_path / "b.png")
    assert flow.shape == (120, 200, 2) and flow.dtype == np.float32
    inner = flow[20:-20, 20:-20].reshape(-1, 2)
    np.testing.assert_allclose(np.median(inner, axis=0), [3.0, -2.0], atol=0.05)


def test_dis_flow_refuses_frames_of_different_sizes(tmp_path):
    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((8, 8, 3), np.uint8))
    cv2.imwrite(str(tmp_path / "b.png"), np.zeros((8, 16, 3), np.uint8))
    with pytest.raises(EmrError, match="frames of different sizes"):
        dis_flow(tmp_path / "a.png", tmp_path / "b.png")


def test_real_flow_zero_baseline_is_the_known_value(predictor):
    metrics = evaluate_real_flow(predictor, SAMPLES)
    assert metrics["kitti_000000.zero_flow.Fl-all"] == pytest.approx(96.5025, abs=1e-4)
    assert metrics["kitti_000000.zero_flow.EPE"] == pytest.approx(51.0097, abs=1e-4)
    # DIS medium (OpenCV 5.1.0 here: 54.898 % and 38.488 px; another build may differ a little)
    assert metrics["kitti_000000.dis_flow.Fl-all"] == pytest.approx(54.9, abs=1.0)
    assert metrics["kitti_000000.dis_flow.EPE"] == pytest.approx(38.5, abs=1.0)
    assert 0 <= metrics["kitti_000000.model.Fl-all"] <= 100


@pytest.fixture(scope="module")
def disparity_000046():
    return png.read_disp_png(SAMPLES / "scene_flow_2015" / "training" / "disp_occ_0" / "000046_10.png")


def test_real_disparity_by_hand(predictor, disparity_000046):
    disp, valid = disparity_000046
    depth = float(np.median(FX_1242 * B / disp[valid]))
    metrics = evaluate_real_disparity(predictor, SAMPLES)
    assert metrics["kitti_000046.constant_depth.D1-all"] == pytest.approx(_d1(disp, valid, FX_1242 * B / depth),
                                                                          abs=1e-6)
    assert metrics["kitti_000046.model.D1-all"] == pytest.approx(
        _d1(disp, valid, FX_1242 / DEPTH_PER_BASELINE), abs=1e-3)


def test_real_disparity_at_the_rig_height(fixture_model, disparity_000046):
    from emr_infer.geometry.road import road_height
    from emr_infer.kitti.calib import raw_calib_for_width
    from emr_infer.runtime.predictor import Predictor

    disp, valid = disparity_000046
    rig = Predictor(fixture_model, threads=1, camera_height=1.65)
    # the fixture's constant depth 20 B, rescaled so that the road lies 1.65 m below the camera
    camera = raw_calib_for_width(disp.shape[1]).intrinsics(2)
    scale = 1.65 / road_height(np.full(disp.shape, DEPTH_PER_BASELINE * B), camera)
    assert 0.2 < scale < 0.9
    metrics = evaluate_real_disparity(rig, SAMPLES)
    assert metrics["kitti_000046.model.D1-all"] == pytest.approx(
        _d1(disp, valid, FX_1242 / (DEPTH_PER_BASELINE * scale)), abs=1e-3)


@pytest.fixture(scope="module")
def odometry(predictor):
    return evaluate_real_odometry(predictor, SAMPLES)


@pytest.mark.parametrize("pair", [0, 1, 2])
def test_real_odometry_per_pair(odometry, pair):
    poses = read_poses(SAMPLES / "odometry" / "poses" / "00.txt")
    T_gt = np.linalg.inv(poses[pair + 1]) @ poses[pair]  # camera-k -> camera-(k+1) coordinates
    assert odometry[f"kitti_odom00.model.t_err_pct_{pair}"] == pytest.approx(_translation_error(TRANSLATION, T_gt),
                                                                             rel=1e-4)
    assert odometry[f"kitti_odom00.zero_flow.t_err_pct_{pair}"] == pytest.approx(100.0, rel=1e-5)
    assert odometry[f"kitti_odom00.zero_flow.r_err_deg_{pair}"] == pytest.approx(_angle(T_gt[:3, :3]), abs=1e-3)


def _line(steps) -> np.ndarray:
    """Poses at x = steps[k] metres along the x axis, no rotation: (len(steps), 4, 4)."""
    poses = np.repeat(np.eye(4)[None], len(steps), axis=0)
    poses[:, 0, 3] = steps
    return poses


@pytest.mark.parametrize("pred_x, expected", [
    ((0, 1, 2, 3), {"drift_m": 0.0, "drift_pct": 0.0, "drift_scaled_m": 0.0, "scale": 1.0}),
    ((0, 2, 4, 6), {"drift_m": 3.0, "drift_pct": 100.0, "drift_scaled_m": 0.0, "scale": 0.5}),
    ((0, -1, -2, -3), {"drift_m": 6.0, "drift_pct": 200.0, "drift_scaled_m": 0.0, "scale": -1.0}),
    ((0, 1, 1, 1), {"drift_m": 2.0, "drift_pct": 200 / 3, "scale": 2.0, "drift_scaled_m": 1.0}),
    ((0, 0, 0, 0), {"drift_m": 3.0, "drift_pct": 100.0, "drift_r_deg": 0.0}),
])
def test_trajectory_drift_golden(pred_x, expected):
    drift = trajectory_drift("s.p", _line((0, 1, 2, 3)), _line(pred_x))
    assert {k: drift[f"s.p.{k}"] for k in expected} == pytest.approx(expected, abs=1e-9)


def test_trajectory_drift_has_no_scale_for_a_trajectory_at_the_origin():
    assert "s.p.scale" not in trajectory_drift("s.p", _line((0, 1, 2, 3)), _line((0, 0, 0, 0)))


def test_trajectory_drift_rotation_and_relative_to_first():
    gt, pred = _line((5, 6, 7)), _line((0, 1, 2))  # the same path from different starts
    pred[-1] = pred[-1] @ _rz(30)  # the last pose turned 30 degrees about its own centre
    drift = trajectory_drift("s.p", gt, pred)
    assert (drift["s.p.drift_r_deg"], drift["s.p.drift_m"]) == pytest.approx((30.0, 0.0), abs=1e-9)


def test_trajectory_drift_refuses_a_still_gt():
    with pytest.raises(EmrError, match="does not move"):
        trajectory_drift("s.p", _line((0, 0, 0)), _line((0, 1, 2)))


#: Frames of sequence 01 in the fast drift tests (the full 51 run is marked slow).
DRIFT_FRAMES_FAST = 4


def _seq01(frames: int) -> tuple[np.ndarray, float]:
    """GT poses of frames 0..frames-1 relative to the first, and the GT path length, metres."""
    poses = read_poses(SAMPLES / "odometry" / "poses" / "01.txt")[:frames]
    poses = np.linalg.inv(poses[0]) @ poses
    return poses, float(np.sum(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)))


def _expected_drift(frames: int) -> dict[str, float]:
    """By hand: zero flow stays at the origin; the fixture's camera steps by -TRANSLATION a pair."""
    gt, length = _seq01(frames)
    t_gt = [np.linalg.inv(gt[k + 1]) @ gt[k] for k in range(frames - 1)]
    end = gt[-1, :3, 3]
    pred = -np.arange(frames)[:, None] * np.asarray(TRANSLATION)
    scale = np.sum(pred * gt[:, :3, 3]) / np.sum(pred**2)
    angle = _angle(gt[-1, :3, :3])
    return {"pairs": frames - 1, "path_length_m": length,
            "zero_flow.t_err_pct_mean": 100.0, "zero_flow.drift_m": np.linalg.norm(end),
            "zero_flow.drift_pct": 100 * np.linalg.norm(end) / length, "zero_flow.drift_r_deg": angle,
            "zero_flow.r_err_deg_mean": np.mean([_angle(T[:3, :3]) for T in t_gt]),
            "model.t_err_pct_mean": np.mean([_translation_error(TRANSLATION, T) for T in t_gt]),
            "model.drift_m": np.linalg.norm(pred[-1] - end), "model.drift_r_deg": angle, "model.scale": scale,
            "model.drift_scaled_m": np.linalg.norm(scale * pred[-1] - end),
            "model.drift_scaled_pct": 100 * np.linalg.norm(scale * pred[-1] - end) / length}


@pytest.fixture(scope="module")
def drift_fast(predictor):
    return evaluate_real_drift(predictor, SAMPLES, frames=DRIFT_FRAMES_FAST)


@pytest.mark.parametrize("key", list(_expected_drift(DRIFT_FRAMES_FAST)))
def test_real_drift_by_hand(drift_fast, key):
    assert drift_fast[f"kitti_odom01.{key}"] == pytest.approx(_expected_drift(DRIFT_FRAMES_FAST)[key], rel=1e-4,
                                                             abs=1e-4)


def test_real_drift_zero_flow_has_no_scale(drift_fast):
    assert not {"kitti_odom01.zero_flow.scale", "kitti_odom01.zero_flow.drift_scaled_m"} & drift_fast.keys()


@pytest.mark.slow
def test_real_drift_over_all_50_pairs(predictor):
    drift = evaluate_real_drift(predictor, SAMPLES)
    expected = _expected_drift(51)
    assert {k: drift[f"kitti_odom01.{k}"] for k in expected} == pytest.approx(expected, rel=1e-4, abs=1e-4)
    assert drift["kitti_odom01.zero_flow.drift_m"] == pytest.approx(44.7209, abs=1e-4)  # |t_gt(50)|, poses/01.txt


@pytest.mark.parametrize("frames", [1, 52])
def test_real_drift_refuses_frames_out_of_range(predictor, frames):
    with pytest.raises(EmrError, match="cannot score"):
        evaluate_real_drift(predictor, SAMPLES, frames=frames)


def test_markdown_has_a_row_per_metric():
    metrics = {"synthetic.pairs": 2.0, "synthetic.constant_depth_m": 12.5, "synthetic.model.D1-all": 12.345,
               "synthetic.constant_depth.D1-all": 60.0, "kitti_000000.zero_flow.Fl-all": 96.5025}
    text = to_markdown(CardResult("m.onnx", "ab" * 32, metrics, ("a caveat",)))
    assert "| metric | model | model, road at 1.65 m | zero flow | constant depth | DIS flow |" in text
    assert "| D1-all % | 12.35 | - | - | 60.00 | - |" in text
    assert "| Fl-all % | - | - | 96.50 | - | - |" in text
    assert "- a caveat" in text and "2 held-out pairs" in text and "D2-all" not in text


def test_markdown_odometry_01_rows():
    metrics = {"kitti_odom01.pairs": 50.0, "kitti_odom01.path_length_m": 51.759, "kitti_odom01.model.drift_m": 7.5,
               "kitti_odom01.zero_flow.drift_m": 44.7209, "kitti_odom01.model.scale": 0.9}
    text = to_markdown(CardResult("m.onnx", "ab" * 32, metrics))
    assert "### KITTI odometry 01" in text and "50 consecutive pairs" in text and "51.76 m" in text
    assert "| end drift m (no alignment) | 7.50 | - | 44.72 | - | - |" in text
    assert "| least-squares scale | 0.90 | - | - | - | - |" in text


def _card(*args):
    return CliRunner().invoke(main, ["card", *map(str, args)])


def test_cli_json_keys_and_table(tmp_path, fixture_model, tree):
    out = tmp_path / "card.json"
    result = _card("--model", fixture_model, "--synthetic-tree", tree, "--real-samples", SAMPLES, "--threads", 1,
                   "--odometry-frames", 3, "--json", out, "--markdown", tmp_path / "card.md")
    assert result.exit_code == 0, result.output
    data = json.loads(out.read_text())
    assert {"model", "model_sha256", "notes", "synthetic.model.SF-all", "kitti_000000.model.EPE",
            "kitti_000046.constant_depth.D1-all", "kitti_odom00.model.t_err_pct_mean", "kitti_odom01.model.drift_m",
            "kitti_odom01.model.drift_scaled_pct", "kitti_odom01.zero_flow.drift_pct"} <= data.keys()
    assert data["kitti_odom01.pairs"] == 2
    rig = {k for k in data if ".model_rig." in k}
    assert {"kitti_000046.model_rig.D1-all", "kitti_odom00.model_rig.t_err_pct_mean",
            "kitti_odom01.model_rig.drift_m"} <= rig and all(k.split(".")[0] != "synthetic" for k in rig)
    assert all(k.split(".")[1] in PREDICTORS for k in data if k.count(".") == 2)
    assert "unknown" in " ".join(data["notes"]) and "Fl-all" in result.stdout
    assert "### KITTI odometry 00" in (tmp_path / "card.md").read_text()
    assert "end drift % of path (scale aligned)" in (tmp_path / "card.md").read_text()


def test_cli_renders_a_tree_when_none_is_given(tmp_path, fixture_model):
    out = tmp_path / "card.json"
    result = _card("--model", fixture_model, "--count", 1, "--size", "320x96", "--real-samples", SAMPLES,
                   "--threads", 1, "--odometry-frames", 2, "--json", out)
    assert result.exit_code == 0, result.output
    assert json.loads(out.read_text())["synthetic.pairs"] == 1


@pytest.mark.parametrize("args, match", [
    (lambda t, m: ["--model", t / "missing.onnx"], "model not found"),
    (lambda t, m: ["--model", "emr_no_such_model"], "nor a bundled model: emr_compact_n12"),
    (lambda t, m: ["--model", m, "--real-samples", t / "nowhere"], "real samples folder"),
    (lambda t, m: ["--model", m, "--synthetic-tree", t / "nowhere"], "synthetic tree not found"),
    (lambda t, m: ["--model", m, "--size", "big"], "--size"),
    (lambda t, m: ["--model", m, "--odometry-frames", 1], "--odometry-frames"),
])
def test_cli_errors_are_one_line(tmp_path, fixture_model, args, match):
    result = _card(*args(tmp_path, fixture_model))
    assert result.exit_code == 2
    assert result.stderr.count("\n") == 1 and match in result.stderr and result.stderr.startswith("emr: error:")


def test_build_card_refuses_missing_samples_before_running(tmp_path, fixture_model):
    with pytest.raises(EmrError, match="real samples"):
        build_card(fixture_model, synthetic_tree=tmp_path, real_samples=tmp_path / "none")
