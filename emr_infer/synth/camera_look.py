"""How a real camera records the renderer's images: lens, sensor and processing, as pure functions.

The renderer's 8-bit values, divided by 255, are taken as the scene radiance x in [0, 1]. A
camera (:class:`CameraResponse`, drawn once per drive and camera) turns it into an 8-bit image:

1. lens: ``x * vignetting_factor`` (fall-off to the corners), ``+ glare`` (an occasional sun
   glare: halo, veil and ghosts), Gaussian blur;
2. sensor: ``* exposure`` (the camera's gain times a small per-frame drift), shot and read noise
   (variance ``shot * x + read**2``);
3. processing: white-balance gains per channel, tone ``x ** (1 / gamma)`` after clipping to
   [0, 1], rounding to 8 bits, and an optional JPEG round trip.

A neutral response (exposure 1, gamma 1, gains 1, no vignetting, glare, blur, noise or JPEG)
returns the image unchanged, bit for bit. Only images pass through here: the ground truth of a
sample never does.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: Colour of sun glare (warm white), RGB.
GLARE_TINT = np.array([1.0, 0.93, 0.8], np.float32)
# Ghosts of a glare: position along the line source -> image centre (0 = source, 1 = centre),
# radius as a fraction of the image diagonal, and amplitude relative to the glare strength.
_GHOSTS = ((0.6, 0.025, 0.12), (1.3, 0.045, 0.08), (1.7, 0.08, 0.05))
# Share of a glare's strength spread over the whole image (veiling glare).
_VEIL = 0.08


@dataclass(frozen=True)
class CameraResponse:
    """The photometric response of one camera (see the module docstring for the order).

    Attributes:
        exposure: gain on the radiance (1 = the renderer's brightness).
        gamma: tone exponent, output ``x ** (1 / gamma)`` (1 = as rendered).
        white_balance: (R, G, B) gains.
        vignetting: relative fall-off at the image corners: factor ``1 - vignetting * r**2``
            with r = 1 at the corner pixels.
        shot_noise: noise variance per unit signal (1 / full-well electrons at x = 1).
        read_noise: standard deviation of the signal-independent noise, units of x.
        blur: Gaussian sigma, pixels (0: none).
        jpeg_quality: JPEG quality 1-100 of the round trip (0: none).
    """

    exposure: float = 1.0
    gamma: float = 1.0
    white_balance: tuple[float, float, float] = (1.0, 1.0, 1.0)
    vignetting: float = 0.0
    shot_noise: float = 0.0
    read_noise: float = 0.0
    blur: float = 0.0
    jpeg_quality: int = 0


def vignetting_factor(size_wh: tuple[int, int], strength: float) -> np.ndarray:
    """(H, W) float32 radial fall-off ``1 - strength * r**2``: 1 at the image centre
    ((W - 1) / 2, (H - 1) / 2), ``1 - strength`` at the corner pixel centres (r = 1)."""
    W, H = size_wh
    cu, cv = (W - 1) / 2, (H - 1) / 2
    u, v = np.arange(W) - cu, np.arange(H) - cv
    r2 = (u[None, :] ** 2 + v[:, None] ** 2) / max(cu * cu + cv * cv, 1e-12)
    return (1.0 - strength * r2).astype(np.float32)


def glare(size_wh: tuple[int, int], source_uv: tuple[float, float], strength: float,
          radius: float) -> np.ndarray:
    """(H, W, 3) float32 additive sun glare of a light source at pixel ``source_uv`` (it may lie
    outside the image): a Gaussian halo of ``radius`` (fraction of the image diagonal) with
    peak ``strength`` at the source, a uniform veil and three ghosts on the line through the
    image centre; tinted :data:`GLARE_TINT`. Zero strength gives zeros."""
    W, H = size_wh
    diag = float(np.hypot(W, H))
    u, v = np.arange(W, dtype=np.float32)[None, :], np.arange(H, dtype=np.float32)[:, None]
    su, sv = source_uv

    def blob(cu: float, cv: float, sigma: float) -> np.ndarray:
        return np.exp(-((u - cu) ** 2 + (v - cv) ** 2) / np.float32(2 * sigma * sigma))

    amount = blob(su, sv, radius * diag) + np.float32(_VEIL)
    centre_u, centre_v = (W - 1) / 2, (H - 1) / 2
    for t, r, a in _GHOSTS:
        gu, gv = su + t * (centre_u - su), sv + t * (centre_v - sv)
        amount = amount + np.float32(a) * blob(gu, gv, r * diag)
    return (np.float32(strength) * amount)[..., None] * GLARE_TINT


def gaussian_blur(x: np.ndarray, sigma: float) -> np.ndarray:
    """(H, W, C) float32 image blurred with a Gaussian of ``sigma`` pixels (mirrored borders);
    sigma <= 0 returns the image."""
    if sigma <= 0:
        return x
    return cv2.GaussianBlur(x, (0, 0), sigmaX=float(sigma), borderType=cv2.BORDER_REFLECT)


def sensor_noise(x: np.ndarray, shot: float, read: float, rng: np.random.Generator) -> np.ndarray:
    """x plus zero-mean Gaussian noise of variance ``shot * max(x, 0) + read**2`` per value
    (the Gaussian limit of Poisson shot noise plus read noise); no noise returns x."""
    if shot <= 0 and read <= 0:
        return x
    sigma = np.sqrt(np.float32(shot) * np.maximum(x, 0) + np.float32(read * read))
    return x + sigma * rng.standard_normal(x.shape, dtype=np.float32)


def tone(x: np.ndarray, gamma: float) -> np.ndarray:
    """``clip(x, 0, 1) ** (1 / gamma)``: gamma > 1 brightens the mid-tones."""
    x = np.clip(x, 0.0, 1.0)
    return x if gamma == 1.0 else x ** np.float32(1.0 / gamma)


def jpeg_round_trip(image: np.ndarray, quality: int) -> np.ndarray:
    """(H, W, 3) uint8 RGB encoded as JPEG at ``quality`` (1-100) and decoded; 0 returns it."""
    if quality <= 0:
        return image
    ok, data = cv2.imencode(".jpg", np.ascontiguousarray(image[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return cv2.imdecode(data, cv2.IMREAD_COLOR)[..., ::-1].copy()


def develop(image: np.ndarray, response: CameraResponse, rng: np.random.Generator, *, exposure: float = 1.0,
            glare_map: np.ndarray | None = None) -> np.ndarray:
    """The image a camera records of the rendered ``image``.

    Args:
        image: (H, W, 3) uint8 RGB render.
        response: the camera.
        rng: source of the sensor noise.
        exposure: per-frame factor on ``response.exposure`` (exposure drift).
        glare_map: (H, W, 3) additive glare in radiance units (see :func:`glare`), or None.

    Returns:
        (H, W, 3) uint8 RGB.
    """
    x = image.astype(np.float32) / np.float32(255.0)
    H, W = image.shape[:2]
    if response.vignetting:
        x *= vignetting_factor((W, H), response.vignetting)[..., None]
    if glare_map is not None:
        x += glare_map
    x = gaussian_blur(x, response.blur)
    gain = response.exposure * exposure
    if gain != 1.0:
        x *= np.float32(gain)
    x = sensor_noise(x, response.shot_noise, response.read_noise, rng)
    if response.white_balance != (1.0, 1.0, 1.0):
        x *= np.asarray(response.white_balance, np.float32)
    out = np.rint(tone(x, response.gamma) * np.float32(255.0)).astype(np.uint8)
    return jpeg_round_trip(out, response.jpeg_quality)
