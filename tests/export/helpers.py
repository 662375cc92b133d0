"""Helpers of the export tests (shared with conftest.py)."""

from __future__ import annotations

from pathlib import Path

from emr_infer.kitti.calib import raw_calib_for_width
from export.frames import pair_feed

#: Parity bound of an fp32 export against torch eager (relative L2 of every output).
PARITY_TOL = 1e-4
FAST_SIZE = (320, 96)
FAST_ITERS = 2
SEED = 0
SAMPLES = (Path(__file__).resolve().parents[2] / "samples" / "kitti" / "scene_flow_2015" / "training"
           / "image_2")
PAIR = (SAMPLES / "000000_10.png", SAMPLES / "000000_11.png")


def make_compact(seed: int = SEED):
    """A randomly initialised compact model (eval mode), reproducible from ``seed``."""
    import torch

    from models_src.build import build_model
    from models_src.config import compact

    torch.manual_seed(seed)
    return build_model(compact()).eval()


def kitti_intrinsics():
    """Intrinsics of the shipped 1242x375 KITTI frames (raw date 2011_09_26, camera 2)."""
    return raw_calib_for_width(1242).intrinsics(2)


def kitti_pair_feed(size_wh: tuple[int, int]):
    """The shipped KITTI pair 000000 at the model size, with its raw-date intrinsics."""
    return pair_feed(*PAIR, kitti_intrinsics(), size_wh)
