"""Module 13 (part 2): curriculum learning, which parameters train when.

Learning the scene and the camera together from scratch is ill-posed: a random radiance
field explains the images no better under the true camera than under a wrong one, so the
camera's gradients are noise at first. SCNeRF therefore adds the parameters in stages,
each once the previous ones have settled:

1. ``nerf``: the radiance field alone, on the initial camera;
2. ``camera``: + the intrinsics and extrinsics (``intrinsics``, ``extrinsics``);
3. ``distortion``: + the radial distortion and the ray offsets (``distortion``,
   ``ray_offsets``), the least constrained parameters, last;
4. ``prd``: + the projected ray distance loss (module 13, part 1) on the correspondences.

A stage, once started, stays on: the groups that train at a step are those of every
stage started at or before it. A curriculum may leave stages out (the ablation's rows:
``{"nerf": 0}`` is NeRF with a frozen camera).

Reference: Y. Jeong et al., "Self-Calibrating Neural Radiance Fields", ICCV 2021, sec. 4.3.
"""

from __future__ import annotations

import numbers
from collections.abc import Mapping

# The stages, in the only order they may start, and the groups each adds.
STAGES = ("nerf", "camera", "distortion", "prd")
STAGE_GROUPS = {
    "nerf": ("nerf",),
    "camera": ("intrinsics", "extrinsics"),
    "distortion": ("distortion", "ray_offsets"),
    "prd": ("prd",),
}
GROUPS = tuple(group for stage in STAGES for group in STAGE_GROUPS[stage])


class Curriculum:
    """Which parameter groups (and losses) train at each step.

    ``Curriculum(starts)`` with ``starts`` mapping stage names of ``STAGES`` to the first
    step (an int >= 0) at which the stage trains, e.g.
    ``Curriculum({"nerf": 0, "camera": 1000, "distortion": 2000, "prd": 3000})``. Stages
    left out never train.

    Raises:
        ValueError: for an unknown stage, a step that is not a non-negative int, no
            ``"nerf"`` stage at step 0, stages that start out of order, or ``"prd"``
            without ``"camera"`` (the distance only trains camera parameters).
    """

    def __init__(self, starts: Mapping[str, int]):
        if not isinstance(starts, Mapping):
            raise ValueError(f"starts must map stage names to steps, got {type(starts).__name__}")
        unknown = sorted(set(starts) - set(STAGES))
        if unknown:
            raise ValueError(f"unknown stage(s) {unknown}: the stages are {list(STAGES)}")
        for stage, step in starts.items():
            if isinstance(step, bool) or not isinstance(step, numbers.Integral) or step < 0:
                raise ValueError(f"starts[{stage!r}] must be an int >= 0, got {step!r}")
        if starts.get("nerf") != 0:
            raise ValueError("the 'nerf' stage must start at step 0")
        present = [stage for stage in STAGES if stage in starts]
        for before, after in zip(present[:-1], present[1:], strict=True):
            if starts[after] < starts[before]:
                raise ValueError(
                    f"stage {after!r} (step {starts[after]}) starts before {before!r} "
                    f"(step {starts[before]}): the order is {list(STAGES)}"
                )
        if "prd" in starts and "camera" not in starts:
            raise ValueError("the 'prd' stage needs the 'camera' stage")
        self.starts = {stage: int(starts[stage]) for stage in present}

    @classmethod
    def evenly(cls, total_steps: int, stages=STAGES) -> Curriculum:
        """``stages`` (a prefix-ordered subset of ``STAGES``) starting evenly over the run.

        Stage k of the m given starts at step ``k * total_steps // m``.
        """
        if (
            isinstance(total_steps, bool)
            or not isinstance(total_steps, numbers.Integral)
            or total_steps < 1
        ):
            raise ValueError(f"total_steps must be a positive int, got {total_steps!r}")
        stages = [stage for stage in STAGES if stage in set(stages)]
        return cls({stage: k * total_steps // len(stages) for k, stage in enumerate(stages)})

    def stage(self, step: int) -> str:
        """The latest stage started at ``step`` (``"nerf"`` at step 0)."""
        # BEGIN SOLUTION
        step = _step(step)
        return [stage for stage, start in self.starts.items() if start <= step][-1]
        # END SOLUTION

    def groups(self, step: int) -> frozenset[str]:
        """The groups of ``GROUPS`` that train at ``step``: those of every started stage."""
        # Hint: a stage that started at an earlier step is still on.
        # BEGIN SOLUTION
        step = _step(step)
        started = [stage for stage, start in self.starts.items() if start <= step]
        return frozenset(g for stage in started for g in STAGE_GROUPS[stage])
        # END SOLUTION

    def trains(self, group: str, step: int) -> bool:
        """Whether ``group`` (one of ``GROUPS``) trains at ``step``."""
        if group not in GROUPS:
            raise ValueError(f"unknown group {group!r}: the groups are {list(GROUPS)}")
        return group in self.groups(step)

    def __repr__(self) -> str:
        return f"Curriculum({self.starts})"


def _step(step) -> int:
    if isinstance(step, bool) or not isinstance(step, numbers.Integral) or step < 0:
        raise ValueError(f"step must be an int >= 0, got {step!r}")
    return int(step)
