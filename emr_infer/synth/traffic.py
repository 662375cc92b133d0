"""Moving objects: oncoming and leading cars in their lanes, cars on cross streets, turning cars,
tumbling boxes and (when the street style asks for them) pedestrians, each a rigid body with a
constant body-frame twist per frame."""

from __future__ import annotations

import numpy as np

from emr_infer.geometry.se3 import from_rt, se3_exp, so3_exp
from emr_infer.synth.street import KERB_HEIGHT, StreetLayout
from emr_infer.synth.trajectory import CAMERA_HEIGHT
from emr_infer.synth.vehicles import car, crate, pedestrian
from emr_infer.synth.world import Body, Primitive

#: Range of speeds of other cars, metres per frame.
CAR_SPEED = (0.4, 1.5)
#: Range of walking speeds of pedestrians, metres per frame (1-1.8 m/s).
WALK_SPEED = (0.1, 0.18)


def _on_road(x: float, z: float, yaw: float, y: float = CAMERA_HEIGHT) -> np.ndarray:
    return from_rt(so3_exp(np.array([0.0, yaw, 0.0])), np.array([x, y, z]))


def _driving(speed: float, yaw_rate: float = 0.0) -> np.ndarray:
    """Body twist of a vehicle driving forward (+z of its frame), turning about its y axis."""
    return np.array([0.0, 0.0, speed, 0.0, yaw_rate, 0.0])


def lane_cars(rng: np.random.Generator, layout: StreetLayout, z_span: tuple[float, float],
              frames: int) -> list[tuple[tuple[Primitive, ...], np.ndarray, np.ndarray]]:
    """Cars in the ego lane (same direction) and the oncoming lane, one speed per lane.

    Returns:
        (primitives, start pose, twist) per car.
    """
    out = []
    for direction in (1, -1):
        speed = rng.uniform(*CAR_SPEED)
        x = direction * layout.lane_x
        z_hi = z_span[1] + 90 + (speed * frames if direction < 0 else 0.0)
        z = z_span[0] + rng.uniform(8, 30)
        while z < z_hi:
            yaw = (0.0 if direction > 0 else np.pi) + rng.normal(0, 0.01)
            out.append((car(rng), _on_road(x + rng.uniform(-0.25, 0.25), z, yaw), _driving(speed)))
            z += rng.uniform(12, 55) * layout.style.traffic_gap
    return out


def crossing_cars(rng: np.random.Generator, layout: StreetLayout, z_span: tuple[float, float],
                  frames: int) -> list[tuple[tuple[Primitive, ...], np.ndarray, np.ndarray]]:
    """Cars driving along the cross streets, timed to cross the main road during the drive."""
    out = []
    for c in layout.crossings:
        if not z_span[0] - 10 < c < z_span[1] + 90:
            continue
        for _ in range(rng.integers(0, 3)):
            direction = rng.choice([-1, 1])
            speed = rng.uniform(0.4, 1.2)
            crossing_frame = rng.uniform(-20, frames + 20)
            x0 = -direction * speed * crossing_frame
            z = c + direction * rng.uniform(1.5, 2.5)
            out.append((car(rng), _on_road(x0, z, direction * np.pi / 2), _driving(speed)))
    return out


def free_movers(rng: np.random.Generator, layout: StreetLayout,
                z_span: tuple[float, float]) -> list[tuple[tuple[Primitive, ...], np.ndarray, np.ndarray]]:
    """A turning car and/or a tumbling box ahead (general rigid motions with rotation)."""
    out = []
    if rng.random() < 0.5:
        z = z_span[0] + rng.uniform(15, 60)
        yaw_rate = rng.choice([-1, 1]) * rng.uniform(0.02, 0.07)
        out.append((car(rng), _on_road(rng.uniform(-layout.lane_x, 0), z, rng.uniform(0, 2 * np.pi)),
                    _driving(rng.uniform(0.3, 0.9), yaw_rate)))
    if rng.random() < 0.35:
        z = z_span[0] + rng.uniform(10, 40)
        twist = np.concatenate([rng.uniform(-0.3, 0.3, 3) * (1, 0.2, 1), rng.uniform(-0.06, 0.06, 3)])
        pose = _on_road(rng.uniform(-layout.half_width, layout.half_width), z, rng.uniform(0, 2 * np.pi))
        out.append((crate(rng, lift=rng.uniform(0.0, 1.5)), pose, twist))
    return out


def pedestrians(rng: np.random.Generator, layout: StreetLayout, z_span: tuple[float, float],
                frames: int) -> list[tuple[tuple[Primitive, ...], np.ndarray, np.ndarray]]:
    """Pedestrians walking along the sidewalks (either way) or across the road during the drive.

    Their number is Poisson with mean ``style.pedestrians`` per 100 m of the street ahead.
    """
    out = []
    length = z_span[1] - z_span[0] + 80
    for _ in range(rng.poisson(layout.style.pedestrians * length / 100)):
        z = z_span[0] + rng.uniform(5, length)
        speed = rng.uniform(*WALK_SPEED)
        if rng.random() < 0.75:  # along a sidewalk
            side, direction = rng.choice([-1, 1]), rng.choice([-1, 1])
            x = side * (layout.half_width + layout.sidewalk * rng.uniform(0.2, 0.8))
            pose = _on_road(x, z, 0.0 if direction > 0 else np.pi, CAMERA_HEIGHT - KERB_HEIGHT)
        else:  # across the road, in the middle of it at a random frame of the drive
            direction = rng.choice([-1, 1])
            x0 = -direction * speed * rng.uniform(-10, frames + 10)
            pose = _on_road(x0, z, direction * np.pi / 2)
        out.append((pedestrian(rng), pose, _driving(speed, rng.normal(0, 0.002))))
    return out


def random_traffic(rng: np.random.Generator, layout: StreetLayout, z_span: tuple[float, float],
                   frames: int) -> list[Body]:
    """All moving bodies of a drive over ``z_span`` (camera z at the first and last frame),
    numbered from 1 in generation order."""
    movers = lane_cars(rng, layout, z_span, frames) + crossing_cars(rng, layout, z_span, frames) + \
        free_movers(rng, layout, z_span)
    if layout.style.pedestrians > 0:
        movers += pedestrians(rng, layout, z_span, frames)
    return [Body(k + 1, prims, start, twist) for k, (prims, start, twist) in enumerate(movers)]


def body_trajectory(body: Body, frames: int) -> np.ndarray:
    """(F, 4, 4) body -> world poses at frames 0..F-1 (vectorised :meth:`Body.pose`)."""
    steps = np.arange(frames, dtype=np.float64)[:, None] * np.asarray(body.twist, np.float64)
    return body.start @ se3_exp(steps)
