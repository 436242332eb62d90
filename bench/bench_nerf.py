"""Benchmark: the course's NeRF trainer beside the original configuration, at equal time.

    python bench/bench_nerf.py [--minutes 5] [--long 15] [--ablation-minutes 2]
                               [--only ROW ...] [--out DIR]
    python bench/bench_nerf.py --profile [--steps 30]
    python bench/bench_nerf.py --busy [--busy-minutes 0.5] [--repeats 3]

Data: the bundled 100 x 100 Blender-format scene (``data_synthetic/nerf_scene``: 100
train, 20 test views, white background), the reference implementation. Each row trains in
a process of its own (so its peak memory is its own) for a budget of training time, then
renders the 20 test views. Rows:

- ``ours cpu``: the ``cpu`` preset (what ``course nerf train`` and the demo use), for
  ``--minutes`` and for ``--long`` minutes;
- ``port``: the original configuration as the widely used PyTorch port of NeRF ships it:
  8 x 256 MLP, 64 coarse + 128 fine samples with two networks, 1024 rays a batch, Adam at
  5e-4 (its decay over 250k steps leaves it constant here), ReLU density, a centre crop
  for its first 500 steps, no occupancy grid;
- ``small``: the same port with a small network: 4 x 64, 32 + 32 samples, 1024 rays, lr
  2e-3 (ReLU density, one network per pass);
- ablations of ``ours cpu``, each changing one thing, for ``--ablation-minutes``, beside
  ``ours cpu`` trained for as long:
  ``no encoding`` (positions and directions fed raw: 0 frequencies), ``no hierarchical``
  (no fine pass: the coarse pass takes all the samples, 128), ``no grid`` (no occupancy
  grid), ``crop warm-up`` (the first 5% of the budget on the central half of the images).

Columns: steps, steps/s, the PSNR on 2048 fixed test rays after 1, 2, 5 (10, 15) minutes
of training (the curve, the same rays for every row), the test PSNR and SSIM of the 20
full test views at the end (5 evenly spaced ones for ``port``, whose render takes many
minutes), peak resident memory (MB), and the difference to ``port`` of the curve's last
PSNR in dB. Training time
excludes the curve's evaluations and the final renders.

``--profile`` splits the time of one training step of ``ours cpu`` (after a short
training, so that the occupancy grid has found the empty space) between sampling
(``sample_along_rays``, ``sample_pdf``), the MLP's forward pass (the grid's lookups
included), volume rendering, the backward pass and the optimizer, as the median over
``--steps`` steps of the same code path as ``train_step``.

``--busy`` measures the trainer's steps per second on a machine that is not idle: the
``cpu`` preset of ``course nerf train`` for ``--busy-minutes`` of training (no evaluation),
idle and with one busy loop per core (``python -c "while True: pass"``), with torch's
OpenMP threads waiting passively
(the course's policy, ``course/provided/threads.py``) and with libgomp's default (spin,
then sleep; torch imported before ``course``), each the median of ``--repeats`` runs in
fresh processes. Target: busy at least 0.35 times idle (the fair share of 2 cores shared
with 2 other processes is 0.5), and idle no slower than with the default.

Targets (from the issue): ``ours cpu`` at least 26 dB within 5 minutes and 30 dB within
15 on a 2-core CPU, beating ``port`` and ``small``; without the encoding clearly worse.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

ROWS = {
    # name: (preset overrides, network variant)
    "ours cpu": ({}, None),
    "port": (
        {
            "depth": 8, "width": 256, "skips": (4,), "pos_freqs": 10, "dir_freqs": 4,
            "n_coarse": 64, "n_fine": 128, "separate_fine": True, "batch_rays": 1024,
            "lr": 5e-4, "lr_final": 5e-4, "occupancy_grid": False,
            "precrop_steps": 500, "precrop_budget": 0.0,
        },
        "relu",
    ),
    "small": (
        {
            "depth": 4, "width": 64, "skips": (), "pos_freqs": 10, "dir_freqs": 4,
            "n_coarse": 32, "n_fine": 32, "separate_fine": True, "batch_rays": 1024,
            "lr": 2e-3, "lr_final": 2e-3, "occupancy_grid": False, "precrop_budget": 0.0,
        },
        "relu",
    ),
    "no encoding": ({"pos_freqs": 0, "dir_freqs": 0}, None),
    "no hierarchical": ({"n_coarse": 128, "n_fine": 0}, None),
    "no grid": ({"occupancy_grid": False}, None),
    "crop warm-up": ({"precrop_budget": 0.05}, None),
}  # fmt: skip


MAIN_ROWS = ("ours cpu", "port", "small")  # trained for --minutes; the others are ablations

# Rows whose final render would take many minutes (no grid, a large MLP) are scored on
# this many evenly spaced test views; the curve's 2048 test rays are the same for all rows.
EVAL_VIEWS = {"port": 5}


def relu_nerf():
    """The reference NeRF with the port's ReLU density (dead where its input is negative)."""
    import torch
    import torch.nn.functional as F

    from solutions.nerf.encoding import positional_encoding
    from solutions.nerf.model import NeRF

    class ReluNeRF(NeRF):
        def forward(self, x, d):
            gamma_x = positional_encoding(x, self.pos_freqs)
            h = gamma_x
            for i, layer in enumerate(self.layers):
                h = F.relu(layer(h))
                if i in self.skips:
                    h = torch.cat([gamma_x, h], dim=-1)
            sigma = F.relu(self.sigma_head(h)[..., 0])
            gamma_d = positional_encoding(F.normalize(d, dim=-1), self.dir_freqs)
            h = F.relu(self.view(torch.cat([self.feature(h), gamma_d], dim=-1)))
            return torch.sigmoid(self.rgb_head(h)), sigma

    return ReluNeRF


def run_one(name: str, minutes: float, out: Path, seed: int) -> dict:
    """Train row ``name`` in this process; returns its metrics and peak memory."""
    from course import impl
    from course.engine.nerf_train import TrainOptions, train
    from data_synthetic import NERF_SCENE_DIR

    impl.use_solutions()
    overrides, variant = ROWS[name]
    network = relu_nerf() if variant == "relu" else None
    options = TrainOptions(
        data=NERF_SCENE_DIR, out=out, preset="cpu", max_minutes=minutes, seed=seed,
        progress=False, orbit=False, overrides=dict(overrides), network=network,
        eval_views=EVAL_VIEWS.get(name),
    )  # fmt: skip
    metrics = train(options)
    metrics["peak_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return metrics


def profile(steps: int, warm_up: int = 300) -> None:
    """Print the median time of each part of a training step (see the module docstring)."""
    import statistics
    import time

    import torch
    import torch.nn.functional as F

    from course import impl
    from course.engine import nerf_train
    from course.engine.nerf_config import PRESETS
    from course.engine.occupancy import OccupancyGrid, SkipEmpty
    from data_synthetic import NERF_SCENE_DIR

    impl.use_solutions()
    from solutions.nerf import model as model_module
    from solutions.nerf import rendering

    device = nerf_train.pick_device()
    preset = PRESETS["cpu"]
    views = nerf_train.load_views(NERF_SCENE_DIR, "train", device)
    coarse, _ = nerf_train.build_models(preset, device)
    centre, half_size = nerf_train.views_cube(views)
    grid = OccupancyGrid(centre, half_size, preset.grid_resolution, device=device)
    grid.carve(views.c2w, views.K, views.alphas)
    field = SkipEmpty(coarse, grid)
    optimizer = torch.optim.Adam(coarse.parameters(), lr=preset.lr)
    rays_o, rays_d = views.rays_o.reshape(-1, 3), views.rays_d.reshape(-1, 3)
    target = views.rgb.reshape(-1, 3)
    generator = torch.Generator().manual_seed(0)
    for step in range(warm_up):
        index = torch.randint(len(rays_o), (preset.batch_rays,), generator=generator)
        model_module.train_step(field, None, optimizer, rays_o[index], rays_d[index],
                                target[index], views.near, views.far, preset.n_coarse,
                                preset.n_fine, True, generator)  # fmt: skip
        if step % 16 == 15:
            grid.refresh(nerf_train._density_fn(coarse), 1 / 64, generator)
    per_step: dict[str, list[float]] = {}
    current: dict[str, float] = {}

    def timed(name, function, *args, **kwargs):
        start = time.perf_counter()
        result = function(*args, **kwargs)
        current[name] = current.get(name, 0.0) + time.perf_counter() - start
        return result

    for _ in range(steps):
        index = torch.randint(len(rays_o), (preset.batch_rays,), generator=generator)
        o, d, rgb = rays_o[index], rays_d[index], target[index]
        current.clear()
        start = time.perf_counter()
        optimizer.zero_grad(set_to_none=True)
        t = timed("sampling", rendering.sample_along_rays, views.near, views.far, len(o),
                  preset.n_coarse, True, generator)  # fmt: skip
        outputs = []
        for fine_pass in (False, True):
            if fine_pass:
                middles = 0.5 * (t[:, 1:] + t[:, :-1])
                weights = outputs[0]["weights"][:, 1:-1]
                t_fine = timed("sampling", rendering.sample_pdf, middles, weights, preset.n_fine,
                               False, generator)  # fmt: skip
                t = torch.sort(torch.cat([t, t_fine], 1), 1).values
            points = o[:, None] + t[..., None] * d[:, None]
            colour, sigma = timed("MLP forward", field, points, d[:, None].expand_as(points))
            outputs.append(
                timed("volume rendering", rendering.volume_render, colour, sigma, t, d, True)
            )
        loss = F.mse_loss(outputs[0]["rgb"], rgb) + F.mse_loss(outputs[1]["rgb"], rgb)
        timed("backward", loss.backward)
        timed("optimizer", optimizer.step)
        current["step"] = time.perf_counter() - start
        for name, value in current.items():
            per_step.setdefault(name, []).append(value)
    total = statistics.median(per_step["step"])
    evaluated = 100 * field.evaluated / max(field.asked, 1)
    print(
        f"one step of ours cpu ({preset.batch_rays} rays, {preset.n_coarse} + {preset.n_fine} "
        f"samples, grid {100 * grid.occupied_fraction():.1f}% occupied, {evaluated:.0f}% of "
        "the samples evaluated):"
    )
    print("| part | median ms | share |")
    print("|---|---|---|")
    for name in ("sampling", "MLP forward", "volume rendering", "backward", "optimizer"):
        value = statistics.median(per_step[name])
        print(f"| {name} | {1000 * value:.1f} | {100 * value / total:.0f}% |")
    print(f"| whole step | {1000 * total:.1f} | 100% |")


def _steps_per_second(policy: str, minutes: float, out: Path) -> float:
    """The ``cpu`` preset's training steps per second, trained in a new process."""
    # libgomp reads its wait policy when torch loads it: torch imported first keeps the default.
    first = "import torch; " if policy == "default" else ""
    code = (
        f"{first}from course import impl; impl.use_solutions(); "
        "from course.engine.nerf_train import TrainOptions, train; "
        "from data_synthetic import NERF_SCENE_DIR; "
        f"train(TrainOptions(data=NERF_SCENE_DIR, out={str(out)!r}, preset='cpu', "
        f"max_minutes={minutes}, seed=0, progress=False, evaluate=False, orbit=False))"
    )
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, env=env, cwd=ROOT)
    metrics = json.loads((out / "metrics.json").read_text())
    return metrics["iterations"] / metrics["seconds"]


def busy(minutes: float, repeats: int, base: Path) -> None:
    """Print steps/s idle and busy, per thread policy (see the module docstring)."""
    import statistics

    rates: dict[tuple[str, str], float] = {}
    for load in ("idle", "busy"):
        burners = []
        if load == "busy":
            burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
                       for _ in range(os.cpu_count() or 2)]  # fmt: skip
        try:
            for policy in ("passive", "default"):
                runs = []
                for repeat in range(repeats):
                    print(f"{load} {policy} {repeat + 1}/{repeats} ...", file=sys.stderr)
                    runs.append(_steps_per_second(policy, minutes, base / f"{load}_{policy}"))
                rates[load, policy] = statistics.median(runs)
        finally:
            for burner in burners:
                burner.kill()
    print(f"steps/s of course nerf train --preset cpu, median of {repeats} runs of "
          f"{minutes:g} min, {os.cpu_count()} cores; busy: a busy loop per core")  # fmt: skip
    print("| OpenMP threads wait | idle steps/s | busy steps/s | busy / idle |")
    print("|---|---|---|---|")
    for policy, label in (("passive", "passively (the course)"), ("default", "by spinning")):
        idle, loaded = rates["idle", policy], rates["busy", policy]
        print(f"| {label} | {idle:.2f} | {loaded:.2f} | {loaded / idle:.2f} |")


def at(curve: list[dict], seconds: float) -> float | None:
    """The curve's PSNR at the last point no later than ``seconds`` (None if it ended before)."""
    if not curve or curve[-1]["seconds"] < seconds - 5:
        return None
    return max((p for p in curve if p["seconds"] <= seconds + 1e-6), key=lambda p: p["seconds"])[
        "psnr"
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=5.0, help="budget of every row")
    parser.add_argument("--long", type=float, default=15.0, help="the long run of ours (0: none)")
    parser.add_argument(
        "--ablation-minutes", type=float, default=2.0, help="budget of the ablation rows"
    )
    parser.add_argument("--only", nargs="*", choices=list(ROWS), help="rows to run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="keep the runs here")
    parser.add_argument("--profile", action="store_true", help="time the parts of a step")
    parser.add_argument("--steps", type=int, default=30, help="steps timed by --profile")
    parser.add_argument("--busy", action="store_true", help="steps/s idle and on busy cores")
    parser.add_argument("--busy-minutes", type=float, default=0.5, help="budget of --busy runs")
    parser.add_argument("--repeats", type=int, default=3, help="runs per --busy row")
    parser.add_argument("--one", help=argparse.SUPPRESS)  # internal: run one row, print JSON
    args = parser.parse_args()

    if args.profile:
        profile(args.steps)
        return
    if args.busy:
        busy(args.busy_minutes, args.repeats, args.out or Path(tempfile.mkdtemp(prefix="busy_")))
        return
    if args.one:
        metrics = run_one(args.one, args.minutes, args.out, args.seed)
        print("METRICS " + json.dumps(metrics))
        return

    chosen = args.only or list(ROWS)
    runs = [(name, args.minutes) for name in chosen if name in MAIN_ROWS]
    if args.long and "ours cpu" in chosen:
        runs.insert(1, ("ours cpu", args.long))
    ablations = [(name, args.ablation_minutes) for name in chosen if name not in MAIN_ROWS]
    if ablations and args.ablation_minutes != args.minutes:
        ablations.insert(0, ("ours cpu", args.ablation_minutes))
    runs += ablations
    base = args.out or Path(tempfile.mkdtemp(prefix="bench_nerf_"))
    results = []
    for name, minutes in runs:
        out = base / f"{name.replace(' ', '_')}_{minutes:g}min"
        print(f"training {name} for {minutes:g} min ...", file=sys.stderr, flush=True)
        command = [sys.executable, __file__, "--one", name, "--minutes", str(minutes),
                   "--out", str(out), "--seed", str(args.seed)]  # fmt: skip
        text = subprocess.run(command, check=True, capture_output=True, text=True).stdout
        line = next(x for x in text.splitlines() if x.startswith("METRICS "))
        results.append((name, minutes, json.loads(line[len("METRICS ") :])))

    port = next((m["curve"][-1]["psnr"] for n, _, m in results if n == "port"), None)
    marks = [60, 120, 300] + ([600, 900] if args.long >= 15 else [])
    header = (
        ["row", "min", "steps", "steps/s"]
        + [f"@{s // 60}min" for s in marks]
        + ["test PSNR", "SSIM", "peak MB", "vs port"]
    )
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for name, minutes, m in results:
        curve = [at(m["curve"], s) for s in marks]
        cells = [
            name, f"{minutes:g}", str(m["iterations"]), f"{m['iterations_per_second']:.2f}",
            *("" if v is None else f"{v:.2f}" for v in curve),
            f"{m['test_psnr']:.2f}", f"{m['test_ssim']:.3f}", f"{m['peak_mb']:.0f}",
            "" if port is None else f"{m['curve'][-1]['psnr'] - port:+.2f} dB",
        ]  # fmt: skip
        print("| " + " | ".join(cells) + " |")
    for name, minutes, m in results:
        if "occupancy" in m:
            o = m["occupancy"]
            print(
                f"{name} {minutes:g} min: occupancy grid {100 * o['occupied_fraction']:.1f}% "
                f"occupied, {100 * o['samples_evaluated_fraction']:.1f}% of the samples "
                "evaluated by the MLP"
            )
    print(f"runs in {base}/")


if __name__ == "__main__":
    main()
