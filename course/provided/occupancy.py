"""An occupancy grid that lets the NeRF trainer skip empty space (as nerfacc and instant-ngp do).

The grid covers a cube around the scene and keeps, per cell, a running maximum of the
density the network gave there. A sample in a cell whose density is below a threshold is
not sent through the MLP: it gets density 0 (and colour 0, which then does not matter).
Samples outside the cube are always evaluated, so the grid changes only the speed, never
what can be learned outside it.

The densities come from two places, both cheap:
- every sample the training steps evaluate is recorded (``SkipEmpty.forward``), and
- every ``refresh_every`` steps, a random ``refresh_fraction`` of the cells is probed at a
  random point, skipped cells included, so a cell wrongly marked empty comes back.
Old values decay (``decay`` per refresh), so a cell that empties while training does too.

``SkipEmpty(model, grid)`` is the wrapper: it behaves as the model (``forward(x, d) ->
(rgb, sigma)``), so the student's ``render_rays``, ``volume_render`` and ``sample_pdf`` stay
on the path of every step; only the MLP's work on empty samples is saved.
"""

from __future__ import annotations

import torch
from torch import nn


class OccupancyGrid:
    """A ``resolution``^3 grid over the cube ``centre +- half_size``."""

    def __init__(
        self,
        centre,
        half_size: float,
        resolution: int = 64,
        threshold: float = 0.05,
        decay: float = 0.95,
        device=None,
    ):
        self.centre = torch.as_tensor(centre, dtype=torch.float32, device=device).reshape(3)
        self.half_size = float(half_size)
        self.resolution = int(resolution)
        self.threshold = float(threshold)
        self.decay = float(decay)
        # Starts occupied everywhere: nothing is skipped until the network says it is empty.
        self.density = torch.full(
            (self.resolution,) * 3, float("inf"), dtype=torch.float32, device=self.centre.device
        )
        self.enabled = True

    # --- cells ---------------------------------------------------------------------

    def cell_index(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(flat cell index, inside the cube) of every point (..., 3)."""
        scaled = (points - self.centre) / (2 * self.half_size) + 0.5  # [0, 1) inside
        inside = ((scaled >= 0) & (scaled < 1)).all(dim=-1)
        ijk = (scaled * self.resolution).long().clamp(0, self.resolution - 1)
        n = self.resolution
        return (ijk[..., 0] * n + ijk[..., 1]) * n + ijk[..., 2], inside

    def occupied(self, points: torch.Tensor) -> torch.Tensor:
        """Bool (...,): True where a point must be evaluated (occupied, or outside)."""
        if not self.enabled:
            return torch.ones(points.shape[:-1], dtype=torch.bool, device=points.device)
        index, inside = self.cell_index(points)
        return ~inside | (self.density.reshape(-1)[index] > self.threshold)

    def occupied_fraction(self) -> float:
        return float((self.density > self.threshold).float().mean())

    # --- updates ----------------------------------------------------------------------

    @torch.no_grad()
    def record(self, points: torch.Tensor, sigma: torch.Tensor) -> None:
        """Raise each cell's value to the largest density seen there in ``sigma``."""
        index, inside = self.cell_index(points.reshape(-1, 3))
        flat = self.density.reshape(-1)
        values = sigma.detach().reshape(-1)[inside].to(flat.dtype)
        index = index[inside]
        seen = torch.full_like(flat, -1.0).scatter_reduce(0, index, values, reduce="amax")
        observed = seen >= 0
        # A recorded cell takes the new maximum (a finite value replaces the initial inf).
        flat[observed] = torch.where(
            torch.isinf(flat[observed]),
            seen[observed],
            torch.maximum(flat[observed], seen[observed]),
        )

    @torch.no_grad()
    def refresh(self, density_fn, fraction: float, generator=None) -> None:
        """Decay every cell, then probe ``fraction`` of them at one random point each."""
        finite = torch.isfinite(self.density)
        self.density[finite] *= self.decay
        n_cells = self.density.numel()
        count = max(1, int(fraction * n_cells))
        device = self.density.device
        index = torch.randint(n_cells, (count,), generator=generator, device=device)
        n = self.resolution
        ijk = torch.stack([index // (n * n), (index // n) % n, index % n], dim=-1).float()
        jitter = torch.rand((count, 3), generator=generator, device=device)
        points = self.centre + ((ijk + jitter) / n - 0.5) * (2 * self.half_size)
        sigma = density_fn(points)
        flat = self.density.reshape(-1)
        flat[index] = torch.where(
            torch.isinf(flat[index]), sigma, torch.maximum(flat[index], sigma)
        )

    def state_dict(self) -> dict:
        return {
            "centre": self.centre.cpu(),
            "half_size": self.half_size,
            "resolution": self.resolution,
            "threshold": self.threshold,
            "decay": self.decay,
            "density": self.density.cpu(),
            "enabled": self.enabled,
        }

    @classmethod
    def from_state(cls, state: dict, device=None) -> OccupancyGrid:
        grid = cls(
            state["centre"], state["half_size"], state["resolution"], state["threshold"],
            state["decay"], device=device,
        )  # fmt: skip
        grid.density = state["density"].to(grid.centre.device)
        grid.enabled = bool(state["enabled"])
        return grid


class SkipEmpty(nn.Module):
    """``model`` evaluated only where ``grid`` says a sample may be occupied.

    Counts the samples it was asked for and those it evaluated (``asked``, ``evaluated``),
    so that the trainer can report what the grid saves.
    """

    def __init__(self, model: nn.Module, grid: OccupancyGrid, record: bool = True):
        super().__init__()
        self.model = model
        self.grid = grid
        self.record = record
        self.asked = 0
        self.evaluated = 0

    def forward(self, x: torch.Tensor, d: torch.Tensor):
        shape = x.shape[:-1]
        flat_x, flat_d = x.reshape(-1, 3), d.reshape(-1, 3)
        keep = self.grid.occupied(flat_x)
        self.asked += keep.numel()
        kept = int(keep.sum())
        self.evaluated += kept
        if kept == keep.numel():
            rgb, sigma = self.model(flat_x, flat_d)
        else:
            rgb_kept, sigma_kept = self.model(flat_x[keep], flat_d[keep])
            rgb = flat_x.new_zeros(flat_x.shape).index_put((keep,), rgb_kept)
            sigma = flat_x.new_zeros(flat_x.shape[:1]).index_put((keep,), sigma_kept)
        if self.record and self.training:
            self.grid.record(flat_x[keep], sigma[keep])
        return rgb.reshape(*shape, 3), sigma.reshape(shape)
