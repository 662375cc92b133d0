"""``emr bench --folder``: end-to-end folder rows beside the model-only rate, on the TEST FIXTURE model."""

import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from emr_infer.cli import main
from emr_infer.runtime.outputs import FORMAT_GROUPS


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    folder = tmp_path_factory.mktemp("frames")
    rng = np.random.default_rng(0)
    for k in range(5):
        assert cv2.imwrite(str(folder / f"{k:06d}.png"), rng.integers(0, 256, (80, 200, 3), dtype=np.uint8))
    return folder


@pytest.fixture(scope="module")
def folder_rows(fixture_model, frames, tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "rows.json"
    result = CliRunner().invoke(main, ["bench", "--model", str(fixture_model), "--runs", "2", "--threads", "1",
                                       "--folder", str(frames), "--pairs", "3", "--prefetch", "0,2",
                                       "--json", str(out)])
    assert result.exit_code == 0, result.output
    return json.loads(out.read_text()), result.output


def test_one_row_per_prefetch_depth_beside_the_model_only_rate(folder_rows, fixture_model):
    data, output = folder_rows
    assert [row["backend"] for row in data["bench"]] == ["onnxruntime"]
    rows = data["folder"]
    assert [row["depth"] for row in rows] == [0, 2]
    for row in rows:
        assert (row["model"], row["frame_size"], row["pairs"], row["formats"]) == (
            str(fixture_model), "200x80", 3, "npz,kitti")
        assert row["pairs_s"] == pytest.approx(3 / row["wall_s"])
        assert row["share_of_model_rate"] == pytest.approx(row["pairs_s"] / row["model_pairs_s"])
        assert row["peak_rss_mb"] > 10 and row["startup_s"] > 0
    assert "emr infer on a folder" in output


def test_the_output_size_is_what_the_groups_write(folder_rows):
    (row, _) = folder_rows[0]["folder"]
    npy_floats = 200 * 80 * (1 + 1 + 3 + 6 + 1)  # depth1, depth2, scene flow, twists, rigidity
    assert "se3_field.npy" not in FORMAT_GROUPS["npz"]
    assert npy_floats * 4 / 2**20 < row["output_mb_per_pair"] < npy_floats * 4 / 2**20 + 0.3


@pytest.mark.parametrize("args, fragment", [
    (["--prefetch", "a"], "--prefetch expects depths >= 0"),
    (["--prefetch", "-1"], "--prefetch expects depths >= 0"),
    (["--prefetch", "0,1000000"], "at most 64"),
    (["--format", "jpeg"], "--format 'jpeg'"),
])
def test_usage_errors(fixture_model, frames, args, fragment):
    result = CliRunner().invoke(main, ["bench", "--model", str(fixture_model), "--runs", "1", "--threads", "1",
                                       "--folder", str(frames), *args])
    assert result.exit_code == 2 and fragment in result.stderr, result.output
