"""A warm parent for gradings: NumPy, SciPy, torch and pytest imported once, every grading
run by ``pytest.main`` in a process forked from this one.

A fresh ``python -m pytest`` spends seconds of CPU importing torch and SciPy before it
grades anything; a mutant's grading (``tests/mutants/run.py``) takes a few seconds in
all, so the mutation table paid that import 153 times. Here it is paid once.

Run as a script, ``python tests/mutants/warm.py``, never imported: a script imports
nothing of the project, so ``course``, ``solutions`` and ``data_synthetic`` are imported
by each grading from its own tree, as a fresh ``python -m pytest`` there would import
them. Before every fork the server checks that no module of the project is loaded, and
each grading lists the modules of the project it loaded from outside its tree (there
should be none). Whatever a grading does to a module it imported (a mutant's edits, an
attribute set on ``numpy``) ends with its process: a fork shares nothing back.

The environment of a grading is the one the server was started with (thread counts, for
one, are read when NumPy and torch load, here). Each grading runs in its tree as its
working directory, the tree first on ``sys.path`` (what ``python -m`` puts there), stdin
from ``/dev/null``, stdout and stderr into one file.

Protocol, one JSON object a line. Requests on stdin:
``{"id": 1, "tree": DIR, "args": [...], "log": PATH, "report": PATH, "timeout_s": 900}``:
run ``pytest ARGS`` in ``DIR``, its output into ``PATH``; ``report`` receives
``{"foreign": [...]}``. Replies on stdout: ``{"ready": true, "preloaded": [...]}`` once,
then one per grading as it ends, in any order:
``{"id": 1, "returncode": 0, "timed_out": false, "error": "", "cpu_s": 2.5}`` (a negative
returncode is the signal that ended it; past ``timeout_s`` the grading is killed;
``cpu_s``: its user and system time). The server ends when its stdin closes and its
gradings have ended.
"""

from __future__ import annotations

import atexit
import gc
import importlib
import importlib.metadata
import json
import os
import select
import signal
import sys
import time
import traceback

# What the autograder's modules import (course/tests, course/provided, solutions,
# data_synthetic), the slow ones: torch's optimisers import torch._dynamo (and SymPy) the
# first time they step, a second of CPU. pytest's own plugins and those it finds
# installed (entry points ``pytest11``) are added by :func:`preload`.
PRELOAD = (
    "numpy",
    "scipy.linalg",
    "scipy.optimize",
    "scipy.sparse",
    "scipy.sparse.linalg",
    "scipy.spatial",
    "scipy.spatial.transform",
    "scipy.stats",
    "torch",
    "torch.nn",
    "torch.nn.functional",
    "torch.optim",
    "torch._dynamo",
    "cv2",
    "threadpoolctl",
    "tqdm.auto",
    "pytest",
)
# Top-level packages of the project: a grading imports them from its own tree only.
PROJECT = ("course", "solutions", "data_synthetic", "data_real", "tests")
DEFAULT_TIMEOUT_S = 900.0


def preload() -> list[str]:
    """Import PRELOAD and pytest's plugins; what was imported. Then the objects made so far
    are frozen out of the garbage collector: a grading's collections then scan its own
    objects only, not torch's (pytest collects twice at its end; each would take 0.2 s)."""
    names = list(PRELOAD)
    try:
        from _pytest.config import default_plugins

        names += [f"_pytest.{name}" for name in default_plugins]
    except ImportError:
        pass
    names += [entry.module for entry in importlib.metadata.entry_points(group="pytest11")]
    done = []
    for name in dict.fromkeys(names):
        try:
            importlib.import_module(name)
        except Exception:  # noqa: BLE001 -- not installed: the grading imports it, if at all
            continue
        done.append(name)
    gc.collect()
    gc.freeze()
    return done


def project_modules() -> list[str]:
    return sorted(name for name in sys.modules if name.partition(".")[0] in PROJECT)


def foreign_modules(tree: str) -> list[str]:
    """Modules of the project loaded from outside ``tree``: '<name> (<file>)'."""
    inside = os.path.realpath(tree) + os.sep
    found = []
    for name in project_modules():
        module = sys.modules.get(name)
        places = [getattr(module, "__file__", None), *(getattr(module, "__path__", None) or [])]
        for place in places:
            if place and not os.path.realpath(place).startswith(inside):
                found.append(f"{name} ({place})")
                break
    return found


def grade(request: dict) -> int:
    """In the forked process: run pytest as ``request`` says; its exit status."""
    log = os.open(request["log"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    os.dup2(log, 1)
    os.dup2(log, 2)
    os.close(log)
    tree = request["tree"]
    os.chdir(tree)
    sys.path[0] = tree  # the script's folder, here; `python -m pytest` puts the cwd there
    sys.argv = [sys.argv[0], *request["args"]]
    importlib.invalidate_caches()
    import pytest

    code = int(pytest.main(list(request["args"])))
    with open(request["report"], "w") as report:
        json.dump({"foreign": foreign_modules(tree)}, report)
    atexit._run_exitfuncs()  # e.g. the temporary folders a test file made at import
    return code


class Server:
    def __init__(self) -> None:
        # The protocol keeps its own descriptors; fd 0 becomes /dev/null for the
        # gradings, and fd 1 stderr, so that nothing printed can garble a reply.
        self.requests = os.dup(0)
        self.replies = os.dup(1)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.close(null)
        os.dup2(2, 1)
        # A child's end wakes select() through this pipe.
        self.wake_r, self.wake_w = os.pipe()
        os.set_blocking(self.wake_r, False)
        os.set_blocking(self.wake_w, False)
        signal.signal(signal.SIGCHLD, lambda *_: None)
        signal.set_wakeup_fd(self.wake_w)
        self.children: dict[int, tuple[dict, float]] = {}  # pid -> (request, deadline)
        self.killed: set[int] = set()

    def reply(self, message: dict) -> None:
        data = (json.dumps(message) + "\n").encode()
        while data:
            data = data[os.write(self.replies, data) :]

    def start(self, request: dict) -> None:
        loaded = project_modules()
        if loaded:  # never: this server imports nothing of the project
            self.reply({"id": request["id"], "returncode": None, "timed_out": False,
                        "error": f"the warm parent has loaded {loaded}", "cpu_s": 0.0})  # fmt: skip
            return
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:
            code = 70
            try:
                signal.set_wakeup_fd(-1)
                signal.signal(signal.SIGCHLD, signal.SIG_DFL)
                for fd in (self.requests, self.replies, self.wake_r, self.wake_w):
                    os.close(fd)
                code = grade(request)
            except BaseException:  # noqa: BLE001 -- the child must never return here
                traceback.print_exc()
            finally:
                try:
                    sys.stdout.flush()
                    sys.stderr.flush()
                finally:
                    os._exit(code)
        deadline = time.monotonic() + float(request.get("timeout_s") or DEFAULT_TIMEOUT_S)
        self.children[pid] = (request, deadline)

    def reap(self) -> None:
        while self.children:
            try:
                pid, status, usage = os.wait4(-1, os.WNOHANG)
            except ChildProcessError:
                return
            if pid == 0:
                break
            request, _ = self.children.pop(pid)
            self.reply({"id": request["id"], "returncode": os.waitstatus_to_exitcode(status),
                        "timed_out": pid in self.killed, "error": "",
                        "cpu_s": round(usage.ru_utime + usage.ru_stime, 3)})  # fmt: skip
            self.killed.discard(pid)
        now = time.monotonic()
        for pid, (_, deadline) in self.children.items():
            if now > deadline and pid not in self.killed:
                os.kill(pid, signal.SIGKILL)
                self.killed.add(pid)

    def serve(self) -> None:
        # The environment the gradings get is the one this server was started with: what
        # the preloaded modules set in it (cv2, torch._dynamo do) is taken back, as a fresh
        # grading has it only once it imports them.
        environment = dict(os.environ)
        preloaded = preload()
        os.environ.clear()
        os.environ.update(environment)
        self.reply({"ready": True, "preloaded": preloaded, "pid": os.getpid()})
        pending = b""
        reading = True
        while reading or self.children:
            deadlines = [deadline for _, deadline in self.children.values()]
            wait = max(0.0, min(deadlines) - time.monotonic()) + 0.01 if deadlines else None
            watched = [self.wake_r] + ([self.requests] if reading else [])
            readable, _, _ = select.select(watched, [], [], wait)
            if self.wake_r in readable:
                try:
                    while os.read(self.wake_r, 4096):
                        pass
                except BlockingIOError:
                    pass
            if self.requests in readable:
                chunk = os.read(self.requests, 1 << 16)
                reading = bool(chunk)
                pending += chunk
                while b"\n" in pending:
                    line, pending = pending.split(b"\n", 1)
                    if line.strip():
                        self.start(json.loads(line))
            self.reap()


if __name__ == "__main__":
    Server().serve()
