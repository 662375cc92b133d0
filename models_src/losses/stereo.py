"""L_d: the stereo image-synthesis loss of SDFA-Net, which fixes the metric scale of depth.

The depth network gives, for every left pixel, a probability ``p_k`` over K disparity bins
``d_k`` (pixels of the working resolution). The left view is synthesised from the right one
by warping the right image with every bin and blending with the probabilities,

    I_l_hat = sum_k p_k w(I_r, d_k),     w(I_r, d)(x, y) = I_r(x - d, y),

and compared with the left image by L1 (weight 1 in SDFA-Net). This is the backward
(left-grid) form: it is defined on the grid the depth is used on and works with full-image
warping (``offset`` samples the uncropped right image). SDFA/FAL-Net's own form shifts the
volume into the right view and synthesises the right image; the backward form needs no
forward shifts of a 49-channel volume. Bins whose match leaves the right image read black,
which pushes the probability of those left pixels towards bins that stay inside the image.

Also the SDFA disparity smoothness: first- plus second-order edge-aware smoothness of the
disparity divided by its mean (monodepth2's normalisation), 0.0008 on the raw (teacher)
output and 0.0016 on the fine (distilled) output in SDFA-Net.

Left out: SDFA's VGG19 perceptual term (0.01 on three levels) needs ImageNet VGG weights, which
cannot be downloaded here; the self-distillation term belongs to stage 2 of SDFA and needs its
SelfOccluMask; neither is part of EMR-MSF's stated losses.
"""

from __future__ import annotations

import torch

from models_src.losses.smoothness import (
    EDGE_BETA,
    mean_normalised,
    smoothness_first_order,
    smoothness_second_order,
)
from models_src.geometry.sampling import pixel_grid, sample


def synthesise_left(
    right: torch.Tensor, prob: torch.Tensor, bins: torch.Tensor, offset: torch.Tensor | None = None
) -> torch.Tensor:
    """``sum_k p_k w(I_r, d_k)``: the left view blended from right images shifted by every bin.

    With whole-pixel crop offsets of a crop inside ``right`` (every training crop), the
    shifted images are 1-D blends of two whole-pixel shifts of the right image with weights
    fixed per bin (:func:`_synthesise_row_shifts`, which never forms the ``(B, C, K, h, w)``
    stack); otherwise all bins go through one bilinear ``grid_sample``
    (:func:`synthesise_left_sampled`). Both give the same values and gradients.

    Args:
        right: (B, C, H, W) right image; with ``offset`` the uncropped right image (IVS),
            else on the grid of ``prob``. It receives no gradient.
        prob: (B, K, h, w) bin probabilities of the left view (sum to 1 over K).
        bins: (K,) disparities in pixels of the working resolution.
        offset: (B, 2) crop offset (x0, y0) of the left crop inside ``right``, or None.

    Returns:
        (B, C, h, w) synthesised left image (zeros where every bin leaves the image).
    """
    if prob.ndim != 4 or bins.shape != (prob.shape[1],):
        raise ValueError(f"need prob (B, K, h, w) and bins (K,), got {tuple(prob.shape)}, {tuple(bins.shape)}")
    batch, _, height, width = prob.shape
    if offset is None:
        offset = torch.zeros(batch, 2, dtype=prob.dtype, device=prob.device)
    if _crop_inside_on_whole_pixels(right, prob, bins, offset) and not right.requires_grad:
        return _synthesise_row_shifts(right, prob, bins, offset)
    return synthesise_left_sampled(right, prob, bins, offset)


def _crop_inside_on_whole_pixels(right: torch.Tensor, prob: torch.Tensor, bins: torch.Tensor,
                                 offset: torch.Tensor) -> bool:
    """Whole-pixel offsets, the crop inside ``right`` and no negative bin: the shift path applies."""
    if not torch.equal(offset, offset.round()) or float(bins.min()) < 0:
        return False
    height, width = prob.shape[2:]
    x0, y0 = offset[:, 0], offset[:, 1]
    return (int(x0.min()) >= 0 and int(x0.max()) + width <= right.shape[3]
            and int(y0.min()) >= 0 and int(y0.max()) + height <= right.shape[2])


def synthesise_left_sampled(right: torch.Tensor, prob: torch.Tensor, bins: torch.Tensor,
                            offset: torch.Tensor) -> torch.Tensor:
    """:func:`synthesise_left` by one ``grid_sample`` of all K shifted grids (any offset)."""
    batch, num_bins, height, width = prob.shape
    # One grid_sample for all bins: the K shifted grids are stacked along the output height.
    shift = torch.zeros(num_bins, 2, dtype=prob.dtype, device=prob.device)
    shift[:, 0] = -bins.to(prob.dtype)
    coords = pixel_grid(height, width, prob)[:, :, None] + offset.to(prob.dtype)[:, :, None, None, None]
    coords = coords + shift.T[None, :, :, None, None]  # (B, 2, K, h, w)
    shifted, _ = sample(right, coords.reshape(batch, 2, num_bins * height, width))
    shifted = shifted.reshape(batch, right.shape[1], num_bins, height, width)
    return (prob[:, None] * shifted).sum(dim=2)


def _synthesise_row_shifts(right: torch.Tensor, prob: torch.Tensor, bins: torch.Tensor,
                           offset: torch.Tensor) -> torch.Tensor:
    """:func:`synthesise_left` for whole-pixel offsets of a crop inside ``right``.

    Crop pixel x of bin k samples the right row at ``x + x0 - d_k``; with ``s = floor(-d_k)``
    and ``f = -d_k - s`` that is ``(1 - f) R[x + x0 + s] + f R[x + x0 + s + 1]``, each tap zero
    outside the image: exactly bilinear sampling with zero padding, with the same ``f`` for
    every pixel of the bin. The right rows of each crop are cut out once, zero-padded, and the
    bins are blended slice by slice (:class:`_BlendShifts`).
    """
    batch, _, height, width = prob.shape
    shift = -bins.to(torch.float64)
    whole = torch.floor(shift)
    frac = (shift - whole).tolist()
    whole = whole.long().tolist()
    pad_left = max(0, -min(whole))
    pad_right = 2  # the crop lies inside: a tap reaches at most one column past its right edge
    x0 = offset[:, 0].long().tolist()
    y0 = offset[:, 1].long().tolist()
    padded = torch.nn.functional.pad(right, (pad_left, pad_right))
    # rows[b] covers full-image columns x0 - pad_left .. x0 + width + 1 of the crop's rows.
    rows = torch.stack([padded[b, :, y0[b]:y0[b] + height, x0[b]:x0[b] + pad_left + width + 2]
                        for b in range(batch)])
    starts = [pad_left + s for s in whole]
    return _BlendShifts.apply(prob, rows.to(prob.dtype), starts, frac)


class _BlendShifts(torch.autograd.Function):
    """``out = sum_k p_k ((1 - f_k) rows[.., a_k : a_k + w] + f_k rows[.., a_k + 1 : a_k + 1 + w])``.

    Gradient for ``p`` only (the image is data); backward recomputes the slices instead of
    storing a K-fold stack of shifted images.
    """

    @staticmethod
    def forward(ctx, prob, rows, starts, frac):
        width = prob.shape[3]
        out = prob.new_zeros(rows.shape[0], rows.shape[1], prob.shape[2], width)
        for k, (a, f) in enumerate(zip(starts, frac)):
            p = prob[:, k:k + 1]
            out.addcmul_(rows[..., a:a + width], p, value=1.0 - f)
            if f:
                out.addcmul_(rows[..., a + 1:a + 1 + width], p, value=f)
        ctx.save_for_backward(rows)
        ctx.starts, ctx.frac, ctx.width = starts, frac, width
        return out

    @staticmethod
    def backward(ctx, grad):
        (rows,) = ctx.saved_tensors
        width = ctx.width
        cache: dict[int, torch.Tensor] = {}

        def correlate(a: int) -> torch.Tensor:  # sum_c grad * rows[.., a : a + w], (B, h, w)
            if a not in cache:
                cache[a] = (grad * rows[..., a:a + width]).sum(1)
            return cache[a]

        grad_prob = torch.stack([(1.0 - f) * correlate(a) + (f * correlate(a + 1) if f else 0.0)
                                 for a, f in zip(ctx.starts, ctx.frac)], 1)
        return grad_prob, None, None, None


def stereo_photometric(
    left: torch.Tensor,
    right: torch.Tensor,
    prob: torch.Tensor,
    bins: torch.Tensor,
    offset: torch.Tensor | None = None,
    has_stereo: torch.Tensor | None = None,
) -> torch.Tensor:
    """L1 between the left crop and its synthesis, averaged over the samples that have stereo.

    Args:
        left: (B, 3, h, w) left crop (the network input).
        right, prob, bins, offset: see :func:`synthesise_left`.
        has_stereo: (B,) bool/0-1, False for monocular samples (they contribute nothing),
            or None when all samples are stereo.

    Returns:
        scalar: mean over channels and pixels, then over the stereo samples (0 if none).
    """
    error = (synthesise_left(right, prob, bins, offset) - left).abs().flatten(1).mean(1)
    if has_stereo is None:
        return error.mean()
    flag = has_stereo.to(error.dtype)
    return (flag * error).sum() / flag.sum().clamp(min=1)


def disparity_smoothness(disparity: torch.Tensor, image: torch.Tensor, beta: float = EDGE_BETA) -> torch.Tensor:
    """SDFA's disparity smoothness: first + second order, on the mean-normalised disparity.

    Args:
        disparity: (B, 1, h, w) pixels (positive).
        image: (B, 3, h, w) the left crop.
    """
    normalised = mean_normalised(disparity)
    return smoothness_first_order(normalised, image, beta) + smoothness_second_order(normalised, image, beta)
