"""``emr odometry`` on the TEST FIXTURE model: its ego-motion is one known translation, so the
chained pose file is known exactly."""

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from emr_infer.cli import main
from emr_infer.geometry.se3 import chain_trajectory
from emr_infer.kitti.poses import read_poses

from tests.emr_infer.conftest import fixture_transform
from tests.emr_infer.fixture_trees import write_frame, write_odometry_sequence


def run(*args):
    return CliRunner().invoke(main, ["odometry", *map(str, args)])


def expected_poses(count):
    return chain_trajectory(np.repeat(fixture_transform()[None], count - 1, axis=0))


@pytest.fixture
def sequence(tmp_path):
    return write_odometry_sequence(tmp_path / "odometry", "09", 4)


def test_sequence_folder_to_kitti_pose_file(tmp_path, sequence, fixture_model):
    out = tmp_path / "poses.txt"
    result = run(sequence, "--model", fixture_model, "--threads", "1", "-o", out)
    assert result.exit_code == 0, result.output
    assert "4 poses (3 pairs) written" in result.output and result.stderr == ""
    poses = read_poses(out)
    np.testing.assert_allclose(poses, expected_poses(4), atol=1e-6)
    # the camera centre moves by -t a frame
    np.testing.assert_allclose(poses[3, :3, 3], -3 * fixture_transform()[:3, 3], atol=1e-6)
    assert len(out.read_text().splitlines()) == 4 and len(out.read_text().split("\n")[0].split()) == 12


def test_camera_height_scales_the_trajectory(tmp_path, sequence, fixture_model):
    from emr_infer.geometry.road import road_height
    from emr_infer.kitti.calib import sequence_calib

    out = tmp_path / "poses.txt"
    result = run(sequence, "--model", fixture_model, "--threads", "1", "--camera-height", "1.65", "-o", out)
    assert result.exit_code == 0, result.output
    K, baseline = sequence_calib(sequence, 2)
    width, height = cv2_size(sequence / "image_2" / "000000.png")
    scale = 1.65 / road_height(np.full((height, width), 20.0 * baseline), K)  # the fixture's depth is 20 B
    expected = expected_poses(4)
    expected[:, :3, 3] *= scale
    np.testing.assert_allclose(read_poses(out), expected, atol=1e-5)


def cv2_size(path):
    import cv2

    image = cv2.imread(str(path))
    return image.shape[1], image.shape[0]


def test_grey_sequence_reads_image_0_without_warning(tmp_path, fixture_model):
    folder = write_odometry_sequence(tmp_path / "odometry", "01", 3, camera=0)
    result = run(folder, "--model", fixture_model, "-o", tmp_path / "p.txt")
    assert result.exit_code == 0, result.output
    assert result.stderr == ""
    np.testing.assert_allclose(read_poses(tmp_path / "p.txt"), expected_poses(3), atol=1e-6)


def test_plain_grey_frames_warn_once(tmp_path, fixture_model):
    for k in range(3):
        write_frame(tmp_path / "frames" / f"f{k}.png", k, grey=True)
    result = run(tmp_path / "frames", "--model", fixture_model, "--intrinsics", "300,300,159.5,47.5",
                 "-o", tmp_path / "p.txt")
    assert result.exit_code == 0, result.output
    lines = result.stderr.strip().splitlines()
    assert lines[0].startswith("emr: warning:") and "grayscale" in lines[0]
    assert "more warning(s)" in lines[-1]


def test_frames_folder_without_intrinsics_warns_and_chains(tmp_path, fixture_model):
    for k in range(3):
        write_frame(tmp_path / "frames" / f"{k:03d}.png", k)
    result = run(tmp_path / "frames", "--model", fixture_model, "-o", tmp_path / "p.txt")
    assert result.exit_code == 0, result.output
    assert "no intrinsics given" in result.stderr
    np.testing.assert_allclose(read_poses(tmp_path / "p.txt"), expected_poses(3), atol=1e-6)


def test_a_bad_frame_leaves_no_pose_file(tmp_path, sequence, fixture_model):
    frame = sequence / "image_2" / "000002.png"
    frame.write_bytes(frame.read_bytes()[:-40])
    out = tmp_path / "poses.txt"
    result = run(sequence, "--model", fixture_model, "-o", out)
    assert result.exit_code == 2 and "truncated" in result.stderr
    assert not out.exists() and list(tmp_path.iterdir()) == [tmp_path / "odometry"]


@pytest.mark.parametrize(
    "args, fragment",
    [
        (("{seq}", "--model", "{tmp}/absent.onnx"), "model not found"),
        (("{tmp}/absent", "--model", "{model}"), "input not found"),
        (("{seq}", "--model", "{model}", "--camera", "0"), "has no image_0/ folder"),
        (("{seq}", "--model", "{model}", "--intrinsics", "1,2,3"), "--intrinsics expects four numbers"),
        (("{seq}", "--model", "{model}", "--intrinsics", "300,300,159.5,47.5", "--calib", "{seq}/calib.txt"),
         "either --intrinsics or --calib"),
        (("{seq}/image_2/000000.png", "--model", "{model}"), "one image given"),
        (("{seq}/image_2", "--model", "{model}", "--calib", "{raw_calib}"), "calibration is for 1242x375 images"),
    ],
)
def test_usage_errors(tmp_path, sequence, fixture_model, args, fragment):
    raw_calib = Path(__file__).parents[3] / "emr_infer" / "assets" / "raw_calib" / "calib_cam_to_cam_2011_09_26.txt"
    values = {"seq": sequence, "model": fixture_model, "tmp": tmp_path, "raw_calib": raw_calib}
    result = run(*(a.format(**values) for a in args), "-o", tmp_path / "p.txt")
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("emr: error: ") and fragment in lines[0], result.stderr
    assert not (tmp_path / "p.txt").exists()
