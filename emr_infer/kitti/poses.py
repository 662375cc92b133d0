"""KITTI odometry pose files.

One line per frame: the 12 numbers of the row-major 3x4 camera-to-world matrix ``[R | t]``
(points in camera-0 coordinates of frame i -> frame-0 coordinates); ``[0 0 0 1]`` is implied.
Like kitti-odom-eval, lines of 13 numbers are also read, the first being the frame index.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from emr_infer.errors import EmrError
from emr_infer.atomic import atomic_write_text


#: How far ``R^T R`` of a pose may be from the identity (largest element), and the largest
#: coordinate of a position, metres: a pose beyond either is not a camera pose.
ROTATION_TOLERANCE = 1e-3
MAX_POSITION = 1e7


def _parse_rows(path: Path) -> tuple[np.ndarray, list[int]]:
    """The rows of numbers of a pose file and the line number of each."""
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise EmrError(f"cannot read pose file {path}: {getattr(err, 'strerror', None) or err}") from err
    rows, numbers = [], []
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            row = [float(x) for x in line.split()]
        except ValueError:
            raise EmrError(f"pose file {path}, line {number}: not a list of numbers") from None
        if len(row) not in (12, 13) or (rows and len(row) != len(rows[0])):
            expected = len(rows[0]) if rows else "12 or 13"
            raise EmrError(f"pose file {path}, line {number}: {len(row)} numbers, expected {expected}")
        rows.append(row)
        numbers.append(number)
    if not rows:
        raise EmrError(f"pose file {path} has no poses")
    return np.array(rows, dtype=np.float64), numbers


def _check_poses(path: Path, poses: np.ndarray, numbers: list[int]) -> None:
    """EmrError naming the first line whose 3x4 is not a rigid transform: a value that is not
    finite, a position beyond :data:`MAX_POSITION`, or a rotation part that is not a rotation
    (``R^T R`` off the identity by more than :data:`ROTATION_TOLERANCE`, or ``det R < 0``)."""
    R, t = poses[:, :3, :3], poses[:, :3, 3]
    with np.errstate(over="ignore", invalid="ignore"):
        finite = np.isfinite(poses).all(axis=(1, 2)) & (np.abs(t) <= MAX_POSITION).all(axis=1)
        gram = np.where(finite[:, None, None], np.einsum("nji,njk->nik", R, R), np.inf)
        orthonormal = np.abs(gram - np.eye(3)).max(axis=(1, 2)) <= ROTATION_TOLERANCE
    bad = np.flatnonzero(~(finite & orthonormal & (np.linalg.det(np.where(finite[:, None, None], R, 0)) > 0)))
    if bad.size:
        k = int(bad[0])
        why = (f"a value that is not finite or a position beyond {MAX_POSITION:g} m" if not finite[k]
               else "a 3x3 part that is not a rotation")
        raise EmrError(f"pose file {path}, line {numbers[k]}: not a camera pose ({why})")


def read_poses_indexed(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a pose file of 12-number lines, or 13-number lines with the frame index first.

    Returns:
        indices (N,) int64 frame indices (0..N-1 for 12-number lines) and poses (N, 4, 4)
        float64 camera-to-world.

    Raises:
        EmrError: missing file, a non-numeric line, a line of the wrong length, no poses, a
            line that is not a camera pose (:func:`_check_poses`), or a 13-number file whose
            indices are not integers or repeat.
    """
    p = Path(path)
    rows, numbers = _parse_rows(p)
    if rows.shape[1] == 13:
        if not np.all(rows[:, 0] == np.round(rows[:, 0])) or np.any(rows[:, 0] < 0):
            raise EmrError(f"pose file {p}: the first of 13 columns must be a frame index")
        indices = rows[:, 0].astype(np.int64)
        if np.unique(indices).size != indices.size:
            raise EmrError(f"pose file {p}: a frame index appears twice")
        rows = rows[:, 1:]
    else:
        indices = np.arange(rows.shape[0], dtype=np.int64)
    poses = np.tile(np.eye(4), (rows.shape[0], 1, 1))
    poses[:, :3, :] = rows.reshape(-1, 3, 4)
    _check_poses(p, poses, numbers)
    return indices, poses


def read_poses(path: str | os.PathLike) -> np.ndarray:
    """Read a pose file (12 or 13 columns, see :func:`read_poses_indexed`): (N, 4, 4) float64."""
    return read_poses_indexed(path)[1]


def read_poses_for_count(path: str | os.PathLike, count: int) -> np.ndarray:
    """Read a pose file that must hold exactly the frames 0..count-1 (the devkit's rule).

    13-column files are put in frame order. Used to read a prediction against a GT of
    ``count`` poses.

    Returns:
        (count, 4, 4) float64 camera-to-world poses.

    Raises:
        EmrError: the file has another number of poses, or frames missing.
    """
    indices, poses = read_poses_indexed(path)
    if indices.size != count or not np.array_equal(np.sort(indices), np.arange(count)):
        raise EmrError(
            f"pose file {path} has {indices.size} poses (frames {indices.min()}..{indices.max()}); "
            f"the ground truth has {count} (frames 0..{count - 1})"
        )
    return poses[np.argsort(indices)]


def write_poses(path: str | os.PathLike, poses: np.ndarray) -> Path:
    """Write (N, 4, 4) or (N, 3, 4) camera-to-world poses as a 12-column KITTI file (atomically)."""
    array = np.asarray(poses, dtype=np.float64)
    if array.ndim != 3 or array.shape[1:] not in ((4, 4), (3, 4)):
        raise ValueError(f"poses must be (N, 4, 4) or (N, 3, 4), got shape {array.shape}")
    rows = array[:, :3, :].reshape(-1, 12)
    text = "".join(" ".join(f"{v:.12e}" for v in row) + "\n" for row in rows)
    return atomic_write_text(path, text)
