"""The Predictor on the analytic TEST FIXTURE model: resizing, intrinsics, metadata checks, errors."""

import cv2
import numpy as np
import onnxruntime as ort
import pytest

from emr_infer.errors import EmrError
from emr_infer.geometry.camera import Intrinsics, depth_to_disparity
from emr_infer.geometry.motion import motion_from_se3_field
from emr_infer.runtime.predictor import (
    IntrinsicsFallbackWarning, Predictor, default_intrinsics, resolve_baseline, resolve_intrinsics,
)
from emr_infer.runtime.session import CPU, ProviderFallbackWarning, cache_dir, resolve_providers
from emr_infer.runtime.tuning import SessionTuning

from tests.emr_infer.conftest import (DEPTH_PER_BASELINE, FIXTURE_WH, TRANSLATION, build_fixture_model,
                                     fixture_transform)


@pytest.mark.parametrize("size_wh, expected", [
    ((1242, 375), (721.5377, 721.5377, 620.5, 187.0)),
    ((640, 192), (721.5377 * 640 / 1242, 721.5377 * 640 / 1242, 319.5, 95.5)),
])
def test_default_intrinsics_rule(size_wh, expected):
    np.testing.assert_allclose(default_intrinsics(*size_wh).as_array(), expected, rtol=1e-12)


def test_missing_intrinsics_fall_back_with_a_warning():
    with pytest.warns(IntrinsicsFallbackWarning, match="KITTI-like"):
        K = resolve_intrinsics(None, (1242, 375))
    assert K == default_intrinsics(1242, 375)


def test_intrinsics_accept_a_matrix():
    K = Intrinsics(500.0, 510.0, 300.0, 100.0)
    assert resolve_intrinsics(K.matrix, (640, 192)) == K


@pytest.mark.parametrize("value, match", [
    ([0.0, 500.0, 300.0, 100.0], "positive focal"),
    ([500.0, np.nan, 300.0, 100.0], "finite"),
    ([500.0, 500.0, 300.0], "shape"),
    ([721.5, 721.5, 609.6, 172.9], "outside"),  # KITTI full-size intrinsics for 320x96 frames
])
def test_bad_intrinsics(value, match):
    with pytest.raises(EmrError, match=match):
        resolve_intrinsics(value, (320, 96))


@pytest.mark.parametrize("value", [0.0, -0.54, float("nan"), float("inf")])
def test_bad_baseline(value):
    with pytest.raises(EmrError, match="baseline"):
        resolve_baseline(value)


def _frames(width, height):
    image = np.zeros((height, width, 3), np.uint8)
    image[:, : width // 2, 0] = 255  # left half red (the fixture's rigidity is frame 1's red)
    image[:, width // 2:, 2] = 255
    return image, image.copy()


@pytest.mark.parametrize("size_wh", [(640, 192), (1242, 375), (200, 80)])
def test_outputs_at_input_size_match_the_geometry(predictor, size_wh):
    K = Intrinsics(0.58 * size_wh[0], 0.58 * size_wh[0], 0.49 * size_wh[0], 0.46 * size_wh[1])
    image1, image2 = _frames(*size_wh)
    pred = predictor.predict(image1, image2, K, baseline=0.5)
    depth = np.full((size_wh[1], size_wh[0]), DEPTH_PER_BASELINE * 0.5)
    truth = motion_from_se3_field(depth, fixture_transform(), K, 0.5)
    assert pred.image_size == size_wh and pred.model_size == FIXTURE_WH and pred.intrinsics == K
    # the fixture's flow is affine in (u, v): bilinear resizing is exact up to float32 inside,
    # and the border pixels (OpenCV replicates the edge) stay within 0.2 % of the largest vector
    m = int(np.ceil(size_wh[0] / FIXTURE_WH[0])) + 1
    np.testing.assert_allclose(pred.flow[m:-m, m:-m], truth.flow[m:-m, m:-m], atol=1e-3)
    np.testing.assert_allclose(pred.flow, truth.flow, atol=2e-3 * np.abs(truth.flow).max())
    np.testing.assert_allclose(pred.depth1, depth, rtol=1e-6)
    np.testing.assert_allclose(pred.disparity1, depth_to_disparity(depth, K.fx, 0.5), rtol=1e-5)
    np.testing.assert_allclose(pred.disparity2, truth.disparity2, rtol=1e-5)
    np.testing.assert_allclose(pred.scene_flow, np.broadcast_to(TRANSLATION, truth.scene_flow.shape), atol=1e-6)
    np.testing.assert_allclose(pred.se3_field, np.broadcast_to(fixture_transform(), pred.se3_field.shape), atol=1e-6)
    np.testing.assert_allclose(pred.ego_motion, fixture_transform(), atol=1e-7)
    quarter = size_wh[0] // 4
    np.testing.assert_allclose(pred.rigidity[:, :quarter], 1.0, atol=1e-6)
    np.testing.assert_allclose(pred.rigidity[:, -quarter:], 0.0, atol=1e-6)


def test_paths_are_decoded_as_rgb(predictor, tmp_path):
    image1, image2 = _frames(320, 96)
    paths = [tmp_path / "1.png", tmp_path / "2.png"]
    for path, image in zip(paths, (image1, image2)):
        cv2.imwrite(str(path), image[..., ::-1])
    pred = predictor.predict(*paths, intrinsics=default_intrinsics(320, 96))
    np.testing.assert_allclose(pred.rigidity[:, :100], 1.0, atol=1e-6)
    np.testing.assert_allclose(pred.rigidity[:, -100:], 0.0, atol=1e-6)


def test_no_intrinsics_uses_the_default(predictor):
    with pytest.warns(IntrinsicsFallbackWarning):
        pred = predictor.predict(*_frames(640, 192))
    assert pred.intrinsics == default_intrinsics(640, 192)
    assert pred.baseline == 0.54


@pytest.mark.parametrize("shape2, match", [
    ((192, 641, 3), "640x192 and 641x192"),
    ((100, 640, 3), "640x192 and 640x100"),
])
def test_frames_of_different_sizes(predictor, shape2, match):
    with pytest.raises(EmrError, match=match):
        predictor.predict(np.zeros((192, 640, 3), np.uint8), np.zeros(shape2, np.uint8))


@pytest.mark.parametrize("size_wh", [(63, 40), (100, 31)])
def test_frames_too_small(predictor, size_wh):
    image = np.zeros((size_wh[1], size_wh[0], 3), np.uint8)
    with pytest.raises(EmrError, match="smaller than the minimum 64x32"):
        predictor.predict(image, image)


@pytest.mark.parametrize("metadata, drop, match", [
    ({"emr.contract_version": "2"}, None, "contract version 2"),
    ({"emr.input_width": None}, None, "lacks emr.input_width"),
    ({"emr.input_width": "640"}, None, "shape"),
    ({"emr.iters": "twelve"}, None, "not an integer"),
    ({"emr.outputs_json": "[]"}, None, "lists outputs"),
    ({}, "rigidity", r"lacks the contract outputs \['rigidity'\]"),
])
def test_models_that_break_the_contract_are_refused(tmp_path, metadata, drop, match):
    pytest.importorskip("onnx")
    path = build_fixture_model(tmp_path / "bad.onnx", metadata=metadata, drop_output=drop)
    with pytest.raises(EmrError, match=match):
        Predictor(path, threads=1)


def test_missing_default_model_says_to_pass_model(tmp_path, monkeypatch):
    monkeypatch.setattr("emr_infer.runtime.predictor.DEFAULT_MODEL", tmp_path / "absent.onnx")
    with pytest.raises(EmrError, match="--model"):
        Predictor()


@pytest.mark.parametrize("content, match", [(None, "model not found"), (b"not onnx", "onnxruntime cannot load")])
def test_unusable_model_files(tmp_path, content, match):
    path = tmp_path / "m.onnx"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(EmrError, match=match):
        Predictor(path)


def test_negative_threads_are_refused(fixture_model):
    with pytest.raises(EmrError, match="threads"):
        Predictor(fixture_model, threads=-1)


def test_providers_always_end_with_cpu():
    assert resolve_providers(None)[-1] == CPU
    assert resolve_providers(["cpu", "CPUExecutionProvider"]) == [CPU]


@pytest.mark.skipif("CUDAExecutionProvider" in ort.get_available_providers(), reason="CUDA is available")
def test_unavailable_provider_falls_back_to_cpu_with_a_warning():
    with pytest.warns(ProviderFallbackWarning, match="CUDAExecutionProvider"):
        assert resolve_providers(["cuda"]) == [CPU]


def test_unknown_provider():
    with pytest.raises(EmrError, match="unknown execution provider 'warp'"):
        resolve_providers(["warp"])


def test_optimised_graph_is_saved_once_and_a_damaged_one_rebuilt(tmp_path, monkeypatch):
    pytest.importorskip("onnx")
    monkeypatch.setenv("EMR_CACHE_DIR", str(tmp_path / "cache"))
    path = build_fixture_model(tmp_path / "m.onnx")
    first = Predictor(path, threads=1)
    assert first.wait_optimised()
    [saved] = (cache_dir() / "optimized").glob("*.onnx")
    assert saved.name.startswith(first.info.sha256[:32])
    stamp = saved.stat().st_mtime_ns
    Predictor(path, threads=1)
    assert saved.stat().st_mtime_ns == stamp  # reused, not rewritten
    saved.write_bytes(b"damaged")
    again = Predictor(path, threads=1)
    assert again.info.sha256 == first.info.sha256
    image = np.zeros((96, 320, 3), np.uint8)
    assert again.predict(image, image, default_intrinsics(320, 96)).depth1.shape == (96, 320)
    assert again.wait_optimised() and saved.read_bytes() != b"damaged"


def test_the_cpu_graph_is_saved_fully_optimised_for_this_cpu_and_runs_the_same(tmp_path, monkeypatch):
    # At level all on the CPU the cache keeps the graph with its CPU-specific layout, named by
    # the hardware tag: another CPU gets a graph of its own, level extended the portable one.
    pytest.importorskip("onnx")
    from emr_infer.runtime import session

    monkeypatch.setenv("EMR_CACHE_DIR", str(tmp_path / "cache"))
    path = build_fixture_model(tmp_path / "m.onnx")
    image = np.zeros((96, 320, 3), np.uint8)
    image[30:60, 100:200] = 200
    cold = Predictor(path, threads=1)
    assert cold.wait_optimised()  # now on the session that saved the graph
    [saved] = (cache_dir() / "optimized").glob("*.onnx")
    assert saved.name.endswith(f"-cpu-all-{session.hardware_tag()}.onnx")
    warm = Predictor(path, threads=1)  # opened from the saved graph, optimisation off
    plain = Predictor(path, threads=1, tuning=SessionTuning(opt="disabled"))  # the file itself
    results = [p.predict(image, image, default_intrinsics(320, 96)) for p in (cold, warm, plain)]
    for other in results[1:]:
        np.testing.assert_allclose(other.depth1, results[0].depth1, rtol=1e-6)
        np.testing.assert_allclose(other.se3_field, results[0].se3_field, rtol=1e-6, atol=1e-7)
    assert np.array_equal(results[0].depth1, results[1].depth1)  # the same graph, bit for bit
    here = session.hardware_tag()
    monkeypatch.setattr(session, "hardware_tag", lambda: "0123456789ab")
    Predictor(path, threads=1, tuning=SessionTuning(quick_start=False))
    Predictor(path, threads=1, tuning=SessionTuning(opt="extended"))
    kinds = sorted(f.name.split("-cpu-")[1] for f in (cache_dir() / "optimized").glob("*.onnx"))
    assert kinds == sorted([f"all-{here}.onnx", "all-0123456789ab.onnx", "extended.onnx"])


def test_a_cold_start_runs_on_the_plain_graph_until_the_optimised_one_is_saved(tmp_path, monkeypatch):
    """No saved graph: the Predictor opens at once on the model file (optimisation off), starts
    optimising only after the first run, and then runs on the optimised session; the outputs
    agree to float rounding. Without the quick start the graph is saved before it returns."""
    pytest.importorskip("onnx")
    from emr_infer.runtime.session import WarmingSession

    monkeypatch.setenv("EMR_CACHE_DIR", str(tmp_path / "cache"))
    path = build_fixture_model(tmp_path / "m.onnx")
    image = np.random.default_rng(1).integers(0, 256, (96, 320, 3), dtype=np.uint8)
    K = default_intrinsics(320, 96)
    cold = Predictor(path, threads=1)
    assert isinstance(cold.session, WarmingSession) and not cold.session.optimised
    assert cold.providers == [CPU] and not (cache_dir() / "optimized").exists()
    first = cold.predict(image, image, K)
    assert cold.wait_optimised() and cold.session.optimised
    [saved] = (cache_dir() / "optimized").glob("*.onnx")
    assert saved.with_suffix(".sha256").is_file()
    later = cold.predict(image, image, K)
    for name in ("depth1", "flow", "rigidity", "ego_motion"):
        np.testing.assert_allclose(getattr(later, name), getattr(first, name), rtol=1e-5, atol=1e-6)
    assert not isinstance(Predictor(path, threads=1).session, WarmingSession)  # warm: the saved graph
    saved.unlink()
    plain = Predictor(path, threads=1, tuning=SessionTuning(quick_start=False))
    assert not isinstance(plain.session, WarmingSession) and saved.is_file() and plain.wait_optimised()


def test_a_failed_optimisation_leaves_the_plain_graph_running(tmp_path, monkeypatch):
    pytest.importorskip("onnx")
    from emr_infer.runtime import session

    monkeypatch.setenv("EMR_CACHE_DIR", str(tmp_path / "cache"))
    path = build_fixture_model(tmp_path / "m.onnx")
    monkeypatch.setattr(session, "_save_optimised", lambda *args: None)  # e.g. a read-only cache
    predictor = Predictor(path, threads=1)
    image = np.zeros((96, 320, 3), np.uint8)
    before = predictor.predict(image, image, default_intrinsics(320, 96))
    assert not predictor.wait_optimised() and not predictor.session.optimised
    after = predictor.predict(image, image, default_intrinsics(320, 96))
    np.testing.assert_array_equal(after.depth1, before.depth1)


def test_a_process_that_ends_after_one_pair_still_saves_the_optimised_graph(tmp_path):
    pytest.importorskip("onnx")
    import os
    import subprocess
    import sys

    path = build_fixture_model(tmp_path / "m.onnx")
    script = ("import numpy as np\n"
              "from emr_infer.runtime.predictor import Predictor, default_intrinsics\n"
              f"p = Predictor({str(path)!r}, threads=1)\n"
              "image = np.zeros((96, 320, 3), np.uint8)\n"
              "p.predict(image, image, default_intrinsics(320, 96))\n")
    env = {**os.environ, "EMR_CACHE_DIR": str(tmp_path / "cache")}
    subprocess.run([sys.executable, "-c", script], env=env, check=True, timeout=120)
    [saved] = (tmp_path / "cache" / "optimized").glob("*.onnx")
    assert saved.with_suffix(".sha256").is_file()


def test_the_hardware_tag_is_stable_and_short():
    from emr_infer.runtime.session import hardware_tag

    assert hardware_tag() == hardware_tag()
    assert len(hardware_tag()) == 12 and int(hardware_tag(), 16) >= 0


@pytest.mark.skipif("AzureExecutionProvider" not in ort.get_available_providers(),
                    reason="this onnxruntime build has no provider besides CPU")
def test_a_provider_other_than_cpu_and_cuda_opens_the_model_file_itself(tmp_path, monkeypatch):
    # OpenVINO (and TensorRT...) compile nodes of their own, which onnxruntime cannot save:
    # their sessions open the model file without the saved graph. Azure stands in for them here.
    pytest.importorskip("onnx")
    monkeypatch.setenv("EMR_CACHE_DIR", str(tmp_path / "cache"))
    path = build_fixture_model(tmp_path / "m.onnx")
    predictor = Predictor(path, providers=["azure"], threads=1)
    assert predictor.providers == ["AzureExecutionProvider", CPU]
    assert not (cache_dir() / "optimized").exists()
    image = np.zeros((96, 320, 3), np.uint8)
    assert predictor.predict(image, image, default_intrinsics(320, 96)).depth1.shape == (96, 320)


def test_a_graph_planted_in_the_cache_is_not_used(tmp_path, monkeypatch):
    pytest.importorskip("onnx")
    monkeypatch.setenv("EMR_CACHE_DIR", str(tmp_path / "cache"))
    path = build_fixture_model(tmp_path / "m.onnx")
    Predictor(path, threads=1).wait_optimised()
    [saved] = (cache_dir() / "optimized").glob("*.onnx")
    planted = build_fixture_model(tmp_path / "other.onnx", metadata={"emr.training": "planted"}).read_bytes()
    saved.write_bytes(planted)
    Predictor(path, threads=1).wait_optimised()
    assert saved.read_bytes() != planted  # rebuilt from the model itself
    saved.with_suffix(".sha256").unlink()  # a graph without its record is not trusted either
    Predictor(path, threads=1).wait_optimised()
    assert saved.with_suffix(".sha256").is_file()


def test_bundled_model_names_resolve_inside_the_package(tmp_path, monkeypatch):
    from emr_infer.runtime.predictor import bundled_models, resolve_model_path

    monkeypatch.setattr("emr_infer.runtime.predictor.BUNDLED_DIR", tmp_path)
    (tmp_path / "emr_fast.onnx").write_bytes(b"x")
    assert bundled_models() == ["emr_fast"]
    assert resolve_model_path("emr_fast") == tmp_path / "emr_fast.onnx"
    with pytest.raises(EmrError, match=r"nor a bundled model: emr_fast\)"):
        resolve_model_path("emr_slow")
    with pytest.raises(EmrError, match="model not found"):
        resolve_model_path("sub/emr_fast")  # a path is never looked up among the bundled names


def test_threads_are_bounded_by_the_usable_cores(monkeypatch):
    from emr_infer.runtime import session

    monkeypatch.setattr(session, "usable_cores", lambda: 2)
    for ok in (None, 0, 1, 2):
        session.check_threads(ok)
    with pytest.raises(EmrError, match="--threads 3 is more than the 2 usable CPU core"):
        session.check_threads(3)
    with pytest.raises(EmrError, match="must be >= 0"):
        session.check_threads(-1)


def test_a_predictor_pickles_by_path_and_options_and_predicts_the_same(fixture_model):
    import pickle

    predictor = Predictor(fixture_model, threads=1)
    copy = pickle.loads(pickle.dumps(predictor))
    assert copy.info.sha256 == predictor.info.sha256 and copy.session is not predictor.session
    image = np.random.default_rng(0).integers(0, 256, (96, 320, 3), dtype=np.uint8)
    K = default_intrinsics(320, 96)
    np.testing.assert_array_equal(copy.predict(image, image, K).flow, predictor.predict(image, image, K).flow)


def test_frames_above_the_pixel_cap_are_refused_before_the_model_runs(fixture_model):
    """128x64 = 8192 pixels: over a cap of 8000, at the cap of 8192; the pickled copy keeps it."""
    import pickle

    image = np.zeros((64, 128, 3), np.uint8)
    capped = Predictor(fixture_model, threads=1, max_pixels=8000)
    with pytest.raises(EmrError, match=r"frames of 128x64 are 0.0 megapixels, above the cap of "
                                       r"0.008 .*raise --max-pixels"):
        capped.predict(image, image)
    assert pickle.loads(pickle.dumps(capped)).max_pixels == 8000
    assert Predictor(fixture_model, threads=1, max_pixels=8192).predict(image, image).flow.shape == (64, 128, 2)
    assert Predictor(fixture_model, threads=1).max_pixels == 12_000_000
    with pytest.raises(EmrError, match="max_pixels must be at least 2048"):
        Predictor(fixture_model, threads=1, max_pixels=100)


def test_unpickling_a_predictor_whose_model_changed_is_refused(tmp_path):
    import pickle
    import shutil

    pytest.importorskip("onnx")
    path = build_fixture_model(tmp_path / "m.onnx")
    data = pickle.dumps(Predictor(path, threads=1))
    shutil.copy(build_fixture_model(tmp_path / "n.onnx", metadata={"emr.training": "other"}), path)
    with pytest.raises(EmrError, match="changed since this Predictor was pickled"):
        pickle.loads(data)


def test_outputs_of_the_wrong_shape_are_one_error_naming_the_output():
    from emr_infer.contract import OUTPUTS
    from emr_infer.runtime.predictor import check_output_shapes

    def arrays(h, w):
        dims = {"H": h, "W": w}
        return {o.name: np.zeros((1, *(dims.get(d) or int(d) for d in o.shape.split(","))), np.float32)
                for o in OUTPUTS}

    good = check_output_shapes(arrays(8, 16), (16, 8), "m.onnx")
    assert good["se3_field"].shape == (8, 16, 4, 4) and good["ego_motion"].shape == (4, 4)
    bad = arrays(8, 16)
    bad["flow"] = np.zeros((1, 8, 16), np.float32)
    with pytest.raises(EmrError, match=r"model m.onnx: output flow has shape \(1, 8, 16\), the contract says "
                                       r"\(1, 8, 16, 2\) at its 16x8 input"):
        check_output_shapes(bad, (16, 8), "m.onnx")
