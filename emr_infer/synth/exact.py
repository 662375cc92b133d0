"""The exact floating-point ground truth of a synthetic sample, as a byte-reproducible ``.npz``.

``numpy.savez`` stamps the current time into the zip entries; this writer uses a fixed stamp
and a fixed entry order, so the same sample always gives the same bytes.

Keys (maps are (H, W, ...) float32 unless said; masks bool):
``depth1``, ``depth2`` (the t+1 left depth map), ``depth2_registered`` (t+1 depth of the point
seen at each t pixel), ``flow`` (H, W, 2), ``scene_flow`` (H, W, 3),
``valid``, ``noc_disp0``, ``noc_flow``, ``noc_disp1``, ``obj_map`` (int32), ``T_ego`` (4, 4)
float64, ``object_ids`` (N,) int64, ``object_motions`` (N, 4, 4) float64, ``intrinsics``
[fx, fy, cx, cy] float64, ``baseline`` () float64. The disparities are ``fx * baseline / depth``
(0 where the depth is 0). Each map is float32 (about 10 MB a 1242x375 sample).
"""

from __future__ import annotations

import io
import os
import zipfile
from pathlib import Path

import numpy as np

from emr_infer.errors import EmrError
from emr_infer.atomic import atomic_write_bytes
from emr_infer.synth.sample import SynthSample

_STAMP = (1980, 1, 1, 0, 0, 0)
_MAPS = ("depth1", "depth2", "depth2_registered", "flow", "scene_flow")
_MASKS = ("valid", "noc_disp0", "noc_flow", "noc_disp1")


def exact_arrays(sample: SynthSample) -> dict[str, np.ndarray]:
    """The arrays of the side file of ``sample`` (see the module docstring)."""
    arrays = {name: np.asarray(getattr(sample, name), np.float32) for name in _MAPS}
    arrays.update({name: np.asarray(getattr(sample, name), bool) for name in _MASKS})
    arrays["obj_map"] = np.asarray(sample.obj_map, np.int32)
    arrays["T_ego"] = np.asarray(sample.T_ego, np.float64)
    arrays["object_ids"] = np.asarray(sample.object_ids, np.int64)
    arrays["object_motions"] = np.asarray(sample.object_motions, np.float64).reshape(-1, 4, 4)
    arrays["intrinsics"] = sample.K.as_array()
    arrays["baseline"] = np.array(sample.baseline, np.float64)
    return arrays


def write_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray], store_floats: bool = False) -> Path:
    """Write arrays as a compressed ``.npz`` whose bytes depend only on the arrays (atomically).

    ``store_floats`` stores the float arrays uncompressed (deflate shrinks float32 maps by
    10-20 % at the cost of most of the writing time) and compresses the rest.
    """
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, array in arrays.items():
            entry = zipfile.ZipInfo(f"{name}.npy", date_time=_STAMP)
            stored = store_floats and np.issubdtype(array.dtype, np.floating) and array.size > 64
            entry.compress_type = zipfile.ZIP_STORED if stored else zipfile.ZIP_DEFLATED
            data = io.BytesIO()
            np.lib.format.write_array(data, np.ascontiguousarray(array), allow_pickle=False)
            archive.writestr(entry, data.getvalue(), compresslevel=1)
    return atomic_write_bytes(path, buffer.getvalue())


def write_exact(path: str | os.PathLike, sample: SynthSample) -> Path:
    """Write the exact ground truth of ``sample`` to ``path``."""
    return write_npz(path, exact_arrays(sample))


def read_exact(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a side file written by :func:`write_exact`: key -> array.

    Raises:
        EmrError: the file is missing or not such an archive.
    """
    p = Path(path)
    if not p.is_file():
        raise EmrError(f"exact ground-truth file not found: {p}")
    try:
        with np.load(p, allow_pickle=False) as archive:
            arrays = {name: archive[name] for name in archive.files}
    except (OSError, ValueError, zipfile.BadZipFile) as err:
        raise EmrError(f"cannot read exact ground-truth file {p}: {err}") from err
    missing = [k for k in _MAPS + _MASKS + ("T_ego", "intrinsics") if k not in arrays]
    if missing:
        raise EmrError(f"exact ground-truth file {p} lacks {', '.join(missing)}")
    return arrays
