"""How a model does on a grey camera's frames: the colour samples, and the same frames turned grey.

The card's odometry 01 drift is scored on KITTI's grey camera (``image_0``), and the training
frames are colour. This probe runs the colour samples (odometry 00 frames 0-3, camera 2, and
KITTI 2015 000000) once as they are and once through OpenCV's ``COLOR_BGR2GRAY`` (saved as
three equal channels, as the runtime reads a grey frame), and prints the ego-motion error per
pair (odometry 00) and Fl-all / EPE (000000) of both, so that the grey input's share of the
error is measured on the same scenes. Camera and baseline as the card's (camera 2 of the raw
calibration matched to the width, KITTI's baseline), so the colour lines repeat the card's.

Usage: python docs/training/compact_v2/grey_probe.py MODEL.onnx [--threads 1]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

from emr_infer.conventions import KITTI_BASELINE
from emr_infer.geometry.se3 import relative_motions
from emr_infer.kitti import png
from emr_infer.kitti.calib import raw_calib_for_width
from emr_infer.kitti.poses import read_poses
from emr_infer.metrics.sceneflow import outliers
from emr_infer.report.card_scores import ego_errors
from emr_infer.runtime.predictor import Predictor

SAMPLES = Path(__file__).resolve().parents[3] / "samples/kitti"
FRAMES = 4


def grey_copy(image: Path, folder: Path) -> Path:
    """``image`` as a grey camera's frame (three equal channels) under ``folder``."""
    grey = cv2.cvtColor(cv2.imread(str(image)), cv2.COLOR_BGR2GRAY)
    out = folder / image.parent.name / image.name
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR))
    return out


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    predictor = Predictor(args.model, threads=args.threads)
    baseline = KITTI_BASELINE
    odometry = SAMPLES / "odometry"
    frames = [odometry / f"sequences/00/image_2/{k:06d}.png" for k in range(FRAMES)]
    gt = relative_motions(read_poses(odometry / "poses/00.txt")[:FRAMES])
    scene = SAMPLES / "scene_flow_2015/training"
    pair = (scene / "image_2/000000_10.png", scene / "image_2/000000_11.png")
    flow_gt, valid = png.read_flow_png(scene / "flow_gt_unknown_type/000000_10.png")
    odometry_camera, scene_camera = (raw_calib_for_width(png.png_size(f)[0]).intrinsics(2)
                                     for f in (frames[0], pair[0]))
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("colour", "grey"):
            if name == "grey":
                frames = [grey_copy(f, Path(tmp)) for f in frames]
                pair = tuple(grey_copy(f, Path(tmp)) for f in pair)
            ego = np.stack([predictor.predict(a, b, odometry_camera, baseline).ego_motion
                            for a, b in zip(frames, frames[1:])]).astype(np.float64)
            t_pct, r_deg = ego_errors(ego, gt)
            lengths = np.linalg.norm(ego[:, :3, 3], axis=1)
            print(f"{name}: odometry 00 t err % {np.round(t_pct, 2).tolist()} (mean {t_pct.mean():.2f}),"
                  f" r err deg mean {r_deg.mean():.3f}, |t| m {np.round(lengths, 3).tolist()}")
            out = predictor.predict(*pair, scene_camera, baseline)
            error = np.linalg.norm(out.flow - flow_gt, axis=2)
            fl_all = 100.0 * float(outliers(error, np.linalg.norm(flow_gt, axis=2))[valid].mean())
            print(f"{name}: 000000 Fl-all {fl_all:.2f} %, EPE {error[valid].mean():.2f} px,"
                  f" |t| {np.linalg.norm(out.ego_motion[:3, 3]):.3f} m")


if __name__ == "__main__":
    main(sys.argv[1:])
