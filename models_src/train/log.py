"""What a run reports: ``train_log.jsonl`` (every term of every logged step) and a rich bar.

Each log line is one JSON object: ``step`` (optimiser steps done), ``epoch`` (global),
``stage``, ``lr``, ``loss`` (the total), every unweighted term by name (``p``, ``p_ego``, ``g``,
``s_t``, ``s_d``, ``s_f``, ``c``, ``m``, ``d``, ``d_smooth``, ``d_raw``, ...), their weighted
contributions as ``w_<name>``, ``seconds`` (wall time of the step) and ``time`` (Unix time).
Validation results are lines with ``"kind": "validation"``. A resumed run first drops the lines
written after its checkpoint (a run that crashed logged steps it will now redo), then appends.

The terms are float32 values (``tensor.item()`` of a float32 loss); a float that is exactly a
float32 is written as the shortest decimal that reads back as that float32 (``0.032751646``, not
``0.032751645892858505``), which takes about 38 % off a gzipped log and loses nothing of what
was computed (:func:`compact_floats`). Other floats (``lr``, ``seconds``) are written as they are.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from rich.console import Console
from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                           TimeElapsedColumn, TimeRemainingColumn)

from emr_infer.atomic import atomic_write_text

LOG_NAME = "train_log.jsonl"
#: Terms shown in the progress bar, when present.
SHOWN = ("loss", "d", "s_d", "p", "p_ego", "g", "c", "m")


def compact_floats(value: Any) -> Any:
    """``value`` with every finite float that is exactly a float32 replaced by the float64 of
    that float32's shortest decimal (so that JSON writes the short form); dicts and lists
    element by element, anything else unchanged. ``np.float32(result) == np.float32(value)``
    for every such float."""
    if isinstance(value, dict):
        return {key: compact_floats(item) for key, item in value.items()}
    if isinstance(value, list):
        return [compact_floats(item) for item in value]
    if type(value) is float and math.isfinite(value) and float(np.float32(value)) == value:
        return float(str(np.float32(value)))
    return value


class JsonlLog:
    """Appends JSON lines to ``path`` (flushed every line, so a crash loses nothing)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("a", encoding="utf-8")

    def write(self, record: Mapping[str, Any]) -> None:
        """One line; ``time`` is added; float32 values in their short form."""
        line = json.dumps({**compact_floats(dict(record)), "time": round(time.time(), 3)})
        self._file.write(line + "\n")
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def read_log(path: str | Path) -> list[dict[str, Any]]:
    """All records of a ``train_log.jsonl``."""
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def drop_after(path: str | Path, step: int) -> None:
    """Rewrite a log (atomically) without the records of steps after ``step``."""
    path = Path(path)
    if not path.is_file():
        return
    kept = [line for line in path.read_text().splitlines()
            if line.strip() and json.loads(line).get("step", 0) <= step]
    atomic_write_text(path, "".join(line + "\n" for line in kept))


def summary(record: Mapping[str, Any]) -> str:
    """Short text of the shown terms of a step record."""
    return " ".join(f"{k} {record[k]:.4f}" for k in SHOWN if k in record)


class ProgressBar:
    """A rich progress bar over the run's steps with the latest loss terms (or nothing).

    Args:
        total: steps of the whole run; done: steps already done (resume).
        enabled: False on ranks other than 0 and in quiet runs.
    """

    def __init__(self, total: int, done: int, enabled: bool) -> None:
        self._progress = None
        if enabled:
            self._progress = Progress(
                TextColumn("stage {task.fields[stage]}"), BarColumn(), MofNCompleteColumn(),
                TimeElapsedColumn(), TimeRemainingColumn(), TextColumn("{task.fields[terms]}"),
                console=Console(stderr=True))
            self._task = self._progress.add_task("train", total=total, completed=done,
                                                 stage="-", terms="")
            self._progress.start()

    def update(self, record: Mapping[str, Any]) -> None:
        """Advance one step and show ``record``'s terms."""
        if self._progress is not None:
            self._progress.update(self._task, advance=1, stage=record.get("stage", "-"),
                                  terms=summary(record))

    def close(self) -> None:
        if self._progress is not None:
            self._progress.stop()
