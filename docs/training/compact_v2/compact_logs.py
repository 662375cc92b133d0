"""Rewrite gzipped run logs with their float32 terms in the short form that ``emr train`` now
writes (:func:`models_src.train.log.compact_floats`), in place, checked value by value.

A log written before that change holds each float32 term as the 17 digits of its float64
(``0.032751645892858505``); the short form (``0.032751646``) reads back as the same float32.
Each file is rewritten only when every record has the same keys in the same order, every
value that is not a float is equal, and every float decodes to the same float32 (and is equal
where it is not a float32); otherwise nothing is written and the script exits 1.

Usage: python docs/training/compact_v2/compact_logs.py LOG.jsonl.gz [LOG.jsonl.gz ...]
"""

from __future__ import annotations

import gzip
import json
import sys
from pathlib import Path

import numpy as np

from emr_infer.atomic import atomic_write_bytes
from models_src.train.log import compact_floats


def same(before: object, after: object) -> bool:
    """Whether ``after`` is ``before`` with float32 floats possibly shortened."""
    if isinstance(before, dict):
        return (isinstance(after, dict) and list(before) == list(after)
                and all(same(before[key], after[key]) for key in before))
    if isinstance(before, list):
        return (isinstance(after, list) and len(before) == len(after)
                and all(same(b, a) for b, a in zip(before, after)))
    if type(before) is float and type(after) is float:
        return after == before or (float(np.float32(before)) == before
                                   and np.float32(after) == np.float32(before))
    return type(before) is type(after) and before == after


def compact(path: Path) -> tuple[int, int]:
    """Rewrite one log; its gzipped size before and after."""
    raw = path.read_bytes()
    lines = [line for line in gzip.decompress(raw).decode().splitlines() if line.strip()]
    out = []
    for number, line in enumerate(lines, 1):
        record = json.loads(line)
        short = json.dumps(compact_floats(record))
        if not same(record, json.loads(short)):
            raise SystemExit(f"compact_logs: {path}: line {number} would change; nothing written")
        out.append(short)
    packed = gzip.compress("".join(line + "\n" for line in out).encode(), compresslevel=9,
                           mtime=0)
    atomic_write_bytes(path, packed)
    return len(raw), len(packed)


def main(paths: list[str]) -> None:
    if not paths:
        raise SystemExit(__doc__.strip().splitlines()[-1])
    for name in paths:
        before, after = compact(Path(name))
        print(f"{name}: {before:,} -> {after:,} bytes")


if __name__ == "__main__":
    main(sys.argv[1:])
