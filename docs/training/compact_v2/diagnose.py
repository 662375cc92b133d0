"""Where a model's error on the two real KITTI 2015 samples comes from (the card only scores it).

- 000046 (frame 10 twice): the median ratio of GT to predicted disparity, i.e. the global
  depth scale the model is off by, and D1-all before and after that one scale is applied.
- 000000: the mean flow error vector (a horizontal bias means a wrong yaw), the median flow of
  the model, of the card's DIS baseline and of the GT in six image regions, and the
  predicted ego-motion (translation, metres, and the rotation about each axis, degrees).

Usage: python docs/training/compact_v2/diagnose.py MODEL.onnx [--threads 1]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from emr_infer.kitti import png
from emr_infer.kitti.calib import raw_calib_for_width
from emr_infer.metrics.sceneflow import outliers
from emr_infer.report.card_scores import dis_flow
from emr_infer.runtime.predictor import Predictor

SAMPLES = Path(__file__).resolve().parents[3] / "samples/kitti/scene_flow_2015/training"
ROWS = ((150, 250), (250, 376))
COLUMNS = ((0, 400), (400, 800), (800, 1242))


def d1_all(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray) -> float:
    """KITTI's D1 outlier rate over ``valid``, percent."""
    return 100.0 * float(outliers(np.abs(pred - gt), gt)[valid].mean())


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    predictor = Predictor(args.model, threads=args.threads)
    calib = raw_calib_for_width(1242)
    camera, baseline = calib.intrinsics(2), calib.baseline

    frame = SAMPLES / "image_2/000046_10.png"
    disp = predictor.predict(frame, frame, intrinsics=camera, baseline=baseline).disparity1
    gt, valid = png.read_disp_png(SAMPLES / "disp_occ_0/000046_10.png")
    ratio = float(np.median(gt[valid] / disp[valid]))
    print(f"000046: GT/predicted disparity (median) {ratio:.3f}; D1-all {d1_all(disp, gt, valid):.2f} %,"
          f" {d1_all(disp * ratio, gt, valid):.2f} % with that one scale")

    first, second = SAMPLES / "image_2/000000_10.png", SAMPLES / "image_2/000000_11.png"
    pred = predictor.predict(first, second, intrinsics=camera, baseline=baseline)
    flow, valid = png.read_flow_png(SAMPLES / "flow_gt_unknown_type/000000_10.png")
    dis = dis_flow(first, second)
    for name, field in (("model", pred.flow), ("DIS", dis)):
        err = field - flow
        epe = float(np.linalg.norm(err, axis=2)[valid].mean())
        print(f"000000 {name}: EPE {epe:.2f} px, mean error (u, v) {np.round(err[valid].mean(0), 2)}")
    print("000000 median flow (u, v) per region: GT / model / DIS")
    for y0, y1 in ROWS:
        for x0, x1 in COLUMNS:
            region = np.zeros_like(valid)
            region[y0:y1, x0:x1] = True
            region &= valid
            if region.sum() >= 100:
                cells = [np.round(np.median(f[region], 0), 1) for f in (flow, pred.flow, dis)]
                print(f"  rows {y0}-{y1} columns {x0}-{x1}: " + " / ".join(map(str, cells)))
    rotation, _ = cv2.Rodrigues(pred.ego_motion[:3, :3].astype(np.float64))
    print(f"000000 T_ego: t {np.round(pred.ego_motion[:3, 3], 3)} m, rotation (x, y, z)"
          f" {np.round(np.degrees(rotation.ravel()), 2)} deg")


if __name__ == "__main__":
    main(sys.argv[1:])
