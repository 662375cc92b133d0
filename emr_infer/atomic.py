"""Atomic file writes: a reader never sees a half-written output.

The bytes go to a temporary file in the destination folder, which then replaces the
destination with :func:`os.replace` (atomic on POSIX and Windows within one file system).
The file gets the mode a plain ``open(path, "w")`` would give it, ``0666`` less the umask
(0644 under the usual 022), not the 0600 of the temporary file it was written as.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from emr_infer.errors import EmrError


def _umask() -> int:
    """The process's umask, read without changing it where the system says it (Linux)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    current = os.umask(0o022)  # elsewhere: set and restore (not thread-safe, but brief)
    os.umask(current)
    return current


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically, creating missing parent folders.

    Args:
        path: destination file.
        data: the complete file content.

    Returns:
        The destination as a :class:`~pathlib.Path`.

    Raises:
        EmrError: the folder cannot be created or written.
    """
    dest = Path(path)
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=dest.parent, prefix=f".{dest.name}.", suffix=".tmp")
    except OSError as err:
        raise EmrError(f"cannot write {dest}: {err.strerror or err}") from err
    try:
        if hasattr(os, "fchmod"):
            os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
        os.replace(tmp, dest)
    except BaseException as err:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(err, OSError):
            raise EmrError(f"cannot write {dest}: {err.strerror or err}") from err
        raise
    return dest


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically (see :func:`atomic_write_bytes`)."""
    return atomic_write_bytes(path, text.encode("utf-8"))
