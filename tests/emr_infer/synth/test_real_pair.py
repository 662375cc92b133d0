"""Pairs made from a real frame (emr_infer.synth.real_pair, .splat, .real_draws): the labels
against hand-computed geometry, the z-buffer, and the rendered frame against its own flow."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from emr_infer.geometry.camera import Intrinsics, backproject, project
from emr_infer.geometry.se3 import se3_log
from emr_infer.synth.real_draws import EgoDraw, Mover, draw_ego, draw_movers, draw_response, road_mask
from emr_infer.synth.real_pair import make_pair
from emr_infer.synth.splat import smooth_neighbours, splat

FRAMES = Path(__file__).parents[3] / "samples" / "real_frames" / "kitti_raw_2011_09_26_unknown_drive"
K = Intrinsics(100.0, 100.0, 79.5, 47.5)
SIZE = (160, 96)


def texture(seed: int = 0, size=SIZE) -> np.ndarray:
    """(H, W, 3) uint8: smooth random colour texture (blurred noise), so bilinear sampling is exact
    to a level or two."""
    rng = np.random.default_rng(seed)
    noise = rng.uniform(0, 255, (size[1], size[0], 3)).astype(np.float32)
    return np.clip(cv2.GaussianBlur(noise, (0, 0), 2.0) * 3 - 255, 0, 255).astype(np.uint8)


def ego(forward=0.0, lateral=0.0, yaw=0.0) -> EgoDraw:
    return EgoDraw(forward=forward, lateral=lateral, vertical=0.0, yaw=yaw, pitch=0.0, roll=0.0)


def pair_of(depth, draw, movers=(), image=None, response=None):
    image = texture() if image is None else image
    return make_pair(image, depth, K, 0.5, draw, list(movers), response, np.random.default_rng(0))


def warped_back(sample) -> np.ndarray:
    """Frame t+1 sampled at p + flow(p) (bilinear), float."""
    H, W = sample.depth1.shape
    v, u = np.mgrid[0:H, 0:W].astype(np.float32)
    maps = np.stack([u, v], -1) + sample.flow.astype(np.float32)
    return cv2.remap(sample.left2, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR).astype(np.float64)


def test_plane_under_forward_translation_gives_the_analytic_flow():
    # A fronto-parallel plane at Z = 10 m, the camera 2 m forward: every point's depth becomes
    # 8 m, so a pixel (u, v) moves to c + (p - c) * 10 / 8, a flow of (p - c) / 4.
    depth = np.full((SIZE[1], SIZE[0]), 10.0)
    s = pair_of(depth, ego(forward=2.0)).sample
    assert s.flow[47, 119] == pytest.approx([(119 - 79.5) / 4, (47 - 47.5) / 4], abs=1e-9)  # (9.875, -0.125)
    assert s.flow[0, 0] == pytest.approx([-79.5 / 4, -47.5 / 4], abs=1e-9)
    v, u = np.mgrid[0:SIZE[1], 0:SIZE[0]]
    np.testing.assert_allclose(s.flow, np.stack([(u - 79.5) / 4, (v - 47.5) / 4], -1), atol=1e-9)
    np.testing.assert_allclose(s.depth2_registered, 8.0)
    np.testing.assert_allclose(s.scene_flow, np.broadcast_to([0.0, 0.0, -2.0], s.scene_flow.shape), atol=1e-12)
    assert s.valid.all()
    # What leaves the image is out of view: |p - c| * 1.25 beyond the border.
    assert not s.noc_flow[0, 0] and s.noc_flow[47, 80]


def test_near_square_wins_and_hides_the_far_plane_behind_it():
    # A far plane at 20 m and a 20x20 px square at 5 m; the camera 0.5 m to the right: the
    # far plane moves fx * 0.5 / 20 = 2.5 px left, the square 10 px left.
    depth = np.full((SIZE[1], SIZE[0]), 20.0)
    depth[40:60, 70:90] = 5.0
    image = np.full((SIZE[1], SIZE[0], 3), 40, np.uint8)
    image[40:60, 70:90] = 220
    made = pair_of(depth, ego(lateral=0.5), image=image)
    s = made.sample
    assert s.flow[50, 80] == pytest.approx([-10.0, 0.0])
    assert s.flow[10, 10] == pytest.approx([-2.5, 0.0])
    # At t+1 the square covers columns 60-79: drawn there, in front of the far plane.
    assert (s.left2[42:58, 61:79] == 220).all()
    np.testing.assert_allclose(made.sample.depth2[42:58, 61:79], 5.0)
    # Far pixels at columns 63-80 land at 60.5-77.5, behind the square: occluded, still valid.
    assert not s.noc_flow[45:55, 64:70].any()
    assert s.valid[45:55, 64:70].all()
    # The far pixels right of the square land in the square's old place: seen at t+1.
    assert s.noc_flow[45:55, 92:100].all()
    # The square itself is seen; the disoccluded strip (t+1 columns 80-86) had no source.
    assert s.noc_flow[45:55, 72:88].all()
    assert made.inpainted[45:55, 81:86].all() and not made.depth2_valid[45:55, 81:86].any()


@pytest.mark.parametrize("draw", [ego(forward=1.5), ego(forward=0.8, lateral=0.2, yaw=0.05), ego(yaw=-0.08)])
def test_rendered_frame_warped_back_reproduces_frame_t(draw):
    # A tilted plane (the road's geometry) under a mixed motion, photometric changes off.
    v = np.arange(SIZE[1], dtype=np.float64)[:, None]
    depth = np.broadcast_to(np.where(v > 52, 100.0 * 1.65 / np.maximum(v - 47.5, 1e-9), 30.0), (SIZE[1], SIZE[0]))
    image = texture(1)
    made = pair_of(depth, draw, image=image)
    s = made.sample
    seen = s.noc_flow.copy()
    seen[:2] = seen[-2:] = False
    error = np.abs(warped_back(s) - image)[seen].mean()
    still = np.abs(s.left2.astype(np.float64) - image)[seen].mean()
    assert seen.mean() > 0.4
    assert error < 2.0 and error < 0.1 * still


def test_se3_field_on_the_back_projected_depth_gives_the_stored_flow():
    depth = np.full((SIZE[1], SIZE[0]), 15.0)
    depth[:, :40] = 8.0
    mask = np.zeros(depth.shape, bool)
    mask[30:60, 90:130] = True
    mover = Mover(mask, "layer", "oncoming", 9.0, np.array([0.1, 0.0, -2.0]), 0.03, np.array([2.0, 0.5, 9.0]))
    draw = ego(forward=1.2, lateral=0.1, yaw=0.02)
    s = pair_of(depth, draw, movers=[mover]).sample
    assert (s.depth1[mask] == 9.0).all() and (s.obj_map[mask] == 1).all() and (s.obj_map[~mask] == 0).all()
    motions = {0: s.T_ego, 1: s.object_motions[0]}
    X1 = backproject(s.depth1, K)
    for label, T in motions.items():
        pixels = s.obj_map == label
        uv, _ = project(X1[pixels] @ T[:3, :3].T + T[:3, 3], K)
        np.testing.assert_allclose(uv - np.argwhere(pixels)[:, ::-1], s.flow[pixels], atol=1e-9)
    np.testing.assert_allclose(s.T_ego, draw.T_ego)
    np.testing.assert_allclose(s.object_motions[0], draw.T_ego @ mover.world_motion)


def test_static_pixels_carry_t_ego_and_rigidity_one():
    exact_gt = pytest.importorskip("models_src.data.exact_gt")
    from emr_infer.synth.exact import write_npz
    from emr_infer.synth.real_tree import pair_arrays
    import tempfile

    depth = np.full((SIZE[1], SIZE[0]), 12.0)
    mask = np.zeros(depth.shape, bool)
    mask[20:50, 20:60] = True
    mover = Mover(mask, "segment", "crossing", 0.0, np.array([1.0, 0.0, 0.0]), 0.0, np.array([-3.0, 0.0, 12.0]))
    made = pair_of(depth, ego(forward=1.0, yaw=0.01), movers=[mover])
    with tempfile.TemporaryDirectory() as folder:
        path = write_npz(Path(folder) / "pair.npz", pair_arrays(made))
        targets = exact_gt.read_targets(path, depth.shape)
    static = made.sample.obj_map == 0
    assert targets["static"][static].all() and not targets["static"][mask].any()
    np.testing.assert_allclose(targets["twist"][static], np.broadcast_to(se3_log(made.sample.T_ego), (static.sum(), 6)),
                               atol=1e-6)
    assert not targets["flow_valid"][~made.sample.valid].any()


def test_splat_keeps_the_nearest_of_two_points_on_one_pixel():
    # Two source pixels land on target pixel (3, 2): the 4 m one wins over the 9 m one.
    uv = np.full((1, 2, 2), np.nan)
    uv[0, 0], uv[0, 1] = (3.0, 2.0), (3.0, 2.0)
    z = np.array([[9.0, 4.0]])
    view = splat(uv, z, np.ones((1, 2), bool), smooth_neighbours(z, np.array([[0, 1]])), size_wh=(6, 4))
    assert view.depth[2, 3] == 4.0
    assert view.visible.tolist() == [[False, True]]
    np.testing.assert_allclose(view.source_uv[2, 3], [1.0, 0.0])


def test_movers_are_disjoint_regions_off_the_road():
    frame = cv2.imread(str(FRAMES / "0000000040.jpg"))[..., ::-1]
    H, W = frame.shape[:2]
    k = Intrinsics(*np.loadtxt(FRAMES / "intrinsics.txt"))
    v = np.arange(H, dtype=np.float64)[:, None]
    depth = np.broadcast_to(np.where(v > k.cy + 3, k.fy * 1.65 / np.maximum(v - k.cy, 1e-9), 25.0), (H, W)).copy()
    depth[40:70, 250:300] = 9.0  # a car-like block at 9 m
    rng = np.random.default_rng(4)
    draw = draw_ego(rng)
    movers = draw_movers(depth, k, 1.65, draw, 4, rng)
    assert 1 <= len(movers) <= 4
    road = road_mask(depth, k, 1.65)
    for i, a in enumerate(movers):
        assert not (a.mask & road).any() or a.kind == "layer"
        for b in movers[i + 1:]:
            assert not (a.mask & b.mask).any()


def test_photometric_change_touches_frame_t1_only():
    depth = np.full((SIZE[1], SIZE[0]), 10.0)
    image = texture(2)
    response = draw_response(np.random.default_rng(3))
    plain = pair_of(depth, ego(forward=1.0), image=image).sample
    changed = pair_of(depth, ego(forward=1.0), image=image, response=response).sample
    assert np.array_equal(changed.left1, image) and np.array_equal(changed.right1, plain.right1)
    assert not np.array_equal(changed.left2, plain.left2)
    np.testing.assert_array_equal(changed.flow, plain.flow)


def test_preview_tiles_the_pair_and_colours_the_occlusion_mask():
    from emr_infer.synth.real_preview import OCCLUDED, VISIBLE, occlusion_colors, real_preview

    depth = np.full((SIZE[1], SIZE[0]), 20.0)
    depth[40:60, 70:90] = 5.0
    mask = np.zeros(depth.shape, bool)
    mask[40:60, 70:90] = True
    mover = Mover(mask, "segment", "crossing", 0.0, np.array([0.4, 0.0, 0.0]), 0.0, np.array([0.0, 0.0, 5.0]))
    made = pair_of(depth, ego(forward=0.5), movers=[mover])
    picture = real_preview(made, labels=False)
    assert picture.shape == (2 * SIZE[1], 2 * SIZE[0], 3)
    away = ~(cv2.dilate(mask.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0)  # off the outline
    np.testing.assert_array_equal(picture[:SIZE[1], :SIZE[0]][away], made.sample.left1[away])  # frame t
    assert (picture[:SIZE[1], :SIZE[0]][mask & ~away] != made.sample.left1[mask & ~away]).any()
    colors = occlusion_colors(made)
    assert ((colors == VISIBLE).all(-1) == made.sample.noc_flow).all()
    assert (colors == OCCLUDED).all(-1).any()


def test_a_turn_to_the_right_moves_the_scene_left():
    # yaw = atan(0.1) about the camera's y (down) axis: a point straight ahead ends up at
    # x/z = -0.1 in camera t+1, i.e. fx * 0.1 = 10 px left of the principal point.
    draw = ego(yaw=float(np.arctan(0.1)))
    T = draw.T_ego
    X2 = T[:3, :3] @ np.array([0.0, 0.0, 10.0]) + T[:3, 3]
    assert X2[0] / X2[2] == pytest.approx(-0.1)
    depth = np.full((SIZE[1], SIZE[0]), 10.0)
    flow = pair_of(depth, draw).sample.flow
    # Pixel u = 79 looks along x/z = -0.005; after the turn tan(a - b) = (-0.005 - 0.1) / (1 - 0.0005)
    # = -0.105053, so it lands at 79.5 - 10.5053 = 68.9947.
    assert flow[47, 79, 0] + 79.0 == pytest.approx(79.5 + 100.0 * (-0.105 / 0.9995), abs=1e-9)


def test_a_mover_turns_about_its_centroid_and_then_translates():
    mover = Mover(np.zeros((2, 2), bool), "layer", "crossing", 8.0, np.array([1.0, 0.0, -2.0]), 0.3,
                  np.array([2.0, 1.0, 8.0]))
    M = mover.world_motion
    np.testing.assert_allclose(M[:3, :3] @ mover.centroid + M[:3, 3], mover.centroid + [1.0, 0.0, -2.0])
