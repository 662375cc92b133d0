"""Dense-SE3 layer: the normal equations against a per-pair oracle, tiling, motion recovery."""

import pytest
import torch

from models_src.geometry import dense_se3, projective, se3
from tests.models_src.geometry.helpers import intrinsics, random_depth, random_twists

MOTION_A = torch.tensor([0.05, -0.02, 0.10, 0.010, 0.020, -0.015])
MOTION_B = torch.tensor([-0.08, 0.03, -0.05, -0.020, 0.010, 0.030])


def _oracle(transform, points, target, weight, embedding, k, gates):
    """H, b pair by pair, with J from autograd of pi(Exp(xi) p) at xi = 0."""
    _, height, width = points.shape[:3]
    fx, fy, cx, cy = k[0].tolist()

    def pi(p):
        return torch.stack([fx * p[0] / p[2] + cx, fy * p[1] / p[2] + cy, 1 / p[2]])

    hess = torch.zeros(height, width, 6, 6, dtype=torch.float64)
    grad = torch.zeros(height, width, 6, dtype=torch.float64)
    for i in range(height * width):
        r1, c1 = divmod(i, width)
        for j in range(height * width):
            r2, c2 = divmod(j, width)
            if max(abs(r1 - r2), abs(c1 - c2)) > gates.radius:
                continue
            p = se3.se3_act(transform[0, r1, c1], points[0, r2, c2])
            res = target[0, r2, c2] - pi(p) if p[2] >= gates.min_depth else None
            if res is None or res[0].abs() > gates.max_residual or res[1].abs() > gates.max_residual:
                continue
            a = torch.sigmoid(-(embedding[0, r1, c1] - embedding[0, r2, c2]).square().sum())
            jac = torch.autograd.functional.jacobian(lambda x: pi(se3.se3_act(se3.se3_exp(x), p)),
                                                     torch.zeros(6, dtype=torch.float64))
            w = a * weight[0, r2, c2]
            hess[r1, c1] += jac.T @ (w[:, None] * jac)
            grad[r1, c1] += jac.T @ (w * res)
    return hess, grad


def _tiny_problem(seed: int):
    """3x4 field, with one target far off (residual gate) and one point sent behind Z = 0.1."""
    gen = torch.Generator().manual_seed(seed)
    k = intrinsics(dtype=torch.float64)
    points = projective.backproject(random_depth(1, 3, 4, seed=seed, dtype=torch.float64), k)
    transform = se3.se3_exp(0.05 * random_twists(12, seed=seed)).reshape(1, 3, 4, 4, 4)
    transform[0, 2, 3, 2, 3] = -points[0, 2, 3, 2] + 0.05  # T_(2,3) X_(2,3) has Z < 0.1
    target = projective.project(points, k) + 0.5 * torch.randn(1, 3, 4, 3, generator=gen, dtype=torch.float64)
    target[0, 0, 1, 0] += 40.0  # |r_u| > 30 for every i
    weight = torch.rand(1, 3, 4, 3, generator=gen, dtype=torch.float64)
    embedding = torch.randn(1, 3, 4, 5, generator=gen, dtype=torch.float64)
    return transform, points, target, weight, embedding, k


GATES = dense_se3.Gates(radius=1, min_depth=0.1, max_residual=30.0)


def test_normal_equations_match_pairwise_oracle():
    args = _tiny_problem(seed=0)
    hess, grad = dense_se3.build_normal_equations(*args, gates=GATES, tile=(2, 3))
    ref_hess, ref_grad = _oracle(*args, GATES)
    torch.testing.assert_close(hess[0], ref_hess, rtol=1e-10, atol=1e-8)
    torch.testing.assert_close(grad[0], ref_grad, rtol=1e-10, atol=1e-8)


def _random_field(height: int, width: int, seed: int):
    """A float64 problem on a height x width field: small random motions, noisy targets."""
    k = intrinsics(dtype=torch.float64)
    points = projective.backproject(random_depth(1, height, width, seed=seed, dtype=torch.float64), k)
    transform = se3.se3_exp(0.05 * random_twists(height * width, seed=seed + 1)).reshape(1, height, width, 4, 4)
    target = projective.project(points, k) + 0.3 * torch.randn(1, height, width, 3, dtype=torch.float64)
    weight = torch.rand(1, height, width, 3, dtype=torch.float64)
    return transform, points, target, weight, torch.randn(1, height, width, 4, dtype=torch.float64), k


@pytest.mark.parametrize("tile", [(1, 1), (2, 3), (5, 4), (12, 7)])
def test_tiling_does_not_change_the_system(tile):
    # radius 2 on 12x7: the rectangles of j are cut in both directions, differently per tile.
    args = _random_field(12, 7, seed=1)
    gates = dense_se3.Gates(radius=2)
    hess, grad = dense_se3.build_normal_equations(*args, gates=gates, tile=tile)
    # One tile with the radius past the grid: every j in one block, the window mask alone.
    ref_hess, ref_grad = dense_se3.build_normal_equations(*args, gates=gates, tile=(12, 7))
    torch.testing.assert_close(hess, ref_hess, rtol=1e-12, atol=1e-9)
    torch.testing.assert_close(grad, ref_grad, rtol=1e-12, atol=1e-9)


def _pair_share(bands, height, width):
    pairs = sum((ir.stop - ir.start) * (ic.stop - ic.start) * (jr.stop - jr.start) * (jc.stop - jc.start)
                for band in bands for ir, ic, jr, jc in band)
    return pairs / (height * width) ** 2


@pytest.mark.parametrize("size, share, merged", [
    ((15, 50), 0.968, True),    # 400x120 at 1/8: the windows reach nearly every pair already
    ((12, 40), 1.0, True),      # 320x96: every tile's rectangle is the whole field
    ((24, 80), 0.775, False),   # 640x192: the tiles save a quarter of the pairs; kept
])
def test_tiles_merge_into_one_pass_only_where_they_reach_nearly_every_pair(size, share, merged):
    height, width = size
    tiled = dense_se3.plan_tiles(height, width, (12, 20), 32, merge=False)
    assert _pair_share(tiled, height, width) == pytest.approx(share, abs=5e-4)
    covered = [(r, c) for band in tiled for ir, ic, _, _ in band for r in range(ir.start, ir.stop)
               for c in range(ic.start, ic.stop)]
    assert sorted(covered) == [(r, c) for r in range(height) for c in range(width)]
    plan = dense_se3.plan_tiles(height, width, (12, 20), 32)
    assert (plan == [[(slice(0, height), slice(0, width)) * 2]]) is merged
    assert (plan == tiled) is not merged


def test_the_merged_pass_without_grad_gives_the_tiled_system():
    # radius 5 on 6x8 with (3, 4) tiles: the rectangles hold >= 90 % of the pairs, so no-grad merges.
    args = _random_field(6, 8, seed=3)
    gates = dense_se3.Gates(radius=5)
    assert len(dense_se3.plan_tiles(6, 8, (3, 4), 5)) == 1
    assert len(dense_se3.plan_tiles(6, 8, (3, 4), 5, merge=False)) == 2
    tiled = dense_se3.build_normal_equations(*args, gates=gates, tile=(3, 4))
    with torch.no_grad():
        merged = dense_se3.build_normal_equations(*args, gates=gates, tile=(3, 4))
    for a, b in zip(tiled, merged):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-9)


def test_window_radius_limits_the_pairs():
    # Radius 0: only i = j contributes, so H_i is that pixel's own J^T W J.
    args = _tiny_problem(seed=6)
    gates = dense_se3.Gates(radius=0, max_residual=30.0)
    hess, _ = dense_se3.build_normal_equations(*args, gates=gates, tile=(2, 2))
    ref_hess, _ = _oracle(*args, gates)
    torch.testing.assert_close(hess[0], ref_hess, rtol=1e-10, atol=1e-8)
    assert hess.abs().sum() > 0


def test_step_is_scaled_embedding_damped_solve_left_update():
    transform, points, target, weight, embedding, k = _tiny_problem(seed=7)
    out = dense_se3.dense_se3_step(transform, points, target, weight, embedding, k, radius=1, max_residual=30.0,
                                   lm=1e-3, ep=2.0)
    hess, grad = dense_se3.build_normal_equations(transform, points, target, weight, embedding / 8, k, gates=GATES)
    damped = hess + torch.diag_embed(1e-3 * torch.diagonal(hess, dim1=-2, dim2=-1) + 2.0)
    expected = se3.se3_exp(torch.linalg.solve(damped, grad)) @ transform
    torch.testing.assert_close(out, expected)


def _scene(motion_of_column, height=12, width=20):
    """Exact targets of a rigid motion per column, float32, identity initial field."""
    k = intrinsics()
    points = projective.backproject(random_depth(1, height, width, seed=3), k)
    motions = torch.stack([se3.se3_exp(motion_of_column(c)) for c in range(width)])  # (w, 4, 4)
    truth = motions[None, None].expand(1, height, width, 4, 4)
    target = projective.project(se3.se3_act(truth, points), k)
    start = torch.eye(4).expand(1, height, width, 4, 4)
    return start, points, target, truth, k


def _iterate(field, points, target, embedding, k, steps):
    weight = torch.ones_like(points)
    for _ in range(steps):
        field = dense_se3.dense_se3_step(field, points, target, weight, embedding, k)
    return field


def test_recovers_one_rigid_motion():
    start, points, target, truth, k = _scene(lambda c: MOTION_A)
    field = _iterate(start, points, target, torch.zeros(1, 12, 20, 8), k, steps=5)
    err = (se3.se3_log(field) - se3.se3_log(truth)).abs().max()
    assert err < 1e-5, err


def test_one_step_from_a_far_start_is_a_left_update():
    # Truth = Exp(delta) T0 with T0 far from the identity. The left update removes all but
    # 2.4% of delta in one step; a right update (T0 Exp(dx)) leaves 14%, as Ad_T0 != I.
    k = intrinsics()
    points = projective.backproject(random_depth(1, 12, 20, seed=3), k)
    start = se3.se3_exp(torch.tensor([1.5, -1.0, 0.5, 0.4, -0.5, 0.3])).expand(1, 12, 20, 4, 4)
    delta = torch.tensor([0.03, 0.02, -0.04, 0.01, -0.015, 0.02])
    truth = se3.se3_exp(delta) @ start
    target = projective.project(se3.se3_act(truth, points), k)
    field = dense_se3.dense_se3_step(start, points, target, torch.ones_like(points), torch.zeros(1, 12, 20, 4), k)
    remaining = se3.se3_log(field @ se3.se3_inverse(truth)).abs().max()
    assert remaining < 0.06 * delta.abs().max(), remaining


def test_recovers_two_motions_with_distinct_embeddings():
    start, points, target, truth, k = _scene(lambda c: MOTION_A if c < 10 else MOTION_B)
    # One-hot embeddings of norm 24: after the reference's /8, ||e_i - e_j||^2 = 18 across
    # regions (affinity 1.5e-8) and 0 within a region (affinity 0.5).
    embedding = torch.zeros(1, 12, 20, 8)
    embedding[..., :10, 0] = 24.0
    embedding[..., 10:, 1] = 24.0
    field = _iterate(start, points, target, embedding, k, steps=6)
    err = (se3.se3_log(field) - se3.se3_log(truth)).abs().max()
    assert err < 1e-4, err
    # Without the embeddings one motion would be fitted to both regions.
    mixed = _iterate(start, points, target, torch.zeros(1, 12, 20, 8), k, steps=3)
    assert (se3.se3_log(mixed) - se3.se3_log(truth)).abs().max() > 1e-2


@pytest.mark.parametrize("detach_input", [True, False])
def test_detach_input_flag(detach_input):
    start, points, target, _, k = _scene(lambda c: MOTION_A, height=4, width=6)
    field = start.clone().requires_grad_()
    embedding = torch.zeros(1, 4, 6, 3, requires_grad=True)
    weight = torch.ones(1, 4, 6, 3, requires_grad=True)
    out = dense_se3.dense_se3_step(field, points, target, weight, embedding, k, detach_input=detach_input)
    out.square().sum().backward()
    assert (field.grad is None) == detach_input
    assert torch.isfinite(weight.grad).all() and weight.grad.abs().sum() > 0


def test_gradcheck_target_weight_embedding():
    transform, points, target, weight, embedding, k = _tiny_problem(seed=4)
    target, weight, embedding = (t.requires_grad_() for t in (target, weight, embedding))

    def solve(tgt, wts, emb):
        return dense_se3.dense_se3_step(transform, points, tgt, wts, emb, k, radius=1, max_residual=30.0, tile=(2, 2))

    assert torch.autograd.gradcheck(solve, (target, weight, embedding), fast_mode=True)


def test_checkpointed_tiles_give_the_same_gradients():
    transform, points, target, weight, embedding, k = _tiny_problem(seed=5)
    grads = []
    for use_checkpoint in (False, True):
        tgt, emb = target.clone().requires_grad_(), embedding.clone().requires_grad_()
        out = dense_se3.dense_se3_step(transform, points, tgt, weight, emb, k, radius=1, tile=(1, 2),
                                       max_residual=30.0, use_checkpoint=use_checkpoint)
        out.sum().backward()
        grads.append((tgt.grad, emb.grad))
    torch.testing.assert_close(grads[0], grads[1])


def test_invalid_points_leave_the_field_finite():
    start, points, target, _, k = _scene(lambda c: MOTION_A, height=4, width=6)
    points = points.clone()
    points[0, 1, 2] = 0.0  # zero depth: T_i X_j = t_i, Z = 0 < min_depth for every i
    target = target.clone()
    target[0, 2, 2] = float("1e30")
    out = dense_se3.dense_se3_step(start, points, target, torch.ones_like(points), torch.zeros(1, 4, 6, 2), k)
    assert torch.isfinite(out).all()
