"""``emr synth from-real``: the tree, its determinism and resume, and every bad input in one line."""

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from emr_infer.cli import main
from emr_infer.kitti.datasets import KittiRaw, RawFrame
from emr_infer.synth.exact import read_exact
from emr_infer.synth.real_tree import FROM_REAL_DATE, drive_name, frame_index
from tests.cli_checks import assert_user_error

FRAMES = Path(__file__).parents[3] / "samples" / "real_frames" / "kitti_raw_2011_09_26_unknown_drive"
INTRINSICS = FRAMES / "intrinsics.txt"


def run(*args):
    return CliRunner().invoke(main, ["synth", "from-real", *map(str, args)])


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    """The three shipped frames and a road-plane depth map of each (``<stem>.npy``, metres)."""
    root = tmp_path_factory.mktemp("real")
    images, depth = root / "images", root / "depth"
    shutil.copytree(FRAMES, images, ignore=shutil.ignore_patterns("*.txt"))
    depth.mkdir()
    fx, fy, cx, cy = np.loadtxt(INTRINSICS)
    v = np.arange(125, dtype=np.float64)[:, None]
    for k, path in enumerate(sorted(images.glob("*.jpg"))):
        plane = np.where(v > cy + 2, fy * 1.65 / np.maximum(v - cy, 1e-9), 30.0 + k)
        np.save(depth / f"{path.stem}.npy", np.broadcast_to(plane, (125, 414)).astype(np.float32))
    return images, depth


def tree(tmp_path, frames, *extra, name="out", pairs=3):
    images, depth = frames
    out = tmp_path / name
    result = run("--images", images, "--intrinsics", ",".join(map(str, np.loadtxt(INTRINSICS))), "--out", out,
                 "--pairs", pairs, "--seed", 5, "--depth", depth, *extra)
    assert result.exit_code == 0, result.output
    return out


def files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("pair, pairs, frames, expected", [(0, 3, 3, 0), (2, 3, 3, 2), (0, 2, 5, 1), (1, 2, 5, 3),
                                                           (4, 5, 2, 0), (5, 7, 2, 1)])
def test_pairs_spread_over_the_frames(pair, pairs, frames, expected):
    # N <= F: floor((i + 0.5) F / N), e.g. pair 1 of 2 over 5 frames -> floor(3.75) = 3; N > F: i mod F.
    assert frame_index(pair, pairs, frames) == expected


def test_writes_a_raw_tree_the_trainer_reads(tmp_path, frames):
    out = tree(tmp_path, frames, "--preview")
    raw = KittiRaw(out)
    drives = [drive_name(i) for i in range(3)]
    assert (out / "kitti_train.txt").read_text() == "".join(f"{d} 0000000000\n" for d in drives)
    pairs = raw.stereo_pairs([RawFrame(d, 0) for d in drives])
    assert len(pairs) == 3 and raw.calib(FROM_REAL_DATE).baseline == pytest.approx(0.54)
    meta = json.loads((out / "emr_synth.json").read_text())
    assert meta["complete"] and meta["generator"] == "emr synth from-real" and len(meta["items"]) == 3
    for i, drive in enumerate(drives):
        record = meta["items"][drive]
        first = cv2.imread(str(pairs[i].left_t))
        assert np.array_equal(first, cv2.imread(record["source"])), "frame t must be the real frame"
        arrays = read_exact(out / FROM_REAL_DATE / drive / "emr_exact" / "0000000000.npz")
        assert arrays["flow"].shape == (125, 414, 2) and arrays["depth2_valid"].dtype == bool
        assert arrays["depth_source"].tolist() == ["file"]
        assert len(arrays["object_ids"]) == len(record["movers"]) >= 1
        assert (out / "preview" / f"{i:06d}.png").is_file()


def test_same_bytes_for_any_job_count_and_after_a_resume(tmp_path, frames):
    one = tree(tmp_path, frames, name="one")
    two = tree(tmp_path, frames, "--jobs", 2, name="two")
    assert files(one) == files(two)
    # A lost pair (a run stopped mid-way) is redone, the others are kept as they were.
    shutil.rmtree(one / FROM_REAL_DATE / drive_name(1))
    kept = (one / FROM_REAL_DATE / drive_name(0) / "emr_pair.json").stat().st_mtime_ns
    result = run("--images", frames[0], "--intrinsics", ",".join(map(str, np.loadtxt(INTRINSICS))),
                 "--out", one, "--pairs", 3, "--seed", 5, "--depth", frames[1])
    assert result.exit_code == 0 and "(2 kept from an earlier run)" in result.output, result.output
    assert files(one) == files(two)
    assert (one / FROM_REAL_DATE / drive_name(0) / "emr_pair.json").stat().st_mtime_ns == kept


def test_model_depth_is_the_default(tmp_path, frames):
    out = tmp_path / "model"
    result = run("--images", frames[0], "--calib", INTRINSICS, "--out", out, "--pairs", 1)
    assert result.exit_code == 0, result.output
    record = json.loads((out / FROM_REAL_DATE / drive_name(0) / "emr_pair.json").read_text())
    assert record["depth"]["source"] == "model" and record["depth"]["camera_height_m"] == 1.65
    arrays = read_exact(out / FROM_REAL_DATE / drive_name(0) / "emr_exact" / "0000000000.npz")
    assert arrays["depth_source"].tolist() == ["model"]
    assert (arrays["depth1"] >= 1.0).all() and arrays["valid"].mean() > 0.5


def test_stereo_depth_reads_the_right_frames(tmp_path, frames):
    right = tmp_path / "right"
    right.mkdir()
    for path in frames[0].glob("*.jpg"):  # the left frame 8 px to the left: disparity 8 everywhere
        image = cv2.imread(str(path))
        cv2.imwrite(str(right / f"{path.stem}.png"), np.concatenate([image[:, 8:], image[:, -8:]], 1))
    out = tmp_path / "stereo"
    result = run("--images", frames[0], "--calib", INTRINSICS, "--out", out, "--pairs", 1, "--depth", "stereo",
                 "--right", right, "--movers", "0")
    assert result.exit_code == 0, result.output
    depth = read_exact(out / FROM_REAL_DATE / drive_name(0) / "emr_exact" / "0000000000.npz")["depth1"]
    fx = np.loadtxt(INTRINSICS)[0]
    assert np.median(depth[20:110, 100:400]) == pytest.approx(fx * 0.54 / 8, rel=0.03)


@pytest.fixture
def bad(tmp_path, frames):
    """Makers of bad inputs, each returning the argument list (with --out tmp/out)."""
    images, depth = frames
    out = tmp_path / "out"
    base = ["--intrinsics", "240,240,203,57", "--out", out, "--pairs", 2, "--depth", depth]

    def folder(name, writer):
        path = tmp_path / name
        path.mkdir()
        writer(path)
        return ["--images", path, *base]

    def copy(path, n=2):
        for src in sorted(images.glob("*.jpg"))[:n]:
            shutil.copy(src, path / src.name)

    def one_frame_video(path):
        writer = cv2.VideoWriter(str(path / "clip.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 10, (414, 125))
        writer.write(cv2.imread(str(next(images.glob("*.jpg")))))
        writer.release()

    def truncated(path):
        copy(path)
        first = sorted(path.glob("*.jpg"))[0]
        first.write_bytes(first.read_bytes()[:5000])

    def other_size(path):
        copy(path)
        first = sorted(path.glob("*.jpg"))[1]
        cv2.imwrite(str(first), cv2.resize(cv2.imread(str(first)), (400, 125)))

    def garbage(path):
        copy(path)
        (sorted(path.glob("*.jpg"))[0]).write_bytes(b"not an image at all")

    cases = {
        "empty folder": (folder("empty", lambda p: None), "holds 0 frame(s)"),
        "truncated frame": (folder("trunc", truncated), "truncated"),
        "unreadable frame": (folder("garbage", garbage), "cannot read image"),
        "frames of two sizes": (folder("sizes", other_size), "frames differ in size"),
        "pairs 0": (["--images", images, *base[:4], "--pairs", 0, "--depth", depth], "--pairs must be at least 1"),
        "no calibration": (["--images", images, "--out", out, "--pairs", 2], "--calib FILE or --intrinsics"),
        "missing calibration": (["--images", images, "--calib", tmp_path / "nope.txt", "--out", out, "--pairs", 2],
                                "calibration file not found"),
        "malformed calibration": (["--images", images, "--calib", images / "0000000010.jpg", "--out", out,
                                   "--pairs", 2], "calibration file"),
        "right folder that does not match": (["--images", images, *base[:6], "--depth", "stereo", "--right",
                                              tmp_path], "has no frame"),
        "depth folder that lacks a map": (["--images", images, *base[:6], "--depth", tmp_path], "no depth map"),
    }
    for name, p2 in (("nan", "nan 0 200 0 0 240 57 0 0 0 1 0"), ("fx0", "0 0 200 0 0 240 57 0 0 0 1 0")):
        text = f"S_rect_02: 414 125\nP_rect_02: {p2}\nP_rect_03: 240 0 200 -130 0 240 57 0 0 0 1 0\n"
        (tmp_path / f"calib_{name}.txt").write_text(text)
        cases[f"calibration with {name}"] = (["--images", images, "--calib", tmp_path / f"calib_{name}.txt", "--out",
                                              out, "--pairs", 2], "P_rect_02")
    (tmp_path / "clipdir").mkdir()
    one_frame_video(tmp_path / "clipdir")
    cases["video with one frame"] = (["--images", tmp_path / "clipdir" / "clip.avi", *base], "need at least 2")
    return cases, out


@pytest.mark.parametrize("case", ["empty folder", "truncated frame", "unreadable frame", "frames of two sizes",
                                  "pairs 0", "no calibration", "missing calibration", "malformed calibration",
                                  "right folder that does not match", "depth folder that lacks a map",
                                  "video with one frame", "calibration with nan", "calibration with fx0"])
def test_bad_input_is_one_line_and_leaves_nothing(bad, case):
    cases, out = bad
    args, fragment = cases[case]
    result = run(*args)
    assert_user_error(result, fragment)
    assert not out.exists()


@pytest.mark.parametrize("content", ["some other file", "another emr tree"])
def test_an_out_holding_anything_else_is_refused_and_kept(tmp_path, frames, content):
    out = tmp_path / "out"
    out.mkdir()
    if content == "some other file":
        (out / "notes.txt").write_text("mine")
    else:
        (out / "emr_synth.json").write_text(json.dumps({"generator": "emr synth", "layout": "raw"}))
    before = files(out)
    result = run("--images", frames[0], "--intrinsics", "240,240,203,57", "--out", out, "--pairs", 1,
                 "--depth", frames[1])
    assert_user_error(result, f"--out {out}")
    assert files(out) == before


def test_a_tree_of_other_settings_is_not_resumed(tmp_path, frames):
    out = tree(tmp_path, frames, pairs=1)
    before = files(out)
    result = run("--images", frames[0], "--intrinsics", ",".join(map(str, np.loadtxt(INTRINSICS))), "--out", out,
                 "--pairs", 1, "--seed", 6, "--depth", frames[1])
    assert_user_error(result, "other settings (seed)")
    assert files(out) == before


def test_a_video_and_a_frame_list_are_sources_too(tmp_path, frames):
    images, depth = frames
    paths = sorted(images.glob("*.jpg"))
    writer = cv2.VideoWriter(str(tmp_path / "clip.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 10, (414, 124))
    for path in paths:  # MJPG wants an even height: the top 124 rows
        writer.write(np.ascontiguousarray(cv2.imread(str(path))[:124]))
    writer.release()
    video_depth = tmp_path / "video_depth"
    video_depth.mkdir()
    for k, path in enumerate(paths):
        np.save(video_depth / f"{k:06d}.npy", np.load(depth / f"{path.stem}.npy")[:124])
    (tmp_path / "frames.txt").write_text("# two frames\n" + "".join(f"{p}\n" for p in paths[:2]))
    for name, source, maps in (("video", tmp_path / "clip.avi", video_depth), ("list", tmp_path / "frames.txt", depth)):
        out = tmp_path / name
        result = run("--images", source, "--intrinsics", "240,240,203,57", "--out", out, "--pairs", 2,
                     "--depth", maps)
        assert result.exit_code == 0, result.output
        record = json.loads((out / FROM_REAL_DATE / drive_name(1) / "emr_pair.json").read_text())
        first = cv2.imread(str(out / FROM_REAL_DATE / drive_name(1) / "image_02" / "data" / "0000000000.png"))
        if name == "video":
            capture = cv2.VideoCapture(str(source))
            for _ in range(record["source_frame"] + 1):
                decoded = capture.read()[1]
            capture.release()
            assert record["source_frame"] == 2 and np.array_equal(first, decoded)
        else:
            assert record["source"] == str(paths[1]) and np.array_equal(first, cv2.imread(str(paths[1])))


def test_size_resizes_frame_t_and_its_intrinsics(tmp_path, frames):
    out = tree(tmp_path, frames, "--size", "207x63", pairs=1)
    first = cv2.imread(str(out / FROM_REAL_DATE / drive_name(0) / "image_02" / "data" / "0000000000.png"))
    source = json.loads((out / FROM_REAL_DATE / drive_name(0) / "emr_pair.json").read_text())["source"]
    np.testing.assert_array_equal(first, cv2.resize(cv2.imread(source), (207, 63), interpolation=cv2.INTER_AREA))
    fx, fy, cx, cy = np.loadtxt(INTRINSICS)
    stored = read_exact(out / FROM_REAL_DATE / drive_name(0) / "emr_exact" / "0000000000.npz")["intrinsics"]
    # f' = s f, c' = (c + 0.5) s - 0.5 with s = 207 / 414 = 0.5 and 63 / 125 = 0.504
    np.testing.assert_allclose(stored, [fx * 0.5, fy * 0.504, (cx + 0.5) * 0.5 - 0.5, (cy + 0.5) * 0.504 - 0.5])


def test_a_run_that_fails_midway_keeps_its_finished_pairs_for_the_rerun(tmp_path, frames, monkeypatch):
    from emr_infer.synth import real_tree

    reference = tree(tmp_path, frames, name="reference")
    made = real_tree.make_source_pair

    def fail_on_pair_2(settings, source, pair):
        if pair == 2:
            raise KeyboardInterrupt
        return made(settings, source, pair)

    monkeypatch.setattr(real_tree, "make_source_pair", fail_on_pair_2)
    args = ("--images", frames[0], "--intrinsics", ",".join(map(str, np.loadtxt(INTRINSICS))),
            "--out", tmp_path / "again", "--pairs", 3, "--seed", 5, "--depth", frames[1])
    assert run(*args).exit_code != 0
    kept = sorted(p.name for p in (tmp_path / "again" / FROM_REAL_DATE).glob("*_sync"))
    assert kept == [drive_name(0), drive_name(1)]
    assert not list((tmp_path / "again").glob(".emr_from_real*"))
    monkeypatch.setattr(real_tree, "make_source_pair", made)
    assert run(*args).exit_code == 0
    assert files(tmp_path / "again") == files(reference)
