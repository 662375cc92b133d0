"""Graph feeds for parity checks and calibration: random, real and synthetic frame pairs.

A feed is the dict of :data:`emr_infer.contract.INPUTS` -> float32 arrays at the model size
(batch 1), exactly what :class:`emr_infer.runtime.predictor.Predictor` hands onnxruntime:
frames are resized with :func:`emr_infer.runtime.resize.resize_image` and intrinsics with the
half-pixel rule of :meth:`emr_infer.geometry.camera.Intrinsics.resize`.
"""

from __future__ import annotations

import os

import cv2
import numpy as np

from emr_infer.conventions import KITTI_BASELINE
from emr_infer.geometry.camera import Intrinsics
from emr_infer.runtime.images import load_image
from emr_infer.runtime.resize import resize_image
from emr_infer.synth.world import rig_intrinsics

Feed = dict[str, np.ndarray]


def make_feed(image1: np.ndarray, image2: np.ndarray, intrinsics: Intrinsics,
              baseline: float = KITTI_BASELINE) -> Feed:
    """Feed of two (H, W, 3) RGB frames in [0, 1] already at the model size."""
    def tensor(image: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(image.astype(np.float32).transpose(2, 0, 1)[None])

    return {
        "image1": tensor(image1),
        "image2": tensor(image2),
        "intrinsics": intrinsics.as_array().astype(np.float32)[None],
        "baseline": np.array([baseline], np.float32),
    }


def random_feed(size_wh: tuple[int, int], seed: int) -> Feed:
    """Uniform-noise frames with the KITTI rig's intrinsics at (W, H)."""
    rng = np.random.default_rng(seed)
    width, height = size_wh
    images = rng.random((2, height, width, 3))
    return make_feed(images[0], images[1], rig_intrinsics(size_wh))


def pair_feed(path1: str | os.PathLike, path2: str | os.PathLike, intrinsics: Intrinsics,
              size_wh: tuple[int, int], baseline: float = KITTI_BASELINE) -> Feed:
    """Feed of two image files resized to the model size (W, H).

    Args:
        path1, path2: frames t and t+1.
        intrinsics: of the frames at their own resolution.
        size_wh: model input size (W, H).
        baseline: metres.
    """
    first, second = load_image(path1), load_image(path2)
    frame_wh = (first.shape[1], first.shape[0])
    images = [resize_image(im.astype(np.float32) / np.float32(255.0), size_wh) for im in (first, second)]
    return make_feed(images[0], images[1], intrinsics.resize(frame_wh, size_wh), baseline)


def _texture(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """(H, W, 3) colour noise summed over octaves (structure at every scale), in [0, 1]."""
    image = np.zeros((height, width, 3), np.float32)
    for cells, weight in ((4, 0.4), (16, 0.3), (48, 0.2), (width // 2, 0.1)):
        coarse = rng.random((max(2, cells * height // width), cells, 3)).astype(np.float32)
        image += weight * cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
    return np.clip(image, 0.0, 1.0)


def synthetic_feed(size_wh: tuple[int, int], seed: int) -> Feed:
    """A procedural pair with a plausible motion: frame 2 is frame 1 zoomed about the principal
    point (forward motion, 1-4 %) and shifted by up to 4 px, with mild noise.

    Used to calibrate int8 quantisation and to measure reduced-precision accuracy changes.
    """
    rng = np.random.default_rng(seed)
    width, height = size_wh
    K = rig_intrinsics(size_wh)
    first = _texture(rng, height, width)
    zoom = 1.0 + rng.uniform(0.01, 0.04)
    shift = rng.uniform(-4.0, 4.0, 2)
    warp = np.array([[zoom, 0.0, (1 - zoom) * K.cx + shift[0]],
                     [0.0, zoom, (1 - zoom) * K.cy + shift[1]]], np.float32)
    second = cv2.warpAffine(first, warp, (width, height), flags=cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_REFLECT)
    second = np.clip(second + rng.normal(0.0, 0.01, second.shape).astype(np.float32), 0.0, 1.0)
    return make_feed(first, second, K)
