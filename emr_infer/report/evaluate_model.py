"""Run an emr model over KITTI and score it (the library side of ``emr eval kitti --model``).

The metrics are the prediction-file ones of :mod:`emr_infer.kitti.evaluate`; here the model
supplies the predictions:

- Scene Flow 2015 ``training``: frames ``image_2/XXXXXX_10.png`` and ``_11.png``, the camera of
  :meth:`SceneFlow2015.intrinsics`, baseline 0.54 m by default. ``disparity1``, ``disparity2``
  (registered to frame 1, KITTI's ``disp_1``) and ``flow`` at the GT resolution go into one
  :class:`SceneFlowAccumulator` per GT type (occ, and noc where it exists; keys as
  :func:`~emr_infer.kitti.evaluate.noc_key`). A disparity counts as estimated where it is
  finite and > 0, which is what its submission PNG (optionally written) says too, so scoring
  the written folder with ``--pred`` gives the same numbers up to the PNG quantisation.
- Eigen: ``depth1`` of every split-list frame (camera 2, or 3 for an ``r`` line) paired with
  the next frame of its drive (the previous one at a drive's end), scored against a
  ``gt_depths.npz`` by :func:`eigen_depth_metrics` in metres (no median scaling unless asked:
  a stereo-trained model is metric).
- Odometry: consecutive frames ``t, t+1`` of a sequence (colour ``image_2`` or grey ``image_0``,
  converted to RGB without a warning), ``ego_motion`` chained by :func:`chain_trajectory` into
  camera-to-world poses from the identity, scored by :func:`evaluate_odometry` against
  ``poses/XX.txt`` rows of the same frames (those are camera-0 poses; as in the published
  protocols the colour camera's trajectory is scored against them unchanged).

Progress: each runner takes ``progress(done, total)``, called once before the first pair and
after every pair.
"""

from __future__ import annotations

import functools
import os
import shutil
import warnings
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np

from emr_infer.atomic import partial_folder, publish_tree, remove_dead_partials
from emr_infer.conventions import KITTI_BASELINE
from emr_infer.errors import EmrError
from emr_infer.geometry.camera import Intrinsics
from emr_infer.geometry.se3 import chain_trajectory
from emr_infer.runtime.images import FramePair, ImageConversionWarning, PairSpec, load_image
from emr_infer.kitti import png
from emr_infer.kitti.datasets import KittiOdometry, KittiRaw, RawFrame, SceneFlow2015
from emr_infer.kitti.evaluate import OdometryEvaluation, SceneFlowEvaluation, gt_shape, select_ids, noc_key
from emr_infer.kitti.npz import load_depth_npz, save_depth_npz
from emr_infer.kitti.poses import write_poses
from emr_infer.kitti.splits import read_split_list
from emr_infer.metrics.depth import eigen_depth_metrics
from emr_infer.metrics.odometry import evaluate_odometry, pool_odometry
from emr_infer.metrics.sceneflow import SceneFlowAccumulator
from emr_infer.runtime.predictor import Prediction, Predictor

Progress = Callable[[int, int], None]


def _no_progress(done: int, total: int) -> None:
    """The default progress callback: nothing."""


def valid_disparity(disparity: np.ndarray) -> np.ndarray:
    """(H, W) bool: where a predicted disparity is an estimate (finite and > 0)."""
    return np.isfinite(disparity) & (disparity > 0)


def write_submission(folder: str | os.PathLike, idx: int, prediction: Prediction) -> None:
    """Write one image's prediction in the KITTI 2015 submission format.

    Files: ``disp_0/XXXXXX_10.png`` (disparity1), ``disp_1/XXXXXX_10.png`` (disparity2,
    registered to frame 1) and ``flow/XXXXXX_10.png``, each written atomically; a disparity
    that is not finite and > 0 is stored invalid.
    """
    root, name = Path(folder), f"{idx:06d}_10.png"
    png.write_disp_png(root / "disp_0" / name, prediction.disparity1, valid_disparity(prediction.disparity1))
    png.write_disp_png(root / "disp_1" / name, prediction.disparity2, valid_disparity(prediction.disparity2))
    png.write_flow_png(root / "flow" / name, prediction.flow)


def _staging(target: str | os.PathLike) -> Path:
    """A fresh hidden folder beside ``target`` that the predictions are written into first."""
    target = Path(target)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        remove_dead_partials(target.parent, f".{target.name}")
        staging = partial_folder(target.parent, f".{target.name}")
    except OSError as err:
        raise EmrError(f"cannot write predictions next to {target}: {err.strerror or err}") from err
    return staging


def _publish(staging: Path, target: str | os.PathLike) -> None:
    """Move every file of ``staging`` to the same place under ``target`` (only after the whole
    run succeeded, so a failure leaves no prediction file behind)."""
    try:
        publish_tree(staging, target)
    except OSError as err:
        raise EmrError(f"cannot write predictions to {target}: {err.strerror or err}") from err


def _accumulator_maps(prediction: Prediction, shape: tuple[int, int], idx: int) -> dict[str, np.ndarray]:
    """The prediction as keyword arguments of :meth:`SceneFlowAccumulator.add`."""
    if prediction.depth1.shape != shape:
        raise EmrError(f"image {idx:06d} is {prediction.image_size[0]}x{prediction.image_size[1]}, "
                       f"its ground truth {shape[1]}x{shape[0]}")
    return {"pred_disp0": prediction.disparity1, "pred_disp0_valid": valid_disparity(prediction.disparity1),
            "pred_disp1": prediction.disparity2, "pred_disp1_valid": valid_disparity(prediction.disparity2),
            "pred_flow": prediction.flow}


def evaluate_sceneflow_model(predictor: Predictor, data_root: str | os.PathLike, ids: Sequence[int] | None = None,
                             baseline: float = KITTI_BASELINE, write_pred: str | os.PathLike | None = None,
                             progress: Progress = _no_progress) -> SceneFlowEvaluation:
    """Run the model over KITTI Scene Flow 2015 ``training`` and score D1/D2/Fl/SF.

    Args:
        predictor: the model.
        data_root: KITTI Scene Flow 2015 root (holds ``training/``), real or synthetic.
        ids: image indices; default: every image with GT.
        baseline: metres, fed to the model with each image's intrinsics.
        write_pred: also write the submission PNGs (:func:`write_submission`) here, once every
            image has been scored (a failure writes none).
        progress: ``progress(done, total)`` over images.

    Returns:
        The metrics keyed as :func:`~emr_infer.kitti.evaluate.evaluate_sceneflow_dir` keys them.

    Raises:
        EmrError: missing folders, frames or GT, or frames of another size than their GT.
    """
    data = SceneFlow2015(data_root, "training")
    chosen, occ_ids, noc_ids = select_ids(data, None if ids is None else list(ids))
    accumulators = {"occ": SceneFlowAccumulator(), "noc": SceneFlowAccumulator()}
    staging = _staging(write_pred) if write_pred is not None else None
    progress(0, len(chosen))
    try:
        for done, idx in enumerate(chosen, start=1):
            gts = {kind: data.gt(idx, kind) for kind, have in (("occ", occ_ids), ("noc", noc_ids)) if idx in have}
            prediction = predictor.predict(data.image_path(idx, 10), data.image_path(idx, 11),
                                           data.intrinsics(idx), baseline)
            maps = _accumulator_maps(prediction, gt_shape(next(iter(gts.values()))), idx)
            for kind, gt in gts.items():
                accumulators[kind].add(gt, **maps)
            if staging is not None:
                write_submission(staging, idx, prediction)
            progress(done, len(chosen))
        if staging is not None:
            _publish(staging, write_pred)
    finally:
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)
    metrics = accumulators["occ"].result() if occ_ids & set(chosen) else {}
    if noc_ids & set(chosen):
        metrics.update({noc_key(k): v for k, v in accumulators["noc"].result().items()})
    return SceneFlowEvaluation(metrics, tuple(chosen), ())


def eigen_pair(raw: KittiRaw, frame: RawFrame, available: Callable[[str, int], set[int]]
               ) -> tuple[Path, Path, Intrinsics]:
    """Frames and intrinsics that give ``frame``'s depth: camera 2 (3 for an ``r`` line), paired
    with the next frame of the drive, else the previous one.

    Args:
        raw: the KITTI raw tree.
        frame: one split-list frame.
        available: ``(drive, camera) -> frame numbers present`` (cached by the caller).
    """
    camera = 3 if frame.side == "r" else 2
    present = available(frame.drive, camera)
    if frame.frame not in present:
        raise EmrError(f"KITTI raw image not found: {frame.drive} frame {frame.frame:010d} (camera {camera})")
    neighbour = frame.frame + 1 if frame.frame + 1 in present else frame.frame - 1
    if neighbour not in present:
        raise EmrError(f"{frame.drive} frame {frame.frame:010d} has no neighbouring frame to pair with")
    second = RawFrame(frame.drive, neighbour, frame.side)
    return raw.image_path(frame, camera), raw.image_path(second, camera), raw.calib(frame.date).intrinsics(camera)


def evaluate_eigen_model(predictor: Predictor, raw_root: str | os.PathLike, split_file: str | os.PathLike,
                         gt_path: str | os.PathLike, *, median_scaling: bool = False, scale: float = 1.0,
                         crop: str | None = "garg", baseline: float = KITTI_BASELINE,
                         write_pred: str | os.PathLike | None = None,
                         progress: Progress = _no_progress) -> dict[str, float]:
    """Run the model's depth over an Eigen-style split list and score it against GT.npz.

    Args:
        predictor: the model.
        raw_root: KITTI raw root (``<date>/<drive>/image_0{2,3}/data``, per-date calibration).
        split_file: frame list (:func:`~emr_infer.kitti.splits.read_split_list`, e.g.
            monodepth2's ``eigen/test_files.txt``: ``<date>/<drive> <frame> <l|r>``).
        gt_path: ``gt_depths.npz`` with one map per listed frame, in order, metres.
        median_scaling, scale, crop: as :func:`eigen_depth_metrics` (metric depth: no scaling).
        baseline: metres, fed to the model.
        write_pred: also write the predicted depths as a ``PRED.npz`` (``--pred`` input).
        progress: ``progress(done, total)`` over frames.

    Returns:
        The metrics of :func:`eigen_depth_metrics`.

    Raises:
        EmrError: an unreadable list or archive, their lengths differing, missing frames.
    """
    frames = read_split_list(split_file)
    gt = load_depth_npz(gt_path)
    if not frames:
        raise EmrError(f"split list {split_file} lists no frames")
    if len(gt) != len(frames):
        raise EmrError(f"{gt_path} has {len(gt)} depth maps but {split_file} lists {len(frames)} frames")
    raw = KittiRaw(raw_root)
    available = functools.lru_cache(maxsize=None)(lambda drive, camera: set(raw.frames(drive, camera)))
    depths = []
    progress(0, len(frames))
    for done, frame in enumerate(frames, start=1):
        first, second, K = eigen_pair(raw, frame, available)
        depths.append(predictor.predict(first, second, K, baseline).depth1)
        progress(done, len(frames))
    if write_pred is not None:
        save_depth_npz(write_pred, depths)
    return eigen_depth_metrics(gt, depths, median_scaling=median_scaling, scale=scale, crop=crop)


def sequence_trajectory(predictor: Predictor, pairs: Iterable[FramePair], intrinsics: Intrinsics | None,
                        baseline: float | None, *, grey: bool = False, total: int | None = None,
                        progress: Progress = _no_progress) -> np.ndarray:
    """Chain the model's ego-motion over consecutive pairs into camera-to-world poses.

    Args:
        predictor: the model.
        pairs: consecutive pairs (frame k, frame k+1), k = 0..N-1, in order.
        intrinsics: of the frames at their resolution (None: the Predictor's default, warned).
        baseline: metres (None: 0.54).
        grey: the frames are a grey camera's (KITTI ``image_0``): convert them without warning.
        total: number of pairs for ``progress`` (0 when unknown).
        progress: ``progress(done, total)`` over pairs.

    Returns:
        (N+1, 4, 4) poses, pose[0] = identity, pose[k+1] = pose[k] @ inv(T_ego(k -> k+1)).

    Raises:
        EmrError: fewer than one pair, or a frame the Predictor refuses.
    """
    motions = []
    progress(0, total or 0)
    for pair in pairs:
        with warnings.catch_warnings():
            if grey:
                warnings.simplefilter("ignore", ImageConversionWarning)
            image1, image2 = pair.load()
        motions.append(predictor.predict(image1, image2, intrinsics, baseline).ego_motion.astype(np.float64))
        progress(len(motions), total or 0)
    if not motions:
        raise EmrError("no frame pairs to chain into a trajectory")
    return chain_trajectory(np.stack(motions))


def odometry_pairs(data: KittiOdometry, sequence: str, camera: int) -> tuple[list[int], list[FramePair]]:
    """Frame numbers of a sequence's camera and their consecutive pairs.

    Raises:
        EmrError: fewer than two frames, or a gap in the frame numbers.
    """
    frames = data.frames(sequence, camera)
    if len(frames) < 2:
        raise EmrError(f"odometry sequence {sequence} has {len(frames)} frame(s) in image_{camera}; need 2")
    gaps = [a for a, b in zip(frames, frames[1:]) if b != a + 1]
    if gaps:
        raise EmrError(f"odometry sequence {sequence}, image_{camera}: frame {gaps[0] + 1:06d} is missing")
    paths = [data.image_path(sequence, f, camera) for f in frames]
    pairs = [FramePair(PairSpec(k, f"{frames[k]:06d}", str(a), str(b)),
                       lambda a=a, b=b: (load_image(a), load_image(b)))
             for k, (a, b) in enumerate(zip(paths, paths[1:]))]
    return frames, pairs


def evaluate_odometry_model(predictor: Predictor, data_root: str | os.PathLike, sequences: Sequence[str], *,
                            camera: int = 2, align: str = "none", baseline: float = KITTI_BASELINE,
                            write_pred: str | os.PathLike | None = None,
                            progress: Progress = _no_progress) -> OdometryEvaluation:
    """Run the model over KITTI odometry sequences and score the chained trajectories.

    Args:
        predictor: the model.
        data_root: KITTI odometry root (``sequences/XX/image_N``, ``calib.txt``, ``poses/XX.txt``).
        sequences: names such as ``"09"``.
        camera: 2 (left colour) or 0 (left grey); its ``calib.txt`` intrinsics are used.
        align: :func:`evaluate_odometry`'s alignment mode.
        baseline: metres, fed to the model.
        write_pred: also write each estimate as ``<write_pred>/XX.txt`` (KITTI pose file), once
            every sequence has been run (a failure writes none).
        progress: ``progress(done, total)`` over the pairs of all sequences.

    Returns:
        Per-sequence results (GT rows of the sequence's frames) and the devkit's pooled result.

    Raises:
        EmrError: a sequence without frames, calibration or ``poses/XX.txt``, a gap in its
            frames, or a pose file shorter than its frames.
    """
    if camera not in (0, 2):
        raise EmrError(f"odometry camera must be 2 (colour) or 0 (grey), got {camera}")
    if not sequences:
        raise EmrError("no odometry sequence given")
    data = KittiOdometry(data_root)
    plans = []
    for sequence in sequences:
        gt = data.poses(sequence)
        frames, pairs = odometry_pairs(data, sequence, camera)
        if len(gt) <= frames[-1]:
            raise EmrError(f"{data.poses_path(sequence)} has {len(gt)} poses; sequence {sequence} "
                           f"has frames up to {frames[-1]:06d}")
        plans.append((data.sequence_dir(sequence).name, gt[frames[0]:frames[-1] + 1], pairs,
                      data.calib(sequence).intrinsics(camera)))
    total = sum(len(pairs) for _, _, pairs, _ in plans)
    results, estimates = [], []
    for name, gt, pairs, K in plans:
        offset = sum(r.n_frames - 1 for r in results)

        def step(done: int, _total: int, offset: int = offset) -> None:
            progress(offset + done, total)

        poses = sequence_trajectory(predictor, pairs, K, baseline, grey=camera == 0, progress=step)
        estimates.append((name, poses))
        results.append(evaluate_odometry(gt, poses, align=align))
    if write_pred is not None:
        for name, poses in estimates:
            write_poses(Path(write_pred) / f"{name}.txt", poses)
    names = tuple(name for name, _, _, _ in plans)
    return OdometryEvaluation(names, tuple(results), pool_odometry(results))
