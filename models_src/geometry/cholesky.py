"""Batched small SPD solves, unrolled into elementwise ops.

ONNX has no Cholesky or linear-solve op (onnx/onnx#5570), so the Dense-SE3 layer's
per-pixel 6x6 system is solved with a Cholesky factorisation written out entry by entry:
each entry of ``L`` is a tensor over the batch, and every step is a Mul/Sub/Div/Sqrt.
Autograd through the unrolled ops gives the same gradients as an implicit solve
(``db = H^-1 g``, ``dH = -db x^T``).
"""

import torch

#: Lower bound on a Cholesky pivot before its square root. lietorch's kernel clamps to a
#: negative epsilon (``sqrt(-EPS)`` = NaN on indefinite input); a positive floor keeps an
#: indefinite or singular system finite instead.
PIVOT_EPS = 1e-10


def cholesky_solve(matrix: torch.Tensor, rhs: torch.Tensor, *, pivot_eps: float = PIVOT_EPS) -> torch.Tensor:
    """Solve ``A x = b`` for symmetric positive definite ``A``, unrolled for a static size.

    Only the lower triangle of ``A`` is read. The unrolled graph grows as ``n^3``; it is
    meant for the 6x6 systems of the Dense-SE3 layer (about 150 elementwise nodes).

    Args:
        matrix: ``(*, n, n)`` SPD.
        rhs: ``(*, n)``.
        pivot_eps: floor on each pivot ``A_jj - sum_k L_jk^2`` before its square root.

    Returns:
        ``x (*, n)``.
    """
    n = matrix.shape[-1]
    a = [row.unbind(-1) for row in matrix.unbind(-2)]
    b = rhs.unbind(-1)
    low = [[None] * n for _ in range(n)]
    for j in range(n):
        pivot = _subtract(a[j][j], (low[j][k] * low[j][k] for k in range(j)))
        low[j][j] = torch.sqrt(pivot.clamp(min=pivot_eps))
        for i in range(j + 1, n):
            low[i][j] = _subtract(a[i][j], (low[i][k] * low[j][k] for k in range(j))) / low[j][j]
    y = [None] * n
    for i in range(n):
        y[i] = _subtract(b[i], (low[i][k] * y[k] for k in range(i))) / low[i][i]
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = _subtract(y[i], (low[k][i] * x[k] for k in range(i + 1, n))) / low[i][i]
    return torch.stack(x, -1)


def _subtract(first: torch.Tensor, terms) -> torch.Tensor:
    """``first - sum(terms)`` without a leading ``0 +`` node."""
    for term in terms:
        first = first - term
    return first
