"""Random ego trajectories of the rig: lane keeping along the road with speed changes and stops.

Road frame: x right, y down, z along the road; the camera centre rides at y = 0 (the road
surface lies at y = CAMERA_HEIGHT). Speeds are in metres per frame (10 Hz: 1 m/frame = 36 km/h).
"""

from __future__ import annotations

import numpy as np

from emr_infer.errors import EmrError
from emr_infer.geometry.se3 import from_rt, so3_exp

#: Height of the left camera above the road, metres (KITTI: 1.65).
CAMERA_HEIGHT = 1.65
#: Range of cruising speeds, metres per frame.
SPEED_RANGE = (0.3, 1.5)
#: Largest change of speed between frames (about 3 m/s^2 at 10 Hz).
MAX_ACCEL = 0.03


def check_speed_range(speed_range: tuple[float, float]) -> tuple[float, float]:
    """``speed_range`` as two floats 0 <= low <= high (metres per frame), or EmrError."""
    low, high = (float(v) for v in speed_range)
    if not 0.0 <= low <= high or not np.isfinite(high):
        raise EmrError(f"an ego speed range needs 0 <= low <= high metres per frame, got {speed_range!r}")
    return low, high


def speed_profile(rng: np.random.Generator, frames: int,
                  speed_range: tuple[float, float] = SPEED_RANGE) -> np.ndarray:
    """(F,) speeds in metres per frame: cruising targets drawn from ``speed_range``, smooth
    changes and occasional stops. The default range draws exactly what it always drew."""
    speed = np.empty(frames)
    v = 0.0 if rng.random() < 0.08 else rng.uniform(*speed_range)
    target = v
    stop_left = 0
    for k in range(frames):
        if stop_left > 0:
            stop_left -= 1
            target = 0.0
        elif rng.random() < 0.03:
            target = rng.uniform(*speed_range)
        elif rng.random() < 0.006:
            stop_left = int(rng.integers(5, 30))
        v += float(np.clip(target - v, -MAX_ACCEL, MAX_ACCEL))
        speed[k] = max(v, 0.0)
    return speed


def ego_trajectory(rng: np.random.Generator, frames: int, lane_x: float,
                   speed_range: tuple[float, float] = SPEED_RANGE) -> np.ndarray:
    """Left-camera poses (F, 4, 4) camera -> road frame, keeping the lane centred at ``lane_x``,
    at speeds of :func:`speed_profile` over ``speed_range``.

    Yaw follows a damped lane-keeping controller with noise (a few tenths of a degree a
    frame); pitch and roll are small oscillations. Frame 0 starts near z = 0.
    """
    speed = speed_profile(rng, frames, speed_range)
    x = lane_x + rng.uniform(-0.3, 0.3)
    z, yaw = 0.0, rng.uniform(-0.03, 0.03)
    pitch_phase, roll_phase = rng.uniform(0, 2 * np.pi, 2)
    pitch_amp, pitch_period = rng.uniform(0.002, 0.012), rng.uniform(15, 60)
    poses = np.empty((frames, 4, 4))
    for k in range(frames):
        pitch = pitch_amp * np.sin(2 * np.pi * k / pitch_period + pitch_phase)
        roll = 0.003 * np.sin(2 * np.pi * k / 37.0 + roll_phase)
        R = so3_exp(np.array([0.0, yaw, 0.0])) @ so3_exp(np.array([pitch, 0.0, 0.0])) @ \
            so3_exp(np.array([0.0, 0.0, roll]))
        poses[k] = from_rt(R, np.array([x, 0.004 * np.sin(k / 3.0), z]))
        v = speed[k]
        x += v * np.sin(yaw)
        z += v * np.cos(yaw)
        steer = -0.02 * (x - lane_x) - 0.15 * yaw + rng.normal(0, 0.002)
        yaw += float(np.clip(steer, -0.01, 0.01)) * min(1.0, v / 0.3 + 0.2)
    return poses
