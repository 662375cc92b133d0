"""The camera's height above the road that a depth map gives, for metric scale from a known rig.

A monocular depth network's scale on frames unlike its training frames is the least reliable
thing it predicts. A camera mounted at a known height over a road (KITTI's: 1.65 m) fixes it:
a road point at image row v with depth Z lies ``Y = (v - cy) Z / fy`` below the camera (camera Y
points down), and for a level camera over a flat road Y is the camera height. The estimate is
the training term's (``models_src.losses.height``; a test holds the two to each other): over
the bottom ``rows`` fraction of the rows and the middle ``cols`` fraction of the
columns, the pixels below the principal point with a positive finite depth, the mean of the
middle half of the sorted ``log Y`` (a car or kerb in the region moves it little), exponentiated.
"""

from __future__ import annotations

import numpy as np

from emr_infer.errors import EmrError
from emr_infer.geometry.camera import Intrinsics

#: The region: the bottom 1/8 of the rows and the middle half of the columns (the training term's).
ROWS = 0.125
COLS = 0.5
#: Fraction of the sorted log-heights dropped at each end.
TRIM = 0.25


def road_log_heights(depth: np.ndarray, intrinsics: Intrinsics, rows: float = ROWS,
                     cols: float = COLS) -> np.ndarray:
    """``log Y`` (metres) of the region's usable pixels, a flat array.

    Args:
        depth: (H, W) metres; pixels with a non-positive or non-finite depth are left out.
        intrinsics: of the depth map's image.
    """
    height, width = depth.shape
    r0 = height - max(1, round(rows * height))
    c_count = max(1, round(cols * width))
    c0 = (width - c_count) // 2
    patch = np.asarray(depth[r0:, c0:c0 + c_count], np.float64)
    below = np.arange(r0, height, dtype=np.float64)[:, None] - intrinsics.cy
    y = below * patch / intrinsics.fy
    usable = (below > 0) & np.isfinite(patch) & (patch > 0)
    return np.log(np.maximum(y[usable], 1e-6))


def trimmed_mean(values: np.ndarray, trim: float = TRIM) -> float:
    """Mean of the sorted ``values`` from rank ``floor(trim n)`` to ``n - floor(trim n)``
    (at least one value); NaN for none."""
    ordered = np.sort(np.asarray(values, np.float64).ravel())
    count = len(ordered)
    if count == 0:
        return float("nan")
    low = int(np.floor(trim * count))
    high = max(count - low, low + 1)
    return float(ordered[low:high].mean())


def road_height(depth: np.ndarray, intrinsics: Intrinsics, rows: float = ROWS, cols: float = COLS,
                trim: float = TRIM) -> float:
    """The camera's height above the road, metres, from depth (H, W) metres (module docstring).

    Raises:
        EmrError: the region has no usable pixel (the principal point below it, or no positive
            finite depth there).
    """
    log_y = road_log_heights(depth, intrinsics, rows, cols)
    if len(log_y) == 0:
        raise EmrError(f"cannot place the road: no pixel of the bottom {rows:g} of the rows lies below the "
                       f"principal point (cy = {intrinsics.cy:g}) with a positive depth")
    return float(np.exp(trimmed_mean(log_y, trim)))
