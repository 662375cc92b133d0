"""Photometric error: SSIM distance and the EMR-MSF ``pe`` mix of SSIM and L1.

The SSIM follows the self-mono-sf / RAFT-MSF reference: local statistics from a 3x3 average
pool without padding, ``C1 = 0.01^2``, ``C2 = 0.03^2``, the distance ``(1 - SSIM) / 2`` clamped
to [0, 1], then zero-padded by one pixel back to the input size (so the one-pixel border has
zero SSIM distance). ``padding="reflect"`` instead reflect-pads the images by one pixel before
pooling, as SDFA-Net and monodepth2 do.

``pe(a, b, alpha) = alpha / 2 (1 - SSIM) + (1 - alpha) |a - b| = alpha d_ssim + (1 - alpha) L1``
is the EMR-MSF paper's formula; its default ``alpha = 0.15`` weights the SSIM distance by 0.15
and L1 by 0.85. The usual "0.85 SSIM + 0.15 L1" of monodepth2 and self-mono-sf
(``0.85 (1 - SSIM) / 2 + 0.15 L1``) is ``alpha = 0.85`` in this same function.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

#: SSIM stabilisers for images in [0, 1].
SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2
PADDINGS = ("zeros", "reflect")


def _check_pair(a: torch.Tensor, b: torch.Tensor) -> None:
    if a.ndim != 4 or a.shape != b.shape:
        raise ValueError(f"images must both be (B, C, H, W) of one shape, got {tuple(a.shape)} and {tuple(b.shape)}")


def box3(x: torch.Tensor) -> torch.Tensor:
    """3x3 mean without padding, ``(B, C, H, W) -> (B, C, H - 2, W - 2)``.

    ``F.avg_pool2d(x, 3, 1)`` as two separable sums of shifted slices: the same values, about
    3x faster forward and backward on the CPU than the pooling kernel at training sizes.
    """
    rows = x[..., :, :-2] + x[..., :, 1:-1] + x[..., :, 2:]
    return (rows[..., :-2, :] + rows[..., 1:-1, :] + rows[..., 2:, :]) * (1.0 / 9.0)


def ssim_distance(a: torch.Tensor, b: torch.Tensor, padding: str = "zeros") -> torch.Tensor:
    """Per-pixel, per-channel SSIM distance ``clamp((1 - SSIM) / 2, 0, 1)``.

    Args:
        a, b: (B, C, H, W) images, values in [0, 1].
        padding: "zeros" (reference: pool without padding, zero-pad the result by 1) or
            "reflect" (reflect-pad the images by 1 before pooling).

    Returns:
        (B, C, H, W) distance in [0, 1]; 0 where a == b.
    """
    _check_pair(a, b)
    if padding not in PADDINGS:
        raise ValueError(f"padding must be one of {PADDINGS}, got {padding!r}")
    if padding == "reflect":
        a, b = F.pad(a, (1, 1, 1, 1), mode="reflect"), F.pad(b, (1, 1, 1, 1), mode="reflect")
    mu_a, mu_b = box3(a), box3(b)
    var_a = box3(a * a) - mu_a**2
    var_b = box3(b * b) - mu_b**2
    cov = box3(a * b) - mu_a * mu_b
    numerator = (2 * mu_a * mu_b + SSIM_C1) * (2 * cov + SSIM_C2)
    denominator = (mu_a**2 + mu_b**2 + SSIM_C1) * (var_a + var_b + SSIM_C2)
    distance = torch.clamp((1 - numerator / denominator) / 2, 0, 1)
    return F.pad(distance, (1, 1, 1, 1)) if padding == "zeros" else distance


def pe(a: torch.Tensor, b: torch.Tensor, alpha: float = 0.15, padding: str = "zeros") -> torch.Tensor:
    """Photometric error map ``alpha/2 (1 - SSIM) + (1 - alpha) |a - b|``, mean over channels.

    Args:
        a, b: (B, C, H, W) images in [0, 1] (target and warped source).
        alpha: SSIM weight of the paper's formula (0.15 paper; 0.85 = the monodepth2 mix).
        padding: SSIM padding, see :func:`ssim_distance`.

    Returns:
        (B, 1, H, W) error, >= 0, exactly 0 where a == b.
    """
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must lie in [0, 1], got {alpha}")
    _check_pair(a, b)
    l1 = (a - b).abs().mean(dim=1, keepdim=True)
    ssim = ssim_distance(a, b, padding).mean(dim=1, keepdim=True)
    return alpha * ssim + (1 - alpha) * l1
