import pytest
import torch

import torch.nn.functional as F

from models_src.losses.photometric import box3, pe, ssim_distance
from tests.models_src.losses.helpers import textured

# Constant images 0.5 vs 0.25: SSIM = (2*0.125 + C1) / (0.25 + 0.0625 + C1) (variances are 0).
_SSIM_CONST = (0.25 + 1e-4) / (0.3125 + 1e-4)
_DIST_CONST = (1 - _SSIM_CONST) / 2  # 0.0999680...


@pytest.mark.parametrize("alpha", [0.0, 0.15, 0.85, 1.0])
@pytest.mark.parametrize("padding", ["zeros", "reflect"])
def test_identical_images_give_zero_error(alpha, padding):
    image = textured(2, 3, 9, 11)
    error = pe(image, image, alpha, padding)
    assert error.shape == (2, 1, 9, 11)
    assert torch.count_nonzero(error) == 0


def test_box3_is_the_3x3_average_pool():
    image = textured(2, 3, 9, 11)
    torch.testing.assert_close(box3(image), F.avg_pool2d(image, 3, 1), atol=1e-15, rtol=0)
    assert box3(torch.arange(9.0).reshape(1, 1, 3, 3)).item() == 4.0


def test_ssim_distance_golden_on_constant_images():
    a = torch.full((1, 3, 5, 6), 0.5, dtype=torch.float64)
    b = torch.full((1, 3, 5, 6), 0.25, dtype=torch.float64)
    dist = ssim_distance(a, b)
    assert dist[..., 1:-1, 1:-1] == pytest.approx(_DIST_CONST, abs=1e-12)
    assert _DIST_CONST == pytest.approx(0.09996801, abs=1e-8)
    # The reference zero-pads the distance map by one pixel.
    assert torch.count_nonzero(dist[..., 0, :]) == 0 and torch.count_nonzero(dist[..., :, -1]) == 0


def test_reflect_padding_fills_the_border():
    a = torch.full((1, 1, 4, 4), 0.5, dtype=torch.float64)
    b = torch.full((1, 1, 4, 4), 0.25, dtype=torch.float64)
    assert ssim_distance(a, b, "reflect") == pytest.approx(_DIST_CONST, abs=1e-12)


@pytest.mark.parametrize("alpha, expected", [(0.15, 0.15 * _DIST_CONST + 0.85 * 0.25), (0.85, 0.85 * _DIST_CONST + 0.15 * 0.25)])
def test_pe_golden_mix(alpha, expected):
    a = torch.full((1, 3, 5, 5), 0.5, dtype=torch.float64)
    b = torch.full((1, 3, 5, 5), 0.25, dtype=torch.float64)
    assert pe(a, b, alpha)[0, 0, 2, 2].item() == pytest.approx(expected, abs=1e-12)
    assert pe(a, b, alpha)[0, 0, 0, 0].item() == pytest.approx((1 - alpha) * 0.25, abs=1e-12)


def test_ssim_is_clamped_to_unit_range():
    a = torch.zeros(1, 1, 5, 5, dtype=torch.float64)
    a[..., ::2, ::2] = 1.0
    dist = ssim_distance(a, 1 - a)
    assert dist.min() >= 0 and dist.max() <= 1


@pytest.mark.parametrize(
    "a_shape, b_shape", [((1, 3, 5, 5), (1, 3, 5, 6)), ((3, 5, 5), (3, 5, 5))]
)
def test_bad_shapes_raise(a_shape, b_shape):
    with pytest.raises(ValueError):
        pe(torch.zeros(a_shape), torch.zeros(b_shape))


@pytest.mark.parametrize("kwargs", [{"alpha": 1.5}, {"alpha": -0.1}, {"padding": "replicate"}])
def test_bad_options_raise(kwargs):
    with pytest.raises(ValueError):
        pe(torch.zeros(1, 3, 5, 5), torch.zeros(1, 3, 5, 5), **kwargs)
