"""Loading frames as 8-bit RGB, and the pair sources (files, folders, lists, videos, shards)."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from emr_infer.errors import EmrError
from emr_infer.runtime import images
from emr_infer.runtime.images import (ImageConversionWarning, Shard, exif_orientation, load_image, open_source,
                                      to_rgb8)

RED_BGR = (0, 0, 255)


def _write(path, image):
    assert cv2.imwrite(str(path), image)
    return path


def test_png_is_loaded_as_rgb(tmp_path):
    path = _write(tmp_path / "red.png", np.full((4, 5, 3), RED_BGR, np.uint8))
    image = load_image(path)
    assert image.shape == (4, 5, 3) and image.dtype == np.uint8
    assert tuple(image[0, 0]) == (255, 0, 0)


def test_arrays_are_taken_as_rgb_unchanged():
    array = np.random.default_rng(0).integers(0, 256, (4, 5, 3), dtype=np.uint8)
    np.testing.assert_array_equal(load_image(array), array)


def test_grayscale_file_is_converted_with_a_warning(tmp_path):
    path = _write(tmp_path / "gray.png", np.full((4, 5), 77, np.uint8))
    with pytest.warns(ImageConversionWarning, match="grayscale"):
        image = load_image(path)
    assert image.shape == (4, 5, 3) and (image == 77).all()


def test_16bit_file_is_converted_to_8bit_with_a_warning(tmp_path):
    path = _write(tmp_path / "deep.png", np.full((4, 5, 3), (0, 257 * 100, 65535), np.uint16))
    with pytest.warns(ImageConversionWarning, match="16-bit"):
        image = load_image(path)
    assert tuple(image[0, 0]) == (255, 100, 0)


def test_rgba_drops_alpha_with_a_warning(tmp_path):
    path = _write(tmp_path / "rgba.png", np.full((4, 5, 4), (*RED_BGR, 9), np.uint8))
    with pytest.warns(ImageConversionWarning, match="rgba.png: alpha channel dropped"):
        assert tuple(load_image(path)[0, 0]) == (255, 0, 0)


def test_float_array_in_unit_range():
    image = to_rgb8(np.full((2, 2, 3), 0.5), "a", bgr=False)
    assert (image == 128).all()


@pytest.mark.parametrize("array, match", [
    (np.full((2, 2, 3), 1.5), r"\[0, 1\]"),
    (np.zeros((2, 2, 2), np.uint8), "shape"),
    (np.zeros((2, 2, 3), np.int64), "dtype"),
])
def test_bad_arrays_are_refused(array, match):
    with pytest.raises(EmrError, match=match):
        load_image(array)


def test_missing_file(tmp_path):
    with pytest.raises(EmrError, match="not found"):
        load_image(tmp_path / "nope.png")


@pytest.mark.parametrize("suffix", [".png", ".jpg"])
def test_truncated_file_names_the_file(tmp_path, suffix):
    path = _write(tmp_path / f"frame{suffix}", np.random.default_rng(0).integers(0, 256, (64, 64, 3), np.uint8))
    path.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    with pytest.raises(EmrError, match=f"frame{suffix}.*truncated"):
        load_image(path)


def test_non_image_file_names_the_file(tmp_path):
    path = tmp_path / "notes.png"
    path.write_text("hello")
    with pytest.raises(EmrError, match="notes.png"):
        load_image(path)


def _frames(folder, names):
    folder.mkdir(exist_ok=True)
    for i, name in enumerate(names):
        _write(folder / name, np.full((8, 8, 3), i, np.uint8))
    return folder


def test_two_files_make_one_pair(tmp_path):
    _frames(tmp_path, ["a.png", "b.png"])
    source = open_source([tmp_path / "a.png", tmp_path / "b.png"])
    [pair] = list(source.pairs())
    assert source.kind == "pair" and pair.spec.pair_id == "a" and pair.spec.index == 0
    first, second = pair.load()
    assert first[0, 0, 0] == 0 and second[0, 0, 0] == 1


def test_folder_pairs_are_consecutive_in_natural_order(tmp_path):
    folder = _frames(tmp_path / "seq", ["frame10.png", "frame2.png", "frame1.png"])
    (folder / "notes.txt").write_text("not a frame")
    source = open_source([folder])
    specs = [p.spec for p in source.pairs()]
    assert [(s.pair_id, s.second.rsplit("/", 1)[-1]) for s in specs] == [("frame1", "frame2.png"),
                                                                         ("frame2", "frame10.png")]


def test_folder_pairs_decode_each_frame_once_and_hand_out_the_same_frames(tmp_path, monkeypatch):
    """Pairs (0, 1), (1, 2), (2, 3) loaded in order decode 4 frames, not 6; each pair gets its
    own two frames (frame k is filled with k), read-only, so that a shared frame cannot be
    changed under the next pair. A shard's pairs share nothing and decode 2 frames each."""
    folder = tmp_path / "seq"
    folder.mkdir()
    for k in range(4):
        _write(folder / f"{k}.png", np.full((3, 4, 3), k, np.uint8))
    decoded = []
    original = images.load_image
    monkeypatch.setattr(images, "load_image",
                        lambda path, **kw: decoded.append(Path(path).name) or original(path, **kw))
    loaded = [pair.load() for pair in open_source([folder]).pairs()]
    assert decoded == ["0.png", "1.png", "2.png", "3.png"]
    assert [(int(a[0, 0, 0]), int(b[0, 0, 0])) for a, b in loaded] == [(0, 1), (1, 2), (2, 3)]
    assert loaded[1][0] is loaded[0][1] and not loaded[1][0].flags.writeable
    decoded.clear()
    loaded = [pair.load() for pair in open_source([folder]).pairs(Shard(0, 2))]
    assert decoded == ["0.png", "1.png", "2.png", "3.png"]
    assert [(int(a[0, 0, 0]), int(b[0, 0, 0])) for a, b in loaded] == [(0, 1), (2, 3)]


def test_folder_with_colliding_stems_uses_full_names(tmp_path):
    folder = _frames(tmp_path / "seq", ["a.png", "a.jpg", "b.png"])
    assert [p.spec.pair_id for p in open_source([folder]).pairs()] == ["a.jpg", "a.png"]


def test_pair_list_with_comments_ids_and_relative_paths(tmp_path):
    _frames(tmp_path / "img", ["0.png", "1.png", "2 x.png"])
    lst = tmp_path / "pairs.txt"
    lst.write_text("# pairs\nimg/0.png img/1.png\n\nimg/1.png 'img/2 x.png' second  # named\n")
    specs = [p.spec for p in open_source([lst]).pairs()]
    assert [s.pair_id for s in specs] == ["0", "second"]
    assert specs[1].second == str(tmp_path / "img" / "2 x.png")


@pytest.mark.parametrize("text, match", [
    ("a.png\n", "line 1"), ("", "no pairs"), ("a b c d\n", "line 1"), ("a.png gone.png\n", "frame not found"),
])
def test_bad_pair_lists(tmp_path, text, match):
    _frames(tmp_path, ["a.png"])
    lst = tmp_path / "pairs.txt"
    lst.write_text(text)
    with pytest.raises(EmrError, match=match):
        open_source([lst])


@pytest.mark.parametrize("name", ["../../escaped", "/tmp/absolute", "./x", "..", ".hidden", "a/b",
                                  "a\\b", "C:x"])
def test_pair_names_that_would_leave_the_output_folder_are_refused(tmp_path, name):
    _frames(tmp_path, ["a.png", "b.png"])
    lst = tmp_path / "pairs.txt"
    lst.write_text(f"a.png b.png '{name}'\n")
    with pytest.raises(EmrError, match="is not a plain folder name"):
        open_source([lst])


def test_two_hidden_frames_are_one_pair_whatever_their_names(tmp_path):
    # Two frames write into -o itself, so a stem that is no folder name is no obstacle.
    _frames(tmp_path, [".hid.png", ".hid2.png"])
    source = open_source([tmp_path / ".hid.png", tmp_path / ".hid2.png"])
    assert [p.spec.pair_id for p in source.pairs()] == ["000000"]


def test_a_folder_skips_hidden_files(tmp_path):
    _frames(tmp_path, ["f1.png", "f2.png", "._f1.png"])  # a macOS AppleDouble file beside the frames
    assert [(Path(p.spec.first).name, Path(p.spec.second).name) for p in open_source([tmp_path]).pairs()] == [
        ("f1.png", "f2.png")]


def test_pair_names_that_differ_only_in_case_are_refused(tmp_path):
    _frames(tmp_path, ["a.png", "b.png", "c.png"])
    lst = tmp_path / "pairs.txt"
    lst.write_text("a.png b.png Run\nb.png c.png run\n")
    with pytest.raises(EmrError, match="share the output name 'Run'"):
        open_source([lst])


def _video(path, frames=5):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (96, 64))
    assert writer.isOpened()
    for i in range(frames):
        writer.write(np.full((64, 96, 3), (0, 0, 40 * i), np.uint8))
    writer.release()
    return path


def test_video_pairs_are_consecutive_frames(tmp_path):
    source = open_source([_video(tmp_path / "clip.avi")])
    pairs = list(source.pairs())
    assert [p.spec.pair_id for p in pairs] == ["000000", "000001", "000002", "000003"]
    first, second = pairs[2].load()
    assert abs(first[..., 0].mean() - 80) < 4 and abs(second[..., 0].mean() - 120) < 4  # red, RGB order


def test_video_shard_decodes_the_selected_pairs(tmp_path):
    source = open_source([_video(tmp_path / "clip.avi", frames=7)])
    pairs = list(source.pairs(Shard(1, 3)))
    assert [p.spec.index for p in pairs] == [1, 4]
    first, second = pairs[1].load()
    assert abs(first[..., 0].mean() - 160) < 4 and abs(second[..., 0].mean() - 200) < 4


def test_video_with_one_frame_is_refused(tmp_path):
    source = open_source([_video(tmp_path / "one.avi", frames=1)])
    with pytest.raises(EmrError, match="fewer than 2 frames"):
        list(source.pairs())


@pytest.mark.parametrize("inputs, match", [
    (["missing.png", "b.png"], "not found"),
    (["a.png"], "one image"),
    (["a.png", "a.png", "a.png"], "3 inputs"),
    (["junk.mp4"], "cannot open video"),
])
def test_bad_inputs(tmp_path, monkeypatch, inputs, match):
    monkeypatch.chdir(tmp_path)
    _frames(tmp_path, ["a.png", "b.png"])
    (tmp_path / "junk.mp4").write_bytes(b"not a video")
    with pytest.raises(EmrError, match=match):
        open_source(inputs)


@pytest.mark.parametrize("count", [1, 2, 3, 7])
def test_shards_partition_the_pairs(tmp_path, count):
    folder = _frames(tmp_path / "seq", [f"{i:03d}.png" for i in range(11)])
    source = open_source([folder])
    everything = [p.spec.pair_id for p in source.pairs()]
    shards = [[p.spec.pair_id for p in source.pairs(Shard(i, count))] for i in range(count)]
    assert sorted(sum(shards, [])) == sorted(everything) and len(sum(shards, [])) == len(everything) == 10


@pytest.mark.parametrize("text", ["1", "2/2", "-1/3", "a/b", "0/0"])
def test_bad_shard_strings(text):
    with pytest.raises(EmrError, match="shard"):
        Shard.parse(text)


def test_shard_string():
    assert Shard.parse(" 2 / 5 ") == Shard(2, 5)


def test_an_empty_image_file_is_one_clear_error(tmp_path):
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(EmrError, match="empty.png: the file is empty"):
        load_image(tmp_path / "empty.png")


def _exif_jpeg(pixels: np.ndarray, orientation: int, order: str = "little") -> bytes:
    """JPEG bytes of ``pixels`` (RGB) with an APP1 Exif segment holding only the orientation."""
    ok, jpeg = cv2.imencode(".jpg", pixels[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 100])
    assert ok
    mark = b"II" if order == "little" else b"MM"
    short = lambda v: v.to_bytes(2, order)  # noqa: E731
    tiff = (mark + short(42) + (8).to_bytes(4, order) + short(1)
            + short(0x0112) + short(3) + (1).to_bytes(4, order) + short(orientation) + b"\0\0"
            + (0).to_bytes(4, order))
    segment = b"Exif\0\0" + tiff
    app1 = b"\xff\xe1" + (len(segment) + 2).to_bytes(2, "big") + segment
    return jpeg.tobytes()[:2] + app1 + jpeg.tobytes()[2:]


@pytest.mark.parametrize("order", ["little", "big"])
def test_exif_orientation_is_read_in_either_byte_order(order):
    pixels = np.zeros((8, 16, 3), np.uint8)
    assert exif_orientation(_exif_jpeg(pixels, 6, order)) == 6
    assert exif_orientation(cv2.imencode(".jpg", pixels)[1].tobytes()) == 1
    assert exif_orientation(cv2.imencode(".png", pixels)[1].tobytes()) == 1


@pytest.mark.parametrize("orientation, upright", [
    (1, lambda a: a), (2, lambda a: a[:, ::-1]), (3, lambda a: a[::-1, ::-1]), (4, lambda a: a[::-1]),
    (5, lambda a: a.transpose(1, 0, 2)), (6, lambda a: np.rot90(a, -1)),
    (7, lambda a: a[::-1, ::-1].transpose(1, 0, 2)), (8, lambda a: np.rot90(a, 1))])
def test_a_jpeg_is_turned_upright_by_its_exif_orientation(tmp_path, orientation, upright):
    """Pixel (r, c) of the stored 40x64 image lands where a viewer shows it: 6 (the usual
    portrait phone photo) puts the stored top-left corner at the top right."""
    rng = np.random.default_rng(orientation)
    pixels = rng.integers(0, 256, (40, 64, 3), dtype=np.uint8)
    path = tmp_path / "photo.jpg"
    path.write_bytes(_exif_jpeg(pixels, orientation))
    plain = tmp_path / "plain.jpg"
    plain.write_bytes(cv2.imencode(".jpg", pixels[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 100])[1].tobytes())
    stored = load_image(plain)
    if orientation == 1:
        np.testing.assert_array_equal(load_image(path), stored)
        return
    with pytest.warns(ImageConversionWarning, match=f"EXIF orientation {orientation}"):
        image = load_image(path)
    np.testing.assert_array_equal(image, upright(stored))
    if orientation == 6:
        assert image.shape[:2] == (64, 40)
        np.testing.assert_array_equal(image[0, -1], stored[0, 0])


@pytest.mark.parametrize("suffix, params", [(".png", []), (".jpg", []), (".jpg", [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])])
def test_header_size_reads_png_and_jpeg_without_decoding(suffix, params):
    ok, data = cv2.imencode(suffix, np.zeros((40, 70, 3), np.uint8), params)
    assert ok and images.header_size(data.tobytes()) == (70, 40)
    assert images.header_size(b"BM not a png or jpeg") is None


def test_header_size_skips_the_jpeg_segments_before_the_frame_header():
    ok, data = cv2.imencode(".jpg", np.zeros((33, 17, 3), np.uint8))
    app1 = b"\xff\xe1" + (2 + 5000).to_bytes(2, "big") + bytes(5000)  # a 5 kB EXIF-like segment
    assert images.header_size(data.tobytes()[:2] + app1 + data.tobytes()[2:]) == (17, 33)


def test_an_image_whose_header_claims_too_many_pixels_is_refused_undecoded(tmp_path):
    ok, data = cv2.imencode(".png", np.zeros((8, 8, 3), np.uint8))
    bomb = bytearray(data.tobytes())
    bomb[16:24] = (30000).to_bytes(4, "big") * 2  # IHDR: 30000 x 30000, 900 megapixels
    path = tmp_path / "bomb.png"
    path.write_bytes(bytes(bomb))
    with pytest.raises(EmrError, match=r"30000x30000 \(900.0 megapixels\), above the cap of 100 megapixels"):
        load_image(path)
    small = tmp_path / "small.png"
    assert cv2.imwrite(str(small), np.zeros((64, 96, 3), np.uint8))
    with pytest.raises(EmrError, match="above the cap of 0.004 megapixels; it was not decoded"):
        load_image(small, max_pixels=4000)
    assert load_image(small, max_pixels=None).shape == (64, 96, 3)
