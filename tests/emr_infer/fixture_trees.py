"""Fake KITTI trees at the TEST FIXTURE model's size, and what the fixture predicts on them.

The fixture (see ``conftest.py``) sees constant depth ``20 B`` and one translation, so its
disparities, flow and ego-motion are known in closed form; :func:`expected_motion` gets them
from the numpy geometry (:func:`motion_from_se3_field`), independently of the graph.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from emr_infer.geometry.camera import Intrinsics
from emr_infer.geometry.motion import MotionFields, motion_from_se3_field
from emr_infer.kitti.calib import OdometryCalib, write_calib_cam_to_cam, write_odometry_calib
from emr_infer.kitti.poses import write_poses

from tests.emr_infer.conftest import DEPTH_PER_BASELINE, FIXTURE_WH, fixture_transform

K_FIXTURE = Intrinsics(300.0, 300.0, 159.5, 47.5)
BASELINE = 0.54
RAW_DATE = "2011_09_26"
RAW_DRIVE = "2011_09_26_drive_0001_sync"


def expected_motion(K: Intrinsics = K_FIXTURE, baseline: float = BASELINE,
                    size_wh: tuple[int, int] = FIXTURE_WH) -> MotionFields:
    """The fixture's disparities and flow for frames of ``size_wh`` (the model's size)."""
    depth = np.full(size_wh[::-1], DEPTH_PER_BASELINE * baseline)
    return motion_from_se3_field(depth, fixture_transform(), K, baseline)


def projections(K: Intrinsics = K_FIXTURE, baseline: float = BASELINE) -> tuple[np.ndarray, np.ndarray]:
    """(3, 4) rectified projections of a left camera and its right partner ``baseline`` away."""
    left = np.hstack([K.matrix, np.zeros((3, 1))])
    right = left.copy()
    right[0, 3] = -K.fx * baseline
    return left, right


def write_frame(path: Path, seed: int, size_wh: tuple[int, int] = FIXTURE_WH, grey: bool = False) -> Path:
    """A random texture frame (colour, or one grey channel) as PNG."""
    shape = size_wh[::-1] if grey else (*size_wh[::-1], 3)
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), np.random.default_rng(seed).integers(0, 256, shape, dtype=np.uint8))
    return path


def write_sceneflow_frames(root: Path, ids: tuple[int, ...], size_wh: tuple[int, int] = FIXTURE_WH) -> None:
    """Frames ``image_2/XXXXXX_1{0,1}.png`` and per-image ``calib_cam_to_cam/XXXXXX.txt`` (K_FIXTURE,
    for frames of ``size_wh``)."""
    split = root / "training"
    left, right = projections(K_FIXTURE.resize(FIXTURE_WH, size_wh))
    for idx in ids:
        for frame in (10, 11):
            write_frame(split / "image_2" / f"{idx:06d}_{frame}.png", 10 * idx + frame, size_wh)
        write_calib_cam_to_cam(split / "calib_cam_to_cam" / f"{idx:06d}.txt", left, right, size_wh)


def write_raw_drive(root: Path, frames: dict[int, tuple[int, ...]], size_wh: tuple[int, int] = FIXTURE_WH) -> Path:
    """A KITTI raw tree of one drive: ``frames`` maps camera (2, 3) -> frame numbers."""
    date_dir = root / RAW_DATE
    write_calib_cam_to_cam(date_dir / "calib_cam_to_cam.txt", *projections(), size_wh)
    for camera, numbers in frames.items():
        for n in numbers:
            write_frame(date_dir / RAW_DRIVE / f"image_0{camera}" / "data" / f"{n:010d}.png", 100 * camera + n, size_wh)
    return root


def write_odometry_sequence(root: Path, name: str, count: int, *, camera: int = 2,
                            gt_step: np.ndarray | None = None, size_wh: tuple[int, int] = FIXTURE_WH) -> Path:
    """``sequences/<name>/image_<camera>/`` with ``count`` frames, ``calib.txt`` (K_FIXTURE, scaled
    to ``size_wh``, for every camera, baseline 0.54) and, when ``gt_step`` (4, 4) is given, ``poses/<name>.txt``
    chaining that camera motion from the identity."""
    from emr_infer.geometry.se3 import chain_trajectory

    folder = root / "sequences" / name
    for k in range(count):
        write_frame(folder / f"image_{camera}" / f"{k:06d}.png", k, size_wh, grey=camera == 0)
    left, right = projections(K_FIXTURE.resize(FIXTURE_WH, size_wh))
    write_odometry_calib(folder / "calib.txt", OdometryCalib(P=(left, right, left, right)))
    if gt_step is not None:
        write_poses(root / "poses" / f"{name}.txt", chain_trajectory(np.repeat(gt_step[None], count - 1, axis=0)))
    return folder
