"""All-pairs correlation pyramid with a windowed bilinear lookup (RAFT-3D ``blocks/corr.py``).

The volume is ``<f1_i, f2_j> * scale`` for all pixel pairs; RAFT-3D divides *each* feature
map by 4, so ``scale = 1/16`` whatever the feature width (RAFT's 2-D model uses
``1/sqrt(C)`` instead; 1/16 equals that only for C = 256, not for its 128-d features).
Level ``l`` average-pools the frame-2 axes ``l`` times by 2 (floor for odd sizes).

Lookup (lietorch ``corr_index_kernel.cu``): around ``c / 2^l`` the ``(2r+1)^2`` offsets
``(dx, dy)`` in ``-r..r`` are sampled bilinearly with zero padding; channel
``level * (2r+1)^2 + (dx + r) * (2r+1) + (dy + r)`` (x outer, y inner), levels in order.
This equals ``grid_sample(align_corners=True, padding_mode='zeros')`` but is done as a
Gather of the ``(2r+2)^2`` integer window blended with the four shared bilinear weights,
which needs no GridSample op and stays correct on levels only one cell wide.
"""

import torch
import torch.nn.functional as F

#: RAFT-3D's correlation scale: (fmap1 / 4) . (fmap2 / 4).
REFERENCE_SCALE = 1.0 / 16.0


class CorrPyramid:
    """Correlation pyramid of two feature maps, looked up at frame-2 coordinates.

    The levels are kept as one table, each query's maps of every level side by side, so that
    one lookup gathers the windows of all levels at once (one Gather and one blend per call,
    not one per level: about a quarter of the graph nodes of a refinement iteration).

    Args:
        fmap1: ``(B, C, h, w)`` frame-1 features.
        fmap2: ``(B, C, h, w)`` frame-2 features.
        levels: pyramid levels.
        radius: lookup radius ``r``; ``(2r+1)^2`` channels per level.
        scale: factor on the dot products (RAFT-3D: 1/16 for any ``C``).
    """

    def __init__(self, fmap1: torch.Tensor, fmap2: torch.Tensor, levels: int = 4, radius: int = 3,
                 scale: float = REFERENCE_SCALE):
        batch, dim, height, width = fmap1.shape
        self.radius = radius
        self.shape = (batch, height, width)
        corr = torch.matmul(fmap1.reshape(batch, dim, height * width).transpose(1, 2),
                            fmap2.reshape(batch, dim, height * width)) * scale
        maps = [corr.reshape(batch * height * width, 1, height, width)]
        for _ in range(levels - 1):
            maps.append(F.avg_pool2d(maps[-1], 2, stride=2))
        #: ``(height, width)`` of each level (floor halving, as the pooling does).
        self.sizes = tuple(tuple(m.shape[-2:]) for m in maps)
        #: ``(B h w, sum of the levels' h_l w_l)``: row ``i`` is query ``i``'s maps, level by level.
        self.table = torch.cat([m.reshape(batch * height * width, -1) for m in maps], 1)

    def __call__(self, coords: torch.Tensor) -> torch.Tensor:
        """Look up the pyramid.

        Args:
            coords: ``(B, h, w, 2)`` ``(x, y)`` frame-2 positions of the frame-1 pixels, in
                pixels of the level-0 (1/8-resolution) grid.

        Returns:
            ``(B, levels * (2r+1)^2, h, w)``.
        """
        batch, height, width = self.shape
        flat = coords.reshape(batch * height * width, 1, 2)
        corr = _lookup(self.table, self.sizes, flat, self.radius).reshape(batch, height, width, -1)
        return corr.permute(0, 3, 1, 2)


def _lookup(table: torch.Tensor, sizes: tuple[tuple[int, int], ...], coords: torch.Tensor,
            radius: int) -> torch.Tensor:
    """Bilinear ``(2r+1)^2`` window of each row's own map at every level, zero outside.

    Args:
        table: ``(M, sum h_l w_l)`` each query's maps, level ``l`` of ``sizes[l]`` at
            columns from ``sum_{k<l} h_k w_k`` on.
        sizes: ``(h_l, w_l)`` per level.
        coords: ``(M, 1, 2)`` ``(x, y)`` query centres in pixels of level 0; level ``l``
            reads them divided by ``2^l``.

    Returns:
        ``(M, levels * (2r+1)^2)``, level-major, then x outer and y inner.
    """
    side = 2 * radius + 2
    options = {"dtype": coords.dtype, "device": coords.device}
    starts = [0]
    for h, w in sizes[:-1]:
        starts.append(starts[-1] + h * w)
    heights = torch.tensor([h for h, _ in sizes], **options)[:, None]  # (L, 1)
    widths = torch.tensor([w for _, w in sizes], **options)[:, None]
    start = torch.tensor(starts, **options)[:, None, None]  # (L, 1, 1)
    step = torch.tensor([2.0**level for level in range(len(sizes))], **options)[:, None]
    offsets = torch.arange(side, **options) - radius
    level_coords = coords / step  # (M, L, 2)
    base = torch.floor(level_coords)
    frac = level_coords - base
    xs = base[..., 0:1] + offsets  # (M, L, side)
    ys = base[..., 1:2] + offsets
    inside = (((xs >= 0) & (xs <= widths - 1))[..., :, None] & ((ys >= 0) & (ys <= heights - 1))[..., None, :])
    zero = torch.zeros((), **options)
    column = torch.minimum(torch.maximum(xs, zero), widths - 1)
    row = torch.minimum(torch.maximum(ys, zero), heights - 1)
    index = start + (row[..., None, :] * widths[..., None] + column[..., :, None])  # (M, L, x, y)
    levels = len(sizes)
    window = torch.gather(table, 1, index.reshape(-1, levels * side * side).long())
    window = window.reshape(-1, levels, side, side) * inside.to(window.dtype)
    fx, fy = frac[..., 0, None, None], frac[..., 1, None, None]
    blended = ((1 - fx) * (1 - fy) * window[..., :-1, :-1] + fx * (1 - fy) * window[..., 1:, :-1]
               + (1 - fx) * fy * window[..., :-1, 1:] + fx * fy * window[..., 1:, 1:])
    return blended.reshape(-1, levels * (side - 1) * (side - 1))
