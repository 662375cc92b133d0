"""Correlation pyramid: direct dot products, bilinear lookup, zero padding, channel order."""

import pytest
import torch
import torch.nn.functional as F

from models_src.geometry.corr import REFERENCE_SCALE, CorrPyramid

HEIGHT, WIDTH, DIM = 8, 12, 6


def _features(seed: int):
    gen = torch.Generator().manual_seed(seed)
    return (torch.randn(1, DIM, HEIGHT, WIDTH, generator=gen, dtype=torch.float64),
            torch.randn(1, DIM, HEIGHT, WIDTH, generator=gen, dtype=torch.float64))


def _direct(f1, f2, pixel, level, x, y):
    """Level-``level`` correlation of frame-1 ``pixel`` at integer frame-2 cell (x, y),
    from dot products averaged over the 2^l x 2^l block; 0 outside the level grid."""
    s = 2**level
    if not (0 <= x < WIDTH // s and 0 <= y < HEIGHT // s):
        return 0.0
    block = f2[0, :, y * s:(y + 1) * s, x * s:(x + 1) * s]
    return float((f1[0, :, pixel[0], pixel[1]][:, None, None] * block).sum(0).mean() * REFERENCE_SCALE)


def _bilinear_direct(f1, f2, pixel, level, x, y):
    x0, y0 = int(torch.floor(torch.tensor(x))), int(torch.floor(torch.tensor(y)))
    ax, ay = x - x0, y - y0
    return ((1 - ax) * (1 - ay) * _direct(f1, f2, pixel, level, x0, y0)
            + ax * (1 - ay) * _direct(f1, f2, pixel, level, x0 + 1, y0)
            + (1 - ax) * ay * _direct(f1, f2, pixel, level, x0, y0 + 1)
            + ax * ay * _direct(f1, f2, pixel, level, x0 + 1, y0 + 1))


def test_golden_constant_features():
    # All-ones 32-d features: every in-bounds entry is 32 / 16 = 2 at every level.
    ones = torch.ones(1, 32, HEIGHT, WIDTH)
    coords = torch.zeros(1, HEIGHT, WIDTH, 2)
    coords[..., 0], coords[..., 1] = 5.0, 4.0
    out = CorrPyramid(ones, ones)(coords)
    assert out.shape == (1, 4 * 49, HEIGHT, WIDTH)
    torch.testing.assert_close(out[0, 24], torch.full((HEIGHT, WIDTH), 2.0))  # level 0, offset (0, 0)


@pytest.mark.parametrize("query", [
    ((2, 3), (3.0, 2.0)),      # integer, inside
    ((5, 7), (6.25, 4.6)),     # sub-pixel
    ((0, 0), (-2.5, 1.3)),     # window partly left of the grid
    ((7, 11), (13.7, 9.2)),    # window partly past the bottom-right corner
    ((4, 4), (40.0, -30.0)),   # window entirely outside: all zeros
], ids=["integer", "subpixel", "left_edge", "corner", "outside"])
@pytest.mark.parametrize("level", [0, 1, 2, 3])
def test_lookup_matches_direct_dot_products(query, level):
    (row, col), (x, y) = query
    f1, f2 = _features(seed=level)
    coords = torch.zeros(1, HEIGHT, WIDTH, 2, dtype=torch.float64)
    coords[0, row, col] = torch.tensor([x, y], dtype=torch.float64)
    out = CorrPyramid(f1, f2)(coords)[0, :, row, col]
    s = 2**level
    for dx in range(-3, 4):
        for dy in range(-3, 4):
            channel = level * 49 + (dx + 3) * 7 + (dy + 3)  # x outer, y inner
            expected = _bilinear_direct(f1, f2, (row, col), level, x / s + dx, y / s + dy)
            assert abs(float(out[channel]) - expected) < 1e-12, (dx, dy)


def test_equals_grid_sample_align_corners_zeros():
    f1, f2 = _features(seed=7)
    gen = torch.Generator().manual_seed(8)
    coords = torch.rand(1, HEIGHT, WIDTH, 2, generator=gen, dtype=torch.float64) * 16 - 2
    out = CorrPyramid(f1, f2, levels=2)(coords)
    volume = torch.einsum("bchw,bcij->bhwij", f1, f2).reshape(HEIGHT * WIDTH, 1, HEIGHT, WIDTH) * REFERENCE_SCALE
    delta = torch.arange(-3, 4, dtype=torch.float64)
    offsets = torch.stack(torch.meshgrid(delta, delta, indexing="ij"), -1)  # [dx, dy] -> (dx, dy)
    for level in range(2):
        vol = F.avg_pool2d(volume, 2) if level else volume
        h, w = vol.shape[-2:]
        pos = coords.reshape(-1, 1, 1, 2) / 2**level + offsets
        grid = torch.stack([2 * pos[..., 0] / (w - 1) - 1, 2 * pos[..., 1] / (h - 1) - 1], -1)
        ref = F.grid_sample(vol, grid, align_corners=True, padding_mode="zeros").reshape(HEIGHT, WIDTH, 49)
        torch.testing.assert_close(out[0, level * 49:(level + 1) * 49], ref.permute(2, 0, 1))


def test_scale_is_a_parameter():
    f1, f2 = _features(seed=9)
    coords = torch.rand(1, HEIGHT, WIDTH, 2, dtype=torch.float64) * 10
    base = CorrPyramid(f1, f2)(coords)
    torch.testing.assert_close(CorrPyramid(f1, f2, scale=DIM**-0.5)(coords), base * 16 * DIM**-0.5)


def test_gradients_reach_coordinates_and_features():
    f1, f2 = (f.float().requires_grad_() for f in _features(seed=10))
    coords = (torch.rand(1, HEIGHT, WIDTH, 2) * 10).requires_grad_()
    CorrPyramid(f1, f2)(coords).square().sum().backward()
    assert all(torch.isfinite(t.grad).all() and t.grad.abs().sum() > 0 for t in (f1, f2, coords))


def _per_level_reference(f1, f2, coords, levels=4, radius=3):
    """The lookup as it was written before the levels shared one table: one gather and one
    blend per level (the model's outputs must not change by a bit)."""
    batch, dim, height, width = f1.shape
    volume = (torch.matmul(f1.reshape(batch, dim, -1).transpose(1, 2), f2.reshape(batch, dim, -1))
              * REFERENCE_SCALE).reshape(batch * height * width, 1, height, width)
    maps = [volume]
    for _ in range(levels - 1):
        maps.append(F.avg_pool2d(maps[-1], 2, stride=2))
    flat = coords.reshape(-1, 2)
    side = 2 * radius + 2
    out = []
    for level, vol in enumerate(maps):
        h, w = vol.shape[-2:]
        c = flat / 2**level
        base = torch.floor(c)
        frac = c - base
        offsets = torch.arange(side, dtype=c.dtype) - radius
        xs, ys = base[:, 0:1] + offsets, base[:, 1:2] + offsets
        inside = ((xs >= 0) & (xs <= w - 1))[:, :, None] & ((ys >= 0) & (ys <= h - 1))[:, None, :]
        idx = ys.clamp(0, h - 1)[:, None, :] * w + xs.clamp(0, w - 1)[:, :, None]
        win = torch.gather(vol.reshape(-1, h * w), 1, idx.reshape(-1, side * side).long())
        win = win.reshape(-1, side, side) * inside.to(win.dtype)
        fx, fy = frac[:, 0, None, None], frac[:, 1, None, None]
        out.append(((1 - fx) * (1 - fy) * win[:, :-1, :-1] + fx * (1 - fy) * win[:, 1:, :-1]
                    + (1 - fx) * fy * win[:, :-1, 1:] + fx * fy * win[:, 1:, 1:]).reshape(-1, (side - 1) ** 2))
    return torch.cat(out, -1).reshape(batch, height, width, -1).permute(0, 3, 1, 2)


@pytest.mark.parametrize("shape", [(1, 15, 50), (2, 12, 40), (1, 8, 8)], ids=["model", "batch2", "one_cell_top"])
def test_one_table_for_all_levels_is_bit_for_bit_the_per_level_lookup(shape):
    # Odd sizes (15 x 50 is the compact model's 1/8 grid: levels 15x50, 7x25, 3x12, 1x6) and
    # centres in, at the edge of, and outside every level.
    batch, height, width = shape
    gen = torch.Generator().manual_seed(11)
    f1, f2 = (torch.randn(batch, 16, height, width, generator=gen) for _ in range(2))
    coords = torch.rand(batch, height, width, 2, generator=gen) * torch.tensor([width + 12.0, height + 12.0]) - 6
    coords[0, 0, 0] = torch.tensor([0.0, 0.0])
    coords[0, -1, -1] = torch.tensor([width - 1.0, height - 1.0])
    pyramid = CorrPyramid(f1, f2)
    assert pyramid.sizes[0] == (height, width) and len(pyramid.sizes) == 4
    assert torch.equal(pyramid(coords), _per_level_reference(f1, f2, coords))
