"""The NeRF trainer's presets: network size, samples, batch and schedule.

- ``tiny``: seconds on a CPU; what the autograder and the project's tests train.
- ``cpu``: the default, for a 2-core laptop (the demo, students); chosen from measurements
  on such a machine (see bench/bench_nerf.py).
- ``paper``: the configuration of Mildenhall et al. (ECCV 2020), for a GPU: 8 x 256 MLP,
  64 coarse + 128 fine samples, 4096 rays a batch, learning rate 5e-4 decaying to 5e-5.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass


@dataclass(frozen=True)
class Preset:
    """Everything the trainer needs to know besides the data."""

    name: str
    depth: int  # the MLP on the position: layers ...
    width: int  # ... of this width
    skips: tuple[int, ...]  # layer indices after which gamma(x) is concatenated again
    pos_freqs: int
    dir_freqs: int
    n_coarse: int  # samples per ray, coarse pass
    n_fine: int  # extra samples per ray, fine pass (0: none)
    separate_fine: bool  # a second network for the fine pass (the paper) or one for both
    batch_rays: int
    lr: float  # Adam's learning rate at the start ...
    lr_final: float  # ... decayed exponentially to this at the end of the budget
    iterations: int  # the budget in steps when no --max-minutes is given
    occupancy_grid: bool  # skip empty space with an occupancy grid
    grid_resolution: int = 64
    # The grid's density test (a cell is empty when the network's density there is low)
    # starts after this fraction of the budget; the silhouettes' hull applies from the start.
    grid_warmup: float = 0.1
    # Centre-crop warm-up: the first part of training draws rays from the central
    # ``precrop_size`` of each image only (the object, not the white around it). Sized by
    # a fraction of the budget (``precrop_budget``); ``precrop_steps`` (a fixed number of
    # steps, as the widely used PyTorch port does) exists only to reproduce that port.
    precrop_budget: float = 0.0
    precrop_steps: int = 0
    precrop_size: float = 0.5

    def replace(self, **changes) -> Preset:
        return dataclasses.replace(self, **changes)


PRESETS = {
    "tiny": Preset(
        name="tiny", depth=2, width=32, skips=(), pos_freqs=6, dir_freqs=2,
        n_coarse=16, n_fine=16, separate_fine=False, batch_rays=256,
        lr=5e-3, lr_final=5e-4, iterations=200, occupancy_grid=False, grid_resolution=32,
    ),
    "cpu": Preset(
        name="cpu", depth=4, width=64, skips=(2,), pos_freqs=10, dir_freqs=4,
        n_coarse=64, n_fine=32, separate_fine=False, batch_rays=1024,
        lr=5e-3, lr_final=2.5e-4, iterations=20000, occupancy_grid=True,
    ),
    "paper": Preset(
        name="paper", depth=8, width=256, skips=(4,), pos_freqs=10, dir_freqs=4,
        n_coarse=64, n_fine=128, separate_fine=True, batch_rays=4096,
        lr=5e-4, lr_final=5e-5, iterations=200000, occupancy_grid=True, grid_resolution=128,
    ),
}  # fmt: skip
