"""The training objective: a batch in, the stage's loss out (model outputs -> loss inputs).

Stage 0 (supervised warm start, not in the paper) runs the whole model in train mode, without
the backward direction, on samples with exact ground truth and returns the weighted sum of the
supervised terms of :mod:`models_src.losses.supervised`: disparity L1 and bin cross-entropy of
both frames and every depth output, the flow sequence loss, the SE3 field's and T_ego's
translation/rotation errors and the rigidity BCE (``loss.sup_*``). With ``loss.sup_mix > 0``,
stages 1 and 2 add the same terms (stage 1: the depth ones) scaled by ``sup_mix`` for the
samples of the batch that have ground truth (``has_gt``).

Stage 1 (depth network alone) runs only the depth network, on frames t and t+1 batched, and
returns ``L_d + l_s l_sd L_s,d``. Stage 2 runs the whole model in train mode with the backward
direction (for the occlusion mask M_noc) and returns ``L_total``:

    L_total = L_d + sum_i zeta^(N-i) (L_p^i + L_p_ego^i + l_g L_g^i + l_s L_s^i + l_c L_c^i + l_m L_m^i)

with the temporal terms of the forward direction (1 -> 2; the time-order swap of the
augmentation covers 2 -> 1). L_d is SDFA's stereo synthesis + disparity smoothness, on the
final (distilled) depth output and, when the depth network has one, on the raw (teacher)
output (terms suffixed ``_raw``; in stage 2 only with ``loss.stage2_teacher``), averaged over
frames t and t+1.

With ``loss.l_h > 0``, stages 1 and 2 add ``l_h L_h`` (:mod:`models_src.losses.height`), the
camera-height scale term of the frames t and t+1 of samples whose camera height is known
(``camera_height`` > 0: monocular real frames); it is logged as ``height``.

Gradient detachment (``loss.gd``): the model is run with ``gradient_detach`` (the refinement
sees detached depth and iterations i < N build their flow from detached depth), and D1_bar of
iterations i < N is built here from the detached depth, so the depth network learns only from
the final iteration's temporal losses (and from L_d).

Full-image warping (``loss.ivs``): frame 2 is sampled in the uncropped frame for L_p and
L_p_ego, and the right view in the uncropped right frame for L_d. L_g samples D2 on the crop
grid: D2 of the uncropped frame would need a third depth pass per sample.

:class:`TrainingObjective` wraps the model so that one ``forward`` computes the loss; that is
the module DistributedDataParallel wraps (gradients are synchronised for what ``forward``
used; stage 1 leaves the motion network unused).
"""

from __future__ import annotations

from typing import Mapping

import torch
from torch import nn

from models_src.data.sample import TARGET_KEYS
from models_src.losses import supervised as sup
from models_src.losses.config import LossConfig
from models_src.losses.emr import (IterationOutputs, LossResult, TemporalInputs, depth_loss,
                                   temporal_loss)
from models_src.losses.height import camera_height_loss
from models_src.losses.smoothness import mean_normalised, smoothness_first_order
from models_src.model import EMRModel, EMROutput, IterationEstimate
from models_src.nets.depth import DepthVolume, disparity_to_depth

#: Batch keys holding tensors (everything but ``key``).
TENSOR_KEYS = ("left1", "left2", "right1", "right2", "full_left1", "full_left2", "full_right1",
               "full_right2", "intrinsics", "full_intrinsics", "offset", "baseline", "has_stereo",
               "camera_height")


def batch_tensors(batch: Mapping[str, object]) -> dict[str, torch.Tensor]:
    """The tensors of a collated batch the objective reads (with the targets, when present)."""
    return {k: batch[k] for k in TENSOR_KEYS + TARGET_KEYS if k in batch}


def both_frames(batch: Mapping[str, torch.Tensor], name: str) -> torch.Tensor:
    """Frames t and t+1 of ``name`` stacked along the batch: (2B, ...)."""
    return torch.cat([batch[f"{name}1"], batch[f"{name}2"]])


def frame_width(batch: Mapping[str, torch.Tensor]) -> int:
    """Width of the uncropped resized frames, the unit of the crops' disparity bins."""
    return batch["full_left1"].shape[3]


def stereo_depth_loss(volumes: tuple[DepthVolume, ...], bins: torch.Tensor,
                      batch: Mapping[str, torch.Tensor], cfg: LossConfig, *,
                      final_is_fine: bool) -> LossResult:
    """L_d of the final output (``volumes[0]``) and the raw output (``volumes[1]``, if any).

    Args:
        volumes: depth volumes of frames t and t+1 batched (2B, K, h, w).
        bins: (K,) disparity bins in pixels of the crop.
        batch: the training batch (crops, uncropped right views, offsets, has_stereo).
        cfg: loss weights.
        final_is_fine: ``volumes[0]`` is the distilled (fine) output of a depth network with
            a distilled path (its smoothness weight is ``l_d_smooth_fine``).
    """
    offset = torch.cat([batch["offset"], batch["offset"]])
    stereo = torch.cat([batch["has_stereo"], batch["has_stereo"]])
    left, right = both_frames(batch, "left"), both_frames(batch, "right")
    full_right = both_frames(batch, "full_right")
    result = None
    for index, volume in enumerate(volumes):
        part = depth_loss(left, right, volume.prob, volume.disparity[:, None], bins, cfg,
                          fine=final_is_fine and index == 0, full_right=full_right,
                          offset=offset, has_stereo=stereo, tag="" if index == 0 else "_raw")
        result = part if result is None else result.merge(part)
    return result


def _pixel_weight(has_gt: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """(B, h, w) 1 on every pixel of the samples with ground truth (``has_gt`` (B,)), 0 elsewhere."""
    return has_gt.to(like.dtype)[:, None, None].expand_as(like)


def supervised_depth_loss(volumes: tuple[DepthVolume, ...], bins: torch.Tensor,
                          batch: Mapping[str, torch.Tensor], cfg: LossConfig,
                          scale: float = 1.0) -> LossResult:
    """``sup_disp`` and ``sup_disp_ce`` of frames t and t+1 for every depth output.

    Args:
        volumes: depth volumes of frames t and t+1 batched (2B, K, h, w); the final output
            first, then the raw (teacher) one if any (terms suffixed ``_raw``).
        bins: (K,) disparity bins in pixels of the crop.
        batch: the training batch with its ``gt_*`` targets.
        scale: multiplies every weight (``sup_mix`` in stages 1-2).
    """
    depth = both_frames(batch, "gt_depth")
    fx = torch.cat([batch["intrinsics"][:, 0]] * 2)
    target = sup.target_disparity(depth, fx, torch.cat([batch["baseline"]] * 2), bins)
    weight = _pixel_weight(torch.cat([batch["has_gt"]] * 2), depth) * (depth >= 0).to(depth.dtype)
    weighted, terms = {}, {}
    for index, volume in enumerate(volumes):
        tag = "" if index == 0 else "_raw"
        values = {f"sup_disp{tag}": (cfg.sup_disp, sup.disparity_l1(volume.disparity, target, weight)),
                  f"sup_disp_ce{tag}": (cfg.sup_disp_ce,
                                        sup.disparity_bin_ce(volume.logits, target, bins, weight))}
        for name, (w, value) in values.items():
            weighted[name] = scale * w * value
            terms[name] = value.detach()
    return LossResult(sum(weighted.values()), weighted, terms)


def supervised_motion_loss(iterations: tuple[IterationEstimate, ...],
                           batch: Mapping[str, torch.Tensor], cfg: LossConfig,
                           scale: float = 1.0) -> LossResult:
    """The flow, SE3-field, rigidity and T_ego terms over the N iterations of 1 -> 2.

    The per-pixel terms weigh the moving pixels ``cfg.sup_mover`` times the static ones.
    Logged values are the zeta-free sequence sums (what the weights multiply).
    """
    weight = _pixel_weight(batch["has_gt"], batch["gt_depth1"])
    if cfg.sup_mover != 1.0:
        weight = sup.mover_weight(weight, batch["gt_static"], cfg.sup_mover)
    valid = batch["gt_flow_valid"] & batch["has_gt"][:, None, None]
    flow = sup.flow_sequence_loss([it.flow.permute(0, 3, 1, 2) for it in iterations],
                                  batch["gt_flow"], valid, cfg.sup_gamma, weight=weight)
    twist_t, twist_r = sup.twist_field_loss([it.twist for it in iterations], batch["gt_twist"],
                                            weight, cfg.sup_gamma)
    rigidity = sup.rigidity_bce([it.rigidity for it in iterations], batch["gt_static"], weight,
                                cfg.sup_gamma)
    ego_t, ego_r = sup.ego_motion_loss([it.ego_motion for it in iterations], batch["gt_ego"],
                                       batch["has_gt"], cfg.sup_gamma)
    values = {"sup_flow": (cfg.sup_flow, flow), "sup_twist_t": (cfg.sup_twist_t, twist_t),
              "sup_twist_r": (cfg.sup_twist_r, twist_r),
              "sup_rigidity": (cfg.sup_rigidity, rigidity),
              "sup_ego_t": (cfg.sup_ego_t, ego_t), "sup_ego_r": (cfg.sup_ego_r, ego_r)}
    weighted = {name: scale * w * value for name, (w, value) in values.items()}
    return LossResult(sum(weighted.values()), weighted,
                      {name: value.detach() for name, (_, value) in values.items()})


def _require_targets(batch: Mapping[str, torch.Tensor], what: str) -> None:
    if "has_gt" not in batch:
        raise ValueError(f"{what} needs samples with exact ground truth (a supervised data set)")


def _mixing(batch: Mapping[str, torch.Tensor], cfg: LossConfig) -> bool:
    """Whether stages 1-2 add the supervised terms to this batch."""
    return cfg.sup_mix > 0 and "has_gt" in batch


def height_loss(depth: torch.Tensor, batch: Mapping[str, torch.Tensor], cfg: LossConfig) -> LossResult:
    """``l_h L_h`` of frames t and t+1 batched (``depth`` (2B, h, w) metres on the crops)."""
    value = camera_height_loss(depth, torch.cat([batch["intrinsics"]] * 2),
                               torch.cat([batch["camera_height"]] * 2))
    return LossResult(cfg.l_h * value, {"height": cfg.l_h * value}, {"height": value.detach()})


def _heights(batch: Mapping[str, torch.Tensor], cfg: LossConfig) -> bool:
    """Whether stages 1-2 add the camera-height term to this batch."""
    return cfg.l_h > 0 and "camera_height" in batch


def depth_smoothness(depth: torch.Tensor, image: torch.Tensor, cfg: LossConfig) -> LossResult:
    """``l_s l_sd L_s,d``: first-order edge-aware smoothness of mean-normalised 1 / depth.

    Args:
        depth: (B, h, w) metres. image: (B, 3, h, w).
    """
    value = smoothness_first_order(mean_normalised(1.0 / depth[:, None]), image, cfg.beta)
    weight = cfg.l_s * cfg.l_sd
    return LossResult(weight * value, {"s_d": weight * value}, {"s_d": value.detach()})


def iteration_outputs(iterations: tuple[IterationEstimate, ...],
                      backward: tuple[IterationEstimate, ...],
                      cfg: LossConfig) -> list[IterationOutputs]:
    """The model's per-iteration estimates in the layout of the temporal losses.

    D1_bar is the Z of the estimate's moved points: the model builds them from the frame-1
    depth it was told to detach (``gradient_detach``; run it with ``cfg.gd``), so with GD the
    D1_bar of iterations i < N carries no gradient to the depth network.

    Args:
        iterations, backward: N estimates of the 1 -> 2 and 2 -> 1 directions.
        cfg: ``emr`` decides whether ego/rigidity are passed.
    """
    return [IterationOutputs(
        flow=fwd.flow.permute(0, 3, 1, 2), flow_bwd=bwd.flow.permute(0, 3, 1, 2),
        depth1_bar=fwd.moved[..., 2][:, None], log_field=fwd.twist.permute(0, 3, 1, 2),
        ego=fwd.ego_motion if cfg.emr else None,
        rigidity=fwd.rigidity[:, None] if cfg.emr else None)
        for fwd, bwd in zip(iterations, backward, strict=True)]


def temporal_inputs(output: EMROutput, batch: Mapping[str, torch.Tensor]) -> TemporalInputs:
    """Frames, depths and crop geometry of the 1 -> 2 temporal losses."""
    return TemporalInputs(
        image1=batch["left1"], image2=batch["left2"], depth1=output.depth1[:, None],
        depth2=output.depth2[:, None], intrinsics=batch["intrinsics"],
        full_image2=batch["full_left2"], offset=batch["offset"])


def stage1_loss(model: EMRModel, batch: Mapping[str, torch.Tensor], cfg: LossConfig) -> LossResult:
    """Depth network alone: ``L_d + l_s l_sd L_s,d`` over frames t and t+1."""
    images = both_frames(batch, "left")
    volumes = model.depth_net(images, train_mode=True, frame_width=frame_width(batch))
    bins = model.depth_net.bins_at(frame_width(batch))
    fx = torch.cat([batch["intrinsics"][:, 0]] * 2)
    depth = disparity_to_depth(volumes.final.disparity, fx, torch.cat([batch["baseline"]] * 2))
    result = stereo_depth_loss((volumes.final, *volumes.teacher), bins, batch, cfg,
                               final_is_fine=model.depth_net.distill)
    result = result.merge(depth_smoothness(depth, images, cfg))
    if _heights(batch, cfg):
        result = result.merge(height_loss(depth, batch, cfg))
    if _mixing(batch, cfg):
        result = result.merge(supervised_depth_loss((volumes.final, *volumes.teacher), bins,
                                                    batch, cfg, cfg.sup_mix))
    return result


def _batched_volumes(output: EMROutput) -> list[DepthVolume]:
    """The final and teacher depth volumes of frames t and t+1 batched (2B, ...)."""
    first, second = output.depth_volumes
    volumes = [DepthVolume(*(torch.cat([a, b]) for a, b in zip(first.final, second.final)))]
    volumes += [DepthVolume(*(torch.cat([a, b]) for a, b in zip(t1, t2)))
                for t1, t2 in zip(first.teacher, second.teacher)]
    return volumes


def stage0_loss(model: EMRModel, batch: Mapping[str, torch.Tensor], cfg: LossConfig,
                iters: int) -> LossResult:
    """The supervised warm start: every ``sup_*`` term on the exact ground truth."""
    _require_targets(batch, "stage 0")
    output = model(batch["left1"], batch["left2"], batch["intrinsics"], batch["baseline"], iters,
                   train_mode=True, with_backward=False, gradient_detach=cfg.gd,
                   depth_teacher=cfg.stage2_teacher, frame_width=frame_width(batch))
    bins = model.depth_net.bins_at(frame_width(batch))
    result = supervised_depth_loss(tuple(_batched_volumes(output)), bins, batch, cfg)
    return result.merge(supervised_motion_loss(output.iterations, batch, cfg))


def stage2_loss(model: EMRModel, batch: Mapping[str, torch.Tensor], cfg: LossConfig,
                iters: int) -> LossResult:
    """``L_total`` of the whole model with ``iters`` refinement iterations."""
    output = model(batch["left1"], batch["left2"], batch["intrinsics"], batch["baseline"], iters,
                   train_mode=True, with_backward=True, gradient_detach=cfg.gd,
                   depth_teacher=cfg.stage2_teacher, frame_width=frame_width(batch))
    volumes = tuple(_batched_volumes(output))
    bins = model.depth_net.bins_at(frame_width(batch))
    result = stereo_depth_loss(volumes, bins, batch, cfg, final_is_fine=model.depth_net.distill)
    estimates = iteration_outputs(output.iterations, output.backward[0].iterations, cfg)
    result = result.merge(temporal_loss(temporal_inputs(output, batch), estimates, cfg))
    if _heights(batch, cfg):
        result = result.merge(height_loss(torch.cat([output.depth1, output.depth2]), batch, cfg))
    if _mixing(batch, cfg):
        result = result.merge(supervised_depth_loss(volumes, bins, batch, cfg, cfg.sup_mix))
        result = result.merge(supervised_motion_loss(output.iterations, batch, cfg, cfg.sup_mix))
    return result


class TrainingObjective(nn.Module):
    """The model plus its loss: ``forward(batch, stage) -> (total, terms)``.

    Args:
        model: the network being trained.
        loss: loss weights and switches.
        iters: refinement iterations N of stage 2.
    """

    def __init__(self, model: EMRModel, loss: LossConfig, iters: int) -> None:
        super().__init__()
        self.model, self.loss, self.iters = model, loss, iters

    def forward(self, batch: Mapping[str, torch.Tensor], stage: int
                ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The stage's total loss (scalar) and its terms (detached scalars): each unweighted
        term by name and its contribution to the total as ``w_<name>``."""
        if stage == 0:
            result = stage0_loss(self.model, batch, self.loss, self.iters)
        elif stage == 1:
            result = stage1_loss(self.model, batch, self.loss)
        elif stage == 2:
            result = stage2_loss(self.model, batch, self.loss, self.iters)
        else:
            raise ValueError(f"stage must be 0, 1 or 2, got {stage}")
        weighted = {f"w_{name}": value.detach() for name, value in result.weighted.items()}
        return result.total, {**result.terms, **weighted}
