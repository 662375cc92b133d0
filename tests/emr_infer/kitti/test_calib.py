"""Calibration files: golden values of the shipped raw calibrations, width -> date, round trips."""

import numpy as np
import pytest

from emr_infer.errors import EmrError
from emr_infer.kitti import calib

# The first lines of KITTI odometry sequence 01's calib.txt (2011_10_03 raw calibration).
ODOMETRY_CALIB = """P0: 7.188560e+02 0.000000e+00 6.071928e+02 0.000000e+00 0.000000e+00 7.188560e+02 1.852157e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
P1: 7.188560e+02 0.000000e+00 6.071928e+02 -3.861448e+02 0.000000e+00 7.188560e+02 1.852157e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
P2: 7.188560e+02 0.000000e+00 6.071928e+02 4.538225e+01 0.000000e+00 7.188560e+02 1.852157e+02 -1.130887e-01 0.000000e+00 0.000000e+00 1.000000e+00 3.779761e-03
P3: 7.188560e+02 0.000000e+00 6.071928e+02 -3.372877e+02 0.000000e+00 7.188560e+02 1.852157e+02 2.369057e+00 0.000000e+00 0.000000e+00 1.000000e+00 4.915215e-03
"""


def test_2011_09_26_golden_intrinsics_and_baseline():
    raw = calib.raw_calib_for_width(1242)
    K = raw.intrinsics(2)
    assert (K.fx, K.fy, K.cx, K.cy) == (721.5377, 721.5377, 609.5593, 172.854)
    assert raw.baseline == pytest.approx((44.85728 + 339.5242) / 721.5377, rel=1e-12)
    assert raw.baseline == pytest.approx(0.5327254, abs=1e-7)
    assert raw.size_wh == (1242, 375)


def test_2011_10_03_golden_intrinsics():
    K = calib.raw_calib_for_width(1241).intrinsics(2)
    assert (K.fx, K.cx, K.cy) == (718.856, 607.1928, 185.2157)


def test_camera_3_uses_p_rect_03():
    raw = calib.raw_calib_for_width(1242)
    assert raw.intrinsics(3).fx == 721.5377
    np.testing.assert_array_equal(raw.projection(3)[:, 3], [-339.5242, 2.199936, 0.002729905])


@pytest.mark.parametrize(
    "width, date",
    [(1242, "2011_09_26"), (1224, "2011_09_28"), (1238, "2011_09_29"), (1226, "2011_09_30"), (1241, "2011_10_03")],
)
def test_date_for_width(width, date):
    assert calib.date_for_width(width) == date


@pytest.mark.parametrize("width", [1242, 1224, 1238, 1226, 1241])
def test_shipped_calibration_matches_its_width(width):
    assert calib.raw_calib_for_width(width).size_wh[0] == width


def test_unknown_width_is_an_error():
    with pytest.raises(EmrError, match="width 1280"):
        calib.date_for_width(1280)


def test_cached_calibration_is_read_only():
    with pytest.raises(ValueError):
        calib.raw_calib_for_width(1242).P_rect_02[0, 0] = 1.0


def test_cam_to_cam_round_trip(tmp_path):
    p02 = np.array([[700.25, 0, 600.5, 45.125], [0, 701.5, 180.75, -0.5], [0, 0, 1, 0.003]])
    p03 = p02 - np.array([[0, 0, 0, 380.0], [0, 0, 0, 0], [0, 0, 0, 0]])
    path = calib.write_calib_cam_to_cam(tmp_path / "calib_cam_to_cam.txt", p02, p03, (1200, 360))
    raw = calib.RawCalib.from_file(path)
    np.testing.assert_array_equal(raw.P_rect_02, p02)
    np.testing.assert_array_equal(raw.P_rect_03, p03)
    np.testing.assert_array_equal(raw.R_rect_00, np.eye(3))
    assert raw.size_wh == (1200, 360)
    assert raw.baseline == pytest.approx(380.0 / 700.25)


def test_written_cam_to_cam_has_the_keys_kitti_readers_use(tmp_path):
    path = calib.write_calib_cam_to_cam(tmp_path / "c.txt", np.eye(3, 4), np.eye(3, 4), (8, 4))
    values = calib.read_calib_cam_to_cam(path)
    assert {"S_rect_02", "R_rect_00", "P_rect_02", "P_rect_03"} <= set(values)
    assert values["P_rect_02"].shape == (12,)


def test_read_skips_non_numeric_lines(tmp_path):
    path = tmp_path / "c.txt"
    path.write_text("calib_time: 09-Jan-2012 13:57:47\nT: 1 2 3\n")
    assert list(calib.read_calib_text(path)) == ["T"]


#: Twelve ones: a (3, 4) projection with fx = fy = 1.
_ONES = " ".join(["1"] * 12)


@pytest.mark.parametrize(
    "text, message",
    [
        ("S_rect_02: 8 4\nP_rect_03: " + "0 " * 12, "no P_rect_02"),
        ("S_rect_02: 8 4\nP_rect_02: 1 2 3\nP_rect_03: " + "0 " * 12, "P_rect_02 has 3 numbers"),
        (f"S_rect_02: nan 4\nP_rect_02: {_ONES}\nP_rect_03: {_ONES}", "S_rect_02 holds a value that is not"),
        (f"S_rect_02: 8 0\nP_rect_02: {_ONES}\nP_rect_03: {_ONES}", "an image size must be positive"),
        (f"S_rect_02: 8 4\nP_rect_02: inf{_ONES[1:]}\nP_rect_03: {_ONES}", "P_rect_02 holds a value that is not"),
        (f"S_rect_02: 8 4\nP_rect_02: 0{_ONES[1:]}\nP_rect_03: {_ONES}", "fx = 0, fy = 1; both must be positive"),
        (f"S_rect_02: 8 4\nP_rect_02: {_ONES}\nP_rect_03: 1 0 0 0 0 -2{_ONES[11:]}", "P_rect_03 has focal"),
    ],
)
def test_malformed_cam_to_cam_names_the_file(tmp_path, text, message):
    path = tmp_path / "bad_calib.txt"
    path.write_text(text)
    with pytest.raises(EmrError, match=message) as err:
        calib.RawCalib.from_file(path)
    assert "bad_calib.txt" in str(err.value)


def test_missing_calibration_file_is_an_error(tmp_path):
    with pytest.raises(EmrError, match="nothing.txt"):
        calib.RawCalib.from_file(tmp_path / "nothing.txt")


def test_odometry_calib_golden_values(tmp_path):
    path = tmp_path / "calib.txt"
    path.write_text(ODOMETRY_CALIB)
    odo = calib.read_odometry_calib(path)
    assert odo.intrinsics(2).fx == 718.856 and odo.intrinsics(0).cy == 185.2157
    assert odo.baseline(0) == pytest.approx(386.1448 / 718.856)
    assert odo.baseline(0) == pytest.approx(0.5372, abs=1e-4)
    assert odo.Tr is None


def test_odometry_calib_round_trip(tmp_path):
    source = tmp_path / "calib.txt"
    source.write_text(ODOMETRY_CALIB + "Tr: " + " ".join(str(v) for v in np.arange(12.0)) + "\n")
    odo = calib.read_odometry_calib(source)
    again = calib.read_odometry_calib(calib.write_odometry_calib(tmp_path / "out" / "calib.txt", odo))
    for a, b in zip(odo.P, again.P):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(again.Tr, np.arange(12.0).reshape(3, 4))


@pytest.mark.parametrize("row, message", [("P2: 0", "P2 has focal lengths fx = 0"), ("P2: nan", "P2 holds a value")])
def test_odometry_calib_with_a_bad_projection_names_it(tmp_path, row, message):
    path = tmp_path / "calib.txt"
    lines = [line if not line.startswith("P2:") else row + " " + " ".join(line.split()[2:]) for line in
             ODOMETRY_CALIB.splitlines()]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(EmrError, match=message):
        calib.read_odometry_calib(path)


def test_odometry_calib_missing_matrix(tmp_path):
    path = tmp_path / "calib.txt"
    path.write_text(ODOMETRY_CALIB.split("P3")[0])
    with pytest.raises(EmrError, match="no P3"):
        calib.read_odometry_calib(path)


def test_sequence_camera_and_calibration_of_the_sample_sequences(tmp_path):
    from tests.emr_infer.kitti.fake_kitti import ODOMETRY_SAMPLES

    seq00, seq01 = ODOMETRY_SAMPLES / "sequences" / "00", ODOMETRY_SAMPLES / "sequences" / "01"
    assert calib.sequence_camera(seq00) == 2  # image_2 and image_3: colour first
    assert calib.sequence_camera(seq01) == 0  # grey image_0 only
    assert calib.sequence_camera(seq01, 0) == 0
    with pytest.raises(EmrError, match="no image_2/ folder"):
        calib.sequence_camera(seq01, 2)
    assert calib.sequence_camera(tmp_path) is None  # a folder without image_2/ or image_0/
    assert calib.sequence_camera(tmp_path / "absent") is None
    intrinsics, baseline = calib.sequence_calib(seq01, 0)
    assert baseline == pytest.approx(0.5372, abs=1e-4)
    assert intrinsics.fx == pytest.approx(calib.read_odometry_calib(seq01 / "calib.txt").P[0][0, 0])
    assert calib.sequence_calib(seq00, 2) == (None, None)  # the sample has no calib.txt
