"""How long an exported model's optical flow is against the truth, by the truth's length.

Four measurements, all with the runtime (:class:`emr_infer.runtime.predictor.Predictor`) at
the model's size and the flow at the frames' size unless they say otherwise:

- KITTI 2015 000000 (``samples/``): over the pixels with flow ground truth, binned by the
  ground truth's length in pixels, the median of |predicted flow| / |true flow|;
- KITTI 2015 000000 at the model's size: the photometric error (the training's ``pe``, SSIM
  weight 0.15) of frame 11 pulled onto frame 10 by the model's flow, by the ground truth's and
  by zero flow, at the pixels with ground truth (the nearest one of each model pixel) whose
  two warps stay inside the frame, binned by the truth's length at the frames' size. Where
  the model's flow has the larger error, the photometric loss prefers the truth: a short flow
  there is not what the monocular losses ask for (needs torch, the ``train`` extra);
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


def photometric_000000(predictor: Predictor, samples: Path) -> None:
    import torch  # the training's photometric error; the other measurements need no torch

    from models_src.losses.photometric import pe
    from models_src.losses.warp import backward_warp

    split = samples / "scene_flow_2015" / "training"
    first = split / "image_2" / "000000_10.png"
    width, height = png_size(first)
    prepared = predictor.prepare(load_image(first), load_image(split / "image_2" / "000000_11.png"),
                                 raw_calib_for_width(width).intrinsics(2), KITTI_BASELINE)
    flow = predictor.run_prepared(prepared)["flow"]
    h, w = flow.shape[:2]
    truth, valid = read_flow_png(split / "flow_gt_unknown_type" / "000000_10.png")
    rows = np.clip(np.rint((np.arange(h) + 0.5) * height / h - 0.5).astype(int), 0, height - 1)
    cols = np.clip(np.rint((np.arange(w) + 0.5) * width / w - 0.5).astype(int), 0, width - 1)
    truth, valid = truth[rows][:, cols], valid[rows][:, cols] > 0
    length = np.linalg.norm(truth, axis=-1)
    truth = truth * np.array([w / width, h / height])
    image1, image2 = torch.from_numpy(prepared.tensor1), torch.from_numpy(prepared.tensor2)

    def error(field: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tensor = torch.from_numpy(np.ascontiguousarray(field.transpose(2, 0, 1), dtype=np.float32))[None]
        warped, inside = backward_warp(image2, tensor)
        return pe(image1, warped).mean(1)[0].numpy(), inside[0, 0].numpy() > 0

    with torch.no_grad():
        (e_model, in_model), (e_true, in_true) = error(flow), error(truth)
        e_zero, _ = error(np.zeros_like(flow))
    print("KITTI 2015 000000 at the model size: photometric error (pe) of frame 11 warped by the flow "
          "of the model / the truth / zero")
    for lo, hi in BINS:
        sel = valid & in_model & in_true & (length >= lo) & (length < hi)
        if sel.any():
            print(f"  true {lo:>3}-{hi if hi < 10_000 else 'inf':>3} px: {sel.sum():5d} pixels, pe "
                  f"{e_model[sel].mean():.4f} / {e_true[sel].mean():.4f} / {e_zero[sel].mean():.4f}; "
                  f"the model's the lower at {(e_model[sel] < e_true[sel]).mean():.1%}")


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
    photometric_000000(predictor, samples)
    if (args.synthetic_tree / "training" / "emr_exact").is_dir():
        synthetic(predictor, args.synthetic_tree)
    else:
        print(f"no synthetic card tree at {args.synthetic_tree}: skipped")
    odometry_01(predictor, samples)


if __name__ == "__main__":
    main()
