"""Benchmark: robust fundamental matrix, the course's RANSAC beside OpenCV and pycolmap.

    python bench/bench_fundamental.py [--repeats 5] [--random-scenes 20] [--grading 3]

Scenes: every image pair of the bundled building (its default noise and outliers), and
random two-view problems with 500 matches, 1 px noise and 30% outliers. Every method gets
the same threshold (3 px); ours and pycolmap threshold the Sampson distance, OpenCV the
distance to the epipolar lines. Columns, per scene group and method:

- recall: the fraction of the true matches marked inlier (median over scenes);
- outliers accepted: the true outliers marked inlier, all scenes of the group together,
  averaged over the seeded runs (a wrong match that happens to lie on its epipolar line
  cannot be told from a right one);
- Sampson: the mean Sampson distance of the true matches (as observed, noisy) under the
  returned F, averaged over scenes, and its ratio to the best method's;
- clean: the same for the noise-free projections (random scenes only): F's own error;
- time: the median wall time of one call, and its ratio to ours.

pycolmap runs twice: with its defaults, and with our stopping rule (confidence 0.999, the
number of samples that confidence needs at the best inlier ratio so far, at most 2,000),
so that the times compare the same amount of work.

``--grading N`` also times ``pytest course/ --solutions`` N times (median).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from course.data.sfm_dataset import load_sfm_dataset  # noqa: E402
from course.data.sfm_truth import load_sfm_ground_truth, pair_outliers  # noqa: E402
from data_synthetic import BUNDLED_DIR  # noqa: E402
from data_synthetic.scenes import random_intrinsics, sampson_error_px, two_view_problem  # noqa: E402
from solutions.sfm.ransac import get_inliers_ransac  # noqa: E402

THRESHOLD = 3.0


def ours(x1, x2, seed):
    return get_inliers_ransac(x1, x2, threshold=THRESHOLD, rng=seed)


def opencv(method):
    def run(x1, x2, seed):
        cv2.setRNGSeed(seed)
        F, mask = cv2.findFundamentalMat(x1, x2, method, THRESHOLD, 0.999, 2000)
        return F[:3], mask.ravel().astype(bool)

    return run


def colmap(matched: bool = False):
    """pycolmap's LO-RANSAC with its defaults (confidence 0.9999, at least 1,000 samples,
    the number of samples needed times 3), or (``matched``) with our stopping rule:
    confidence 0.999, no minimum, the number needed, at most 2,000 samples."""

    def run(x1, x2, seed):
        import pycolmap

        options = pycolmap.RANSACOptions()
        options.max_error = THRESHOLD
        options.random_seed = seed
        if matched:
            options.confidence = 0.999
            options.min_num_trials = 0
            options.max_num_trials = 2000
            options.dyn_num_trials_multiplier = 1.0
        result = pycolmap.estimate_fundamental_matrix(x1, x2, options)
        return result["F"], np.asarray(result["inlier_mask"], dtype=bool)

    return run


def methods() -> dict:
    table = {
        "ours (8-point RANSAC)": ours,
        "cv2 FM_RANSAC": opencv(cv2.FM_RANSAC),
        "cv2 USAC_MAGSAC": opencv(cv2.USAC_MAGSAC),
    }
    try:
        import pycolmap  # noqa: F401

        table["pycolmap LO-RANSAC"] = colmap()
        table["pycolmap, our stopping"] = colmap(matched=True)
    except ImportError:
        print("pycolmap is not installed (pip install -e '.[bench]'): its rows are left out")
    return table


def scenes(n_random: int):
    """(group, x1, x2, is_outlier, x1_clean or None, x2_clean or None)."""
    dataset = load_sfm_dataset(BUNDLED_DIR)
    truth = load_sfm_ground_truth(BUNDLED_DIR)
    for i, j in dataset.pairs():
        x1, x2, _ = dataset.pair(i, j)
        yield "building pairs", x1, x2, pair_outliers(dataset, truth, i, j), None, None
    for seed in range(n_random):
        K = random_intrinsics(np.random.default_rng(seed))
        p = two_view_problem(500, K=K, noise_px=1.0, outlier_fraction=0.3, seed=1000 + seed)
        yield "random, 1 px, 30% outliers", p.x1, p.x2, p.is_outlier, p.x1_true, p.x2_true


def measure(run, scene, repeats: int) -> dict:
    """Accuracy averaged over ``repeats`` seeded runs, and their median time."""
    _, x1, x2, outlier, c1, c2 = scene
    runs = []
    for seed in range(repeats):
        start = time.perf_counter()
        F, inliers = run(x1, x2, seed)
        seconds = time.perf_counter() - start
        runs.append(
            {
                "recall": float(np.mean(inliers[~outlier])),
                "accepted": float(np.sum(inliers[outlier])),
                "sampson": float(np.mean(sampson_error_px(F, x1[~outlier], x2[~outlier]))),
                "clean": float(np.mean(sampson_error_px(F, c1, c2))) if c1 is not None else np.nan,
                "time": seconds,
            }
        )
    result = {key: float(np.mean([r[key] for r in runs])) for key in runs[0]}
    result["time"] = statistics.median(r["time"] for r in runs)
    result["outliers"] = int(np.sum(outlier))
    return result


def time_grading(runs: int) -> float:
    env = {k: v for k, v in os.environ.items() if k != "COURSE_IMPL"}
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "pytest", "course/", "--solutions", "-q"],
            cwd=ROOT,
            env=env,
            check=True,
            capture_output=True,
        )
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--repeats", type=int, default=5, help="seeded calls per scene (mean accuracy, median time)"
    )
    parser.add_argument("--random-scenes", type=int, default=20)
    parser.add_argument("--grading", type=int, default=3, help="runs of the reference grading")
    args = parser.parse_args()

    table = methods()
    results: dict[tuple[str, str], list[dict]] = {}
    for scene in scenes(args.random_scenes):
        for name, run in table.items():
            results.setdefault((scene[0], name), []).append(measure(run, scene, args.repeats))

    header = (
        f"{'scenes':<28} {'method':<22} {'recall':>7} {'outliers accepted':>19} "
        f"{'Sampson px':>10} {'/best':>6} {'clean px':>9} {'time ms':>8} {'/ours':>6}"
    )
    print(header)
    print("-" * len(header))
    for group in dict.fromkeys(g for g, _ in results):
        rows = {name: results[(group, name)] for name in table}
        summary = {
            name: {
                "recall": np.median([r["recall"] for r in runs]),
                "accepted": sum(r["accepted"] for r in runs),
                "outliers": sum(r["outliers"] for r in runs),
                "sampson": np.mean([r["sampson"] for r in runs]),
                "clean": np.mean([r["clean"] for r in runs]),
                "time": np.median([r["time"] for r in runs]),
            }
            for name, runs in rows.items()
        }
        best = min(s["sampson"] for s in summary.values())
        base = summary["ours (8-point RANSAC)"]["time"]
        for name, s in summary.items():
            clean = "-" if np.isnan(s["clean"]) else f"{s['clean']:.4f}"
            print(
                f"{group:<28} {name:<22} {s['recall']:>7.2%} "
                f"{s['accepted']:>5.1f}/{s['outliers']:<5} {s['accepted'] / s['outliers']:>7.2%} "
                f"{s['sampson']:>10.4f} {s['sampson'] / best:>6.3f} {clean:>9} "
                f"{1000 * s['time']:>8.2f} {s['time'] / base:>6.2f}"
            )
    print(f"\nthreshold {THRESHOLD} px for every method; {args.repeats} seeded calls per scene")
    if args.grading:
        seconds = time_grading(args.grading)
        print(
            f"reference grading, pytest course/ --solutions: {seconds:.1f} s "
            f"(median of {args.grading})"
        )


if __name__ == "__main__":
    main()
