"""Recompute the labels of an `emr synth from-real` tree from its own files and print what they say.

Usage: python docs/training/real_gt/check_tree.py TREE [--pairs N] [--json ROWS.json]

For every pair (or the first N) it recomputes, from the stored depth1, obj_map, T_ego and object
motions alone, the flow of every valid pixel (largest difference to the stored flow, pixels); warps
frame t+1 back by the stored flow onto frame t and compares the mean absolute error on the visible
pixels (noc_flow) with the error of no motion at all (their ratio); and measures the 95th
percentile of |flow| at KITTI width (1242 px) over the valid and over the visible pixels. Then a
table of the medians and extremes over the pairs, the share of pairs with movers and with an
oncoming one, and the tree's size on disk.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np


def pair_figures(drive: Path) -> dict[str, float]:
    z = np.load(drive / "emr_exact" / "0000000000.npz")
    fx, fy, cx, cy = z["intrinsics"]
    depth = z["depth1"].astype(np.float64)
    H, W = depth.shape
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    X = np.stack([(u - cx) / fx * depth, (v - cy) / fy * depth, depth], -1)
    T = np.broadcast_to(z["T_ego"], (H, W, 4, 4)).copy()
    for k, motion in zip(z["object_ids"], z["object_motions"]):
        T[z["obj_map"] == k] = motion
    X2 = np.einsum("hwij,hwj->hwi", T[..., :3, :3], X) + T[..., :3, 3]
    valid, seen = z["valid"], z["noc_flow"]
    flow = np.stack([fx * X2[..., 0] / X2[..., 2] + cx - u, fy * X2[..., 1] / X2[..., 2] + cy - v], -1)
    first = cv2.imread(str(drive / "image_02" / "data" / "0000000000.png")).astype(np.float64)
    second = cv2.imread(str(drive / "image_02" / "data" / "0000000001.png"))
    maps = (np.stack([u, v], -1) + z["flow"]).astype(np.float32)
    back = cv2.remap(second, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR).astype(np.float64)
    length = np.linalg.norm(z["flow"], axis=-1) * 1242.0 / W
    record = json.loads((drive / "emr_pair.json").read_text())
    return {
        "flow_error_px": float(np.abs(flow - z["flow"])[valid].max()),
        "warp_ratio": float(np.abs(back - first)[seen].mean() / np.abs(second - first)[seen].mean()),
        "p95_valid_px": float(np.percentile(length[valid], 95)),
        "p95_visible_px": float(np.percentile(length[seen], 95)),
        "valid": float(valid.mean()), "visible": float(seen.mean()),
        "movers": float(len(z["object_ids"]) > 0),
        "oncoming": float(any(m["traffic"] == "oncoming" for m in record["movers"])),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("tree", type=Path)
    parser.add_argument("--pairs", type=int)
    parser.add_argument("--json", type=Path, help="Also write every pair's figures here.")
    args = parser.parse_args()
    drives = sorted(args.tree.glob("*/*_drive_*_sync"))[:args.pairs]
    rows = [pair_figures(d) for d in drives]
    if args.json:
        args.json.write_text(json.dumps({d.name: r for d, r in zip(drives, rows)}, indent=1) + "\n")
    size = sum(f.stat().st_size for f in args.tree.rglob("*") if f.is_file())
    print(f"{args.tree}: {len(rows)} pairs, {size / 2**30:.2f} GiB")
    print("| figure | min | median | max |")
    print("|---|---:|---:|---:|")
    for name in rows[0]:
        values = np.array([r[name] for r in rows])
        if name in ("movers", "oncoming"):
            print(f"| pairs with {name} | | {values.mean() * 100:.1f} % | |")
        else:
            print(f"| {name} | {values.min():.4g} | {np.median(values):.4g} | {values.max():.4g} |")


if __name__ == "__main__":
    main()
