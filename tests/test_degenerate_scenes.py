"""Degenerate and unusual scenes: the pipeline says so, never returns a confident wrong model.

Scenes generated here in the course format (``write_sfm_dataset``, plus a
``ground_truth.json`` as the building's, so that ``course sfm`` scores itself), five
views each with 0.5 px of noise and 5% of wrong matches:

- ``normal``: points in a box, cameras on an arc 40 degrees wide: reconstructed, no warning;
- ``facade``: every point on one plane (the building's façade alone): an error, planar;
- ``collinear``: every point on one line: an error, collinear;
- ``far``: points thousands of units away from cameras a few units apart: an error,
  panoramic (no parallax above the noise);
- ``rotation``: five views from one centre, the camera turning: an error, panoramic;
- ``porch``: the façade and a porch in front of it that only images 1-3 see: 1-3 are
  reconstructed, 4 and 5 (which see the plane alone) are left out with a warning each;
- ``narrow``: a deep box seen from centres 0.1 units apart: reconstructed, with a
  warning that the initial pair's triangulation angle is below 4 degrees.

``course sfm`` runs in this process (``course.cli.main``), as in ``tests/test_sfm_cli.py``.
The provided classifier (``course.provided.two_view``) is also checked on two-view
problems of ``data_synthetic.scenes`` and on the bundled building.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from course.data.sfm_dataset import load_sfm_dataset, write_sfm_dataset
from course.engine.match_noise import match_noise, thresholds
from course.provided.geometry import depth, look_at, project
from course.provided.two_view import (
    HOMOGRAPHY_FACTOR,
    classify_pair,
    degenerate_pairs_message,
    transfer_errors,
)
from data_synthetic import BUNDLED_DIR
from data_synthetic.building import COURSE_K, IMAGE_SIZE
from data_synthetic.scenes import pure_rotation_problem, two_view_problem
from solutions.sfm.pipeline import PairMatches, choose_initial_pair, ransac_on_all_pairs

from .helpers import sfm_error_line

N_VIEWS = 5
NOISE_PX = 0.5
OUTLIER_FRACTION = 0.05
MARGIN_PX = 8.0
START = "no image pair can start the reconstruction: "

# ----------------------------------------------------------------------------- scenes


def _arc(rng, radius: float, target, arc_deg: float = 40.0):
    """Cameras on an arc of ``radius`` in front of (-y) ``target``, each looking at it."""
    angles = np.radians(np.linspace(-arc_deg / 2, arc_deg / 2, N_VIEWS))
    angles += rng.normal(0, np.radians(0.1 * arc_deg / (N_VIEWS - 1)), N_VIEWS)
    Cs = np.column_stack(
        [radius * np.sin(angles), -radius * np.cos(angles), 1.6 + rng.uniform(-0.1, 0.1, N_VIEWS)]
    )
    Rs = np.stack([look_at(C, target + rng.normal(0, 0.1, 3)) for C in Cs])
    return Cs, Rs


def _facade(rng, n: int) -> np.ndarray:
    """The building's main façade: the plane y = 0, -6 <= x <= 6, 0 <= z <= 9."""
    return np.column_stack([rng.uniform(-6, 6, n), np.zeros(n), rng.uniform(0, 9, n)])


def make_scene(kind: str, seed: int = 0):
    """``(Cs, Rs, X, seen_by)``: poses, points, and for each point the cameras allowed to
    see it (an occlusion mask; None: all)."""
    rng = np.random.default_rng([seed, 8])
    seen_by = None
    if kind == "normal":
        target = np.array([0.0, 0.0, 1.0])
        Cs, Rs = _arc(rng, 10.0, target)
        X = target + rng.uniform(-1, 1, (800, 3)) * [3.0, 3.0, 2.0]
    elif kind == "facade":
        Cs, Rs = _arc(rng, 17.0, np.array([0.0, 0.0, 4.5]))
        X = _facade(rng, 800)
    elif kind == "porch":
        Cs, Rs = _arc(rng, 17.0, np.array([0.0, 0.0, 4.5]))
        porch = rng.uniform(-1, 1, (250, 3)) * [2.0, 1.5, 1.5] + [0.0, -3.0, 2.0]
        X = np.vstack([_facade(rng, 800), porch])
        seen_by = np.ones((len(X), N_VIEWS), dtype=bool)
        seen_by[800:, 3:] = False  # images 4 and 5 see the façade only
    elif kind == "collinear":
        target = np.array([0.0, 0.0, 2.0])
        Cs, Rs = _arc(rng, 10.0, target)
        X = target + rng.uniform(-1, 1, (800, 1)) * [4.0, 1.0, 1.5]
    elif kind == "far":
        target = np.array([0.0, 3000.0, 300.0])
        Cs = np.column_stack(
            [np.linspace(-1, 1, N_VIEWS), np.zeros(N_VIEWS), np.full(N_VIEWS, 1.6)]
        )
        Rs = np.stack([look_at(C, target + rng.normal(0, 20, 3)) for C in Cs])
        X = target + rng.uniform(-1, 1, (800, 3)) * [1500.0, 500.0, 800.0]
    elif kind == "rotation":
        C = np.array([0.0, -8.0, 1.6])
        Cs = np.tile(C, (N_VIEWS, 1))
        yaw = np.radians(np.linspace(-16, 16, N_VIEWS))
        Rs = np.stack(
            [look_at(C, C + [8 * np.sin(a), 8 * np.cos(a), rng.normal(0, 0.2)]) for a in yaw]
        )
        distance = rng.uniform(4, 15, 800)
        azimuth = rng.uniform(-0.7, 0.7, 800)
        elevation = rng.uniform(-0.35, 0.35, 800)
        X = C + distance[:, None] * np.column_stack(
            [
                np.sin(azimuth) * np.cos(elevation),
                np.cos(azimuth) * np.cos(elevation),
                np.sin(elevation),
            ]
        )
    elif kind == "narrow":
        target = np.array([0.0, 0.0, 1.0])
        Cs = np.column_stack(
            [np.linspace(-0.2, 0.2, N_VIEWS), np.full(N_VIEWS, -8.0), np.full(N_VIEWS, 1.6)]
        )
        Rs = np.stack([look_at(C, target + rng.normal(0, 0.05, 3)) for C in Cs])
        X = target + rng.uniform(-1, 1, (800, 3)) * [2.0, 4.0, 1.5]
    else:
        raise KeyError(kind)
    return Cs, Rs, X, seen_by


def write_scene(folder: Path, kind: str, seed: int = 0) -> Path:
    """The scene ``kind`` as a course dataset with its ``ground_truth.json``.

    A point is observed where it lies in front of a camera that may see it and projects
    at least 8 px inside the image; 15% of the observations are dropped, points left with
    fewer than 2 are discarded. Every pixel gets Gaussian noise, then 5% of the triples
    (never a row's own observation) are replaced by a random pixel at least 10 px from
    the truth.
    """
    Cs, Rs, X, seen_by = make_scene(kind, seed)
    rng = np.random.default_rng([seed, 9])
    K = COURSE_K
    width, height = IMAGE_SIZE
    uv_true = np.stack([project(K, C, R, X) for C, R in zip(Cs, Rs, strict=True)], axis=1)
    seen = np.stack([depth(C, R, X) > 0 for C, R in zip(Cs, Rs, strict=True)], axis=1)
    seen &= (uv_true[..., 0] >= MARGIN_PX) & (uv_true[..., 0] <= width - 1 - MARGIN_PX)
    seen &= (uv_true[..., 1] >= MARGIN_PX) & (uv_true[..., 1] <= height - 1 - MARGIN_PX)
    if seen_by is not None:
        seen &= seen_by
    seen &= rng.random(seen.shape) >= 0.15
    keep = seen.sum(axis=1) >= 2
    X, uv_true, seen = X[keep], uv_true[keep], seen[keep]
    uv = uv_true + rng.normal(0, NOISE_PX, uv_true.shape)
    colors = rng.integers(0, 256, (len(X), 3))
    first = np.argmax(seen, axis=1)
    rows, outliers = [], []
    for p in range(len(X)):  # text rows: a loop over points
        observations, flags = [], []
        for k, c in enumerate(np.flatnonzero(seen[p])):
            u, v = uv[p, c]
            wrong = k > 0 and rng.random() < OUTLIER_FRACTION
            while wrong:
                u, v = rng.uniform(0, width - 1), rng.uniform(0, height - 1)
                if np.hypot(u - uv_true[p, c, 0], v - uv_true[p, c, 1]) >= 10:
                    break
            if k > 0:
                flags.append(int(wrong))
            observations.append((int(c) + 1, float(u), float(v)))
        rows.append((int(first[p]) + 1, colors[p].tolist(), observations))
        outliers.append(flags)
    write_sfm_dataset(folder, K, rows, n_images=N_VIEWS)
    matching = []
    for image in range(1, N_VIEWS):
        points = np.flatnonzero(first + 1 == image).tolist()
        matching.append(
            {
                "file": f"matching{image}.txt",
                "image_id": image,
                "point_id": points,
                "outlier": [outliers[p] for p in points],
            }
        )
    truth = {
        "generator": f"tests.test_degenerate_scenes ({kind})",
        "seed": seed,
        "noise_px": NOISE_PX,
        "outlier_fraction": OUTLIER_FRACTION,
        "outlier_min_px": 10.0,
        "dropout": 0.15,
        "image_size": list(IMAGE_SIZE),
        "K": K.tolist(),
        "cameras": [
            {"image_id": c + 1, "C": Cs[c].tolist(), "R": Rs[c].tolist()} for c in range(N_VIEWS)
        ],
        "points": {"X": X.tolist(), "color": colors.tolist()},
        "matching": matching,
    }
    (folder / "ground_truth.json").write_text(json.dumps(truth) + "\n")
    return folder


@pytest.fixture(scope="module")
def scenes(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("scenes")
    for kind in ("normal", "facade", "collinear", "far", "rotation", "porch", "narrow"):
        write_scene(root / kind, kind)
    return root


_RUNS: dict = {}


@pytest.fixture
def run(scenes, tmp_path_factory, monkeypatch, capsys):
    """``course sfm SCENE --out OUT --solutions`` in this process, once per scene:
    ``(status, stdout, stderr, OUT)``."""
    from course.cli import main

    monkeypatch.setenv("COURSE_IMPL", "solutions")

    def sfm(kind: str):
        if kind not in _RUNS:
            out = tmp_path_factory.mktemp(f"out_{kind}") / "out"
            status = main(["sfm", str(scenes / kind), "--out", str(out)])
            captured = capsys.readouterr()
            _RUNS[kind] = (status, captured.out, captured.err, out)
        return _RUNS[kind]

    return sfm


# ----------------------------------------------------------------------------- course sfm

DEGENERATE = {
    "facade": ("all 10 pairs are planar", "one homography explains their matches"),
    "collinear": ("all 10 pairs are collinear", "their matches lie on one line in an image"),
    "far": ("all 10 pairs are panoramic", "a pure rotation explains their matches"),
    "rotation": ("all 10 pairs are panoramic", "a pure rotation explains their matches"),
}


@pytest.mark.parametrize("kind", DEGENERATE)
def test_a_degenerate_scene_is_a_one_line_error_and_no_model(run, kind):
    status, out, err, folder = run(kind)
    line = sfm_error_line(status, err)
    which, why = DEGENERATE[kind]
    assert line.startswith(f"course sfm: {START}{which}: {why}"), line
    assert not folder.exists()  # nothing written: no model to mistake for a result
    assert "registered" not in out


def test_the_normal_scene_is_reconstructed_without_warnings(run):
    status, out, err, folder = run("normal")
    assert status == 0, err
    assert "registered 5 of 5 images" in out and "warning" not in out
    report = json.loads((folder / "report.json").read_text())
    assert report["warnings"] == [] and report["info"]["warnings"] == []
    assert {p["config"] for p in report["info"]["pairs"]} == {"general"}
    accuracy = report["accuracy"]
    assert accuracy["rotation_deg"]["max"] < 0.2
    assert accuracy["centre_fraction"]["max"] < 0.01
    assert accuracy["points"]["fraction"] >= 0.95


def test_images_that_see_only_a_plane_are_left_out_with_a_warning(run):
    status, out, err, folder = run("porch")
    assert status == 0, err
    report = json.loads((folder / "report.json").read_text())
    assert sorted(report["registered_images"]) == [1, 2, 3]
    configs = {tuple(p["pair"]): p["config"] for p in report["info"]["pairs"]}
    assert {configs[key] for key in ((1, 2), (1, 3), (2, 3))} == {"general"}
    assert {v for key, v in configs.items() if key[1] >= 4} == {"planar"}
    planar = (
        "its pairs with the registered images are planar: the points it shares with them "
        "lie on one plane, where the DLT of linear PnP is undetermined"
    )
    assert len(report["warnings"]) == 2
    for image, warning in zip((4, 5), report["warnings"], strict=True):
        assert warning == f"image {image} is not registered: {planar}"
        assert f"warning: {warning}" in out.splitlines()  # printed, one line each
    # What it did reconstruct is right.
    accuracy = report["accuracy"]
    assert accuracy["rotation_deg"]["max"] < 0.2
    assert accuracy["centre_fraction"]["max"] < 0.01


def test_a_narrow_baseline_is_reconstructed_with_a_warning(run):
    status, out, err, folder = run("narrow")
    assert status == 0, err
    report = json.loads((folder / "report.json").read_text())
    assert sorted(report["registered_images"]) == [1, 2, 3, 4, 5]
    (warning,) = report["warnings"]
    i, j = report["info"]["initial_pair"]
    angle = report["info"]["initial_pair_angle_deg"]
    assert angle < 4.0
    assert warning == (
        f"the initial pair {i}-{j} has a median triangulation angle of {angle:.2f} degrees, "
        "below min_initial_angle_deg = 4, and no general pair has a wider one: its depths, "
        "and every pose registered on them, are poorly determined"
    )
    assert f"warning: {warning}" in out.splitlines()
    # Weak, and said so; still not wrong.
    accuracy = report["accuracy"]
    assert accuracy["rotation_deg"]["max"] < 0.5
    assert accuracy["centre_fraction"]["max"] < 0.05


@pytest.mark.parametrize(
    "kind", ["normal", "facade", "collinear", "far", "rotation", "porch", "narrow"]
)
def test_no_scene_gives_a_wrong_model_with_exit_0_and_no_warning(run, kind):
    status, out, err, folder = run(kind)
    if status != 0:
        assert START in sfm_error_line(status, err)
        return
    report = json.loads((folder / "report.json").read_text())
    if not report["warnings"]:
        accuracy = report["accuracy"]
        assert accuracy["rotation_deg"]["max"] < 0.5, accuracy["rotation_deg"]
        assert accuracy["centre_fraction"]["max"] < 0.02, accuracy["centre_fraction"]


# ----------------------------------------------------------------------------- the pipeline


@pytest.mark.parametrize("kind", DEGENERATE)
def test_reconstruct_raises_and_classifies_every_pair(scenes, kind):
    from solutions.sfm.pipeline import reconstruct

    dataset = load_sfm_dataset(scenes / kind)
    which, why = DEGENERATE[kind]
    with pytest.raises(ValueError, match=f"^{START}{which}: {why}"):
        reconstruct(dataset, rng=0, progress=False, ransac_threshold_px=1.5)
    pairs = ransac_on_all_pairs(dataset, threshold=1.5, rng=0)
    expected = which.split()[-1]
    assert {pm.config for pm in pairs.values()} == {expected}


def test_the_bundled_buildings_pairs_are_general_far_from_the_limit():
    dataset = load_sfm_dataset(BUNDLED_DIR)
    threshold = thresholds(match_noise(dataset)["sigma_px"])["ransac_threshold_px"]
    pairs = ransac_on_all_pairs(dataset, threshold=threshold, rng=0)
    assert len(pairs) == 10 and {pm.config for pm in pairs.values()} == {"general"}
    # A façade with wings, a tower and a porch: at most half of each pair on one plane.
    assert max(pm.geometry.h_ratio for pm in pairs.values()) < 0.5
    assert max(pm.geometry.rotation_ratio for pm in pairs.values()) < 0.2
    # At the pipeline's default of 3 px (six times the noise) parallax under 5 px looks
    # like noise, and more of each pair fits one homography; still every pair is general.
    pairs = ransac_on_all_pairs(dataset, threshold=3.0, rng=0)
    assert {pm.config for pm in pairs.values()} == {"general"}


def test_an_unclassified_pair_is_taken_as_general():
    problem = two_view_problem(200, noise_px=0.5, seed=3)
    n = len(problem.x1)
    pm = PairMatches(1, 2, np.arange(n), problem.x1, problem.x2, problem.F, np.ones(n, dtype=bool))
    assert pm.geometry is None and pm.config == "general"
    assert choose_initial_pair({(1, 2): pm}, problem.K1) == (1, 2)


def test_choose_initial_pair_skips_a_planar_pair_and_refuses_when_all_are():
    K = np.array([[600.0, 0, 400], [0, 605.0, 300], [0, 0, 1]])

    def pair(problem):
        n = len(problem.x1)
        inliers = np.ones(n, dtype=bool)
        geometry = classify_pair(problem.x1, problem.x2, inliers, K, 1.5)
        return PairMatches(1, 2, np.arange(n), problem.x1, problem.x2, problem.F, inliers, geometry)

    plane = pair(two_view_problem(400, K=K, noise_px=0.5, planar=True, seed=1))
    wide = pair(two_view_problem(200, K=K, noise_px=0.5, seed=2))
    assert plane.config == "planar" and wide.config == "general"
    assert choose_initial_pair({(1, 2): plane, (1, 3): wide}, K) == (1, 3)
    with pytest.raises(ValueError, match=f"^{START}the only pair, 1-2, is planar: "):
        choose_initial_pair({(1, 2): plane}, K)


# ----------------------------------------------------------------------------- the classifier


def classify(problem, threshold: float = 1.5):
    """``classify_pair`` on a two-view problem, with F's inliers the true matches."""
    inliers = ~problem.is_outlier
    return classify_pair(problem.x1, problem.x2, inliers, problem.K1, threshold)


@pytest.mark.parametrize("seed", range(5))
def test_classify_pair_on_two_view_problems(seed):
    options = {"noise_px": 0.5, "outlier_fraction": 0.1, "seed": seed}
    general = classify(two_view_problem(300, **options))
    assert general.config == "general" and general.h_ratio < 0.5, general.as_dict()
    planar = classify(two_view_problem(300, planar=True, **options))
    assert planar.config == "planar" and planar.h_ratio > 0.95, planar.as_dict()
    assert planar.rotation_ratio < 0.8
    rotation = classify(pure_rotation_problem(300, **options))
    assert rotation.config == "panoramic" and rotation.rotation_ratio > 0.95, rotation.as_dict()
    # The homography of a plane maps its true points, the rotation is the camera's turn.
    problem = two_view_problem(300, planar=True, **options)
    H = classify(problem).H
    assert np.median(transfer_errors(H, problem.x1_true, problem.x2_true)) < 0.3
    problem = pure_rotation_problem(300, **options)
    turn = classify(problem).R.T @ problem.R2 @ problem.R1.T
    assert np.degrees(np.arccos(min(1.0, (np.trace(turn) - 1) / 2))) < 0.1


def test_classify_pair_on_collinear_points():
    problem = two_view_problem(300, noise_px=0.5, seed=4)
    t = np.linspace(0, 1, 300)[:, None]
    for x in (problem.x1, problem.x2):  # points on one segment in each image
        x[:] = (
            [100.0, 120.0] + t * [600.0, 350.0] + np.random.default_rng(0).normal(0, 0.5, x.shape)
        )
    geometry = classify_pair(problem.x1, problem.x2, np.ones(300, bool), problem.K1, 1.5)
    assert geometry.config == "collinear" and geometry.line_ratio > 0.95


def test_the_homography_threshold_passes_as_many_true_matches_as_f():
    # 3 sigma on |N(0, sigma)| against HOMOGRAPHY_FACTOR * 3 sigma on a 2D Gaussian of
    # std sqrt(2) sigma per coordinate: both 99.73%.
    rng = np.random.default_rng(0)
    sampson = np.abs(rng.normal(0, 1, 200_000))
    transfer = np.linalg.norm(rng.normal(0, np.sqrt(2), (200_000, 2)), axis=1)
    assert abs(np.mean(sampson <= 3) - np.mean(transfer <= 3 * HOMOGRAPHY_FACTOR)) < 1e-3
    assert HOMOGRAPHY_FACTOR == pytest.approx(1.6213, abs=1e-4)


def test_the_message_names_every_configuration_and_its_pairs():
    configs = {(1, 2): "planar", (1, 3): "panoramic", (2, 3): "planar", (1, 4): "planar",
               (2, 4): "planar"}  # fmt: skip
    message = degenerate_pairs_message(configs)
    assert message.startswith(
        f"{START}of 5 pairs, 4 planar (1-2, 1-4, 2-3, ...), 1 panoramic (1-3). Planar: one "
        "homography explains their matches"
    ), message
    assert "Panoramic: a pure rotation explains their matches" in message
    assert "\n" not in message
