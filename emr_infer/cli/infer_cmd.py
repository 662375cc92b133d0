"""``emr infer``: run the ONNX model over frame pairs and write their results.

Parses the arguments, calls :class:`emr_infer.runtime.predictor.Predictor` and
:func:`emr_infer.runtime.outputs.write_result`, and prints; no maths here.
"""

from __future__ import annotations

import contextlib
import re
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import click
import numpy as np

from emr_infer.errors import EmrError
from emr_infer.geometry.camera import Intrinsics

_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


@dataclass(frozen=True)
class Camera:
    """Intrinsics (at ``size_wh`` when known), baseline, as the options gave them."""

    intrinsics: Intrinsics | None = None
    baseline: float | None = None
    size_wh: tuple[int, int] | None = None


def parse_intrinsics(text: str) -> Intrinsics:
    """``"fx,fy,cx,cy"`` (pixels of the input frames) -> Intrinsics; anything else is an EmrError."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 4 or not all(re.fullmatch(_NUMBER, p) for p in parts):
        raise EmrError(f"--intrinsics expects four numbers fx,fy,cx,cy; got {text!r}")
    try:
        return Intrinsics(*map(float, parts))
    except ValueError as err:
        raise EmrError(f"--intrinsics {text!r}: {err}") from None


def read_camera_file(path: Path) -> Camera:
    """Intrinsics (camera 2, left colour) and baseline from a KITTI raw ``calib_cam_to_cam.txt``
    or odometry ``calib.txt``, or intrinsics from a file of 4 numbers (fx fy cx cy) or 9 (K)."""
    from emr_infer.kitti.calib import RawCalib, read_calib_text, read_odometry_calib

    if not path.is_file():
        raise EmrError(f"calibration file not found: {path}")
    keys = read_calib_text(path)
    if "P_rect_02" in keys:
        raw = RawCalib.from_file(path)
        return Camera(raw.intrinsics(2), raw.baseline, raw.size_wh)
    if "P2" in keys:
        odometry = read_odometry_calib(path)
        return Camera(odometry.intrinsics(2), odometry.baseline(2))
    try:
        numbers = np.array([float(x) for x in path.read_text().replace(",", " ").split()])
    except (ValueError, UnicodeDecodeError):
        numbers = np.array([])
    if numbers.size not in (4, 9):
        raise EmrError(f"calibration file {path}: expected KITTI P_rect_02 / P2, or 4 or 9 numbers")
    values = numbers if numbers.size == 4 else numbers.reshape(3, 3)[[0, 1, 0, 1], [0, 1, 2, 2]]
    try:
        return Camera(Intrinsics(*map(float, values)))
    except ValueError as err:
        raise EmrError(f"calibration file {path}: {err}") from None


def resolve_camera(intrinsics: str | None, calib: str | None, baseline: float | None) -> Camera:
    if intrinsics and calib:
        raise EmrError("give either --intrinsics or --calib, not both")
    from emr_infer.runtime.predictor import resolve_baseline

    if intrinsics:
        camera = Camera(parse_intrinsics(intrinsics))
    else:
        camera = read_camera_file(Path(calib)) if calib else Camera()
    chosen = resolve_baseline(baseline) if baseline is not None else camera.baseline
    return Camera(camera.intrinsics, chosen, camera.size_wh)


@contextlib.contextmanager
def warnings_to_stderr() -> Iterator[None]:
    """Print the first warning of each kind as ``emr: warning: ...``; count the repeats."""
    seen: set[type] = set()
    repeats = [0]

    def show(message, category, filename, lineno, file=None, line=None):  # noqa: ANN001
        if category in seen:
            repeats[0] += 1
            return
        seen.add(category)
        click.echo(f"emr: warning: {message}", err=True)

    with warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.showwarning = show
        yield
    if repeats[0]:
        click.echo(f"emr: warning: {repeats[0]} more warning(s) of the same kinds not shown", err=True)


def pair_progress():
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, \
        TimeRemainingColumn

    console = Console(stderr=True)
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    TimeRemainingColumn(), console=console, transient=True, disable=not console.is_terminal)


def pixel_cap(option: int | None) -> int | None:
    """``--max-pixels``: None (absent) = the default cap, 0 = no cap, else the cap."""
    from emr_infer.runtime.predictor import MAX_PIXELS

    return MAX_PIXELS if option is None else (option or None)


def _run(inputs: tuple[str, ...], output: Path, model: str | None, camera: Camera, formats: tuple[str, ...],
         threads: int | None, providers: list[str] | None, shard_text: str,
         max_pixels: int | None) -> tuple[int, int, list[str]]:
    """Run the pairs; returns (written, already complete, one line per pair whose outputs were
    not finite: those are reported and skipped, the others go on)."""
    from emr_infer import __version__
    from emr_infer.runtime.images import FileSource, Shard, open_source
    from emr_infer.runtime.outputs import (NonFiniteOutput, input_fingerprint, is_current, result_record,
                                           result_state, write_result)
    from emr_infer.runtime.predictor import Predictor

    shard = Shard.parse(shard_text)
    source = open_source(inputs)
    predictor = Predictor(model, providers=providers, threads=threads, max_pixels=max_pixels)
    single = isinstance(source, FileSource) and source.kind == "pair"
    total = sum(shard.selects(i) for i in range(len(source)))
    written = skipped = 0
    failed: list[str] = []
    with pair_progress() as progress:
        task = progress.add_task("emr infer", total=total or None)
        for pair in source.pairs(shard):
            dest = output if single else output / pair.spec.pair_id
            state = result_state(dest, formats)
            record = result_record(dest)
            ours = record is not None
            if state == "other" and not ours:
                raise EmrError(f"output folder {dest} exists and is not a complete result for --format "
                               f"{','.join(formats)}; remove it or choose another -o")
            fingerprint = input_fingerprint(
                pair.spec.first, pair.spec.second,
                None if camera.intrinsics is None else camera.intrinsics.as_array().tolist(),
                camera.baseline, predictor.info.sha256)
            if state == "complete" and is_current(record, fingerprint):
                skipped += 1
            else:
                if ours:
                    click.echo(f"emr: {dest} holds a result of other inputs, options or model; "
                               f"recomputing it", err=True)
                image1, image2 = pair.load()
                size_wh = (image1.shape[1], image1.shape[0])
                if camera.size_wh is not None and camera.size_wh != size_wh:
                    raise EmrError(f"calibration is for {camera.size_wh[0]}x{camera.size_wh[1]} images but "
                                   f"{pair.spec.first} is {size_wh[0]}x{size_wh[1]}")
                prediction = predictor.predict(image1, image2, camera.intrinsics, camera.baseline)
                info = {"emr_version": __version__, "pair_id": pair.spec.pair_id, "frame1": pair.spec.first,
                        "frame2": pair.spec.second, "inputs": fingerprint,
                        "model": {"path": str(predictor.info.path), "sha256": predictor.info.sha256,
                                  "iters": predictor.info.iters, "precision": predictor.info.precision,
                                  "training": predictor.info.training}}
                try:
                    write_result(dest, prediction, image1, formats, info, replace=ours)
                    written += 1
                except NonFiniteOutput as err:
                    if single:
                        raise
                    failed.append(f"{pair.spec.pair_id}: {err}")
            progress.advance(task)
    return written, skipped, failed


@click.command("infer")
@click.argument("inputs", nargs=-1, required=True, metavar="F1 F2 | FOLDER | LIST.txt | VIDEO")
@click.option("-o", "--output", default="emr_output", show_default=True, type=click.Path(path_type=Path),
              help="Result folder (one pair) or parent of one sub-folder per pair.")
@click.option("--model", help="Exported ONNX model, or the name of a bundled one (default: the bundled emr_compact_n12).")
@click.option("--intrinsics", help="fx,fy,cx,cy in pixels of the input frames.")
@click.option("--calib", help="KITTI calib_cam_to_cam.txt / calib.txt (camera 2), or a file of 4 or 9 numbers.")
@click.option("--baseline", type=float, help="Stereo baseline in metres (default: the calib's, else 0.54).")
@click.option("--format", "format_text", default="npz,png,kitti", show_default=True,
              help="Output groups: npz, png, kitti, ply (comma separated).")
@click.option("--threads", type=int, help="onnxruntime intra-op threads (default: one per core).")
@click.option("--providers", help="Execution providers in priority order, e.g. cuda,cpu (CPU is the fallback).")
@click.option("--shard", "shard_text", default="0/1", show_default=True,
              help="Process shard i of N (0-based; pair k belongs to shard k mod N).")
@click.option("--max-pixels", type=click.IntRange(min=0),
              help="Largest frame W x H accepted (default 12000000: a pair needs about 330 bytes of "
                   "memory a pixel); 0 = no cap.")
def infer(inputs: tuple[str, ...], output: Path, model: str | None, intrinsics: str | None, calib: str | None,
          baseline: float | None, format_text: str, threads: int | None, providers: str | None,
          shard_text: str, max_pixels: int | None) -> None:
    """Predict depth, scene flow, optical flow, SE3 motion and rigidity for frame pairs.

    Inputs are two frames, a folder of frames (consecutive pairs, natural order), a text list
    of pairs ("first second [id]" per line) or a video. Results already complete are skipped.
    """
    from emr_infer.runtime.outputs import parse_formats

    formats = parse_formats(format_text)
    camera = resolve_camera(intrinsics, calib, baseline)
    provider_list = [p.strip() for p in providers.split(",") if p.strip()] if providers else None
    with warnings_to_stderr():
        written, skipped, failed = _run(inputs, output, model, camera, formats, threads, provider_list,
                                        shard_text, pixel_cap(max_pixels))
    click.echo(f"emr: {written} pair(s) written, {skipped} already complete, in {output}")
    if failed:
        for line in failed:
            click.echo(f"emr: failed: {line}", err=True)
        raise EmrError(f"{len(failed)} pair(s) failed (listed above); the others were written")
