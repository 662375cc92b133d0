"""Scene description of a synthetic drive: rigid bodies made of primitives, and the camera rig.

Frames: the world frame is the road frame (x right, y down, z along the road, the KITTI camera
axes); the road plane lies at ``y = CAMERA_HEIGHT`` (1.65 m, :mod:`.trajectory`), the KITTI rig
rides at y = 0 and a drawn camera of the varied look at ``CAMERA_HEIGHT - height``. Pose files
written from a world are re-expressed relative to the first camera pose. Every body (body 0
is the static background, body k >= 1 is moving object k) has a pose body -> world that follows
a constant body-frame twist: ``pose(f) = start @ se3_exp(f * twist)`` for frame index f (10 Hz).
Primitives are given in their body's frame. The left camera's poses are camera -> world; the
right camera sits ``baseline`` metres along the left camera's +x axis.
"""

from __future__ import annotations

import enum
import functools
from dataclasses import dataclass, field

import numpy as np

from emr_infer.conventions import KITTI_BASELINE
from emr_infer.geometry.camera import Intrinsics
from emr_infer.geometry.se3 import from_rt, se3_exp, se3_inverse

#: Image size (W, H) and rectified intrinsics of KITTI raw 2011_09_26 (P_rect_02), the rig.
REFERENCE_SIZE = (1242, 375)
REFERENCE_INTRINSICS = Intrinsics(fx=721.5377, fy=721.5377, cx=609.5593, cy=172.854)
#: Frame rate of the rig in Hz.
FRAME_RATE = 10.0


def rig_intrinsics(size_wh: tuple[int, int]) -> Intrinsics:
    """Intrinsics of the rig at image size (W, H), scaled exactly from the 1242x375 reference."""
    return REFERENCE_INTRINSICS.resize(REFERENCE_SIZE, size_wh)


@dataclass(frozen=True)
class Lens:
    """Pinhole intrinsics relative to the image, so that every image size has the same field of view.

    For an image of (W, H) pixels (centres on integers): ``fx = focal * W``, ``fy = aspect * fx``,
    ``cx = centre_u * W - 0.5``, ``cy = centre_v * H - 0.5`` (centre 0.5 is the middle).

    Attributes:
        focal: fx over the image width (KITTI 0.581, nuScenes front 0.79).
        aspect: fy / fx (1 for square pixels).
        centre_u, centre_v: principal point as fractions of the width and height.
    """

    focal: float
    aspect: float
    centre_u: float
    centre_v: float

    def intrinsics(self, size_wh: tuple[int, int]) -> Intrinsics:
        """The intrinsics at image size (W, H), pixels."""
        W, H = size_wh
        fx = self.focal * W
        return Intrinsics(fx, self.aspect * fx, self.centre_u * W - 0.5, self.centre_v * H - 0.5)


class Kind(enum.IntEnum):
    """Primitive shapes, each in its own frame (y is the "vertical" axis)."""

    PLANE = 0  # the infinite plane y = 0
    BOX = 1  # centred box, half extents size = (hx, hy, hz)
    CYLINDER = 2  # axis along y: size = (radius, half height, radius)
    SPHERE = 3  # size = (radius, radius, radius)


@dataclass(frozen=True)
class Stripe:
    """A painted line along a material's v axis (road markings), in metres of material uv.

    Attributes:
        u: centre of the line across (u coordinate).
        width: line width.
        dash: painted length along v (0 = solid line).
        gap: unpainted length between dashes.
    """

    u: float
    width: float
    dash: float = 0.0
    gap: float = 0.0


@dataclass(frozen=True)
class Material:
    """How a primitive looks: a texture of the bank, its scale, a tint, optional stripes.

    Attributes:
        texture: index into :func:`emr_infer.synth.textures.texture_bank`.
        scale: metres per texel of the texture's finest level.
        tint: RGB multiplier of the texture colour.
        offset: (u, v) shift of the texture in metres (so repeated surfaces differ).
        stripes: painted lines (white) over the texture.
    """

    texture: int
    scale: float
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    offset: tuple[float, float] = (0.0, 0.0)
    stripes: tuple[Stripe, ...] = ()


@dataclass(frozen=True, eq=False)
class Primitive:
    """One shape of a body: kind, size (see :class:`Kind`), pose primitive -> body, material."""

    kind: Kind
    size: tuple[float, float, float]
    pose: np.ndarray
    material: Material

    @property
    def bounding_radius(self) -> float:
        """Radius of a sphere around the primitive's origin that contains it (inf for planes)."""
        if self.kind == Kind.PLANE:
            return float("inf")
        return float(np.linalg.norm(self.size))


@dataclass(frozen=True, eq=False)
class Body:
    """A rigid body: static background (``body_id`` 0) or moving object ``body_id``.

    Attributes:
        body_id: 0 for the background, k >= 1 for moving object k (its obj_map value).
        primitives: the shapes, in the body frame.
        start: (4, 4) body -> world pose at frame 0.
        twist: (6,) body-frame twist [tau, phi] per frame; zero for the background.
    """

    body_id: int
    primitives: tuple[Primitive, ...]
    start: np.ndarray = field(default_factory=lambda: np.eye(4))
    twist: np.ndarray = field(default_factory=lambda: np.zeros(6))

    def pose(self, frame: float) -> np.ndarray:
        """(4, 4) body -> world transform at frame index ``frame``."""
        return self.start @ se3_exp(float(frame) * np.asarray(self.twist, np.float64))


@dataclass(frozen=True)
class PrimitiveTable:
    """All primitives of a world as arrays (M primitives), for vectorised casting and shading.

    Attributes:
        kind: (M,) int, :class:`Kind` values.
        size: (M, 3) float64 sizes.
        body: (M,) int index into ``World.bodies``.
        body_from_prim: (M, 4, 4) primitive -> body poses.
        texture: (M,) int texture index; scale (M,); tint (M, 3); offset (M, 2).
        stripes: (M,) tuple of the stripes of each primitive's material.
    """

    kind: np.ndarray
    size: np.ndarray
    body: np.ndarray
    body_from_prim: np.ndarray
    texture: np.ndarray
    scale: np.ndarray
    tint: np.ndarray
    offset: np.ndarray
    stripes: tuple[tuple[Stripe, ...], ...]


@dataclass(frozen=True, eq=False)
class World:
    """A synthetic drive: bodies, left-camera trajectory, stereo baseline and light.

    Attributes:
        bodies: ``bodies[0]`` is the static background (id 0); the others move.
        camera_poses: (F, 4, 4) left camera -> world per frame.
        baseline: stereo baseline in metres (right camera at +baseline along left x).
        light: (3,) unit vector towards the light, world frame.
        lens: intrinsics of both cameras; None for the KITTI rig (:func:`rig_intrinsics`).
    """

    bodies: tuple[Body, ...]
    camera_poses: np.ndarray
    baseline: float = KITTI_BASELINE
    light: np.ndarray = field(default_factory=lambda: np.array([-0.4, -0.8, 0.45]))
    lens: Lens | None = None

    def __post_init__(self) -> None:
        if not self.bodies or self.bodies[0].body_id != 0:
            raise ValueError("bodies[0] must be the static background with body_id 0")
        ids = [b.body_id for b in self.bodies]
        if len(set(ids)) != len(ids):
            raise ValueError(f"body ids must be unique, got {ids}")
        poses = np.asarray(self.camera_poses, np.float64)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) < 1:
            raise ValueError(f"camera_poses must be (F, 4, 4), got {poses.shape}")

    def intrinsics(self, size_wh: tuple[int, int]) -> Intrinsics:
        """Intrinsics of both cameras at image size (W, H): the lens's, else the KITTI rig's."""
        return rig_intrinsics(size_wh) if self.lens is None else self.lens.intrinsics(size_wh)

    @property
    def frames(self) -> int:
        """Number of frames F of the trajectory."""
        return len(self.camera_poses)

    @functools.cached_property
    def table(self) -> PrimitiveTable:
        """The primitives of every body as arrays (computed once)."""
        prims = [(i, p) for i, b in enumerate(self.bodies) for p in b.primitives]
        mats = [p.material for _, p in prims]
        return PrimitiveTable(
            kind=np.array([int(p.kind) for _, p in prims], np.int64),
            size=np.array([p.size for _, p in prims], np.float64).reshape(-1, 3),
            body=np.array([i for i, _ in prims], np.int64),
            body_from_prim=np.array([p.pose for _, p in prims], np.float64).reshape(-1, 4, 4),
            texture=np.array([m.texture for m in mats], np.int64),
            scale=np.array([m.scale for m in mats], np.float64),
            tint=np.array([m.tint for m in mats], np.float64).reshape(-1, 3),
            offset=np.array([m.offset for m in mats], np.float64).reshape(-1, 2),
            stripes=tuple(m.stripes for m in mats),
        )

    def body_poses(self, frame: float) -> np.ndarray:
        """(B, 4, 4) body -> world poses of all bodies at ``frame``."""
        return np.stack([b.pose(frame) for b in self.bodies])

    def world_from_prim(self, frame: float) -> np.ndarray:
        """(M, 4, 4) primitive -> world poses at ``frame``."""
        table = self.table
        return self.body_poses(frame)[table.body] @ table.body_from_prim

    @functools.cached_property
    def shading_rotation(self) -> np.ndarray:
        """(M, 3, 3) primitive -> world rotations at frame 0, used for Lambertian shading.

        Shading is evaluated with the normal a surface had at frame 0, so it stays attached
        to the surface when its body rotates (exact brightness constancy between frames).
        """
        return self.world_from_prim(0.0)[:, :3, :3]

    def camera_pose(self, frame: int, camera: str = "left") -> np.ndarray:
        """(4, 4) camera -> world pose of the ``"left"`` or ``"right"`` camera at ``frame``."""
        if camera not in ("left", "right"):
            raise ValueError(f"camera must be 'left' or 'right', got {camera!r}")
        pose = np.asarray(self.camera_poses[frame], np.float64)
        if camera == "right":
            pose = pose @ from_rt(np.eye(3), np.array([self.baseline, 0.0, 0.0]))
        return pose

    def ego_motion(self, frame: int) -> np.ndarray:
        """T_ego (4, 4): left-camera coordinates at ``frame`` -> at ``frame + 1``."""
        return se3_inverse(self.camera_pose(frame + 1)) @ self.camera_pose(frame)

    def body_motion(self, body: int, frame: int) -> np.ndarray:
        """(4, 4) motion of body index ``body`` from ``frame`` to ``frame + 1`` in left-camera
        coordinates: X2 = T X1 (equals :meth:`ego_motion` for the static background)."""
        b = self.bodies[body]
        world_motion = b.pose(frame + 1) @ se3_inverse(b.pose(frame))
        return se3_inverse(self.camera_pose(frame + 1)) @ world_motion @ self.camera_pose(frame)


def primitive_distance(kind: np.ndarray, size: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Exact distance (metres) from points to primitives' surfaces or interiors (0 inside).

    Args:
        kind: (*,) :class:`Kind` values; size: (*, 3) sizes.
        points: (*, 3) points, each in its primitive's frame (broadcast with kind).

    Returns:
        (*,) distances; planes count as infinitely far (they are never obstacles here).
    """
    p = np.abs(np.asarray(points, np.float64))
    size = np.asarray(size, np.float64)
    box = np.linalg.norm(np.maximum(p - size, 0.0), axis=-1)
    radial = np.hypot(p[..., 0], p[..., 2]) - size[..., 0]
    cylinder = np.hypot(np.maximum(radial, 0.0), np.maximum(p[..., 1] - size[..., 1], 0.0))
    sphere = np.maximum(np.linalg.norm(p, axis=-1) - size[..., 0], 0.0)
    return np.select([kind == Kind.BOX, kind == Kind.CYLINDER, kind == Kind.SPHERE], [box, cylinder, sphere], np.inf)
