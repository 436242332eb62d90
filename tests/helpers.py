"""Helpers for the project's own tests: running the autograder in a fresh process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def load_tool(name: str):
    """The module ``tools/NAME.py``: scripts that run before the package is installed."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"tools_{name}", ROOT / "tools" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


@dataclass
class GradingRun:
    returncode: int
    output: str
    results: dict

    def tests(self, module_prefix: str = "") -> list[dict]:
        # "Module 1" names module 1, not modules 10 and 11: a number ends at the colon.
        if module_prefix[-1:].isdigit():
            module_prefix += ":"
        return [t for t in self.results["tests"] if t["name"].startswith(module_prefix)]


def grade(project: Path, *args: str, solutions: bool = False, timeout: float = 600) -> GradingRun:
    """Run the autograder (``pytest course/``) in ``project`` in a fresh process."""
    results = project / "results.json"
    env = {k: v for k, v in os.environ.items() if k != "COURSE_IMPL"}
    command = [sys.executable, "-m", "pytest", "course/", "--gradescope", str(results), *args]
    if solutions:
        command.append("--solutions")
    done = subprocess.run(
        command, cwd=project, env=env, capture_output=True, text=True, timeout=timeout
    )
    data = json.loads(results.read_text()) if results.exists() else {}
    return GradingRun(done.returncode, done.stdout + done.stderr, data)


def sfm_error_line(status: int, err: str) -> str:
    """The one error line of a ``course sfm`` run that failed after the work began (progress
    bars may come before it): exit 2, no traceback, the line last."""
    assert status == 2, err
    assert "Traceback" not in err, err
    lines = [line for line in err.strip().splitlines() if line.startswith("course sfm: ")]
    assert len(lines) == 1 and err.strip().endswith(lines[0]), err
    return lines[0]
