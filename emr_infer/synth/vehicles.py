"""Shapes of cars, boxes and pedestrians, in a body frame standing on the road.

Body frame: origin on the road surface under the object's centre, x to its right, y down (so
everything has negative y), z forward (the car's driving direction).
"""

from __future__ import annotations

import numpy as np

from emr_infer.geometry.se3 import from_rt, so3_exp
from emr_infer.synth.textures import texture_index
from emr_infer.synth.world import Kind, Material, Primitive

#: Body colours of cars (RGB multipliers of the paint texture).
CAR_COLOURS = ((0.85, 0.85, 0.85), (0.12, 0.12, 0.13), (0.55, 0.56, 0.6), (0.6, 0.1, 0.08), (0.1, 0.2, 0.5),
               (0.75, 0.7, 0.55), (0.2, 0.35, 0.22), (0.9, 0.9, 0.92), (0.35, 0.36, 0.4))

#: Colours of clothes and skin of pedestrians (RGB multipliers of the paint texture).
CLOTHES = ((0.15, 0.15, 0.17), (0.2, 0.25, 0.45), (0.55, 0.1, 0.1), (0.8, 0.8, 0.78), (0.35, 0.3, 0.22),
           (0.25, 0.4, 0.25), (0.6, 0.5, 0.2))
SKIN = ((0.85, 0.66, 0.52), (0.62, 0.45, 0.33), (0.4, 0.28, 0.2))


def pose_at(x: float, y: float, z: float, rotation: np.ndarray | None = None) -> np.ndarray:
    """(4, 4) pose with translation (x, y, z) and an optional (3, 3) rotation."""
    return from_rt(np.eye(3) if rotation is None else rotation, np.array([x, y, z]))


def jittered(rng: np.random.Generator, name: str, scale: float, tint=(1.0, 1.0, 1.0)) -> Material:
    """Material of texture ``name`` with a slightly randomised tint and a random offset."""
    jitter = rng.uniform(0.92, 1.08, 3) * np.asarray(tint)
    return Material(texture_index(name), scale, tuple(float(c) for c in jitter), tuple(float(o) for o in rng.uniform(0, 5, 2)))


def car(rng: np.random.Generator) -> tuple[Primitive, ...]:
    """A car: body box, glass cabin box and four wheels, of random size and colour (metres)."""
    length, width = rng.uniform(3.9, 4.9), rng.uniform(1.65, 1.9)
    clearance, body_h, cabin_h = 0.3, rng.uniform(0.55, 0.75), rng.uniform(0.45, 0.6)
    colour = CAR_COLOURS[rng.integers(len(CAR_COLOURS))]
    paint = jittered(rng, "paint", 0.02, colour)
    body = Primitive(Kind.BOX, (width / 2, body_h / 2, length / 2), pose_at(0, -clearance - body_h / 2, 0), paint)
    cabin_len = length * rng.uniform(0.45, 0.6)
    cabin = Primitive(Kind.BOX, (width / 2 - 0.08, cabin_h / 2, cabin_len / 2),
                      pose_at(0, -clearance - body_h - cabin_h / 2, -length * 0.05), jittered(rng, "glass", 0.015))
    radius = rng.uniform(0.3, 0.36)
    axle = so3_exp(np.array([0.0, 0.0, np.pi / 2]))  # cylinder axis (local y) along the car's x
    tyre = jittered(rng, "tyre", 0.01)
    wheels = tuple(
        Primitive(Kind.CYLINDER, (radius, 0.11, radius),
                  pose_at(sx * (width / 2 - 0.08), -radius, sz * length * 0.33, axle), tyre)
        for sx in (-1, 1) for sz in (-1, 1)
    )
    return (body, cabin) + wheels


def crate(rng: np.random.Generator, lift: float = 0.0) -> tuple[Primitive, ...]:
    """A textured box of 0.6-2 m sides, its bottom ``lift`` metres above the road."""
    half = rng.uniform(0.3, 1.0, 3)
    name = ("crate", "checker", "concrete")[rng.integers(3)]
    return (Primitive(Kind.BOX, tuple(float(h) for h in half), pose_at(0, -lift - half[1], 0),
                      jittered(rng, name, 0.03)),)


def pedestrian(rng: np.random.Generator) -> tuple[Primitive, ...]:
    """A pedestrian as thin boxes (legs, torso) and a sphere (head), 1.5-1.95 m tall, facing +z.

    The body is rigid (no moving limbs): it glides with its body's twist.
    """
    height, head_r, width = rng.uniform(1.5, 1.95), rng.uniform(0.09, 0.115), rng.uniform(0.34, 0.46)
    legs_h, torso_h = 0.55 * (height - 2 * head_r), 0.45 * (height - 2 * head_r)  # feet to chin
    trousers = jittered(rng, "paint", 0.02, CLOTHES[rng.integers(len(CLOTHES))])
    top = jittered(rng, ("paint", "checker", "fence")[rng.integers(3)], 0.02, CLOTHES[rng.integers(len(CLOTHES))])
    skin = jittered(rng, "paint", 0.02, SKIN[rng.integers(len(SKIN))])
    return (
        Primitive(Kind.BOX, (width * 0.4, legs_h / 2, 0.1), pose_at(0, -legs_h / 2, 0), trousers),
        Primitive(Kind.BOX, (width / 2, torso_h / 2, 0.13), pose_at(0, -legs_h - torso_h / 2, 0), top),
        Primitive(Kind.SPHERE, (head_r,) * 3, pose_at(0, -height + head_r, 0), skin),
    )


def footprint_radius(primitives: tuple[Primitive, ...]) -> float:
    """Radius (metres) of a vertical cylinder about the body origin that contains the shapes."""
    return max(float(np.hypot(*p.pose[[0, 2], 3])) + p.bounding_radius for p in primitives)
