"""Where a model's error on the two real KITTI 2015 samples comes from (the card only scores it).

- 000046 (frame 10 twice): the median ratio of GT to predicted disparity, i.e. the global
  depth scale the model is off by, and D1-all before and after that one scale is applied.
- 000000: the mean flow error vector (a horizontal bias means a wrong yaw), the median flow of
  the model, of the card's DIS baseline and of the GT in six image regions, and the
  predicted ego-motion (translation, metres, and the rotation about each axis, degrees).
- A grey camera's frames: the card's odometry 01 drift is scored on KITTI's grey camera
  (``image_0``) and the training frames are colour, so the colour samples (odometry 00
  frames 0-3 and 000000) are run once as they are and once through OpenCV's
  ``COLOR_BGR2GRAY`` (saved as three equal channels, as the runtime reads a grey frame), and
  scored by the card's own functions: the ego-motion error per pair and Fl-all / EPE of both,
  so the colour line repeats the card's.

Usage: python docs/training/compact_v2/diagnose.py MODEL.onnx [--threads 1]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

from emr_infer.kitti import png
from emr_infer.kitti.calib import raw_calib_for_width
from emr_infer.metrics.sceneflow import outliers
from emr_infer.report.card_scores import dis_flow
from emr_infer.report.card_sets import ODOMETRY_FRAMES, evaluate_real_flow, evaluate_real_odometry
from emr_infer.runtime.predictor import Predictor

KITTI = Path(__file__).resolve().parents[3] / "samples/kitti"
SAMPLES = KITTI / "scene_flow_2015/training"
ROWS = ((150, 250), (250, 376))
COLUMNS = ((0, 400), (400, 800), (800, 1242))


def d1_all(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray) -> float:
    """KITTI's D1 outlier rate over ``valid``, percent."""
    return 100.0 * float(outliers(np.abs(pred - gt), gt)[valid].mean())


def grey_samples(samples: Path, folder: Path) -> Path:
    """A samples tree under ``folder`` holding what the card's odometry 00 and 000000 scores
    read, their images as a grey camera's frames (three equal channels), the GT linked."""
    odometry = Path("odometry/sequences/00/image_2")
    scene = Path("scene_flow_2015/training")
    images = [odometry / f"{k:06d}.png" for k in range(ODOMETRY_FRAMES)]
    images += [scene / "image_2/000000_10.png", scene / "image_2/000000_11.png"]
    for name in images:
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        grey = cv2.cvtColor(cv2.imread(str(samples / name)), cv2.COLOR_BGR2GRAY)
        cv2.imwrite(str(folder / name), cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR))
    for name in (Path("odometry/poses/00.txt"), scene / "flow_gt_unknown_type/000000_10.png"):
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).symlink_to(samples / name)
    return folder


def grey_probe(predictor: Predictor) -> None:
    """The card's odometry 00 and 000000 scores of the colour samples and of the same frames
    turned grey (module docstring)."""
    with tempfile.TemporaryDirectory() as tmp:
        for name, samples in (("colour", KITTI), ("grey", grey_samples(KITTI, Path(tmp)))):
            ego = evaluate_real_odometry(predictor, samples)
            flow = evaluate_real_flow(predictor, samples)
            odo, fl = "kitti_odom00.model.", "kitti_000000.model."
            pairs = [round(ego[f"{odo}t_err_pct_{k}"], 2) for k in range(ODOMETRY_FRAMES - 1)]
            print(f"{name}: odometry 00 t err % {pairs} (mean {ego[odo + 't_err_pct_mean']:.2f}),"
                  f" r err deg mean {ego[odo + 'r_err_deg_mean']:.3f}; 000000 Fl-all"
                  f" {flow[fl + 'Fl-all']:.2f} %, EPE {flow[fl + 'EPE']:.2f} px")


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
    grey_probe(predictor)


if __name__ == "__main__":
    main(sys.argv[1:])
