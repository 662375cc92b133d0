"""The model card's data sets, each scored for the model and the baselines beside it
(:mod:`emr_infer.report.model_card` names the predictors and assembles the card).

Sets (the ``<set>`` part of the keys):

- ``synthetic``: a KITTI Scene Flow 2015 tree (``emr synth`` layout; by default rendered into a
  temporary folder from the held-out seed :data:`SYNTH_SEED`). D1/D2/Fl/SF percentages
  through :func:`emr_infer.report.evaluate_model.evaluate_sceneflow_model` (occ GT), and the
  ego-motion against the exact ``training/emr_exact/XXXXXX.npz`` ``T_ego`` (when every pair has one).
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
  ``calib.txt``, run by :func:`emr_infer.report.evaluate_model.sequence_trajectory` (T_ego
  chained by :func:`~emr_infer.geometry.se3.chain_trajectory` from the identity), scored against
  ``poses/01.txt`` rows 0-50: the per-pair errors, and the drift at the last frame, with both
  trajectories relative to their first frame: the position error ``|p_pred - p_gt|`` in metres
  and in percent of the GT path length over the frames (:func:`trajectory_distances`), and the
  rotation angle of ``R_gt^T R_pred`` in degrees; once without alignment and once after one
  least-squares scale of the estimated positions (:mod:`emr_infer.metrics.alignment`
  ``scale`` mode; undefined, so absent, for a trajectory that never leaves the origin, such as
  the zero-flow one, whose drift is the GT end position).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from emr_infer.conventions import KITTI_BASELINE
from emr_infer.errors import EmrError
from emr_infer.geometry.camera import Intrinsics
from emr_infer.geometry.se3 import chain_trajectory, relative_motions
from emr_infer.kitti import png
from emr_infer.kitti.calib import raw_calib_for_width
from emr_infer.kitti.datasets import KittiOdometry, SceneFlow2015
from emr_infer.kitti.poses import read_poses
from emr_infer.metrics.odometry import trajectory_distances
from emr_infer.metrics.sceneflow import METRICS, REGIONS, SceneFlowAccumulator, SceneFlowGT
from emr_infer.report.card_scores import (RecordingPredictor, dis_flow, ego_errors, ego_summary,
                                          median_gt_depth, prefixed, trajectory_drift)
from emr_infer.report.evaluate_model import evaluate_sceneflow_model, odometry_pairs, sequence_trajectory
from emr_infer.runtime.predictor import Predictor
from emr_infer.synth.exact import read_exact

#: Held-out synthetic tree: seed (disjoint from training seeds), pairs, size (W, H).
SYNTH_SEED = 900000
SYNTH_COUNT = 50
SYNTH_SIZE = (1242, 375)
SCENE_FLOW_KEYS = tuple(f"{m}-{r}" for m in METRICS for r in REGIONS) + ("EPE",)
#: Odometry sample frames scored (sequence 00, frames 0..3).
ODOMETRY_FRAMES = 4
#: Odometry drift sample: sequence, grey camera and frames scored (frames 0..50).
DRIFT_SEQUENCE = "01"
DRIFT_CAMERA = 0
DRIFT_FRAMES = 51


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
    out = prefixed("synthetic.zero_flow", zero.result(), flow_keys)
    out.update(prefixed("synthetic.dis_flow", dis.result(), flow_keys))
    out.update(prefixed("synthetic.constant_depth", constant.result(), tuple(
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
    recorder = RecordingPredictor(predictor)
    evaluation = evaluate_sceneflow_model(recorder, root, baseline=baseline)
    out = {"synthetic.pairs": float(len(evaluation.ids))}
    out.update(prefixed("synthetic.model", evaluation.metrics, SCENE_FLOW_KEYS))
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
        out.update(prefixed(f"kitti_000000.{name}", accumulator.result(), ("Fl-all", "EPE")))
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
        out.update(prefixed(f"kitti_000046.{name}", accumulator.result(), ("D1-all",)))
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


def _odometry_summary(prefix: str, gt_poses: np.ndarray, pred: np.ndarray) -> dict[str, float]:
    """Per-pair error means and the drift of T_ego (N-1, 4, 4) chained from the identity."""
    t_pct, r_deg = ego_errors(pred, relative_motions(gt_poses))
    out = {f"{prefix}.t_err_pct_mean": float(t_pct.mean()), f"{prefix}.r_err_deg_mean": float(r_deg.mean())}
    out.update(trajectory_drift(prefix, gt_poses, chain_trajectory(pred)))
    return out


def evaluate_real_drift(predictor: Predictor, samples: Path, frames: int = DRIFT_FRAMES) -> dict[str, float]:
    """Ego-motion and drift on sequence 01 frames ``0..frames-1``, grey camera 0
    (``kitti_odom01.*``).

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
    recorder = RecordingPredictor(predictor)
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
