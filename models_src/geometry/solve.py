"""Batched small SPD solves as whole-tensor ops, exportable to ONNX.

ONNX has no Cholesky or linear-solve op (onnx/onnx#5570), so the Dense-SE3 layer's per-pixel
6x6 system is solved by Gauss-Jordan elimination on the augmented matrix ``[A | b]``, one step
per column, each step a few ops over the whole ``(*, n, n + 1)`` tensor: about 80 nodes for
n = 6 besides constants, against about 220 for a Cholesky factorisation written out entry by
entry (what this module held before; DESIGN.md's recipe).

Without row exchanges, the j-th pivot of the elimination is the Schur complement
``A_jj - sum_k L_jk^2``: the square of the Cholesky factor's j-th diagonal entry. It is floored
at ``pivot_eps`` as that factorisation floored it before its square root, so an indefinite or
singular system stays finite and, for SPD input, the two solve the same system. Autograd
through the ops gives the implicit solve's gradients (``db = H^-1 g``, ``dH = -db x^T``).
"""

import torch

#: Lower bound on a pivot. lietorch's kernel clamps its Cholesky pivot to a negative epsilon
#: (``sqrt(-EPS)`` = NaN on indefinite input); a positive floor keeps an indefinite or singular
#: system finite instead.
PIVOT_EPS = 1e-10


def spd_solve(matrix: torch.Tensor, rhs: torch.Tensor, *, pivot_eps: float = PIVOT_EPS) -> torch.Tensor:
    """Solve ``A x = b`` for symmetric positive definite ``A``.

    Only the lower triangle of ``A`` is read (the upper one is its mirror). The graph grows
    as ``n``; it is meant for the 6x6 systems of the Dense-SE3 layer.

    Args:
        matrix: ``(*, n, n)`` SPD.
        rhs: ``(*, n)``.
        pivot_eps: floor on each pivot.

    Returns:
        ``x (*, n)``.
    """
    n = matrix.shape[-1]
    symmetric = torch.tril(matrix) + torch.tril(matrix, -1).transpose(-1, -2)
    aug = torch.cat([symmetric, rhs[..., None]], -1)  # (*, n, n + 1)
    eye = torch.eye(n, dtype=matrix.dtype, device=matrix.device)
    for j in range(n):
        row = aug[..., j:j + 1, :]
        row = row / row[..., j:j + 1].clamp(min=pivot_eps)  # row j over its pivot
        unit = eye[:, j:j + 1]  # (n, 1): row j is replaced by that row, the others eliminated
        aug = (aug - aug[..., :, j:j + 1] * row) * (1.0 - unit) + unit * row
    return aug[..., n]
