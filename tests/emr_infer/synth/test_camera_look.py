"""Photometric camera model: every step with hand-checkable numbers, the neutral response is the
identity, noise has the stated variance, JPEG keeps the mean."""

import numpy as np
import pytest

from emr_infer.synth.camera_look import (GLARE_TINT, CameraResponse, develop, gaussian_blur, glare,
                                         jpeg_round_trip, sensor_noise, tone, vignetting_factor)


def _rng(seed=0):
    return np.random.default_rng(seed)


def _texture(h=64, w=96, seed=1):
    """A smooth random RGB image, uint8 (no JPEG-friendly flat areas)."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w]
    base = 128 + 60 * np.sin(x / 5.0)[..., None] * np.cos(y / 7.0)[..., None]
    return np.clip(base + rng.normal(0, 20, (h, w, 3)), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("image", [np.zeros((4, 5, 3), np.uint8), np.full((4, 5, 3), 255, np.uint8),
                                   np.arange(60, dtype=np.uint8).reshape(4, 5, 3) * 4, _texture()])
def test_neutral_response_is_the_identity(image):
    out = develop(image, CameraResponse(), _rng())
    assert out.dtype == np.uint8
    np.testing.assert_array_equal(out, image)


@pytest.mark.parametrize("response, value, expected", [
    (CameraResponse(exposure=2.0), (50, 50, 50), (100, 100, 100)),
    (CameraResponse(exposure=2.0), (200, 10, 128), (255, 20, 255)),         # clipped at white
    (CameraResponse(gamma=2.0), (64, 64, 64), (128, 128, 128)),             # sqrt(64 * 255) = 127.75
    (CameraResponse(gamma=0.5), (51, 51, 51), (10, 10, 10)),                # 255 * 0.2**2 = 10.2
    (CameraResponse(white_balance=(2.0, 1.0, 0.5)), (40, 40, 40), (80, 40, 20)),
])
def test_exposure_gamma_white_balance_golden(response, value, expected):
    image = np.broadcast_to(np.array(value, np.uint8), (3, 4, 3)).copy()
    out = develop(image, response, _rng())
    assert (out == np.array(expected, np.uint8)).all()


def test_exposure_drift_multiplies_the_response_exposure():
    image = np.full((2, 3, 3), 60, np.uint8)
    out = develop(image, CameraResponse(exposure=1.5), _rng(), exposure=0.5)
    assert (out == 45).all()


def test_vignetting_factor_centre_corner_and_edge():
    """5 x 3 image: centre (2, 1) gives 1, the corners 1 - s, the middle of the left edge
    (0, 1) has r^2 = 2^2 / (2^2 + 1^2) = 0.8."""
    f = vignetting_factor((5, 3), 0.4)
    assert f.shape == (3, 5)
    assert f[1, 2] == pytest.approx(1.0)
    for v, u in ((0, 0), (0, 4), (2, 0), (2, 4)):
        assert f[v, u] == pytest.approx(0.6)
    assert f[1, 0] == pytest.approx(1 - 0.4 * 0.8)
    assert f[0, 2] == pytest.approx(1 - 0.4 * 0.2)


def test_vignetting_darkens_corners_of_a_flat_image():
    out = develop(np.full((9, 13, 3), 200, np.uint8), CameraResponse(vignetting=0.3), _rng())
    assert (out[4, 6] == 200).all() and (out[0, 0] == 140).all()


def test_tone_keeps_black_and_white():
    x = np.array([-0.1, 0.0, 0.25, 1.0, 1.3], np.float32)
    np.testing.assert_allclose(tone(x, 2.0), [0.0, 0.0, 0.5, 1.0, 1.0], atol=1e-7)
    np.testing.assert_array_equal(tone(x, 1.0), np.clip(x, 0, 1))


@pytest.mark.parametrize("shot, read, level", [(1e-3, 0.0, 0.5), (4e-4, 0.0, 0.2), (0.0, 0.01, 0.3), (1e-3, 0.01, 0.5)])
def test_sensor_noise_has_the_stated_variance(shot, read, level):
    x = np.full((200, 200, 3), level, np.float32)
    noisy = sensor_noise(x, shot, read, _rng(3))
    expected = np.sqrt(shot * level + read ** 2)
    assert (noisy - x).std() == pytest.approx(expected, rel=0.03)
    assert abs((noisy - x).mean()) < 0.05 * expected


def test_no_noise_returns_the_values_and_noise_is_deterministic():
    x = np.full((8, 8, 3), 0.4, np.float32)
    assert sensor_noise(x, 0.0, 0.0, _rng()) is x
    np.testing.assert_array_equal(sensor_noise(x, 1e-3, 0.002, _rng(5)), sensor_noise(x, 1e-3, 0.002, _rng(5)))
    response = CameraResponse(shot_noise=1e-3, read_noise=0.003)
    image = _texture()
    np.testing.assert_array_equal(develop(image, response, _rng(7)), develop(image, response, _rng(7)))
    assert not np.array_equal(develop(image, response, _rng(7)), develop(image, response, _rng(8)))


def test_blur_keeps_flat_images_and_spreads_an_impulse():
    flat = np.full((9, 9, 3), 0.5, np.float32)
    np.testing.assert_allclose(gaussian_blur(flat, 0.8), flat, atol=1e-6)
    assert gaussian_blur(flat, 0.0) is flat
    impulse = np.zeros((21, 21, 3), np.float32)
    impulse[10, 10] = 1.0
    out = gaussian_blur(impulse, 1.0)
    assert out.sum() == pytest.approx(3.0, rel=1e-4)
    # a unit Gaussian: the centre keeps 1 / (2 pi) of the mass, its neighbour exp(-1/2) of that
    assert out[10, 10, 0] == pytest.approx(1 / (2 * np.pi), rel=0.03)
    assert out[10, 11, 0] / out[10, 10, 0] == pytest.approx(np.exp(-0.5), rel=0.01)


@pytest.mark.parametrize("quality", [60, 90])
def test_jpeg_round_trip_changes_pixels_but_keeps_the_mean(quality):
    image = _texture()
    out = jpeg_round_trip(image, quality)
    assert out.shape == image.shape and out.dtype == np.uint8
    assert (out != image).mean() > 0.3
    assert abs(out.astype(float).mean() - image.astype(float).mean()) < 1.0
    assert np.abs(out.astype(float) - image).mean() < 20


def test_jpeg_quality_zero_is_no_round_trip():
    image = _texture()
    assert jpeg_round_trip(image, 0) is image


def test_jpeg_keeps_the_colour_order():
    red = np.zeros((16, 16, 3), np.uint8)
    red[..., 0] = 200
    out = jpeg_round_trip(red, 95)
    assert out[..., 0].mean() > 190 and out[..., 2].mean() < 10


def test_glare_peaks_at_the_source_and_fades():
    g = glare((120, 60), (30.0, 10.0), 0.5, 0.2)
    assert g.shape == (60, 120, 3) and g.min() >= 0
    lum = g[..., 0]
    assert np.unravel_index(lum.argmax(), lum.shape) == (10, 30)
    assert lum[10, 30] > lum[10, 60] > lum[10, 119]
    np.testing.assert_allclose(g[10, 30] / g[10, 30, 0], GLARE_TINT, rtol=1e-6)
    assert (glare((120, 60), (30.0, 10.0), 0.0, 0.2) == 0).all()


def test_glare_from_outside_the_image_brightens_the_near_edge():
    g = glare((120, 60), (60.0, -40.0), 0.6, 0.25)[..., 0]
    assert g[0].mean() > g[-1].mean() > 0


def test_develop_adds_glare_before_the_tone_curve():
    image = np.full((6, 6, 3), 100, np.uint8)
    glare_map = np.full((6, 6, 3), 0.2, np.float32)
    out = develop(image, CameraResponse(), _rng(), glare_map=glare_map)
    assert (out == round(100 + 0.2 * 255)).all()
