"""Texture bank and sampling: texel centres, mirrored repetition, bilinear and trilinear blends."""

import numpy as np
import pytest

from emr_infer.synth.textures import LEVELS, TEXTURE_NAMES, _bilinear, sample, texture_bank, texture_index


@pytest.fixture(scope="module")
def brick():
    return texture_bank()[texture_index("facade_brick")]


def test_bank_has_every_texture_as_an_aligned_pyramid():
    bank = texture_bank()
    assert [t.name for t in bank] == list(TEXTURE_NAMES)
    for texture in bank:
        assert len(texture.levels) == LEVELS
        h, w = texture.levels[0].shape[:2]
        assert h % 2 ** (LEVELS - 1) == 0 and w % 2 ** (LEVELS - 1) == 0
        assert texture.levels[-1].shape[:2] == (h // 2 ** (LEVELS - 1), w // 2 ** (LEVELS - 1))
        assert 0.0 <= texture.levels[0].min() and texture.levels[0].max() <= 1.0


@pytest.mark.parametrize("s, t", [(0, 0), (5, 7), (31, 2)])
def test_texel_centres_return_texels(brick, s, t):
    out = sample(brick, np.array([s], float), np.array([t], float), np.zeros(1))
    np.testing.assert_allclose(out[0], brick.levels[0][t, s], atol=1e-6)


def test_halfway_between_texels_is_their_mean(brick):
    out = sample(brick, np.array([3.5]), np.array([4.0]), np.zeros(1))
    np.testing.assert_allclose(out[0], brick.levels[0][4, 3:5].mean(0), atol=1e-6)


@pytest.mark.parametrize("level", [0, 2])
def test_mirrored_repetition(brick, level):
    h, w = brick.levels[0].shape[:2]
    s = np.array([2.3, -3.3, 2.3 + 2 * w, -1.0])
    t = np.array([1.7, 1.7, 1.7 - 2 * h, 0.0])
    out = sample(brick, s, t, np.full(4, float(level)))
    np.testing.assert_allclose(out[0], out[2], atol=1e-5)  # period 2w
    if level == 0:
        np.testing.assert_allclose(out[1], out[0], atol=1e-5)  # mirror about -0.5: -1 - s
        np.testing.assert_allclose(out[3], brick.levels[0][0, 0], atol=1e-6)  # texel -1 mirrors texel 0


def test_trilinear_blend_between_levels(brick):
    s, t = np.array([10.0]), np.array([6.0])
    fine, coarse, mid = (sample(brick, s, t, np.array([lod])) for lod in (1.0, 2.0, 1.25))
    np.testing.assert_allclose(mid, 0.75 * fine + 0.25 * coarse, atol=1e-6)
    beyond = sample(brick, s, t, np.array([LEVELS + 3.0]))
    np.testing.assert_allclose(beyond, sample(brick, s, t, np.array([LEVELS - 1.0])), atol=1e-6)


def test_sampling_is_continuous(brick):
    """Bilinear sampling: a tiny step in texture coordinates changes the colour a little."""
    s = np.linspace(0, 40, 4001)
    out = sample(brick, s, np.full_like(s, 9.3), np.zeros_like(s))
    assert np.abs(np.diff(out, axis=0)).max() < 0.02



@pytest.mark.parametrize("level", range(LEVELS))
def test_float32_tile_boundaries_and_far_texels_stay_inside_the_texture(level):
    # float32 y / 2h can round up to the next tile just below a multiple (y = 12797.999 on a
    # 3-row level gave a remainder of -0.001), and far coordinates (6e8) lose whole texels:
    # both made negative texel indices and crashed `emr synth` on some scenes. NaN too.
    for texture in texture_bank():
        h, w = texture.levels[level].shape[:2]
        k = np.arange(1, 3000, dtype=np.float32)
        x = np.concatenate([np.nextafter(np.float32(2 * w) * k, np.float32(0)), [925.17474, -3.9167315e8, np.nan, 1]])
        y = np.concatenate([np.nextafter(np.float32(2 * h) * k, np.float32(0)), [12797.999, 6.045447e8, 0, np.nan]])
        out = _bilinear(texture, level, x.astype(np.float32), y.astype(np.float32))
        assert np.isfinite(out).all() and out.min() >= 0 and out.max() <= 1
