"""``course sfm --from-images`` on real photographs: the Middlebury Motorcycle pair.

The pair ships inside scikit-image (``data_real.motorcycle``); its calibration gives the
truth: a rectified pair (the relative rotation is the identity, the baseline lies along
+x) and the left image's disparity, hence every pixel's depth. The targets are COLMAP's
on the same pair (its incremental mapping with its own SIFT): a rotation error of 0.009
degrees and a median depth error of 0.22%, here with the rotation's rounded up to 0.01.
The course reaches about 0.006 degrees and 0.19% (``bench/bench_sfm.py``); its baseline
direction, 0.16 to 0.19 degrees off against COLMAP's 0.08, is reported there, not held
to it here.
"""

from __future__ import annotations

import json

import pytest

from course.cli import main
from data_real.motorcycle import model_accuracy, write_motorcycle


def test_motorcycle_pair_from_images(tmp_path, capsys):
    data = write_motorcycle(tmp_path / "motorcycle")
    out = tmp_path / "out"
    assert main(["sfm", str(data), "--out", str(out), "--from-images", "--solutions"]) == 0
    accuracy = model_accuracy(out / "sparse")
    assert accuracy["registered"] == ["1.png", "2.png"]
    assert accuracy["n_depths"] >= 500, accuracy
    assert accuracy["rotation_deg"] <= 0.01, accuracy
    assert accuracy["depth_error_median"] <= 0.0022, accuracy
    # The thresholds came from the matches' noise, which real SIFT matches keep well
    # under the 3 px meant for noisy synthetic files, and the summary says so.
    report = json.loads((out / "report.json").read_text())
    sigma = report["thresholds"]["noise"]["sigma_px"]
    assert 0.05 < sigma < 0.5, sigma
    assert report["thresholds"]["pipeline"]["ransac_threshold_px"] == pytest.approx(1.96 * sigma)
    assert "the matches' noise" in capsys.readouterr().out
