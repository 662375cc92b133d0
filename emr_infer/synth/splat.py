"""Forward splatting with a z-buffer: a new view of a real frame from its depth and motion.

Every source pixel p of frame t lands at a target position ``x_p`` (sub-pixel, target pixels)
with a target depth ``z_p``. It is a candidate for the 2x2 target pixels around ``x_p`` (a
footprint of one pixel, so a surface stretched by up to 2x leaves no crack). At each target
pixel q the nearest surface wins:

1. ``zmin(q)``: the smallest candidate depth;
2. the candidates of that surface are those with ``z <= zmin(q) (1 + tol_p)``, where ``tol_p``
   is p's own depth variation towards its smooth neighbours (a slanted road changes depth by
   several per cent a row near the horizon) plus :data:`DEPTH_TOLERANCE`;
3. of those, the one whose ``x_p`` is closest to q wins.

The winner's source position is refined to first order, ``s(q) = p + J_p^-1 (q - x_p)`` with
``J_p`` the local Jacobian of the mapping p -> x_p (identity across depth or object edges),
and the target image is ``I_t`` sampled at ``s(q)`` by bicubic interpolation (a bilinear one
would blur every rendered view against the real frame): the rendered view and the mapping agree
to sub-pixel accuracy, so warping the rendered view back by the flow gives the
source frame on the visible pixels. Target pixels that no candidate reaches are holes (the
caller inpaints the image there, never a label).

A source pixel is *visible* in the target view when it lands inside the image and it would be
a candidate of the winning surface at its nearest target pixel (rule 2): the occlusion mask of
the labels is the rendering's own z-buffer test.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: Relative depth margin of "the same surface" on top of a pixel's own depth variation.
DEPTH_TOLERANCE = 0.01
#: A neighbour whose depth differs by more than this ratio is across an edge (not smooth).
EDGE_RATIO = 0.15
#: Largest sub-pixel correction |s(q) - p| applied to a winner, pixels.
MAX_CORRECTION = 1.5
#: Closest a point may be to the target camera to be drawn, metres.
NEAR = 0.05


@dataclass(frozen=True, eq=False)
class Splat:
    """One splatted view (arrays of the target view (H, W) unless said).

    Attributes:
        source_uv: (H, W, 2) float32 source position sampled at each target pixel (NaN in holes).
        depth: float32 depth of the winning surface at each target pixel (0 in holes).
        hit: target pixels some candidate reached (False: a hole).
        visible: (H, W) of the *source* view: pixels seen in the target view.
    """

    source_uv: np.ndarray
    depth: np.ndarray
    hit: np.ndarray
    visible: np.ndarray


def smooth_neighbours(depth: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Masks (H, W-1) and (H-1, W): horizontal/vertical neighbour pairs on one smooth surface
    (same label, depth ratio within 1 + :data:`EDGE_RATIO`)."""
    def pair(a: np.ndarray, b: np.ndarray, la: np.ndarray, lb: np.ndarray) -> np.ndarray:
        ratio = np.maximum(a, b) / np.maximum(np.minimum(a, b), 1e-9)
        return (la == lb) & (ratio <= 1.0 + EDGE_RATIO) & (np.minimum(a, b) > 0)
    return (pair(depth[:, 1:], depth[:, :-1], labels[:, 1:], labels[:, :-1]),
            pair(depth[1:], depth[:-1], labels[1:], labels[:-1]))


def depth_variation(depth: np.ndarray, smooth_x: np.ndarray, smooth_y: np.ndarray) -> np.ndarray:
    """(H, W) largest relative step of ``depth`` from each pixel to its smooth 4-neighbours
    (masks of :func:`smooth_neighbours`; 0 where it has none)."""
    out = np.zeros(depth.shape, np.float64)
    step_x = np.where(smooth_x, np.abs(np.diff(depth, axis=1)), 0.0)
    step_y = np.where(smooth_y, np.abs(np.diff(depth, axis=0)), 0.0)
    np.maximum(out[:, 1:], step_x, out=out[:, 1:])
    np.maximum(out[:, :-1], step_x, out=out[:, :-1])
    np.maximum(out[1:], step_y, out=out[1:])
    np.maximum(out[:-1], step_y, out=out[:-1])
    return out / np.maximum(depth, 1e-9)


def _derivative(values: np.ndarray, smooth: np.ndarray, axis: int, unit: float) -> np.ndarray:
    """d values / d axis from the smooth neighbour differences (their mean; ``unit`` if none)."""
    diff = np.where(smooth, np.diff(values, axis=axis), 0.0)
    total = np.zeros(values.shape, np.float64)
    count = np.zeros(values.shape, np.float64)
    fwd = (slice(None), slice(None, -1)) if axis == 1 else (slice(None, -1), slice(None))
    bwd = (slice(None), slice(1, None)) if axis == 1 else (slice(1, None), slice(None))
    total[fwd] += diff
    count[fwd] += smooth
    total[bwd] += diff
    count[bwd] += smooth
    return np.where(count > 0, total / np.maximum(count, 1), unit)


def inverse_jacobian(target_uv: np.ndarray, smooth_x: np.ndarray, smooth_y: np.ndarray,
                     at: np.ndarray | None = None) -> np.ndarray:
    """(N, 2, 2) inverse of the Jacobian of p -> target_uv(p) (H, W, 2) at the flat source
    indices ``at`` (default every pixel), from the differences along smooth neighbours (masks of
    :func:`smooth_neighbours`); the identity across edges, or where the Jacobian is degenerate
    or folds."""
    u, v = target_uv[..., 0], target_uv[..., 1]
    at = np.arange(u.size) if at is None else at
    a = _derivative(u, smooth_x, 1, 1.0).ravel()[at]  # du'/du
    c = _derivative(v, smooth_x, 1, 0.0).ravel()[at]  # dv'/du
    b = _derivative(u, smooth_y, 0, 0.0).ravel()[at]  # du'/dv
    d = _derivative(v, smooth_y, 0, 1.0).ravel()[at]  # dv'/dv
    det = a * d - b * c
    ok = np.isfinite(det) & (det > 0.2) & (det < 5.0)
    safe = np.where(ok, det, 1.0)
    inv = np.empty((len(at), 2, 2))
    inv[:, 0, 0] = np.where(ok, d / safe, 1.0)
    inv[:, 0, 1] = np.where(ok, -b / safe, 0.0)
    inv[:, 1, 0] = np.where(ok, -c / safe, 0.0)
    inv[:, 1, 1] = np.where(ok, a / safe, 1.0)
    return inv


def splat(target_uv: np.ndarray, target_depth: np.ndarray, usable: np.ndarray,
          smooth: tuple[np.ndarray, np.ndarray], size_wh: tuple[int, int] | None = None) -> Splat:
    """Splat a source view into a target view (see the module docstring).

    Args:
        target_uv: (H, W, 2) target pixel position of each source pixel.
        target_depth: (H, W) metres, depth of each source point in the target camera.
        usable: (H, W) source pixels to draw (a point in front of the target camera).
        smooth: the source's smooth-neighbour masks, :func:`smooth_neighbours` of its depth and
            surface labels.
        size_wh: target image size (W, H); default the source's.
    """
    H, W = target_depth.shape
    TW, TH = size_wh if size_wh is not None else (W, H)
    z_all = np.asarray(target_depth, np.float64)
    uv = np.asarray(target_uv, np.float64)
    smooth_x, smooth_y = smooth
    tolerance = DEPTH_TOLERANCE + np.minimum(depth_variation(z_all, smooth_x, smooth_y), EDGE_RATIO)
    ok = usable & (z_all > NEAR) & np.isfinite(uv).all(-1)
    ok &= (uv[..., 0] > -1) & (uv[..., 0] < TW) & (uv[..., 1] > -1) & (uv[..., 1] < TH)
    src = np.flatnonzero(ok).astype(np.int32)
    x, y = uv[..., 0].ravel()[src], uv[..., 1].ravel()[src]
    z, tol = z_all.ravel()[src].astype(np.float32), tolerance.ravel()[src].astype(np.float32)
    x0, y0 = np.floor(x).astype(np.int32), np.floor(y).astype(np.int32)
    # The four candidates of every source pixel, stacked (4, n) and flattened (int32/float32:
    # these arrays are the bulk of the work).
    qx = x0[None] + np.array([0, 1, 0, 1], np.int32)[:, None]
    qy = y0[None] + np.array([0, 0, 1, 1], np.int32)[:, None]
    inside = ((qx >= 0) & (qx < TW) & (qy >= 0) & (qy < TH)).ravel()
    c_q = (qy * np.int32(TW) + qx).ravel()[inside]
    c_src = np.broadcast_to(src, qx.shape).ravel()[inside]
    c_z = np.broadcast_to(z, qx.shape).ravel()[inside]
    c_tol = np.broadcast_to(tol, qx.shape).ravel()[inside]
    c_d2 = ((qx.astype(np.float32) - x.astype(np.float32)) ** 2
            + (qy.astype(np.float32) - y.astype(np.float32)) ** 2).ravel()[inside]
    zmin = np.full(TH * TW, np.inf, np.float32)
    np.minimum.at(zmin, c_q, c_z)
    front = c_z <= zmin[c_q] * (1 + c_tol)
    f_src, f_q, f_d2 = c_src[front], c_q[front], c_d2[front]
    best = np.full(TH * TW, np.inf, np.float32)
    np.minimum.at(best, f_q, f_d2)
    chosen = f_d2 == best[f_q]
    winner = np.full(TH * TW, -1, np.int32)
    np.maximum.at(winner, f_q[chosen], f_src[chosen])  # exact ties: the larger source index
    hit = winner >= 0
    q = np.flatnonzero(hit)
    w = winner[q]
    offset = np.stack([q % TW - uv[..., 0].ravel()[w], q // TW - uv[..., 1].ravel()[w]], -1)
    jinv = inverse_jacobian(uv, smooth_x, smooth_y, at=w)
    correction = np.einsum("nij,nj->ni", jinv, offset)
    norm = np.sqrt((correction ** 2).sum(-1, keepdims=True))
    correction *= np.minimum(1.0, MAX_CORRECTION / np.maximum(norm, 1e-12))
    source_uv = np.full((TH * TW, 2), np.nan, np.float32)
    source_uv[q, 0] = w % W + correction[:, 0]
    source_uv[q, 1] = w // W + correction[:, 1]
    depth = np.zeros(TH * TW, np.float32)
    depth[q] = z_all.ravel()[w]
    rx, ry = np.rint(x).astype(np.int32), np.rint(y).astype(np.int32)
    inside = (rx >= 0) & (rx < TW) & (ry >= 0) & (ry < TH)
    seen = np.zeros(len(src), bool)
    seen[inside] = z[inside] <= zmin[(ry * np.int32(TW) + rx)[inside]] * (1 + tol[inside])
    visible = np.zeros(H * W, bool)
    visible[src] = seen
    return Splat(source_uv.reshape(TH, TW, 2), depth.reshape(TH, TW), hit.reshape(TH, TW), visible.reshape(H, W))


def sample_image(image: np.ndarray, source_uv: np.ndarray) -> np.ndarray:
    """(H, W, C) ``image`` sampled bicubically at ``source_uv`` (H', W', 2); holes (NaN) give 0."""
    holes = ~np.isfinite(source_uv).all(-1)
    maps = np.where(holes[..., None], -10.0, source_uv).astype(np.float32)
    out = cv2.remap(image, maps[..., 0], maps[..., 1], cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
    out[holes] = 0
    return out


def render_view(image: np.ndarray, view: Splat, inpaint_radius: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """The target image of a splat: (H, W, 3) uint8 with its holes filled by OpenCV's Telea
    inpainting, and the (H, W) mask of the inpainted pixels."""
    rendered = sample_image(image, view.source_uv)
    holes = ~view.hit
    if holes.any():
        rendered = cv2.inpaint(np.ascontiguousarray(rendered), holes.astype(np.uint8), inpaint_radius,
                               cv2.INPAINT_TELEA)
    return rendered, holes
