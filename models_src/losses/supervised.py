"""Supervised losses on exact synthetic ground truth (stage 0, and the mixed term of stages 1-2).

Each function is one term; :func:`models_src.train.objective.supervised_loss` weights and sums
them (``LossConfig.sup_*``). ``weight`` arguments are per-pixel (B, h, w) or per-sample (B,)
non-negative weights, masks in {0, 1} unless moving pixels are weighted up (:func:`mover_weight`):
a term is the weighted mean over the pixels (samples) they keep, 0 when they keep none, so a
batch that mixes supervised and unlabelled samples supervises only the first. Per-iteration
terms are summed with RAFT's weights ``gamma^(N - i)`` (:func:`sequence_weights`).

The terms:

- ``disparity_l1``: |d - d_gt| in pixels of the network's input, d_gt = fx B / Z_gt, clamped to
  the depth network's bin range (so the sky, Z = inf, asks for the smallest bin). It is the L1 of
  inverse depth scaled by fx B (one pixel of disparity error weighs the same at every size).
- ``disparity_bin_ce``: cross-entropy of the 49-bin head against a soft two-bin target: the
  clamped d_gt lies between bins k and k + 1 and gets weights linear in disparity, so the
  target's expectation is d_gt itself (the head's disparity is the expectation over bins).
- ``flow_sequence_loss``: RAFT's sequence loss, mean L1 over the two channels at valid pixels
  whose ground truth is under ``max_flow`` pixels.
- ``relative_motion_error`` / ``twist_field_loss`` / ``ego_motion_loss``: the translation
  (metres) and rotation (radians) of ``T_gt^-1 T_pred`` -- the twist of the error transform,
  translation and rotation weighted separately. Per pixel for the SE3 field, per sample for
  T_ego. The field is supervised on the transform itself, not only on the motion it induces
  (RAFT-3D's induced flow + inverse-depth change), because EMR's ego-motion is the rigidity-
  weighted mean of the field's twists: a field whose per-pixel transforms are wrong but induce
  the right flow (a rotation about the pixel's own point) would average to a wrong T_ego. The
  induced flow is supervised as well, by the flow term.
- ``rigidity_bce``: binary cross-entropy of M_r (probability of static) against the static mask.
"""

from __future__ import annotations

from typing import Sequence

import torch

from models_src.geometry.se3 import se3_exp, se3_inverse, se3_log

#: Probabilities are clamped to [EPS, 1 - EPS] in the cross-entropies; norms are smoothed by it.
EPS = 1e-6
#: RAFT's MAX_FLOW: ground-truth flows longer than this (pixels) are not supervised.
MAX_FLOW = 400.0


def sequence_weights(n: int, gamma: float) -> list[float]:
    """RAFT's ``gamma^(N - i)`` for i = 1..N (the last iteration weighs 1)."""
    if n < 1:
        raise ValueError(f"need at least one iteration, got {n}")
    return [gamma ** (n - i) for i in range(1, n + 1)]


def masked_mean(value: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """``sum(value * weight) / sum(weight)`` (0 when the weight is all 0); shapes broadcast."""
    weight = weight.to(value.dtype)
    return (value * weight).sum() / weight.expand_as(value).sum().clamp(min=1.0)


def target_disparity(depth: torch.Tensor, fx: torch.Tensor, baseline: torch.Tensor,
                     bins: torch.Tensor) -> torch.Tensor:
    """``fx B / Z`` (B, h, w) clamped to ``[bins[0], bins[-1]]``; Z = 0 (sky) gives ``bins[0]``."""
    scale = (fx * baseline)[:, None, None]
    disparity = torch.where(depth > 0, scale / depth.clamp(min=EPS), torch.zeros_like(depth))
    return disparity.clamp(float(bins[0]), float(bins[-1]))


def disparity_l1(disparity: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Mean |d - d_gt| (pixels) over ``weight``; all (B, h, w)."""
    return masked_mean((disparity - target).abs(), weight)


def two_bin_target(target: torch.Tensor, bins: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Lower bin index k (B, h, w) and the upper bin's weight in [0, 1] of each clamped d_gt."""
    k = (torch.searchsorted(bins.contiguous(), target.contiguous(), right=True) - 1)
    k = k.clamp(0, bins.numel() - 2)
    low, high = bins[k], bins[k + 1]
    return k, ((target - low) / (high - low)).clamp(0.0, 1.0)


def disparity_bin_ce(logits: torch.Tensor, target: torch.Tensor, bins: torch.Tensor,
                     weight: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of bin logits (B, K, h, w) against the two-bin target of ``target``."""
    k, upper = two_bin_target(target, bins)
    log_prob = torch.log_softmax(logits, dim=1)
    low = log_prob.gather(1, k[:, None])[:, 0]
    high = log_prob.gather(1, (k + 1)[:, None])[:, 0]
    return masked_mean(-((1.0 - upper) * low + upper * high), weight)


def mover_weight(weight: torch.Tensor, static: torch.Tensor, mover: float) -> torch.Tensor:
    """``weight`` (B, h, w) with the moving pixels' (``static`` False) multiplied by ``mover``.

    In a weighted mean this gives the moving objects ``mover`` times their pixel share of the
    term (1 = every pixel alike).
    """
    return torch.where(static, weight, weight * mover)


def flow_sequence_loss(flows: Sequence[torch.Tensor], target: torch.Tensor, valid: torch.Tensor,
                       gamma: float, max_flow: float = MAX_FLOW,
                       weight: torch.Tensor | None = None) -> torch.Tensor:
    """``sum_i gamma^(N-i) mean |F_i - F_gt|`` over valid pixels (F (B, 2, h, w), valid (B, h, w)).

    ``weight`` (B, h, w), if given, weights the valid pixels' mean (:func:`mover_weight`).
    """
    keep = valid & (target.norm(dim=1) < max_flow)
    if weight is not None:
        keep = keep.to(weight.dtype) * weight
    weights = sequence_weights(len(flows), gamma)
    return sum(w * masked_mean((flow - target).abs().mean(dim=1), keep)
               for w, flow in zip(weights, flows))


def _smooth_norm(x: torch.Tensor) -> torch.Tensor:
    """``sqrt(|x|^2 + EPS^2) - EPS`` over the last axis: a norm with a gradient at 0."""
    return torch.sqrt((x * x).sum(-1) + EPS * EPS) - EPS


def relative_motion_error(pred: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Translation (m) and rotation (rad) norms of the twist of ``target^-1 pred`` (both (*, 4, 4))."""
    twist = se3_log(se3_inverse(target) @ pred)
    return _smooth_norm(twist[..., :3]), _smooth_norm(twist[..., 3:])


def twist_field_loss(twists: Sequence[torch.Tensor], target: torch.Tensor, weight: torch.Tensor,
                     gamma: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Sequence-weighted mean translation and rotation error of the SE3 field.

    Args:
        twists: N fields (B, h, w, 6) ``Log T`` [tau, phi] of the iterations.
        target: (B, 6, h, w) ground-truth twist. weight: (B, h, w).
    """
    inverse = se3_exp(-target.permute(0, 2, 3, 1))  # Exp(-xi) = Exp(xi)^-1
    weights = sequence_weights(len(twists), gamma)
    trans, rot = [], []
    for twist in twists:
        error = se3_log(inverse @ se3_exp(twist))
        trans.append(masked_mean(_smooth_norm(error[..., :3]), weight))
        rot.append(masked_mean(_smooth_norm(error[..., 3:]), weight))
    return (sum(w * t for w, t in zip(weights, trans)), sum(w * r for w, r in zip(weights, rot)))


def ego_motion_loss(egos: Sequence[torch.Tensor], target: torch.Tensor, weight: torch.Tensor,
                    gamma: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Sequence-weighted mean translation and rotation error of T_ego (B, 4, 4); weight (B,)."""
    weights = sequence_weights(len(egos), gamma)
    errors = [relative_motion_error(ego, target) for ego in egos]
    return (sum(w * masked_mean(t, weight) for w, (t, _) in zip(weights, errors)),
            sum(w * masked_mean(r, weight) for w, (_, r) in zip(weights, errors)))


def rigidity_bce(rigidities: Sequence[torch.Tensor], static: torch.Tensor, weight: torch.Tensor,
                 gamma: float) -> torch.Tensor:
    """Sequence-weighted BCE of M_r (B, h, w) in (0, 1) against ``static`` (B, h, w) bool."""
    target = static.to(rigidities[0].dtype)
    weights = sequence_weights(len(rigidities), gamma)
    total = 0.0
    for w, rigidity in zip(weights, rigidities):
        p = rigidity.clamp(EPS, 1.0 - EPS)
        total = total + w * masked_mean(-(target * torch.log(p) + (1 - target) * torch.log(1 - p)), weight)
    return total
