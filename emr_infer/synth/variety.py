"""The looks of ``emr synth``: ``kitti`` (KITTI's rig, today's renderer) and ``varied``, which
draws a camera, a street style, the sun and the photometric response of each drive.

Varied draws are made once per drive (a scene-flow pair, a raw drive or an odometry sequence)
from ``default_rng([seed, stream, index, VARIETY_STREAM])``; the world itself still comes from
``default_rng([seed, stream, index])`` (:mod:`.generate`). Per frame, the exposure jitter of
camera c (0 left, 1 right) comes from ``default_rng([seed, stream, index, EXPOSURE_STREAM,
frame, c])`` and its sensor noise from ``default_rng([seed, stream, index, NOISE_STREAM,
frame, c])``. All ranges live here:

- camera: a profile (KITTI 0.4, nuScenes front 0.3, dashcam 0.3, see :data:`PROFILES`) gives
  ranges of fx / W, the principal point, the camera height, pitch and roll; fy / fx in
  :data:`ASPECT`. The right camera shares the left's lens and sits KITTI's baseline to its right.
- street (:func:`draw_street`): road width, parked-car and lane-traffic density, pedestrians, and
  the textures of the real crops of every source (:data:`VARIED_TEXTURES`).
- sun: with probability 0.3 low and ahead (glare drives), else anywhere 15-70 degrees up.
- photometry (:func:`draw_responses`): one rig-level draw plus small per-camera offsets.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from emr_infer.errors import EmrError
from emr_infer.geometry.se3 import so3_exp
from emr_infer.synth.camera_look import CameraResponse, develop, glare
from emr_infer.synth.sample import SynthSample
from emr_infer.synth.street import StreetStyle
from emr_infer.synth.trajectory import CAMERA_HEIGHT
from emr_infer.synth.world import Lens, World

LOOKS = ("kitti", "varied")
VARIETY_STREAM, NOISE_STREAM, EXPOSURE_STREAM = 1, 2, 3
#: Range of fy / fx of every profile.
ASPECT = (0.995, 1.005)
#: Largest angle (degrees) between the optical axis and the sun at which glare shows.
GLARE_FIELD = 45.0


@dataclass(frozen=True)
class CameraProfile:
    """Ranges (low, high) of a kind of camera: ``focal`` fx / W, principal point ``centre_u``,
    ``centre_v`` (fractions of W and H), ``height`` above the road (metres), ``pitch``
    (degrees, positive looks down) and ``roll`` (degrees about the optical axis)."""

    name: str
    focal: tuple[float, float]
    centre_u: tuple[float, float]
    centre_v: tuple[float, float]
    height: tuple[float, float]
    pitch: tuple[float, float]
    roll: tuple[float, float]


#: KITTI (fx 721.5 at 1242x375 = 0.581 W, c = (0.491 W, 0.461 H), 1.65 m), nuScenes front
#: (fx about 1266 at 1600x900 = 0.79 W, c about (0.51 W, 0.535 H), about 1.5 m) and a wide dashcam.
PROFILES = (
    CameraProfile("kitti", (0.56, 0.60), (0.48, 0.50), (0.44, 0.48), (1.55, 1.75), (-1.5, 1.5), (-0.8, 0.8)),
    CameraProfile("nuscenes", (0.77, 0.81), (0.50, 0.52), (0.52, 0.55), (1.45, 1.60), (-1.5, 1.5), (-1.0, 1.0)),
    CameraProfile("dashcam", (0.50, 0.60), (0.47, 0.53), (0.45, 0.55), (1.20, 1.40), (-2.0, 4.0), (-2.0, 2.0)),
)
PROFILE_WEIGHTS = (0.4, 0.3, 0.3)
#: Real crops of every source (nuScenes, KITTI raw, Udacity, YouTube), used by the varied look only.
VARIED_TEXTURES = {
    "facades": ("nusc_facade_brick", "nusc_facade_metal", "nusc_warehouse", "nusc_container",
                "kitti_facade_yellow", "kitti_facade_row", "kitti_facade_stone", "youtube_facade_brick"),
    "roads": ("asphalt", "nusc_asphalt", "udacity_asphalt"),
    "sidewalks": ("youtube_bike_lane", "grass", "kitti_lawn", "udacity_dry_grass"),
    "hedges": ("hedge", "kitti_shrubs"),
    "foliage": ("nusc_foliage", "kitti_canopy", "udacity_tree", "youtube_canopy"),
}


@dataclass(frozen=True)
class Mount:
    """Where the left camera sits: ``height`` above the road (metres), ``pitch`` (radians,
    positive looks down) and ``roll`` (radians, right-handed about the optical axis)."""

    height: float
    pitch: float
    roll: float

    def apply(self, camera_poses: np.ndarray) -> np.ndarray:
        """(F, 4, 4) camera -> world poses of a KITTI-height rig moved to this mount."""
        mount = so3_exp(np.array([-self.pitch, 0.0, 0.0])) @ so3_exp(np.array([0.0, 0.0, self.roll]))
        poses = np.array(camera_poses, np.float64)
        poses[:, :3, :3] = poses[:, :3, :3] @ mount
        poses[:, 1, 3] += CAMERA_HEIGHT - self.height
        return poses


@dataclass(frozen=True)
class ExposureDrift:
    """Per-frame exposure factor ``exp(slow + fast + jitter)``: two sines (amplitudes in log
    exposure, periods in frames, phases in radians) shared by both cameras, and a per-camera
    Gaussian jitter of standard deviation ``jitter``."""

    slow: tuple[float, float, float]
    fast: tuple[float, float, float]
    jitter: float

    def shared(self, frame: int) -> float:
        """The log exposure shared by both cameras at ``frame``."""
        return sum(a * np.sin(2 * np.pi * frame / period + phase) for a, period, phase in (self.slow, self.fast))


@dataclass(frozen=True)
class Variety:
    """Everything the varied look draws for one drive (see the module docstring).

    Attributes:
        key: (seed, stream, index) of the drive; profile: name of the camera profile.
        lens, mount: the camera; street: the street style.
        sun: (elevation, azimuth) radians; azimuth 0 looks along the road (+z), pi / 2 to +x.
        left, right: photometric responses; drift: exposure drift.
        glare: (strength, radius as a fraction of the diagonal); strength 0 on most drives.
    """

    key: tuple[int, int, int]
    profile: str
    lens: Lens
    mount: Mount
    street: StreetStyle
    sun: tuple[float, float]
    left: CameraResponse
    right: CameraResponse
    drift: ExposureDrift
    glare: tuple[float, float]

    @property
    def light(self) -> np.ndarray:
        """(3,) unit vector towards the sun, world frame (y down)."""
        elevation, azimuth = self.sun
        return np.array([np.cos(elevation) * np.sin(azimuth), -np.sin(elevation), np.cos(elevation) * np.cos(azimuth)])

    def rng(self, stream: int, frame: int, camera: str) -> np.random.Generator:
        """The generator of one per-frame draw of ``camera`` ("left"/"right")."""
        return np.random.default_rng([*self.key, stream, frame, ("left", "right").index(camera)])

    def exposure(self, frame: int, camera: str) -> float:
        """Per-frame exposure factor of ``camera`` (on top of its response's exposure)."""
        jitter = self.drift.jitter * self.rng(EXPOSURE_STREAM, frame, camera).standard_normal()
        return float(np.exp(self.drift.shared(frame) + jitter))


def check_look(look: str) -> str:
    """Validate a look name (EmrError naming the choices otherwise)."""
    if look not in LOOKS:
        raise EmrError(f"--look must be one of {', '.join(LOOKS)}, got {look!r}")
    return look


def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(rng.uniform(*bounds))


def _log_uniform(rng: np.random.Generator, low: float, high: float) -> float:
    return float(np.exp(rng.uniform(np.log(low), np.log(high))))


def draw_camera(rng: np.random.Generator) -> tuple[str, Lens, Mount]:
    """A camera profile's name, a lens and a mount drawn in its ranges."""
    p = PROFILES[rng.choice(len(PROFILES), p=PROFILE_WEIGHTS)]
    lens = Lens(_uniform(rng, p.focal), _uniform(rng, ASPECT), _uniform(rng, p.centre_u), _uniform(rng, p.centre_v))
    mount = Mount(_uniform(rng, p.height), float(np.radians(_uniform(rng, p.pitch))),
                  float(np.radians(_uniform(rng, p.roll))))
    return p.name, lens, mount


def varied_palette() -> dict[str, tuple[str, ...]]:
    """Texture names of the varied look's streets: the kitti look's plus :data:`VARIED_TEXTURES`."""
    base = StreetStyle()
    return {k: tuple(dict.fromkeys(getattr(base, k) + v)) for k, v in VARIED_TEXTURES.items()}


def draw_street(rng: np.random.Generator) -> StreetStyle:
    """Road half width x 0.9-1.35, parked share 0.2-0.95, lane gaps x 0.5-2 (log-uniform),
    0-6 pedestrians per 100 m, textures of :func:`varied_palette`."""
    return StreetStyle(**varied_palette(), width_scale=_uniform(rng, (0.9, 1.35)), parked=_uniform(rng, (0.2, 0.95)),
                       traffic_gap=_log_uniform(rng, 0.5, 2.0), pedestrians=_uniform(rng, (0.0, 6.0)))


def draw_sun(rng: np.random.Generator) -> tuple[tuple[float, float], tuple[float, float]]:
    """Sun (elevation, azimuth) and glare (strength, radius): 30 % of drives face a low sun
    (6-20 degrees up, within 35 degrees of the road ahead) with glare 0.25-0.8 of radius 0.15-0.35
    diagonals; the others have the sun 15-70 degrees up anywhere and no glare."""
    if rng.random() < 0.3:
        sun = (float(np.radians(rng.uniform(6, 20))), float(np.radians(rng.uniform(-35, 35))))
        return sun, (_uniform(rng, (0.25, 0.8)), _uniform(rng, (0.15, 0.35)))
    return (float(np.radians(rng.uniform(15, 70))), _uniform(rng, (0, 2 * np.pi))), (0.0, 0.0)


def draw_responses(rng: np.random.Generator) -> tuple[CameraResponse, CameraResponse]:
    """Left and right responses: a rig draw (exposure 0.7-1.35 log-uniform, gamma 0.8-1.25, red
    and blue gains 0.88-1.12, vignetting 0-0.45, shot noise 1/20000-1/1500 log-uniform, read noise
    0.001-0.006, blur 0-0.8 px, JPEG quality 70-96 on 75 % of drives), then per camera exposure
    x 0.96-1.04, gamma +-0.03, gains x 0.98-1.02, vignetting +-0.04, noise x 0.9-1.1, blur +-0.1."""
    rig = CameraResponse(
        exposure=_log_uniform(rng, 0.7, 1.35), gamma=_uniform(rng, (0.8, 1.25)),
        white_balance=(_uniform(rng, (0.88, 1.12)), 1.0, _uniform(rng, (0.88, 1.12))),
        vignetting=_uniform(rng, (0.0, 0.45)), shot_noise=_log_uniform(rng, 1 / 20000, 1 / 1500),
        read_noise=_uniform(rng, (0.001, 0.006)), blur=_uniform(rng, (0.0, 0.8)),
        jpeg_quality=int(rng.integers(70, 97)) if rng.random() < 0.75 else 0)

    def camera() -> CameraResponse:
        gains = np.asarray(rig.white_balance) * rng.uniform(0.98, 1.02, 3)
        return dataclasses.replace(
            rig, exposure=rig.exposure * _uniform(rng, (0.96, 1.04)),
            gamma=rig.gamma + _uniform(rng, (-0.03, 0.03)), white_balance=tuple(float(g) for g in gains),
            vignetting=max(0.0, rig.vignetting + _uniform(rng, (-0.04, 0.04))),
            shot_noise=rig.shot_noise * _uniform(rng, (0.9, 1.1)),
            read_noise=rig.read_noise * _uniform(rng, (0.9, 1.1)), blur=max(0.0, rig.blur + _uniform(rng, (-0.1, 0.1))))

    left = camera()
    return left, camera()


def draw_drift(rng: np.random.Generator) -> ExposureDrift:
    """Slow drift up to +-8 % over 20-80 frames, fast flicker up to +-3 % over 3-12 frames, jitter 0-1.5 %."""
    def sine(amplitude: float, periods: tuple[float, float]) -> tuple[float, float, float]:
        return _uniform(rng, (0.0, amplitude)), _uniform(rng, periods), _uniform(rng, (0.0, 2 * np.pi))
    return ExposureDrift(sine(0.08, (20, 80)), sine(0.03, (3, 12)), _uniform(rng, (0.0, 0.015)))


def draw_variety(seed: int, stream: int, index: int) -> Variety:
    """The varied look's draws for drive ``index`` of a seed's ``stream`` (module docstring)."""
    rng = np.random.default_rng([seed, stream, index, VARIETY_STREAM])
    profile, lens, mount = draw_camera(rng)
    street = draw_street(rng)
    sun, glare_params = draw_sun(rng)
    left, right = draw_responses(rng)
    return Variety((seed, stream, index), profile, lens, mount, street, sun, left, right, draw_drift(rng), glare_params)


def sun_glare(variety: Variety, world: World, frame: int, camera: str,
              size_wh: tuple[int, int]) -> tuple[tuple[float, float], float]:
    """Pixel (u, v) of the sun in ``camera`` at ``frame`` (possibly outside the image) and the
    glare strength there: ``strength * (1 - angle / GLARE_FIELD)**2`` for the angle between the
    optical axis and the sun, 0 beyond the field or behind the camera."""
    strength, _ = variety.glare
    d = world.camera_pose(frame, camera)[:3, :3].T @ variety.light
    if strength <= 0 or d[2] <= 0:
        return (0.0, 0.0), 0.0
    K = world.intrinsics(size_wh)
    uv = (float(K.fx * d[0] / d[2] + K.cx), float(K.fy * d[1] / d[2] + K.cy))
    angle = np.degrees(np.arccos(np.clip(d[2] / np.linalg.norm(d), -1, 1)))
    return uv, float(strength * max(0.0, 1 - angle / GLARE_FIELD) ** 2)


def develop_frame(variety: Variety, world: World, frame: int, camera: str, image: np.ndarray) -> np.ndarray:
    """The (H, W, 3) uint8 image ``camera`` records of its render at ``frame`` (exposure drift,
    glare from the world's sun, noise; see :func:`emr_infer.synth.camera_look.develop`)."""
    H, W = image.shape[:2]
    uv, strength = sun_glare(variety, world, frame, camera, (W, H))
    glare_map = glare((W, H), uv, strength, variety.glare[1]) if strength > 0 else None
    response = variety.left if camera == "left" else variety.right
    return develop(image, response, variety.rng(NOISE_STREAM, frame, camera),
                   exposure=variety.exposure(frame, camera), glare_map=glare_map)


def develop_sample(variety: Variety, world: World, sample: SynthSample) -> SynthSample:
    """``sample`` with its four images developed; the ground truth is the same object."""
    t, images = sample.frame, {}
    for name, frame, camera in (("left1", t, "left"), ("right1", t, "right"), ("left2", t + 1, "left"),
                                ("right2", t + 1, "right")):
        images[name] = develop_frame(variety, world, frame, camera, getattr(sample, name))
    return dataclasses.replace(sample, **images)


def variety_record(variety: Variety, world: World, size_wh: tuple[int, int]) -> dict:
    """Every drawn parameter of a drive and, per frame and camera, the exposure drift factor (on
    top of the response's exposure) and the glare strength and sun pixel, for the tree's JSON.
    The street's texture names (the same for every drive) are left to :func:`varied_palette`."""
    K = world.intrinsics(size_wh)
    frames = []
    for k in range(world.frames):
        per_camera = {}
        for camera in ("left", "right"):
            uv, strength = sun_glare(variety, world, k, camera, size_wh)
            per_camera[camera] = {"exposure_drift": variety.exposure(k, camera), "glare": strength,
                                  "sun_uv": list(uv) if strength > 0 else None}
        frames.append({"frame": k, **per_camera})
    palette = varied_palette()
    return {
        "rng_key": list(variety.key),
        "profile": variety.profile,
        "intrinsics": {"fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy},
        "lens": dataclasses.asdict(variety.lens),
        "mount": {"height_m": variety.mount.height, "pitch_deg": float(np.degrees(variety.mount.pitch)),
                  "roll_deg": float(np.degrees(variety.mount.roll))},
        "baseline_m": world.baseline,
        "street": {k: v for k, v in dataclasses.asdict(variety.street).items() if k not in palette},
        "sun": {"elevation_deg": float(np.degrees(variety.sun[0])), "azimuth_deg": float(np.degrees(variety.sun[1]))},
        "glare": {"strength": variety.glare[0], "radius": variety.glare[1]},
        "left": dataclasses.asdict(variety.left),
        "right": dataclasses.asdict(variety.right),
        "exposure_drift": dataclasses.asdict(variety.drift),
        "frames": frames,
    }
