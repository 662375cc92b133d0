"""The measured accuracy of an exported model, with baselines beside it (MODEL.md's numbers).

Four predictors are scored with the same metric code on the same data:

- ``model``: the ONNX model through :class:`~emr_infer.predictor.Predictor`.
- ``zero_flow``: flow = 0 everywhere and T_ego = identity (nothing moves).
- ``constant_depth``: one depth for every pixel, the median valid GT depth of the set
  (``fx B / disparity`` pooled over the set's ``disp_occ_0`` pixels), i.e. one constant
  disparity ``fx_i B / Z_med`` per image; its t+1 disparity is the same (static scene) and its
  flow zero, which is what its SF counts. It peeks at the GT median, so it is a generous baseline.
- ``dis_flow``: OpenCV's DIS optical flow (``DISOPTICAL_FLOW_PRESET_MEDIUM``) on the grey
  frames at full resolution, the classical method a user would reach for instead (Fl and EPE
  only: it makes no depth or ego-motion).

Sets (the ``<set>`` part of the keys):

- ``synthetic``: a KITTI Scene Flow 2015 tree (``emr synth`` layout; by default rendered into a
  temporary folder from the held-out seed :data:`SYNTH_SEED`). D1/D2/Fl/SF percentages through
  :func:`emr_infer.evaluate_model.evaluate_sceneflow_model` (occ GT), and the ego-motion against
  the exact ``training/emr_exact/XXXXXX.npz`` ``T_ego`` (when every pair has one).
- ``kitti_000000``: Fl-all and EPE of the real pair 000000 against its flow GT, whose type (noc or
  occ) the source does not state.
- ``kitti_000046``: D1-all of the real frame 000046 against ``disp_occ_0``; the samples hold no
  frame 11, so the model sees frame 10 twice (its depth is monocular); camera of the raw
  calibration matched by image width, baseline 0.54 m.
- ``kitti_odom00``: ego-motion of the pairs of sequence 00 frames 0-3 against the relative motions
  of its GT poses (``poses/00.txt`` rows 0-3, camera-to-world; T_ego[k] = inv(pose[k+1]) pose[k]
  maps camera-k to camera-(k+1) coordinates). The GT is camera 0's; camera 2 is scored against it
  unchanged, as the published protocols do.
- ``kitti_odom01``: ego-motion of the 50 consecutive pairs of sequence 01 frames 0-50, left grey
  camera ``image_0`` (converted to RGB), intrinsics and baseline of camera 0 in its
  ``calib.txt``, run by :func:`emr_infer.evaluate_model.sequence_trajectory` (T_ego chained by
  :func:`~emr_infer.geometry.se3.chain_trajectory` from the identity), scored against
  ``poses/01.txt`` rows 0-50: the per-pair errors, and the drift at the last frame, with both
  trajectories relative to their first frame: the position error ``|p_pred - p_gt|`` in metres
  and in percent of the GT path length over the frames (:func:`trajectory_distances`), and the
  rotation angle of ``R_gt^T R_pred`` in degrees; once without alignment and once after one
  least-squares scale of the estimated positions (:mod:`emr_infer.metrics.alignment`
  ``scale`` mode; undefined, so absent, for a trajectory that never leaves the origin, such as
  the zero-flow one, whose drift is the GT end position).

Ego-motion error of a pair: E = inv(T_gt) T_pred; translation error ``100 |t_E| / |t_gt|`` percent
of the true motion (identity scores exactly 100), rotation error the angle of R_E in degrees.

Result keys (:attr:`CardResult.metrics`, flat, ``<set>.<predictor>.<metric>``): for
``synthetic``: ``D1-<r>``, ``D2-<r>``, ``Fl-<r>``, ``SF-<r>`` (r in bg, fg, all; percent), ``EPE``
(px) and ``t_err_pct_mean``, ``t_err_pct_median``, ``r_err_deg_mean``, ``r_err_deg_median``; for
``kitti_000000``: ``Fl-all``, ``EPE``; for ``kitti_000046``: ``D1-all``; for ``kitti_odom00``:
``t_err_pct_<k>``, ``r_err_deg_<k>`` (pair k -> k+1) and their ``_mean``; for ``kitti_odom01``:
``t_err_pct_mean``, ``r_err_deg_mean``, ``drift_m``, ``drift_pct``, ``drift_r_deg`` and, where a
scale is defined, ``drift_scaled_m``, ``drift_scaled_pct``, ``scale``. Only the metrics a
predictor makes are present (zero_flow has no D1, constant_depth no ego-motion, dis_flow
only Fl and EPE). Counts:
``synthetic.pairs``, ``synthetic.constant_depth_m``, ``kitti_000046.constant_depth_m``,
``kitti_odom01.pairs``, ``kitti_odom01.path_length_m``.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from emr_infer.conventions import KITTI_BASELINE
from emr_infer.errors import EmrError
from emr_infer.evaluate_model import evaluate_sceneflow_model, odometry_pairs, sequence_trajectory
from emr_infer.geometry.camera import Intrinsics
from emr_infer.geometry.se3 import chain_trajectory, relative_motions, se3_inverse, so3_log
from emr_infer.images import load_image
from emr_infer.kitti import png
from emr_infer.kitti.calib import raw_calib_for_width
from emr_infer.kitti.datasets import KittiOdometry, SceneFlow2015
from emr_infer.kitti.poses import read_poses
from emr_infer.metrics.alignment import align_trajectories
from emr_infer.metrics.odometry import trajectory_distances
from emr_infer.metrics.sceneflow import METRICS, REGIONS, SceneFlowAccumulator, SceneFlowGT
from emr_infer.predictor import Prediction, Predictor
from emr_infer.synth.exact import read_exact
from emr_infer.synth.layouts import write_scene_flow_tree

#: Held-out synthetic tree: seed (disjoint from training seeds), pairs, size (W, H).
SYNTH_SEED = 900000
SYNTH_COUNT = 50
SYNTH_SIZE = (1242, 375)
PREDICTORS = ("model", "zero_flow", "constant_depth", "dis_flow")
#: Column titles of the predictors in the card's tables.
PREDICTOR_TITLES = ("model", "zero flow", "constant depth", "DIS flow")
SCENE_FLOW_KEYS = tuple(f"{m}-{r}" for m in METRICS for r in REGIONS) + ("EPE",)
EGO_KEYS = ("t_err_pct_mean", "t_err_pct_median", "r_err_deg_mean", "r_err_deg_median")
#: Odometry sample frames scored (sequence 00, frames 0..3).
ODOMETRY_FRAMES = 4
#: Odometry drift sample: sequence, grey camera and frames scored (frames 0..50).
DRIFT_SEQUENCE = "01"
DRIFT_CAMERA = 0
DRIFT_FRAMES = 51
FLOW_GT_NOTE = "000000 flow GT type (noc or occ) is unknown: the source does not say"


@dataclass(frozen=True)
class CardResult:
    """The card's numbers.

    Attributes:
        model: path of the scored ONNX file.
        model_sha256: its SHA-256.
        metrics: flat ``<set>.<predictor>.<metric>`` -> value (see the module docstring).
        notes: caveats to print with the numbers.
    """

    model: str
    model_sha256: str
    metrics: dict[str, float]
    notes: tuple[str, ...] = field(default=())


def ego_errors(pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-pair ego-motion errors.

    Args:
        pred: (N, 4, 4) estimated T_ego (camera-k -> camera-(k+1) coordinates).
        gt: (N, 4, 4) true T_ego.

    Returns:
        (N,) translation error percent of |t_gt| and (N,) rotation error degrees, both of
        E = inv(T_gt) T_pred.
    """
    pred, gt = np.asarray(pred, np.float64), np.asarray(gt, np.float64)
    error = se3_inverse(gt) @ pred
    norm = np.linalg.norm(gt[:, :3, 3], axis=-1)
    if np.any(norm <= 0):
        raise EmrError("a ground-truth ego-motion has no translation; its translation error is undefined")
    t_pct = 100.0 * np.linalg.norm(error[:, :3, 3], axis=-1) / norm
    r_deg = np.degrees(np.linalg.norm(so3_log(error[:, :3, :3]), axis=-1))
    return t_pct, r_deg


def ego_summary(prefix: str, pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """``<prefix>.`` + :data:`EGO_KEYS` (mean and median over pairs)."""
    t_pct, r_deg = ego_errors(pred, gt)
    return {f"{prefix}.t_err_pct_mean": float(t_pct.mean()), f"{prefix}.t_err_pct_median": float(np.median(t_pct)),
            f"{prefix}.r_err_deg_mean": float(r_deg.mean()), f"{prefix}.r_err_deg_median": float(np.median(r_deg))}


def median_gt_depth(disparities: list[tuple[np.ndarray, np.ndarray, float]], baseline: float) -> float:
    """Median GT depth (metres) pooled over images given as (disparity px, valid, fx px)."""
    depths = [fx * baseline / d[v & (d > 0)] for d, v, fx in disparities]
    pooled = np.concatenate(depths) if depths else np.zeros(0)
    if pooled.size == 0:
        raise EmrError("no valid disparity ground truth to take a median depth from")
    return float(np.median(pooled))


def _prefixed(prefix: str, metrics: dict[str, float], keys: tuple[str, ...]) -> dict[str, float]:
    return {f"{prefix}.{k}": float(metrics[k]) for k in keys if k in metrics}


class _RecordingPredictor:
    """Delegates to a Predictor and keeps each prediction's ego-motion, in call order."""

    def __init__(self, predictor: Predictor):
        self.predictor = predictor
        self.ego: list[np.ndarray] = []

    def predict(self, *args, **kwargs) -> Prediction:
        prediction = self.predictor.predict(*args, **kwargs)
        self.ego.append(prediction.ego_motion.astype(np.float64))
        return prediction


def dis_flow(first: str | os.PathLike, second: str | os.PathLike) -> np.ndarray:
    """(H, W, 2) float32 flow of OpenCV's DIS (medium preset) from ``first`` to ``second``,
    computed on their grey images at full resolution."""
    grey = [cv2.cvtColor(load_image(path), cv2.COLOR_RGB2GRAY) for path in (first, second)]
    if grey[0].shape != grey[1].shape:
        raise EmrError(f"frames of different sizes: {first}, {second}")
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    return dis.calc(grey[0], grey[1], None).astype(np.float32)


def _synthetic_baselines(data: SceneFlow2015, ids: tuple[int, ...], baseline: float) -> dict[str, float]:
    """The zero-flow, constant-depth and DIS-flow scores of a tree (occ GT)."""
    gts = {idx: data.gt(idx, "occ") for idx in ids}
    fxs = {idx: data.intrinsics(idx).fx for idx in ids}
    depth = median_gt_depth([(g.disp0, g.disp0_valid, fxs[i]) for i, g in gts.items() if g.disp0 is not None],
                            baseline)
    zero, constant, dis = SceneFlowAccumulator(), SceneFlowAccumulator(), SceneFlowAccumulator()
    for idx, gt in gts.items():
        shape = next(m.shape[:2] for m in (gt.disp0, gt.disp1, gt.flow) if m is not None)
        flow = np.zeros((*shape, 2), np.float32)
        disp = np.full(shape, fxs[idx] * baseline / depth, np.float32)
        zero.add(gt, None, None, flow)
        constant.add(gt, disp, disp, flow)
        if gt.flow is not None:
            dis.add(gt, None, None, dis_flow(data.image_path(idx, 10), data.image_path(idx, 11)))
    flow_keys = ("Fl-bg", "Fl-fg", "Fl-all", "EPE")
    out = _prefixed("synthetic.zero_flow", zero.result(), flow_keys)
    out.update(_prefixed("synthetic.dis_flow", dis.result(), flow_keys))
    out.update(_prefixed("synthetic.constant_depth", constant.result(), tuple(
        f"{m}-{r}" for m in ("D1", "D2", "SF") for r in REGIONS)))
    out["synthetic.constant_depth_m"] = depth
    return out


def _exact_ego(root: Path, ids: tuple[int, ...]) -> np.ndarray | None:
    """(N, 4, 4) exact T_ego of the pairs, or None when a pair has no ``emr_exact`` file."""
    paths = [root / "training" / "emr_exact" / f"{idx:06d}.npz" for idx in ids]
    if not all(p.is_file() for p in paths):
        return None
    return np.stack([read_exact(p)["T_ego"].astype(np.float64) for p in paths])


def evaluate_synthetic(predictor: Predictor, root: str | os.PathLike, baseline: float = KITTI_BASELINE
                       ) -> dict[str, float]:
    """Score the model and the baselines on a Scene Flow tree (``synthetic.*`` keys)."""
    root = Path(root)
    recorder = _RecordingPredictor(predictor)
    evaluation = evaluate_sceneflow_model(recorder, root, baseline=baseline)
    out = {"synthetic.pairs": float(len(evaluation.ids))}
    out.update(_prefixed("synthetic.model", evaluation.metrics, SCENE_FLOW_KEYS))
    out.update(_synthetic_baselines(SceneFlow2015(root), evaluation.ids, baseline))
    gt = _exact_ego(root, evaluation.ids)
    if gt is not None:
        out.update(ego_summary("synthetic.model", np.stack(recorder.ego), gt))
        out.update(ego_summary("synthetic.zero_flow", np.broadcast_to(np.eye(4), gt.shape), gt))
    return out


def _sample_file(path: Path) -> Path:
    if not path.is_file():
        raise EmrError(f"real sample file not found: {path}")
    return path


def _camera(image: Path) -> Intrinsics:
    """Camera 2 of the raw calibration matched to the image width."""
    return raw_calib_for_width(png.png_size(image)[0]).intrinsics(2)


def evaluate_real_flow(predictor: Predictor, samples: Path, baseline: float = KITTI_BASELINE) -> dict[str, float]:
    """Fl-all and EPE on KITTI 2015 000000 against its flow GT (``kitti_000000.*``)."""
    split = samples / "scene_flow_2015" / "training"
    first, second = _sample_file(split / "image_2" / "000000_10.png"), _sample_file(split / "image_2" / "000000_11.png")
    flow, valid = png.read_flow_png(_sample_file(split / "flow_gt_unknown_type" / "000000_10.png"))
    gt = SceneFlowGT(flow=flow, flow_valid=valid)
    prediction = predictor.predict(first, second, _camera(first), baseline)
    out = {}
    for name, pred in (("model", prediction.flow), ("zero_flow", np.zeros_like(flow)),
                       ("dis_flow", dis_flow(first, second))):
        accumulator = SceneFlowAccumulator()
        accumulator.add(gt, None, None, pred)
        out.update(_prefixed(f"kitti_000000.{name}", accumulator.result(), ("Fl-all", "EPE")))
    return out


def evaluate_real_disparity(predictor: Predictor, samples: Path, baseline: float = KITTI_BASELINE
                            ) -> dict[str, float]:
    """D1-all on KITTI 2015 000046 against ``disp_occ_0`` (``kitti_000046.*``); frame 10 twice."""
    split = samples / "scene_flow_2015" / "training"
    image = _sample_file(split / "image_2" / "000046_10.png")
    disp, valid = png.read_disp_png(_sample_file(split / "disp_occ_0" / "000046_10.png"))
    K = _camera(image)
    depth = median_gt_depth([(disp, valid, K.fx)], baseline)
    prediction = predictor.predict(image, image, K, baseline)
    gt = SceneFlowGT(disp0=disp, disp0_valid=valid)
    out = {"kitti_000046.constant_depth_m": depth}
    pred_valid = np.isfinite(prediction.disparity1) & (prediction.disparity1 > 0)
    for name, pred, ok in (("model", prediction.disparity1, pred_valid),
                           ("constant_depth", np.full(disp.shape, K.fx * baseline / depth, np.float32), None)):
        accumulator = SceneFlowAccumulator()
        accumulator.add(gt, pred, None, None, pred_disp0_valid=ok)
        out.update(_prefixed(f"kitti_000046.{name}", accumulator.result(), ("D1-all",)))
    return out


def _pair_errors(prefix: str, pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    t_pct, r_deg = ego_errors(pred, gt)
    out = {f"{prefix}.t_err_pct_{k}": float(v) for k, v in enumerate(t_pct)}
    out.update({f"{prefix}.r_err_deg_{k}": float(v) for k, v in enumerate(r_deg)})
    out.update({f"{prefix}.t_err_pct_mean": float(t_pct.mean()), f"{prefix}.r_err_deg_mean": float(r_deg.mean())})
    return out


def evaluate_real_odometry(predictor: Predictor, samples: Path, baseline: float = KITTI_BASELINE
                           ) -> dict[str, float]:
    """Per-pair ego-motion errors on sequence 00 frames 0-3 (``kitti_odom00.*``)."""
    root = samples / "odometry"
    frames = [_sample_file(root / "sequences" / "00" / "image_2" / f"{k:06d}.png") for k in range(ODOMETRY_FRAMES)]
    poses = read_poses(_sample_file(root / "poses" / "00.txt"))
    if len(poses) < ODOMETRY_FRAMES:
        raise EmrError(f"{root / 'poses' / '00.txt'} has {len(poses)} poses; need {ODOMETRY_FRAMES}")
    gt = relative_motions(poses[:ODOMETRY_FRAMES])
    K = _camera(frames[0])
    pred = np.stack([predictor.predict(a, b, K, baseline).ego_motion.astype(np.float64)
                     for a, b in zip(frames, frames[1:])])
    out = _pair_errors("kitti_odom00.model", pred, gt)
    out.update(_pair_errors("kitti_odom00.zero_flow", np.broadcast_to(np.eye(4), gt.shape), gt))
    return out


def trajectory_drift(prefix: str, gt_poses: np.ndarray, pred_poses: np.ndarray) -> dict[str, float]:
    """Drift at the last frame of a chained trajectory (``<prefix>.drift_*`` keys).

    Args:
        prefix: ``<set>.<predictor>``.
        gt_poses: (N, 4, 4) GT camera-to-world poses of the frames.
        pred_poses: (N, 4, 4) estimated poses of the same frames.

    Returns:
        ``drift_m`` (metres) and ``drift_pct`` (percent of the GT path length) of the last
        position, ``drift_r_deg`` (angle of ``R_gt^T R_pred`` at the last frame), all with both
        trajectories relative to their first frame and no alignment; and, unless the estimate
        never leaves its start, ``drift_scaled_m``, ``drift_scaled_pct`` and ``scale`` after one
        least-squares scale of the estimated positions.
    """
    plain = align_trajectories(gt_poses, pred_poses, "none")
    length = float(trajectory_distances(plain.gt)[-1])
    if length <= 0:
        raise EmrError("the ground-truth trajectory does not move; its drift percentage is undefined")
    rotation = plain.gt[-1, :3, :3].T @ plain.pred[-1, :3, :3]
    out = {f"{prefix}.drift_r_deg": float(np.degrees(np.linalg.norm(so3_log(rotation))))}
    fits = [("", plain)]
    if np.any(plain.pred[:, :3, 3] != 0):
        fits.append(("_scaled", align_trajectories(gt_poses, pred_poses, "scale")))
        out[f"{prefix}.scale"] = fits[-1][1].scale
    for suffix, fit in fits:
        error = float(np.linalg.norm(fit.pred[-1, :3, 3] - fit.gt[-1, :3, 3]))
        out.update({f"{prefix}.drift{suffix}_m": error, f"{prefix}.drift{suffix}_pct": 100.0 * error / length})
    return out


def _odometry_summary(prefix: str, gt_poses: np.ndarray, pred: np.ndarray) -> dict[str, float]:
    """Per-pair error means and the drift of T_ego (N-1, 4, 4) chained from the identity."""
    t_pct, r_deg = ego_errors(pred, relative_motions(gt_poses))
    out = {f"{prefix}.t_err_pct_mean": float(t_pct.mean()), f"{prefix}.r_err_deg_mean": float(r_deg.mean())}
    out.update(trajectory_drift(prefix, gt_poses, chain_trajectory(pred)))
    return out


def evaluate_real_drift(predictor: Predictor, samples: Path, frames: int = DRIFT_FRAMES) -> dict[str, float]:
    """Ego-motion and drift on sequence 01 frames ``0..frames-1``, grey camera 0 (``kitti_odom01.*``).

    Args:
        predictor: the model.
        samples: the KITTI samples folder (:func:`resolve_samples`).
        frames: how many consecutive frames, from the first, to score (at least 2).

    Raises:
        EmrError: a missing image, calibration or pose file, a gap in the frames, fewer frames
            or poses than asked for.
    """
    data = KittiOdometry(samples / "odometry")
    available, pairs = odometry_pairs(data, DRIFT_SEQUENCE, DRIFT_CAMERA)
    if not 2 <= frames <= len(available):
        raise EmrError(f"odometry sequence {DRIFT_SEQUENCE} has {len(available)} frames in image_{DRIFT_CAMERA}; "
                       f"cannot score {frames}")
    gt = data.poses(DRIFT_SEQUENCE)
    if len(gt) < available[0] + frames:
        raise EmrError(f"{data.poses_path(DRIFT_SEQUENCE)} has {len(gt)} poses; need {available[0] + frames}")
    gt = gt[available[0]:available[0] + frames]
    calib = data.calib(DRIFT_SEQUENCE)
    recorder = _RecordingPredictor(predictor)
    sequence_trajectory(recorder, pairs[:frames - 1], calib.intrinsics(DRIFT_CAMERA), calib.baseline(DRIFT_CAMERA),
                        grey=True)
    out = {"kitti_odom01.pairs": float(frames - 1),
           "kitti_odom01.path_length_m": float(trajectory_distances(gt)[-1])}
    out.update(_odometry_summary("kitti_odom01.model", gt, np.stack(recorder.ego)))
    out.update(_odometry_summary("kitti_odom01.zero_flow", gt, np.broadcast_to(np.eye(4), (frames - 1, 4, 4))))
    return out


def resolve_samples(folder: str | os.PathLike) -> Path:
    """The KITTI samples folder (holding ``scene_flow_2015/`` and ``odometry/``); ``samples/``
    itself is accepted too."""
    path = Path(folder)
    if (path / "kitti" / "scene_flow_2015").is_dir():
        path = path / "kitti"
    if not (path / "scene_flow_2015").is_dir() or not (path / "odometry").is_dir():
        raise EmrError(f"real samples folder not found or incomplete (needs scene_flow_2015/ and odometry/): {path}")
    return path


def build_card(model: str | os.PathLike, *, synthetic_tree: str | os.PathLike | None = None,
               real_samples: str | os.PathLike | None = None, count: int = SYNTH_COUNT, seed: int = SYNTH_SEED,
               size_wh: tuple[int, int] = SYNTH_SIZE, threads: int | None = None, drift_frames: int = DRIFT_FRAMES,
               progress: Callable[[str], None] = lambda stage: None) -> CardResult:
    """Score ``model`` and the baselines on the synthetic tree and (if given) the real samples.

    Args:
        model: an exported ONNX file.
        synthetic_tree: a Scene Flow tree; None renders ``count`` pairs of ``seed`` at ``size_wh``
            into a temporary folder (removed afterwards).
        real_samples: the KITTI samples folder (:func:`resolve_samples`); None skips the real sets.
        threads: onnxruntime threads.
        drift_frames: frames of sequence 01 scored by :func:`evaluate_real_drift` (default all 51).
        progress: called with the name of each stage as it starts.

    Raises:
        EmrError: a missing model, tree or sample file.
    """
    samples = resolve_samples(real_samples) if real_samples is not None else None
    predictor = Predictor(model, threads=threads)
    if synthetic_tree is None:
        with tempfile.TemporaryDirectory(prefix="emr_card_") as folder:
            progress(f"rendering {count} synthetic pairs (seed {seed}, {size_wh[0]}x{size_wh[1]})")
            write_scene_flow_tree(folder, count, seed, size_wh)
            progress("synthetic tree")
            metrics = evaluate_synthetic(predictor, folder)
    else:
        progress("synthetic tree")
        metrics = evaluate_synthetic(predictor, synthetic_tree)
    notes = []
    if samples is not None:
        progress("real KITTI samples")
        for evaluate in (evaluate_real_flow, evaluate_real_disparity, evaluate_real_odometry):
            metrics.update(evaluate(predictor, samples))
        progress(f"KITTI odometry 01, {drift_frames} frames")
        metrics.update(evaluate_real_drift(predictor, samples, drift_frames))
        notes.append(FLOW_GT_NOTE)
        notes.append("000046: the samples hold no frame 11, so the model sees frame 10 twice")
    if "synthetic.model.t_err_pct_mean" not in metrics:
        notes.append("synthetic tree has no emr_exact/ ground truth: no synthetic ego-motion error")
    return CardResult(str(model), predictor.info.sha256, metrics, tuple(notes))


DRIFT_TITLE = "KITTI odometry 01 (grey image_0)"
#: Table rows: (set title, metric label, key suffix). Units: percent unless the label says.
CARD_ROWS: tuple[tuple[str, str, str], ...] = (
    *(("synthetic", f"{m}-{r} %", f"synthetic.{{}}.{m}-{r}") for m in METRICS for r in REGIONS),
    ("synthetic", "EPE px", "synthetic.{}.EPE"),
    ("synthetic", "ego t err % (mean)", "synthetic.{}.t_err_pct_mean"),
    ("synthetic", "ego t err % (median)", "synthetic.{}.t_err_pct_median"),
    ("synthetic", "ego r err deg (mean)", "synthetic.{}.r_err_deg_mean"),
    ("synthetic", "ego r err deg (median)", "synthetic.{}.r_err_deg_median"),
    ("KITTI 2015 000000 (flow GT of unknown type)", "Fl-all %", "kitti_000000.{}.Fl-all"),
    ("KITTI 2015 000000 (flow GT of unknown type)", "EPE px", "kitti_000000.{}.EPE"),
    ("KITTI 2015 000046 (disp_occ_0)", "D1-all %", "kitti_000046.{}.D1-all"),
    *(("KITTI odometry 00, frames 0-3", f"ego t err % ({k}->{k + 1})", f"kitti_odom00.{{}}.t_err_pct_{k}")
      for k in range(ODOMETRY_FRAMES - 1)),
    *(("KITTI odometry 00, frames 0-3", f"ego r err deg ({k}->{k + 1})", f"kitti_odom00.{{}}.r_err_deg_{k}")
      for k in range(ODOMETRY_FRAMES - 1)),
    ("KITTI odometry 00, frames 0-3", "ego t err % (mean)", "kitti_odom00.{}.t_err_pct_mean"),
    ("KITTI odometry 00, frames 0-3", "ego r err deg (mean)", "kitti_odom00.{}.r_err_deg_mean"),
    *((DRIFT_TITLE, label, f"kitti_odom01.{{}}.{key}") for label, key in (
        ("ego t err % (mean)", "t_err_pct_mean"), ("ego r err deg (mean)", "r_err_deg_mean"),
        ("end drift m (no alignment)", "drift_m"), ("end drift % of path (no alignment)", "drift_pct"),
        ("end rotation error deg", "drift_r_deg"), ("least-squares scale", "scale"),
        ("end drift m (scale aligned)", "drift_scaled_m"),
        ("end drift % of path (scale aligned)", "drift_scaled_pct"))),
)


def card_rows(result: CardResult) -> list[tuple[str, str, tuple[str, ...]]]:
    """(set title, metric label, formatted value per :data:`PREDICTORS`, "-" where not made) for
    every row with at least one value."""
    rows = []
    for title, label, pattern in CARD_ROWS:
        values = [result.metrics.get(pattern.format(name)) for name in PREDICTORS]
        if any(v is not None for v in values):
            rows.append((title, label, tuple("-" if v is None else f"{v:.2f}" for v in values)))
    return rows


def to_markdown(result: CardResult) -> str:
    """The accuracy section of MODEL.md: one table per set, model beside the baselines."""
    pairs = result.metrics.get("synthetic.pairs")
    lines = ["## Measured accuracy", "",
             f"Model `{Path(result.model).name}` (sha256 `{result.model_sha256[:16]}...`), scored by `emr card`. "
             "Baselines, same metric code and data: *zero flow* (flow 0, T_ego identity), *constant depth* "
             "(one depth for all pixels: the median GT depth of the set; static, zero flow for D2/SF) and "
             "*DIS flow* (OpenCV's DIS optical flow, medium preset, on the grey frames)."]
    if pairs is not None:
        lines.append(f"Synthetic: {int(pairs)} held-out pairs of a KITTI Scene Flow 2015 tree (occ GT); "
                     f"constant depth {result.metrics['synthetic.constant_depth_m']:.2f} m.")
    odometry = result.metrics.get("kitti_odom01.pairs")
    if odometry is not None:
        lines.append(f"Odometry 01: {int(odometry)} consecutive pairs of the grey camera from frame 0, GT path "
                     f"{result.metrics['kitti_odom01.path_length_m']:.2f} m; drift at the last frame, both "
                     "trajectories from their first pose.")
    lines += [f"- {note}" for note in result.notes]
    current = None
    for title, label, values in card_rows(result):
        if title != current:
            lines += ["", f"### {title}", "", "| metric | " + " | ".join(PREDICTOR_TITLES) + " |",
                      "|---|" + "---:|" * len(PREDICTORS)]
            current = title
        lines.append(f"| {label} | " + " | ".join(values) + " |")
    return "\n".join(lines) + "\n"
