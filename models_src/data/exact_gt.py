"""The exact ground truth of a synthetic pair as training targets, augmented like its images.

``emr synth raw --exact`` writes ``<drive>/emr_exact/<frame>.npz`` next to ``image_02`` for
every frame t that has a successor (:mod:`emr_infer.synth.exact`). :func:`read_targets` turns
one into the maps the supervised stage reads (all on the frame-t left view, source size):

- ``depth1``, ``depth2``: (H, W) metres of frames t and t+1 (each on its own pixels), 0 where
  the ray meets no surface (sky); -1 (no target) on the frame-t+1 pixels a file marks as
  holding no surface (``depth2_valid`` False: the inpainted pixels of ``emr synth from-real``),
  and on every pixel of a pair whose depth came from a depth model (``depth_source`` "model"):
  such a depth may supervise the motion it was moved by, but the depth network would only
  learn the model's own errors back from it;
- ``flow``: (H, W, 2) pixels and ``flow_valid``: (H, W) the pixels with a flow target (a
  surface whose point lies in front of the t+1 camera, KITTI's "occ" set);
- ``twist``: (H, W, 6) ``Log T`` of each pixel's SE3 motion, [tau (m), phi (rad)], camera t
  -> camera t+1 (``T_ego`` on the background and the sky, the object's motion on an object);
- ``static``: (H, W) pixels that move with ``T_ego`` (background, sky, and objects whose
  motion equals ``T_ego``, i.e. parked ones): the target of the rigidity mask M_r;
- ``T_ego``: (4, 4) camera t -> t+1 motion of static points.

:func:`augment_targets` applies the image augmentation's resize, flip and crop to them:

- resize: nearest neighbour with half-pixel centres (target pixel i reads source pixel
  ``floor((i + 0.5) * H / h)``), flow scaled by (w / W, h / H); depth, twist and masks keep
  their values (a depth or a motion is not interpolated across an object's edge);
- flip: mirror ``u -> W - 1 - u`` of the *left* view. The mirrored world is the reflection
  S = diag(-1, 1, 1), so ``u``-flow changes sign, ``T -> S T S`` and the twist
  ``[tau, phi] -> [S tau, -S phi]`` = (-tx, ty, tz, rx, -ry, -rz). The mirrored right view
  would be the left camera of the mirrored rig, whose ground truth the file does not hold, so
  a flipped supervised sample is monocular (no stereo term);
- the time-order swap is never drawn for a supervised sample: the file holds t -> t+1 only;
- crop: the maps are cut like the images (values unchanged).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from emr_infer.errors import EmrError
from emr_infer.geometry.se3 import se3_inverse, se3_log
from emr_infer.synth.exact import read_exact

#: Folder of a drive holding the exact ground truth, and the flag of ``emr synth raw`` that writes it.
EXACT_DIR = "emr_exact"
EXACT_FLAG = "--exact"
#: An object whose motion differs from T_ego by less than this (metres, radians) is static.
STATIC_TOLERANCE = 1e-6
#: S = diag(-1, 1, 1) acting on a twist [tau, phi]: [S tau, -S phi].
_MIRROR_TWIST = np.array([-1.0, 1.0, 1.0, 1.0, -1.0, -1.0], np.float32)
_MIRROR = np.diag([-1.0, 1.0, 1.0, 1.0])
#: Depth target of a pixel without one (a negative depth; 0 is the sky).
NO_DEPTH = -1.0
#: ``depth_source`` of a pair whose depth a depth model predicted (``emr synth from-real --depth model``).
MODEL_DEPTH = "model"
MAPS = ("depth1", "depth2", "flow", "flow_valid", "twist", "static")


def exact_path(left_t: Path) -> Path:
    """``<drive>/emr_exact/<frame>.npz`` of the left image ``<drive>/image_02/data/<frame>.png``."""
    return left_t.parent.parent.parent / EXACT_DIR / f"{left_t.stem}.npz"


def _check(path: Path, arrays: dict[str, np.ndarray], size_hw: tuple[int, int]) -> None:
    """EmrError naming ``path`` for a map of the wrong shape or a non-finite value."""
    h, w = size_hw
    shapes = {"depth1": (h, w), "depth2": (h, w), "flow": (h, w, 2), "valid": (h, w),
              "obj_map": (h, w), "T_ego": (4, 4)}
    for name, shape in shapes.items():
        if name not in arrays:
            raise EmrError(f"exact ground-truth file {path} lacks {name}")
        if arrays[name].shape != shape:
            raise EmrError(f"exact ground-truth file {path}: {name} has shape "
                           f"{arrays[name].shape}, expected {shape} (the image is {w}x{h})")
    for name in ("depth1", "depth2", "flow", "T_ego", "object_motions"):
        if name in arrays and not np.all(np.isfinite(arrays[name])):
            raise EmrError(f"exact ground-truth file {path}: {name} holds NaN or inf")


def read_targets(path: str | Path, size_hw: tuple[int, int]) -> dict[str, np.ndarray]:
    """The training targets of one side file (see the module docstring), at its own size.

    Args:
        path: the ``.npz``. size_hw: (H, W) of the images it belongs to.

    Raises:
        EmrError: the file is missing, unreadable, or a map has the wrong shape or NaN/inf.
    """
    path = Path(path)
    arrays = read_exact(path)
    _check(path, arrays, size_hw)
    T_ego = arrays["T_ego"].astype(np.float64)
    ids = arrays.get("object_ids", np.zeros(0, np.int64))
    motions = arrays.get("object_motions", np.zeros((0, 4, 4))).reshape(-1, 4, 4)
    if len(ids) != len(motions):
        raise EmrError(f"exact ground-truth file {path}: {len(ids)} object ids but "
                       f"{len(motions)} object motions")
    obj_map = arrays["obj_map"]
    position = {0: 0, **{int(k): i + 1 for i, k in enumerate(ids)}}
    values, inverse = np.unique(obj_map, return_inverse=True)
    unknown = [int(v) for v in values if int(v) not in position]
    if unknown:
        raise EmrError(f"exact ground-truth file {path}: obj_map names objects {unknown[:5]} "
                       f"without a motion")
    index = np.array([position[int(v)] for v in values])[inverse.reshape(obj_map.shape)]
    twists = np.concatenate([se3_log(T_ego)[None], se3_log(motions).reshape(-1, 6)])
    relative = se3_log(se3_inverse(T_ego)[None] @ motions).reshape(-1, 6)
    moves = np.concatenate([[False], np.abs(relative).max(axis=1) > STATIC_TOLERANCE])
    depth1, depth2 = arrays["depth1"].astype(np.float32), arrays["depth2"].astype(np.float32)
    if "depth2_valid" in arrays:
        depth2 = np.where(arrays["depth2_valid"].astype(bool), depth2, np.float32(NO_DEPTH))
    if "depth_source" in arrays and str(arrays["depth_source"].reshape(-1)[0]) == MODEL_DEPTH:
        depth1, depth2 = np.full_like(depth1, NO_DEPTH), np.full_like(depth2, NO_DEPTH)
    return {
        "depth1": depth1,
        "depth2": depth2,
        "flow": arrays["flow"].astype(np.float32),
        "flow_valid": arrays["valid"].astype(bool),
        "twist": twists[index].astype(np.float32),
        "static": ~moves[index],
        "T_ego": T_ego,
    }


def _nearest_rows(source: int, target: int) -> np.ndarray:
    """Source index read by each of ``target`` pixels: ``floor((i + 0.5) * source / target)``."""
    return np.minimum(((np.arange(target) + 0.5) * source / target).astype(np.int64), source - 1)


def augment_targets(targets: dict[str, np.ndarray], resize_wh: tuple[int, int], flip: bool,
                    crop_xy: tuple[int, int], crop_wh: tuple[int, int]) -> dict[str, np.ndarray]:
    """Resize, mirror and crop the targets like their images (see the module docstring).

    Returns the maps (crop size) and ``T_ego``; arrays are new (the input is not changed).
    """
    h, w = targets["depth1"].shape
    (W, H), (cw, ch), (x0, y0) = resize_wh, crop_wh, crop_xy
    rows, cols = _nearest_rows(h, H), _nearest_rows(w, W)
    if flip:
        cols = cols[::-1]
    rows, cols = rows[y0:y0 + ch], cols[x0:x0 + cw]
    out = {name: np.ascontiguousarray(targets[name][rows][:, cols]) for name in MAPS}
    out["flow"] = out["flow"] * np.array([W / w, H / h], np.float32)
    T_ego = targets["T_ego"]
    if flip:
        out["flow"][..., 0] *= -1.0
        out["twist"] = out["twist"] * _MIRROR_TWIST
        T_ego = _MIRROR @ T_ego @ _MIRROR
    out["T_ego"] = np.asarray(T_ego, np.float64)
    return out
