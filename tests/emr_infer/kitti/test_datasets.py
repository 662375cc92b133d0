"""Dataset readers on fake trees built in tmp_path and on the shipped samples."""

import cv2
import numpy as np
import pytest

from emr_infer.errors import EmrError
from emr_infer.kitti import png
from emr_infer.kitti.calib import write_calib_cam_to_cam
from emr_infer.kitti.datasets import KittiOdometry, KittiRaw, RawFrame, SceneFlow2015
from tests.emr_infer.kitti.fake_kitti import (
    ODOMETRY_SAMPLES,
    RAW_DRIVE,
    SCENE_FLOW_SAMPLES,
    SHAPE,
    make_raw_tree,
    make_sceneflow_tree,
    write_image,
)


@pytest.fixture
def sceneflow(tmp_path):
    gts = make_sceneflow_tree(tmp_path, ids=(0, 3))
    return SceneFlow2015(tmp_path), gts


def test_sceneflow_ids(sceneflow):
    data, _ = sceneflow
    assert data.ids == [0, 3]
    assert data.gt_ids("occ") == data.gt_ids("noc") == [0, 3]


@pytest.mark.parametrize("kind", ["occ", "noc"])
def test_sceneflow_gt_round_trip(sceneflow, kind):
    data, gts = sceneflow
    gt, want = data.gt(3, kind), gts[3]
    valid = want.valid if kind == "occ" else want.noc_valid
    for value, mask, expected in ((gt.disp0, gt.disp0_valid, want.disp0), (gt.disp1, gt.disp1_valid, want.disp1),
                                  (gt.flow, gt.flow_valid, want.flow)):
        np.testing.assert_array_equal(mask, valid)
        np.testing.assert_array_equal(value[valid], expected[valid])
    np.testing.assert_array_equal(gt.obj_map, want.obj_map)


def test_absent_gt_map_is_none(tmp_path):
    make_sceneflow_tree(tmp_path, ids=(1,), obj_map=False)
    (tmp_path / "training" / "disp_occ_1" / "000001_10.png").unlink()
    gt = SceneFlow2015(tmp_path).gt(1)
    assert gt.disp1 is None and gt.disp1_valid is None and gt.obj_map is None
    assert gt.disp0.shape == SHAPE


def test_image_paths(sceneflow):
    data, _ = sceneflow
    assert data.image_path(3, 11, 3) == data.folder / "image_3" / "000003_11.png"
    with pytest.raises(EmrError, match="000004_10.png"):
        data.image_path(4)


def test_gt_of_an_image_without_gt(sceneflow):
    with pytest.raises(EmrError, match="no occ ground truth for image 000007"):
        sceneflow[0].gt(7)


def test_gt_maps_of_different_sizes(sceneflow):
    data, _ = sceneflow
    png.write_disp_png(data.folder / "disp_occ_1" / "000000_10.png", np.ones((3, 3)))
    with pytest.raises(EmrError, match="differ in size"):
        data.gt(0)


def test_intrinsics_by_width_and_per_frame(tmp_path):
    split = tmp_path / "training"
    write_image(split / "image_2" / "000000_10.png", (376, 1241))
    write_image(split / "image_2" / "000001_10.png", (375, 1242))
    p = np.array([[500.0, 0, 300, 0], [0, 500, 100, 0], [0, 0, 1, 0]])
    write_calib_cam_to_cam(split / "calib_cam_to_cam" / "000001.txt", p, p, (1242, 375))
    data = SceneFlow2015(tmp_path)
    assert data.intrinsics(0).fx == 718.856  # 1241 px wide -> 2011_10_03
    assert data.intrinsics(1).fx == 500.0  # the per-frame file wins


@pytest.mark.parametrize("make, message", [(False, "root folder not found"), (True, "testing folder not found")])
def test_missing_sceneflow_folders(tmp_path, make, message):
    root = tmp_path / "kitti"
    if make:
        (root / "training").mkdir(parents=True)
    with pytest.raises(EmrError, match=message):
        SceneFlow2015(root, "testing")


def test_obj_map_must_be_single_channel(sceneflow):
    data, _ = sceneflow
    cv2.imwrite(str(data.folder / "obj_map" / "000000_10.png"), np.zeros(SHAPE + (3,), np.uint8))
    with pytest.raises(EmrError, match="obj_map"):
        data.gt(0)


def test_real_sceneflow_samples():
    data = SceneFlow2015(SCENE_FLOW_SAMPLES)
    assert data.ids == [0, 46] and data.gt_ids("occ") == [46] and data.gt_ids("noc") == []
    gt = data.gt(46)
    assert int(gt.disp0_valid.sum()) == 55068 and gt.flow is None and gt.obj_map is None
    assert data.intrinsics(46).fx == 721.5377
    assert data.image_path(46, camera=3).is_file()


@pytest.fixture
def raw(tmp_path):
    return KittiRaw(make_raw_tree(tmp_path / "raw", frames=(0, 1, 2)))


def test_raw_stereo_pairs(raw):
    pair = raw.stereo_pairs([RawFrame(RAW_DRIVE, 1)])[0]
    data = raw.root / "2011_09_26" / RAW_DRIVE
    assert pair.left_t == data / "image_02" / "data" / "0000000001.png"
    assert pair.left_t1 == data / "image_02" / "data" / "0000000002.png"
    assert pair.right_t == data / "image_03" / "data" / "0000000001.png"
    assert pair.right_t1 == data / "image_03" / "data" / "0000000002.png"
    assert pair.key == f"{RAW_DRIVE} 0000000001"


def test_raw_pair_needs_frame_t_plus_1(raw):
    with pytest.raises(EmrError, match="0000000003.png"):
        raw.stereo_pairs([RawFrame(RAW_DRIVE, 2)])


def test_raw_jpg_images(raw):
    folder = raw.root / "2011_09_26" / RAW_DRIVE / "image_02" / "data"
    cv2.imwrite(str(folder / "0000000005.jpg"), np.zeros((4, 4, 3), np.uint8))
    assert raw.image_path(RawFrame(RAW_DRIVE, 5)).suffix == ".jpg"
    assert raw.frames(RAW_DRIVE) == [0, 1, 2, 5]


def test_raw_calib_per_date(raw):
    calib = raw.calib("2011_09_26")
    assert calib.intrinsics(2).fx == 10.0 and calib.baseline == pytest.approx(0.5)
    with pytest.raises(EmrError, match="2011_09_28"):
        raw.calib("2011_09_28")


def test_raw_missing_drive(raw):
    with pytest.raises(EmrError, match="drive_0002_sync"):
        raw.image_path(RawFrame("2011_09_26_drive_0002_sync", 0))


def test_real_odometry_samples():
    odo = KittiOdometry(ODOMETRY_SAMPLES)
    assert odo.sequences == ["00", "01"]
    assert odo.frames(0) == [0, 1, 2, 3]
    assert odo.frames(1, camera=0) == list(range(51))  # sequence 01: grey left camera only
    assert odo.poses(1).shape == (101, 4, 4)  # the first 101 rows are shipped
    assert odo.calib(1).baseline(camera=0) == pytest.approx(0.5372, abs=1e-4)
    pairs = odo.stereo_pairs("00")
    assert [p.key for p in pairs] == ["00 000000", "00 000001", "00 000002"]
    assert pairs[2].right_t1 == ODOMETRY_SAMPLES / "sequences" / "00" / "image_3" / "000003.png"
    assert png.png_size(pairs[0].left_t) == (1241, 376)
    assert odo.poses(0).shape == (101, 4, 4)
    with pytest.raises(EmrError, match="calib.txt"):
        odo.calib(0)  # the sample has no calib.txt


def test_odometry_missing_sequence():
    with pytest.raises(EmrError, match="sequences/05"):
        KittiOdometry(ODOMETRY_SAMPLES).frames(5)
