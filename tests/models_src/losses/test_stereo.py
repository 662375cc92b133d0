import pytest
import torch

from models_src.losses.stereo import (disparity_smoothness, stereo_photometric, synthesise_left,
                                      synthesise_left_sampled)
from tests.models_src.losses.helpers import textured

BINS = torch.tensor([1.0, 2.0, 4.0, 6.0], dtype=torch.float64)
X0, Y0, H, W = 8, 1, 6, 12


def _stereo_pair(disparity: int):
    """Full right image, its left view (right(x) = left(x + d)) and the left crop."""
    full_left = textured(1, 3, 8, 24)
    full_right = torch.roll(full_left, -disparity, dims=-1)
    return full_left[..., Y0 : Y0 + H, X0 : X0 + W], full_right


def _one_hot(index: int) -> torch.Tensor:
    prob = torch.zeros(1, len(BINS), H, W, dtype=torch.float64)
    prob[:, index] = 1.0
    return prob


def _offset():
    return torch.tensor([[X0, Y0]], dtype=torch.float64)


def test_mass_on_the_true_bin_gives_zero_loss():
    left, full_right = _stereo_pair(4)
    loss = stereo_photometric(left, full_right, _one_hot(2), BINS, _offset())
    assert loss.item() == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("wrong", [0, 1, 3])
def test_mass_on_a_wrong_bin_does_not(wrong):
    left, full_right = _stereo_pair(4)
    assert stereo_photometric(left, full_right, _one_hot(wrong), BINS, _offset()).item() > 0.02


def test_synthesis_blends_the_shifted_images_linearly():
    left, full_right = _stereo_pair(4)
    prob = 0.25 * _one_hot(0) + 0.75 * _one_hot(3)
    blend = synthesise_left(full_right, prob, BINS, _offset())
    single = [synthesise_left(full_right, _one_hot(k), BINS, _offset()) for k in (0, 3)]
    assert torch.allclose(blend, 0.25 * single[0] + 0.75 * single[1])


def test_crop_synthesis_without_offset_matches_where_the_match_is_inside():
    left, full_right = _stereo_pair(4)
    right_crop = full_right[..., Y0 : Y0 + H, X0 : X0 + W]
    synth = synthesise_left(right_crop, _one_hot(2), BINS)
    assert torch.allclose(synth[..., 4:], left[..., 4:])
    assert synth[..., :4].abs().max() == 0  # the match leaves the crop: zeros


def test_monocular_samples_do_not_count():
    left, full_right = _stereo_pair(4)
    lefts = torch.cat([left, torch.rand_like(left)])
    rights = torch.cat([full_right, full_right])
    probs = torch.cat([_one_hot(2), _one_hot(2)])
    offsets = torch.cat([_offset(), _offset()])
    flags = torch.tensor([True, False])
    assert stereo_photometric(lefts, rights, probs, BINS, offsets, flags).item() == pytest.approx(0.0, abs=1e-12)
    assert stereo_photometric(lefts, rights, probs, BINS, offsets).item() > 0.05
    assert stereo_photometric(lefts, rights, probs, BINS, offsets, torch.tensor([False, False])).item() == 0.0


def test_gradient_reaches_the_probabilities():
    left, full_right = _stereo_pair(4)
    logits = torch.zeros(1, len(BINS), H, W, dtype=torch.float64, requires_grad=True)
    stereo_photometric(left, full_right, logits.softmax(1), BINS, _offset()).backward()
    # Descending the gradient raises the true bin's score.
    assert (logits.grad[:, 2] < 0).all()


def test_disparity_smoothness_is_zero_for_constant_disparity_and_scale_free():
    image = textured(1, 3, H, W)
    assert disparity_smoothness(torch.full((1, 1, H, W), 5.0, dtype=torch.float64), image).item() == 0.0
    ramp = torch.arange(W, dtype=torch.float64).expand(1, 1, H, W) + 1.0
    assert disparity_smoothness(3 * ramp, image).item() == pytest.approx(disparity_smoothness(ramp, image).item())


#: Fractional bins from 0.3 px to beyond the image (where every tap reads zero).
FRACTIONAL_BINS = torch.tensor([0.3, 1.0, 2.7, 5.5, 9.25, 30.0], dtype=torch.float64)


@pytest.mark.parametrize("offsets", [[(8.0, 1.0), (0.0, 0.0)], [(12.0, 2.0), (3.0, 2.0)]])
def test_whole_pixel_shift_synthesis_equals_bilinear_sampling(offsets):
    """The fast path (whole-pixel offsets) gives grid_sample's values and gradients exactly."""
    gen = torch.Generator().manual_seed(0)
    right = torch.rand(2, 3, 8, 24, generator=gen, dtype=torch.float64)
    logits = torch.randn(2, len(FRACTIONAL_BINS), H, W, generator=gen, dtype=torch.float64, requires_grad=True)
    offset = torch.tensor(offsets, dtype=torch.float64)
    weights = torch.randn(2, 3, H, W, generator=gen, dtype=torch.float64)
    results = []
    for synthesise in (synthesise_left, synthesise_left_sampled):
        out = synthesise(right, logits.softmax(1), FRACTIONAL_BINS, offset)
        (grad,) = torch.autograd.grad((out * weights).sum(), logits)
        results.append((out, grad))
    torch.testing.assert_close(results[0][0], results[1][0], atol=1e-12, rtol=0)
    torch.testing.assert_close(results[0][1], results[1][1], atol=1e-12, rtol=0)


@pytest.mark.parametrize("offset", [(8.5, 1.25), (-2.0, 1.0), (14.0, 1.0), (8.0, 3.0)],
                         ids=["fractional", "left_of_image", "past_right_edge", "below_image"])
def test_other_offsets_fall_back_to_sampling(offset):
    right = textured(1, 3, 8, 24)
    offset = torch.tensor([offset], dtype=torch.float64)
    prob = _one_hot(1)
    torch.testing.assert_close(synthesise_left(right, prob, BINS, offset),
                               synthesise_left_sampled(right, prob, BINS, offset))


def test_bad_bins_raise():
    with pytest.raises(ValueError):
        synthesise_left(torch.zeros(1, 3, H, W), _one_hot(0), BINS[:3])
