"""The card's held-out from-real set: pooled flow counts by band, hand-checked, and the set on a tree."""

from pathlib import Path

import numpy as np
import pytest

from emr_infer.errors import EmrError
from emr_infer.report.card_from_real import FlowTally, evaluate_from_real, tree_pairs
from emr_infer.runtime.predictor import Predictor
from emr_infer.synth.exact import read_exact
from emr_infer.synth.real_tree import FromRealSettings, list_frames, write_from_real_tree

FRAMES = Path(__file__).parents[3] / "samples" / "real_frames" / "kitti_raw_2011_09_26_unknown_drive"
#: One row of five true flows along u, 0, 2, 20, 50 and 150 px long; the first three seen at t+1.
TRUTH = np.array([[[0.0, 0.0], [2.0, 0.0], [20.0, 0.0], [50.0, 0.0], [150.0, 0.0]]])
VALID = np.ones((1, 5), bool)
SEEN = np.array([[True, True, True, False, False]])


def tally(pred, scale=1.0):
    counts = FlowTally()
    counts.add(pred, TRUTH, VALID, SEEN, scale)
    return counts.result("x")


def test_zero_flow_is_an_outlier_wherever_the_truth_is_longer_than_3_px():
    out = tally(np.zeros_like(TRUTH))
    # Outliers: 20, 50, 150 (error > 3 px and > 5 % of the length): 3 of 5, 1 of the 3 seen.
    assert out["x.Fl-all"] == pytest.approx(60.0)
    assert out["x.Fl-noc"] == pytest.approx(100.0 / 3)
    assert out["x.EPE"] == pytest.approx((0 + 2 + 20 + 50 + 150) / 5)  # 44.4 px
    assert (out["x.Fl-lt10"], out["x.Fl-10-40"], out["x.Fl-40-100"], out["x.Fl-gt100"]) == (0.0, 100.0, 100.0, 100.0)
    assert out["x.len_ratio-gt100"] == 0.0


def test_half_length_flow_has_a_length_ratio_of_one_half_in_every_band():
    out = tally(0.5 * TRUTH)
    assert out["x.len_ratio-lt10"] == pytest.approx(0.5)  # (0 + 1) / (0 + 2)
    assert out["x.len_ratio-40-100"] == pytest.approx(0.5)
    # errors 0, 1, 10, 25, 75 px: the last three are outliers
    assert out["x.Fl-all"] == pytest.approx(60.0) and out["x.Fl-lt10"] == 0.0


def test_flows_are_scored_at_kitti_width():
    # At twice the size the 2 px flow is 4 px long: zero flow misses it too, and it moves band.
    out = tally(np.zeros_like(TRUTH), scale=2.0)
    assert out["x.Fl-all"] == pytest.approx(80.0)
    assert out["x.EPE"] == pytest.approx(2 * 44.4)
    assert out["x.Fl-lt10"] == pytest.approx(50.0)  # lengths 0 and 4 px


def test_a_folder_without_pairs_is_refused(tmp_path):
    with pytest.raises(EmrError, match="no pairs"):
        tree_pairs(tmp_path)


def test_the_set_on_a_small_tree(tmp_path):
    fx, fy, cx, cy = np.loadtxt(FRAMES / "intrinsics.txt")
    v = np.arange(125, dtype=np.float64)[:, None]
    (tmp_path / "depth").mkdir()
    for path in FRAMES.glob("*.jpg"):
        np.save(tmp_path / "depth" / f"{path.stem}.npy",
                np.broadcast_to(np.where(v > cy + 2, fy * 1.65 / np.maximum(v - cy, 1e-9), 30.0), (125, 414)))
    settings = FromRealSettings(images=str(FRAMES), intrinsics=(fx, fy, cx, cy), baseline=0.54, pairs=2, seed=9,
                                size_wh=(414, 125), source_wh=(414, 125), depth=str(tmp_path / "depth"))
    write_from_real_tree(tmp_path / "tree", settings, list_frames(FRAMES))
    out = evaluate_from_real(Predictor(threads=1), tmp_path / "tree")
    assert out["from_real.pairs"] == 2.0
    valid = longer = 0
    for drive in tree_pairs(tmp_path / "tree"):
        arrays = read_exact(drive / "emr_exact" / "0000000000.npz")
        length = np.linalg.norm(arrays["flow"], axis=-1)[arrays["valid"]] * 1242 / 414
        valid, longer = valid + length.size, longer + (length > 3).sum()
    assert out["from_real.zero_flow.Fl-all"] == pytest.approx(100.0 * longer / valid)
    for name in ("model", "dis_flow"):
        assert 0.0 <= out[f"from_real.{name}.Fl-all"] <= 100.0
    assert out["from_real.zero_flow.t_err_pct_mean"] == pytest.approx(100.0)
    assert np.isfinite(out["from_real.model.t_err_pct_mean"])


def test_card_refuses_a_from_real_folder_without_pairs_in_one_line(tmp_path):
    from click.testing import CliRunner

    from emr_infer.cli import main
    from tests.cli_checks import assert_user_error

    result = CliRunner().invoke(main, ["card", "--from-real", str(tmp_path)])
    assert_user_error(result, "--from-real", "no pairs")
