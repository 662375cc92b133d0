"""Atomic file writes: a reader never sees a half-written output.

The bytes go to a temporary file in the destination folder, which then replaces the
destination with :func:`os.replace` (atomic on POSIX and Windows within one file system).
The file gets the mode a plain ``open(path, "w")`` would give it, ``0666`` less the umask
(0644 under the usual 022), not the 0600 of the temporary file it was written as.

Folders that are published whole (a result, a set of predictions) are built in a hidden work
folder ``PREFIX.partial-HOST-PID-HEX`` first (:func:`partial_folder`). The tag names the writer,
so a later writer on the same host removes the work folders of processes that have exited (a
hard kill leaves one behind) and never touches those of a live one, here or on another host
sharing the file system (:func:`remove_dead_partials`).
"""

from __future__ import annotations

import glob
import os
import re
import shutil
import socket
import tempfile
import uuid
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


#: Infix of the hidden work folders: ``PREFIX.partial-HOST-PID-HEX``.
PARTIAL = ".partial-"


def _host() -> str:
    """This host's name with everything but letters, digits and dots made ``_``."""
    return re.sub(r"[^A-Za-z0-9.]", "_", socket.gethostname()) or "host"


def partial_folder(parent: str | os.PathLike, prefix: str) -> Path:
    """A fresh work folder ``parent/PREFIX.partial-HOST-PID-HEX`` (created; OSError if not)."""
    path = Path(parent) / f"{prefix}{PARTIAL}{_host()}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    path.mkdir()
    return path


def writer_is_gone(name: str) -> bool:
    """Whether the work folder ``name`` was made by a process of this host that has exited.

    False when it cannot tell: another host, another naming, a live process or one of another
    user (``PermissionError``), this process, or a system without signal 0 (Windows).
    """
    head, sep, tag = name.rpartition(PARTIAL)
    parts = tag.rsplit("-", 2)
    if not (head and sep) or len(parts) != 3 or parts[0] != _host() or not parts[1].isdigit():
        return False
    pid = int(parts[1])
    if os.name == "nt" or pid == os.getpid() or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except OSError:
        return False
    return False


def remove_dead_partials(parent: str | os.PathLike, prefix: str) -> list[Path]:
    """Remove the work folders ``parent/PREFIX.partial-*`` whose writers are gone; returns them."""
    removed = []
    try:
        candidates = list(Path(parent).glob(f"{glob.escape(prefix)}{PARTIAL}*"))
    except OSError:
        return removed
    for path in candidates:
        if path.is_dir() and not path.is_symlink() and writer_is_gone(path.name):
            shutil.rmtree(path, ignore_errors=True)
            removed.append(path)
    return removed


def publish_tree(staging: str | os.PathLike, target: str | os.PathLike) -> None:
    """Move every file under ``staging`` to the same place under ``target`` (created as needed;
    files of the same name are replaced), then remove ``staging``. Same file system: renames."""
    staging, target = Path(staging), Path(target)
    for path in sorted(p for p in staging.rglob("*") if p.is_file() or p.is_symlink()):
        dest = target / path.relative_to(staging)
        dest.parent.mkdir(parents=True, exist_ok=True)
        os.replace(path, dest)
    shutil.rmtree(staging, ignore_errors=True)
