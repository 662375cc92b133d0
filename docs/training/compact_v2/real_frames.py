"""The real unlabelled frames of ``../shared/data/real_sequences`` as training folders.

For the compact_v2 run's stage-2 periods (monocular losses only; metric scale comes from the
synthetic stereo pairs). Each usable run of consecutive frames becomes one folder of PNGs at the
training size, and ``intrinsics.txt`` gives its camera at that size and its height above the
road in metres (0 = unknown), one line per folder::

    <folder> fx,fy,cx,cy <height>

in the order that ``emr train --real-frames F1 --real-frames F2 ... --real-intrinsics ...``
expects (see ``period.sh``); the heights feed ``--real-camera-height`` (the camera-height scale
term, ``--loss l_h=W``). What each source needs (the shared data README):

- KITTI raw, two drives (1242x375, KITTI's 2011_09_26 camera 2): resized as they are. The
  cameras sit 1.65 m above the road (KITTI's sensor set-up).
- nuScenes front camera (1600x900, 2 Hz, intrinsics known only roughly: fx 1250-1270,
  cx 816-827, cy 470-492, so the middles): split at the cuts (runs 0-52, 53-73, 74-99), rows
  270-749 kept (the car's hood covers the bottom; 1600x480 has the training aspect 10:3).
  The front camera sits about 1.51 m above the road (the height of nuScenes' calibrated front
  camera over the ego frame's ground-level origin; approximate, like the intrinsics).
- Udacity ``test_video.mp4`` (1280x720, 25 fps): undistorted with its chessboard calibration
  (the same matrix kept), rows 276-659 kept (the hood again; 1280x384 is 10:3). Its camera's
  height is not known (0).
- Left out: Udacity ``solidWhiteRight.mp4`` (no known intrinsics) and the CC BY YouTube pair
  (its two frames are different crops, 892x307 and 895x315, so no one camera fits both).

None of these frames is used by an evaluation (the KITTI 2015 samples and odometry 00/01).

Usage: python docs/training/compact_v2/real_frames.py SHARED_REAL_SEQUENCES OUT [--size 400x120]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from emr_infer.atomic import atomic_write_text
from emr_infer.geometry.camera import Intrinsics
from emr_infer.runtime.images import load_image
from emr_infer.runtime.resize import resize_image

KITTI = Intrinsics(721.5377, 721.5377, 609.5593, 172.854)
NUSCENES = Intrinsics(1260.0, 1260.0, 821.5, 481.0)
NUSCENES_RUNS = ((0, 52), (53, 73), (74, 99))
NUSCENES_ROWS = (270, 750)
UDACITY = Intrinsics(1156.46, 1151.27, 671.32, 389.22)
UDACITY_DISTORTION = np.array([-0.2467, -0.0254, -0.0007, 0.0001, 0.0107])
UDACITY_ROWS = (276, 660)
#: Camera heights above the road in metres (0 = unknown).
KITTI_HEIGHT, NUSCENES_HEIGHT, UDACITY_HEIGHT = 1.65, 1.51, 0.0


def _write(folder: Path, frames: list[np.ndarray], camera: Intrinsics, size_wh: tuple[int, int]
           ) -> tuple[str, Intrinsics]:
    """Frames (RGB, one size) resized to ``size_wh`` as ``000000.png``...; their camera there."""
    folder.mkdir(parents=True, exist_ok=True)
    height, width = frames[0].shape[:2]
    for index, frame in enumerate(frames):
        if frame.shape[:2] != (height, width):
            raise SystemExit(f"{folder.name}: frame {index} has another size")
        rgb = resize_image(frame, size_wh)
        cv2.imwrite(str(folder / f"{index:06d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    return folder.name, camera.resize((width, height), size_wh)


def _rows(frames: list[np.ndarray], rows: tuple[int, int]) -> list[np.ndarray]:
    return [frame[rows[0]:rows[1]] for frame in frames]


def _video(path: Path) -> list[np.ndarray]:
    capture = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
    if not frames:
        raise SystemExit(f"cannot decode {path}")
    return frames


def prepare(shared: Path, out: Path, size_wh: tuple[int, int]) -> list[tuple[str, Intrinsics]]:
    """Write every folder under ``out``; the (folder, intrinsics) list in order."""
    written, heights = [], []
    for name, drive in (("kitti_0095", "kitti_raw_2011_09_26_drive_0095_probably"),
                        ("kitti_unknown", "kitti_raw_2011_09_26_unknown_drive")):
        paths = sorted((shared / drive / "image_02").glob("*.jpg"))
        written.append(_write(out / name, [load_image(p) for p in paths], KITTI, size_wh))
        heights.append(KITTI_HEIGHT)
    paths = sorted((shared / "nuscenes_cam_front_boston" / "image_2").glob("*.jpg"))
    for first, last in NUSCENES_RUNS:
        frames = _rows([load_image(p) for p in paths[first:last + 1]], NUSCENES_ROWS)
        written.append(_write(out / f"nuscenes_{first:02d}_{last:02d}", frames,
                              NUSCENES.crop(0, NUSCENES_ROWS[0]), size_wh))
        heights.append(NUSCENES_HEIGHT)
    video = _video(shared / "udacity_highway" / "test_video.mp4")
    K = UDACITY.matrix
    undistorted = [cv2.undistort(frame, K, UDACITY_DISTORTION, None, K) for frame in video]
    written.append(_write(out / "udacity_test_video", _rows(undistorted, UDACITY_ROWS),
                          UDACITY.crop(0, UDACITY_ROWS[0]), size_wh))
    heights.append(UDACITY_HEIGHT)
    lines = [f"{name} {c.fx:.6g},{c.fy:.6g},{c.cx:.6g},{c.cy:.6g} {h:g}"
             for (name, c), h in zip(written, heights, strict=True)]
    atomic_write_text(out / "intrinsics.txt", "\n".join(lines) + "\n")
    return written


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("shared", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--size", default="400x120")
    args = parser.parse_args(argv)
    size_wh = tuple(int(v) for v in args.size.lower().split("x"))
    for name, camera in prepare(args.shared, args.out, size_wh):
        count = len(list((args.out / name).glob("*.png")))
        print(f"{name}: {count} frames, fx {camera.fx:.1f} fy {camera.fy:.1f} "
              f"cx {camera.cx:.1f} cy {camera.cy:.1f}")


if __name__ == "__main__":
    main(sys.argv[1:])
