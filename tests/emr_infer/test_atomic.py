"""Atomic writes: the whole content or nothing, and the mode a plain write would give."""

from __future__ import annotations

import os
import stat
import subprocess
import sys

import pytest

from emr_infer.atomic import (_host, atomic_write_bytes, atomic_write_text, partial_folder,
                               writer_is_gone)


@pytest.fixture
def umask():
    """Set the umask for one test and restore it."""
    saved = os.umask(0o022)
    os.umask(saved)

    def set_mask(mask: int) -> None:
        os.umask(mask)

    yield set_mask
    os.umask(saved)


@pytest.mark.parametrize("mask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_written_files_get_0666_less_the_umask(tmp_path, umask, mask, mode):
    umask(mask)
    path = atomic_write_text(tmp_path / "sub" / "result.json", "{}\n")
    assert stat.S_IMODE(path.stat().st_mode) == mode
    assert path.read_text() == "{}\n"
    plain = tmp_path / "plain.txt"
    plain.write_text("x")
    assert stat.S_IMODE(plain.stat().st_mode) == mode  # the same as an ordinary write


def test_a_rewrite_replaces_the_content_and_leaves_no_temporary_file(tmp_path):
    path = tmp_path / "a.bin"
    atomic_write_bytes(path, b"first")
    atomic_write_bytes(path, b"second")
    assert path.read_bytes() == b"second"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.bin"]


def test_a_work_folder_names_its_host_and_process(tmp_path):
    folder = partial_folder(tmp_path, ".pair")
    head, _, tag = folder.name.partition(".partial-")
    host, pid, hexa = tag.rsplit("-", 2)
    assert (head, host, int(pid), len(hexa)) == (".pair", _host(), os.getpid(), 8)
    assert not writer_is_gone(folder.name)  # this process


def test_only_an_exited_writer_of_this_host_is_gone():
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    assert writer_is_gone(f".pair.partial-{_host()}-{child.pid}-0123abcd")
    assert not writer_is_gone(f".pair.partial-{_host()}-{os.getppid()}-0123abcd")  # alive
    assert not writer_is_gone(f".pair.partial-elsewhere-{child.pid}-0123abcd")  # another host
    assert not writer_is_gone(".pair.partial-0123abcd")  # the older naming: cannot tell
    assert not writer_is_gone(f".pair.partial-{_host()}-x-0123abcd")
    assert not writer_is_gone("pair")
