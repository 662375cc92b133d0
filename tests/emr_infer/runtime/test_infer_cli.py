"""``emr infer`` end to end on the TEST FIXTURE model: outputs, resume, shards, errors, no torch."""

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from emr_infer.cli import main
from emr_infer.cli.infer_cmd import read_camera_file
from emr_infer.errors import EmrError
from emr_infer.geometry.camera import Intrinsics
from emr_infer.geometry.road import road_height
from emr_infer.runtime.outputs import DEFAULT_FORMATS, expected_files

from tests.emr_infer.conftest import build_fixture_model

RAW_CALIB = Path(__file__).parents[3] / "emr_infer" / "assets" / "raw_calib" / "calib_cam_to_cam_2011_09_26.txt"


def _frame(path, width=200, height=80, seed=0):
    image = np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)
    assert cv2.imwrite(str(path), image)
    return str(path)


@pytest.fixture
def pair(tmp_path):
    return _frame(tmp_path / "a.png", seed=1), _frame(tmp_path / "b.png", seed=2)


def _infer(*args):
    return CliRunner().invoke(main, ["infer", *map(str, args)])


def test_one_pair_end_to_end(tmp_path, pair, fixture_model):
    out = tmp_path / "out"
    result = _infer(*pair, "-o", out, "--model", fixture_model, "--threads", "1", "--intrinsics", "116,116,99.5,39.5")
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir()) == sorted(expected_files(DEFAULT_FORMATS))
    for name in ("depth1.npy", "depth2.npy", "scene_flow.npy", "rigidity.npy"):
        values = np.load(out / name)
        assert values.shape[:2] == (80, 200) and np.isfinite(values).all()
    T = np.array(json.loads((out / "ego_motion.json").read_text())["T_ego"])
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6)
    assert np.isclose(np.linalg.det(T[:3, :3]), 1.0) and np.allclose(T[3], [0, 0, 0, 1])
    assert json.loads((out / "emr_result.json").read_text())["intrinsics"] == [116, 116, 99.5, 39.5]


def test_a_complete_result_is_skipped(tmp_path, pair, fixture_model):
    out = tmp_path / "out"
    assert _infer(*pair, "-o", out, "--model", fixture_model, "--format", "npz").exit_code == 0
    stamp = (out / "depth1.npy").stat().st_mtime_ns
    result = _infer(*pair, "-o", out, "--model", fixture_model, "--format", "npz")
    assert result.exit_code == 0 and "0 pair(s) written, 1 already complete" in result.output
    assert (out / "depth1.npy").stat().st_mtime_ns == stamp


@pytest.mark.parametrize("change", [
    lambda t, p: ([_frame(t / "other.png", seed=9), p[1]], []),         # another frame 1
    lambda t, p: (list(p), ["--intrinsics", "116,116,99.5,39.5"]),      # other intrinsics
    lambda t, p: (list(p), ["--baseline", "0.3"]),                      # another baseline
    lambda t, p: (list(p), ["--format", "npz,kitti"]),                  # more output groups
    lambda t, p: (list(p), ["--camera-height", "1.65"]),                # rescaled to a camera height
])
def test_a_result_of_other_inputs_is_recomputed_not_kept(tmp_path, pair, fixture_model, change):
    out = tmp_path / "out"
    assert _infer(*pair, "-o", out, "--model", fixture_model, "--format", "npz").exit_code == 0
    frames, options = change(tmp_path, pair)
    options = options if "--format" in options else [*options, "--format", "npz"]
    result = _infer(*frames, "-o", out, "--model", fixture_model, *options)
    assert result.exit_code == 0, result.output
    assert "1 pair(s) written, 0 already complete" in result.output
    assert "holds a result of other inputs, options or model; recomputing it" in result.stderr
    record = json.loads((out / "emr_result.json").read_text())
    assert record["frame1"] == str(frames[0])
    assert not list(tmp_path.glob(".out.*"))
    again = _infer(*frames, "-o", out, "--model", fixture_model, *options)
    assert "0 pair(s) written, 1 already complete" in again.output
    fewer = _infer(*frames, "-o", out, "--model", fixture_model, *options[:-2], "--format", "npz")
    assert "0 pair(s) written, 1 already complete" in fewer.output  # a subset of what it holds


def test_camera_height_rescales_the_written_result(tmp_path, pair, fixture_model):
    plain, rig = tmp_path / "plain", tmp_path / "rig"
    common = ("--model", fixture_model, "--threads", "1", "--intrinsics", "116,116,99.5,39.5", "--format", "npz")
    assert _infer(*pair, "-o", plain, *common).exit_code == 0
    result = _infer(*pair, "-o", rig, *common, "--camera-height", "1.2")
    assert result.exit_code == 0, result.output
    record = json.loads((rig / "emr_result.json").read_text())
    # the fixture's constant depth 20 x 0.54 m (road_height's own numbers: tests/emr_infer/geometry)
    expected = 1.2 / road_height(np.full((80, 200), 20 * 0.54), Intrinsics(116, 116, 99.5, 39.5))
    assert record["camera_height"] == 1.2 and record["scale"] == pytest.approx(expected, rel=1e-5)
    assert record["inputs"]["camera_height"] == 1.2 and "camera_height" not in json.loads(
        (plain / "emr_result.json").read_text())["inputs"]
    np.testing.assert_allclose(np.load(rig / "depth1.npy"), expected * np.load(plain / "depth1.npy"), rtol=1e-5)
    np.testing.assert_allclose(np.load(rig / "scene_flow.npy"), expected * np.load(plain / "scene_flow.npy"),
                               rtol=1e-5)
    np.testing.assert_allclose(np.load(rig / "rigidity.npy"), np.load(plain / "rigidity.npy"))


@pytest.mark.parametrize("value", ["0", "-1", "nan", "500"])
def test_a_bad_camera_height_is_one_line_and_writes_nothing(tmp_path, pair, fixture_model, value):
    result = _infer(*pair, "-o", tmp_path / "out", "--model", fixture_model, "--camera-height", value)
    assert result.exit_code == 2 and "camera height" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and not (tmp_path / "out").exists()


def test_a_failed_recompute_keeps_the_old_result(tmp_path, pair, fixture_model, monkeypatch):
    from emr_infer.runtime import outputs

    out = tmp_path / "out"
    assert _infer(*pair, "-o", out, "--model", fixture_model, "--format", "npz").exit_code == 0
    before = (out / "depth1.npy").read_bytes()

    def fail(*args):
        raise OSError(28, "No space left on device")

    monkeypatch.setitem(outputs._WRITERS, "depth1.npy", fail)
    result = _infer(*pair, "-o", out, "--model", fixture_model, "--format", "npz", "--baseline", "0.3")
    assert result.exit_code == 2 and "No space left on device" in result.stderr
    assert (out / "depth1.npy").read_bytes() == before
    assert not list(tmp_path.glob(".out.*"))


def test_shards_of_a_folder_write_every_pair_once(tmp_path, fixture_model):
    frames = tmp_path / "seq"
    frames.mkdir()
    for i in range(6):
        _frame(frames / f"{i:02d}.png", 96, 48, seed=i)
    out = tmp_path / "out"
    counts = []
    for shard in ("0/2", "1/2"):
        result = _infer(frames, "-o", out, "--model", fixture_model, "--format", "kitti", "--shard", shard)
        assert result.exit_code == 0, result.output
        counts.append(result.output.split("emr: ")[-1].split(" pair(s)")[0])
    assert counts == ["3", "2"]
    assert sorted(p.name for p in out.iterdir()) == ["00", "01", "02", "03", "04"]


def test_video_input(tmp_path, fixture_model):
    writer = cv2.VideoWriter(str(tmp_path / "clip.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 10, (96, 64))
    for i in range(3):
        writer.write(np.full((64, 96, 3), 60 * i, np.uint8))
    writer.release()
    result = _infer(tmp_path / "clip.avi", "-o", tmp_path / "out", "--model", fixture_model, "--format", "npz")
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["000000", "000001"]


def test_kitti_calib_gives_intrinsics_and_baseline(tmp_path, fixture_model):
    pair = [_frame(tmp_path / f"{i}.png", 1242, 375, seed=i) for i in range(2)]
    result = _infer(*pair, "-o", tmp_path / "out", "--model", fixture_model, "--calib", RAW_CALIB, "--format", "npz")
    assert result.exit_code == 0, result.output
    record = json.loads((tmp_path / "out" / "emr_result.json").read_text())
    np.testing.assert_allclose(record["intrinsics"], [721.5377, 721.5377, 609.5593, 172.854])
    assert record["baseline"] == pytest.approx(0.5327, abs=1e-3)


def _truncated(tmp_path):
    path = Path(_frame(tmp_path / "cut.png"))
    path.write_bytes(path.read_bytes()[:500])
    return str(path)


def _empty(tmp_path):
    path = tmp_path / "empty.png"
    path.write_bytes(b"")
    return str(path)


def _pair_list(tmp_path, pair, name):
    path = tmp_path / "pairs.txt"
    path.write_text(f"'{pair[0]}' '{pair[1]}' '{name}'\n")
    return str(path)


@pytest.mark.parametrize("case, match", [
    (lambda t, p: [_pair_list(t, p, "../../escaped")], "not a plain folder name"),
    (lambda t, p: [_pair_list(t, p, str(t / "absolute"))], "not a plain folder name"),
    (lambda t, p: [t / "missing.png", p[1]], "input not found"),
    (lambda t, p: [_truncated(t), p[1]], "truncated"),
    (lambda t, p: [_empty(t), p[1]], "the file is empty"),
    (lambda t, p: [p[0], _frame(t / "wide.png", 210, 80)], "differ in size"),
    (lambda t, p: [_frame(t / "s1.png", 60, 30), _frame(t / "s2.png", 60, 30)], "smaller than the minimum"),
    (lambda t, p: [*p, "--intrinsics", "700,700,300"], "--intrinsics expects"),
    (lambda t, p: [*p, "--intrinsics", "700,0,99,39"], "positive focal"),
    (lambda t, p: [*p, "--intrinsics", "1,1,1,1", "--calib", RAW_CALIB], "not both"),
    (lambda t, p: [*p, "--calib", RAW_CALIB], "calibration is for 1242x375"),
    (lambda t, p: [*p, "--shard", "2/2"], "--shard"),
    (lambda t, p: [*p, "--format", "npz,gif"], "--format"),
    (lambda t, p: [*p, "--baseline", "-1"], "baseline"),
    (lambda t, p: [*p, "--baseline", "1e39"], "is beyond 100 m"),
    (lambda t, p: [*p, "--intrinsics", "1e20,1e20,99.5,39.5"], "focal length 1e+20 px is beyond"),
    (lambda t, p: [*p, "--threads", "100000"], "usable CPU core"),
    (lambda t, p: [*p, "--max-pixels", "4000"], "above the cap of 0.004"),
    (lambda t, p: [*p, "--max-pixels", "100"], "max_pixels must be at least 2048"),
])
def test_bad_input_is_one_line_and_leaves_nothing(tmp_path, pair, fixture_model, case, match):
    out = tmp_path / "out"
    result = _infer(*case(tmp_path, pair), "-o", out, "--model", fixture_model)
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("emr: error: ") and match in lines[0], result.stderr
    assert not out.exists() and not list(tmp_path.glob(".out.partial-*"))


def test_model_of_another_contract_version(tmp_path, pair):
    pytest.importorskip("onnx")
    model = build_fixture_model(tmp_path / "v2.onnx", metadata={"emr.contract_version": "2"})
    result = _infer(*pair, "-o", tmp_path / "out", "--model", model)
    assert result.exit_code == 2 and "contract version 2" in result.stderr
    assert not (tmp_path / "out").exists()


def test_a_foreign_output_folder_is_not_written_into(tmp_path, pair, fixture_model):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    result = _infer(*pair, "-o", out, "--model", fixture_model)
    assert result.exit_code == 2 and "not a complete result" in result.stderr
    assert [p.name for p in out.iterdir()] == ["notes.txt"]


CHECK = """
import sys
from click.testing import CliRunner
from emr_infer.cli import main
result = CliRunner().invoke(main, {args!r})
assert result.exit_code == 0, result.output
print('torch' in sys.modules)
"""


def test_emr_infer_never_imports_torch(tmp_path, pair, fixture_model):
    args = ["infer", *pair, "-o", str(tmp_path / "out"), "--model", str(fixture_model), "--format", "npz,png,kitti,ply"]
    env = {"EMR_CACHE_DIR": str(tmp_path / "cache"), "PATH": "/usr/bin:/bin"}
    out = subprocess.run([sys.executable, "-c", CHECK.format(args=args)], capture_output=True, text=True,
                         cwd=Path(__file__).parents[3], env=env, check=True)
    assert out.stdout.strip().splitlines()[-1] == "False", out.stdout + out.stderr
    assert (tmp_path / "out" / "points.ply").is_file()


@pytest.mark.parametrize("text, expected", [
    ("500 510 300 100\n", (500, 510, 300, 100)),
    ("500, 0, 300\n0, 510, 100\n0, 0, 1\n", (500, 510, 300, 100)),
    ("P0: 7 0 6 0 0 7 1 0 0 0 1 0\nP1: 7 0 6 -3.78 0 7 1 0 0 0 1 0\n"
     "P2: 700 0 600 44 0 700 170 0 0 0 1 0\nP3: 700 0 600 -334 0 700 170 0 0 0 1 0\n", (700, 700, 600, 170)),
])
def test_calibration_files(tmp_path, text, expected):
    path = tmp_path / "calib.txt"
    path.write_text(text)
    camera = read_camera_file(path)
    np.testing.assert_allclose(camera.intrinsics.as_array(), expected)
    if text.startswith("P0"):
        assert camera.baseline == pytest.approx(378 / 700)


@pytest.mark.parametrize("text", ["1 2 3\n", "fx fy cx cy\n", "0 500 300 100\n"])
def test_bad_calibration_files(tmp_path, text):
    path = tmp_path / "calib.txt"
    path.write_text(text)
    with pytest.raises(EmrError, match="calib"):
        read_camera_file(path)


def test_a_pair_with_non_finite_outputs_is_listed_and_the_batch_goes_on(tmp_path, fixture_model, monkeypatch):
    from emr_infer.runtime.predictor import Predictor

    folder = tmp_path / "seq"
    folder.mkdir()
    for i in range(4):
        _frame(folder / f"{i}.png", seed=i)
    original = Predictor.finish
    calls = []

    def finish(self, *args, **kwargs):
        result = original(self, *args, **kwargs)
        calls.append(1)
        if len(calls) == 2:
            result.depth1[0, 0] = np.nan
        return result

    monkeypatch.setattr(Predictor, "finish", finish)
    out = tmp_path / "out"
    result = _infer(folder, "-o", out, "--model", fixture_model)
    assert result.exit_code == 2
    assert "emr: failed: 1: the model produced NaN or inf in depth1" in result.stderr
    assert result.stderr.strip().splitlines()[-1] == ("emr: error: 1 pair(s) failed (listed above); "
                                                      "the others were written")
    assert sorted(p.name for p in out.iterdir()) == ["0", "2"]


def test_ctrl_c_exits_130_in_one_line(tmp_path, pair, monkeypatch):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr("emr_infer.cli.infer_cmd._run", interrupted)
    result = _infer(*pair, "-o", tmp_path / "out")
    assert result.exit_code == 130
    assert result.stderr.strip() == "emr: interrupted"


def test_resume_from_another_working_folder_still_skips(tmp_path, pair, fixture_model, monkeypatch):
    out = tmp_path / "out"
    monkeypatch.chdir(tmp_path)
    assert _infer("a.png", "b.png", "-o", out, "--model", fixture_model, "--format", "npz").exit_code == 0
    monkeypatch.chdir(tmp_path.parent)
    result = _infer(tmp_path / "a.png", tmp_path / "b.png", "-o", out, "--model", fixture_model, "--format", "npz")
    assert "0 pair(s) written, 1 already complete" in result.output


def test_the_pipelined_run_writes_what_the_sequential_run_writes(tmp_path, fixture_model):
    folder = tmp_path / "seq"
    folder.mkdir()
    for i in range(5):
        _frame(folder / f"{i:02d}.png", seed=i)
    outs = {}
    for prefetch in (0, 2):
        outs[prefetch] = tmp_path / f"out{prefetch}"
        result = _infer(folder, "-o", outs[prefetch], "--model", fixture_model, "--prefetch", prefetch,
                        "--format", "npz,se3,kitti,png")
        assert result.exit_code == 0 and "4 pair(s) written" in result.output, result.output
    files = sorted(p.relative_to(outs[0]) for p in outs[0].rglob("*") if p.is_file())
    assert len(files) == 4 * 16 and files == sorted(p.relative_to(outs[2]) for p in outs[2].rglob("*") if p.is_file())
    for name in files:
        assert (outs[0] / name).read_bytes() == (outs[2] / name).read_bytes(), name


def test_float16_is_part_of_what_a_result_answers(tmp_path, pair, fixture_model):
    out = tmp_path / "out"
    args = (*pair, "-o", out, "--model", fixture_model, "--format", "npz", "--threads", "1")
    assert _infer(*args).exit_code == 0
    wide = np.load(out / "depth1.npy")
    result = _infer(*args, "--float16")  # a float32 result does not answer a float16 run
    assert result.exit_code == 0 and "recomputing" in result.stderr, result.output
    assert np.load(out / "depth1.npy").dtype == np.float16
    np.testing.assert_array_equal(np.load(out / "depth1.npy"), wide.astype(np.float16))
    assert "0 pair(s) written, 1 already complete" in _infer(*args, "--float16").output
    result = _infer(*args)  # nor the other way round
    assert "recomputing" in result.stderr and np.load(out / "depth1.npy").dtype == np.float32

