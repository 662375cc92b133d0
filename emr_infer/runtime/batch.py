"""A batch of frame pairs to result folders: what ``emr infer`` does, as a library call.

:func:`run_batch` takes a frame source (:func:`emr_infer.runtime.images.open_source`), a
:class:`~emr_infer.runtime.predictor.Predictor` and an output root, and gives each selected pair
its result folder (:mod:`emr_infer.runtime.outputs`: atomic, resumable). The stages overlap
(:func:`emr_infer.runtime.pipeline.staged`): the reader thread checks the pair's folder
(skipped when complete and current), decodes the frames and builds the model's tensors; the
caller's thread runs the model; the writer thread resizes the outputs to the frames' size and
writes them. ``depth = 0`` does the same one pair at a time, with the same results.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from emr_infer.errors import EmrError
from emr_infer.geometry.camera import Intrinsics
from emr_infer.runtime.images import FileSource, FramePair, Shard, VideoSource
from emr_infer.runtime.outputs import (DEFAULT_FORMATS, NonFiniteOutput, input_fingerprint, is_current,
                                       result_record, result_state, write_result)
from emr_infer.runtime.pipeline import DEFAULT_DEPTH, staged
from emr_infer.runtime.predictor import Predictor, PreparedPair

WRITTEN, SKIPPED = "written", "skipped"


@dataclass
class BatchSummary:
    """Pairs written, pairs already complete, and one line per pair whose outputs were not
    finite (reported and skipped; the others go on)."""

    written: int = 0
    skipped: int = 0
    failed: list[str] = field(default_factory=list)


@dataclass
class _Job:
    """One pair on its way through the stages; ``prepared`` None: already complete."""

    pair: FramePair
    dest: Path
    fingerprint: dict
    replace: bool
    prepared: PreparedPair | None = None
    raw: dict | None = None


def run_batch(source: FileSource | VideoSource, output: str | Path, predictor: Predictor, *,
              intrinsics: Intrinsics | None = None, baseline: float | None = None,
              calib_size_wh: tuple[int, int] | None = None, formats: Sequence[str] = DEFAULT_FORMATS,
              shard: Shard = Shard(), depth: int = DEFAULT_DEPTH, version: str = "",
              on_pair: Callable[[str], None] = lambda outcome: None,
              note: Callable[[str], None] = lambda message: None) -> BatchSummary:
    """Write the result folder of every pair of ``source`` that ``shard`` selects.

    Args:
        source: the pairs; a two-file source writes its one result into ``output`` itself,
            the others one sub-folder per pair id.
        output: result folder (two files) or parent of the pair folders.
        predictor: the model.
        intrinsics: of the frames (None: derived from each pair's size, with a warning).
        baseline: metres (None: KITTI's 0.54).
        calib_size_wh: the frame size a calibration file was for; a pair of another size
            is an error.
        formats: output groups (:data:`emr_infer.runtime.outputs.FORMAT_GROUPS`).
        shard: which pairs.
        depth: pairs read ahead of the model and queued for writing (0: one at a time).
        version: the toolkit version recorded in each ``emr_result.json``.
        on_pair: called on the caller's thread with each pair's outcome in order
            (``written``, ``skipped`` or a failure line).
        note: called with a one-line message when a stale result is recomputed.

    Raises:
        EmrError: an unreadable frame, a folder in the way, a calibration of another frame
            size, or (two files only) non-finite outputs; the pairs before it are written.
    """
    output = Path(output)
    single = isinstance(source, FileSource) and source.kind == "pair"
    given_k = None if intrinsics is None else intrinsics.as_array().tolist()
    model_record = {"path": str(predictor.info.path), "sha256": predictor.info.sha256, "iters": predictor.info.iters,
                    "precision": predictor.info.precision, "training": predictor.info.training}

    def read(pair: FramePair) -> _Job:
        dest = output if single else output / pair.spec.pair_id
        state, record = result_state(dest, formats), result_record(dest)
        if state == "other" and record is None:
            raise EmrError(f"output folder {dest} exists and is not a complete result for --format "
                           f"{','.join(formats)}; remove it or choose another -o")
        fingerprint = input_fingerprint(pair.spec.first, pair.spec.second, given_k, baseline,
                                        predictor.info.sha256)
        job = _Job(pair, dest, fingerprint, record is not None)
        if state == "complete" and is_current(record, fingerprint):
            return job
        if job.replace:
            note(f"{dest} holds a result of other inputs, options or model; recomputing it")
        image1, image2 = pair.load()
        size_wh = (image1.shape[1], image1.shape[0])
        if calib_size_wh is not None and calib_size_wh != size_wh:
            raise EmrError(f"calibration is for {calib_size_wh[0]}x{calib_size_wh[1]} images but "
                           f"{pair.spec.first} is {size_wh[0]}x{size_wh[1]}")
        job.prepared = predictor.prepare(image1, image2, intrinsics, baseline)
        return job

    def run(job: _Job) -> _Job:
        if job.prepared is not None:
            job.raw = predictor.run_prepared(job.prepared)
        return job

    def write(job: _Job) -> str:
        if job.prepared is None:
            return SKIPPED
        spec = job.pair.spec
        info = {"emr_version": version, "pair_id": spec.pair_id, "frame1": spec.first, "frame2": spec.second,
                "inputs": job.fingerprint, "model": model_record}
        try:
            write_result(job.dest, predictor.finish(job.prepared, job.raw), job.prepared.image1, formats, info,
                         replace=job.replace)
        except NonFiniteOutput as err:
            if single:
                raise
            return f"{spec.pair_id}: {err}"
        return WRITTEN

    summary = BatchSummary()
    for outcome in staged(source.pairs(shard), read, run, write, depth):
        if outcome == WRITTEN:
            summary.written += 1
        elif outcome == SKIPPED:
            summary.skipped += 1
        else:
            summary.failed.append(outcome)
        on_pair(outcome)
    return summary
