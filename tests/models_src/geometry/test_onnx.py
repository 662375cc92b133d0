"""Every geometry op exports to ONNX opset 17 (TorchScript exporter) and onnxruntime agrees.

Each op is traced on one input sample and compared on another of the same shape, so a
value baked into the graph by tracing would show up as a mismatch.
"""

import math

import onnx
import pytest
import torch

from models_src.geometry import cholesky, dense_se3, ego, projective, se3, upsample
from models_src.geometry.corr import CorrPyramid
from tests.models_src.geometry.helpers import (export_onnx, intrinsics, random_depth, random_twists,
                                               relative_error, run_onnx)

#: Relative error allowed between onnxruntime and torch (max abs diff / max abs value).
REL_TOL = 1e-4
H8, W8 = 12, 20  # a 160x96 input at 1/8


def _twists(seed):
    xi = random_twists(64, seed, max_angle=3.0, dtype=torch.float32)
    xi[0, 3:] = 0.0  # zero rotation
    xi[1, 3:] = xi[1, 3:] / xi[1, 3:].norm() * (math.pi - 1e-3)  # near pi
    return xi


def _field(seed, scale=0.05):
    return se3.se3_exp(scale * random_twists(H8 * W8, seed, dtype=torch.float32)).reshape(1, H8, W8, 4, 4)


def _spd(seed):
    gen = torch.Generator().manual_seed(seed)
    a = torch.randn(1, H8, W8, 6, 6, generator=gen) * 30
    return dense_se3.damp(a @ a.transpose(-1, -2), 1e-4, 10.0), torch.randn(1, H8, W8, 6, generator=gen)


def _dense_inputs(seed):
    gen = torch.Generator().manual_seed(seed)
    k = intrinsics()
    points = projective.backproject(random_depth(1, H8, W8, seed), k)
    target = projective.project(se3.se3_act(se3.se3_exp(torch.tensor([0.05, 0.0, 0.1, 0.0, 0.02, 0.0])), points), k)
    target = target + 0.2 * torch.randn(1, H8, W8, 3, generator=gen)
    return (_field(seed), points, target, torch.rand(1, H8, W8, 3, generator=gen),
            torch.randn(1, H8, W8, 16, generator=gen), k)


def _corr_inputs(seed):
    gen = torch.Generator().manual_seed(seed)
    coords = torch.rand(1, H8, W8, 2, generator=gen) * torch.tensor([W8 + 8.0, H8 + 8.0]) - 4.0
    return torch.randn(1, 32, H8, W8, generator=gen), torch.randn(1, 32, H8, W8, generator=gen), coords


CASES = {
    "se3_exp": (se3.se3_exp, lambda s: (_twists(s),)),
    "se3_log": (se3.se3_log, lambda s: (se3.se3_exp(_twists(s)),)),
    "cholesky_solve": (cholesky.cholesky_solve, _spd),
    "dense_se3_step": (lambda *a: dense_se3.dense_se3_step(*a), _dense_inputs),
    "corr_pyramid": (lambda f1, f2, c: CorrPyramid(f1, f2)(c), _corr_inputs),
    "upsample_se3": (lambda t, m: upsample.upsample_se3(t, m), lambda s: (_field(s), torch.randn(1, 576, H8, W8))),
    "convex_upsample": (lambda x, m: upsample.convex_upsample(x, m, 8),
                        lambda s: (torch.randn(1, 3, H8, W8), torch.randn(1, 576, H8, W8))),
    "aggregate_ego_motion": (ego.aggregate_ego_motion, lambda s: (_field(s), torch.rand(1, H8, W8))),
    "induced_flow": (projective.induced_flow, lambda s: (_field(s, 0.2), random_depth(1, H8, W8, s), intrinsics())),
}


@pytest.mark.parametrize("name", list(CASES))
def test_onnxruntime_matches_torch(name):
    fn, make_inputs = CASES[name]
    model = export_onnx(fn, make_inputs(0))
    ops = {node.op_type for node in onnx.load_from_string(model).graph.node}
    assert not ops & {"PythonOp", "ATen", "GridSample", "Einsum"}, ops
    args = make_inputs(1)
    expected = fn(*args)
    expected = expected if isinstance(expected, tuple) else (expected,)
    actual = run_onnx(model, args)
    assert len(actual) == len(expected)
    for out, ref in zip(actual, expected):
        assert relative_error(out, ref) <= REL_TOL
