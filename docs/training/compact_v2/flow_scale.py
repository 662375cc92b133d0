"""How long an exported model's optical flow is against the truth, by the truth's length.

Three measurements, all with the runtime (:class:`emr_infer.runtime.predictor.Predictor`) at
the model's size and the flow at the frames' size:

- KITTI 2015 000000 (``samples/``): over the pixels with flow ground truth, binned by the
  ground truth's length in pixels, the median of |predicted flow| / |true flow|;
- the synthetic card tree (``--synthetic-tree``, ``emr card``'s seed-900000 tree; every 4th
  pair): the same ratio against the exact flow;
- odometry 01 frames 0-50, every 5th pair (KITTI's grey camera): the translation of the
  predicted T_ego beside the true one, and over the bottom half of the frame (the road) the
  median length of the predicted flow beside the flow that the true motion would give the
  model's own depth (the rigid flow of (true T, predicted depth)). When the two flows agree
  and the translation is short, the depth is too near; when the predicted flow is shorter
  than the rigid one by the same factor as the translation, the flow is.

Usage: python docs/training/compact_v2/flow_scale.py MODEL.onnx [--synthetic-tree DIR] [--threads 2]
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np

from emr_infer.conventions import KITTI_BASELINE
from emr_infer.geometry.camera import Intrinsics
from emr_infer.geometry.se3 import relative_motions
from emr_infer.kitti.calib import raw_calib_for_width
from emr_infer.kitti.datasets import KittiOdometry
from emr_infer.kitti.png import png_size, read_flow_png
from emr_infer.report.card_sets import resolve_samples
from emr_infer.report.evaluate_model import odometry_pairs
from emr_infer.runtime.images import ImageConversionWarning, load_image
from emr_infer.runtime.predictor import Predictor
from emr_infer.synth.exact import read_exact

#: Bins of the true flow's length, pixels at the frames' size.
BINS = ((0, 10), (10, 30), (30, 60), (60, 100), (100, 10_000))


def ratio_table(name: str, true_len: np.ndarray, pred_len: np.ndarray) -> None:
    """Per bin of the true length: its share of the pixels and the median length ratio."""
    print(f"{name}: {len(true_len)} pixels")
    for lo, hi in BINS:
        sel = (true_len >= lo) & (true_len < hi)
        if sel.any():
            ratio = np.median(pred_len[sel] / np.maximum(true_len[sel], 1e-3))
            print(f"  true {lo:>3}-{hi if hi < 10_000 else 'inf':>3} px: {sel.mean():6.1%} of pixels, "
                  f"median |pred| / |true| {ratio:.3f}")


def kitti_000000(predictor: Predictor, samples: Path) -> None:
    split = samples / "scene_flow_2015" / "training"
    first = split / "image_2" / "000000_10.png"
    camera = raw_calib_for_width(png_size(first)[0]).intrinsics(2)  # as emr card takes it
    result = predictor.predict(load_image(first), load_image(split / "image_2" / "000000_11.png"),
                               camera, KITTI_BASELINE)
    truth, valid = read_flow_png(split / "flow_gt_unknown_type" / "000000_10.png")
    mask = valid > 0
    ratio_table("KITTI 2015 000000", np.linalg.norm(truth, axis=-1)[mask],
                np.linalg.norm(result.flow, axis=-1)[mask])


def synthetic(predictor: Predictor, tree: Path) -> None:
    root = tree / "training"
    true_len, pred_len = [], []
    for path in sorted((root / "emr_exact").glob("*.npz"))[::4]:
        exact = read_exact(path)
        stem = path.stem
        result = predictor.predict(load_image(root / "image_2" / f"{stem}_10.png"),
                                   load_image(root / "image_2" / f"{stem}_11.png"),
                                   Intrinsics(*exact["intrinsics"]), float(exact["baseline"][0]))
        mask = exact["valid"] > 0
        true_len.append(np.linalg.norm(exact["flow"], axis=-1)[mask])
        pred_len.append(np.linalg.norm(result.flow, axis=-1)[mask])
    ratio_table(f"synthetic card tree ({len(true_len)} pairs)", np.concatenate(true_len), np.concatenate(pred_len))


def rigid_flow(depth: np.ndarray, K: Intrinsics, T: np.ndarray) -> np.ndarray:
    """(H, W, 2) flow of static points at ``depth`` moved by ``T`` (camera 1 -> camera 2)."""
    height, width = depth.shape
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    z = depth.astype(np.float64)
    points = np.stack([(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z], axis=-1)
    moved = points @ T[:3, :3].T + T[:3, 3]
    return np.stack([K.fx * moved[..., 0] / moved[..., 2] + K.cx - u,
                     K.fy * moved[..., 1] / moved[..., 2] + K.cy - v], axis=-1)


def odometry_01(predictor: Predictor, samples: Path) -> None:
    data = KittiOdometry(samples / "odometry")
    _, pairs = odometry_pairs(data, "01", 0)
    truth = relative_motions(data.poses("01")[:51])
    calib = data.calib("01")
    K = calib.intrinsics(0)
    print("odometry 01 (every 5th pair): |t| true, |t| predicted, bottom-half median flow "
          "predicted / rigid (true T, predicted depth)")
    t_ratio, f_ratio = [], []
    for k in range(0, 50, 5):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ImageConversionWarning)
            first, second = pairs[k].load()
        result = predictor.predict(first, second, K, calib.baseline(0))
        bottom = slice(result.depth1.shape[0] // 2, None)
        predicted = float(np.median(np.linalg.norm(result.flow[bottom], axis=-1)))
        rigid = float(np.median(np.linalg.norm(rigid_flow(result.depth1, K, truth[k])[bottom], axis=-1)))
        t_true, t_pred = np.linalg.norm(truth[k][:3, 3]), np.linalg.norm(result.ego_motion[:3, 3])
        t_ratio.append(t_pred / t_true)
        f_ratio.append(predicted / rigid)
        print(f"  pair {k:2d}: |t| {t_true:.3f} / {t_pred:.3f} m, flow {predicted:6.1f} / {rigid:6.1f} px")
    print(f"  median |t| predicted / true {np.median(t_ratio):.3f}; "
          f"median flow predicted / rigid {np.median(f_ratio):.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("model", type=Path)
    parser.add_argument("--synthetic-tree", type=Path, default=Path("/work/data/card_tree"))
    parser.add_argument("--samples", default="samples", help="the KITTI samples folder (default samples/)")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    predictor = Predictor(args.model, threads=args.threads)
    samples = resolve_samples(args.samples)
    kitti_000000(predictor, samples)
    if (args.synthetic_tree / "training" / "emr_exact").is_dir():
        synthetic(predictor, args.synthetic_tree)
    else:
        print(f"no synthetic card tree at {args.synthetic_tree}: skipped")
    odometry_01(predictor, samples)


if __name__ == "__main__":
    main()
