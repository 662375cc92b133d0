"""Random worlds: a street, traffic and an ego trajectory, deterministic for a seed.

Every world is drawn from ``numpy.random.default_rng([seed, stream, index])``, so world
``index`` of a seed is the same whatever else is generated (``stream`` separates the
scene-flow pairs, the raw drives and the odometry sequences). In the varied look the camera,
the street style and the sun come from the drive's :class:`~emr_infer.synth.variety.Variety`
(its own generator); the kitti look draws exactly what it always drew.
"""

from __future__ import annotations

import numpy as np

from emr_infer.conventions import KITTI_BASELINE
from emr_infer.geometry.se3 import se3_inverse
from emr_infer.synth.street import (StreetStyle, frontage, parked_cars, random_layout, road, sidewalks,
                                    street_furniture)
from emr_infer.synth.traffic import body_trajectory, random_traffic
from emr_infer.synth.trajectory import SPEED_RANGE, check_speed_range, ego_trajectory
from emr_infer.synth.variety import Variety, check_look, draw_variety
from emr_infer.synth.world import Body, Primitive, World, primitive_distance

#: Closest a static surface / a moving object may come to either camera centre, metres.
CLEARANCE = 1.0
MOVER_CLEARANCE = 3.0
#: How far (metres) the street is generated beyond the last camera position.
LOOK_AHEAD = 160.0
#: Random stream of each kind of world, so that the three layouts never share a scene.
STREAMS = {"scene-flow": 0, "raw": 1, "odometry": 2}


def _camera_centres(camera_poses: np.ndarray, baseline: float) -> np.ndarray:
    """(2F, 3) world positions of the left and right camera centres."""
    left = camera_poses[:, :3, 3]
    return np.concatenate([left, left + baseline * camera_poses[:, :3, 0]])


def clearance(primitives: tuple[Primitive, ...], body_poses: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Smallest distance (P,) of each primitive to the camera centres over the frames.

    Args:
        primitives: P shapes of one body; body_poses: (F, 4, 4) body -> world per frame.
        centres: (F, C, 3) camera centres per frame (world), or (1, C, 3) for all frames.
    """
    kind = np.array([int(p.kind) for p in primitives])
    size = np.array([p.size for p in primitives], np.float64).reshape(-1, 3)
    local = np.array([p.pose for p in primitives]).reshape(-1, 4, 4)
    prim_from_world = se3_inverse(body_poses[:, None] @ local[None])  # (F, P, 4, 4)
    pts = np.einsum("fpij,fcj->fpci", prim_from_world[..., :3, :3], centres) + prim_from_world[:, :, None, :3, 3]
    return primitive_distance(kind[None, :, None], size[None, :, None], pts).min(axis=(0, 2))


def random_world(rng: np.random.Generator, frames: int, variety: Variety | None = None,
                 speed_range: tuple[float, float] = SPEED_RANGE) -> World:
    """A random street drive of ``frames`` frames (see the package docstring for the content).

    ``variety`` (varied look) sets the street style, moves the rig to its camera mount, and
    gives the lens and the sun; None is the kitti look. ``speed_range`` bounds the ego car's
    cruising speeds (metres per frame).
    """
    style = StreetStyle() if variety is None else variety.street
    layout = random_layout(rng, (-30.0, frames * speed_range[1] + LOOK_AHEAD), style)
    camera_poses = ego_trajectory(rng, frames, layout.lane_x, speed_range)
    if variety is not None:
        camera_poses = variety.mount.apply(camera_poses)
    centres = _camera_centres(camera_poses, KITTI_BASELINE)
    static: list[Primitive] = [road(rng, layout)] + sidewalks(rng, layout)
    for side in (-1, 1):
        static += frontage(rng, layout, side) + street_furniture(rng, layout, side)
    static += parked_cars(rng, layout)
    keep = clearance(tuple(static), np.eye(4)[None], centres[None]) >= CLEARANCE
    keep[0] = True  # the road plane
    z_span = (float(camera_poses[0, 2, 3]), float(camera_poses[-1, 2, 3]))
    movers = []
    for body in random_traffic(rng, layout, z_span, frames):
        per_frame = centres.reshape(2, frames, 3).transpose(1, 0, 2)
        if clearance(body.primitives, body_trajectory(body, frames), per_frame).min() >= MOVER_CLEARANCE:
            movers.append(Body(len(movers) + 1, body.primitives, body.start, body.twist))
    elevation, azimuth = np.radians(rng.uniform(25, 65)), rng.uniform(0, 2 * np.pi)
    light = np.array([np.cos(elevation) * np.sin(azimuth), -np.sin(elevation), np.cos(elevation) * np.cos(azimuth)])
    background = Body(0, tuple(p for p, k in zip(static, keep) if k))
    if variety is None:
        return World(bodies=(background, *movers), camera_poses=camera_poses, light=light)
    return World(bodies=(background, *movers), camera_poses=camera_poses, light=variety.light, lens=variety.lens)


def world_variety(seed: int, stream: str, index: int, look: str = "kitti") -> Variety | None:
    """The varied look's draws of world ``index`` of ``stream`` ("scene-flow", "raw",
    "odometry"); None for the kitti look."""
    return draw_variety(seed, STREAMS[stream], index) if check_look(look) == "varied" else None


def scene_flow_world(seed: int, index: int, look: str = "kitti") -> World:
    """World of scene-flow pair ``index`` (two frames) for ``seed`` in ``look``."""
    rng = np.random.default_rng([seed, STREAMS["scene-flow"], index])
    return random_world(rng, 2, world_variety(seed, "scene-flow", index, look))


def drive_world(seed: int, index: int, frames: int, stream: str = "raw", look: str = "kitti",
                speed_range: tuple[float, float] = SPEED_RANGE) -> World:
    """World of drive (``stream`` "raw") or sequence ("odometry") ``index`` of ``frames`` frames,
    the ego car cruising at speeds in ``speed_range`` (metres per frame)."""
    if frames < 2:
        raise ValueError(f"a drive needs at least 2 frames, got {frames}")
    return random_world(np.random.default_rng([seed, STREAMS[stream], index]), frames,
                        world_variety(seed, stream, index, look), check_speed_range(speed_range))
