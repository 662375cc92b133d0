"""Camera-height scale term: metric scale for monocular frames from a known camera height.

A monocular video fixes depth only up to one scale. When the camera's height above the road is
known (KITTI's cameras: 1.65 m; nuScenes' front camera: about 1.51 m), the road seen in the
bottom middle of the image fixes it: a road point at image row v with depth Z lies
``Y = (v - cy) Z / fy`` below the camera (camera Y points down), and for a level camera on a
flat road Y is the camera height h. The term is, per sample with a known height,

    L_h = | trimmed_mean(log Y over the region) - log h |

over the bottom ``rows`` fraction of the image's rows and the middle ``cols`` fraction of its
columns, the pixels below the principal point only (``v > cy``). The trimmed mean keeps the
middle half of the sorted values, so that a car or kerb in the region moves it little, and it
passes gradient to every kept pixel (a median would pass it to one). In log space the term
is scale-invariant in its gradient: a depth map off by a factor s costs ``|log s|``.

Samples whose height is 0 (unknown, e.g. the synthetic stereo data) do not count; a batch
with none gives 0 (with a graph, so that every rank's backward sees the same parameters).
"""

from __future__ import annotations

import torch

#: Default region: the bottom 1/8 of the rows and the middle half of the columns.
ROWS = 0.125
COLS = 0.5
#: Fraction of the sorted log-heights dropped at each end.
TRIM = 0.25


def region_log_heights(depth: torch.Tensor, intrinsics: torch.Tensor, rows: float = ROWS,
                       cols: float = COLS) -> tuple[torch.Tensor, torch.Tensor]:
    """``log Y`` of the region's pixels, (B, n), and whether each lies below cy, (B, n).

    Args:
        depth: (B, h, w) metres. intrinsics: (B, 4) fx, fy, cx, cy of that image.
    """
    _, height, width = depth.shape
    r0 = height - max(1, round(rows * height))
    c_count = max(1, round(cols * width))
    c0 = (width - c_count) // 2
    patch = depth[:, r0:, c0:c0 + c_count]
    v = torch.arange(r0, height, dtype=depth.dtype, device=depth.device)
    below = v[None, :] - intrinsics[:, 3:4]  # (B, rows)
    y = below[:, :, None] * patch / intrinsics[:, 1, None, None]
    valid = (below[:, :, None] > 0).expand_as(patch)
    return torch.log(y.clamp_min(1e-6)).flatten(1), valid.flatten(1)


def trimmed_mean(values: torch.Tensor, valid: torch.Tensor, trim: float = TRIM) -> torch.Tensor:
    """Per row of ``values`` (B, n), the mean of the valid entries between the ``trim`` and
    ``1 - trim`` quantiles (by rank); NaN-free: a row with no valid entry gives 0."""
    big = torch.finfo(values.dtype).max
    ordered, _ = torch.sort(torch.where(valid, values, torch.full_like(values, big)), dim=1)
    count = valid.sum(dim=1)
    rank = torch.arange(values.shape[1], device=values.device)[None, :]
    low = torch.floor(trim * count)[:, None]
    high = (count[:, None] - low).clamp_min(low + 1)
    keep = (rank >= low) & (rank < high) & (rank < count[:, None])
    kept = torch.where(keep, ordered, torch.zeros_like(ordered))
    return kept.sum(dim=1) / keep.sum(dim=1).clamp_min(1)


def camera_height_loss(depth: torch.Tensor, intrinsics: torch.Tensor, camera_height: torch.Tensor,
                       rows: float = ROWS, cols: float = COLS, trim: float = TRIM) -> torch.Tensor:
    """Mean ``L_h`` over the samples with a known height (module docstring).

    Args:
        depth: (B, h, w) predicted depth in metres.
        intrinsics: (B, 4) of the depth map's image.
        camera_height: (B,) metres above the road; 0 = unknown (the sample does not count).
    """
    log_y, valid = region_log_heights(depth, intrinsics, rows, cols)
    known = (camera_height > 0) & valid.any(dim=1)
    estimate = trimmed_mean(log_y, valid, trim)
    target = torch.log(camera_height.clamp_min(1e-6))
    per_sample = torch.where(known, (estimate - target).abs(), torch.zeros_like(estimate))
    return per_sample.sum() / known.sum().clamp_min(1)
