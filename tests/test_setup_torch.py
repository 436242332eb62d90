"""tools/setup_torch.py: which torch build ``make setup`` installs, and why."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

from .helpers import ROOT, load_tool

# The set-up script runs before the package is installed, so it lives outside it (tools/).
setup_torch = load_tool("setup_torch")
CPU_INDEX, decide = setup_torch.CPU_INDEX, setup_torch.decide

SPEC = "torch==2.13.0"


def _report(*packages: tuple[str, str]) -> dict:
    return {
        "version": "1",
        "install": [
            {
                "metadata": {"name": name, "version": version},
                "download_info": {"url": f"https://example.invalid/{name}-{version}.whl"},
            }
            for name, version in packages
        ],
    }


CUDA_REPORT = _report(
    ("torch", "2.13.0"),
    ("nvidia_cublas_cu12", "12.8.4.1"),
    ("nvidia-cudnn-cu12", "9.10.2.21"),
    ("triton", "3.5.0"),
    ("cuda-toolkit", "12.8.1"),
    ("filelock", "3.20.0"),
)
CPU_REPORT = _report(("torch", "2.13.0+cpu"), ("filelock", "3.20.0"), ("sympy", "1.14.0"))


def _never_asked() -> bool:
    raise AssertionError("the CPU index must not be probed here")


def test_no_gpu_and_a_cuda_resolution_uses_the_cpu_index():
    decision = decide(SPEC, has_gpu=False, report=CUDA_REPORT, index_reachable=lambda: True)
    assert decision.pip_args == ["--index-url", CPU_INDEX]
    assert not decision.warning
    assert "no GPU" in decision.reason and "nvidia-cublas-cu12" in decision.reason


def test_cuda_packages_are_recognised_by_name_and_by_local_version():
    names = setup_torch.cuda_packages(CUDA_REPORT)
    assert names == ["nvidia-cublas-cu12", "nvidia-cudnn-cu12", "triton", "cuda-toolkit"]
    assert setup_torch.cuda_packages(_report(("torch", "2.13.0+cu128"))) == ["torch+cu128"]
    assert setup_torch.cuda_packages(CPU_REPORT) == []


@pytest.mark.parametrize(
    "report",
    [
        CPU_REPORT,  # a locally configured +cpu wheel
        _report(("torch", "2.13.0"), ("sympy", "1.14.0")),  # macOS or Windows wheels
        _report(),  # already installed: nothing to resolve
    ],
)
def test_no_gpu_and_a_cpu_resolution_is_installed_as_configured(report):
    decision = decide(SPEC, has_gpu=False, report=report, index_reachable=_never_asked)
    assert decision.pip_args == [] and not decision.warning
    assert "as configured" in decision.reason


def test_a_gpu_gets_the_default_build():
    decision = decide(SPEC, has_gpu=True, report=None, index_reachable=_never_asked)
    assert decision.pip_args == [] and not decision.warning
    assert "GPU is present" in decision.reason


def test_an_unreachable_cpu_index_falls_back_to_the_default_with_a_warning():
    decision = decide(SPEC, has_gpu=False, report=CUDA_REPORT, index_reachable=lambda: False)
    assert decision.pip_args == [] and decision.warning
    assert "could not be reached" in decision.reason and CPU_INDEX in decision.reason
    assert "\n" not in decision.reason
    assert decide(SPEC, has_gpu=False, report=None, index_reachable=False).warning


def test_a_failed_dry_run_goes_to_the_cpu_index():
    decision = decide(SPEC, has_gpu=False, report=None, index_reachable=True)
    assert decision.pip_args == ["--index-url", CPU_INDEX]
    assert "dry run" in decision.reason and "failed" in decision.reason


def test_user_pip_args_are_used_verbatim():
    args = ["--index-url", "https://download.pytorch.org/whl/cu128", "--no-cache-dir"]
    for gpu in (False, True):
        decision = decide(
            SPEC, has_gpu=gpu, report=CUDA_REPORT, index_reachable=_never_asked, user_args=args
        )
        assert decision.pip_args == args


def test_a_failing_dry_run_returns_none():
    assert setup_torch.dry_run_report(sys.executable, "no-such-package-x==0; bad marker") is None


def test_main_passes_user_args_through_without_detection(monkeypatch, capsys):
    def fail(*args, **kwargs):
        raise AssertionError("no detection with --pip-args")

    monkeypatch.setattr(setup_torch, "has_gpu", fail)
    monkeypatch.setattr(setup_torch, "dry_run_report", fail)
    code = setup_torch.main(["--spec", SPEC, "--print", "--pip-args=--index-url URL --pre"])
    assert code == 0
    command = capsys.readouterr().out.splitlines()[-1]
    assert command.endswith("-m pip install --index-url URL --pre torch==2.13.0")


def test_the_makefile_installs_torch_with_the_script():
    makefile = (ROOT / "Makefile").read_text()
    assert re.search(r"^TORCH_SPEC \?= torch==", makefile, re.M)
    assert re.search(r"^TORCH_PIP_ARGS \?=", makefile, re.M)
    recipe = makefile.split("$(BIN)/.installed:", 1)[1].split("\n\n", 1)[0]
    assert "$(BIN)/python tools/setup_torch.py" in recipe
    assert '--spec "$(TORCH_SPEC)"' in recipe and "$(TORCH_PIP_ARGS)" in recipe
    assert "pip install --quiet $(TORCH_PIP_ARGS)" not in recipe


def test_the_script_prints_a_pip_command_without_installing():
    # Runs detection on this machine (a dry run of pip), so only the outcome's shape is
    # checked: the decision text depends on the machine's GPU and pip configuration.
    done = subprocess.run(
        [sys.executable, "tools/setup_torch.py", "--spec", SPEC, "--print"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].startswith("torch: ")
    assert " -m pip install " in lines[-1] and lines[-1].endswith(SPEC)
