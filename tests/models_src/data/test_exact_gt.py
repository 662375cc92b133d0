"""Exact ground truth as training targets: consistency with the flow, flip and crop, static
mask, nearest resize, bad files, and the supervised data set."""

from __future__ import annotations

import numpy as np
import pytest
from torch.utils.data import default_collate

from emr_infer.errors import EmrError
from emr_infer.geometry.camera import Intrinsics, backproject, project
from emr_infer.geometry.se3 import se3_exp, se3_log
from emr_infer.synth.exact import read_exact, write_npz
from emr_infer.synth.layouts import write_raw_tree
from models_src.data.augment import AugmentConfig, flip_intrinsics
from models_src.data.exact_gt import augment_targets, exact_path, read_targets
from models_src.data.raw import KittiRawDataset, MonocularFolderDataset
from models_src.data.sample import TARGET_KEYS

SIZE_WH = (160, 64)
DRIVE = "2000_01_01/2000_01_01_drive_0001_sync"


@pytest.fixture(scope="module")
def exact_tree(tmp_path_factory):
    root = tmp_path_factory.mktemp("exact")
    write_raw_tree(root / "raw", drives=1, frames=3, seed=11, size_wh=SIZE_WH, exact=True)
    write_raw_tree(root / "plain", drives=1, frames=3, seed=11, size_wh=SIZE_WH, exact=False)
    return root


def _file(root):
    return root / "raw" / DRIVE / "emr_exact" / "0000000000.npz"


def _intrinsics(root) -> Intrinsics:
    return Intrinsics(*read_exact(_file(root))["intrinsics"])


def _reprojection_error(targets, K: Intrinsics) -> float:
    """Largest |project(Exp(twist) X) - (pixel + flow)| over the pixels with a flow target."""
    keep = targets["flow_valid"] & (targets["depth1"] > 0)
    points = backproject(targets["depth1"], K)
    moved = (se3_exp(targets["twist"].astype(np.float64))[..., :3, :3] @ points[..., None])[..., 0]
    moved += se3_exp(targets["twist"].astype(np.float64))[..., :3, 3]
    uv, _ = project(moved, K)
    v, u = np.mgrid[0:keep.shape[0], 0:keep.shape[1]]
    expected = np.stack([u, v], -1) + targets["flow"]
    return float(np.abs(uv - expected)[keep].max())


def test_exp_of_the_twist_field_moves_every_point_to_where_the_flow_says(exact_tree):
    targets = read_targets(_file(exact_tree), SIZE_WH[::-1])
    assert targets["flow_valid"].mean() > 0.5
    assert _reprojection_error(targets, _intrinsics(exact_tree)) < 2e-3


def test_static_pixels_move_with_t_ego_and_the_background_twist_is_its_log(exact_tree):
    arrays = read_exact(_file(exact_tree))
    targets = read_targets(_file(exact_tree), SIZE_WH[::-1])
    ego = se3_log(arrays["T_ego"]).astype(np.float32)
    background = arrays["obj_map"] == 0
    np.testing.assert_allclose(targets["twist"][background], np.broadcast_to(ego, (background.sum(), 6)))
    same = np.abs(targets["twist"] - ego).max(-1) < 1e-6
    np.testing.assert_array_equal(targets["static"], same)
    assert targets["static"][background].all()


@pytest.mark.parametrize("crop_xy", [(0, 0), (16, 8)])
def test_flipped_and_cropped_targets_stay_consistent_with_their_intrinsics(exact_tree, crop_xy):
    targets = read_targets(_file(exact_tree), SIZE_WH[::-1])
    crop_wh = (128, 48)
    out = augment_targets(targets, SIZE_WH, True, crop_xy, crop_wh)
    K = flip_intrinsics(_intrinsics(exact_tree), SIZE_WH[0]).crop(*crop_xy)
    assert out["depth1"].shape == crop_wh[::-1] and out["twist"].shape == (48, 128, 6)
    assert _reprojection_error(out, K) < 2e-3
    mirror = np.diag([-1.0, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(out["T_ego"], mirror @ targets["T_ego"] @ mirror)
    x0, y0 = crop_xy
    np.testing.assert_array_equal(out["depth1"], targets["depth1"][y0:y0 + 48, ::-1][:, x0:x0 + 128])


def test_nearest_resize_reads_half_pixel_centres_and_scales_the_flow():
    rows = np.arange(16, dtype=np.float32).reshape(4, 4)
    targets = {"depth1": rows, "depth2": rows, "flow": np.stack([rows, -rows], -1),
               "flow_valid": rows > 4, "twist": np.repeat(rows[..., None], 6, -1),
               "static": rows < 6, "T_ego": np.eye(4)}
    out = augment_targets(targets, (2, 2), False, (0, 0), (2, 2))
    assert out["depth1"].tolist() == [[5.0, 7.0], [13.0, 15.0]]  # source rows and columns 1, 3
    assert out["flow"][..., 0].tolist() == [[2.5, 3.5], [6.5, 7.5]]
    assert out["static"].tolist() == [[True, False], [False, False]]
    assert targets["flow"][1, 1, 0] == 5.0  # the input is unchanged


def _broken(tmp_path, exact_tree, **changes):
    arrays = {**read_exact(_file(exact_tree)), **changes}
    path = tmp_path / "broken.npz"
    write_npz(path, arrays)
    return path


def test_a_nan_in_the_ground_truth_is_reported_with_its_path(exact_tree, tmp_path):
    depth = read_exact(_file(exact_tree))["depth1"].copy()
    depth[3, 3] = np.nan
    path = _broken(tmp_path, exact_tree, depth1=depth)
    with pytest.raises(EmrError, match=r"broken.npz: depth1 holds NaN or inf"):
        read_targets(path, SIZE_WH[::-1])


def test_a_map_of_the_wrong_shape_is_reported_with_its_path(exact_tree, tmp_path):
    path = _broken(tmp_path, exact_tree, flow=np.zeros((64, 150, 2), np.float32))
    with pytest.raises(EmrError, match=r"broken.npz: flow has shape \(64, 150, 2\), expected \(64, 160, 2\)"):
        read_targets(path, SIZE_WH[::-1])


def _augment() -> AugmentConfig:
    return AugmentConfig(resize_wh=SIZE_WH, crop_wh=(128, 48))


def test_supervised_samples_are_never_time_swapped_and_a_flipped_one_is_monocular(exact_tree):
    dataset = KittiRawDataset(exact_tree / "raw", None, _augment(), seed=0, exact=True)
    seen_flip = set()
    for epoch in range(6):
        dataset.set_epoch(epoch)
        for index in range(len(dataset)):
            sample = dataset[index]
            assert set(TARGET_KEYS) <= set(sample) and bool(sample["has_gt"])
            assert not bool(sample["time_swapped"])
            flipped = bool(sample["flipped"])
            assert bool(sample["has_stereo"]) is not flipped
            seen_flip.add(flipped)
            assert tuple(sample["gt_flow"].shape) == (2, 48, 128)
    assert seen_flip == {True, False}


def test_exact_path_is_next_to_the_image_folders(exact_tree):
    left = exact_tree / "raw" / DRIVE / "image_02" / "data" / "0000000001.png"
    assert exact_path(left) == exact_tree / "raw" / DRIVE / "emr_exact" / "0000000001.npz"


def test_a_tree_without_exact_ground_truth_fails_at_start_up_naming_the_folder_and_the_flag(exact_tree):
    with pytest.raises(EmrError, match=r"emr_exact is missing \(write it with `emr synth raw --exact`\)"):
        KittiRawDataset(exact_tree / "plain", None, _augment(), seed=0, exact=True)


def test_unlabelled_samples_carry_zero_targets_and_collate_with_supervised_ones(exact_tree):
    supervised = KittiRawDataset(exact_tree / "raw", None, _augment(), seed=0, exact=True)
    K = _intrinsics(exact_tree)
    mono = MonocularFolderDataset(exact_tree / "plain" / DRIVE / "image_02" / "data", K, _augment(),
                                  seed=0, with_targets=True)
    batch = default_collate([supervised[0], mono[0]])
    assert batch["has_gt"].tolist() == [True, False]
    assert float(batch["gt_depth1"][1].abs().sum()) == 0.0 and float(batch["gt_depth1"][0].max()) > 0
    assert batch["gt_ego"][1].tolist() == np.eye(4).tolist()
    plain = MonocularFolderDataset(exact_tree / "plain" / DRIVE / "image_02" / "data", K, _augment(), seed=0)
    assert "has_gt" not in plain[0]


def test_in_stages_1_and_2_supervised_samples_keep_the_papers_augmentation(exact_tree):
    """Flipped or time-swapped draws stay stereo (the self-supervised losses see the paper's
    augmentation) and lose their targets; the others keep both."""
    dataset = KittiRawDataset(exact_tree / "raw", None, _augment(), seed=0, exact=True)
    dataset.set_stage(2)
    kinds = set()
    for epoch in range(8):
        dataset.set_epoch(epoch)
        for index in range(len(dataset)):
            sample = dataset[index]
            changed = bool(sample["flipped"]) or bool(sample["time_swapped"])
            assert bool(sample["has_stereo"]) and bool(sample["has_gt"]) is not changed
            kinds.add((bool(sample["flipped"]), bool(sample["time_swapped"])))
    assert len(kinds) == 4
    dataset.set_stage(0)
    dataset.set_epoch(0)
    assert not any(bool(dataset[i]["time_swapped"]) for i in range(len(dataset)))


@pytest.fixture(scope="module")
def from_real_tree(tmp_path_factory):
    """A two-pair ``emr synth from-real`` tree of the shipped real frames (road-plane depth maps)."""
    from pathlib import Path

    from emr_infer.synth.real_tree import FromRealSettings, list_frames, write_from_real_tree

    frames_dir = Path(__file__).parents[3] / "samples" / "real_frames" / "kitti_raw_2011_09_26_unknown_drive"
    root = tmp_path_factory.mktemp("from_real")
    fx, fy, cx, cy = np.loadtxt(frames_dir / "intrinsics.txt")
    v = np.arange(125, dtype=np.float64)[:, None]
    (root / "depth").mkdir()
    for path in frames_dir.glob("*.jpg"):
        plane = np.where(v > cy + 2, fy * 1.65 / np.maximum(v - cy, 1e-9), 30.0)
        np.save(root / "depth" / f"{path.stem}.npy", np.broadcast_to(plane, (125, 414)))
    settings = FromRealSettings(images=str(frames_dir), intrinsics=(fx, fy, cx, cy), baseline=0.54, pairs=2, seed=3,
                                size_wh=(414, 125), source_wh=(414, 125), depth=str(root / "depth"))
    write_from_real_tree(root / "tree", settings, list_frames(frames_dir))
    return root / "tree"


def test_a_from_real_tree_trains_unchanged_and_its_holes_have_no_depth_target(from_real_tree):
    data = KittiRawDataset(from_real_tree, None, AugmentConfig(train=False, resize_wh=(414, 125), crop_wh=(408, 120)),
                           exact=True)
    assert len(data) == 2
    sample = data[0]
    assert bool(sample["has_gt"]) and bool(sample["has_stereo"])
    arrays = read_exact(from_real_tree / "2001_01_01" / "2001_01_01_drive_0000_sync" / "emr_exact" / "0000000000.npz")
    targets = read_targets(from_real_tree / "2001_01_01" / "2001_01_01_drive_0000_sync" / "emr_exact" /
                           "0000000000.npz", (125, 414))
    holes = ~arrays["depth2_valid"]
    assert holes.any() and (targets["depth2"][holes] == -1.0).all()
    np.testing.assert_array_equal(targets["depth2"][~holes], arrays["depth2"][~holes])
    assert _reprojection_error(targets, Intrinsics(*arrays["intrinsics"])) < 1e-3


@pytest.mark.parametrize("source, supervised", [("model", False), ("stereo", True), ("file", True)])
def test_a_depth_a_model_predicted_supervises_the_motion_but_not_the_depth(from_real_tree, tmp_path, source,
                                                                           supervised):
    path = from_real_tree / "2001_01_01" / "2001_01_01_drive_0001_sync" / "emr_exact" / "0000000000.npz"
    arrays = read_exact(path)
    arrays["depth_source"] = np.array([source])
    write_npz(tmp_path / "pair.npz", arrays)
    targets = read_targets(tmp_path / "pair.npz", (125, 414))
    assert (targets["depth1"] > 0).all() == supervised and ((targets["depth1"] == -1).all() != supervised)
    np.testing.assert_array_equal(targets["flow"], arrays["flow"])
    assert targets["flow_valid"].any() and np.isfinite(targets["twist"]).all()
