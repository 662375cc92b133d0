"""``emr synth``: synthetic driving scenes with exact ground truth, in the KITTI layouts.

- ``emr synth scene-flow --out DIR --count N --seed S [--size 1242x375]``: KITTI Scene Flow 2015.
- ``emr synth raw --out DIR --drives D --frames F --seed S``: KITTI raw with split lists.
- ``emr synth odometry --out DIR --sequences K --frames F --seed S``: KITTI odometry.

Each refuses a non-empty ``--out`` unless ``--force`` is given, and shows a progress bar. The
tree is rendered into a hidden work folder inside ``--out`` and its files are moved into place
only when every item is written, so a failed run (a full disk, Ctrl-C) leaves ``--out`` as it
was (and removes it when the run created it).
``--look kitti`` (the default) renders KITTI's rig exactly as always; ``--look varied`` draws a
camera (KITTI, nuScenes front or dashcam intrinsics, height, pitch, roll), street and photometric
response per pair/drive/sequence and records the draws in ``<out>/emr_synth.json``.
"""

from __future__ import annotations

import re
import shutil
from collections.abc import Callable
from pathlib import Path

import click
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from emr_infer.conventions import KITTI_BASELINE
from emr_infer.atomic import PARTIAL, partial_folder, publish_tree, remove_dead_partials
from emr_infer.errors import EmrError
from emr_infer.synth.layouts import METADATA, check_size, write_odometry_tree, write_raw_tree, write_scene_flow_tree
from emr_infer.synth.trajectory import SPEED_RANGE, check_speed_range
from emr_infer.synth.variety import LOOKS, check_look

_SIZE = re.compile(r"^\s*(\d+)\s*[xX]\s*(\d+)\s*$")


def parse_size(text: str) -> tuple[int, int]:
    """``"WxH"`` -> (W, H), validated (EmrError on a malformed or out-of-range size)."""
    match = _SIZE.match(text)
    if match is None:
        raise EmrError(f"--size must look like 1242x375 (width x height), got {text!r}")
    return check_size((int(match.group(1)), int(match.group(2))))


#: --speed's default: the town speeds the trees were always drawn at.
_DEFAULT_SPEED = f"{SPEED_RANGE[0]:g},{SPEED_RANGE[1]:g}"


def parse_speed(text: str) -> tuple[float, float]:
    """``--speed LOW,HIGH`` (metres per frame) as a checked range."""
    try:
        low, high = (float(v) for v in text.split(","))
    except ValueError:
        raise EmrError(f"--speed must look like 0.3,1.5 (lowest,highest metres per frame), got {text!r}") from None
    try:
        return check_speed_range((low, high))
    except EmrError:
        raise EmrError(f"--speed needs 0 <= lowest <= highest metres per frame, got {text!r}") from None


def prepare_out(out: Path, force: bool) -> Path:
    """Refuse an existing non-empty folder (unless ``force``) or a file; create the folder."""
    if out.exists() and not out.is_dir():
        raise EmrError(f"--out {out} exists and is not a folder")
    if out.is_dir() and any(not _ours(p) for p in out.iterdir()) and not force:
        raise EmrError(f"--out {out} is not empty (use --force to write into it)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise EmrError(f"cannot create --out {out}: {err.strerror or err}") from err
    return out


#: Prefix of the work folder a tree is rendered into, inside ``--out``.
WORK = ".emr_synth"


def _ours(path: Path) -> bool:
    """A work folder of this command (an earlier run's, removed once its writer is gone)."""
    return path.name.startswith(WORK + PARTIAL)


def render_staged(out: Path, force: bool, description: str, render: Callable[..., object]) -> None:
    """``render(folder, progress)`` into a work folder inside ``out``, then publish the files.

    A failure leaves ``out`` with what it held before (removed if this call created it).
    """
    created = not out.exists()
    prepare_out(out, force)
    remove_dead_partials(out, WORK)
    try:
        staging = partial_folder(out, WORK)
    except OSError as err:
        raise EmrError(f"cannot write into --out {out}: {err.strerror or err}") from err
    try:
        _with_progress(description, lambda progress: render(staging, progress))
        publish_tree(staging, out)
    except BaseException as err:
        shutil.rmtree(staging, ignore_errors=True)
        if created:
            shutil.rmtree(out, ignore_errors=True)
        if isinstance(err, OSError):
            raise EmrError(f"cannot write the tree in {out}: {err.strerror or err}") from err
        raise


def _at_least(name: str, value: int, low: int = 1) -> int:
    if value < low:
        raise EmrError(f"{name} must be at least {low}, got {value}")
    return value


def _look_note(look: str, out: Path) -> str:
    """The end of the summary line: nothing for the kitti look."""
    return "" if look == "kitti" else f" ({look} look, draws in {out / METADATA})"


def _with_progress(description: str, run: Callable[[Callable[[int, int], None]], Path]) -> Path:
    """Run ``run(progress)`` under a rich progress bar fed by its (done, total) calls."""
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    with Progress(*columns, transient=False) as bar:
        task = bar.add_task(description, total=None)

        def update(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total)

        return run(update)


def _common(function):
    """Options shared by the three subcommands."""
    options = (
        click.option("--out", type=click.Path(path_type=Path), required=True,
                     help="Output folder (must be empty or absent unless --force)."),
        click.option("--seed", type=int, default=0, show_default=True,
                     help="Random seed; the same seed gives the same bytes."),
        click.option("--size", "size_text", default="1242x375", show_default=True,
                     help="Image size WxH; kitti look: intrinsics scaled exactly from KITTI's 1242x375 "
                          "(varied: drawn as fractions of the size)."),
        click.option("--force", is_flag=True, help="Write into a non-empty --out (same names are replaced)."),
        click.option("--jobs", type=int, default=1, show_default=True,
                     help="Processes rendering at once (one thread each); the same bytes as with 1."),
        click.option("--look", default="kitti", show_default=True,
                     help=f"{' or '.join(LOOKS)}. kitti: KITTI's rig, the same bytes as ever. varied: per pair/drive a "
                          "drawn camera (KITTI, nuScenes front or dashcam intrinsics, height, pitch, roll), exposure, "
                          "gamma, white balance, vignetting, noise, blur, JPEG and sun glare, wider/narrower and "
                          f"busier streets with pedestrians, more real textures; draws in <out>/{METADATA}."),
    )
    for option in reversed(options):
        function = option(function)
    return function


@click.group("synth")
def synth_group() -> None:
    """Synthetic stereo driving scenes with exact ground truth, in the KITTI layouts."""


@synth_group.command("scene-flow")
@_common
@click.option("--count", type=int, default=200, show_default=True, help="Number of image pairs.")
@click.option("--exact/--no-exact", default=True, show_default=True,
              help="Also write the float ground truth training/emr_exact/XXXXXX.npz.")
def scene_flow_command(out: Path, seed: int, size_text: str, force: bool, jobs: int, look: str, count: int,
                       exact: bool) -> None:
    """A KITTI Scene Flow 2015 tree: training/image_2|3, disp_*, flow_*, obj_map, calib."""
    size, look = parse_size(size_text), check_look(look)
    _at_least("--seed", seed, 0)
    _at_least("--jobs", jobs)
    _at_least("--count", count)
    render_staged(out, force, "scene-flow pairs",
                  lambda root, p: write_scene_flow_tree(root, count, seed, size, p, exact, look, jobs))
    click.echo(f"wrote {count} pair(s) of {size[0]}x{size[1]} to {out}{_look_note(look, out)}")


@synth_group.command("raw")
@_common
@click.option("--drives", type=int, default=2, show_default=True, help="Number of drives.")
@click.option("--frames", type=int, default=100, show_default=True, help="Frames per drive (10 Hz).")
@click.option("--exact/--no-exact", default=False, show_default=True,
              help="Also write the float ground truth of every pair (<drive>/emr_exact; about 2x slower).")
@click.option("--speed", "speed_text", default=_DEFAULT_SPEED, show_default=True,
              help="The ego car's range of cruising speeds, LOW,HIGH metres per frame (10 Hz: 1 = 36 km/h; "
                   "a highway is about 2-3). A range other than the default is recorded in <out>/emr_synth.json.")
def raw_command(out: Path, seed: int, size_text: str, force: bool, jobs: int, look: str, drives: int, frames: int,
                exact: bool, speed_text: str) -> None:
    """A KITTI raw tree (<date>/<drive>/image_02|03/data) with kitti_train/valid/full split lists
    (varied look: one date, hence one calibration, per drive)."""
    size, look, speed = parse_size(size_text), check_look(look), parse_speed(speed_text)
    _at_least("--seed", seed, 0)
    _at_least("--jobs", jobs)
    _at_least("--drives", drives)
    _at_least("--frames", frames, 2)
    render_staged(out, force, "raw frames",
                  lambda root, p: write_raw_tree(root, drives, frames, seed, size, p, exact, look, jobs, speed))
    click.echo(f"wrote {drives} drive(s) of {frames} frames of {size[0]}x{size[1]} to {out}{_look_note(look, out)}")


@synth_group.command("odometry")
@_common
@click.option("--sequences", type=int, default=2, show_default=True, help="Number of sequences.")
@click.option("--frames", type=int, default=100, show_default=True, help="Frames per sequence (10 Hz).")
@click.option("--speed", "speed_text", default=_DEFAULT_SPEED, show_default=True,
              help="The ego car's range of cruising speeds, LOW,HIGH metres per frame (10 Hz: 1 = 36 km/h; "
                   "a highway is about 2-3). A range other than the default is recorded in <out>/emr_synth.json.")
def odometry_command(out: Path, seed: int, size_text: str, force: bool, jobs: int, look: str, sequences: int,
                     frames: int, speed_text: str) -> None:
    """A KITTI odometry tree (sequences/XX/image_2|3, calib.txt, times.txt; poses/XX.txt)."""
    size, look, speed = parse_size(size_text), check_look(look), parse_speed(speed_text)
    _at_least("--seed", seed, 0)
    _at_least("--jobs", jobs)
    _at_least("--sequences", sequences)
    _at_least("--frames", frames, 2)
    render_staged(out, force, "odometry frames",
                  lambda root, p: write_odometry_tree(root, sequences, frames, seed, size, p, look, jobs, speed))
    click.echo(f"wrote {sequences} sequence(s) of {frames} frames of {size[0]}x{size[1]} "
               f"to {out}{_look_note(look, out)}")


#: Largest --pairs and --jobs of ``from-real`` (a tree of a million pairs is terabytes already).
MAX_PAIRS = 1_000_000
MAX_JOBS = 64


def parse_movers(text: str) -> tuple[int, int]:
    """``--movers MIN-MAX`` (or one count) as (MIN, MAX), 0 <= MIN <= MAX <= 8."""
    match = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", text)
    if match is None:
        raise EmrError(f"--movers must look like 1-4 (fewest-most movers a pair) or 2, got {text!r}")
    low = int(match.group(1))
    high = int(match.group(2)) if match.group(2) is not None else low
    if not 0 <= low <= high <= 8:
        raise EmrError(f"--movers needs 0 <= fewest <= most <= 8, got {text!r}")
    return low, high


@synth_group.command("from-real")
@click.option("--images", required=True, help="Real frames: a folder, a list file (one image a line) or a video.")
@click.option("--calib", help="KITTI calib_cam_to_cam.txt / calib.txt (camera 2), or a file of 4 or 9 numbers.")
@click.option("--intrinsics", help="fx,fy,cx,cy in pixels of the frames.")
@click.option("--baseline", type=float, help="Stereo baseline of the rendered right camera, metres "
                                             "(default: the calib's, else 0.54).")
@click.option("--out", type=click.Path(path_type=Path), required=True,
              help="Output folder: new or empty, or this command's tree of the same settings (resumed).")
@click.option("--pairs", type=int, required=True, help="Number of pairs (frames are spread over the source).")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed; the same seed gives the same bytes.")
@click.option("--size", "size_text", help="Output size WxH (default: the frames' own; frame t is only resized).")
@click.option("--depth", "depth", default="model", show_default=True,
              help="The depth that is the pairs' truth: model (the bundled model, metric by --camera-height), "
                   "stereo (OpenCV SGBM on --right), or a folder of <stem>.npy metres / KITTI 16-bit <stem>.png.")
@click.option("--right", help="Folder of the rectified right frames (same names), for --depth stereo.")
@click.option("--camera-height", type=float, default=1.65, show_default=True,
              help="Camera height above the road, metres (the model depth's scale; the road mask).")
@click.option("--motion", default="kitti", show_default=True,
              help="Motion ranges: slow (x0.5), kitti (forward 0.3-3 m a frame, yaw up to 5 degrees), fast (x1.5).")
@click.option("--movers", "movers_text", default="1-4", show_default=True,
              help="Fewest-most independently moving regions a pair.")
@click.option("--photometric/--no-photometric", default=True, show_default=True,
              help="Frame t+1 through a mildly different camera response (exposure, gamma, white balance, "
                   "vignetting, noise, blur, JPEG).")
@click.option("--model", help="ONNX model for --depth model (default: the bundled one).")
@click.option("--jobs", type=int, default=1, show_default=True,
              help="Processes rendering at once (one thread each); the same bytes as with 1.")
@click.option("--preview", is_flag=True, help="Also write <out>/preview/NNNNNN.png of every pair.")
def from_real_command(images: str, calib: str | None, intrinsics: str | None, baseline: float | None, out: Path,
                      pairs: int, seed: int, size_text: str | None, depth: str, right: str | None,
                      camera_height: float, motion: str, movers_text: str, photometric: bool, model: str | None,
                      jobs: int, preview: bool) -> None:
    """Labelled pairs from real frames: frame t is real, t+1 is rendered from its depth under a drawn
    camera motion and movers, every label exact for the pair (a KITTI raw tree with emr_exact/)."""
    from emr_infer.cli.infer_cmd import resolve_camera
    from emr_infer.runtime.predictor import resolve_camera_height
    from emr_infer.synth import real_tree as rt
    from emr_infer.synth.real_draws import check_motion

    _at_least("--pairs", pairs)
    _at_least("--seed", seed, 0)
    _at_least("--jobs", jobs)
    if pairs > MAX_PAIRS or jobs > MAX_JOBS:
        raise EmrError(f"--pairs is at most {MAX_PAIRS:,} and --jobs at most {MAX_JOBS}, got {pairs} and {jobs}")
    check_motion(motion)
    movers = parse_movers(movers_text)
    camera_height = resolve_camera_height(camera_height)
    if intrinsics is None and calib is None:
        raise EmrError("give the camera: --calib FILE or --intrinsics fx,fy,cx,cy")
    camera = resolve_camera(intrinsics, calib, baseline)
    if depth == "stereo" and not right:
        raise EmrError("--depth stereo needs --right DIR (the rectified right frames)")
    if right and depth != "stereo":
        raise EmrError("--right is read by --depth stereo only")
    if depth not in ("model", "stereo") and not Path(depth).is_dir():
        raise EmrError(f"--depth must be model, stereo or a folder of depth maps; {depth!r} is none of them")
    frames = rt.list_frames(images)
    right_map = rt.right_frames(right, frames) if right else None
    size = parse_size(size_text) if size_text else None
    used = rt.used_frames(frames, pairs)
    source_wh = rt.check_frames(used, right_map, depth)
    if camera.size_wh is not None and tuple(camera.size_wh) != source_wh:
        raise EmrError(f"calibration is for {camera.size_wh[0]}x{camera.size_wh[1]} images but the frames are "
                       f"{source_wh[0]}x{source_wh[1]}")
    settings = rt.FromRealSettings(
        images=str(Path(images).resolve()), intrinsics=tuple(float(v) for v in camera.intrinsics.as_array()),
        baseline=float(camera.baseline if camera.baseline is not None else KITTI_BASELINE), pairs=pairs, seed=seed,
        size_wh=size or source_wh, source_wh=source_wh,
        depth=depth if depth in ("model", "stereo") else str(Path(depth).resolve()),
        right=str(Path(right).resolve()) if right else None, camera_height=float(camera_height), motion=motion,
        movers=movers, photometric=photometric, model=str(Path(model).resolve()) if model else None)
    made, kept = _with_progress("pairs from real frames",
                                lambda p: rt.write_from_real_tree(out, settings, frames, jobs, preview, p))
    note = f" ({kept} kept from an earlier run)" if kept else ""
    click.echo(f"wrote {made} pair(s) of {settings.size_wh[0]}x{settings.size_wh[1]} to {out}{note}")
