"""The static street: road with markings, sidewalks, facades, walls, fences, hedges, poles,
billboards, trees and parked cars, laid out along the road frame's z axis (see
:mod:`emr_infer.synth.trajectory` for the frame). The layout's :class:`StreetStyle` picks the
textures and densities (its defaults are the kitti look's)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from emr_infer.geometry.se3 import from_rt, so3_exp
from emr_infer.synth.trajectory import CAMERA_HEIGHT
from emr_infer.synth.vehicles import car, jittered, pose_at
from emr_infer.synth.world import Kind, Material, Primitive, Stripe
from emr_infer.synth.textures import texture_index

#: Width of the parking strip along each kerb, metres.
PARKING_WIDTH = 2.2
#: Height of the sidewalk above the road, metres.
KERB_HEIGHT = 0.15
_FACADES = ("facade_plaster", "facade_brick", "facade_dark", "facade_white", "bricks", "concrete")


@dataclass(frozen=True)
class StreetStyle:
    """What a street is made of and how full it is. The defaults give the kitti look's streets
    (the same random draws, so the same bytes); the varied look draws other values.

    Attributes:
        facades: textures of buildings and backdrop blocks.
        roads, sidewalks, hedges, foliage: textures of the road, the sidewalks (or verges), the
            hedges and the tree crowns; a one-name tuple is used without a random draw.
        width_scale: factor on the drawn road half width.
        parked: probability that a parking slot holds a car.
        traffic_gap: factor on the gaps between cars in the lanes (below 1: denser traffic).
        pedestrians: mean number of pedestrians per 100 m of street (0: none, no draws).
    """

    facades: tuple[str, ...] = _FACADES
    roads: tuple[str, ...] = ("asphalt",)
    sidewalks: tuple[str, ...] = ("sidewalk", "cobble", "concrete")
    hedges: tuple[str, ...] = ("hedge",)
    foliage: tuple[str, ...] = ("foliage", "foliage_autumn", "hedge")
    width_scale: float = 1.0
    parked: float = 0.6
    traffic_gap: float = 1.0
    pedestrians: float = 0.0


def _pick(rng: np.random.Generator, names: tuple[str, ...]) -> str:
    """One of ``names`` at random; the only one without a draw."""
    return names[0] if len(names) == 1 else names[rng.integers(len(names))]


@dataclass(frozen=True)
class StreetLayout:
    """The road's cross-section and the extent of the generated street.

    Attributes:
        half_width: kerb at |x| = half_width, metres.
        parking: whether a parking strip runs along each kerb.
        sidewalk: sidewalk width, metres.
        z_range: (start, end) of the generated street along z.
        crossings: z centres of cross streets (no kerb, buildings or parked cars there).
        crossing_width: width of each cross street, metres.
        style: textures and densities of the street.
    """

    half_width: float
    parking: bool
    sidewalk: float
    z_range: tuple[float, float]
    crossings: tuple[float, ...]
    crossing_width: float
    style: StreetStyle = StreetStyle()

    @property
    def lane_x(self) -> float:
        """x of the centre of the right-hand (ego) lane."""
        return (self.half_width - (PARKING_WIDTH if self.parking else 0.0)) / 2

    def free_of_crossings(self, z0: float, z1: float, margin: float = 1.0) -> bool:
        """Whether [z0, z1] keeps ``margin`` metres clear of every cross street."""
        half = self.crossing_width / 2 + margin
        return all(z1 < c - half or z0 > c + half for c in self.crossings)

    def segments(self, z0: float, z1: float) -> list[tuple[float, float]]:
        """[z0, z1] cut into the pieces between cross streets."""
        pieces, start = [], z0
        for c in sorted(self.crossings):
            lo, hi = c - self.crossing_width / 2, c + self.crossing_width / 2
            if hi > start and lo < z1:
                if lo > start:
                    pieces.append((start, lo))
                start = hi
        if start < z1:
            pieces.append((start, z1))
        return pieces


def random_layout(rng: np.random.Generator, z_range: tuple[float, float],
                  style: StreetStyle = StreetStyle()) -> StreetLayout:
    """A random cross-section and cross streets every 50-150 m over ``z_range``."""
    parking = bool(rng.random() < 0.6)
    half_width = (rng.uniform(5.6, 8.0) if parking else rng.uniform(3.6, 6.0)) * style.width_scale
    crossings, z = [], z_range[0] + rng.uniform(10, 120)
    while z < z_range[1]:
        crossings.append(float(z))
        z += rng.uniform(50, 150)
    return StreetLayout(half_width, parking, float(rng.uniform(1.8, 4.0)), z_range, tuple(crossings),
                        float(rng.uniform(8, 14)), style)


def road(rng: np.random.Generator, layout: StreetLayout) -> Primitive:
    """The road plane (y = camera height) with a dashed centre line and lane edge lines."""
    edge = layout.half_width - (PARKING_WIDTH if layout.parking else 0.3)
    stripes = (Stripe(0.0, 0.12, 3.0, 6.0), Stripe(edge, 0.12), Stripe(-edge, 0.12))
    material = Material(texture_index(_pick(rng, layout.style.roads)), rng.uniform(0.015, 0.025),
                        tuple(rng.uniform(0.85, 1.1) * np.ones(3)), (0.0, 0.0), stripes)
    return Primitive(Kind.PLANE, (0.0, 0.0, 0.0), pose_at(0, CAMERA_HEIGHT, 0), material)


def _box(rng, centre, half, texture: str, scale: float, yaw: float = 0.0) -> Primitive:
    rotation = so3_exp(np.array([0.0, yaw, 0.0]))
    return Primitive(Kind.BOX, tuple(float(h) for h in half), from_rt(rotation, np.asarray(centre, float)),
                     jittered(rng, texture, scale))


def sidewalks(rng: np.random.Generator, layout: StreetLayout) -> list[Primitive]:
    """Raised sidewalks on both sides, cut at cross streets."""
    texture = _pick(rng, layout.style.sidewalks)
    y = CAMERA_HEIGHT - KERB_HEIGHT / 2
    return [
        _box(rng, (side * (layout.half_width + layout.sidewalk / 2), y, (a + b) / 2),
             (layout.sidewalk / 2, KERB_HEIGHT / 2, (b - a) / 2), texture, 0.02)
        for side in (-1, 1) for a, b in layout.segments(*layout.z_range)
    ]


def frontage(rng: np.random.Generator, layout: StreetLayout, side: int) -> list[Primitive]:
    """Buildings, walls, fences and hedges behind one sidewalk (side -1 left, +1 right)."""
    prims: list[Primitive] = []
    inner = layout.half_width + layout.sidewalk
    z = layout.z_range[0] + rng.uniform(-5, 5)
    while z < layout.z_range[1]:
        length = rng.uniform(8, 26)
        if layout.free_of_crossings(z, z + length):
            prims.append(_frontage_piece(rng, layout.style, side, inner, z, length))
        z += length + (0.0 if rng.random() < 0.5 else rng.uniform(1, 8))
    for _ in range(int((layout.z_range[1] - layout.z_range[0]) / 40) + 1):  # backdrop
        x = side * rng.uniform(25, 60)
        zb = rng.uniform(*layout.z_range)
        half = (rng.uniform(5, 12), rng.uniform(6, 16), rng.uniform(5, 15))
        prims.append(_box(rng, (x, CAMERA_HEIGHT - half[1], zb), half, _pick(rng, layout.style.facades), 0.06))
    return prims


def _frontage_piece(rng, style: StreetStyle, side: int, inner: float, z: float, length: float) -> Primitive:
    kind = rng.choice(4, p=(0.6, 0.15, 0.15, 0.1))
    setback = rng.uniform(0, 3) if kind == 0 else rng.uniform(0, 0.5)
    if kind == 0:  # building
        depth, height = rng.uniform(6, 14), rng.uniform(5, 18)
        texture, scale = _pick(rng, style.facades), rng.uniform(0.035, 0.055)
    elif kind == 1:  # hedge
        depth, height = rng.uniform(0.8, 1.5), rng.uniform(1.0, 1.8)
        texture, scale = _pick(rng, style.hedges), 0.015
    elif kind == 2:  # fence
        depth, height, texture, scale = 0.06, rng.uniform(1.0, 2.0), "fence", 0.02
    else:  # wall
        depth, height, texture, scale = 0.3, rng.uniform(1.5, 3.0), ("concrete", "bricks")[rng.integers(2)], 0.02
    x = side * (inner + setback + depth / 2)
    y = CAMERA_HEIGHT - KERB_HEIGHT - height / 2
    return _box(rng, (x, y, z + length / 2), (depth / 2, height / 2, length / 2), texture, scale)


def street_furniture(rng: np.random.Generator, layout: StreetLayout, side: int) -> list[Primitive]:
    """Poles (some with billboards) and trees on one sidewalk."""
    prims: list[Primitive] = []
    ground = CAMERA_HEIGHT - KERB_HEIGHT
    z = layout.z_range[0] + rng.uniform(0, 20)
    while z < layout.z_range[1]:
        if layout.free_of_crossings(z - 2, z + 2):
            if rng.random() < 0.45:
                x = side * (layout.half_width + layout.sidewalk * rng.uniform(0.4, 0.7))
                prims += _tree(rng, x, ground, z, layout.style.foliage)
            else:
                prims += _pole(rng, side * (layout.half_width + 0.45), ground, z)
        z += rng.uniform(8, 30)
    return prims


def _pole(rng, x: float, ground: float, z: float) -> list[Primitive]:
    r, h = rng.uniform(0.06, 0.12), rng.uniform(4, 8)
    prims = [Primitive(Kind.CYLINDER, (r, h / 2, r), pose_at(x, ground - h / 2, z), jittered(rng, "metal", 0.01))]
    if rng.random() < 0.3:
        half = (rng.uniform(0.5, 0.9), rng.uniform(0.4, 0.7), 0.05)
        prims.append(_box(rng, (x, ground - h + half[1], z - r - 0.06), half,
                          ("checker", "crate", "facade_white")[rng.integers(3)], 0.02))
    return prims


def _tree(rng, x: float, ground: float, z: float, crowns: tuple[str, ...]) -> list[Primitive]:
    trunk_h, trunk_r, crown = rng.uniform(2.6, 4.0), rng.uniform(0.12, 0.25), rng.uniform(1.0, 2.2)
    foliage = _pick(rng, crowns)
    return [
        Primitive(Kind.CYLINDER, (trunk_r, trunk_h / 2, trunk_r), pose_at(x, ground - trunk_h / 2, z),
                  jittered(rng, "bark", 0.01)),
        Primitive(Kind.SPHERE, (crown,) * 3, pose_at(x, ground - trunk_h - 0.6 * crown, z), jittered(rng, foliage, 0.025)),
    ]


def parked_cars(rng: np.random.Generator, layout: StreetLayout) -> list[Primitive]:
    """Cars standing in the parking strips (static, part of the background)."""
    if not layout.parking:
        return []
    prims: list[Primitive] = []
    for side in (-1, 1):
        z = layout.z_range[0] + rng.uniform(0, 6)
        while z < layout.z_range[1]:
            if rng.random() < layout.style.parked and layout.free_of_crossings(z - 2.5, z + 2.5):
                yaw = rng.choice([0.0, np.pi]) + rng.uniform(-0.05, 0.05)
                pose = from_rt(so3_exp(np.array([0.0, yaw, 0.0])),
                               np.array([side * (layout.half_width - PARKING_WIDTH / 2), CAMERA_HEIGHT, z]))
                prims += [Primitive(p.kind, p.size, pose @ p.pose, p.material) for p in car(rng)]
            z += rng.uniform(5.0, 9.0)
    return prims
