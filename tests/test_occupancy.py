"""The NeRF trainer's occupancy grid (``course/engine/occupancy.py``) and its scene cube.

The cube is the scene's box: points outside it are empty, as inside an empty cell. The
grid's visual hull is carved from the bundled scene's training silhouettes and checked
against the true surface of the test views (their depth maps, back-projected through the
reference ``get_rays``); ``SkipEmpty`` is compared with the bare network, and the density
updates (``record``, ``refresh``) and the state round trip are checked cell by cell.
"""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
import torch

from course.data.blender import load_blender
from course.engine.nerf_train import scene_cube
from course.engine.occupancy import OccupancyGrid, SkipEmpty
from data_synthetic import NERF_SCENE_DIR
from solutions.nerf.model import NeRF
from solutions.nerf.rays import get_rays


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """One torch thread: the machines that run the tests share their cores with other
    work, and torch's threads then wait on each other (carving is 10x slower with two)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def train_views():
    return load_blender(NERF_SCENE_DIR, "train")


@pytest.fixture(scope="module")
def test_views():
    return load_blender(NERF_SCENE_DIR, "test")


@pytest.fixture(scope="module")
def carved(train_views):
    """The grid the ``cpu`` preset trains with (64^3), carved from all 100 training views."""
    centre, half_size = scene_cube(train_views.c2w, train_views.far)
    grid = OccupancyGrid(centre, half_size, resolution=64)
    fraction = grid.carve(train_views.c2w, train_views.K, train_views.alphas)
    return grid, fraction


def surface_points(views, k: int) -> torch.Tensor:
    """The true surface points seen by test view ``k``: o + t d at the z-depth t (the
    reference's rays have camera-frame z = -1, so t is the z-depth)."""
    depth = torch.from_numpy(np.load(NERF_SCENE_DIR / f"test/r_{k}_depth.npy"))
    origins, directions = get_rays(views.height, views.width, views.K, views.c2w[k])
    hit = torch.isfinite(depth)
    assert hit.sum() > 100  # the view sees the objects
    return origins[hit] + depth[hit][:, None] * directions[hit]


def in_hull(grid: OccupancyGrid, points: torch.Tensor) -> torch.Tensor:
    index, inside = grid.cell_index(points)
    return inside & grid.hull.reshape(-1)[index]


# --- the scene cube ------------------------------------------------------------------------


def test_scene_cube_of_the_bundled_cameras_is_the_blender_cube(train_views):
    # Cameras at radius 4 looking at the origin, far 6: the cube reaches from the origin
    # to far from the nearest camera, 6 - 4 = 2. The cameras' radius is 4 to float32
    # precision, so 1e-5 is the tolerance.
    radii = train_views.c2w[:, :3, 3].norm(dim=1)
    assert torch.allclose(radii, torch.full_like(radii, 4.0), atol=1e-5)
    assert train_views.far == 6.0
    centre, half_size = scene_cube(train_views.c2w, train_views.far)
    assert float(centre.norm()) < 1e-5
    assert half_size == pytest.approx(2.0, abs=1e-5)


def test_scene_cube_moves_with_the_cameras(train_views):
    shift = torch.tensor([1.5, -2.0, 0.7])
    moved = train_views.c2w.clone()
    moved[:, :3, 3] += shift
    centre, half_size = scene_cube(moved, train_views.far)
    assert torch.allclose(centre, shift, atol=1e-5)
    assert half_size == pytest.approx(2.0, abs=1e-5)


def test_scene_cube_of_the_blender_cameras_keeps_its_rule_given_near(train_views):
    # An orbit converges (axes spread far beyond FORWARD_FACING_DEG): near, K and the size
    # change nothing.
    size = (train_views.width, train_views.height)
    centre, half_size = scene_cube(train_views.c2w, train_views.far, 2.0, train_views.K, size)
    assert float(centre.norm()) < 1e-5
    assert half_size == pytest.approx(2.0, abs=1e-5)


@pytest.mark.parametrize("toe_in_deg", [0.0, 1.0, 5.0])
def test_scene_cube_of_forward_facing_cameras_holds_every_frustum(toe_in_deg):
    # A 4x4 grid of cameras in the plane z = 0 looking down -z, each turned toward a point
    # `toe_in_deg` off parallel: the least-squares point of their axes is ill-conditioned
    # (behind them, or deep in the scene). Every point of every frustum between near and
    # far must lie in the cube, and the cube must not be far larger than their hull.
    near, far, width, height = 2.0, 9.0, 128, 96
    K = torch.tensor([[112.0, 0.0, 64.0], [0.0, 111.0, 48.0], [0.0, 0.0, 1.0]])
    generator = torch.Generator().manual_seed(3)
    poses = []
    for x in torch.linspace(-0.6, 0.6, 4):
        for y in torch.linspace(-0.4, 0.4, 4):
            turn = math.radians(toe_in_deg) * (2 * torch.rand(2, generator=generator) - 1)
            c, s = torch.cos(turn), torch.sin(turn)
            Ry = torch.tensor([[c[0], 0, s[0]], [0, 1, 0], [-s[0], 0, c[0]]])
            Rx = torch.tensor([[1, 0, 0], [0, c[1], -s[1]], [0, s[1], c[1]]])
            pose = torch.eye(4)
            pose[:3, :3] = Ry @ Rx
            pose[:3, 3] = torch.tensor([float(x), float(y), 0.0])
            poses.append(pose)
    c2w = torch.stack(poses)
    centre, half_size = scene_cube(c2w, far, near, K, (width, height))
    u, v = torch.meshgrid(torch.linspace(0, width, 9), torch.linspace(0, height, 7), indexing="ij")
    directions = torch.stack(
        [(u - K[0, 2]) / K[0, 0], -(v - K[1, 2]) / K[1, 1], -torch.ones_like(u)], dim=-1
    ).reshape(-1, 3)
    points = torch.cat([directions * z for z in torch.linspace(near, far, 8)])
    world = points[None] @ c2w[:, :3, :3].transpose(1, 2) + c2w[:, None, :3, 3]
    assert float((world.reshape(-1, 3) - centre).abs().max()) <= half_size
    extent = world.reshape(-1, 3).amax(0) - world.reshape(-1, 3).amin(0)
    assert half_size <= 1.1 * float(extent.max()) / 2 + 1e-4


# --- carving -----------------------------------------------------------------------------


def test_carving_keeps_every_true_surface_point_of_the_test_views(carved, test_views):
    grid, _ = carved
    for k in range(len(test_views)):
        points = surface_points(test_views, k)
        kept = in_hull(grid, points)
        assert bool(kept.all()), f"test view {k}: {int((~kept).sum())} surface points carved"


def test_carving_removes_most_of_the_cube(carved):
    grid, fraction = carved
    assert fraction == pytest.approx(float(grid.hull.float().mean()))
    # The objects lie in the scene's bounding sphere of radius 1.3 (scene.json): 9.2 of
    # the cube's 64 cubic units, 14%. The hull of 100 views around the objects hugs them
    # (measured: 6%), so it must stay below that sphere's share of the cube.
    sphere = 4 / 3 * math.pi * 1.3**3 / 4.0**3
    assert fraction < sphere, fraction
    # Nearly every cell outside that sphere (by more than a cell's diagonal) is seen as
    # background by some camera (measured: 0.5% kept, near the cube's corners that few
    # cameras see).
    centres = grid.cell_centres()
    diagonal = math.sqrt(3) * 2 * grid.half_size / grid.resolution
    outside = centres.norm(dim=1) > 1.3 + diagonal
    assert float(grid.hull.reshape(-1)[outside].float().mean()) < 0.05


def test_views_without_a_silhouette_carve_nothing(train_views):
    grid = OccupancyGrid(torch.zeros(3), 2.0, resolution=16)
    opaque = torch.ones_like(train_views.alphas[:5])
    assert grid.carve(train_views.c2w[:5], train_views.K, opaque) == 1.0
    assert bool(grid.hull.all())


def test_one_view_carves_its_background_and_keeps_its_silhouette(train_views):
    # A silhouette that fills the image's top-left quadrant only: the cells the pixels of
    # that quadrant see stay, those seen by the bottom-right quadrant go. The rays come
    # from the reference get_rays, so a flipped axis in the carving's projection fails.
    c2w, K = train_views.c2w[0], train_views.K
    height, width = train_views.height, train_views.width
    alpha = torch.zeros(1, height, width)
    alpha[0, : height // 2, : width // 2] = 1.0
    # A cube of half-size 1 is > 2.2 from the camera: the dilation of the mask and a
    # cell's projection are a few pixels, well inside the 10-pixel margins below.
    grid = OccupancyGrid(torch.zeros(3), 1.0, resolution=32)
    fraction = grid.carve(c2w[None], K, alpha)
    assert 0 < fraction < 1
    origins, directions = get_rays(height, width, K, c2w)
    t = torch.linspace(2.0, 6.0, 200)
    inside_block = origins[10:40, 10:40, None] + t[:, None] * directions[10:40, 10:40, None]
    outside_block = origins[60:90, 60:90, None] + t[:, None] * directions[60:90, 60:90, None]
    for points, expected in ((inside_block, True), (outside_block, False)):
        index, inside = grid.cell_index(points.reshape(-1, 3))
        assert int(inside.sum()) > 1000  # the rays cross the cube
        assert bool((grid.hull.reshape(-1)[index[inside]] == expected).all())
    # Cells behind the camera are not carved, although the mask is mostly background: a
    # cube 2 to 4 units behind it keeps every cell.
    behind = OccupancyGrid(c2w[:3, 3] + 3 * c2w[:3, 2], 1.0, resolution=8)
    assert behind.carve(c2w[None], K, alpha) == 1.0


# --- SkipEmpty -----------------------------------------------------------------------------


def small_network(seed: int = 0) -> NeRF:
    torch.manual_seed(seed)
    return NeRF(depth=2, width=16, skips=(), pos_freqs=2, dir_freqs=1)


def half_empty_grid() -> tuple[OccupancyGrid, torch.Tensor]:
    """A 4^3 grid over [-1, 1]^3 whose cells with an even i + j + k are empty, and that
    emptiness as an independent function of the points."""
    grid = OccupancyGrid(torch.zeros(3), 1.0, resolution=4)
    ijk = torch.stack(torch.meshgrid(*[torch.arange(4)] * 3, indexing="ij"), -1)
    empty = ijk.sum(-1) % 2 == 0
    grid.density = torch.where(empty, 0.0, 1.0)
    return grid, empty


def expected_keep(points: torch.Tensor, empty: torch.Tensor) -> torch.Tensor:
    """Inside [-1, 1)^3 and in a cell that is not empty: the cube is the scene's box."""
    cells = torch.floor((points + 1) / 2 * 4).long()
    inside = ((cells >= 0) & (cells < 4)).all(-1)
    clamped = cells.clamp(0, 3)
    return inside & ~empty[clamped[..., 0], clamped[..., 1], clamped[..., 2]]


def random_points(shape, seed=1):
    generator = torch.Generator().manual_seed(seed)
    x = torch.rand((*shape, 3), generator=generator) * 3 - 1.5  # 30% inside the cube
    d = torch.randn((*shape, 3), generator=generator)
    return x, d


def test_skip_empty_is_the_model_at_occupied_points_and_zero_elsewhere():
    model = small_network()
    grid, empty = half_empty_grid()
    wrapper = SkipEmpty(model, grid).eval()
    x, d = random_points((40, 25))
    keep = expected_keep(x, empty)
    assert 0.1 < float(keep.float().mean()) < 0.2  # half the cells of 30% of the points
    with torch.no_grad():
        rgb, sigma = wrapper(x, d)
        rgb_all, sigma_all = model(x, d)
    assert rgb.shape == (40, 25, 3) and sigma.shape == (40, 25)
    # The same network on a sub-batch: equal to float32 rounding.
    torch.testing.assert_close(rgb[keep], rgb_all[keep])
    torch.testing.assert_close(sigma[keep], sigma_all[keep])
    assert bool((rgb[~keep] == 0).all()) and bool((sigma[~keep] == 0).all())
    assert wrapper.asked == 1000 and wrapper.evaluated == int(keep.sum())
    assert torch.equal(grid.occupied(x), keep)


def test_skip_empty_treats_the_outside_of_the_cube_as_empty_unless_disabled():
    model = small_network()
    grid = OccupancyGrid(torch.zeros(3), 1.0, resolution=4)  # occupied everywhere inside
    wrapper = SkipEmpty(model, grid).eval()
    x, d = random_points((500,))
    outside = (x.abs() >= 1).any(-1)
    assert 0.6 < float(outside.float().mean()) < 0.8
    with torch.no_grad():
        rgb, sigma = wrapper(x, d)
        rgb_all, sigma_all = model(x, d)
    torch.testing.assert_close(sigma[~outside], sigma_all[~outside])
    torch.testing.assert_close(rgb[~outside], rgb_all[~outside])
    assert bool((sigma[outside] == 0).all()) and bool((rgb[outside] == 0).all())
    assert wrapper.evaluated == int((~outside).sum())
    # Every cell empty: nothing is evaluated, the output is zero.
    grid.density.zero_()
    with torch.no_grad():
        rgb, sigma = wrapper(x, d)
    assert bool((rgb == 0).all()) and bool((sigma == 0).all())
    assert wrapper.evaluated == int((~outside).sum())
    # A disabled grid evaluates everything, outside the cube too.
    grid.enabled = False
    with torch.no_grad():
        rgb, sigma = wrapper(x, d)
    torch.testing.assert_close(sigma, sigma_all)
    torch.testing.assert_close(rgb, rgb_all)


def test_gradients_flow_through_the_evaluated_points_only():
    grid, empty = half_empty_grid()
    x, d = random_points((300,), seed=2)
    keep = expected_keep(x, empty)
    wrapped, bare = small_network(3), small_network(3)
    rgb, sigma = SkipEmpty(wrapped, grid, record=False)(x, d)
    ((rgb**2).sum() + sigma.sum()).backward()
    rgb_kept, sigma_kept = bare(x[keep], d[keep])
    ((rgb_kept**2).sum() + sigma_kept.sum()).backward()
    for (name, p), q in zip(wrapped.named_parameters(), bare.parameters(), strict=True):
        assert p.grad is not None and bool(p.grad.abs().sum() > 0), name
        torch.testing.assert_close(p.grad, q.grad, msg=name)


def test_skip_empty_records_the_densities_it_evaluates_while_training_only():
    model = small_network()
    grid = OccupancyGrid(torch.zeros(3), 1.0, resolution=4)
    x, d = random_points((200,), seed=4)
    SkipEmpty(model, grid).eval()(x, d)
    assert bool(torch.isinf(grid.density).all())  # evaluation: nothing recorded
    wrapper = SkipEmpty(model, grid).train()
    _, sigma = wrapper(x, d)
    index, inside = grid.cell_index(x)
    flat = grid.density.reshape(-1)
    for cell in index[inside].unique():
        here = inside & (index == cell)
        assert float(flat[cell]) == pytest.approx(float(sigma[here].detach().max()), rel=1e-6)


# --- density updates ---------------------------------------------------------------------


def test_record_raises_a_cell_to_the_largest_density_seen():
    grid = OccupancyGrid(torch.zeros(3), 1.0, resolution=2)  # 8 cells of side 1
    a = torch.tensor([[0.2, 0.3, 0.4], [0.9, 0.1, 0.5]])  # both in the cell (1, 1, 1)
    cell_a = (1 * 2 + 1) * 2 + 1
    outside = torch.tensor([[1.5, 0.0, 0.0]])
    grid.record(torch.cat([a, outside]), torch.tensor([0.3, 0.7, 9.0]))
    flat = grid.density.reshape(-1)
    assert float(flat[cell_a]) == pytest.approx(0.7)  # the first value replaces inf
    others = torch.arange(8) != cell_a
    assert bool(torch.isinf(flat[others]).all())  # the point outside changed nothing
    grid.record(a[:1], torch.tensor([0.2]))
    assert float(flat[cell_a]) == pytest.approx(0.7)  # a smaller value: no change
    grid.record(a[1:], torch.tensor([1.5]))
    assert float(flat[cell_a]) == pytest.approx(1.5)
    grid.record(a[:1], torch.tensor([0.0]))
    assert float(flat[cell_a]) == pytest.approx(1.5)
    # A cell first seen at density 0 is empty (below the threshold).
    b = torch.tensor([[-0.5, -0.5, -0.5]])
    grid.record(b, torch.tensor([0.0]))
    assert not bool(grid.occupied(b)) and bool(grid.occupied(a).all())


def test_refresh_decays_every_cell_and_probes_a_fraction_at_points_inside_them():
    grid = OccupancyGrid(torch.zeros(3), 1.0, resolution=4, decay=0.9)
    grid.density.fill_(1.0)
    grid.density[0, 0, 0] = float("inf")
    probes = []

    def density(points):
        probes.append(points.clone())
        return torch.full(points.shape[:1], 5.0)

    generator = torch.Generator().manual_seed(0)
    grid.refresh(density, fraction=0.25, generator=generator)
    (points,) = probes
    assert points.shape == (16, 3)  # a quarter of the 64 cells of the hull (all of them)
    index, inside = grid.cell_index(points)
    assert bool(inside.all())
    flat = grid.density.reshape(-1)
    probed = torch.zeros(64, dtype=torch.bool)
    probed[index] = True
    assert bool((flat[probed] == 5.0).all())  # the probe raised them (inf included)
    unprobed = ~probed
    unprobed[0] = False
    torch.testing.assert_close(flat[unprobed], torch.full_like(flat[unprobed], 0.9))
    if not probed[0]:
        assert math.isinf(float(flat[0]))  # not decayed: still unknown
    # Cells the probe finds dense come back from empty; cells outside the hull (known
    # empty) are never probed, and fraction 1 probes every cell of the hull once.
    grid.density.fill_(0.0)
    grid.hull.reshape(-1)[:32] = False
    grid.refresh(lambda p: torch.full(p.shape[:1], 2.0), fraction=1.0, generator=generator)
    flat = grid.density.reshape(-1)
    assert bool((flat[32:] == 2.0).all()) and bool((flat[:32] == 0.0).all())
    assert grid.occupied_fraction() == pytest.approx(0.5)


def test_state_round_trip_through_a_saved_file(train_views):
    grid = OccupancyGrid(torch.tensor([0.5, -0.2, 0.1]), 1.5, resolution=8, threshold=0.1,
                         decay=0.8)  # fmt: skip
    grid.carve(train_views.c2w[:10], train_views.K, train_views.alphas[:10])
    grid.density = torch.rand(8, 8, 8, generator=torch.Generator().manual_seed(5)) * 0.2
    buffer = io.BytesIO()
    torch.save(grid.state_dict(), buffer)
    buffer.seek(0)
    back = OccupancyGrid.from_state(torch.load(buffer, weights_only=False))
    assert torch.equal(back.centre, grid.centre) and back.half_size == grid.half_size
    assert (back.resolution, back.threshold, back.decay) == (8, 0.1, 0.8)
    assert torch.equal(back.density, grid.density) and torch.equal(back.hull, grid.hull)
    x, _ = random_points((2000,), seed=6)
    assert torch.equal(back.occupied(x), grid.occupied(x))
    assert 0 < grid.occupied_fraction() < 1
    grid.enabled = False
    assert OccupancyGrid.from_state(grid.state_dict()).enabled is False
