"""What a pair made from a real frame draws: the camera's motion, the movers and the photometric change.

All motions are metres and radians in the KITTI camera frame (x right, y down, z forward), at
the scale of the depth map that is the pair's truth. For ``--motion kitti`` (scale 1):

- the camera moves forward 0.3-3 m (at 10 Hz 11-108 km/h: 0.3-2 m uniform in 70 % of the pairs,
  the tail 2-3 m uniform in the other 30 %), 0-0.3 m sideways, a few centimetres up or down, and turns by a yaw of up to
  5 degrees (``5 u^2`` degrees, u uniform: most turns are gentle, the tail is covered), with
  small pitch and roll; ``slow`` and ``fast`` scale every range by 0.5 and 1.5;
- each mover (one to four by default) is a region of the frame with its own rigid motion:
  oncoming traffic approaching at 1-5 m a frame, a crosser moving 0.5-2 m sideways, or a car
  going the camera's way at its speed plus or minus 1.5 m (all in the world, i.e. camera t's
  frame, before the camera's own motion);
- a region is, for half of the movers where one is found, a compact connected segment at
  near-constant depth above the road (a flood fill of the log depth that fills most of its
  bounding box); otherwise an ellipse or box lifted as a fronto-parallel layer in front of what
  it covers;
- frame t+1 passes through a mildly different camera response, of the size by which one
  camera's consecutive frames differ (exposure within 3 %, gamma and white balance within 2 %,
  vignetting up to 5 % at the corners, noise up to 1.5 levels, a fifth of the pairs a slight blur
  and a fifth a JPEG round trip); frame t stays the real frame.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np

from emr_infer.errors import EmrError
from emr_infer.geometry.camera import Intrinsics, backproject
from emr_infer.geometry.se3 import from_rt, se3_inverse, so3_exp
from emr_infer.synth.camera_look import CameraResponse

#: --motion name -> scale of every motion range.
MOTION_SCALES = {"slow": 0.5, "kitti": 1.0, "fast": 1.5}
#: Share of each kind of traffic among the movers.
TRAFFIC = {"oncoming": 0.4, "crossing": 0.3, "same-direction": 0.3}
#: Share of the image a mover's region may cover.
MOVER_AREA = (0.004, 0.08)
#: Depths (metres) a mover's region may lie at in frame t.
MOVER_DEPTH = (3.0, 40.0)
#: Half-width of the flood fill of log depth: a segment is within about +-6 % of its seed's depth.
SEGMENT_LOG_RANGE = 0.06
#: A point this close (metres) to the road plane belongs to the road, never to a mover.
ROAD_MARGIN = 0.3
#: Least share of its bounding box a mover's region fills.
MIN_FILL = 0.45
#: Closest a mover may come to the camera at t+1, metres (its motion is halved until it holds).
MOVER_CLEARANCE = 2.0


def check_motion(name: str) -> float:
    """The range scale of a ``--motion`` name (EmrError for an unknown one)."""
    if name not in MOTION_SCALES:
        raise EmrError(f"--motion must be one of {', '.join(MOTION_SCALES)}, got {name!r}")
    return MOTION_SCALES[name]


def rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """(3, 3) rotation: yaw about the camera's y (down) axis, pitch about x, roll about z."""
    return so3_exp(np.array([0.0, yaw, 0.0])) @ so3_exp(np.array([pitch, 0.0, 0.0])) @ so3_exp(
        np.array([0.0, 0.0, roll]))


@dataclass(frozen=True)
class EgoDraw:
    """The camera's motion t -> t+1: camera t+1's pose in camera t is (R(yaw, pitch, roll), t)."""

    forward: float
    lateral: float
    vertical: float
    yaw: float
    pitch: float
    roll: float

    @property
    def pose(self) -> np.ndarray:
        """(4, 4) camera t+1 -> camera t coordinates."""
        return from_rt(rotation(self.yaw, self.pitch, self.roll), np.array([self.lateral, self.vertical, self.forward]))

    @property
    def T_ego(self) -> np.ndarray:
        """(4, 4) camera t -> t+1 coordinates of a static point (``X2 = T_ego X1``)."""
        return se3_inverse(self.pose)


def draw_ego(rng: np.random.Generator, scale: float = 1.0) -> EgoDraw:
    """A KITTI-like camera motion (module docstring), every range times ``scale``."""
    deg = np.pi / 180.0
    return EgoDraw(
        forward=float((rng.uniform(0.3, 2.0) if rng.uniform() < 0.7 else rng.uniform(2.0, 3.0)) * scale),
        lateral=float(rng.uniform(-0.3, 0.3) * scale),
        vertical=float(np.clip(rng.normal(0.0, 0.02), -0.05, 0.05) * scale),
        yaw=float(rng.choice([-1.0, 1.0]) * 5.0 * rng.uniform() ** 2 * deg * scale),
        pitch=float(np.clip(rng.normal(0.0, 0.4), -1.5, 1.5) * deg * scale),
        roll=float(np.clip(rng.normal(0.0, 0.3), -1.0, 1.0) * deg * scale),
    )


@dataclass(frozen=True, eq=False)
class Mover:
    """One independently moving region.

    Attributes:
        mask: (H, W) its pixels in frame t.
        kind: "segment" (keeps its own depth) or "layer" (lifted to ``layer_depth``).
        traffic: "oncoming", "crossing" or "same-direction".
        layer_depth: metres (layers only; 0 for a segment).
        velocity: (3,) its translation in camera t's frame, metres a frame.
        yaw: its turn about the vertical through its centroid, radians.
        centroid: (3,) metres, camera t.
    """

    mask: np.ndarray
    kind: str
    traffic: str
    layer_depth: float
    velocity: np.ndarray
    yaw: float
    centroid: np.ndarray

    @property
    def world_motion(self) -> np.ndarray:
        """(4, 4) its motion in camera t's frame (X' = M X), before the camera moves."""
        R = so3_exp(np.array([0.0, self.yaw, 0.0]))
        return from_rt(R, self.centroid - R @ self.centroid + self.velocity)

    def record(self) -> dict[str, object]:
        """JSON-ready description (the mask as its pixel count and bounding box)."""
        rows, cols = np.nonzero(self.mask)
        return {"kind": self.kind, "traffic": self.traffic, "pixels": int(self.mask.sum()),
                "box_xyxy": [int(cols.min()), int(rows.min()), int(cols.max()), int(rows.max())],
                "layer_depth_m": round(self.layer_depth, 4), "velocity_m": [round(float(v), 4) for v in self.velocity],
                "yaw_rad": round(self.yaw, 6), "centroid_m": [round(float(v), 4) for v in self.centroid]}


def road_mask(depth: np.ndarray, K: Intrinsics, camera_height: float) -> np.ndarray:
    """(H, W) pixels whose point lies within :data:`ROAD_MARGIN` of a level road plane
    ``camera_height`` below the camera (camera y points down)."""
    y = backproject(depth, K)[..., 1]
    return np.abs(y - camera_height) < ROAD_MARGIN


def _segment(log_depth: np.ndarray, blocked: np.ndarray, seed_uv: tuple[int, int]) -> np.ndarray:
    """The connected region within :data:`SEGMENT_LOG_RANGE` of the seed's log depth, not
    crossing ``blocked`` pixels."""
    H, W = log_depth.shape
    mask = np.zeros((H + 2, W + 2), np.uint8)
    mask[1:-1, 1:-1][blocked] = 1
    flags = 4 | cv2.FLOODFILL_FIXED_RANGE | cv2.FLOODFILL_MASK_ONLY | (255 << 8)
    cv2.floodFill(log_depth.copy(), mask, seed_uv, 0, SEGMENT_LOG_RANGE, SEGMENT_LOG_RANGE, flags)
    return mask[1:-1, 1:-1] == 255


def _region_ok(region: np.ndarray, area: tuple[float, float]) -> bool:
    """A region of the allowed area share, narrower than 45 % of the image, that fills at least
    :data:`MIN_FILL` of its bounding box with a box height 0.25-2 times its width (an object's
    blob, not a band of facade or a tree line)."""
    share = region.mean()
    if not area[0] <= share <= area[1]:
        return False
    cols, rows = np.flatnonzero(region.any(0)), np.flatnonzero(region.any(1))
    width, height = cols.max() - cols.min() + 1, rows.max() - rows.min() + 1
    fill = region.sum() / (width * height)
    return width < 0.45 * region.shape[1] and fill >= MIN_FILL and 0.25 <= height / width <= 2.0


def find_segment(depth: np.ndarray, road: np.ndarray, taken: np.ndarray, rng: np.random.Generator,
                 tries: int = 12) -> np.ndarray | None:
    """A connected region at near-constant depth above the road, or None (module docstring)."""
    H, W = depth.shape
    rows = np.arange(H)[:, None]
    allowed = ~road & ~taken & (depth > MOVER_DEPTH[0]) & (depth < MOVER_DEPTH[1]) & (rows > 0.2 * H)
    candidates = np.flatnonzero(allowed)
    if len(candidates) == 0:
        return None
    log_depth = np.log(np.maximum(depth, 1e-6)).astype(np.float32)
    for _ in range(tries):
        seed = int(rng.choice(candidates))
        region = _segment(log_depth, road | taken, (seed % W, seed // W))
        region = cv2.morphologyEx(region.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)) > 0
        region &= ~taken
        if _region_ok(region, MOVER_AREA):
            return region
    return None


def find_layer(depth: np.ndarray, K: Intrinsics, taken: np.ndarray, rng: np.random.Generator,
               tries: int = 30) -> tuple[np.ndarray, float] | None:
    """An ellipse or box and the depth it is lifted to (in front of all it covers), or None."""
    H, W = depth.shape
    for _ in range(tries):
        width = rng.uniform(0.06, 0.22) * W
        height = min(width * rng.uniform(0.5, 1.1), 0.6 * H)
        cu = rng.uniform(0.08, 0.92) * W
        cv = float(np.clip(K.cy + rng.uniform(-0.05, 0.25) * H, height / 2, H - height / 2))
        mask = np.zeros((H, W), np.uint8)
        if rng.uniform() < 0.5:
            cv2.ellipse(mask, (round(cu), round(cv)), (round(width / 2), round(height / 2)), 0, 0, 360, 1, -1)
        else:
            cv2.rectangle(mask, (round(cu - width / 2), round(cv - height / 2)),
                          (round(cu + width / 2), round(cv + height / 2)), 1, -1)
        region = (mask > 0) & ~taken
        if not region.any() or not _region_ok(region, MOVER_AREA):
            continue
        nearest = float(depth[region].min())
        layer = nearest * rng.uniform(0.7, 0.95)
        if layer >= MOVER_DEPTH[0]:
            return region, min(layer, MOVER_DEPTH[1])
    return None


def _velocity(traffic: str, ego: EgoDraw, rng: np.random.Generator, scale: float) -> tuple[np.ndarray, float]:
    """(translation (3,), yaw) of a mover of ``traffic`` in camera t's frame."""
    deg = np.pi / 180.0
    if traffic == "oncoming":
        v = np.array([rng.uniform(-0.2, 0.2), 0.0, -rng.uniform(1.0, 5.0)]) * scale
        return v, float(rng.uniform(-3, 3) * deg)
    if traffic == "crossing":
        v = np.array([rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 2.0), 0.0, rng.uniform(-0.3, 0.3)]) * scale
        return v, float(rng.uniform(-5, 5) * deg)
    v = np.array([rng.uniform(-0.3, 0.3) * scale, 0.0, ego.forward + rng.uniform(-1.5, 1.5) * scale])
    return v, float(rng.uniform(-2, 2) * deg)


def _keep_clear(mover: Mover, points: np.ndarray, T_ego: np.ndarray) -> Mover:
    """``mover`` with its velocity halved (up to six times, then zero) until its points stay
    :data:`MOVER_CLEARANCE` in front of camera t+1."""
    for _ in range(7):
        M = T_ego @ mover.world_motion
        z2 = points @ M[2, :3] + M[2, 3]
        if z2.min() >= MOVER_CLEARANCE:
            return mover
        mover = Mover(mover.mask, mover.kind, mover.traffic, mover.layer_depth, mover.velocity * 0.5, mover.yaw,
                      mover.centroid)
    return Mover(mover.mask, mover.kind, mover.traffic, mover.layer_depth, np.zeros(3), 0.0, mover.centroid)


def draw_movers(depth: np.ndarray, K: Intrinsics, camera_height: float, ego: EgoDraw, count: int,
                rng: np.random.Generator, scale: float = 1.0) -> list[Mover]:
    """Up to ``count`` movers on disjoint regions of frame t (fewer where no region fits)."""
    H, W = depth.shape
    road = road_mask(depth, K, camera_height)
    taken = np.zeros((H, W), bool)
    movers: list[Mover] = []
    names, shares = list(TRAFFIC), np.array(list(TRAFFIC.values()))
    for _ in range(count):
        traffic = str(rng.choice(names, p=shares / shares.sum()))
        region = find_segment(depth, road, taken, rng) if rng.uniform() < 0.5 else None
        kind, layer = "segment", 0.0
        if region is None:
            found = find_layer(depth, K, taken, rng)
            if found is None:
                continue
            (region, layer), kind = found, "layer"
        own = np.where(region, layer if kind == "layer" else depth, 0.0)
        points = backproject(own, K)[region]
        velocity, yaw = _velocity(traffic, ego, rng, scale)
        mover = _keep_clear(Mover(region, kind, traffic, layer, velocity, yaw, points.mean(0)), points, ego.T_ego)
        movers.append(mover)
        taken |= cv2.dilate(region.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    return movers


def draw_response(rng: np.random.Generator) -> CameraResponse:
    """The mild camera response of frame t+1 (module docstring)."""
    return CameraResponse(
        exposure=float(np.exp(rng.uniform(np.log(0.97), np.log(1.03)))),
        gamma=float(rng.uniform(0.98, 1.02)),
        white_balance=tuple(float(g) for g in rng.uniform(0.985, 1.015, 3)),
        vignetting=float(rng.uniform(0.0, 0.05)),
        shot_noise=0.0,
        read_noise=float(rng.uniform(0.0, 0.006)),
        blur=float(rng.uniform(0.3, 0.6)) if rng.uniform() < 0.2 else 0.0,
        jpeg_quality=int(rng.integers(80, 96)) if rng.uniform() < 0.2 else 0,
    )


def response_record(response: CameraResponse) -> dict[str, object]:
    """JSON-ready fields of a camera response."""
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(response).items()}
