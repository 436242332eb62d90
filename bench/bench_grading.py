"""Benchmark: the time of the reference's grading, ``pytest course/ --solutions``.

    python bench/bench_grading.py [--repeats 3]

Run it on an idle machine: its times are wall times, and other work on the cores would be
in them. Each run is a fresh ``python -m pytest course/ --solutions`` in this checkout,
as a student or Gradescope starts it; it must score 100%. Rows: the whole grading, then
each module, the sum of its tests' durations (from the ``results.json`` the grader
writes, so without pytest's start and torch's import). Columns: the median, the fastest
and the slowest of the runs in seconds, the CPU seconds (user and system) of the
grading process (the whole grading only), and the target with its verdict.

Target: the whole grading in under 40 s on a 2-core machine (the spec asks for well under
a minute). This was a unit test of ``tests/test_autograder.py`` until it failed on a
loaded machine: a time is measured here, where the machine is known to be idle.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TARGET_S = 40.0


def grade_once() -> tuple[float, float, dict[str, float]]:
    """One reference grading: its wall and CPU seconds, and seconds per module."""
    env = {k: v for k, v in os.environ.items() if k != "COURSE_IMPL"}
    with tempfile.TemporaryDirectory(prefix="bench-grading-") as scratch:
        results = Path(scratch) / "results.json"
        command = [sys.executable, "-m", "pytest", "course/", "--solutions", "-q"]
        command += ["-p", "no:cacheprovider", "--gradescope", str(results)]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.perf_counter()
        done = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - start
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if done.returncode != 0:
            sys.exit(
                f"the reference grading failed (pytest exit {done.returncode}):\n"
                + (done.stdout + done.stderr)[-3000:]
            )
        data = json.loads(results.read_text())
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    modules: dict[str, float] = {}
    for test in data["tests"]:
        module = re.match(r"(Module \d+: .*?): ", test["name"])
        label = module.group(1) if module else test["name"]
        modules[label] = modules.get(label, 0.0) + test.get("execution_time", 0.0)
    return wall, cpu, modules


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3, help="gradings (median, min, max)")
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error("--repeats must be at least 1")

    runs = [grade_once() for _ in range(args.repeats)]
    walls = [wall for wall, _, _ in runs]
    cpus = [cpu for _, cpu, _ in runs]
    labels = list(dict.fromkeys(label for _, _, modules in runs for label in modules))

    width = max([len("whole grading (wall)")] + [len(label) for label in labels])
    header = (
        f"{'part':<{width}} {'median s':>9} {'min s':>7} {'max s':>7} {'CPU s':>7} {'target':>8}"
    )
    print(header)
    print("-" * len(header))
    median = statistics.median(walls)
    verdict = "ok" if median < TARGET_S else "OVER"
    print(
        f"{'whole grading (wall)':<{width}} {median:>9.1f} {min(walls):>7.1f} "
        f"{max(walls):>7.1f} {statistics.median(cpus):>7.1f} {f'< {TARGET_S:g} s':>8} {verdict}"
    )
    for label in labels:
        seconds = [modules.get(label, 0.0) for _, _, modules in runs]
        print(
            f"{label:<{width}} {statistics.median(seconds):>9.2f} {min(seconds):>7.2f} "
            f"{max(seconds):>7.2f} {'':>7} {'':>8}"
        )
    print(
        f"\npytest course/ --solutions, {args.repeats} run(s), {os.cpu_count()} CPU(s); "
        "modules: the sum of their tests' durations (median over the runs)"
    )


if __name__ == "__main__":
    main()
