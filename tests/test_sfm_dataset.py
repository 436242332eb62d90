"""The course SfM dataset reader and writer (course/data/sfm_dataset.py).

Every dataset here is written inline as text, so each test shows the exact bytes it reads.
"""

from __future__ import annotations

import re
import warnings

import imageio.v3 as iio
import numpy as np
import pytest

from course.data.sfm_dataset import (
    DatasetFormatError,
    SfMDataset,
    load_sfm_dataset,
    write_sfm_dataset,
)

CALIBRATION = "500 0 320\n0 510 240\n0 0 1\n"

# Three images. Row 0 is seen in 1, 2, 3; row 1 in 1, 3; row 2 in 1, 2; row 3 in 2, 3.
# Rows end in spaces, as in the course files; a blank line sits between rows 1 and 2.
MATCHING1 = (
    "nFeatures: 3\n"
    "3 255 0 0 10.5 20.25 2 11.5 21.25 3 12.5 22.25   \n"
    "2 0 255 0 30 40 3 31 41 \n"
    "\n"
    "2 0 0 255 50 60 2 51 61\n"
)
MATCHING2 = "nFeatures: 1\n2 10 20 30 70 80 3 71 81 \n"


def write_files(folder, files: dict[str, str | bytes]):
    folder.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        path = folder / name
        if isinstance(text, bytes):
            path.write_bytes(text)
        else:
            path.write_text(text, newline="")  # newline="" keeps \r\n as written
    return folder


def small_dataset(tmp_path, **overrides) -> SfMDataset:
    files = {"calibration.txt": CALIBRATION, "matching1.txt": MATCHING1, "matching2.txt": MATCHING2}
    files.update(overrides)
    return load_sfm_dataset(write_files(tmp_path / "data", files))


# ----------------------------------------------------------------------------- reading


def test_reads_rows_and_observations(tmp_path):
    ds = small_dataset(tmp_path)
    np.testing.assert_array_equal(ds.K, [[500, 0, 320], [0, 510, 240], [0, 0, 1]])
    assert ds.K.dtype == np.float64
    assert ds.n_images == 3
    assert ds.image_files == (None, None, None)
    np.testing.assert_array_equal(ds.row_image, [1, 1, 1, 2])
    np.testing.assert_array_equal(ds.row_line, [2, 3, 5, 2])  # blank line 4 is skipped
    np.testing.assert_array_equal(
        ds.row_color, [[255, 0, 0], [0, 255, 0], [0, 0, 255], [10, 20, 30]]
    )
    assert ds.row_color.dtype == np.uint8
    # n counts image I itself: the row with n = 3 gives 3 observations.
    np.testing.assert_array_equal(ds.obs_row, [0, 0, 0, 1, 1, 2, 2, 3, 3])
    np.testing.assert_array_equal(ds.obs_image, [1, 2, 3, 1, 3, 1, 2, 2, 3])
    np.testing.assert_array_equal(
        ds.obs_uv,
        [
            [10.5, 20.25],
            [11.5, 21.25],
            [12.5, 22.25],
            [30, 40],
            [31, 41],
            [50, 60],
            [51, 61],
            [70, 80],
            [71, 81],
        ],
    )


def test_pair_known_answers(tmp_path):
    ds = small_dataset(tmp_path)
    x1, x2, rows = ds.pair(1, 2)
    np.testing.assert_array_equal(rows, [0, 2])
    np.testing.assert_array_equal(x1, [[10.5, 20.25], [50, 60]])
    np.testing.assert_array_equal(x2, [[11.5, 21.25], [51, 61]])
    # A match between two later images comes from rows of both files.
    x2, x3, rows = ds.pair(2, 3)
    np.testing.assert_array_equal(rows, [0, 3])
    np.testing.assert_array_equal(x2, [[11.5, 21.25], [70, 80]])
    np.testing.assert_array_equal(x3, [[12.5, 22.25], [71, 81]])
    # Reversed order swaps the outputs.
    x3, x1, rows = ds.pair(3, 1)
    np.testing.assert_array_equal(rows, [0, 1])
    np.testing.assert_array_equal(x3, [[12.5, 22.25], [31, 41]])
    np.testing.assert_array_equal(x1, [[10.5, 20.25], [30, 40]])
    assert ds.pairs() == [(1, 2), (1, 3), (2, 3)]


def test_pair_rejects_bad_image_ids(tmp_path):
    ds = small_dataset(tmp_path)
    with pytest.raises(ValueError, match="different images"):
        ds.pair(2, 2)
    with pytest.raises(ValueError, match=r"1\.\.3, got 4"):
        ds.pair(1, 4)
    with pytest.raises(ValueError, match="integer"):
        ds.pair(1.0, 2)


def test_pairs_skips_image_pairs_without_matches(tmp_path):
    ds = small_dataset(
        tmp_path,
        **{"matching1.txt": "nFeatures: 1\n2 1 2 3 4 5 2 6 7\n", "matching2.txt": "nFeatures: 0\n"},
    )
    assert ds.pairs() == [(1, 2)]
    x1, x3, rows = ds.pair(1, 3)
    assert x1.shape == (0, 2) and x3.shape == (0, 2) and rows.shape == (0,)


def test_arrays_are_read_only(tmp_path):
    ds = small_dataset(tmp_path)
    with pytest.raises(ValueError):
        ds.obs_uv[0, 0] = 1.0


def test_crlf_no_final_newline_blank_lines_and_commas(tmp_path):
    crlf = MATCHING1.replace("\n", "\r\n") + "\r\n\r\n"
    ds = small_dataset(
        tmp_path,
        **{
            "calibration.txt": "500, 0, 320\r\n0, 510, 240\r\n0, 0, 1",
            "matching1.txt": crlf.encode(),
            "matching2.txt": MATCHING2.rstrip("\n"),  # no final newline
        },
    )
    reference = small_dataset(tmp_path / "ref")
    np.testing.assert_array_equal(ds.K, reference.K)
    np.testing.assert_array_equal(ds.obs_uv, reference.obs_uv)
    np.testing.assert_array_equal(ds.row_line, reference.row_line)


def test_images_found_and_count_images(tmp_path):
    image = np.zeros((4, 6, 3), np.uint8)
    image[1, 2] = [10, 20, 30]
    folder = write_files(
        tmp_path / "data",
        {"calibration.txt": CALIBRATION, "matching1.txt": MATCHING1, "matching2.txt": MATCHING2},
    )
    iio.imwrite(folder / "1.png", image)
    iio.imwrite(folder / "4.png", image)  # an image with no matches still counts
    ds = load_sfm_dataset(folder)
    assert ds.n_images == 4
    assert ds.image_files[0].name == "1.png" and ds.image_files[1] is None
    loaded = ds.load_image(1)
    assert loaded.shape == (4, 6, 3) and loaded.dtype == np.uint8
    np.testing.assert_array_equal(loaded, image)
    with pytest.raises(FileNotFoundError, match="image 2 is not in"):
        ds.load_image(2)


def test_jpg_images_are_accepted(tmp_path):
    folder = write_files(
        tmp_path / "data",
        {"calibration.txt": CALIBRATION, "matching1.txt": MATCHING1, "matching2.txt": MATCHING2},
    )
    iio.imwrite(folder / "2.jpg", np.full((8, 8, 3), 128, np.uint8))
    ds = load_sfm_dataset(folder)
    assert ds.image_files[1].name == "2.jpg"
    assert ds.load_image(2).shape == (8, 8, 3)


def test_an_image_file_sets_n_images_and_admits_its_id(tmp_path):
    # Two matching files (three images), a match into image 4 and the file 4.png.
    folder = write_files(
        tmp_path / "data",
        {
            "calibration.txt": CALIBRATION,
            "matching1.txt": "nFeatures: 1\n2 0 0 0 1 2 4 3 4\n",
            "matching2.txt": MATCHING2,
        },
    )
    iio.imwrite(folder / "4.png", np.zeros((4, 6, 3), np.uint8))
    ds = load_sfm_dataset(folder)
    assert ds.n_images == 4 and ds.pairs() == [(1, 4), (2, 3)]
    assert load_sfm_dataset(folder, n_images=6).n_images == 6


def test_an_image_id_beyond_the_files_is_an_error(tmp_path):
    # Two matching files describe three images: image 4 has neither a file nor a
    # matching3.txt, so the id is a mistake (without n_images).
    with pytest.raises(
        DatasetFormatError,
        match=r"matching1\.txt, line 2: image id 4 is beyond the 3 images \(matching files "
        r"up to matching2\.txt\)",
    ):
        small_dataset(tmp_path, **{"matching1.txt": "nFeatures: 1\n2 0 0 0 1 2 4 3 4\n"})


@pytest.mark.parametrize("image_id", ["1000000", "1e15", "1e30"])
def test_a_huge_image_id_is_a_one_line_error_not_a_memory_error(tmp_path, image_id):
    text = f"nFeatures: 2\n2 0 0 0 1 2 2 3 4\n2 0 0 0 1 2 {image_id} 3 4\n"
    with pytest.raises(DatasetFormatError, match=r"matching1\.txt, line 3: image id \d+ is beyond"):
        small_dataset(tmp_path, **{"matching1.txt": text})


def test_pairs_memory_grows_with_the_observations_not_the_images(tmp_path):
    # 200 000 images: a dense rows x images matrix and its images x images product would
    # take hundreds of gigabytes; the sparse count takes a few megabytes.
    import tracemalloc

    folder = write_files(
        tmp_path / "data",
        {"calibration.txt": CALIBRATION, "matching1.txt": MATCHING1, "matching2.txt": MATCHING2},
    )
    ds = load_sfm_dataset(folder, n_images=200_000)
    tracemalloc.start()
    try:
        assert ds.pairs() == [(1, 2), (1, 3), (2, 3)]
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 50e6, peak


def test_a_stray_image_number_is_an_error_and_ignored_beyond_n_images(tmp_path):
    folder = write_files(
        tmp_path / "data",
        {"calibration.txt": CALIBRATION, "matching1.txt": MATCHING1, "matching2.txt": MATCHING2},
    )
    iio.imwrite(folder / "1000000000000000.png", np.zeros((4, 6, 3), np.uint8))
    with pytest.raises(
        DatasetFormatError, match=r"1000000000000000\.png: image number 1000000000000000 is far"
    ):
        load_sfm_dataset(folder)
    ds = load_sfm_dataset(folder, n_images=3)
    assert ds.image_files == (None, None, None)


def test_two_matching_files_for_one_image_are_an_error(tmp_path):
    with pytest.raises(
        DatasetFormatError,
        match=r"two matching files for image 2, matching02\.txt and matching2\.txt",
    ):
        small_dataset(tmp_path, **{"matching02.txt": MATCHING2})


def test_two_image_files_for_one_image_are_an_error(tmp_path):
    folder = write_files(
        tmp_path / "data",
        {"calibration.txt": CALIBRATION, "matching1.txt": MATCHING1, "matching2.txt": MATCHING2},
    )
    for name in ("01.png", "1.png", "2.png", "2.jpg"):
        iio.imwrite(folder / name, np.zeros((4, 6, 3), np.uint8))
    with pytest.raises(DatasetFormatError, match=r"two files for image 1, 01\.png and 1\.png"):
        load_sfm_dataset(folder)
    (folder / "01.png").unlink()
    # Of one number in .png and .jpg, the .png is used, as documented.
    assert load_sfm_dataset(folder).image_files[1].name == "2.png"


def test_a_pixel_far_outside_the_image_is_an_error(tmp_path):
    # K's image is about 640 x 480: the bound is 10 * max(640, 480, 500, 510) = 6400 px
    # from the principal point (320, 240).
    far = "nFeatures: 1\n2 0 0 0 10 20 2 1e300 21\n"
    with pytest.raises(
        DatasetFormatError,
        match=r"matching1\.txt, line 2: pixel \(1e\+300, 21\) of image 2 is more than 6400 px "
        r"from the principal point \(320, 240\)",
    ):
        small_dataset(tmp_path, **{"matching1.txt": far})
    with pytest.raises(DatasetFormatError, match=r"line 2: pixel \(10, -6161\) of image 1"):
        small_dataset(tmp_path / "v", **{"matching1.txt": "nFeatures: 1\n2 0 0 0 10 -6161 2 1 2\n"})
    # Well outside the image but within the bound: a feature, kept.
    near = "nFeatures: 1\n2 0 0 0 -6000 6600 2 6720 -6100\n"
    ds = small_dataset(tmp_path / "ok", **{"matching1.txt": near})
    np.testing.assert_array_equal(ds.obs_uv[:2], [[-6000, 6600], [6720, -6100]])


def test_duplicate_rows_become_one_track_with_a_warning(tmp_path):
    # Line 5 repeats line 2 exactly (10 and 10.0 are one number); line 6 differs in one
    # pixel and stays.
    text = (
        "nFeatures: 5\n"
        "3 255 0 0 10 20 2 11 21 3 12 22\n"
        "2 0 255 0 30 40 3 31 41\n"
        "\n"
        "2 0 0 255 50 60 2 51 61\n"
        "3 255 0 0 10.0 20 2 11 21 3 12 22 \n"
        "3 255 0 0 10 20 2 11 21 3 12 23\n"
    )
    with pytest.warns(
        UserWarning,
        match=r"matching1\.txt: dropped 1 duplicate row \(the same track written twice; kept "
        r"once\): line 6 repeats line 2$",
    ) as record:
        ds = small_dataset(tmp_path, **{"matching1.txt": text})
    assert len(record) == 1  # the header's 5 counts the rows as written: no other warning
    np.testing.assert_array_equal(ds.row_image, [1, 1, 1, 1, 2])
    np.testing.assert_array_equal(ds.row_line, [2, 3, 5, 7, 2])
    x1, x2, rows = ds.pair(1, 2)
    np.testing.assert_array_equal(rows, [0, 2, 3])


CALIBRATION_VALUES = {
    "all zero": (
        "0 0 0\n0 0 0\n0 0 0\n",
        r"line 1: the focal length fx = K\[0, 0\] must be positive, got 0",
    ),
    "negative fx": ("-500 0 320\n0 510 240\n0 0 1\n", r"line 1: .*fx .*positive, got -500"),
    "zero fy (singular)": ("500 0 320\n0 0 240\n0 0 1\n", r"line 2: the focal length fy .*got 0"),
    "negative fy": ("500 0 320\n0 -510 240\n0 0 1\n", r"line 2: .*fy .*positive, got -510"),
    "skew": (
        "500 2 320\n0 510 240\n0 0 1\n",
        r"line 1: the skew K\[0, 1\] must be 0 .*PINHOLE.*got 2",
    ),
    "lower entry": ("500 0 320\n1 510 240\n0 0 1\n", r"line 2: K\[1, 0\] must be 0, got 1"),
    "last row scaled": (
        "500 0 320\n0 510 240\n0 0 2\n",
        r"line 3: the last row of K must be 0 0 1, got 0 0 2",
    ),
    "last row not 0 0": (
        "500 0 320\n0 510 240\n0.1 0 1\n",
        r"line 3: .*must be 0 0 1, got 0.1 0 1",
    ),
}


@pytest.mark.parametrize(
    "text, message", CALIBRATION_VALUES.values(), ids=CALIBRATION_VALUES.keys()
)
def test_calibration_must_be_a_pinhole_k(tmp_path, text, message):
    with pytest.raises(DatasetFormatError, match=r"calibration\.txt, " + message):
        small_dataset(tmp_path, **{"calibration.txt": text})


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # imageio tries its plugins
def test_an_unreadable_image_names_its_file(tmp_path):
    folder = write_files(
        tmp_path / "data",
        {"calibration.txt": CALIBRATION, "matching1.txt": MATCHING1, "matching2.txt": MATCHING2},
    )
    iio.imwrite(folder / "1.png", np.random.default_rng(0).integers(0, 256, (40, 60, 3), np.uint8))
    data = (folder / "1.png").read_bytes()
    (folder / "1.png").write_bytes(data[: len(data) // 2])  # truncated
    (folder / "2.jpg").write_bytes(b"not an image")
    ds = load_sfm_dataset(folder)
    with pytest.raises(
        DatasetFormatError, match=r"1\.png: cannot be read as an image: .*truncated"
    ):
        ds.load_image(1)
    with pytest.raises(DatasetFormatError, match=r"2\.jpg: cannot be read as an image"):
        ds.load_image(2)


def test_header_count_mismatch_warns(tmp_path):
    with pytest.warns(UserWarning, match=r"matching2\.txt.*nFeatures: 5.*1 rows"):
        ds = small_dataset(tmp_path, **{"matching2.txt": MATCHING2.replace("1", "5", 1)})
    assert len(ds.row_image) == 4


def test_correct_file_gives_no_warning(tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        small_dataset(tmp_path)


# ----------------------------------------------------------------------------- bad input

MALFORMED = {
    "wrong token count": ("3 255 0 0 10 20 2 11 21", r"line 2: n = 3 needs 12 values"),
    "too many tokens": ("2 255 0 0 10 20 2 11 21 7", r"line 2: n = 2 needs 9 values"),
    "non-numeric pixel": ("2 255 0 0 10 abc 2 11 21", r"line 2: pixel coordinate 'abc'"),
    "non-numeric n": ("x 255 0 0 10 20 2 11 21", r"line 2: the observation count n 'x'"),
    "fractional n": ("2.5 255 0 0 10 20 2 11 21", r"line 2: .*'2.5' is not an integer"),
    "n below 2": ("1 255 0 0 10 20", r"line 2: n = 1, but a row needs n >= 2"),
    "colour above 255": ("2 256 0 0 10 20 2 11 21", r"line 2: colour \(256, 0, 0\) is outside"),
    "negative colour": ("2 0 -1 0 10 20 2 11 21", r"line 2: colour .* is outside 0\.\.255"),
    "match to the same image": ("2 0 0 0 10 20 1 11 21", r"line 2: image id 1 is not a later"),
    "repeated image id": ("3 0 0 0 10 20 2 11 21 2 12 22", r"line 2: image id 2 appears twice"),
    "nan pixel": ("2 0 0 0 nan 20 2 11 21", r"line 2: pixel coordinate is not finite"),
    "infinite pixel": ("2 0 0 0 10 20 2 inf 21", r"line 2: pixel coordinate is not finite"),
    "non-integer image id": ("2 0 0 0 10 20 2.5 11 21", r"line 2: image id '2.5'"),
}


@pytest.mark.parametrize("row, message", MALFORMED.values(), ids=MALFORMED.keys())
def test_malformed_row_names_file_and_line(tmp_path, row, message):
    text = f"nFeatures: 1\n{row}\n"
    with pytest.raises(DatasetFormatError, match=r"matching1\.txt, " + message):
        small_dataset(tmp_path, **{"matching1.txt": text})


def test_error_line_number_counts_every_line(tmp_path):
    # The bad row is on line 5 of the file: header, two rows, a blank line, then it.
    text = MATCHING1.replace("2 0 0 255 50 60 2 51 61", "2 0 0 255 50 60 2 51")
    with pytest.raises(DatasetFormatError, match=r"matching1\.txt, line 5: n = 2 needs 9"):
        small_dataset(tmp_path, **{"matching1.txt": text})


def test_earlier_image_id_in_later_file(tmp_path):
    text = "nFeatures: 1\n2 0 0 0 10 20 1 11 21\n"
    with pytest.raises(DatasetFormatError, match=r"matching2\.txt, line 2: image id 1 is not"):
        small_dataset(tmp_path, **{"matching2.txt": text})


def test_image_id_beyond_n_images(tmp_path):
    folder = write_files(
        tmp_path / "data",
        {"calibration.txt": CALIBRATION, "matching1.txt": "nFeatures: 1\n2 0 0 0 1 2 4 3 4\n"},
    )
    with pytest.raises(DatasetFormatError, match=r"matching1\.txt, line 2: image id 4 is beyond"):
        load_sfm_dataset(folder, n_images=3)


HEADERS = {
    "missing header": ("2 0 0 0 10 20 2 11 21\n", r"line 1: expected the header 'nFeatures: M'"),
    "garbled header": ("nFeatures 3x\n2 0 0 0 10 20 2 11 21\n", r"line 1: expected the header"),
    "empty file": ("", r"line 1: empty file"),
    "blank file": ("\n\n", r"line 1: empty file"),
}


@pytest.mark.parametrize("text, message", HEADERS.values(), ids=HEADERS.keys())
def test_bad_header(tmp_path, text, message):
    with pytest.raises(DatasetFormatError, match=r"matching1\.txt, " + message):
        small_dataset(tmp_path, **{"matching1.txt": text})


CALIBRATIONS = {
    "two rows": ("500 0 320\n0 510 240\n", r"calibration\.txt: calibration must be 3x3, found 2"),
    "four values": ("500 0 320\n0 510 240 1\n0 0 1\n", r"calibration\.txt, line 2: .*3x3.*4"),
    "one line": ("500 0 320 0 510 240 0 0 1\n", r"calibration\.txt, line 1: .*3x3"),
    "not numeric": ("500 0 320\n0 f 240\n0 0 1\n", r"calibration\.txt, line 2: non-numeric"),
    "not finite": ("500 0 320\n0 nan 240\n0 0 1\n", r"calibration\.txt, line 2: .*not finite"),
}


@pytest.mark.parametrize("text, message", CALIBRATIONS.values(), ids=CALIBRATIONS.keys())
def test_bad_calibration(tmp_path, text, message):
    with pytest.raises(DatasetFormatError, match=message):
        small_dataset(tmp_path, **{"calibration.txt": text})


def test_missing_pieces(tmp_path):
    with pytest.raises(DatasetFormatError, match="dataset folder does not exist"):
        load_sfm_dataset(tmp_path / "nowhere")
    folder = write_files(tmp_path / "a", {"matching1.txt": MATCHING1})
    with pytest.raises(DatasetFormatError, match=r"calibration\.txt: calibration file is missing"):
        load_sfm_dataset(folder)
    folder = write_files(tmp_path / "b", {"calibration.txt": CALIBRATION})
    with pytest.raises(DatasetFormatError, match="no matching files"):
        load_sfm_dataset(folder)
    folder = write_files(
        tmp_path / "c",
        {
            "calibration.txt": CALIBRATION,
            "matching1.txt": MATCHING1,
            "matching3.txt": "nFeatures: 0\n",
        },
    )
    with pytest.raises(DatasetFormatError, match=r"matching2\.txt is missing"):
        load_sfm_dataset(folder)


def test_is_a_value_error():
    assert issubclass(DatasetFormatError, ValueError)


# ----------------------------------------------------------------------------- writing


def test_round_trip(tmp_path):
    K = np.array(
        [
            [531.122155322710, 0, 407.192550839899],
            [0, 531.541737503901, 313.308715048366],
            [0, 0, 1],
        ]
    )
    rows = [
        (1, (255, 0, 7), [(1, 10.123456, 20.0), (2, 11.5, 21.5), (4, 12.25, 22.75)]),
        # The own observation need not come first in the list; it is written first.
        (2, [1, 2, 3], [(4, 70.0, 80.0), (2, 71.0, 81.0)]),
        (1, np.array([9, 8, 7]), [(1, -0.25, 599.49994), (3, 1.0, 2.0)]),
    ]
    write_sfm_dataset(tmp_path, K, rows)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "calibration.txt",
        "matching1.txt",
        "matching2.txt",
        "matching3.txt",
    ]
    assert (tmp_path / "matching3.txt").read_text() == "nFeatures: 0\n"
    first = (tmp_path / "matching1.txt").read_text().splitlines()
    assert first[0] == "nFeatures: 2"
    assert first[1] == "3 255 0 7 10.1235 20.0000 2 11.5000 21.5000 4 12.2500 22.7500 "

    ds = load_sfm_dataset(tmp_path)
    np.testing.assert_array_equal(ds.K, K)  # K is written exactly
    assert ds.n_images == 4
    np.testing.assert_array_equal(ds.row_image, [1, 1, 2])
    np.testing.assert_array_equal(ds.row_color, [[255, 0, 7], [9, 8, 7], [1, 2, 3]])
    np.testing.assert_array_equal(ds.obs_image, [1, 2, 4, 1, 3, 2, 4])
    expected = [
        [10.123456, 20],
        [11.5, 21.5],
        [12.25, 22.75],
        [-0.25, 599.49994],
        [1, 2],
        [71, 81],
        [70, 80],
    ]
    np.testing.assert_allclose(ds.obs_uv, expected, atol=0.5e-4)  # 4 decimals


def test_write_n_images_and_stale_files(tmp_path):
    write_sfm_dataset(tmp_path, np.eye(3), [(1, (0, 0, 0), [(1, 0, 0), (5, 1, 1)])])
    assert (tmp_path / "matching4.txt").exists()
    write_sfm_dataset(tmp_path, np.eye(3), [(1, (0, 0, 0), [(1, 0, 0), (2, 1, 1)])], n_images=3)
    assert sorted(p.name for p in tmp_path.glob("matching*.txt")) == [
        "matching1.txt",
        "matching2.txt",
    ]
    assert load_sfm_dataset(tmp_path).n_images == 3


BAD_ROWS = {
    "no own observation": ((2, (0, 0, 0), [(3, 1, 1), (4, 1, 1)]), "exactly one entry of image 2"),
    "earlier image": ((2, (0, 0, 0), [(2, 1, 1), (1, 1, 1)]), "later than 2"),
    "single observation": ((1, (0, 0, 0), [(1, 1, 1)]), "at least 2 observations"),
    "repeated image": ((1, (0, 0, 0), [(1, 1, 1), (2, 1, 1), (2, 3, 3)]), "repeated image id"),
    "colour out of range": ((1, (0, 300, 0), [(1, 1, 1), (2, 1, 1)]), "0..255"),
    "nan pixel": ((1, (0, 0, 0), [(1, np.nan, 1), (2, 1, 1)]), "finite"),
}


@pytest.mark.parametrize("row, message", BAD_ROWS.values(), ids=BAD_ROWS.keys())
def test_write_rejects_bad_rows(tmp_path, row, message):
    good = (1, (0, 0, 0), [(1, 0, 0), (2, 1, 1)])
    with pytest.raises(ValueError, match=r"rows\[1\]: .*" + re.escape(message)):
        write_sfm_dataset(tmp_path, np.eye(3), [good, row])


def test_write_rejects_bad_K(tmp_path):
    with pytest.raises(ValueError, match=r"K must be a finite \(3, 3\) array"):
        write_sfm_dataset(tmp_path, np.eye(2), [])
