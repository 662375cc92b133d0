"""Depth-map archives in the layout of monodepth2's ``gt_depths.npz``.

One ``.npz`` with key ``data``: either an (N, H, W) array, or, when the maps differ in size
(the Eigen test split has four image sizes), a 1-D object array of N (H, W) arrays. Maps are
depths in metres, in split order; 0 marks a pixel without GT.
"""

from __future__ import annotations

import io
import os
import pickle
import zipfile
from pathlib import Path

import numpy as np

from emr_infer.errors import EmrError
from emr_infer.atomic import atomic_write_bytes


#: The only globals a pickled object array of arrays needs (numpy 1.x and 2.x module names).
_ARRAY_GLOBALS = {("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
                  ("numpy", "ndarray"), ("numpy", "dtype")}


class _ArrayUnpickler(pickle.Unpickler):
    """An unpickler that rebuilds numpy arrays and refuses every other global."""

    def find_class(self, module: str, name: str):
        if (module, name) not in _ARRAY_GLOBALS:
            raise pickle.UnpicklingError(f"it holds a pickle that calls {module}.{name}; only "
                                         f"numpy arrays are read")
        return super().find_class(module, name)


def _read_npy(stream: io.BytesIO) -> np.ndarray:
    """One ``.npy``: plain arrays without pickle, object arrays with :class:`_ArrayUnpickler`."""
    version = np.lib.format.read_magic(stream)
    reader = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
    shape, _, dtype = reader(stream)
    if not dtype.hasobject:
        stream.seek(0)
        return np.lib.format.read_array(stream, allow_pickle=False)
    array = _ArrayUnpickler(stream).load()
    if not isinstance(array, np.ndarray) or array.shape != shape:
        raise ValueError(f"its object array does not match its header (shape {shape})")
    if not all(isinstance(m, np.ndarray) and m.dtype.kind in "fiu" for m in array.ravel()):
        raise ValueError("its object array holds something other than numeric arrays")
    return array


def save_depth_npz(path: str | os.PathLike, depths: list[np.ndarray]) -> Path:
    """Write depth maps (each (H, W), metres) as ``data`` of a compressed ``.npz`` (atomically)."""
    maps = [np.asarray(d, dtype=np.float32) for d in depths]
    if any(m.ndim != 2 for m in maps):
        raise ValueError("every depth map must be (H, W)")
    if len({m.shape for m in maps}) <= 1:
        data = np.stack(maps) if maps else np.zeros((0, 0, 0), np.float32)
    else:
        data = np.empty(len(maps), dtype=object)
        data[:] = maps
    buffer = io.BytesIO()
    np.savez_compressed(buffer, data=data)
    return atomic_write_bytes(path, buffer.getvalue())


def load_depth_npz(path: str | os.PathLike) -> list[np.ndarray]:
    """Read the depth maps of a ``gt_depths.npz``-style file: N float32 (H, W) arrays, metres.

    Object arrays (maps of several sizes) are stored with pickle, as monodepth2 writes them.
    They are read with :class:`_ArrayUnpickler`, which rebuilds numpy arrays and nothing else:
    a pickle that names any other callable (the way a crafted file runs code) is refused.

    Raises:
        EmrError: the file is missing, not an ``.npz``, has no ``data``, holds a pickle of
            anything but arrays, or holds no (H, W) maps.
    """
    p = Path(path)
    if not p.is_file():
        raise EmrError(f"depth archive not found: {p}")
    if not zipfile.is_zipfile(p):  # np.load would otherwise try the file as a pickle
        raise EmrError(f"cannot read depth archive {p}: not an .npz file")
    try:
        with zipfile.ZipFile(p) as archive:
            names = [n[:-4] for n in archive.namelist() if n.endswith(".npy")]
            if "data" not in names:
                raise EmrError(f"{p} has no array 'data' (keys: {', '.join(names) or 'none'})")
            with archive.open("data.npy") as entry:
                data = _read_npy(io.BytesIO(entry.read()))
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, pickle.UnpicklingError) as err:
        raise EmrError(f"cannot read depth archive {p}: {err}") from err
    maps = [np.asarray(m, dtype=np.float32) for m in data] if data.ndim in (1, 3) else []
    if not maps or any(m.ndim != 2 for m in maps):
        raise EmrError(f"{p}: 'data' must hold (H, W) depth maps, got shape {data.shape}")
    return maps
