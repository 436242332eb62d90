"""The one training loop (``course.engine.loop``) on a toy method, without any data.

The toy's step is a step of Adam on a few numbers, drawing from the loop's generator, so
that everything the loop owns can be seen in isolation: the budget and the learning
rate, checkpoints (atomic, with the generator's state, the first one early), resume and
its refusals, and the guards (divergence, collapse, the end's note). No assertion is on
time: budgets here are in steps.
"""

from __future__ import annotations

import errno
import math
import os
from pathlib import Path

import pytest
import torch

from course.data.files import temporary_path
from course.engine import loop as loop_module
from course.engine.loop import (
    FIRST_CHECKPOINT_STEPS,
    Budget,
    CheckpointWriteError,
    Decay,
    LoopSettings,
    RunIdentity,
    TrainingError,
    TrainingLoop,
    dataset_fingerprint,
    load_checkpoint,
    save_checkpoint,
)
from course.engine.nerf_config import PRESETS

PRESET = PRESETS["tiny"]


def dataset(root: Path, content: str = "a") -> Path:
    root.mkdir(parents=True, exist_ok=True)
    (root / "transforms_train.json").write_text(f'{{"frames": ["{content}"]}}')
    return root


class Toy:
    """Fits a few numbers to a target: a step of Adam, a PSNR that climbs, and one random
    draw a step from the loop's generator (so that a resume must restore it)."""

    grid = None

    def __init__(self, generator: torch.Generator, fail_at: int | None = None, psnr=None):
        self.weights = torch.nn.Parameter(torch.zeros(4))
        self.optimizer = torch.optim.Adam([self.weights], lr=0.1)
        self.decays = [Decay(self.optimizer, 0.1)]
        self.generator = generator
        self.fail_at, self.psnr = fail_at, psnr
        self.lrs, self.draws = [], []

    def step(self, step: int, fraction: float) -> dict:
        self.lrs.append(self.optimizer.param_groups[0]["lr"])
        self.draws.append(float(torch.rand(1, generator=self.generator)))
        loss = ((self.weights - 1.0) ** 2).mean()
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        if self.fail_at is not None and step + 1 >= self.fail_at:
            with torch.no_grad():
                self.weights[0] = math.nan  # this step's update made the weights NaN
        psnr = self.psnr if self.psnr is not None else 10.0 + step
        return {"loss": float(loss.detach()), "psnr": psnr}

    def curve_point(self, step, fraction, recent_psnr) -> dict:
        return {"recent": recent_psnr}

    def parameters(self):
        return [self.weights]

    def state_dict(self) -> dict:
        return {"weights": self.weights.detach().clone(), "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        with torch.no_grad():
            self.weights.copy_(state["weights"])
        self.optimizer.load_state_dict(state["optimizer"])


def settings(tmp_path, steps=20, resume=False, data=None, **changes) -> LoopSettings:
    identity = changes.pop("identity", None) or RunIdentity(
        "nerf", PRESET, data or dataset(tmp_path / "data")
    )
    options = dict(
        identity=identity, steps=steps, max_minutes=None, checkpoint=tmp_path / "checkpoint.pt",
        resume=resume, progress=False, curve_every_s=1e9, checkpoint_every_s=1e9,
    )  # fmt: skip
    return LoopSettings(**{**options, **changes})


def run(tmp_path, method=None, constant=0.0, **changes):
    generator = torch.Generator().manual_seed(0)
    method = method or Toy(generator)
    method.generator = generator
    return TrainingLoop(settings(tmp_path, **changes)).run(method, generator, constant), method


# --- the budget and the learning rate ------------------------------------------------


def test_the_learning_rate_decays_over_the_steps_from_the_start_to_the_final_ratio(tmp_path):
    result, toy = run(tmp_path, steps=11)
    assert result.step == 11 and len(toy.lrs) == 11
    assert toy.lrs[0] == pytest.approx(0.1)
    assert toy.lrs[-1] == pytest.approx(0.1 * 0.1 ** (10 / 11))
    assert all(a > b for a, b in zip(toy.lrs, toy.lrs[1:], strict=False))


def test_a_budget_in_minutes_counts_training_time():
    budget = Budget(steps=100, seconds=60.0)
    assert budget.fraction(step=99, elapsed=30.0) == 0.5  # the clock, not the steps
    assert not budget.done(step=10_000, elapsed=59.0) and budget.done(step=1, elapsed=60.0)
    assert Budget(steps=100).fraction(step=25, elapsed=1e6) == 0.25


def test_the_curve_starts_at_step_0_and_ends_at_the_last_step(tmp_path):
    result, _ = run(tmp_path, steps=5)
    assert [p["step"] for p in result.curve] == [0, 5]
    assert result.curve[0]["seconds"] == 0 and result.curve[-1]["seconds"] == result.seconds
    assert result.curve[-1]["recent"] == pytest.approx(12.0)  # the mean PSNR of steps 0 to 4


# --- checkpoints ----------------------------------------------------------------------


def test_the_checkpoint_holds_the_generator_and_what_the_run_was_trained_with(tmp_path):
    run(tmp_path, steps=5)
    state = load_checkpoint(tmp_path / "checkpoint.pt", "cpu")
    assert state["step"] == 5 and state["trainer"] == "nerf"
    assert state["preset"]["name"] == "tiny" and state["downscale"] == 1
    assert state["data"] == str((tmp_path / "data").resolve())
    assert state["dataset"] == dataset_fingerprint(tmp_path / "data")
    generator = torch.Generator().manual_seed(0)
    torch.rand(5, generator=generator)  # the five steps' draws
    assert torch.equal(state["generator"], generator.get_state())


def test_the_first_checkpoint_comes_after_a_few_steps(tmp_path):
    class Interrupted(Toy):
        def step(self, step, fraction):
            if step == FIRST_CHECKPOINT_STEPS + 3:
                raise KeyboardInterrupt  # Ctrl-C in the first minute
            return super().step(step, fraction)

    generator = torch.Generator()
    with pytest.raises(KeyboardInterrupt):
        run(tmp_path, Interrupted(generator), steps=100)  # one checkpoint a minute after
    state = load_checkpoint(tmp_path / "checkpoint.pt", "cpu")
    assert 1 <= state["step"] <= FIRST_CHECKPOINT_STEPS  # or earlier, on a slow machine
    assert list(tmp_path.glob("*.tmp")) == []


def test_a_resume_continues_from_the_same_step_with_the_same_random_stream(tmp_path):
    straight, whole = run(tmp_path / "straight", steps=20)

    class Interrupted(Toy):
        def step(self, step, fraction):
            if step == 12:
                raise KeyboardInterrupt
            return super().step(step, fraction)

    first = tmp_path / "resumed"
    with pytest.raises(KeyboardInterrupt):
        run(first, Interrupted(torch.Generator()), steps=20, checkpoint_every_s=0.0)
    assert load_checkpoint(first / "checkpoint.pt", "cpu")["step"] == 12
    resumed, second = run(first, steps=20, resume=True, data=tmp_path / "resumed" / "data")
    assert resumed.step == 20
    assert second.draws == whole.draws[12:]  # the generator went on where it was
    assert second.lrs == pytest.approx(whole.lrs[12:])  # so did the learning rate
    torch.testing.assert_close(second.weights, whole.weights, rtol=0, atol=0)


def test_temporary_names_are_unique_per_process_and_per_save(tmp_path, monkeypatch):
    path = tmp_path / "checkpoint.pt"
    monkeypatch.setattr(os, "getpid", lambda: 1234)
    one, two = temporary_path(path), temporary_path(path)
    monkeypatch.setattr(os, "getpid", lambda: 5678)
    other = temporary_path(path)
    assert len({one, two, other}) == 3
    assert "1234" in one.name and "5678" in other.name
    for name in (one, two, other):
        assert name.parent == path.parent and name.name.startswith("checkpoint.pt.")
        assert name.suffix == ".tmp"
    # Two saves from "two processes" write two temporaries, then rename them in turn.
    written = []
    real_replace = os.replace

    def replace(source, target):
        written.append(Path(source).name)
        real_replace(source, target)

    monkeypatch.setattr(os, "replace", replace)
    for pid in (111, 222):
        monkeypatch.setattr(os, "getpid", lambda pid=pid: pid)
        save_checkpoint(path, {"step": pid})
    assert len(set(written)) == 2 and ".111." in written[0] and ".222." in written[1]
    assert torch.load(path, weights_only=False)["step"] == 222
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt"]


def test_a_failed_write_names_the_file_and_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, {"step": 1})

    def full_disk(state, file):
        file.write(b"half a checkpoint")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(loop_module.torch, "save", full_disk)
    with pytest.raises(CheckpointWriteError) as caught:
        save_checkpoint(path, {"step": 2})
    message = str(caught.value)
    assert isinstance(caught.value, OSError)  # the command line prints it as one line
    assert str(path) in message and "No space left" in message and "\n" not in message
    monkeypatch.undo()
    assert torch.load(path, weights_only=False)["step"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt"]
    # A folder that cannot be written: the system's own error, the file named.
    blocked = tmp_path / "a file"
    blocked.write_text("")
    with pytest.raises(CheckpointWriteError, match=r"a file/checkpoint\.pt"):
        save_checkpoint(blocked / "checkpoint.pt", {"step": 3})


# --- resume's refusals ------------------------------------------------------------------


REFUSALS = {
    "another trainer": (dict(trainer="scnerf"), "course nerf train, not course scnerf train"),
    "another preset": (dict(preset=PRESETS["cpu"]), "--preset tiny, not cpu"),
    "another dataset": (dict(data="other"), "another dataset"),
    "another downscale": (dict(downscale=2), "--downscale 1, not 2"),
    "another --init": (dict(same={"init": "self"}), "--init given, not self"),
}  # fmt: skip


@pytest.mark.parametrize("case", list(REFUSALS))
def test_a_resume_of_another_run_is_refused_in_one_line(case, tmp_path):
    data = dataset(tmp_path / "data")
    run(tmp_path, steps=3, identity=RunIdentity("nerf", PRESET, data, same={"init": "given"}))
    before = (tmp_path / "checkpoint.pt").read_bytes()
    change, expected = REFUSALS[case]
    if change.get("data") == "other":
        change = {"data": dataset(tmp_path / "other", content="b")}
    fields = {"trainer": "nerf", "preset": PRESET, "data": data, "same": {"init": "given"}}
    identity = RunIdentity(**{**fields, **change})
    with pytest.raises(TrainingError) as caught:
        TrainingLoop(settings(tmp_path, resume=True, identity=identity))
    message = str(caught.value)
    assert expected in message and "\n" not in message, message
    assert str(tmp_path / "checkpoint.pt") in message
    assert (tmp_path / "checkpoint.pt").read_bytes() == before


def test_a_moved_copy_of_the_dataset_resumes(tmp_path):
    run(tmp_path, steps=3)
    copy = dataset(tmp_path / "copy")  # the same transforms, elsewhere
    result, _ = run(tmp_path, steps=5, resume=True, data=copy)
    assert result.step == 5


# --- the guards -------------------------------------------------------------------------


def test_weights_that_turn_nan_stop_the_run_and_are_never_saved(tmp_path):
    with pytest.raises(TrainingError) as caught:
        run(tmp_path, Toy(torch.Generator(), fail_at=4), steps=20, checkpoint_every_s=0.0)
    message = str(caught.value)
    assert message.startswith("training diverged at step 4"), message
    assert "the checkpoint on disk is the last good one (step 3)" in message
    state = load_checkpoint(tmp_path / "checkpoint.pt", "cpu")
    assert state["step"] == 3 and bool(torch.isfinite(state["weights"]).all())


def test_a_nan_loss_stops_the_run_before_anything_was_saved(tmp_path):
    class NaNLoss(Toy):
        def step(self, step, fraction):
            return {"loss": math.nan, "psnr": math.nan}

    with pytest.raises(TrainingError) as caught:
        run(tmp_path, NaNLoss(torch.Generator()), steps=20)
    message = str(caught.value)
    assert message.startswith("training diverged at step 0")
    assert message.endswith("no checkpoint was written"), message
    assert not (tmp_path / "checkpoint.pt").exists()


def test_a_collapse_stops_the_run(tmp_path):
    with pytest.raises(TrainingError) as caught:
        run(tmp_path, Toy(torch.Generator(), psnr=10.5), constant=10.0, steps=1000)
    message = str(caught.value)
    assert message.startswith("training collapsed: after 500 steps"), message
    assert "a constant colour (10.00 dB)" in message and "--seed" in message
    assert "the checkpoint on disk is the last good one" in message


def test_a_run_far_below_its_budget_says_so_once(tmp_path, capsys):
    result, _ = run(tmp_path, Toy(torch.Generator(), psnr=10.2), constant=10.0, steps=5)
    assert "no better than a constant colour (10.00 dB)" in result.note
    assert capsys.readouterr().err.strip() == f"note: {result.note}"
    good, _ = run(tmp_path / "good", constant=0.0, steps=5)
    assert good.note is None
