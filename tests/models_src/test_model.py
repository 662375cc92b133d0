"""EMRModel: outputs, train-mode extras, depth unit of the SE3 layer, tracing, numpy oracle,
checkpoint round trip."""

import numpy as np
import pytest
import torch

import models_src.model as model_module
from emr_infer.geometry.camera import Intrinsics
from emr_infer.geometry.motion import motion_from_se3_field
from models_src.build import build_model
from models_src.config import compact, config_from_dict, paper, to_dict
from models_src.geometry.se3 import se3_exp
from models_src.model import INTERNAL_DEPTH_PER_METRE, EMROutput, scale_translation

FIELDS = ("depth1", "depth2", "disparity1", "disparity2", "se3_field", "ego_motion", "rigidity",
          "flow", "depth_change", "scene_flow")


def _pair(width, height, batch=1, seed=0, dtype=torch.float32):
    g = torch.Generator().manual_seed(seed)
    images = torch.rand(2, batch, 3, height, width, generator=g, dtype=dtype)
    fx = 721.5 * width / 1242  # KITTI's focal length at this width
    intrinsics = torch.tensor([[fx, fx, width / 2 - 0.5, height / 2 - 0.5]], dtype=dtype)
    return images[0], images[1], intrinsics.repeat(batch, 1), torch.full((batch,), 0.54,
                                                                           dtype=dtype)


def _shapes(batch, height, width):
    hw = (batch, height, width)
    return dict(depth1=hw, depth2=hw, disparity1=hw, disparity2=hw, se3_field=hw + (4, 4),
                ego_motion=(batch, 4, 4), rigidity=hw, flow=hw + (2,), depth_change=hw,
                scene_flow=hw + (3,))


@pytest.fixture(scope="module")
def compact_model():
    torch.manual_seed(0)
    return build_model(compact()).eval()


@pytest.mark.parametrize("width,height,batch,iters", [(640, 192, 1, 1), (320, 96, 2, 2)])
def test_compact_eval_outputs(compact_model, width, height, batch, iters):
    image1, image2, intrinsics, baseline = _pair(width, height, batch)
    with torch.no_grad():
        out = compact_model(image1, image2, intrinsics, baseline, iters=iters)
    assert isinstance(out, EMROutput)
    assert {k: tuple(getattr(out, k).shape) for k in FIELDS} == _shapes(batch, height, width)
    for name in FIELDS:
        assert torch.isfinite(getattr(out, name)).all(), name
    assert out.iterations == () and out.depth_volumes == () and out.backward == ()
    assert ((out.rigidity > 0) & (out.rigidity < 1)).all()
    bins = compact_model.depth_net.bins_at(width)
    assert ((out.disparity1 >= bins[0]) & (out.disparity1 <= bins[-1])).all()
    fx_b = (intrinsics[:, 0] * baseline)[:, None, None]
    assert torch.allclose(out.depth2 * out.disparity2, fx_b.expand_as(out.depth2), rtol=1e-5)


@pytest.mark.slow
def test_paper_forward_640x192():
    torch.manual_seed(0)
    model = build_model(paper()).eval()
    with torch.no_grad():
        out = model(*_pair(640, 192), iters=2)
    assert {k: tuple(getattr(out, k).shape) for k in FIELDS} == _shapes(1, 192, 640)
    assert all(torch.isfinite(getattr(out, k)).all() for k in FIELDS)


@pytest.fixture(scope="module")
def train_model():
    torch.manual_seed(0)
    return build_model(compact()).train()


def test_train_mode_returns_iterations_volumes_and_backward(train_model):
    out = train_model(*_pair(128, 64), iters=2, train_mode=True, with_backward=True)
    assert len(out.iterations) == 2 and len(out.backward) == 1
    assert len(out.backward[0].iterations) == 2
    first = out.iterations[0]
    assert first.twist.shape == (1, 64, 128, 6) and first.flow.shape == (1, 64, 128, 2)
    assert first.moved.shape == (1, 64, 128, 3)
    assert first.rigidity.shape == (1, 64, 128) and first.ego_motion.shape == (1, 4, 4)
    assert torch.equal(out.iterations[-1].flow, out.flow)
    assert len(out.depth_volumes) == 2
    for volumes in out.depth_volumes:
        assert volumes.final.prob.shape == (1, 49, 64, 128) and len(volumes.teacher) == 1
    assert torch.equal(out.depth_volumes[1].final.disparity, out.disparity2)
    assert out.backward[0].flow.shape == (1, 64, 128, 2)
    # The backward direction only feeds the occlusion check: flow-only until its last iteration.
    assert out.backward[0].iterations[0].rigidity is None
    assert out.backward[0].iterations[-1].ego_motion.shape == (1, 4, 4)


def _depth_net_grad_norm(model):
    return sum(float(p.grad.abs().sum()) for p in model.depth_net.parameters()
               if p.grad is not None)


@pytest.mark.parametrize("iteration,gradient_detach,reaches_depth", [
    (0, True, False), (-1, True, True), (0, False, True)])
def test_gradient_detachment(train_model, iteration, gradient_detach, reaches_depth):
    train_model.zero_grad(set_to_none=True)
    out = train_model(*_pair(128, 64), iters=2, train_mode=True,
                      gradient_detach=gradient_detach)
    out.iterations[iteration].flow.abs().sum().backward()
    assert (_depth_net_grad_norm(train_model) > 0) == reaches_depth


class _FakeStep:
    """Stands in for dense_se3_step: records its inputs, returns a fixed field."""

    def __init__(self, twist):
        self.twist, self.calls = twist, []

    def __call__(self, field, points, target, weight, embedding, intrinsics, **options):
        self.calls.append(dict(field=field, points=points, options=options))
        b, h, w = points.shape[:3]
        return se3_exp(self.twist.to(points.dtype).expand(b, h, w, 6))


def test_se3_layer_runs_in_the_internal_depth_unit(compact_model, monkeypatch):
    assert INTERNAL_DEPTH_PER_METRE == pytest.approx(0.1 / 0.54) == pytest.approx(0.185185, 1e-5)
    t_metric = torch.tensor([0.3, -0.1, 1.2])
    fake = _FakeStep(torch.cat([t_metric * INTERNAL_DEPTH_PER_METRE, torch.zeros(3)]))
    monkeypatch.setattr(model_module, "dense_se3_step", fake)
    with torch.no_grad():
        out = compact_model(*_pair(320, 96), iters=2)
    # way in: the layer sees depth1[3::8, 3::8] x the constant, and its reference gates
    points_z = fake.calls[0]["points"][..., 2]
    assert torch.allclose(points_z, out.depth1[:, 3::8, 3::8] * INTERNAL_DEPTH_PER_METRE)
    assert fake.calls[0]["options"]["min_depth"] == 0.1
    assert torch.equal(fake.calls[0]["field"], torch.eye(4).expand(1, 12, 40, 4, 4))
    # way out: the field (away from the zero-padded border cells) is the metric motion
    inner = (slice(None), slice(8, -8), slice(8, -8))
    assert torch.allclose(out.se3_field[inner][..., :3, 3], t_metric.expand(1, 80, 304, 3),
                          atol=1e-5)
    assert torch.allclose(out.scene_flow[inner], t_metric.expand(1, 80, 304, 3), atol=1e-5)
    assert torch.allclose(out.depth_change[inner], torch.full((1, 80, 304), 1.2), atol=1e-5)


def test_refinement_starts_from_zero_embeddings(compact_model):
    seen = []
    hook = compact_model.update_block.register_forward_pre_hook(
        lambda module, args, kwargs: seen.append(kwargs), with_kwargs=True)
    try:
        with torch.no_grad():
            compact_model(*_pair(128, 64), iters=2)
    finally:
        hook.remove()
    assert len(seen) == 2
    assert not seen[0]["mask_emb"].any() and not seen[0]["ae"].any()
    assert seen[0]["mask_emb"].shape == (1, 16, 8, 16)
    assert seen[1]["mask_emb"].abs().sum() > 0  # the head's output is fed back


def test_scale_translation():
    field = se3_exp(torch.tensor([[1.0, 2.0, 3.0, 0.1, 0.2, 0.3]]))
    scaled = scale_translation(field, 0.5)
    assert torch.equal(scaled[..., :3, :3], field[..., :3, :3])
    assert torch.allclose(scaled[..., :3, 3], 0.5 * field[..., :3, 3])
    assert torch.equal(scaled[..., 3, :], field[..., 3, :])


class _Fixed(torch.nn.Module):
    def __init__(self, model, iters):
        super().__init__()
        self.model, self.iters = model, iters

    def forward(self, image1, image2, intrinsics, baseline):
        return tuple(self.model(image1, image2, intrinsics, baseline, self.iters)[:10])


@pytest.mark.filterwarnings("ignore::torch.jit.TracerWarning")
def test_traced_run_equals_eager(compact_model):
    wrapped = _Fixed(compact_model, iters=2)
    with torch.no_grad():
        traced = torch.jit.trace(wrapped, _pair(128, 64, seed=1), check_trace=False)
        other = _pair(128, 64, seed=2)  # new values: no data-dependent control flow was frozen
        other[2][:, 0] *= 1.1
        eager = wrapped(*other)
        with torch.jit.optimized_execution(False):  # the plain interpreter; same graph
            replay = traced(*other)
    for name, a, b in zip(FIELDS, eager, replay):
        assert torch.allclose(a, b, rtol=1e-5, atol=1e-5), name


def test_flow_and_scene_flow_agree_with_numpy_oracle(monkeypatch):
    # float64 model; a fake Dense-SE3 step returns a large varying motion so that flows are
    # tens of pixels; tolerance 1e-8 (pixels, metres).
    torch.manual_seed(0)
    model = build_model(compact()).double().eval()
    g = torch.Generator().manual_seed(3)
    twist = (torch.rand(1, 8, 16, 6, generator=g, dtype=torch.float64) - 0.5)
    twist = twist * torch.tensor([0.4, 0.4, 0.6, 0.1, 0.1, 0.1], dtype=torch.float64)
    monkeypatch.setattr(model_module, "dense_se3_step", _FakeStep(twist))
    image1, image2, intrinsics, baseline = _pair(128, 64, dtype=torch.float64)
    with torch.no_grad():
        out = model(image1, image2, intrinsics, baseline, iters=1)
    fx, fy, cx, cy = intrinsics[0].tolist()
    oracle = motion_from_se3_field(out.depth1[0].numpy(), out.se3_field[0].numpy(),
                                   Intrinsics(fx, fy, cx, cy), 0.54)
    assert np.abs(oracle.flow).max() > 5.0
    valid = oracle.valid & (out.depth1[0].numpy() > 0.05) & (oracle.depth2 > 0.05)
    assert valid.mean() > 0.9
    np.testing.assert_allclose(out.flow[0].numpy()[valid], oracle.flow[valid], atol=1e-8)
    np.testing.assert_allclose(out.scene_flow[0].numpy(), oracle.scene_flow, atol=1e-8)
    np.testing.assert_allclose(out.depth_change[0].numpy()[valid], oracle.depth_change[valid],
                               atol=1e-8)


def test_checkpoint_round_trip(tmp_path):
    torch.manual_seed(1)
    model = build_model(compact()).eval()
    path = tmp_path / "emr.pt"
    torch.save({"config": to_dict(model.config), "state_dict": model.state_dict()}, path)
    checkpoint = torch.load(path, weights_only=True)
    torch.manual_seed(2)  # a different initialisation, overwritten by the load
    restored = build_model(config_from_dict(checkpoint["config"]))
    restored.load_state_dict(checkpoint["state_dict"], strict=True)
    restored.eval()
    inputs = _pair(128, 64, seed=4)
    with torch.no_grad():
        a, b = model(*inputs, iters=2), restored(*inputs, iters=2)
    for name in FIELDS:
        assert torch.equal(getattr(a, name), getattr(b, name)), name


@pytest.mark.parametrize("shapes,message", [
    (((1, 3, 64, 128), (1, 3, 64, 120), (1, 4), (1,)), "one shape"),
    (((1, 3, 60, 128), (1, 3, 60, 128), (1, 4), (1,)), "multiple of 8"),
    (((2, 3, 64, 128), (2, 3, 64, 128), (1, 4), (2,)), "intrinsics"),
    (((1, 1, 64, 128), (1, 1, 64, 128), (1, 4), (1,)), "one shape"),
])
def test_bad_inputs_are_refused(compact_model, shapes, message):
    tensors = [torch.rand(*s) for s in shapes]
    with pytest.raises(ValueError, match=message):
        compact_model(*tensors, iters=1)


def test_zero_iterations_are_refused(compact_model):
    with pytest.raises(ValueError, match="iters"):
        compact_model(*_pair(128, 64), iters=0)
