"""The camera height that a checkpoint's depth network gives the real training frames.

For every folder of ``real_frames.py``'s ``intrinsics.txt`` with a known height, every 20th
frame is run through the depth network alone at its stored size (the whole frame, as the
export sees it), and the camera-height term's estimator (:mod:`models_src.losses.height`:
the trimmed mean of log Y over the bottom-middle region) gives each frame's height above
the road. Printed per folder: the median, min and max, beside the rig's height.

Usage: python docs/training/compact_v2/heights.py CHECKPOINT [--real DATA/real]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from emr_infer.conventions import KITTI_BASELINE
from models_src.checkpoint import load_checkpoint
from models_src.data.sample import read_rgb
from models_src.losses.height import region_log_heights, trimmed_mean
from models_src.nets.depth import disparity_to_depth


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--real", type=Path, default=Path("/work/data/v2/real"))
    parser.add_argument("--every", type=int, default=20)
    args = parser.parse_args()
    model, _, _ = load_checkpoint(args.checkpoint)
    for line in (args.real / "intrinsics.txt").read_text().splitlines():
        folder, camera, *rest = line.split()
        rig = float(rest[0]) if rest else 0.0
        if rig <= 0:
            continue
        paths = sorted((args.real / folder).glob("*.png"))[::args.every]
        images = torch.stack([torch.from_numpy(read_rgb(p)).permute(2, 0, 1) for p in paths])
        K = torch.tensor([[float(v) for v in camera.split(",")]] * len(paths))
        with torch.no_grad():
            disparity = model.depth_net(images).final.disparity
            depth = disparity_to_depth(disparity, K[:, 0], torch.full((len(paths),), KITTI_BASELINE))
            heights = trimmed_mean(*region_log_heights(depth, K)).exp()
        print(f"{folder}: {len(paths)} frames, height median {heights.median():.3f} m "
              f"(min {heights.min():.3f}, max {heights.max():.3f}); rig {rig:g} m")


if __name__ == "__main__":
    main()
