"""A batch run in three overlapping stages: read the next items while the model runs, write the
last ones behind it.

``staged(items, read, run, write, depth)`` yields ``write(run(read(item)))`` for every item, in
order, as the plain loop would. ``read`` runs on one reader thread, ``run`` on the caller's
thread and ``write`` on one writer thread, with at most ``depth`` items read ahead of the model
and at most ``depth`` waiting to be written (bounded memory). onnxruntime, OpenCV's decoders and
resizes and file writes release the GIL, so the stages overlap on separate cores. ``depth = 0``
is the plain sequential loop on the caller's thread.

Failures end the run as the sequential loop would end it:

- the first error in item order is the one raised, whichever stage and thread it came from;
- every item before it has been written when it is raised, and no item after it is written
  (a write that raises stops the writer: the items queued behind it are dropped unwritten);
- an error the caller's thread sees first (a read, the model, or the consumer closing the
  generator) waits for the writes already queued, so their results are on disk.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TypeVar

Item = TypeVar("Item")
Read = TypeVar("Read")
Ran = TypeVar("Ran")
Written = TypeVar("Written")

#: Items read ahead of the model, and results waiting to be written, by default.
DEFAULT_DEPTH = 2
#: Most items read ahead (each holds a decoded pair: a few hundred MB at the pixel cap).
MAX_DEPTH = 64

_END = object()


class _Dropped(Exception):
    """A write not done because an earlier write failed."""


def staged(items: Iterable[Item], read: Callable[[Item], Read], run: Callable[[Read], Ran],
           write: Callable[[Ran], Written], depth: int = DEFAULT_DEPTH) -> Iterator[Written]:
    """``write(run(read(item)))`` for each item in order, the stages overlapped (module docstring).

    Args:
        items: iterated on the reader thread only (a generator that decodes a video is fine).
        read, run, write: the stages; ``run`` is called on the caller's thread.
        depth: items read ahead and results queued for writing (0: no threads), at most
            :data:`MAX_DEPTH`.

    Raises:
        ValueError: ``depth`` above :data:`MAX_DEPTH`.
    """
    if depth > MAX_DEPTH:
        raise ValueError(f"depth must be at most {MAX_DEPTH}, got {depth}")
    if depth <= 0:
        for item in items:
            yield write(run(read(item)))
        return
    source = iter(items)
    stop = threading.Event()

    def read_next() -> object:
        for item in source:  # one item a call; the reader thread is the only caller
            return read(item)
        return _END

    def guarded_write(value: Ran) -> Written:
        if stop.is_set():
            raise _Dropped
        try:
            return write(value)
        except BaseException:
            stop.set()
            raise

    reader = ThreadPoolExecutor(1, thread_name_prefix="emr-read")
    writer = ThreadPoolExecutor(1, thread_name_prefix="emr-write")
    reads: deque[Future] = deque(reader.submit(read_next) for _ in range(depth))
    writes: deque[Future] = deque()
    try:
        while True:
            while writes and (len(writes) > depth or writes[0].done()):
                yield writes.popleft().result()
            value = reads.popleft().result()
            if value is _END:
                break
            reads.append(reader.submit(read_next))
            writes.append(writer.submit(guarded_write, run(value)))
        while writes:
            yield writes.popleft().result()
    except BaseException as err:
        for future in reads:
            future.cancel()
        _raise_first_write_error(writes, err)
        raise
    finally:
        reader.shutdown(wait=True, cancel_futures=True)
        writer.shutdown(wait=True)


def _raise_first_write_error(writes: deque[Future], err: BaseException) -> None:
    """Wait for the queued writes (the items before ``err``'s) and raise the first of their
    errors instead of ``err`` if one failed (a write error already taken is ``err`` itself)."""
    for future in writes:
        try:
            future.result()
        except _Dropped:
            continue
        except BaseException as first:  # noqa: BLE001 - re-raised: it came first in item order
            if first is not err:
                raise first
