"""Render one camera view of a world: cast every pixel, then shade it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from emr_infer.geometry.camera import Intrinsics
from emr_infer.geometry.se3 import se3_inverse
from emr_infer.synth.raycast import cast_pixels, cast_rays
from emr_infer.synth.shading import shade_pixels
from emr_infer.synth.world import World


@dataclass(frozen=True)
class CameraScene:
    """The primitives of a world at one frame, seen from one camera.

    Attributes:
        local_from_cam: (M, 4, 4) camera -> primitive transforms.
        world_from_cam: (4, 4) camera -> world pose.
        K: intrinsics; size_wh: image (W, H).
    """

    world: World
    local_from_cam: np.ndarray
    world_from_cam: np.ndarray
    K: Intrinsics
    size_wh: tuple[int, int]

    @classmethod
    def at(cls, world: World, frame: int, camera: str, size_wh: tuple[int, int]) -> "CameraScene":
        """The scene of ``world`` at ``frame`` from the ``"left"`` or ``"right"`` camera."""
        world_from_cam = world.camera_pose(frame, camera)
        local_from_cam = se3_inverse(world.world_from_prim(frame)) @ world_from_cam
        return cls(world, local_from_cam, world_from_cam, world.intrinsics(size_wh), tuple(size_wh))

    def cast(self) -> tuple[np.ndarray, np.ndarray]:
        """Depth (H, W) (inf on sky) and primitive index (H, W) (-1 on sky) of every pixel."""
        table = self.world.table
        return cast_pixels(self.local_from_cam, table.kind, table.size, self.K, self.size_wh)

    def visible(self, points: np.ndarray, rel_tol: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
        """Which points on surfaces of this scene this camera sees, by re-casting their rays.

        Args:
            points: (N, 3) points in this camera's coordinates, each on a surface of the scene.
            rel_tol: a hit counts as occluding only if nearer than ``(1 - rel_tol)`` of the
                point's depth (the point's own surface re-hits it within rounding error).

        Returns:
            inside (N,) bool: depth > 0 and the projection lies in [0, W-1] x [0, H-1];
            visible (N,) bool: inside and no surface in front of the point.
        """
        W, H = self.size_wh
        z = points[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            dirs = points / z[:, None]
        u, v = self.K.fx * dirs[:, 0] + self.K.cx, self.K.fy * dirs[:, 1] + self.K.cy
        inside = (z > 0) & (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
        visible = np.zeros(len(points), bool)
        idx = np.flatnonzero(inside)
        table = self.world.table
        nearest = cast_rays(self.local_from_cam, table.kind, table.size, self.K, self.size_wh, dirs[idx])
        visible[idx] = nearest >= z[idx] * (1 - rel_tol)
        return inside, visible


@dataclass(frozen=True)
class View:
    """One rendered image with its exact depth.

    Attributes:
        image: (H, W, 3) uint8 RGB.
        depth: (H, W) float64 metres along the optical axis, 0 where no surface (sky).
        index: (H, W) int64 primitive index into ``world.table``, -1 on sky.
    """

    image: np.ndarray
    depth: np.ndarray
    index: np.ndarray


def render_view(scene: CameraScene) -> View:
    """Cast and shade every pixel of a camera scene."""
    depth, index = scene.cast()
    light = np.asarray(scene.world.light, np.float64)
    image = shade_pixels(depth, index, scene.local_from_cam, scene.world.table,
                         scene.world.shading_rotation, light / np.linalg.norm(light),
                         scene.K, scene.world_from_cam)
    return View(image=image, depth=np.where(index >= 0, depth, 0.0), index=index)


def render_frame(world: World, frame: int, size_wh: tuple[int, int]) -> tuple[View, View]:
    """The left and right views of ``world`` at ``frame``."""
    return tuple(render_view(CameraScene.at(world, frame, cam, size_wh)) for cam in ("left", "right"))
