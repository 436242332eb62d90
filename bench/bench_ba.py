"""Benchmark: bundle adjustment, the course's reference beside Ceres (pycolmap) and scipy.

    python bench/bench_ba.py [--repeats 3] [--sizes 5x600,20x2000,50x10000]
                             [--loads idle,busy] [--cookbook-limit 120]

Problems: ``multi_view_scene(n_views, n_points, noise_px=1.0, seed=0)`` (cameras on an arc
around the points, most cameras see most points), started from the same perturbation for
every method: every camera but camera 0 turned by 1 degree and moved by 0.1 (scene units,
the scene is about 8 across), every point moved by 0.05 (standard deviations per axis).
The intrinsics are known and held. Methods:

- ours: ``solutions.sfm.bundle_adjustment.bundle_adjustment`` with its defaults
  (Levenberg-Marquardt, analytic Jacobian, Schur complement; camera 0 fixed and one
  coordinate of the centre of the camera farthest from it held; it stops when an accepted
  step lowers the cost by less than 1e-6 of it, or a step is under 1e-10 of the
  parameters; its BLAS threads are chosen for the problem, ``course/provided/threads.py``);
- Ceres, COLMAP defaults: ``pycolmap.create_default_bundle_adjuster(...).solve()``, i.e.
  Ceres with COLMAP's default ``BundleAdjustmentOptions`` (what ``pycolmap.bundle_adjustment``
  runs: function tolerance 0, gradient tolerance 1e-4, at most 100 iterations)
  on a Reconstruction with one PINHOLE camera of the problem's K, held fixed; gauge:
  image 1's pose constant and ``BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD``, which also
  holds one coordinate of a second image's translation (COLMAP's form of our gauge). Its
  time is the solve only, not building the Reconstruction;
- Ceres, our stopping rule: the same with ``function_tolerance = 1e-6`` and
  ``parameter_tolerance = 1e-10``, so both stop by the same rule (the ratios' reference);
- scipy cookbook: ``scipy.optimize.least_squares(method="trf", x_scale="jac", ftol=1e-4,
  jac_sparsity=...)`` as in the scipy cookbook "Large-scale bundle adjustment in scipy"
  (rotation vectors and translations, finite-difference Jacobian with the sparsity pattern;
  camera 0 held by leaving it out of the parameters, the scale left free as there). It is
  skipped on a problem where its time extrapolated from the previous size (linearly in the
  observations) passes ``--cookbook-limit`` seconds.

Columns: wall time (median of ``--repeats`` runs), the final cost ``1/2 sum of squared
residuals`` (px^2, computed the same way for every method; the gauge does not change it)
and its ratio to pycolmap's, the time ratio to pycolmap, and the peak memory of one more
run: the peak of Python's allocations (tracemalloc, which sees NumPy arrays but not Ceres'
C++ heap) and the growth of the peak resident set (``VmHWM`` after resetting it through
``/proc/self/clear_refs``, Linux only), which sees both; each in a fresh process, after the
problem is set up. Each method runs in its own process with the library defaults for its
threads (the ``threads`` column). Every problem runs ``idle`` and ``busy``: busy starts one
spinning process per CPU beside the solve, as a laptop running other jobs (the cookbook,
the naive baseline, runs idle only).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import scipy.sparse
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from course.provided.geometry import project  # noqa: E402
from data_synthetic.scenes import multi_view_scene  # noqa: E402
from solutions.sfm.bundle_adjustment import bundle_adjustment  # noqa: E402


def problem(n_views: int, n_points: int) -> dict:
    scene = multi_view_scene(n_views, n_points, noise_px=1.0, seed=0)
    rng = np.random.default_rng(1)
    Cs = scene.Cs + rng.normal(0.0, 0.1, scene.Cs.shape)
    Rs = Rotation.from_rotvec(rng.normal(0.0, np.radians(1.0), (n_views, 3))).as_matrix()
    Rs = Rs @ scene.Rs
    Cs[0], Rs[0] = scene.Cs[0], scene.Rs[0]
    X = scene.X + rng.normal(0.0, 0.05, scene.X.shape)
    return {"scene": scene, "Cs": Cs, "Rs": Rs, "X": X}


def cost(scene, Cs, Rs, X) -> float:
    total = 0.0
    for c in range(len(Cs)):
        here = scene.camera_idx == c
        r = project(scene.K, Cs[c], Rs[c], X[scene.point_idx[here]]) - scene.uv[here]
        total += 0.5 * float(np.sum(r**2))
    return total


# --- the methods: prepare(p) -> state (untimed), solve(state) -> (Cs, Rs, X, iterations) ---


def ours_prepare(p):
    s = p["scene"]
    return (p["Cs"], p["Rs"], p["X"], s.K, s.camera_idx, s.point_idx, s.uv)


def ours_solve(args):
    Cs, Rs, X, info = bundle_adjustment(*args)
    return Cs, Rs, X, info["iterations"]


def colmap_prepare(p, matched: bool = False):
    """Ceres with COLMAP's defaults, or (``matched``) with our stopping rule: a relative
    cost decrease under 1e-6 or a step under 1e-10 of the parameters' size."""
    import pycolmap

    s = p["scene"]
    K, (width, height) = s.K, s.image_size
    reconstruction = pycolmap.Reconstruction()
    camera = pycolmap.Camera(
        model="PINHOLE",
        width=width,
        height=height,
        params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]],
        camera_id=1,
    )
    reconstruction.add_camera_with_trivial_rig(camera)
    # Image c + 1 holds camera c's observations as its points2D, in observation order.
    keypoint = np.zeros(len(s.uv), dtype=np.int64)
    for c in range(len(p["Cs"])):
        mine = np.flatnonzero(s.camera_idx == c)
        keypoint[mine] = np.arange(len(mine))
        image = pycolmap.Image(
            name=f"{c + 1}.png", keypoints=s.uv[mine], camera_id=1, image_id=c + 1
        )
        R = p["Rs"][c]
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(R), -R @ p["Cs"][c])
        reconstruction.add_image_with_trivial_frame(image, pose)
    starts = np.searchsorted(s.point_idx, np.arange(len(p["X"]) + 1))  # sorted by point
    point_ids = []
    for j in range(len(p["X"])):
        track = pycolmap.Track()
        for o in range(starts[j], starts[j + 1]):
            track.add_element(int(s.camera_idx[o]) + 1, int(keypoint[o]))
        point_ids.append(reconstruction.add_point3D(p["X"][j], track))
    options, config = colmap_bundle_adjustment_setup(reconstruction, fixed_image=1)
    if matched:
        options.ceres.solver_options.function_tolerance = 1e-6
        options.ceres.solver_options.parameter_tolerance = 1e-10
    return pycolmap, reconstruction, options, config, point_ids, len(p["Cs"])


def colmap_bundle_adjustment_setup(reconstruction, fixed_image: int):
    """COLMAP's default bundle-adjustment options with the intrinsics held, and a config
    over every image of ``reconstruction`` with ``fixed_image``'s pose constant and
    ``TWO_CAMS_FROM_WORLD`` as the gauge; returns ``(options, config)``."""
    import pycolmap

    options = pycolmap.BundleAdjustmentOptions()
    options.refine_focal_length = False
    options.refine_principal_point = False
    options.refine_extra_params = False
    options.print_summary = False
    config = pycolmap.BundleAdjustmentConfig()
    for image_id in reconstruction.images:
        config.add_image(image_id)
    config.set_constant_rig_from_world_pose(reconstruction.image(fixed_image).frame_id)
    config.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)
    return options, config


def colmap_solve(state):
    pycolmap, reconstruction, options, config, point_ids, n_views = state
    summary = pycolmap.create_default_bundle_adjuster(options, config, reconstruction).solve()
    steps = summary.ceres_summary
    Rs = np.array(
        [reconstruction.image(c + 1).cam_from_world().rotation.matrix() for c in range(n_views)]
    )
    Cs = np.array([reconstruction.image(c + 1).projection_center() for c in range(n_views)])
    X = np.array([reconstruction.point3D(i).xyz for i in point_ids])
    return Cs, Rs, X, steps.num_successful_steps + steps.num_unsuccessful_steps


def rotate(points, rotation_vectors):
    """Rodrigues' formula, one rotation vector per point."""
    theta = np.linalg.norm(rotation_vectors, axis=1, keepdims=True)
    k = rotation_vectors / np.where(theta > 0, theta, 1.0)
    cos, sin = np.cos(theta), np.sin(theta)
    dot = np.sum(points * k, axis=1, keepdims=True)
    return cos * points + sin * np.cross(k, points) + (1 - cos) * dot * k


def cookbook_prepare(p):
    s = p["scene"]
    n_views, n_points = len(p["Cs"]), len(p["X"])
    rotation = Rotation.from_matrix(p["Rs"]).as_rotvec()
    translation = -np.einsum("vij,vj->vi", p["Rs"], p["Cs"])
    camera0 = np.concatenate([rotation[0], translation[0]])
    n_free = n_views - 1
    # Jacobian sparsity: observation k's two residuals depend on its camera (unless camera
    # 0, which is held) and its point.
    i = np.arange(len(s.uv))
    A = scipy.sparse.lil_matrix((2 * len(s.uv), 6 * n_free + 3 * n_points), dtype=int)
    free = s.camera_idx > 0
    for a in range(6):
        A[2 * i[free], 6 * (s.camera_idx[free] - 1) + a] = 1
        A[2 * i[free] + 1, 6 * (s.camera_idx[free] - 1) + a] = 1
    for a in range(3):
        A[2 * i, 6 * n_free + 3 * s.point_idx + a] = 1
        A[2 * i + 1, 6 * n_free + 3 * s.point_idx + a] = 1
    x0 = np.concatenate([np.hstack([rotation[1:], translation[1:]]).ravel(), p["X"].ravel()])
    return s, camera0, n_free, n_points, A, x0


def cookbook_unpack(state, params):
    s, camera0, n_free, n_points, _, _ = state
    cameras = np.vstack([camera0, params[: 6 * n_free].reshape(n_free, 6)])
    return cameras, params[6 * n_free :].reshape(n_points, 3)


def cookbook_solve(state):
    s = state[0]
    K = s.K

    def residuals(params):
        cameras, X = cookbook_unpack(state, params)
        camera = cameras[s.camera_idx]
        Y = rotate(X[s.point_idx], camera[:, :3]) + camera[:, 3:]
        uv = (Y[:, :2] / Y[:, 2:]) @ K[:2, :2].T + K[:2, 2]
        return (uv - s.uv).ravel()

    result = least_squares(
        residuals, state[5], jac_sparsity=state[4], x_scale="jac", ftol=1e-4, method="trf"
    )
    cameras, X = cookbook_unpack(state, result.x)
    Rs = Rotation.from_rotvec(cameras[:, :3]).as_matrix()
    Cs = -np.einsum("vji,vj->vi", Rs, cameras[:, 3:])
    return Cs, Rs, X, result.nfev


# name: (prepare, solve, the threads it runs with). Ours picks its BLAS threads for the
# problem (course/provided/threads.py: one below 2,000 unknowns in the reduced camera
# system); Ceres runs as COLMAP sets it up, with its own threads on every core.
METHODS = {
    "ours (LM + Schur)": (ours_prepare, ours_solve, "BLAS: chosen (1 here)"),
    "Ceres, COLMAP defaults": (colmap_prepare, colmap_solve, "Ceres: all cores"),
    "Ceres, our stopping rule": (
        lambda p: colmap_prepare(p, matched=True), colmap_solve, "Ceres: all cores"),
    "scipy cookbook (trf)": (cookbook_prepare, cookbook_solve, "BLAS: default"),
}  # fmt: skip
REFERENCE = "Ceres, our stopping rule"  # the ratios' denominator, at the same load


# --- measurement ---------------------------------------------------------------------------


def _status_kb(field: str) -> int | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1])
    except OSError:
        pass
    return None


def peak_memory(solve, state) -> tuple[float, float]:
    """(peak traced MB, peak resident-set growth MB or NaN) of one ``solve(state)``."""
    rss_before = _status_kb("VmRSS")
    try:
        Path("/proc/self/clear_refs").write_text("5")  # resets VmHWM to the current RSS
    except OSError:
        rss_before = None
    tracemalloc.start()
    try:
        solve(state)
        traced = tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()
    peak = _status_kb("VmHWM")
    rss = (peak - rss_before) / 1024 if rss_before is not None and peak is not None else np.nan
    return traced, rss


def measure(name: str, n_views: int, n_points: int, repeats: int) -> dict:
    """Memory of a first run, then the median time of ``repeats`` runs, in this process."""
    prepare, solve, _ = METHODS[name]
    p = problem(n_views, n_points)
    traced, rss = peak_memory(solve, prepare(p))  # first: a used heap would hide the growth
    times = []
    for _ in range(repeats):
        state = prepare(p)
        began = time.perf_counter()
        Cs, Rs, X, iterations = solve(state)
        times.append(time.perf_counter() - began)
    return {
        "time": statistics.median(times),
        "cost": cost(p["scene"], Cs, Rs, X),
        "iterations": int(iterations),
        "traced": traced,
        "rss": rss,
    }


def measure_in_a_fresh_process(name: str, n_views: int, n_points: int, repeats: int) -> dict:
    """``measure`` in a new Python process (BLAS and Ceres threads at their defaults)."""
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    command = [sys.executable, __file__, "--measure", name, "--sizes", f"{n_views}x{n_points}"]
    command += ["--repeats", str(repeats)]
    done = subprocess.run(command, capture_output=True, text=True, env=env)
    if done.returncode != 0:
        raise RuntimeError(f"{name} on {n_views}x{n_points} failed:\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


@contextlib.contextmanager
def load(kind: str):
    """``idle``: nothing; ``busy``: one spinning process per CPU for the duration."""
    spinners = []
    if kind == "busy":
        spin = [sys.executable, "-c", "while True: pass"]
        spinners = [subprocess.Popen(spin) for _ in range(os.cpu_count() or 1)]
        time.sleep(1.0)  # let them take the cores
    try:
        yield
    finally:
        for spinner in spinners:
            spinner.kill()
            spinner.wait()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per method (median)")
    parser.add_argument("--sizes", default="5x600,20x2000,50x10000", help="VIEWSxPOINTS,...")
    parser.add_argument("--loads", default="idle,busy", help="idle, busy or both")
    parser.add_argument("--cookbook-limit", type=float, default=120.0, help="seconds, see above")
    parser.add_argument("--measure", choices=list(METHODS), help=argparse.SUPPRESS)
    args = parser.parse_args()
    sizes = [tuple(int(n) for n in size.split("x")) for size in args.sizes.split(",")]
    loads = args.loads.split(",")
    if not set(loads) <= {"idle", "busy"}:
        parser.error(f"--loads: idle and/or busy, got {args.loads!r}")
    if args.measure:  # the child process of measure_in_a_fresh_process
        print(json.dumps(measure(args.measure, *sizes[0], args.repeats)))
        return
    try:
        import pycolmap  # noqa: F401
    except ImportError:
        sys.exit("pycolmap is not installed (pip install -e '.[bench]'); it is the reference here")

    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at the start")
    header = (
        f"{'problem':<40} {'load':<5} {'method':<25} {'threads':<22} {'time s':>8} "
        f"{'iters':>5} {'final cost':>13} {'cost ratio':>10} {'time ratio':>10} "
        f"{'traced MB':>9} {'RSS+ MB':>8}"
    )
    lines = [header, "-" * len(header)]
    cookbook_rate = None  # seconds per observation on the previous size
    for n_views, n_points in sizes:
        p = problem(n_views, n_points)
        n_obs = len(p["scene"].uv)
        label = f"{n_views} cameras x {n_points} points ({n_obs} obs.)"
        print(f"{label}: initial cost {cost(p['scene'], p['Cs'], p['Rs'], p['X']):.6g}", flush=True)
        for kind in loads:
            results = {}
            for name in METHODS:
                expected = cookbook_rate * n_obs if cookbook_rate else 0.0
                if name.startswith("scipy") and (kind == "busy" or expected > args.cookbook_limit):
                    continue  # the cookbook is the naive baseline: idle only, and bounded
                with load(kind):
                    results[name] = measure_in_a_fresh_process(name, n_views, n_points,
                                                               args.repeats)  # fmt: skip
                print(f"  {kind}, {name}: {results[name]['time']:.3f} s", flush=True)
                if name.startswith("scipy"):
                    cookbook_rate = results[name]["time"] / n_obs
            base = results[REFERENCE]
            for name, r in results.items():
                lines.append(
                    f"{label:<40} {kind:<5} {name:<25} {METHODS[name][2]:<22} "
                    f"{r['time']:>8.3f} {r['iterations']:>5} {r['cost']:>13.8g} "
                    f"{r['cost'] / base['cost']:>10.6f} {r['time'] / base['time']:>10.2f} "
                    f"{r['traced']:>9.1f} {r['rss']:>8.1f}"
                )
    print()
    print("\n".join(lines))
    print(
        f"\ntime: median of {args.repeats} runs (Ceres: the solve, not building the "
        "Reconstruction); ratios: to Ceres with our stopping rule at the same load; iters: "
        "LM iterations (Ceres: successful and unsuccessful steps; scipy: cost evaluations); "
        "busy: one spinning process per CPU beside the solve; traced MB: tracemalloc peak "
        "(Python and NumPy allocations, not Ceres' C++ heap); RSS+ MB: growth of the peak "
        f"resident set in the first run; load average {os.getloadavg()[0]:.2f} at the end"
    )


if __name__ == "__main__":
    main()
