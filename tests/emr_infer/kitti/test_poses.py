"""KITTI odometry pose files: 12 and 13 columns, counts, errors, round trips, the real files."""

import numpy as np
import pytest

from emr_infer.errors import EmrError
from emr_infer.geometry.se3 import se3_exp
from emr_infer.kitti import poses
from tests.emr_infer.kitti.fake_kitti import ODOMETRY_SAMPLES

ROW = "1 0 0 1.5 0 1 0 -2 0 0 1 3.25"


def write(tmp_path, text, name="poses.txt"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_read_12_columns(tmp_path):
    got = poses.read_poses(write(tmp_path, f"{ROW}\n{ROW}\n"))
    assert got.shape == (2, 4, 4)
    np.testing.assert_array_equal(got[0, :3, 3], [1.5, -2.0, 3.25])
    np.testing.assert_array_equal(got[1, 3], [0, 0, 0, 1])


def test_read_13_columns_returns_indices(tmp_path):
    indices, got = poses.read_poses_indexed(write(tmp_path, f"4 {ROW}\n7 {ROW}\n"))
    np.testing.assert_array_equal(indices, [4, 7])
    np.testing.assert_array_equal(got[1, :3, 3], [1.5, -2.0, 3.25])


def test_12_columns_are_indexed_from_zero(tmp_path):
    indices, _ = poses.read_poses_indexed(write(tmp_path, f"{ROW}\n{ROW}\n{ROW}\n"))
    np.testing.assert_array_equal(indices, [0, 1, 2])


@pytest.mark.parametrize(
    "text, message",
    [
        ("1 2 3 4 5 6 7 8 9 10 11\n", "line 1: 11 numbers, expected 12 or 13"),
        (f"{ROW}\n0 {ROW}\n", "line 2: 13 numbers, expected 12"),
        (f"{ROW}\n{ROW} x\n", "line 2: not a list of numbers"),
        ("\n\n", "has no poses"),
        (f"1.5 {ROW}\n", "must be a frame index"),
        (f"3 {ROW}\n3 {ROW}\n", "appears twice"),
    ],
)
def test_malformed_pose_file_names_file_and_line(tmp_path, text, message):
    path = write(tmp_path, text, "bad_poses.txt")
    with pytest.raises(EmrError, match=message) as err:
        poses.read_poses(path)
    assert "bad_poses.txt" in str(err.value)


def test_missing_pose_file(tmp_path):
    with pytest.raises(EmrError, match="none.txt"):
        poses.read_poses(tmp_path / "none.txt")


def test_read_for_count_orders_13_columns(tmp_path):
    shifted = "1 0 0 9 0 1 0 0 0 0 1 0"
    got = poses.read_poses_for_count(write(tmp_path, f"1 {shifted}\n0 {ROW}\n"), 2)
    assert got[0, 0, 3] == 1.5 and got[1, 0, 3] == 9.0


@pytest.mark.parametrize("text", [f"{ROW}\n{ROW}\n", f"0 {ROW}\n2 {ROW}\n1 {ROW}\n5 {ROW}\n", f"0 {ROW}\n1 {ROW}\n3 {ROW}\n"])
def test_read_for_count_wrong_count_or_missing_frames(tmp_path, text):
    with pytest.raises(EmrError, match="the ground truth has 3"):
        poses.read_poses_for_count(write(tmp_path, text), 3)


@pytest.mark.parametrize("shape", [(5, 4, 4), (5, 3, 4)])
def test_write_read_round_trip(tmp_path, shape):
    rng = np.random.default_rng(0)
    data = se3_exp(rng.normal(size=(5, 6)) * [10, 10, 10, 1, 1, 1])  # rigid transforms
    path = poses.write_poses(tmp_path / "out" / "09.txt", data[:, : shape[1]])
    np.testing.assert_allclose(poses.read_poses(path), data, rtol=1e-12, atol=1e-15)
    assert len(path.read_text().splitlines()[0].split()) == 12


@pytest.mark.parametrize("line, why", [
    ("0 0 0 0 0 0 0 0 0 0 0 0", "not a rotation"),                        # all zeros: singular
    ("2 0 0 0 0 1 0 0 0 0 1 0", "not a rotation"),                        # a scale, not a rotation
    ("-1 0 0 0 0 1 0 0 0 0 1 0", "not a rotation"),                       # a mirror: det -1
    ("1 0 0 1e308 0 1 0 0 0 0 1 0", "not finite or a position beyond"),  # 1e308 m
    ("1 0 0 nan 0 1 0 0 0 0 1 0", "not finite or a position beyond"),
])
def test_a_line_that_is_not_a_camera_pose_is_named(tmp_path, line, why):
    path = write(tmp_path, "1 0 0 0 0 1 0 0 0 0 1 0\n" + line + "\n")
    with pytest.raises(EmrError, match=f"line 2: not a camera pose .*{why}"):
        poses.read_poses(path)


def test_write_rejects_bad_shape(tmp_path):
    with pytest.raises(ValueError):
        poses.write_poses(tmp_path / "p.txt", np.zeros((2, 4, 3)))


def test_real_pose_files():
    gt = poses.read_poses(ODOMETRY_SAMPLES / "poses" / "09.txt")
    pred = poses.read_poses(ODOMETRY_SAMPLES / "example_predictions" / "example_1" / "09.txt")
    assert gt.shape == pred.shape == (1591, 4, 4)
    np.testing.assert_allclose(gt[0], np.eye(4), atol=1e-9)
    np.testing.assert_allclose(gt[1, :3, 3], [2.138869e-02, -8.456433e-03, 2.880714e-01])
