"""The texture bank of the synthetic scenes: real crops and procedural patterns, as mip pyramids,
sampled bilinearly (trilinearly across levels) with mirrored repetition. The KITTI crops and the
patterns make the kitti look; the crops of other sources (:data:`VARIED_PHOTO_TEXTURES`) come
last in the bank, so the indices of the first ones never change, and only the varied look uses them.

Texture coordinates are in texels of the finest level, texel centres on integers. Level l is the
finest one halved l times (``cv2.resize`` INTER_AREA), so a level-0 coordinate s maps to
``(s + 0.5) / 2**l - 0.5`` there. Every texture's sides are multiples of ``2**(LEVELS - 1)``.
The bank is built deterministically (fixed seeds), once per process.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from importlib import resources

import cv2
import numpy as np

#: Mip levels of every texture.
LEVELS = 5
_ALIGN = 2 ** (LEVELS - 1)
#: Real crops shipped in ``emr_infer/assets/textures`` (see its ATTRIBUTION.md).
PHOTO_TEXTURES = ("facade_plaster", "facade_brick", "facade_dark", "facade_white", "hedge", "cobble",
                  "foliage", "foliage_autumn", "grass", "asphalt", "sidewalk", "bark")
#: Patterns generated here.
PROCEDURAL_TEXTURES = ("bricks", "fence", "paint", "glass", "tyre", "metal", "crate", "concrete",
                       "checker", "clouds")
#: More real crops (nuScenes, KITTI raw, Udacity, YouTube; see ATTRIBUTION.md), varied look only.
VARIED_PHOTO_TEXTURES = ("nusc_facade_brick", "nusc_facade_metal", "nusc_warehouse", "nusc_container",
                         "nusc_asphalt", "nusc_foliage", "kitti_facade_yellow", "kitti_facade_row",
                         "kitti_facade_stone", "kitti_shrubs", "kitti_lawn", "kitti_canopy", "udacity_dry_grass",
                         "udacity_asphalt", "udacity_tree", "youtube_facade_brick", "youtube_canopy",
                         "youtube_bike_lane")
TEXTURE_NAMES = PHOTO_TEXTURES + PROCEDURAL_TEXTURES + VARIED_PHOTO_TEXTURES
#: Brightness gains of crops taken in shadow or bright sun (the renderer shades them once more).
_PHOTO_GAIN = {"bark": 1.8, "hedge": 1.6, "facade_dark": 1.3, "foliage": 1.1, "grass": 1.3,
               "kitti_canopy": 1.5, "kitti_facade_row": 1.6, "kitti_shrubs": 1.6, "nusc_facade_brick": 1.4,
               "nusc_foliage": 1.3, "nusc_container": 1.2, "nusc_asphalt": 0.8}


@dataclass(frozen=True, eq=False)
class Texture:
    """A mip pyramid: ``levels[l]`` is (h / 2**l, w / 2**l, 3) float32 RGB in [0, 1].

    ``tiles[l]`` holds level l mirrored into a (2h + 1, 2w + 1, 3) tile, flattened to
    (-1, 3): mirrored repetition becomes a plain modulo, and the extra row and column (copies
    of the first) let bilinear sampling read the next texel without wrapping.
    """

    name: str
    levels: tuple[np.ndarray, ...]

    @functools.cached_property
    def tiles(self) -> tuple[np.ndarray, ...]:
        return tuple(_mirror_tile(level) for level in self.levels)


def _mirror_tile(img: np.ndarray) -> np.ndarray:
    top = np.concatenate([img, img[:, ::-1]], axis=1)
    tile = np.concatenate([top, top[::-1]], axis=0)
    tile = np.concatenate([tile, tile[:1]], axis=0)
    tile = np.concatenate([tile, tile[:, :1]], axis=1)
    return np.ascontiguousarray(tile, np.float32).reshape(-1, 3)


def texture_index(name: str) -> int:
    """Index of a texture in :func:`texture_bank` by name."""
    return TEXTURE_NAMES.index(name)


@functools.lru_cache(maxsize=1)
def texture_bank() -> tuple[Texture, ...]:
    """All textures, in the order of :data:`TEXTURE_NAMES`."""
    images = [_load_photo(name) for name in PHOTO_TEXTURES]
    images += [_PROCEDURAL[name](np.random.default_rng(1000 + i)) for i, name in enumerate(PROCEDURAL_TEXTURES)]
    images += [_load_photo(name) for name in VARIED_PHOTO_TEXTURES]
    return tuple(Texture(name, _pyramid(_aligned(img))) for name, img in zip(TEXTURE_NAMES, images))


def _load_photo(name: str) -> np.ndarray:
    data = (resources.files("emr_infer") / "assets" / "textures" / f"{name}.png").read_bytes()
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise RuntimeError(f"texture asset {name}.png is unreadable")
    gain = _PHOTO_GAIN.get(name, 1.0)
    return np.clip(bgr[..., ::-1].astype(np.float32) * np.float32(gain / 255.0), 0.0, 1.0)


def _aligned(img: np.ndarray) -> np.ndarray:
    """Resize so both sides are multiples of the pyramid's alignment."""
    h, w = img.shape[:2]
    size = (max(_ALIGN, round(w / _ALIGN) * _ALIGN), max(_ALIGN, round(h / _ALIGN) * _ALIGN))
    if size == (w, h):
        return np.ascontiguousarray(img, np.float32)
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA).astype(np.float32)


def _pyramid(img: np.ndarray) -> tuple[np.ndarray, ...]:
    levels = [img]
    for _ in range(LEVELS - 1):
        h, w = levels[-1].shape[:2]
        levels.append(cv2.resize(levels[-1], (w // 2, h // 2), interpolation=cv2.INTER_AREA))
    return tuple(levels)


def _bilinear(texture: Texture, level: int, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear sample of one level at its float texel coordinates (N,), mirrored -> (N, 3)."""
    h, w = texture.levels[level].shape[:2]
    x, y = np.nan_to_num(x, nan=0.0), np.nan_to_num(y, nan=0.0)
    # Position in the mirrored tile. float32 rounding of x / 2w can land one tile off (a tiny
    # negative or >= 2w remainder), so the remainder is clipped into the tile; values already
    # inside are unchanged.
    xm = np.clip(x - np.float32(2 * w) * np.floor(x * np.float32(0.5 / w)), 0, np.float32(2 * w))
    ym = np.clip(y - np.float32(2 * h) * np.floor(y * np.float32(0.5 / h)), 0, np.float32(2 * h))
    x0, y0 = np.floor(xm), np.floor(ym)
    fx, fy = (xm - x0)[:, None], (ym - y0)[:, None]
    stride = 2 * w + 1
    base = np.minimum(y0, 2 * h - 1).astype(np.int32) * stride + np.minimum(x0, 2 * w - 1).astype(np.int32)
    flat = texture.tiles[level]
    top = np.take(flat, base, axis=0)
    top += fx * (np.take(flat, base + 1, axis=0) - top)
    bottom = np.take(flat, base + stride, axis=0)
    bottom += fx * (np.take(flat, base + stride + 1, axis=0) - bottom)
    return top + fy * (bottom - top)


def sample(texture: Texture, s: np.ndarray, t: np.ndarray, lod: np.ndarray) -> np.ndarray:
    """Trilinear sample of a texture.

    Args:
        texture: the pyramid.
        s, t: (N,) level-0 texel coordinates (column, row), any real values (mirrored repeat).
        lod: (N,) level of detail, log2 of the pixel footprint in level-0 texels.

    Returns:
        (N, 3) float32 RGB.
    """
    s, t = np.asarray(s, np.float32), np.asarray(t, np.float32)
    top = len(texture.levels) - 1
    lod = np.clip(np.nan_to_num(np.asarray(lod, np.float32), nan=0.0), 0.0, top)
    base = np.minimum(np.floor(lod), top - 1).astype(np.int64)
    frac = (lod - base)[:, None]
    out = np.empty((len(s), 3), np.float32)
    finest = lod <= 0  # magnified: the finest level alone
    if finest.any():
        out[finest] = _bilinear_level(texture, 0, s[finest], t[finest])
    base[finest] = -1
    for level in np.flatnonzero(np.bincount(base[~finest], minlength=top)):
        sel = np.flatnonzero(base == level)
        finer = _bilinear_level(texture, int(level), s[sel], t[sel])
        coarser = _bilinear_level(texture, int(level) + 1, s[sel], t[sel])
        out[sel] = finer + frac[sel] * (coarser - finer)
    return out


def _bilinear_level(texture: Texture, level: int, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    k = np.float32(0.5 ** level)
    half = np.float32(0.5)
    return _bilinear(texture, level, (s + half) * k - half, (t + half) * k - half)


# ---- procedural patterns (each takes a Generator and returns float32 (h, w, 3) in [0, 1]) ----

def _fbm(rng: np.random.Generator, h: int, w: int, cells: tuple[int, ...] = (4, 8, 16, 32)) -> np.ndarray:
    """Fractal value noise (h, w) in about [-1, 1]: smooth random grids of several sizes."""
    out = np.zeros((h, w), np.float32)
    for k, c in enumerate(cells):
        grid = rng.uniform(-1, 1, (c + 1, c + 1)).astype(np.float32)
        out += cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC) * 0.6 ** k
    return out / 1.6


def _colour(base: tuple[float, float, float], shade: np.ndarray) -> np.ndarray:
    return np.clip(np.asarray(base, np.float32)[None, None] * shade[..., None], 0, 1).astype(np.float32)


def _bricks(rng: np.random.Generator) -> np.ndarray:
    h, w, bh, bw = 128, 128, 10, 24
    y, x = np.mgrid[0:h, 0:w]
    row = y // bh
    xs = x + (row % 2) * (bw // 2)
    mortar = (y % bh < 2) | (xs % bw < 2)
    brick_id = row * 16 + xs // bw
    per_brick = rng.uniform(0.75, 1.15, brick_id.max() + 1)[brick_id]
    img = _colour((0.62, 0.33, 0.24), per_brick * (1 + 0.15 * _fbm(rng, h, w)))
    img[mortar] = _colour((0.75, 0.72, 0.66), 1 + 0.1 * _fbm(rng, h, w))[mortar]
    return img


def _fence(rng: np.random.Generator) -> np.ndarray:
    h, w = 64, 64
    x = np.arange(w)[None, :].repeat(h, 0)
    shade = np.where(x % 8 < 6, 1.0, 0.45) * (1 + 0.2 * _fbm(rng, h, w))
    return _colour((0.55, 0.45, 0.33), shade)


def _paint(rng: np.random.Generator) -> np.ndarray:
    h, w = 64, 64
    return _colour((0.85, 0.85, 0.85), 1 + 0.12 * _fbm(rng, h, w) + 0.05 * rng.standard_normal((h, w)))


def _glass(rng: np.random.Generator) -> np.ndarray:
    h, w = 64, 128
    grad = np.linspace(1.3, 0.7, h, dtype=np.float32)[:, None]
    return _colour((0.16, 0.2, 0.26), grad * (1 + 0.35 * _fbm(rng, h, w, (2, 4, 8))))


def _tyre(rng: np.random.Generator) -> np.ndarray:
    return _colour((0.09, 0.09, 0.1), 1 + 0.4 * _fbm(rng, 32, 32))


def _metal(rng: np.random.Generator) -> np.ndarray:
    return _colour((0.55, 0.56, 0.58), 1 + 0.2 * _fbm(rng, 64, 64))


def _crate(rng: np.random.Generator) -> np.ndarray:
    h, w = 64, 64
    y = np.arange(h)[:, None].repeat(w, 1)
    planks = np.where(y % 16 < 14, 1.0, 0.5) * rng.uniform(0.8, 1.2, 4)[np.minimum(y // 16, 3)]
    return _colour((0.7, 0.52, 0.3), planks * (1 + 0.25 * _fbm(rng, h, w, (4, 8, 32))))


def _concrete(rng: np.random.Generator) -> np.ndarray:
    return _colour((0.66, 0.65, 0.62), 1 + 0.18 * _fbm(rng, 128, 128) + 0.06 * rng.standard_normal((128, 128)))


def _checker(rng: np.random.Generator) -> np.ndarray:
    cells = rng.uniform(0.15, 0.95, (8, 8, 3)).astype(np.float32)
    img = cv2.resize(cells, (64, 64), interpolation=cv2.INTER_NEAREST)
    return np.clip(img * (1 + 0.15 * _fbm(rng, 64, 64))[..., None], 0, 1).astype(np.float32)


def _clouds(rng: np.random.Generator) -> np.ndarray:
    n = np.clip(_fbm(rng, 64, 256, (4, 8, 16)) * 1.5, 0, 1)
    return np.repeat(n[..., None], 3, axis=2).astype(np.float32)


_PROCEDURAL = {
    "bricks": _bricks, "fence": _fence, "paint": _paint, "glass": _glass, "tyre": _tyre, "metal": _metal,
    "crate": _crate, "concrete": _concrete, "checker": _checker, "clouds": _clouds,
}
