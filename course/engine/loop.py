"""The one training loop of ``course nerf train`` and ``course scnerf train``.

A trainer says what one step is and what its state is (a :class:`Method`); this loop does
everything around the steps, the same way for both trainers (nerfstudio splits its
Trainer from its pipelines the same way):

- the **budget**: a number of steps, or minutes of training time (``--max-minutes``);
- the **learning rates**: each optimiser's decay from its start to ``final_ratio`` times
  it, exponential in the fraction of the budget spent (of the clock, with minutes, so
  that a short run still ends decayed);
- the **occupancy grid**'s refresh every ``GRID_EVERY`` steps;
- the **progress bar** (tqdm: loss, PSNR, the time left) and the **timers**;
- **checkpoints**, written atomically (a temporary file of this process, then a rename),
  with the random generator's state; the first a few seconds (or steps) in, so that
  Ctrl-C in the first minute leaves something to ``--resume``;
- **resume**, refusing a checkpoint of another trainer, preset, dataset or downscale;
- the **guards**: a non-finite loss or non-finite weights (divergence), or a run no
  better than a constant colour (collapse), stop it with a one-line :class:`TrainingError`
  and non-finite weights are never saved; a run that ends far below what its preset
  expects gets a one-line note.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
import torch

from course import impl
from course.data.files import temporary_path
from course.engine.nerf_config import Preset
from course.engine.nerf_options import CHECKPOINT
from course.provided.metrics import psnr

GRID_EVERY = 16  # steps between two refreshes of the occupancy grid
MAX_PROBES = 1 << 16  # cells of the occupancy grid probed per refresh
# The first checkpoint comes after this much training time or this many steps, whichever
# is first; then one every ``checkpoint_every_s``.
FIRST_CHECKPOINT_S = 5.0
FIRST_CHECKPOINT_STEPS = 10
# Collapse: after this many steps and this fraction of the budget, the best training PSNR
# (a 50-step mean) is within COLLAPSE_MARGIN_DB of a constant colour's.
COLLAPSE_STEPS = 500
COLLAPSE_FRACTION = 0.25
COLLAPSE_MARGIN_DB = 1.0
RECENT_STEPS = 50  # the training PSNR shown and judged is the mean of this many steps
FEW_STEPS = 0.1  # a minutes budget that ran under this fraction of the preset's steps
LOOP_KEYS = ("preset", "step", "seconds", "curve")  # what every checkpoint holds


class TrainingError(RuntimeError):
    """Training stopped (divergence, collapse, a bad checkpoint): a one-line reason."""


class CheckpointWriteError(OSError):
    """A checkpoint could not be written (full disk, read-only folder); names the file."""


# --- the budget and the learning rates ------------------------------------------------


@dataclass(frozen=True)
class Budget:
    """``steps`` steps, or ``seconds`` of training time when given (it then wins)."""

    steps: int
    seconds: float | None = None

    def fraction(self, step: int, elapsed: float) -> float:
        """How much of the budget is spent (0 to 1, or a little over on the last step)."""
        if self.seconds is not None:
            return elapsed / self.seconds
        return step / max(self.steps, 1)

    def done(self, step: int, elapsed: float) -> bool:
        if self.seconds is not None:
            return elapsed >= self.seconds
        return step >= self.steps


@dataclass
class Decay:
    """An optimiser whose learning rates go from ``start`` (one per parameter group; by
    default the groups' rates when this is made) to ``final_ratio`` times it, exponentially
    in the fraction of the budget."""

    optimizer: torch.optim.Optimizer
    final_ratio: float
    start: list[float] | None = None

    def __post_init__(self):
        if self.start is None:  # read now, before a resumed state overwrites the rates
            self.start = [group["lr"] for group in self.optimizer.param_groups]

    def apply(self, fraction: float) -> None:
        exponent = min(max(fraction, 0.0), 1.0)
        for group, lr in zip(self.optimizer.param_groups, self.start, strict=True):
            group["lr"] = lr * self.final_ratio**exponent


def preset_decay(optimizer, preset: Preset) -> Decay:
    """The preset's schedule: ``preset.lr`` decaying to ``preset.lr_final``."""
    return Decay(optimizer, preset.lr_final / preset.lr, [preset.lr] * len(optimizer.param_groups))


# --- what a trainer supplies ----------------------------------------------------------


class Method(Protocol):
    """One trainer's step and state; the loop calls nothing else.

    ``step`` returns ``{"loss": float, "psnr": float, ...}``: a non-finite loss stops the
    run (the step may return one instead of stepping); the other entries go to the
    progress bar. ``state_dict`` holds everything but the loop's own keys (step, time,
    curve, generator, what the run was trained on); ``load_state_dict`` takes a whole
    checkpoint back. ``parameters`` are checked to be finite before every save.
    """

    decays: list[Decay]  # the optimisers, with their learning-rate schedules
    grid: object | None  # an OccupancyGrid the loop refreshes, or None

    def step(self, step: int, fraction: float) -> dict: ...

    def state_dict(self) -> dict: ...

    def load_state_dict(self, state: dict) -> None: ...

    def parameters(self) -> Iterable[torch.Tensor]: ...

    def grid_density(self, points: torch.Tensor) -> torch.Tensor: ...

    def curve_point(self, step: int, fraction: float, recent_psnr: float | None) -> dict: ...


# --- checkpoints --------------------------------------------------------------------------


def save_checkpoint(path: Path, state: dict) -> None:
    """Write ``state`` to ``path`` atomically: a temporary file, then ``os.replace``.

    A reader (or a Ctrl-C) sees the old checkpoint or the new one, never half of one.
    Raises :class:`CheckpointWriteError` naming the file when the system refuses the
    write (full disk, read-only folder); what cannot be pickled raises as it is.
    """
    path = Path(path)
    temporary = temporary_path(path)
    try:
        # A Python file, not a file name: torch then reports the system's errors as the
        # OSError they are (a full disk), not as its own RuntimeError.
        with open(temporary, "wb") as file:
            torch.save(state, file)
        os.replace(temporary, path)
    except OSError as error:
        with contextlib.suppress(OSError):  # where it could not be made, there is none
            temporary.unlink(missing_ok=True)
        reason = error.strerror or str(error).splitlines()[0]
        raise CheckpointWriteError(f"could not write the checkpoint {path}: {reason}") from None
    except BaseException:
        with contextlib.suppress(OSError):  # where it could not be made, there is none
            temporary.unlink(missing_ok=True)
        raise


def load_checkpoint(path: Path, device, required: tuple[str, ...] = LOOP_KEYS) -> dict:
    """A checkpoint, or a one-line :class:`TrainingError` when it is missing or foreign."""
    path = Path(path)
    if not path.is_file():
        raise TrainingError(f"{path}: no such checkpoint")
    try:
        state = torch.load(path, map_location=device, weights_only=False)
    except Exception as error:  # a truncated or foreign file
        raise TrainingError(f"{path}: not a NeRF checkpoint ({type(error).__name__})") from None
    missing = [key for key in required if not isinstance(state, dict) or key not in state]
    if missing:
        raise TrainingError(f"{path}: not a NeRF checkpoint (no {', '.join(missing)})")
    return state


def trainer_of(state: dict) -> str:
    """Which trainer wrote a checkpoint: ``"nerf"`` or ``"scnerf"`` (older checkpoints:
    the self-calibrating ones said ``kind``, the NeRF ones nothing)."""
    return state.get("trainer") or state.get("kind") or "nerf"


def dataset_fingerprint(folder: Path) -> str:
    """A hash of a dataset's ``transforms_*.json`` (its cameras and image list): a copy of
    the dataset elsewhere has the same, another dataset (or another size) another."""
    digest = hashlib.sha256()
    for path in sorted(Path(folder).glob("transforms_*.json")):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


@dataclass
class RunIdentity:
    """What a checkpoint was trained with; a resume must share all of it."""

    trainer: str  # "nerf" or "scnerf"
    preset: Preset
    data: Path
    downscale: int = 1
    same: dict = field(default_factory=dict)  # further options a resume keeps (--init)

    def record(self) -> dict:
        """The checkpoint's keys that say what it was trained with."""
        return {
            "trainer": self.trainer,
            "preset": {**self.preset.__dict__, "skips": list(self.preset.skips)},
            "data": str(Path(self.data).resolve()),
            "dataset": dataset_fingerprint(self.data),
            "downscale": self.downscale,
            **self.same,
        }

    def check(self, state: dict, path: Path) -> None:
        """Refuse (one line) to resume ``state`` with another trainer, preset, data or option."""
        theirs, ours = trainer_of(state), self.trainer
        if theirs != ours:
            raise TrainingError(
                f"{path} was written by course {theirs} train, not course {ours} train: "
                f"resume it with course {theirs} train, or train into another --out"
            )
        if state["preset"]["name"] != self.preset.name:
            raise TrainingError(
                f"{path} was trained with --preset {state['preset']['name']}, "
                f"not {self.preset.name}"
            )
        data = str(Path(self.data).resolve())
        if state.get("dataset") is not None:  # a moved copy of the same data is fine
            other = state["dataset"] != dataset_fingerprint(self.data)
        else:
            other = state.get("data") not in (None, data)
        if other:
            raise TrainingError(
                f"{path} was trained on another dataset ({state.get('data')}), not on "
                f"{data}: resume on the data it was trained on, or train into another --out"
            )
        for key, value in {"downscale": self.downscale, **self.same}.items():
            their_value = state.get(key, 1 if key == "downscale" else value)
            if their_value != value:
                raise TrainingError(f"{path} was trained with --{key} {their_value}, not {value}")


# --- the loop -------------------------------------------------------------------------


@dataclass
class LoopSettings:
    identity: RunIdentity
    steps: int  # the budget in steps, unless ...
    max_minutes: float | None  # ... minutes of training are given
    checkpoint: Path
    resume: bool = False
    device: torch.device | str = "cpu"
    progress: bool = True
    curve_every_s: float = 15.0  # a point of metrics.json's curve every this much training
    checkpoint_every_s: float = 60.0

    @classmethod
    def of(cls, options, identity: RunIdentity, steps: int, device) -> LoopSettings:
        """The settings a trainer's options give (``TrainOptions`` and ``SCTrainOptions``
        share these fields); the checkpoint is ``OUT/checkpoint.pt``."""
        return cls(
            identity=identity, steps=steps, max_minutes=options.max_minutes,
            checkpoint=Path(options.out) / CHECKPOINT, resume=options.resume, device=device,
            progress=options.progress, curve_every_s=options.curve_every_s,
            checkpoint_every_s=options.checkpoint_every_s,
        )  # fmt: skip


@dataclass
class LoopResult:
    step: int
    seconds: float  # training time, over every run of a resumed training
    curve: list[dict]
    timers: dict  # this run's seconds in steps, curve points and checkpoints
    note: str | None = None  # one line when the run ended far below what was expected

    def metrics(self) -> dict:
        """What every trainer's ``metrics.json`` says of the run itself."""
        metrics = {
            "iterations": self.step,
            "seconds": self.seconds,
            "iterations_per_second": self.step / max(self.seconds, 1e-9),
            "curve": self.curve,
            "checkpoint": CHECKPOINT,
            "timers": self.timers,
        }
        if self.note:
            metrics["note"] = self.note
        return metrics


def constant_colour_psnr(colours: torch.Tensor) -> float:
    """The training PSNR of the best constant colour for ``colours`` (N, 3): collapse's mark."""
    return psnr(torch.mean((colours - colours.mean(0)) ** 2))


class TrainingLoop:
    """The loop: make it first (it refuses a foreign checkpoint before any work is done),
    then :meth:`run` a method on it."""

    def __init__(self, settings: LoopSettings):
        self.settings = settings
        self.path = Path(settings.checkpoint)
        self.resumed = None
        if settings.resume and self.path.is_file():
            self.resumed = load_checkpoint(self.path, settings.device)
            settings.identity.check(self.resumed, self.path)
        seconds = None if settings.max_minutes is None else 60.0 * settings.max_minutes
        if seconds is None and self.resumed is not None:
            seconds = self.resumed.get("budget_s")  # a timed run resumes timed
        self.budget = Budget(settings.steps, seconds)
        self.saved_step = None if self.resumed is None else int(self.resumed["step"])

    # -- the guards' messages --

    def kept(self) -> str:
        """What is on disk, for the messages that stop a run."""
        if self.saved_step is not None:
            return (
                f"the checkpoint on disk is the last good one (step {self.saved_step}): {self.path}"
            )
        if self.path.is_file():
            return f"no checkpoint was written ({self.path} is an earlier run's)"
        return "no checkpoint was written"

    def diverged(self, step: int) -> TrainingError:
        return TrainingError(
            f"training diverged at step {step}: the loss or the weights are not finite "
            f"(try a lower learning rate); {self.kept()}"
        )

    def collapsed(self, step: int, best: float, constant: float) -> TrainingError:
        return TrainingError(
            f"training collapsed: after {step} steps the training PSNR is {best:.2f} dB, "
            f"no better than a constant colour ({constant:.2f} dB); try another --seed; "
            f"{self.kept()}"
        )

    # -- the run --

    def run(self, method: Method, generator: torch.Generator, constant_psnr: float) -> LoopResult:
        """Train ``method`` to the end of the budget; ``generator`` is its random stream
        (saved and restored with the checkpoints), ``constant_psnr`` the training PSNR of
        the best constant colour (the collapse guard's floor)."""
        from tqdm import tqdm

        self.method, self.generator, self.constant_psnr = method, generator, constant_psnr
        self.step, self.elapsed, self.curve = 0, 0.0, []
        if self.resumed is not None:
            self._resume(self.resumed)
        self.timers = {"steps_s": 0.0, "curve_s": 0.0, "checkpoints_s": 0.0}
        self.recent, self.best = [], -math.inf  # the training PSNR of the last steps
        self.start_step, self.start_elapsed = self.step, self.elapsed  # for the first save
        self.last_curve = self.last_checkpoint = self.elapsed
        self.saved_this_run = False

        if self.step == 0 and not self.curve:
            self._record_curve()
        timed = self.budget.seconds is not None
        identity = self.settings.identity
        bar = tqdm(
            total=int(self.budget.seconds) if timed else self.budget.steps,
            initial=int(self.elapsed) if timed else self.step,
            unit="s" if timed else "it",
            desc=f"{identity.trainer} {identity.preset.name}",
            disable=not self.settings.progress,
            dynamic_ncols=True,
        )
        try:
            while not self.budget.done(self.step, self.elapsed):
                stats = self._train_step()
                mean = float(np.mean(self.recent))
                shown = {k: v for k, v in stats.items() if k not in ("loss", "psnr")}
                bar.set_postfix(loss=f"{stats['loss']:.4f}", psnr=f"{mean:.2f}", **shown)
                bar.update((int(self.elapsed) - bar.n) if timed else 1)
                self._check_collapse()
                if self.elapsed - self.last_curve >= self.settings.curve_every_s:
                    self._record_curve()
                    self.last_curve = self.elapsed
                if self._checkpoint_due():
                    self._checkpoint()
        finally:
            bar.close()
        if not self.curve or self.curve[-1]["step"] != self.step:
            self._record_curve()
        if self.saved_step != self.step:
            self._checkpoint()
        note = self.note(self.step, self.recent, constant_psnr)
        if note:
            tqdm.write(f"note: {note}", file=sys.stderr)
        return LoopResult(self.step, self.elapsed, self.curve, self.timers, note)

    def _resume(self, state: dict) -> None:
        self.method.load_state_dict(state)
        if "generator" in state:
            self.generator.set_state(state["generator"].to(self.generator.get_state().device))
        self.step, self.elapsed = int(state["step"]), float(state["seconds"])
        self.curve = state["curve"]

    def _train_step(self) -> dict:
        """One step, timed: the learning rates, the method's step, the grid's refresh."""
        begin = time.perf_counter()
        method, budget = self.method, self.budget
        fraction = budget.fraction(self.step, self.elapsed)
        for decay in method.decays:
            decay.apply(fraction)
        stats = method.step(self.step, fraction)
        if not math.isfinite(stats["loss"]):
            raise self.diverged(self.step)
        self.step += 1
        if method.grid is not None and self.step % GRID_EVERY == 0:
            warmup = self.settings.identity.preset.grid_warmup
            refresh_grid(method.grid, method.grid_density, budget.fraction(self.step, self.elapsed),
                         warmup, self.generator)  # fmt: skip
        spent = time.perf_counter() - begin
        self.elapsed += spent
        self.timers["steps_s"] += spent
        self.recent = [*self.recent[-(RECENT_STEPS - 1) :], float(stats["psnr"])]
        self.best = max(self.best, float(np.mean(self.recent)))
        return stats

    def _check_collapse(self) -> None:
        """Stop a run that, well into its budget, never beat a constant colour."""
        if (
            self.step >= COLLAPSE_STEPS
            and self.budget.fraction(self.step, self.elapsed) > COLLAPSE_FRACTION
            and self.best < self.constant_psnr + COLLAPSE_MARGIN_DB
        ):
            raise self.collapsed(self.step, self.best, self.constant_psnr)

    def _finite(self) -> bool:
        return all(bool(torch.isfinite(p).all()) for p in self.method.parameters())

    def _record_curve(self) -> None:
        """A point of metrics.json's curve (not counted as training time)."""
        begin = time.perf_counter()
        if not self._finite():
            raise self.diverged(self.step)
        mean = float(np.mean(self.recent)) if self.recent else None
        fraction = self.budget.fraction(self.step, self.elapsed)
        point = self.method.curve_point(self.step, fraction, mean)
        self.curve.append({"seconds": self.elapsed, "step": self.step, **point})
        self.timers["curve_s"] += time.perf_counter() - begin

    def _checkpoint_due(self) -> bool:
        if not self.saved_this_run:  # the first one early: Ctrl-C then leaves something
            first = min(FIRST_CHECKPOINT_S, self.settings.checkpoint_every_s)
            return (
                self.step - self.start_step >= FIRST_CHECKPOINT_STEPS
                or self.elapsed - self.start_elapsed >= first
            )
        return self.elapsed - self.last_checkpoint >= self.settings.checkpoint_every_s

    def _checkpoint(self) -> None:
        """Save the method's state and the loop's (not counted as training time)."""
        begin = time.perf_counter()
        if not self._finite():  # never overwrite the last good checkpoint with NaN
            raise self.diverged(self.step)
        state = {
            **self.method.state_dict(),
            **self.settings.identity.record(),
            "step": self.step,
            "seconds": self.elapsed,
            "budget_s": self.budget.seconds,
            "curve": self.curve,
            "generator": self.generator.get_state(),
            "implementation": impl.implementation(),
        }
        save_checkpoint(self.path, state)
        self.saved_step, self.saved_this_run = self.step, True
        self.last_checkpoint = self.elapsed
        self.timers["checkpoints_s"] += time.perf_counter() - begin

    def note(self, step: int, recent: list[float], constant_psnr: float) -> str | None:
        """One line when the run ended far below what its budget should give (not an
        error: a short run is allowed to be poor, but should say so)."""
        preset, reasons = self.settings.identity.preset, []
        if recent and np.mean(recent) < constant_psnr + COLLAPSE_MARGIN_DB:
            reasons.append(
                f"the training PSNR ended at {np.mean(recent):.2f} dB, no better than a "
                f"constant colour ({constant_psnr:.2f} dB)"
            )
        if self.budget.seconds is not None and step < FEW_STEPS * preset.iterations:
            reasons.append(
                f"{step} steps in {self.budget.seconds / 60:g} min, under a tenth of the "
                f"{preset.iterations} the {preset.name} preset expects"
            )
        if not reasons:
            return None
        return f"this run is far below what it could reach: {'; '.join(reasons)}"


def refresh_grid(grid, density: Callable, fraction: float, warmup: float, generator) -> None:
    """Re-probe the occupancy grid: its density test starts once ``warmup`` of the budget
    is spent (an untrained network's density means nothing); at most ``MAX_PROBES`` cells
    a refresh, so that it costs about as much as a step whatever the resolution."""
    grid.use_density = fraction >= warmup
    hull_cells = max(int(grid.hull.sum()), 1)
    grid.refresh(density, fraction=min(1.0, MAX_PROBES / hull_cells), generator=generator)


__all__ = [
    "Budget",
    "CheckpointWriteError",
    "Decay",
    "LoopResult",
    "LoopSettings",
    "Method",
    "RunIdentity",
    "TrainingError",
    "TrainingLoop",
    "dataset_fingerprint",
    "load_checkpoint",
    "preset_decay",
    "refresh_grid",
    "save_checkpoint",
]
