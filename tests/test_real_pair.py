"""``course sfm --from-images`` on real photographs: the Middlebury Motorcycle pair.

The pair ships inside scikit-image (``data_real.motorcycle``); its calibration gives the
truth: a rectified pair (the relative rotation is the identity, the baseline lies along
+x) and the left image's disparity, hence every pixel's depth. The targets are COLMAP's
on the same pair (its incremental mapping with its own SIFT): a rotation error of 0.009
degrees and a median depth error of 0.22%, here with the rotation's rounded up to 0.01.
The course reaches about 0.006 degrees and 0.19% (``bench/bench_sfm.py``); its baseline
direction, 0.16 to 0.19 degrees off against COLMAP's 0.08, is reported there, not held
to it here: the pair's own vertical disparities put the truth's +x in doubt at about 0.1
degrees (``vertical_disparity_fit``, tested below on an exact projection).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from course.cli import main
from data_real.motorcycle import model_accuracy, vertical_disparity_fit, write_motorcycle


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


def test_vertical_disparity_fit_recovers_a_known_pose():
    # A right camera pitched by 0.01 deg, rolled by 0.02 deg and 0.3 deg ahead of +x,
    # projected exactly with the pair's calibration: the fit returns those three numbers.
    from types import SimpleNamespace

    from scipy.spatial.transform import Rotation

    from data_real.motorcycle import BASELINE_MM, CROP, CX0, CY, DOFFS, F, K

    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(-800, 800, 400), rng.uniform(-600, 600, 400),
                         rng.uniform(2000, 6000, 400)])  # fmt: skip
    forward = np.radians(0.3)
    centre = BASELINE_MM * np.array([np.cos(forward), 0.0, np.sin(forward)])
    R = Rotation.from_rotvec(np.radians([0.01, 0.0, 0.02])).as_matrix()
    K_right = np.array([[F, 0, CX0 + DOFFS - CROP], [0, F, CY], [0, 0, 1]])
    x_left = X @ K.T
    x_right = (X - centre) @ R.T @ K_right.T
    ids = np.arange(len(X))
    left = SimpleNamespace(xys=x_left[:, :2] / x_left[:, 2:], point3D_ids=ids)
    right = SimpleNamespace(xys=x_right[:, :2] / x_right[:, 2:], point3D_ids=ids[::-1].copy())
    right.xys = right.xys[::-1].copy()  # stored in another order: matched by point id
    fit = vertical_disparity_fit(left, right)
    assert fit["n"] == len(X)
    assert fit["forward_deg"] == pytest.approx(0.3, abs=0.01)
    assert fit["roll_deg"] == pytest.approx(0.02, abs=0.002)
    # A pitch of w radians moves a pixel's v by -F w (1 + ((v - CY) / F)^2): the fit's
    # constant takes the mean of that, within 15% of -F w for points within 17 degrees.
    assert fit["pitch_px"] == pytest.approx(-F * np.radians(0.01), rel=0.15)
