"""Depth network of SDFA-Net: encoder + SDFA decoder + 49-bin disparity head.

The decoder (Zhou et al., ECCV 2022) walks up from the deepest encoder feature; at every
scale that has an encoder skip it runs one SDFA fusion:

- the skip gets a 3x3 reflect-padded conv + BatchNorm + ELU;
- the coarse feature is upsampled bilinearly (align_corners=True) to the skip's size;
- offset generators (1x1 conv + BN + ELU + zero-initialised reflect-padded 3x3 conv -> 2
  channels, pixel offsets (du, dv)) see [skip, coarse]; ``delta_gen1`` resamples the coarse
  feature, ``delta_gen2`` (raw / teacher path) or ``delta_gen3`` (distilled path) the skip,
  with grid_sample (align_corners=True, zeros padding); the two are summed.

With the Swin-s2 encoder (features at 1/2..1/16) these are three fusions at 1/8, 1/4 and 1/2;
then a nearest upsampling to full resolution and the 64 -> 49 heads ``out`` (raw) and
``out_fine`` (distilled). At inference only the distilled path runs (gen1 + gen3 + out_fine).

Disparity bins. SDFA defines d_k = 300 * 150^(k/48 - 1), k = 0..48 (2 to 300 px), in pixels of
a **1280-wide** image (it trains on crops of images resized to 1280 wide). Here the bins are
``DepthConfig.max_disp * (max_disp / min_disp)^(k/(K-1) - 1)`` pixels at the reference width
``disp_ref_width`` and are scaled by ``W / disp_ref_width`` to the width W of the **whole
frame** at the working resolution: the image itself at inference, the uncropped resized frame
when training on crops (``frame_width``; a crop keeps the frame's pixel size, so its bins are
the frame's). Disparity is always in pixels of the working resolution and
depth = fx * B / disparity with fx at that resolution.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from models_src.geometry.sampling import pixel_grid, sample

SDFA_MEAN_RGB = (0.411, 0.432, 0.45)  # subtracted from RGB in [0, 1] (sdfa_net.py)
SDFA_STD = 0.225                       # then divided by this


class DepthVolume(NamedTuple):
    """One decoder path's output at the input resolution.

    Attributes:
        logits: (B, K, H, W) bin scores (SDFA's stereo loss warps these, then softmaxes).
        prob: (B, K, H, W) softmax over the K bins.
        disparity: (B, H, W) sum_k prob_k d_k, pixels of the working resolution.
    """

    logits: torch.Tensor
    prob: torch.Tensor
    disparity: torch.Tensor


class DepthVolumes(NamedTuple):
    """Depth network output.

    Attributes:
        final: the inference path (distilled gen1 + gen3 + out_fine when distillation is
            configured, else the raw path).
        teacher: ``(raw,)`` -- the raw path (gen1 + gen2 + out) the self-distillation and the
            stage-1 stereo loss train -- when called with ``train_mode`` and distillation is
            configured; ``()`` otherwise.
    """

    final: DepthVolume
    teacher: tuple[DepthVolume, ...]


def disparity_bins(num_bins: int, min_disp: float, max_disp: float) -> np.ndarray:
    """SDFA's log-spaced bins d_k = max * (max/min)^(k/(K-1) - 1), k = 0..K-1 (float64)."""
    k = np.arange(num_bins, dtype=np.float64)
    return max_disp * (max_disp / min_disp) ** (k / (num_bins - 1) - 1.0)


def disparity_to_depth(disparity: torch.Tensor, fx: torch.Tensor,
                       baseline: torch.Tensor) -> torch.Tensor:
    """Depth (B, H, W) metres = fx * B / disparity, fx (B,) px at the disparity's resolution,
    baseline (B,) metres; disparity (B, H, W) must be positive (the bins guarantee it)."""
    return (fx * baseline)[:, None, None] / disparity


def conv3x3_reflect(in_ch: int, out_ch: int, bias: bool = True) -> nn.Sequential:
    """3x3 conv with reflection padding 1 (SDFA's ``Conv3x3``)."""
    return nn.Sequential(nn.ReflectionPad2d(1), nn.Conv2d(in_ch, out_ch, 3, bias=bias))


class ConvBlock(nn.Sequential):
    """Reflect-padded 3x3 conv, optional BatchNorm, ELU."""

    def __init__(self, in_ch: int, out_ch: int, bn: bool = False) -> None:
        layers = [conv3x3_reflect(in_ch, out_ch)]
        if bn:
            layers.append(nn.BatchNorm2d(out_ch))
        super().__init__(*layers, nn.ELU(inplace=True))


def offset_generator(channels: int) -> nn.Sequential:
    """[skip, coarse] (2C) -> pixel offsets (du, dv); zero-initialised last conv."""
    gen = nn.Sequential(nn.Conv2d(2 * channels, channels, 1, bias=False),
                        nn.BatchNorm2d(channels), nn.ELU(inplace=True),
                        conv3x3_reflect(channels, 2, bias=False))
    nn.init.zeros_(gen[3][1].weight)
    return gen


def offset_sample(x: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
    """Sample x (B, C, h, w) at pixel + offset (B, 2, h, w) [du, dv] px, bilinear,
    align_corners=True, zeros outside (SDFA's ``bilinear_interpolate_torch_gridsample``)."""
    return sample(x, pixel_grid(x.shape[2], x.shape[3], x) + offset)[0]


class SDFAFusion(nn.Module):
    """One SDFA fusion of a coarse decoder feature with an encoder skip (see module doc)."""

    def __init__(self, skip_channels: int, channels: int, distill: bool) -> None:
        super().__init__()
        self.skip_conv = ConvBlock(skip_channels, channels, bn=True)
        self.delta_gen1 = offset_generator(channels)
        self.delta_gen2 = offset_generator(channels)
        self.delta_gen3 = offset_generator(channels) if distill else None

    def forward(self, coarse: torch.Tensor, skip: torch.Tensor,
                distilled: bool) -> torch.Tensor:
        """coarse (B, C, h/2, w/2), skip (B, C_skip, h, w) -> fused (B, C, h, w)."""
        skip = self.skip_conv(skip)
        coarse = F.interpolate(coarse, size=skip.shape[2:], mode="bilinear",
                               align_corners=True)
        both = torch.cat([skip, coarse], dim=1)
        skip_gen = self.delta_gen3 if distilled else self.delta_gen2
        return offset_sample(coarse, self.delta_gen1(both)) + offset_sample(skip, skip_gen(both))


class SDFADecoder(nn.Module):
    """SDFA decoder over L encoder features (finest first), L - 1 fusions.

    Args:
        enc_channels: channels of the encoder features, finest (1/2) first.
        dec_channels: decoder width at each level, finest first (same length).
        num_bins: output channels of the heads (disparity bins).
        distill: build the distilled path (``delta_gen3`` and ``out_fine``).
    """

    def __init__(self, enc_channels: Sequence[int], dec_channels: Sequence[int],
                 num_bins: int, distill: bool) -> None:
        super().__init__()
        levels = len(enc_channels)
        if len(dec_channels) != levels:
            raise ValueError(f"decoder channels {tuple(dec_channels)} need one width per "
                             f"encoder feature {tuple(enc_channels)}")
        self.conv0 = nn.ModuleList(
            ConvBlock(enc_channels[-1] if i == levels - 1 else dec_channels[i + 1],
                      dec_channels[i]) for i in range(levels))
        self.conv1 = nn.ModuleList(ConvBlock(c, c) for c in dec_channels)
        self.fusions = nn.ModuleList(
            SDFAFusion(enc_channels[i - 1], dec_channels[i], distill)
            for i in range(1, levels))
        self.out = conv3x3_reflect(dec_channels[0], num_bins)
        self.out_fine = conv3x3_reflect(dec_channels[0], num_bins) if distill else None

    def forward(self, features: Sequence[torch.Tensor], size: tuple[int, int],
                distilled: bool) -> torch.Tensor:
        """Encoder features (finest first) -> bin logits (B, K, H, W) at ``size`` (H, W)."""
        x = features[-1]
        for i in reversed(range(len(self.conv0))):
            x = self.conv0[i](x)
            if i > 0:
                x = self.fusions[i - 1](x, features[i - 1], distilled)
            else:
                x = F.interpolate(x, size=size, mode="nearest")
            x = self.conv1[i](x)
        head = self.out_fine if distilled else self.out
        return head(x)


class DepthNet(nn.Module):
    """Image -> disparity volume: normalisation (buffers), encoder, SDFA decoder, bins.

    Args:
        encoder: returns features finest first and has ``out_channels``.
        dec_channels: decoder widths, finest first (one per encoder feature).
        num_bins, min_disp, max_disp: disparity bins in pixels at ``disp_ref_width``.
        disp_ref_width: the image width the bins are defined at (SDFA: 1280).
        distill: build and use the distilled path at inference.
        flip_distill: in training, run the distilled path on horizontally flipped features and
            flip its output back (SDFA's ``do_flip_distill``).
    """

    def __init__(self, encoder: nn.Module, dec_channels: Sequence[int], num_bins: int,
                 min_disp: float, max_disp: float, disp_ref_width: int, distill: bool,
                 flip_distill: bool) -> None:
        super().__init__()
        self.encoder = encoder
        self.decoder = SDFADecoder(encoder.out_channels, dec_channels, num_bins, distill)
        self.disp_ref_width = disp_ref_width
        self.distill, self.flip_distill = distill, flip_distill
        self.register_buffer("mean", torch.tensor(SDFA_MEAN_RGB).reshape(1, 3, 1, 1),
                             persistent=False)
        self.register_buffer("bins", torch.from_numpy(
            disparity_bins(num_bins, min_disp, max_disp)).float(), persistent=False)

    def bins_at(self, width: int) -> torch.Tensor:
        """Disparity bins (K,) in pixels of an image ``width`` pixels wide."""
        return self.bins * (width / self.disp_ref_width)

    def volume(self, logits: torch.Tensor, frame_width: int | None = None) -> DepthVolume:
        """Bin logits (B, K, H, W) -> :class:`DepthVolume` in pixels of a frame
        ``frame_width`` wide (None: the logits' own width, a whole frame)."""
        prob = torch.softmax(logits, dim=1)
        bins = self.bins_at(frame_width or logits.shape[3]).reshape(1, -1, 1, 1)
        return DepthVolume(logits, prob, (prob * bins).sum(dim=1))

    def forward(self, image: torch.Tensor, *, train_mode: bool = False,
                teacher: bool = True, frame_width: int | None = None) -> DepthVolumes:
        """RGB (B, 3, H, W) in [0, 1] -> :class:`DepthVolumes` at (H, W).

        ``teacher``: in train mode also run the raw (teacher) decoder path (a second decoder
        pass) and run the distilled path on flipped features (``flip_distill``); False runs
        the distilled path alone, exactly as at inference.
        ``frame_width``: width of the whole resized frame ``image`` was cropped from (the
        disparity unit); None when ``image`` is the whole frame.
        """
        features = self.encoder((image - self.mean) / SDFA_STD)
        size = (image.shape[2], image.shape[3])
        w = frame_width
        if not self.distill:
            return DepthVolumes(self.volume(self.decoder(features, size, False), w), ())
        if not (train_mode and teacher):
            return DepthVolumes(self.volume(self.decoder(features, size, True), w), ())
        teacher_volume = self.volume(self.decoder(features, size, False), w)
        if self.flip_distill:
            flipped = [f.flip(3) for f in features]
            fine = self.decoder(flipped, size, True).flip(3)
        else:
            fine = self.decoder(features, size, True)
        return DepthVolumes(self.volume(fine, w), (teacher_volume,))
