"""An occupancy grid that lets the NeRF trainer skip empty space (as nerfacc and instant-ngp do).

The grid covers a cube around the scene and keeps, per cell, a running maximum of the
density the network gave there. A sample in a cell whose density is below a threshold is
not sent through the MLP: it gets density 0 (and colour 0, which then does not matter).
The cube is the scene's box: samples outside it are empty too, as nerfacc treats the
points outside its axis-aligned box (the trainer sizes the cube so that it holds
everything the cameras look at: ``nerf_train.scene_cube``).

The grid starts as the visual hull of the training views' silhouettes where the images
have an alpha channel (``carve``: a cell that projects onto the background of some view is
empty), and occupied everywhere else.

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

import math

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
        # The visual hull: False where a training view's silhouette shows the cell empty.
        self.hull = torch.ones((self.resolution,) * 3, dtype=torch.bool, device=self.centre.device)
        self.enabled = True
        # Whether low density empties a cell (the trainer turns it on after a warm-up, so
        # that cells are not emptied while the network has not found the geometry yet).
        self.use_density = True

    # --- cells ---------------------------------------------------------------------

    def cell_index(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(flat cell index, inside the cube) of every point (..., 3)."""
        scaled = (points - self.centre) / (2 * self.half_size) + 0.5  # [0, 1) inside
        inside = ((scaled >= 0) & (scaled < 1)).all(dim=-1)
        ijk = (scaled * self.resolution).long().clamp(0, self.resolution - 1)
        n = self.resolution
        return (ijk[..., 0] * n + ijk[..., 1]) * n + ijk[..., 2], inside

    def occupied(self, points: torch.Tensor) -> torch.Tensor:
        """Bool (...,): True where a point must be evaluated (in an occupied cell)."""
        if not self.enabled:
            return torch.ones(points.shape[:-1], dtype=torch.bool, device=points.device)
        index, inside = self.cell_index(points)
        occupied = self.hull.reshape(-1)[index]
        if self.use_density:
            occupied = occupied & (self.density.reshape(-1)[index] > self.threshold)
        return inside & occupied

    def occupied_fraction(self) -> float:
        occupied = self.hull & (self.density > self.threshold) if self.use_density else self.hull
        return float(occupied.float().mean())

    def cell_centres(self) -> torch.Tensor:
        """(resolution^3, 3) the centres of the cells, in the order of the flat index."""
        n = self.resolution
        axis = (torch.arange(n, dtype=torch.float32, device=self.centre.device) + 0.5) / n - 0.5
        i, j, k = torch.meshgrid(axis, axis, axis, indexing="ij")
        return self.centre + 2 * self.half_size * torch.stack([i, j, k], -1).reshape(-1, 3)

    @torch.no_grad()
    def carve(self, c2w: torch.Tensor, K: torch.Tensor, alphas: torch.Tensor) -> float:
        """Mark empty the cells that some training view sees as background.

        A cell is carved when its centre projects, in some view (OpenGL cameras ``c2w``
        (N, 4, 4), intrinsics ``K``), onto a pixel whose alpha is 0 in every pixel within
        the cell's projected radius (the masks are dilated by it, so that a cell the
        silhouette only grazes is kept). Views whose alpha is 1 everywhere (no silhouette)
        carve nothing. Returns the fraction of cells left in the hull.
        """
        n_views, height, width = alphas.shape
        centres = self.cell_centres()
        cell_radius = float(3**0.5 * self.half_size / self.resolution)
        hull = torch.ones(centres.shape[0], dtype=torch.bool, device=centres.device)
        for view in range(n_views):
            alpha = alphas[view].to(centres.device)
            if bool((alpha > 0).all()):
                continue
            pose = c2w[view].to(centres.device)
            alive = hull.nonzero()[:, 0]  # only the cells still in the hull need a look
            camera = (centres[alive] - pose[:3, 3]) @ pose[:3, :3]  # OpenGL camera frame
            depth = -camera[:, 2]
            in_front = depth > 1e-6
            if not bool(in_front.any()):
                continue
            safe = depth.clamp_min(1e-6)
            x, y = camera[:, 0] / safe, -camera[:, 1] / safe  # y down, as the pixel rows
            u = K[0, 0] * x + K[0, 1] * y + K[0, 2]
            v = K[1, 1] * y + K[1, 2]
            nearest = max(float(depth[in_front].min()), 1e-6)
            radius = math.ceil(float(K[0, 0]) * cell_radius / nearest)
            covered = (
                torch.nn.functional.max_pool2d(
                    (alpha > 0).float()[None, None], 2 * radius + 1, stride=1, padding=radius
                )[0, 0]
                > 0
            )
            column, row = torch.floor(u).long(), torch.floor(v).long()
            seen = in_front & (column >= 0) & (column < width) & (row >= 0) & (row < height)
            background = torch.zeros_like(seen)
            background[seen] = ~covered[row[seen], column[seen]]
            hull[alive[background]] = False
        self.hull = hull.reshape(self.hull.shape)
        return float(hull.float().mean())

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
        """Decay every cell, then probe ``fraction`` of the cells in the hull (cells
        outside it are known empty) at one random point each."""
        finite = torch.isfinite(self.density)
        self.density[finite] *= self.decay
        candidates = self.hull.reshape(-1).nonzero()[:, 0]
        if candidates.numel() == 0:
            return
        device = self.density.device
        count = max(1, int(fraction * candidates.numel()))
        pick = torch.randperm(candidates.numel(), generator=generator, device=device)[:count]
        index = candidates[pick]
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
            "hull": self.hull.cpu(),
            "use_density": self.use_density,
        }

    @classmethod
    def from_state(cls, state: dict, device=None) -> OccupancyGrid:
        grid = cls(
            state["centre"], state["half_size"], state["resolution"], state["threshold"],
            state["decay"], device=device,
        )  # fmt: skip
        grid.density = state["density"].to(grid.centre.device)
        grid.enabled = bool(state["enabled"])
        grid.hull = state["hull"].to(grid.centre.device)
        grid.use_density = bool(state.get("use_density", True))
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
