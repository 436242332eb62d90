"""Install torch the right way for this machine: a CPU build where there is no GPU.

Usage::

    python tools/setup_torch.py --spec torch==2.13.0
    python tools/setup_torch.py --spec torch==2.13.0 --print
    python tools/setup_torch.py --spec torch==2.13.0 --pip-args="--index-url URL"

Options:

``--spec SPEC``
    the requirement to install (default ``torch``); ``make setup`` passes ``torch==2.13.0``.
``--pip-args="ARGS"``
    extra ``pip install`` arguments, used verbatim (split as a shell would) with no
    detection at all. Write it with ``=``, since ARGS usually starts with ``--``.
``--print`` (or ``--dry-run``)
    print the decision and the pip command, install nothing.
``--python PATH``
    the interpreter whose pip installs torch (default: the one running this script).
``--quiet``
    passed on to ``pip install``.

The decision, printed as one line starting with ``torch:``:

1. A GPU is present (``nvidia-smi -L`` lists one, or ``/proc/driver/nvidia/gpus`` is not
   empty): plain ``pip install SPEC``, PyPI's default build (CUDA on Linux).
2. No GPU: ``pip install --dry-run --report`` shows what pip would install. When that
   contains no CUDA packages (``nvidia-*``, ``triton``, ``cuda-*``, or a ``+cu``/``+rocm``
   torch), plain pip is kept: a locally configured CPU wheel, macOS and Windows wheels, a
   ``+cpu`` version.
3. Otherwise (or when the dry run fails, e.g. an old pip without ``--report``): PyTorch's
   CPU wheel index, ``pip install --index-url https://download.pytorch.org/whl/cpu SPEC``.
   When that index cannot be reached, a warning says so and plain pip is used, which may
   install the large CUDA build.

Only the standard library is used: this runs before the course package is installed.
The exit status is pip's (0 with ``--print``).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import subprocess
import sys
import tempfile
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass

CPU_INDEX = "https://download.pytorch.org/whl/cpu"
CPU_INDEX_PROBE = CPU_INDEX + "/torch/"
DRY_RUN_TIMEOUT_S = 300
PROBE_TIMEOUT_S = 10


@dataclass(frozen=True)
class Decision:
    """The extra ``pip install`` arguments, and the one line that says why."""

    pip_args: list[str]
    reason: str
    warning: bool = False


def _normalize(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def cuda_packages(report: dict) -> list[str]:
    """The names of the CUDA packages in a ``pip install --report`` resolution."""
    found = []
    for item in report.get("install", []):
        metadata = item.get("metadata", {})
        name = _normalize(str(metadata.get("name", "")))
        local = str(metadata.get("version", "")).partition("+")[2].lower()
        if (
            name.startswith(("nvidia-", "cuda-"))
            or "triton" in name
            or (name == "torch" and local.startswith(("cu", "rocm")))
        ):
            found.append(name if name != "torch" else f"torch+{local}")
    return found


def _resolved_version(report: dict, package: str = "torch") -> str | None:
    for item in report.get("install", []):
        metadata = item.get("metadata", {})
        if _normalize(str(metadata.get("name", ""))) == package:
            return str(metadata.get("version"))
    return None


def decide(
    spec: str,
    *,
    has_gpu: bool,
    report: dict | None,
    index_reachable: Callable[[], bool] | bool,
    user_args: list[str] | None = None,
) -> Decision:
    """Choose how to ``pip install`` ``spec``.

    ``report`` is the parsed ``pip install --dry-run --report`` of plain pip, or None when
    the dry run failed; ``index_reachable`` says (or, called, finds out) whether the CPU
    wheel index answers, and is asked only when that index would be used.
    """
    if user_args is not None:
        return Decision(list(user_args), f"installing {spec} with the given pip arguments")
    if has_gpu:
        return Decision([], f"a GPU is present; installing pip's default build of {spec}")
    if report is not None:
        cuda = cuda_packages(report)
        if not cuda:
            version = _resolved_version(report)
            if version is None:
                what = "installs nothing new (already satisfied)"
            else:
                what = f"resolves {spec} to a CPU build ({version}, no CUDA packages)"
            return Decision([], f"no GPU found and pip {what}; installing it as configured")
        why = f"no GPU found and pip's default build of {spec} pulls CUDA ({', '.join(cuda[:3])}"
        why += ", ...)" if len(cuda) > 3 else ")"
    else:
        why = f"no GPU found and pip's dry run of {spec} failed"
    reachable = index_reachable() if callable(index_reachable) else index_reachable
    if not reachable:
        return Decision(
            [],
            f"{why}, but the CPU wheel index {CPU_INDEX} could not be reached; installing "
            "pip's default build instead (it may be the large CUDA build)",
            warning=True,
        )
    return Decision(["--index-url", CPU_INDEX], f"{why}; installing from {CPU_INDEX}")


def has_gpu() -> bool:
    """Whether an NVIDIA GPU is visible: ``nvidia-smi -L`` or ``/proc/driver/nvidia/gpus``."""
    try:
        if os.listdir("/proc/driver/nvidia/gpus"):
            return True
    except OSError:
        pass
    try:
        listed = subprocess.run(
            ["nvidia-smi", "-L"], capture_output=True, text=True, timeout=30, check=False
        )
    except (OSError, subprocess.SubprocessError):
        return False
    return listed.returncode == 0 and "GPU" in listed.stdout


def dry_run_report(python: str, spec: str) -> dict | None:
    """What plain ``pip install spec`` would install (pip's JSON report), or None on failure."""
    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "report.json")
        command = [python, "-m", "pip", "install", "--dry-run", "--quiet", "--report", path]
        try:
            done = subprocess.run(
                [*command, spec],
                capture_output=True,
                text=True,
                timeout=DRY_RUN_TIMEOUT_S,
                check=False,
            )
            if done.returncode != 0:
                return None
            with open(path, encoding="utf-8") as file:
                report = json.load(file)
        except (OSError, ValueError, subprocess.SubprocessError):
            return None
    return report if isinstance(report, dict) else None


def cpu_index_reachable(url: str = CPU_INDEX_PROBE, timeout: float = PROBE_TIMEOUT_S) -> bool:
    """Whether the CPU wheel index answers within ``timeout`` seconds."""
    try:
        with urllib.request.urlopen(url, timeout=timeout) as response:
            return 200 <= response.status < 400
    except (OSError, ValueError):
        return False


def pip_command(python: str, spec: str, pip_args: list[str], quiet: bool) -> list[str]:
    return [python, "-m", "pip", "install", *(["--quiet"] if quiet else []), *pip_args, spec]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--spec", default="torch", help="requirement (default: torch)")
    parser.add_argument(
        "--pip-args",
        help='pip install arguments used verbatim, no detection (write --pip-args="...")',
    )
    parser.add_argument(
        "--print",
        "--dry-run",
        dest="print_only",
        action="store_true",
        help="only print the decision and the pip command",
    )
    parser.add_argument("--python", default=sys.executable, help="interpreter to install into")
    parser.add_argument("--quiet", action="store_true", help="pass --quiet to pip install")
    args = parser.parse_args(argv)

    if args.pip_args is not None:
        decision = decide(
            args.spec,
            has_gpu=False,
            report=None,
            index_reachable=False,
            user_args=shlex.split(args.pip_args),
        )
    else:
        gpu = has_gpu()
        decision = decide(
            args.spec,
            has_gpu=gpu,
            report=None if gpu else dry_run_report(args.python, args.spec),
            index_reachable=cpu_index_reachable,
        )
    print(f"torch: {'warning: ' if decision.warning else ''}{decision.reason}", flush=True)
    command = pip_command(args.python, args.spec, decision.pip_args, args.quiet)
    if args.print_only:
        print(shlex.join(command))
        return 0
    return subprocess.run(command, check=False).returncode


if __name__ == "__main__":
    sys.exit(main())
