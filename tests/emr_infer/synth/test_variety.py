"""The varied look: drawn cameras within their profiles and plumbed into rendering, calibration
and exact GT; the look changes images only; every draw recorded; the kitti look untouched."""

import dataclasses
import hashlib
import json

import cv2
import numpy as np
import pytest

from emr_infer.errors import EmrError
from emr_infer.geometry.se3 import relative_motions, so3_exp
from emr_infer.kitti.datasets import KittiOdometry, KittiRaw, SceneFlow2015, read_split_list
from emr_infer.kitti.poses import read_poses
from emr_infer.synth.exact import exact_arrays, read_exact
from emr_infer.synth.generate import CLEARANCE, MOVER_CLEARANCE, clearance, drive_world, scene_flow_world, world_variety
from emr_infer.synth.layouts import METADATA, write_odometry_tree, write_raw_tree, write_scene_flow_tree
from emr_infer.synth.render import CameraScene
from emr_infer.synth.sample import render_pair
from emr_infer.synth.textures import PHOTO_TEXTURES, PROCEDURAL_TEXTURES, texture_index
from emr_infer.synth.traffic import body_trajectory
from emr_infer.synth.trajectory import CAMERA_HEIGHT
from emr_infer.synth.variety import (PROFILES, VARIED_TEXTURES, Mount, check_look, develop_sample, draw_responses,
                                     draw_variety, sun_glare)
from emr_infer.synth.vehicles import pedestrian
from emr_infer.synth.world import Body, Lens, World, rig_intrinsics

SIZE = (200, 64)
SEED = 4
_PROFILE = {p.name: p for p in PROFILES}


def test_lens_intrinsics_golden():
    K = Lens(focal=0.5, aspect=1.0, centre_u=0.5, centre_v=0.5).intrinsics((400, 120))
    assert (K.fx, K.fy, K.cx, K.cy) == (200.0, 200.0, 199.5, 59.5)
    K = Lens(focal=0.75, aspect=1.01, centre_u=0.25, centre_v=0.75).intrinsics((200, 64))
    assert K.fx == pytest.approx(150.0) and K.fy == pytest.approx(151.5)
    assert K.cx == pytest.approx(49.5) and K.cy == pytest.approx(47.5)


def test_kitti_worlds_keep_the_kitti_rig():
    world = scene_flow_world(0, 0)
    assert world.lens is None and world.intrinsics(SIZE) == rig_intrinsics(SIZE)
    assert world_variety(0, "scene-flow", 0) is None


@pytest.mark.parametrize("index", range(8))
def test_drawn_camera_lies_in_its_profile(index):
    v = draw_variety(SEED, 0, index)
    p = _PROFILE[v.profile]
    for value, (low, high) in ((v.lens.focal, p.focal), (v.lens.centre_u, p.centre_u), (v.lens.centre_v, p.centre_v),
                               (v.mount.height, p.height), (np.degrees(v.mount.pitch), p.pitch),
                               (np.degrees(v.mount.roll), p.roll), (v.lens.aspect, (0.995, 1.005))):
        assert low <= value <= high


def test_every_profile_is_drawn():
    assert {draw_variety(SEED, 1, i).profile for i in range(40)} == set(_PROFILE)


def test_mount_height_pitch_and_roll():
    pitch, roll = np.radians(2.0), np.radians(1.0)
    pose = Mount(height=1.3, pitch=pitch, roll=0.0).apply(np.eye(4)[None])[0]
    assert pose[1, 3] == pytest.approx(CAMERA_HEIGHT - 1.3)  # 0.35 m higher than KITTI's 1.65 m
    np.testing.assert_allclose(pose[:3, 2], [0, np.sin(pitch), np.cos(pitch)], atol=1e-15)  # looks down (+y)
    rolled = Mount(height=CAMERA_HEIGHT, pitch=0.0, roll=roll).apply(np.eye(4)[None])[0]
    np.testing.assert_allclose(rolled[:3, :3], so3_exp(np.array([0.0, 0.0, roll])), atol=1e-15)
    assert rolled[1, 3] == 0.0


def test_varied_world_rides_the_drawn_camera():
    v = world_variety(SEED, "raw", 0, "varied")
    world = drive_world(SEED, 0, 4, "raw", "varied")
    assert world.lens == v.lens and world.intrinsics(SIZE) == v.lens.intrinsics(SIZE)
    assert CAMERA_HEIGHT - world.camera_poses[0, 1, 3] == pytest.approx(v.mount.height, abs=1e-12)
    np.testing.assert_allclose(world.light, v.light)
    scene = CameraScene.at(world, 0, "left", SIZE)
    assert scene.K == v.lens.intrinsics(SIZE)


@pytest.mark.parametrize("index", [0, 1, 2])
def test_nothing_comes_too_close_to_the_varied_cameras(index):
    w = drive_world(SEED, index, 30, "raw", "varied")
    left = w.camera_poses[:, :3, 3]
    centres = np.concatenate([left, left + w.baseline * w.camera_poses[:, :3, 0]])
    assert clearance(w.bodies[0].primitives, np.eye(4)[None], centres[None])[1:].min() >= CLEARANCE
    per_frame = centres.reshape(2, 30, 3).transpose(1, 0, 2)
    for body in w.bodies[1:]:
        assert clearance(body.primitives, body_trajectory(body, 30), per_frame).min() >= MOVER_CLEARANCE


def test_varied_streets_have_pedestrians_and_new_textures_kitti_streets_neither():
    kitti_bank = len(PHOTO_TEXTURES) + len(PROCEDURAL_TEXTURES)
    varied = [scene_flow_world(SEED, i, "varied") for i in range(4)]
    kitti = [scene_flow_world(SEED, i) for i in range(4)]
    # pedestrians are the only movers of three primitives with a sphere on top
    assert sum(len(b.primitives) == 3 for w in varied for b in w.bodies[1:]) > 0
    assert all(len(b.primitives) != 3 for w in kitti for b in w.bodies[1:])
    assert max(int(w.table.texture.max()) for w in varied) >= kitti_bank
    assert all(int(w.table.texture.max()) < kitti_bank for w in kitti)


@pytest.mark.parametrize("seed", range(3))
def test_pedestrians_are_thin_upright_bodies_standing_on_the_ground(seed):
    prims = pedestrian(np.random.default_rng(seed))
    tops = [p.pose[1, 3] - p.size[1] for p in prims]
    bottoms = [p.pose[1, 3] + p.size[1] for p in prims]
    assert 1.5 <= -min(tops) <= 1.95 and max(bottoms) == pytest.approx(0.0, abs=1e-12)
    assert all(p.size[0] <= 0.23 and p.size[2] <= 0.13 for p in prims)


def test_varied_textures_are_in_the_bank():
    for names in VARIED_TEXTURES.values():
        assert all(texture_index(n) >= 0 for n in names)


def test_responses_left_and_right_differ_slightly():
    for seed in range(6):
        left, right = draw_responses(np.random.default_rng(seed))
        assert left != right
        assert 0.96 / 1.04 <= left.exposure / right.exposure <= 1.04 / 0.96
        assert abs(left.gamma - right.gamma) <= 0.06 and left.jpeg_quality == right.jpeg_quality
        assert 0.8 - 0.03 <= left.gamma <= 1.25 + 0.03 and 0 <= left.vignetting <= 0.49


def test_exposure_drift_is_small_deterministic_and_per_camera():
    v = draw_variety(SEED, 1, 0)
    e = np.array([[v.exposure(k, c) for c in ("left", "right")] for k in range(50)])
    assert np.all(np.abs(np.log(e)) <= 0.08 + 0.03 + 5 * 0.015)
    assert e[:, 0].std() > 0 and not np.array_equal(e[:, 0], e[:, 1])
    assert v.exposure(7, "right") == draw_variety(SEED, 1, 0).exposure(7, "right")


def _glare_world(lens):
    return World(bodies=(Body(0, ()),), camera_poses=np.eye(4)[None], lens=lens)


@pytest.mark.parametrize("azimuth_deg, factor", [(0.0, 1.0), (22.5, 0.25), (45.0, 0.0), (180.0, 0.0)])
def test_sun_glare_position_and_strength(azimuth_deg, factor):
    """Sun on the horizon: straight ahead it sits at the principal point with the full strength;
    22.5 degrees right it sits at u = cx + fx tan(22.5) with (1 - 22.5 / 45)^2 = 1/4 of it."""
    lens = Lens(0.5, 1.0, 0.5, 0.5)
    v = dataclasses.replace(draw_variety(SEED, 0, 0), sun=(0.0, np.radians(azimuth_deg)), glare=(0.6, 0.2))
    uv, strength = sun_glare(v, _glare_world(lens), 0, "left", (400, 120))
    assert strength == pytest.approx(0.6 * factor, abs=1e-12)
    if factor > 0:
        K = lens.intrinsics((400, 120))
        assert uv == pytest.approx((K.cx + K.fx * np.tan(np.radians(azimuth_deg)), K.cy))


def test_check_look():
    assert check_look("varied") == "varied"
    with pytest.raises(EmrError, match="kitti, varied"):
        check_look("vivid")


def _hashes(root):
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def varied_scene_flow(tmp_path_factory):
    root = tmp_path_factory.mktemp("varied_sf")
    write_scene_flow_tree(root, 2, SEED, SIZE, look="varied")
    worlds = [scene_flow_world(SEED, i, "varied") for i in range(2)]
    return root, worlds, [render_pair(w, 0, SIZE) for w in worlds]


@pytest.mark.parametrize("index", [0, 1])
def test_varied_calibration_and_exact_gt_hold_the_drawn_intrinsics(varied_scene_flow, index):
    root, worlds, samples = varied_scene_flow
    K = worlds[index].intrinsics(SIZE)
    assert K != rig_intrinsics(SIZE) and samples[index].K == K
    np.testing.assert_allclose(SceneFlow2015(root).intrinsics(index).as_array(), K.as_array(), rtol=1e-11)
    exact = read_exact(root / "training" / "emr_exact" / f"{index:06d}.npz")
    np.testing.assert_array_equal(exact["intrinsics"], K.as_array())
    record = json.loads((root / METADATA).read_text())["items"][f"{index:06d}"]
    assert record["intrinsics"] == {"fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy}


@pytest.mark.parametrize("index", [0, 1])
def test_the_look_changes_the_images_only(varied_scene_flow, index):
    """The exact GT on disk is, array for array, that of the clean render; the images are the
    developed ones, close to the render on average but not equal."""
    root, worlds, samples = varied_scene_flow
    exact = read_exact(root / "training" / "emr_exact" / f"{index:06d}.npz")
    for key, value in exact_arrays(samples[index]).items():
        np.testing.assert_array_equal(exact[key], value)
    developed = develop_sample(world_variety(SEED, "scene-flow", index, "varied"), worlds[index], samples[index])
    data = SceneFlow2015(root)
    for name, frame, camera in (("left1", 10, 2), ("right2", 11, 3)):
        on_disk = cv2.imread(str(data.image_path(index, frame, camera)))[..., ::-1]
        np.testing.assert_array_equal(on_disk, getattr(developed, name))
        render = getattr(samples[index], name).astype(float)
        assert not np.array_equal(on_disk, render) and np.abs(on_disk - render).mean() < 60


def test_varied_metadata_records_every_draw(varied_scene_flow):
    root, worlds, _ = varied_scene_flow
    meta = json.loads((root / METADATA).read_text())
    assert (meta["look"], meta["layout"], meta["seed"], meta["size_wh"]) == ("varied", "scene-flow", SEED, list(SIZE))
    record = meta["items"]["000001"]
    v = world_variety(SEED, "scene-flow", 1, "varied")
    assert record["profile"] == v.profile and record["mount"]["height_m"] == v.mount.height
    for camera in ("left", "right"):
        assert record[camera] == json.loads(json.dumps(dataclasses.asdict(getattr(v, camera))))
    assert record["street"]["pedestrians"] == v.street.pedestrians
    assert [f["frame"] for f in record["frames"]] == [0, 1]
    assert record["frames"][1]["right"]["exposure_drift"] == v.exposure(1, "right")
    assert meta["street_textures"]["facades"][-1] == VARIED_TEXTURES["facades"][-1]


def test_varied_trees_are_deterministic_and_kitti_trees_carry_no_metadata(tmp_path):
    for name, look in (("a", "varied"), ("b", "varied"), ("k", "kitti")):
        write_scene_flow_tree(tmp_path / name, 1, SEED, (96, 32), look=look)
    assert _hashes(tmp_path / "a") == _hashes(tmp_path / "b")
    assert not (tmp_path / "k" / METADATA).exists()
    assert _hashes(tmp_path / "k") != {k: v for k, v in _hashes(tmp_path / "a").items() if k != METADATA}


def test_varied_raw_tree_gives_each_drive_its_date_and_calibration(tmp_path):
    write_raw_tree(tmp_path, 2, 2, SEED, SIZE, exact=True, look="varied")
    names = [f.drive for f in read_split_list(tmp_path / "kitti_full.txt")]
    assert names == ["2000_01_01_drive_0001_sync", "2000_01_02_drive_0002_sync"]
    raw = KittiRaw(tmp_path)
    pairs = raw.stereo_pairs(read_split_list(tmp_path / "kitti_full.txt"))
    assert all(p.exists() for pair in pairs for p in (pair.left_t, pair.left_t1, pair.right_t, pair.right_t1))
    for d, name in enumerate(names):
        world = drive_world(SEED, d, 2, "raw", "varied")
        K = world.intrinsics(SIZE)
        np.testing.assert_allclose(raw.calib(name[:10]).intrinsics(2).as_array(), K.as_array(), rtol=1e-11)
        exact = read_exact(tmp_path / name[:10] / name / "emr_exact" / "0000000000.npz")
        np.testing.assert_array_equal(exact["intrinsics"], K.as_array())
        np.testing.assert_allclose(exact["T_ego"], world.ego_motion(0), atol=0)
        stamps = (tmp_path / name[:10] / name / "image_02" / "timestamps.txt").read_text()
        assert stamps.startswith(name[:10].replace("_", "-") + " 00:00:00")
    assert set(json.loads((tmp_path / METADATA).read_text())["items"]) == set(names)


def test_varied_odometry_tree_holds_the_drawn_intrinsics(tmp_path):
    write_odometry_tree(tmp_path, 1, 3, SEED, SIZE, look="varied")
    world = drive_world(SEED, 0, 3, "odometry", "varied")
    odo = KittiOdometry(tmp_path)
    np.testing.assert_allclose(odo.calib("00").intrinsics(2).as_array(), world.intrinsics(SIZE).as_array(), rtol=1e-11)
    poses = read_poses(tmp_path / "poses" / "00.txt")
    np.testing.assert_allclose(relative_motions(poses), [world.ego_motion(k) for k in (0, 1)], atol=1e-9)
    assert len(json.loads((tmp_path / METADATA).read_text())["items"]["00"]["frames"]) == 3
