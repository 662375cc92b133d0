"""``emr synth``: the three subcommands write their trees; user mistakes end in one line, exit 2."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from emr_infer.cli import main
from emr_infer.cli.synth_cmd import parse_size
from emr_infer.errors import EmrError
from emr_infer.kitti.datasets import KittiOdometry, KittiRaw, SceneFlow2015
from emr_infer.kitti.poses import read_poses
from emr_infer.synth.trajectory import MAX_ACCEL, SPEED_RANGE

SMALL = ["--size", "96x32", "--seed", "4"]


def run(*args):
    return CliRunner().invoke(main, ["synth", *map(str, args)])


def _one_error_line(result):
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("emr: error: "), result.output
    return lines[0]


def test_scene_flow_command_writes_a_readable_tree(tmp_path):
    result = run("scene-flow", "--out", tmp_path / "sf", "--count", 2, *SMALL)
    assert result.exit_code == 0, result.output
    assert "wrote 2 pair(s) of 96x32" in result.output
    assert SceneFlow2015(tmp_path / "sf").ids == [0, 1]
    assert (tmp_path / "sf" / "training" / "emr_exact" / "000001.npz").is_file()


def test_scene_flow_no_exact_skips_the_side_file(tmp_path):
    assert run("scene-flow", "--out", tmp_path, "--count", 1, "--no-exact", *SMALL).exit_code == 0
    assert not (tmp_path / "training" / "emr_exact").exists()


def test_raw_command_writes_drives_and_split_lists(tmp_path):
    result = run("raw", "--out", tmp_path, "--drives", 2, "--frames", 2, *SMALL)
    assert result.exit_code == 0, result.output
    assert KittiRaw(tmp_path).frames("2000_01_01_drive_0002_sync") == [0, 1]
    assert (tmp_path / "kitti_train.txt").read_text() == "2000_01_01_drive_0001_sync 0000000000\n"


def test_odometry_command_writes_sequences(tmp_path):
    result = run("odometry", "--out", tmp_path, "--sequences", 1, "--frames", 2, *SMALL)
    assert result.exit_code == 0, result.output
    assert KittiOdometry(tmp_path).poses("00").shape == (2, 4, 4)


@pytest.mark.parametrize("command", [["scene-flow", "--count", 1], ["raw", "--drives", 1, "--frames", 2],
                                     ["odometry", "--sequences", 1, "--frames", 2]])
def test_refuses_a_non_empty_folder_unless_forced(tmp_path, command):
    (tmp_path / "keep.txt").write_text("user data")
    line = _one_error_line(run(*command, "--out", tmp_path, *SMALL))
    assert "not empty" in line and "--force" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt"]
    assert run(*command, "--out", tmp_path, "--force", *SMALL).exit_code == 0
    assert (tmp_path / "keep.txt").read_text() == "user data"


def _fail_on_the_second_pair(monkeypatch):
    from emr_infer.synth import layouts

    real, calls = layouts.write_scene_flow_sample, []

    def write(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        return real(*args, **kwargs)

    monkeypatch.setattr(layouts, "write_scene_flow_sample", write)


def test_a_failed_run_leaves_no_partial_tree_and_no_new_folder(tmp_path, monkeypatch):
    _fail_on_the_second_pair(monkeypatch)
    result = run("scene-flow", "--out", tmp_path / "sf", "--count", 3, *SMALL)
    assert result.exit_code == 2 and result.stderr.startswith("emr: error: cannot write the tree")
    assert "No space left on device" in result.stderr and len(result.stderr.splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_a_failed_forced_run_keeps_what_the_folder_held(tmp_path, monkeypatch):
    assert run("scene-flow", "--out", tmp_path, "--count", 1, *SMALL).exit_code == 0
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    _fail_on_the_second_pair(monkeypatch)
    result = run("scene-flow", "--out", tmp_path, "--count", 3, "--seed", 5, "--force", "--size", "96x32")
    assert result.exit_code == 2 and "No space left on device" in result.stderr
    assert {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()} == before


def test_refuses_an_out_that_is_a_file(tmp_path):
    (tmp_path / "file").write_text("x")
    assert "not a folder" in _one_error_line(run("scene-flow", "--out", tmp_path / "file", "--count", 1))


@pytest.mark.parametrize("size", ["96x", "axb", "96 by 32", "16x16", "5000x100", "0x0", "-96x32"])
def test_bad_size_is_one_line(tmp_path, size):
    line = _one_error_line(run("scene-flow", "--out", tmp_path / "o", "--count", 1, "--size", size))
    assert "size" in line
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("args", [["scene-flow", "--count", 0], ["raw", "--frames", 1], ["raw", "--drives", 0],
                                  ["odometry", "--frames", 1], ["odometry", "--sequences", 0],
                                  ["scene-flow", "--seed", -1]])
def test_bad_counts_are_one_line(tmp_path, args):
    _one_error_line(run(args[0], "--out", tmp_path / "o", *SMALL, *args[1:]))
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("command, args", [("scene-flow", ["--count", 1]), ("raw", ["--drives", 1, "--frames", 2]),
                                           ("odometry", ["--sequences", 1, "--frames", 2])])
def test_varied_look_writes_its_metadata(tmp_path, command, args):
    result = run(command, "--out", tmp_path, *args, "--look", "varied", *SMALL)
    assert result.exit_code == 0, result.output
    assert "varied look" in result.output and "emr_synth.json" in result.output
    meta = json.loads((tmp_path / "emr_synth.json").read_text())
    assert meta["look"] == "varied" and meta["layout"] == command and len(meta["items"]) == 1


def _tree_bytes(root):
    return {p.relative_to(root): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_kitti_look_is_the_default(tmp_path):
    for name, look in (("a", []), ("b", ["--look", "kitti"])):
        assert run("scene-flow", "--out", tmp_path / name, "--count", 1, "--no-exact", *look, *SMALL).exit_code == 0
    assert _tree_bytes(tmp_path / "a") == _tree_bytes(tmp_path / "b")
    assert not (tmp_path / "a" / "emr_synth.json").exists()


@pytest.mark.parametrize("command", [["scene-flow", "--count", 3], ["raw", "--drives", 3, "--frames", 2, "--exact"],
                                     ["odometry", "--sequences", 3, "--frames", 2]])
def test_jobs_write_the_same_bytes_as_one_process(tmp_path, command):
    """Three items on two processes (varied look, so the draws' record is merged too)."""
    for name, jobs in (("one", 1), ("two", 2)):
        result = run(*command, "--out", tmp_path / name, "--look", "varied", "--jobs", jobs, *SMALL)
        assert result.exit_code == 0, result.output
    one, two = _tree_bytes(tmp_path / "one"), _tree_bytes(tmp_path / "two")
    assert len(one) > 10 and one == two


def test_bad_jobs_is_one_line_and_writes_nothing(tmp_path):
    line = _one_error_line(run("raw", "--out", tmp_path / "o", "--jobs", 0, *SMALL))
    assert "--jobs must be at least 1, got 0" in line
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("command", [["scene-flow", "--count", 1], ["raw", "--drives", 1, "--frames", 2],
                                     ["odometry", "--sequences", 1, "--frames", 2]])
@pytest.mark.parametrize("look", ["vivid", "KITTI", ""])
def test_bad_look_is_one_line(tmp_path, command, look):
    line = _one_error_line(run(*command, "--out", tmp_path / "o", "--look", look, *SMALL))
    assert "--look must be one of kitti, varied" in line
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("text, size", [("1242x375", (1242, 375)), (" 416 X 128 ", (416, 128)), ("32x16", (32, 16))])
def test_parse_size(text, size):
    assert parse_size(text) == size


@pytest.mark.parametrize("text", ["31x16", "32x15", "1242", "x375"])
def test_parse_size_rejects(text):
    with pytest.raises(EmrError):
        parse_size(text)


def _steps(poses):
    """Distance the left camera travels between consecutive frames, metres."""
    return np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)


@pytest.mark.parametrize("command, count", [("raw", "--drives"), ("odometry", "--sequences")])
def test_speed_sets_the_ego_speeds_and_is_recorded(tmp_path, command, count):
    """Drives at 2.5-3 m a frame move 2.5-3 m a frame (a drive starts at a speed in the range,
    or at rest, and the speed changes by at most MAX_ACCEL a frame); the range goes to
    emr_synth.json."""
    result = run(command, "--out", tmp_path, count, 3, "--frames", 6, "--speed", "2.5,3", *SMALL)
    assert result.exit_code == 0, result.output
    if command == "raw":
        poses = [read_poses(tmp_path / "2000_01_01" / f"2000_01_01_drive_{d:04d}_sync" / "poses.txt")
                 for d in (1, 2, 3)]
    else:
        poses = [KittiOdometry(tmp_path).poses(s) for s in ("00", "01", "02")]
    moving = 0
    for p in poses:
        steps = _steps(p)
        assert steps.max() < 3.0 + 0.01, steps
        if steps.max() > 6 * MAX_ACCEL + 0.01:  # not a drive that starts at rest
            assert steps.min() > 2.5 - 6 * MAX_ACCEL - 0.01, steps
            moving += 1
    assert moving >= 1
    meta = json.loads((tmp_path / "emr_synth.json").read_text())
    assert meta["ego_speed_range_m_per_frame"] == [2.5, 3.0] and meta["look"] == "kitti"


def test_the_default_speed_writes_the_tree_of_old(tmp_path):
    """--speed 0.3,1.5 (the default) gives the same bytes as no --speed and no metadata file."""
    for name, speed in (("a", []), ("b", ["--speed", "0.3,1.5"])):
        assert run("raw", "--out", tmp_path / name, "--drives", 1, "--frames", 3, *speed, *SMALL).exit_code == 0
    assert _tree_bytes(tmp_path / "a") == _tree_bytes(tmp_path / "b")
    assert not (tmp_path / "a" / "emr_synth.json").exists()
    steps = _steps(read_poses(tmp_path / "a" / "2000_01_01" / "2000_01_01_drive_0001_sync" / "poses.txt"))
    assert steps.max() <= SPEED_RANGE[1] + 0.01


def test_varied_look_records_its_speed_with_its_draws(tmp_path):
    result = run("raw", "--out", tmp_path, "--drives", 1, "--frames", 2, "--look", "varied", "--speed", "1,2", *SMALL)
    assert result.exit_code == 0, result.output
    meta = json.loads((tmp_path / "emr_synth.json").read_text())
    assert meta["ego_speed_range_m_per_frame"] == [1.0, 2.0] and len(meta["items"]) == 1


@pytest.mark.parametrize("speed", ["3,1", "-1,2", "x", "1", "1,2,3", "1,inf", "nan,1"])
def test_bad_speed_is_one_line_and_writes_nothing(tmp_path, speed):
    _one_error_line(run("raw", "--out", tmp_path / "o", "--drives", 1, "--frames", 2, "--speed", speed, *SMALL))
    assert not (tmp_path / "o").exists()
