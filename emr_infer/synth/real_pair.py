"""A labelled stereo pair made from one real frame and its depth: every label exact by construction.

Frame t is the real frame. Its depth map (metres, every pixel) is the truth of the pair, and
each pixel p moves rigidly: X1 = backproject(depth1, K), ``X2 = T_b X1`` with ``T_b = T_ego``
on the background and ``T_ego M_k`` on mover k (:mod:`emr_infer.synth.real_draws`). Then

- ``flow = project(X2) - p``, ``scene_flow = X2 - X1``, ``depth2_registered = Z(X2)``;
- frame t+1 (left) is frame t forward-splatted with a z-buffer at X2 (:mod:`.splat`), its holes
  inpainted in the image only; ``noc_flow`` is the splat's own visibility of each t pixel;
- the right views at t and t+1 (camera at +baseline along x) are splatted the same way from
  ``X1 - B e_x`` and ``X2 - B e_x``: ``noc_disp0`` and ``noc_disp1`` are their visibilities;
- ``depth2`` is the z-buffer of frame t+1 on its own pixels, 0 where nothing was splatted
  (``depth2_valid`` False there: those pixels hold inpainted colour, not a surface);
- ``valid``: the point lies in front of camera t+1 (KITTI's "occ" set).

Mover layers replace the depth of their pixels by the layer's depth; that depth is then the
truth (``depth1`` holds it).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from emr_infer.geometry.camera import Intrinsics, backproject, depth_to_disparity, pixel_grid, project
from emr_infer.synth.camera_look import CameraResponse, develop
from emr_infer.synth.real_draws import EgoDraw, Mover
from emr_infer.synth.sample import SynthSample
from emr_infer.synth.splat import NEAR, Splat, render_view, smooth_neighbours, splat

#: A depth map's values are clamped into this range (metres) before it becomes the truth.
DEPTH_RANGE = (1.0, 120.0)


@dataclass(frozen=True, eq=False)
class RealPair:
    """A pair made from a real frame: the sample and what only this construction has.

    Attributes:
        sample: images and labels in the exact-ground-truth layout.
        depth2_valid: (H, W) frame-t+1 pixels that a surface was splatted to.
        inpainted: (H, W) frame-t+1 (left) pixels filled by inpainting.
    """

    sample: SynthSample
    depth2_valid: np.ndarray
    inpainted: np.ndarray


def motion_maps(depth: np.ndarray, movers: list[Mover], T_ego: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """depth1 with the layers applied, the obj_map (0 background, k + 1 for mover k) and the
    (1 + K, 4, 4) motions camera t -> t+1 of each label."""
    depth1 = np.clip(np.asarray(depth, np.float64), *DEPTH_RANGE)
    obj_map = np.zeros(depth.shape, np.int64)
    motions = [np.asarray(T_ego, np.float64)]
    for k, mover in enumerate(movers):
        if mover.kind == "layer":
            depth1[mover.mask] = mover.layer_depth
        obj_map[mover.mask] = k + 1
        motions.append(T_ego @ mover.world_motion)
    return depth1, obj_map, np.stack(motions)


def move_points(X1: np.ndarray, obj_map: np.ndarray, motions: np.ndarray) -> np.ndarray:
    """(H, W, 3) X2 = T_b X1 with b the label of each pixel."""
    X2 = X1 @ motions[0, :3, :3].T + motions[0, :3, 3]
    for label in range(1, len(motions)):
        pixels = obj_map == label
        X2[pixels] = X1[pixels] @ motions[label, :3, :3].T + motions[label, :3, 3]
    return X2


def _view(points: np.ndarray, K: Intrinsics, smooth: tuple[np.ndarray, np.ndarray]) -> tuple[Splat, np.ndarray]:
    """Splat of the frame-t pixels at ``points`` (target camera coordinates), and the (H, W, 2)
    target positions; ``smooth``: the smooth-neighbour masks of frame t."""
    uv, z = project(points, K)
    ahead = np.isfinite(z) & (z > NEAR)
    return splat(uv, z, ahead, smooth), uv


def _depth_on_target(view: Splat, z_source: np.ndarray) -> np.ndarray:
    """Target depth map: the source depth map sampled at the splat's source positions where it
    agrees with the winner's depth within 2 % (inside one surface), the winner's depth elsewhere."""
    holes = ~view.hit
    maps = np.where(holes[..., None], -10.0, view.source_uv).astype(np.float32)
    sampled = cv2.remap(z_source.astype(np.float32), maps[..., 0], maps[..., 1], cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
    close = np.abs(sampled - view.depth) <= 0.02 * view.depth
    return np.where(view.hit, np.where(close, sampled, view.depth), 0.0).astype(np.float32)


def make_pair(image: np.ndarray, depth: np.ndarray, K: Intrinsics, baseline: float, ego: EgoDraw,
              movers: list[Mover], response: CameraResponse | None, noise_rng: np.random.Generator) -> RealPair:
    """The labelled stereo pair of frame t ``image`` (H, W, 3) uint8 RGB with ``depth`` (H, W)
    metres (module docstring); ``response`` None leaves frame t+1's colours as rendered."""
    depth1, obj_map, motions = motion_maps(depth, movers, ego.T_ego)
    H, W = depth1.shape
    X1 = backproject(depth1, K)
    X2 = move_points(X1, obj_map, motions)
    shift = np.array([baseline, 0.0, 0.0])
    smooth = smooth_neighbours(depth1, obj_map)
    left2, uv2 = _view(X2, K, smooth)
    right1, _ = _view(X1 - shift, K, smooth)
    right2, _ = _view(X2 - shift, K, smooth)
    z2 = X2[..., 2]
    valid = np.isfinite(z2) & (z2 > NEAR)
    left2_image, inpainted = render_view(image, left2)
    right1_image, _ = render_view(image, right1)
    right2_image, _ = render_view(image, right2)
    if response is not None:  # frame t+1's camera, both views; frame t keeps the real colours
        left2_image = develop(left2_image, response, noise_rng)
        right2_image = develop(right2_image, response, noise_rng)
    flow = np.where(valid[..., None], uv2 - pixel_grid(H, W), 0.0)
    registered = np.where(valid, z2, 0.0)
    noc_flow = valid & left2.visible
    sample = SynthSample(
        left1=np.ascontiguousarray(image), right1=right1_image, left2=left2_image, right2=right2_image,
        depth1=depth1, depth2=_depth_on_target(left2, np.where(valid, z2, 0.0)), depth2_registered=registered,
        disp0=depth_to_disparity(depth1, K.fx, baseline), disp1=depth_to_disparity(registered, K.fx, baseline),
        flow=flow, scene_flow=np.where(valid[..., None], X2 - X1, 0.0), valid=valid,
        noc_disp0=right1.visible, noc_flow=noc_flow, noc_disp1=noc_flow & right2.visible,
        obj_map=obj_map, T_ego=motions[0], object_ids=np.arange(1, len(movers) + 1, dtype=np.int64),
        object_motions=motions[1:].reshape(-1, 4, 4), K=K, baseline=float(baseline), frame=0,
    )
    return RealPair(sample, left2.hit, inpainted)
