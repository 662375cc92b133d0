"""Golden regression of the bundled default model on the shipped KITTI pair 000000.

Tolerances (model-size outputs, CPU onnxruntime; they allow for another CPU's kernels and
summation order, not for another model): depth1 and disparity2 within 0.5 % relative at the
median pixel and 2 % at the 99th percentile; flow within 0.02 px mean and 0.2 px at the 99th
percentile; rigidity within 0.005 mean; depth change within 0.02 m mean; T_ego within 1e-4 in
every entry. The model file itself must be the one the golden file was made from.
"""

import numpy as np
import pytest

from emr_infer.runtime.predictor import DEFAULT_MODEL

from .golden_bundled import GOLDEN, KEPT, compute


@pytest.fixture(scope="module")
def outputs():
    assert DEFAULT_MODEL.is_file(), f"the bundled model {DEFAULT_MODEL} is missing from the package"
    return compute()


@pytest.fixture(scope="module")
def golden():
    with np.load(GOLDEN) as data:
        return {name: data[name] for name in data.files}


def test_golden_file_belongs_to_the_bundled_model(outputs, golden):
    assert str(outputs["model_sha256"]) == str(golden["model_sha256"]), (
        "the bundled model changed: regenerate the golden file with "
        "`python -m tests.emr_infer.runtime.golden_bundled` and say why in the commit")


def test_golden_file_holds_every_kept_output(golden):
    assert set(KEPT) <= set(golden)
    assert golden["depth1"].ndim == 2 and golden["flow"].shape[-1] == 2


@pytest.mark.parametrize("name", ["depth1", "disparity2"])
def test_depth_like_outputs_match(outputs, golden, name):
    rel = np.abs(outputs[name] - golden[name]) / np.maximum(np.abs(golden[name]), 1e-6)
    assert np.median(rel) < 5e-3 and np.percentile(rel, 99) < 2e-2


def test_flow_matches(outputs, golden):
    err = np.linalg.norm(outputs["flow"] - golden["flow"], axis=-1)
    assert err.mean() < 0.02 and np.percentile(err, 99) < 0.2


def test_rigidity_and_depth_change_match(outputs, golden):
    assert np.abs(outputs["rigidity"] - golden["rigidity"]).mean() < 5e-3
    assert np.abs(outputs["depth_change"] - golden["depth_change"]).mean() < 2e-2


def test_ego_motion_matches(outputs, golden):
    np.testing.assert_allclose(outputs["ego_motion"], golden["ego_motion"], atol=1e-4)
    np.testing.assert_allclose(outputs["full_ego_motion"], golden["full_ego_motion"], atol=1e-4)


def test_full_resolution_summaries_match(outputs, golden):
    assert abs(outputs["full_median_depth"] / golden["full_median_depth"] - 1) < 5e-3
    np.testing.assert_allclose(outputs["full_mean_flow"], golden["full_mean_flow"], atol=0.05)


def test_bundled_model_is_a_trained_model(outputs, golden):
    # An export of random weights is labelled "untrained" and carries no step count.
    assert int(outputs["training_steps"]) > 0
    assert int(outputs["training_steps"]) == int(golden["training_steps"])


@pytest.mark.torch
def test_bundled_model_matches_its_torch_weights_on_the_sample_pair(tmp_path):
    # The shipped ONNX file against torch eager on the shipped weights (MODEL.md's records).
    pytest.importorskip("torch")
    from .golden_bundled import WEIGHTS_COMMIT, restore_weights

    weights = restore_weights(tmp_path)
    if weights is None:
        pytest.skip(f"the bundled model's weights are in git history ({WEIGHTS_COMMIT}), "
                    f"which this checkout lacks")
    from emr_infer.kitti.calib import raw_calib_for_width
    from models_src.checkpoint import load_checkpoint
    from export.frames import pair_feed
    from export.parity import parity_report

    from .golden_bundled import PAIR

    model, _, _ = load_checkpoint(weights)
    feed = pair_feed(*PAIR, raw_calib_for_width(1242).intrinsics(2), (400, 120))
    errors = parity_report(model, DEFAULT_MODEL, feed)
    assert max(errors.values()) < 1e-4, errors
