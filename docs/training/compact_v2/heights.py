"""The camera height that a checkpoint's depth network gives the real training frames.

For every folder of ``real_frames.py``'s ``intrinsics.txt`` with a known height, every 20th
frame is run through the depth network alone at its stored size (the whole frame, as the
export sees it), and the camera-height term's estimator (:mod:`models_src.losses.height`:
the trimmed mean of log Y over the bottom-middle region) gives each frame's height above
the road. Printed per folder: the median, min and max, beside the rig's height.

``--odometry`` adds the card's odometry 01 frames 0-50 (KITTI's grey camera, ``image_0``,
every 5th), resized to the export's 400x120 as the runtime resizes them, with the intrinsics
of the sequence's ``calib.txt`` at that size; KITTI's rig is 1.65 m above the road.

Usage: python docs/training/compact_v2/heights.py CHECKPOINT [--real DATA/real] [--odometry]
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import torch

from emr_infer.conventions import KITTI_BASELINE
from emr_infer.kitti.calib import read_odometry_calib
from emr_infer.runtime.images import ImageConversionWarning, load_image
from emr_infer.runtime.resize import resize_image
from models_src.checkpoint import load_checkpoint
from models_src.data.sample import read_rgb
from models_src.losses.height import region_log_heights, trimmed_mean
from models_src.nets.depth import disparity_to_depth

ODOMETRY_01 = Path(__file__).resolve().parents[3] / "samples/kitti/odometry/sequences/01"
#: The export's input size (W, H) and KITTI's camera height above the road, metres.
SIZE = (400, 120)
KITTI_RIG = 1.65


def frame_heights(model, images: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Per frame, the camera height the depth network's depth gives (the term's estimator)."""
    with torch.no_grad():
        disparity = model.depth_net(images).final.disparity
        depth = disparity_to_depth(disparity, K[:, 0], torch.full((len(images),), KITTI_BASELINE))
        return trimmed_mean(*region_log_heights(depth, K)).exp()


def report(name: str, heights: torch.Tensor, rig: float) -> None:
    print(f"{name}: {len(heights)} frames, height median {heights.median():.3f} m "
          f"(min {heights.min():.3f}, max {heights.max():.3f}); rig {rig:g} m")


def odometry_heights(model) -> None:
    """Odometry 01 frames 0-50, every 5th, at the export's size."""
    paths = sorted((ODOMETRY_01 / "image_0").glob("*.png"))[:51:5]
    with warnings.catch_warnings():  # a grey frame becomes three equal channels, as expected
        warnings.simplefilter("ignore", ImageConversionWarning)
        frames = [load_image(p) for p in paths]
    height, width = frames[0].shape[:2]
    images = torch.stack([torch.from_numpy(resize_image(f, SIZE).astype("float32") / 255.0)
                          .permute(2, 0, 1) for f in frames])
    camera = read_odometry_calib(ODOMETRY_01 / "calib.txt").intrinsics(0).resize((width, height), SIZE)
    K = torch.tensor(camera.as_array(), dtype=torch.float32).expand(len(paths), 4)
    report("odometry_01 (grey, 1/5)", frame_heights(model, images, K), KITTI_RIG)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--real", type=Path, default=Path("/work/data/v2/real"))
    parser.add_argument("--every", type=int, default=20)
    parser.add_argument("--odometry", action="store_true", help="also odometry 01 frames 0-50")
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
        report(folder, frame_heights(model, images, K), rig)
    if args.odometry:
        odometry_heights(model)


if __name__ == "__main__":
    main()
