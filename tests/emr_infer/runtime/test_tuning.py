"""Session tuning: the text form, its errors, the options a session gets, and unchanged outputs."""

import numpy as np
import onnxruntime as ort
import pytest

from emr_infer.errors import EmrError
from emr_infer.runtime.predictor import Predictor, default_intrinsics
from emr_infer.runtime.tuning import SessionTuning, parse_tuning


@pytest.mark.parametrize("text, tuning", [
    ("", SessionTuning()),
    ("default", SessionTuning()),
    ("mode=parallel,inter_op=2", SessionTuning(mode="parallel", inter_op=2)),
    (" mem_pattern = 0 , arena=0", SessionTuning(mem_pattern=False, arena=False)),
    ("opt=basic", SessionTuning(opt="basic")),
    ("quick_start=0", SessionTuning(quick_start=False)),
    ("spin=0", SessionTuning(spin=False)),
])
def test_parse_and_print_round_trip(text, tuning):
    assert parse_tuning(text) == tuning
    assert parse_tuning(tuning.text()) == tuning


def test_text_names_only_what_differs():
    assert SessionTuning().text() == "default"
    assert SessionTuning(mode="parallel", mem_pattern=False).text() == "mode=parallel,mem_pattern=0"


@pytest.mark.parametrize("text, fragment", [
    ("speed=fast", "expected key=value"),
    ("mode", "expected key=value"),
    ("mode=turbo", "session mode must be one of sequential, parallel"),
    ("opt=max", "session opt must be one of"),
    ("inter_op=two", "inter_op takes an integer"),
    ("inter_op=-1", "inter_op must be >= 0"),
    ("arena=yes", "arena takes 0 or 1"),
])
def test_bad_text_is_one_clear_error(text, fragment):
    with pytest.raises(EmrError, match=fragment):
        parse_tuning(text)


@pytest.mark.parametrize("tuning", [SessionTuning(mode="parallel", inter_op=2), SessionTuning(mem_pattern=False,
                                    arena=False), SessionTuning(opt="basic"), SessionTuning(opt="extended"),
                                    SessionTuning(spin=False)])
def test_a_tuned_session_gives_the_same_outputs(fixture_model, tmp_path, monkeypatch, tuning):
    monkeypatch.setenv("EMR_CACHE_DIR", str(tmp_path))
    image = np.random.default_rng(0).integers(0, 256, (80, 200, 3), dtype=np.uint8)
    K = default_intrinsics(200, 80)
    plain = Predictor(fixture_model, threads=1).predict(image, image[::-1].copy(), K)
    tuned_predictor = Predictor(fixture_model, threads=1, tuning=tuning)
    options = tuned_predictor.session.get_session_options()
    assert options.enable_mem_pattern == tuning.mem_pattern and options.enable_cpu_mem_arena == tuning.arena
    assert options.inter_op_num_threads == tuning.inter_op
    assert (options.execution_mode == ort.ExecutionMode.ORT_PARALLEL) == (tuning.mode == "parallel")
    spinning = "1" if tuning.spin else "0"
    assert options.get_session_config_entry("session.intra_op.allow_spinning") == spinning
    assert options.get_session_config_entry("session.inter_op.allow_spinning") == spinning
    tuned = tuned_predictor.predict(image, image[::-1].copy(), K)
    for name in ("depth1", "flow", "scene_flow", "rigidity", "ego_motion"):
        np.testing.assert_array_equal(getattr(tuned, name), getattr(plain, name))


def test_a_pipelined_batch_run_has_its_worker_threads_sleep_instead_of_spin():
    from emr_infer.runtime.batch import batch_tuning

    assert batch_tuning(9, 2) == SessionTuning(spin=False)
    assert batch_tuning(9, 0) == SessionTuning() and batch_tuning(1, 2) == SessionTuning()
