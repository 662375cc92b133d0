"""Unrolled Cholesky solve: agreement with torch.linalg.solve, gradients, pivot clamp."""

import pytest
import torch

from models_src.geometry.cholesky import cholesky_solve


def random_spd(shape: tuple, n: int, seed: int, dtype=torch.float64) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    a = torch.randn(*shape, n, n, generator=gen, dtype=torch.float64)
    return (a @ a.transpose(-1, -2) + 0.1 * torch.eye(n, dtype=torch.float64)).to(dtype)


def test_golden_2x2():
    # [[4, 2], [2, 3]] x = [2, 1]  ->  x = [0.5, 0]
    x = cholesky_solve(torch.tensor([[4.0, 2.0], [2.0, 3.0]]), torch.tensor([2.0, 1.0]))
    torch.testing.assert_close(x, torch.tensor([0.5, 0.0]))


@pytest.mark.parametrize("shape", [(), (5,), (2, 3, 4)])
@pytest.mark.parametrize("n", [1, 3, 6])
def test_matches_linalg_solve(shape, n):
    matrix = random_spd(shape, n, seed=n)
    rhs = torch.randn(*shape, n, dtype=torch.float64)
    torch.testing.assert_close(cholesky_solve(matrix, rhs), torch.linalg.solve(matrix, rhs), atol=1e-9, rtol=1e-9)


def test_float32_damped_system_like_the_dense_layer():
    # Entries spanning 1e1..1e6, damped as in the layer: H + diag(1e-4 H_ii + 10).
    scale = torch.tensor([1e3, 1e3, 1e1, 1e3, 1e3, 1e2], dtype=torch.float64)
    matrix = random_spd((64,), 6, seed=7) * scale[:, None] * scale[None, :]
    matrix = matrix + torch.diag_embed(1e-4 * torch.diagonal(matrix, dim1=-2, dim2=-1) + 10)
    rhs = torch.randn(64, 6, dtype=torch.float64) * scale
    expected = torch.linalg.solve(matrix, rhs)
    actual = cholesky_solve(matrix.float(), rhs.float()).double()
    assert ((actual - expected).norm(dim=-1) / expected.norm(dim=-1)).max() < 1e-4


def test_reads_only_the_lower_triangle():
    matrix = random_spd((4,), 6, seed=3)
    rhs = torch.randn(4, 6, dtype=torch.float64)
    garbage = matrix + torch.triu(torch.randn(4, 6, 6, dtype=torch.float64), diagonal=1)
    torch.testing.assert_close(cholesky_solve(garbage, rhs), cholesky_solve(matrix, rhs))


def test_gradcheck():
    matrix = random_spd((2,), 6, seed=4)
    rhs = torch.randn(2, 6, dtype=torch.float64, requires_grad=True)
    # Differentiate through a symmetric parametrisation, as H is symmetric in the layer.
    base = torch.linalg.cholesky(matrix).requires_grad_()
    assert torch.autograd.gradcheck(lambda low, b: cholesky_solve(low @ low.transpose(-1, -2), b), (base, rhs))


def test_gradients_match_linalg_solve():
    matrix = random_spd((3,), 6, seed=5)
    rhs = torch.randn(3, 6, dtype=torch.float64)
    weights = torch.randn(3, 6, dtype=torch.float64)
    grads = []
    for solve in (cholesky_solve, torch.linalg.solve):
        m, b = matrix.clone().requires_grad_(), rhs.clone().requires_grad_()
        (solve(0.5 * (m + m.transpose(-1, -2)), b) * weights).sum().backward()
        grads.append((m.grad, b.grad))
    torch.testing.assert_close(grads[0][0], grads[1][0])
    torch.testing.assert_close(grads[0][1], grads[1][1])


def test_singular_system_stays_finite():
    x = cholesky_solve(torch.zeros(2, 6, 6), torch.ones(2, 6))
    assert torch.isfinite(x).all()
