"""The checks that prove the synthetic ground truth is right (issue 3).

Photometric: warping frame 2 (or the right image) with the GT reproduces frame 1 where the GT
says the point is visible. Geometric: flow, depth and scene flow agree with the core geometry
functions and with the bodies' motions. Visibility: the culled re-cast equals a brute-force cast.
The pairs include two of the varied look (drawn lens, camera height, pitch and roll; pedestrians):
the checks run on the renders, before the camera look, which never touches the ground truth.
"""

import cv2
import numpy as np
import pytest

from emr_infer.geometry.camera import backproject, project
from emr_infer.geometry.motion import motion_from_se3_field
from emr_infer.geometry.se3 import relative_motions, se3_act, se3_inverse
from emr_infer.synth.raycast import intersect
from emr_infer.synth.render import CameraScene
from tests.emr_infer.synth.conftest import PAIRS, SIZE


def _warp(image, du, dv):
    """Sample ``image`` at (u + du, v + dv), bilinear (cv2.remap)."""
    H, W = du.shape
    gx, gy = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    return cv2.remap(image, gx + du.astype(np.float32), gy + dv.astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))


def _mae(a, b, mask):
    return np.abs(a.astype(np.float64) - b.astype(np.float64)).mean(-1)[mask].mean()


@pytest.mark.parametrize("pair", PAIRS)
@pytest.mark.parametrize("region", ["static", "moving"])
def test_flow_warp_reproduces_frame1_on_noc(samples, pair, region):
    _, s = samples[pair]
    mask = s.noc_flow & ((s.obj_map == 0) if region == "static" else (s.obj_map > 0))
    assert mask.sum() > 200, "the pair must show this region"
    warped = _warp(s.left2, s.flow[..., 0], s.flow[..., 1])
    err, zero = _mae(warped, s.left1, mask), _mae(s.left2, s.left1, mask)
    assert err < 6.0
    assert err < 0.4 * zero


@pytest.mark.parametrize("pair", PAIRS)
def test_occluded_pixels_do_not_match(samples, pair):
    """Pixels the GT calls occluded in frame 2 (but inside it) really are: the warp fails there."""
    _, s = samples[pair]
    H, W = s.depth1.shape
    u2, v2 = np.meshgrid(np.arange(W), np.arange(H))
    u2, v2 = u2 + s.flow[..., 0], v2 + s.flow[..., 1]
    inside = (u2 >= 0) & (u2 <= W - 1) & (v2 >= 0) & (v2 <= H - 1)
    occluded = s.valid & inside & ~s.noc_flow
    assert occluded.sum() > 50
    warped = _warp(s.left2, s.flow[..., 0], s.flow[..., 1])
    assert _mae(warped, s.left1, occluded) > 3 * _mae(warped, s.left1, s.noc_flow)


@pytest.mark.parametrize("pair", PAIRS)
@pytest.mark.parametrize("frame", [1, 2])
def test_stereo_warp_reproduces_left(samples, pair, frame):
    """Right image sampled at u - d reproduces the left image (frame 1: disp0; frame 2: its own
    depth map)."""
    _, s = samples[pair]
    if frame == 1:
        left, right, disp, mask = s.left1, s.right1, s.disp0, s.noc_disp0
    else:
        disp = np.where(s.depth2 > 0, s.K.fx * s.baseline / np.where(s.depth2 > 0, s.depth2, 1), 0)
        left, right, mask = s.left2, s.right2, (s.depth2 > 0)
        mask &= (np.arange(disp.shape[1])[None] - disp) >= 0
    warped = _warp(right, -disp, np.zeros_like(disp))
    err, zero = _mae(warped, left, mask), _mae(right, left, mask)
    assert err < 0.2 * zero


@pytest.mark.parametrize("pair", PAIRS)
def test_flow_equals_core_geometry_of_per_pixel_motion(samples, pair):
    """motion_from_se3_field(depth1, SE3 of each pixel's object) gives the stored flow, D2, SF."""
    _, s = samples[pair]
    field = np.broadcast_to(s.T_ego, s.depth1.shape + (4, 4)).copy()
    for k, T in zip(s.object_ids, s.object_motions):
        field[s.obj_map == k] = T
    m = motion_from_se3_field(s.depth1, field, s.K, s.baseline)
    v = s.valid
    np.testing.assert_array_equal(m.valid, s.depth1 > 0)
    np.testing.assert_allclose(m.flow[v], s.flow[v], atol=1e-9)
    np.testing.assert_allclose(m.depth2[v], s.depth2_registered[v], rtol=1e-12)
    np.testing.assert_allclose(m.disparity2[v], s.disp1[v], rtol=1e-9)
    np.testing.assert_allclose(m.scene_flow[v], s.scene_flow[v], atol=1e-9)
    np.testing.assert_allclose(m.disparity1, s.disp0, rtol=1e-12)


@pytest.mark.parametrize("pair", PAIRS)
def test_background_moves_with_ego_motion(samples, pair):
    world, s = samples[pair]
    poses = np.stack([world.camera_pose(0), world.camera_pose(1)])
    np.testing.assert_allclose(s.T_ego, relative_motions(poses)[0], atol=1e-12)
    X = backproject(s.depth1, s.K)
    bg = s.valid & (s.obj_map == 0)
    np.testing.assert_allclose(X[bg] + s.scene_flow[bg], se3_act(s.T_ego, X[bg]), atol=1e-9)


@pytest.mark.parametrize("pair", PAIRS)
def test_objects_move_with_their_world_motion(samples, pair):
    """Object k's pixels follow its body pose: camera 1 -> world -> body -> world' -> camera 2."""
    world, s = samples[pair]
    X = backproject(s.depth1, s.K)
    C1, C2 = world.camera_pose(0), world.camera_pose(1)
    moved = 0
    for body in world.bodies[1:]:
        mask = s.valid & (s.obj_map == body.body_id)
        in_body = se3_act(se3_inverse(body.pose(0)) @ C1, X[mask])
        expected = se3_act(se3_inverse(C2) @ body.pose(1), in_body)
        np.testing.assert_allclose(X[mask] + s.scene_flow[mask], expected, atol=1e-9)
        moved += mask.sum()
    assert moved > 200


@pytest.mark.parametrize("pair", PAIRS)
def test_frame2_depth_map_agrees_with_registered_depth(samples, pair):
    """The t+1 left depth map (its own cast) read at the flow target equals Z(T X) on noc pixels
    (inverse depth is bilinear on planes; edges between surfaces make the tail)."""
    _, s = samples[pair]
    inv = np.where(s.depth2 > 0, 1 / np.where(s.depth2 > 0, s.depth2, 1), 0).astype(np.float32)
    sampled = _warp(inv, s.flow[..., 0], s.flow[..., 1])
    noc = s.noc_flow
    rel = np.abs(sampled[noc] * s.depth2_registered[noc] - 1)
    assert np.median(rel) < 1e-4
    assert np.mean(rel < 0.01) > 0.9


def _brute_force_visible(scene: CameraScene, points: np.ndarray) -> np.ndarray:
    """Visibility by casting every ray against every primitive, no culling."""
    z = points[:, 2]
    dirs = points / z[:, None]
    best = np.full(len(points), np.inf)
    table = scene.world.table
    for m in range(len(table.kind)):
        R = scene.local_from_cam[m, :3, :3]
        d = [R[i, 0] * dirs[:, 0] + R[i, 1] * dirs[:, 1] + R[i, 2] * dirs[:, 2] for i in range(3)]
        best = np.fmin(best, intersect(int(table.kind[m]), table.size[m], scene.local_from_cam[m, :3, 3], *d))
    return best >= z * (1 - 1e-6)


@pytest.mark.parametrize("camera", ["left", "right"])
def test_visibility_recast_equals_brute_force(samples, camera):
    world, s = samples[PAIRS[0]]
    X2 = (backproject(s.depth1, s.K) + s.scene_flow)[s.valid]
    if camera == "right":
        X2 = X2 - np.array([s.baseline, 0.0, 0.0])
    scene = CameraScene.at(world, 1, camera, SIZE)
    inside, visible = scene.visible(X2)
    np.testing.assert_array_equal(visible, inside & _brute_force_visible(scene, X2))
    assert 0.3 < visible.mean() < 0.99


@pytest.mark.parametrize("pair", PAIRS)
def test_sky_has_no_ground_truth(samples, pair):
    _, s = samples[pair]
    sky = s.depth1 == 0
    assert sky.any()
    for mask in (s.valid, s.noc_flow, s.noc_disp0, s.noc_disp1):
        assert not mask[sky].any()
    assert (s.disp0[sky] == 0).all() and (s.obj_map[sky] == 0).all() and (s.flow[sky] == 0).all()


@pytest.mark.parametrize("pair", PAIRS)
def test_noc_masks_are_subsets(samples, pair):
    _, s = samples[pair]
    assert not (s.noc_flow & ~s.valid).any()
    assert not (s.noc_disp1 & ~s.noc_flow).any()
    assert not (s.noc_disp0 & ~(s.depth1 > 0)).any()
    uv, _ = project(backproject(s.depth1, s.K) + s.scene_flow, s.K)
    H, W = s.depth1.shape
    assert (uv[s.noc_flow] >= 0).all() and (uv[s.noc_flow][:, 0] <= W - 1).all()
    assert (uv[s.noc_flow][:, 1] <= H - 1).all()
