import cv2
import numpy as np
import pytest
import torch
from torch.utils.data import ConcatDataset, DataLoader

from emr_infer.errors import EmrError
from emr_infer.geometry.camera import Intrinsics
from emr_infer.kitti.calib import write_calib_cam_to_cam
from emr_infer.kitti.splits import RawFrame
from models_src.data.augment import AugmentConfig
from models_src.data.raw import KittiRawDataset, MonocularFolderDataset

DATE, DRIVE = "2011_09_26", "2011_09_26_drive_0001_sync"
SRC_W, SRC_H = 50, 20
FX, CX, CY, BASELINE = 40.0, 24.3, 9.7, 0.5
CFG = AugmentConfig(resize_wh=(40, 16), crop_wh=(32, 12))
RGB = {2: (200, 30, 60), 3: (20, 180, 90)}  # a colour per camera, to check the channel order


def _write_frame(folder, index, rgb, brightness):
    folder.mkdir(parents=True, exist_ok=True)
    image = np.empty((SRC_H, SRC_W, 3), np.uint8)
    image[:] = np.array(rgb, np.float64) * brightness
    cv2.imwrite(str(folder / f"{index:010d}.png"), image[..., ::-1])  # OpenCV writes BGR


@pytest.fixture
def raw_root(tmp_path):
    """A KITTI raw tree: one date, one drive, frames 0-2 of cameras 2 and 3, a calibration."""
    root = tmp_path / "raw"
    for camera in (2, 3):
        for index in range(3):
            _write_frame(root / DATE / DRIVE / f"image_0{camera}" / "data", index, RGB[camera], 1.0 - 0.2 * index)
    p2 = np.array([[FX, 0, CX, 0.0], [0, FX, CY, 0], [0, 0, 1, 0]])
    p3 = p2.copy()
    p3[0, 3] = -FX * BASELINE
    write_calib_cam_to_cam(root / DATE / "calib_cam_to_cam.txt", p2, p3, (SRC_W, SRC_H))
    (tmp_path / "split.txt").write_text(f"{DRIVE} 0000000000\n{DRIVE} 0000000001\n")
    return root


def test_sample_layout_and_calibration(raw_root):
    data = KittiRawDataset(raw_root, raw_root.parent / "split.txt", CFG, seed=1)
    assert len(data) == 2
    sample = data[0]
    for name in ("left1", "left2", "right1", "right2"):
        assert sample[name].shape == (3, 12, 32) and sample[name].dtype == torch.float32
        assert sample[f"full_{name}"].shape == (3, 16, 40)
    assert sample["baseline"].item() == pytest.approx(BASELINE)
    assert bool(sample["has_stereo"]) and sample["key"] == f"{DRIVE} 0000000000"
    x0, y0 = sample["offset"].tolist()
    full = Intrinsics(*sample["full_intrinsics"].tolist())
    assert sample["intrinsics"].tolist() == pytest.approx(full.crop(x0, y0).as_array().tolist())
    expected = Intrinsics(FX, FX, CX, CY).resize((SRC_W, SRC_H), (40, 16))
    if bool(sample["flipped"]):
        expected = Intrinsics(expected.fx, expected.fy, 40 - 1 - expected.cx, expected.cy)
    assert full.as_array() == pytest.approx(expected.as_array(), abs=1e-5)


def test_crop_is_the_full_image_at_the_offset(raw_root):
    sample = KittiRawDataset(raw_root, [RawFrame(DRIVE, 0)], CFG, seed=3)[0]
    x0, y0 = (int(v) for v in sample["offset"].tolist())
    assert torch.equal(sample["left1"], sample["full_left1"][:, y0 : y0 + 12, x0 : x0 + 32])


def test_images_are_rgb_in_unit_range(raw_root):
    data = KittiRawDataset(raw_root, [RawFrame(DRIVE, 0)], AugmentConfig(resize_wh=(40, 16), crop_wh=(32, 12), train=False))
    sample = data[0]
    assert sample["left1"][:, 5, 5].tolist() == pytest.approx([c / 255 for c in RGB[2]], abs=1e-6)
    assert sample["right1"][:, 5, 5].tolist() == pytest.approx([c / 255 for c in RGB[3]], abs=1e-6)
    assert sample["left2"][0, 5, 5].item() == pytest.approx(round(200 * 0.8) / 255, abs=1e-6)


def test_draws_repeat_per_epoch_and_change_between_epochs(raw_root):
    data = KittiRawDataset(raw_root, [RawFrame(DRIVE, 0)] * 8, CFG, seed=5)
    first = [data[i]["offset"].tolist() + [bool(data[i]["flipped"])] for i in range(8)]
    assert first == [data[i]["offset"].tolist() + [bool(data[i]["flipped"])] for i in range(8)]
    data.set_epoch(1)
    assert first != [data[i]["offset"].tolist() + [bool(data[i]["flipped"])] for i in range(8)]


def test_missing_frames_fail_or_are_skipped(raw_root):
    frames = [RawFrame(DRIVE, 0), RawFrame(DRIVE, 2)]  # frame 3 (t+1 of 2) does not exist
    with pytest.raises(EmrError):
        KittiRawDataset(raw_root, frames, CFG)
    data = KittiRawDataset(raw_root, frames, CFG, skip_missing=True)
    assert len(data) == 1 and data.skipped == 1


def test_without_a_split_every_frame_with_a_successor_is_used(raw_root):
    data = KittiRawDataset(raw_root, None, CFG)
    assert [pair.key for pair in data.pairs] == [f"{DRIVE} 0000000000", f"{DRIVE} 0000000001"]


def test_missing_calibration_raises(raw_root):
    (raw_root / DATE / "calib_cam_to_cam.txt").unlink()
    with pytest.raises(EmrError):
        KittiRawDataset(raw_root, [RawFrame(DRIVE, 0)], CFG)


@pytest.fixture
def mono_folder(tmp_path):
    folder = tmp_path / "frames"
    for index in range(3):
        _write_frame(folder, index, (100, 100, 100), 1.0)
    return folder


def test_monocular_folder_has_no_stereo(mono_folder):
    data = MonocularFolderDataset(mono_folder, Intrinsics(FX, FX, CX, CY), CFG)
    assert len(data) == 2
    sample = data[1]
    assert not bool(sample["has_stereo"]) and sample["right1"].abs().max() == 0
    assert sample["left1"].abs().max() > 0 and sample["key"] == "0000000001"


def test_stereo_and_monocular_samples_collate_in_one_batch(raw_root, mono_folder):
    mixed = ConcatDataset([
        KittiRawDataset(raw_root, [RawFrame(DRIVE, 0)], CFG),
        MonocularFolderDataset(mono_folder, Intrinsics(FX, FX, CX, CY), CFG),
    ])
    batch = next(iter(DataLoader(mixed, batch_size=3)))
    assert batch["left1"].shape == (3, 3, 12, 32) and batch["intrinsics"].shape == (3, 4)
    assert batch["has_stereo"].tolist() == [True, False, False]


def test_missing_folder_raises(tmp_path):
    with pytest.raises(EmrError):
        MonocularFolderDataset(tmp_path / "nothing", Intrinsics(FX, FX, CX, CY), CFG)


def test_a_folder_s_camera_height_rides_with_every_sample(raw_root, mono_folder):
    mono = MonocularFolderDataset(mono_folder, Intrinsics(FX, FX, CX, CY), CFG, camera_height=1.65)
    mixed = ConcatDataset([KittiRawDataset(raw_root, [RawFrame(DRIVE, 0)], CFG), mono])
    batch = next(iter(DataLoader(mixed, batch_size=3)))
    assert batch["camera_height"].tolist() == pytest.approx([0.0, 1.65, 1.65])


@pytest.fixture
def long_folder(tmp_path):
    """Six frames, each of its own brightness, so that a pair's second frame tells its gap."""
    folder = tmp_path / "long"
    for index in range(6):
        _write_frame(folder, index, (200, 200, 200), 1.0 - 0.1 * index)
    return folder


def test_frame_gaps_are_drawn_from_one_to_max_gap_and_cut_to_the_last_frame(long_folder):
    plain = AugmentConfig(resize_wh=(40, 16), crop_wh=(32, 12), train=False)
    consecutive = MonocularFolderDataset(long_folder, Intrinsics(FX, FX, CX, CY), plain)
    gapped = MonocularFolderDataset(long_folder, Intrinsics(FX, FX, CX, CY), plain, max_gap=3)
    assert len(gapped) == len(consecutive) == 5
    seen = set()
    for epoch in range(12):
        gapped.set_epoch(epoch)
        for index in range(5):
            gap = gapped.gap(index)
            assert 1 <= gap <= min(3, 5 - index)  # frame index + gap exists (frames 0-5)
            seen.add(gap)
            sample = gapped[index]
            # the second frame is frame index + gap: consecutive's pair (index + gap - 1, index + gap)
            expected = consecutive[index + gap - 1]["left2"]
            torch.testing.assert_close(sample["left2"], expected)
            torch.testing.assert_close(sample["left1"], consecutive[index]["left1"])
            assert sample["key"] == consecutive[index]["key"] + ("" if gap == 1 else f"+{gap}")
    assert seen == {1, 2, 3}
    assert gapped.gap(4) == 1  # the last pair has no frame beyond it


def test_a_gap_draw_leaves_the_augmentation_draws_alone(long_folder):
    consecutive = MonocularFolderDataset(long_folder, Intrinsics(FX, FX, CX, CY), CFG, seed=3)
    gapped = MonocularFolderDataset(long_folder, Intrinsics(FX, FX, CX, CY), CFG, seed=3, max_gap=4)
    for epoch in range(4):
        consecutive.set_epoch(epoch)
        gapped.set_epoch(epoch)
        for index in range(5):
            a, b = consecutive[index], gapped[index]
            assert a["offset"].tolist() == b["offset"].tolist()
            assert bool(a["flipped"]) == bool(b["flipped"]) and bool(a["time_swapped"]) == bool(b["time_swapped"])


def test_a_max_gap_below_one_is_refused(long_folder):
    with pytest.raises(ValueError, match="max_gap"):
        MonocularFolderDataset(long_folder, Intrinsics(FX, FX, CX, CY), CFG, max_gap=0)
