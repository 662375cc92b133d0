"""Ego-motion aggregation of EMR-MSF: a rigidity-weighted mean of an SE3 field in se(3).

``T_ego = Exp( sum_p M_r(p) Log T(p) / (sum_p M_r(p) + eps) )`` with lietorch's Log
convention (``tau = V(phi)^-1 t``). Transforms are never averaged as matrices.
"""

import torch

from models_src.geometry.se3 import se3_exp, se3_log


def mean_twist(twist: torch.Tensor, mask: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """Weighted mean of a twist field: ``sum M_r xi / (sum M_r + eps)``.

    Args:
        twist: ``(B, H, W, 6)`` ``[tau, phi]`` per pixel (``Log T``).
        mask: ``(B, H, W)`` non-negative weights (the rigidity mask ``M_r``).
        eps: added to the weight sum (an all-zero mask gives the zero twist).

    Returns:
        ``(B, 6)``: ``Log T_ego``.
    """
    weights = mask[..., None]
    return (weights * twist).sum((1, 2)) / (weights.sum((1, 2)) + eps)


def aggregate_ego_motion(transform: torch.Tensor, mask: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """Weighted mean motion of an SE3 field.

    Args:
        transform: ``(B, H, W, 4, 4)`` camera 1 -> camera 2 per pixel.
        mask: ``(B, H, W)`` non-negative weights (the rigidity mask ``M_r``).
        eps: added to the weight sum (an all-zero mask gives the identity).

    Returns:
        ``T_ego (B, 4, 4)``.
    """
    return se3_exp(mean_twist(se3_log(transform), mask, eps))
