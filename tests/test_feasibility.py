"""The batched TaskFilter against hand-made layouts and against a plain DFS."""
import itertools

import pytest
import torch

from dualcl.env.feasibility import (NUM_CELLS, PLUS_CELLS, blocked_grid, cell_centres, cell_of,
                                    connected_components, inside_cells, is_feasible,
                                    reference_dfs_feasible, training_layouts)
from dualcl.env.task import TaskBatch

TALL, LOW = 1.2, 0.6


def make_tasks(obstacles, drones_xy, evader_xy) -> TaskBatch:
    """One task: obstacles as (x, y, height[, radius]), drones at xy points (z = 1.0)."""
    tasks = TaskBatch.empty(1, num_drones=len(drones_xy))
    for k, o in enumerate(obstacles):
        x, y, h, r = (*o, 0.3) if len(o) == 3 else o
        tasks.obstacle_xy[0, k] = torch.tensor([x, y])
        tasks.obstacle_height[0, k], tasks.obstacle_radius[0, k] = h, r
        tasks.obstacle_active[0, k] = True
    tasks.drone_pos[0, :, :2] = torch.tensor(drones_xy)
    tasks.drone_pos[0, :, 2] = 1.0
    tasks.evader_pos[0] = torch.tensor([*evader_xy, 1.0])
    return tasks


def feasible(obstacles, drones_xy, evader_xy) -> bool:
    return bool(is_feasible(make_tasks(obstacles, drones_xy, evader_xy))[0])


def reference_labels(blocked_row) -> list[int]:
    """Component labels (smallest flat index of the component) by repeated reference DFS."""
    labels = [-1] * NUM_CELLS
    for c in range(NUM_CELLS):
        if not blocked_row[c] and labels[c] < 0:
            for d in range(c, NUM_CELLS):
                if labels[d] < 0 and not blocked_row[d] and reference_dfs_feasible(blocked_row, [d], c):
                    labels[d] = c
    return labels


# ---------------------------------------------------------------------- grid
def test_cell_grid_geometry():
    centres = cell_centres()
    assert centres.shape == (144, 2)
    assert torch.allclose(centres[0], torch.tensor([-0.825, -0.825]))
    i, j = 3, 7
    assert torch.allclose(centres[i * 12 + j], torch.tensor([-0.825 + 0.15 * i, -0.825 + 0.15 * j]))
    assert torch.equal(cell_of(centres), torch.arange(144))
    # points anywhere inside a cell map to it; points off the grid are clamped
    assert cell_of(torch.tensor([[-0.9 + 0.15 * 3 + 0.01, -0.9 + 0.15 * 8 + 0.14]])).item() == 3 * 12 + 8
    assert cell_of(torch.tensor([[5.0, 5.0], [-5.0, -5.0], [5.0, -5.0]])).tolist() == [143, 0, 132]


def test_inside_cells_and_obstacle_footprint():
    assert int(inside_cells().sum()) == 96
    tasks = make_tasks([(0.0, 0.0, TALL)], [(0.5, 0.5)], (-0.5, -0.5))
    blocked = blocked_grid(tasks)[0]
    # a 0.3 m obstacle blocks the 4 x 4 cells around its axis (centres within 0.35 m)
    assert int(blocked.sum()) == 48 + 16
    assert int(blocked_grid(make_tasks([(0.0, 0.0, LOW)], [(0.5, 0.5)], (0, 0.5)))[0].sum()) == 48
    assert int(blocked_grid(make_tasks([(0.0, 0.0, LOW)], [(0.5, 0.5)], (0, 0.5)),
                            tall_only=False)[0].sum()) == 64
    # explicit tensors give the same grid as a TaskBatch
    explicit = blocked_grid(tasks.obstacle_xy, tasks.obstacle_radius, tasks.obstacle_height,
                            tasks.obstacle_active)
    assert torch.equal(explicit[0], blocked)


# ---------------------------------------------------------------------- hand-made layouts
def test_empty_arena_is_feasible():
    assert feasible([], [(-0.7, 0.0), (0.7, 0.0), (0.0, 0.7), (0.0, -0.7)], (0.3, 0.3))


def test_tall_wall_separates_and_low_wall_does_not():
    wall = [(0.0, 0.0, TALL), (0.0, 0.6, TALL), (0.0, -0.6, TALL)]
    left = [(-0.5, 0.0), (-0.5, 0.5), (-0.5, -0.5), (-0.7, 0.1)]
    assert not feasible(wall, left, (0.5, 0.0))
    assert feasible(wall, left, (-0.6, 0.3))
    assert not feasible(wall, left[:3] + [(0.5, 0.5)], (-0.6, 0.3))  # one drone on the wrong side
    low_wall = [(x, y, LOW) for x, y, _ in wall]
    assert feasible(low_wall, left, (0.5, 0.0))
    # a drone hovering over a low obstacle is in a free cell
    assert feasible(low_wall, [(0.0, 0.6)], (0.5, 0.0))


def test_curve_search_is_connected_around_the_bottom():
    curve = [(0.0, 0.0, TALL), (0.0, 0.6, TALL)]
    assert feasible(curve, [(-0.5, 0.5), (-0.6, 0.0), (-0.3, -0.6), (0.3, -0.7)], (0.5, 0.5))
    # closing the bottom gap separates the two sides
    assert not feasible(curve + [(0.0, -0.6, TALL)], [(-0.5, 0.5)], (0.5, 0.5))


def test_enclosed_cells():
    # two tall edge obstacles seal the quadrant between them (4-connectivity: no diagonal moves)
    assert not feasible([(0.6, 0.0, TALL), (0.0, 0.6, TALL)], [(0.5, 0.5)], (-0.5, -0.5))
    assert feasible([(0.6, 0.0, TALL), (0.0, 0.6, TALL)], [(0.5, 0.5)], (0.4, 0.4))
    assert feasible([(0.6, 0.0, LOW), (0.0, 0.6, TALL)], [(0.5, 0.5)], (-0.5, -0.5))
    # a ring of four thin posts on the 4-neighbours of a cell isolates that cell
    c = cell_centres()[4 * 12 + 4].tolist()
    ring = [(c[0] + dx, c[1] + dy, TALL, 0.05) for dx, dy in ((0.15, 0), (-0.15, 0), (0, 0.15), (0, -0.15))]
    assert not feasible(ring, [tuple(c)], (0.5, 0.5))
    assert not feasible(ring, [(0.5, 0.5)], tuple(c))
    assert feasible(ring, [(c[0] + 0.15, c[1] + 0.15)], (0.5, 0.5))  # the diagonal cell is outside


def test_blocked_spawn_cells_are_infeasible():
    tower = [(0.0, 0.0, TALL)]
    assert not feasible(tower, [(0.05, 0.05)], (0.5, 0.5))  # drone inside the tower
    assert not feasible(tower, [(0.5, 0.5)], (0.05, 0.05))  # evader inside the tower
    assert not feasible([], [(0.85, 0.85)], (0.5, 0.5))  # corner cell outside the arena
    assert not feasible([], [(0.5, 0.5)], (-0.85, 0.85))


# ---------------------------------------------------------------------- batched == reference
def random_tasks(num: int, generator: torch.Generator, on_plus_cells: bool) -> TaskBatch:
    tasks = TaskBatch.empty(num)
    if on_plus_cells:
        tasks.obstacle_xy[:] = torch.tensor(PLUS_CELLS)
        tasks.obstacle_radius[:] = 0.3
        tasks.obstacle_height[:] = torch.where(torch.rand(num, 5, generator=generator) < 0.5, LOW, TALL)
    else:
        rho = 0.9 * torch.sqrt(torch.rand(num, 5, generator=generator))
        phi = 2 * torch.pi * torch.rand(num, 5, generator=generator)
        tasks.obstacle_xy[:] = torch.stack([rho * torch.cos(phi), rho * torch.sin(phi)], -1)
        tasks.obstacle_radius[:] = 0.05 + 0.4 * torch.rand(num, 5, generator=generator)
        tasks.obstacle_height[:] = torch.where(torch.rand(num, 5, generator=generator) < 0.7, TALL,
                                               1.2 * torch.rand(num, 5, generator=generator))
    tasks.obstacle_active[:] = torch.rand(num, 5, generator=generator) < 0.5
    # spawns at random points of random inside cells (which the obstacles may block)
    inside = inside_cells().nonzero()[:, 0]
    cells = inside[torch.randint(len(inside), (num, 5), generator=generator)]
    points = cell_centres()[cells] + 0.14 * (torch.rand(num, 5, 2, generator=generator) - 0.5)
    tasks.drone_pos[..., :2], tasks.evader_pos[:, :2] = points[:, :4], points[:, 4]
    return tasks


@pytest.mark.parametrize("on_plus_cells", [True, False])
def test_batched_filter_matches_reference_dfs(on_plus_cells):
    g = torch.Generator().manual_seed(1 + on_plus_cells)
    tasks = random_tasks(1500, g, on_plus_cells)
    batched = is_feasible(tasks)
    blocked = blocked_grid(tasks).tolist()
    drone_cells, evader_cells = cell_of(tasks.drone_pos).tolist(), cell_of(tasks.evader_pos).tolist()
    reference = [reference_dfs_feasible(blocked[e], drone_cells[e], evader_cells[e])
                 for e in range(tasks.num_envs)]
    assert batched.tolist() == reference
    assert 0.1 < batched.float().mean() < 0.9  # both outcomes are well represented


def test_components_match_reference_labels():
    g = torch.Generator().manual_seed(3)
    random_grids = torch.rand(40, 144, generator=g) < torch.linspace(0.1, 0.6, 40)[:, None]
    # a serpentine corridor: one component whose labels must travel the whole grid
    serpentine = torch.ones(12, 12, dtype=torch.bool)
    serpentine[::2] = False
    serpentine[1::4, 11] = False
    serpentine[3::4, 0] = False
    grids = torch.cat([random_grids, serpentine.view(1, 144), torch.ones(1, 144, dtype=torch.bool),
                       torch.zeros(1, 144, dtype=torch.bool)])
    labels = connected_components(grids)
    for row, got in zip(grids.tolist(), labels.tolist()):
        assert got == reference_labels(row)
    assert set(labels[40].tolist()) == {-1, 0}


# ---------------------------------------------------------------------- training layouts
def test_training_layout_table():
    table = training_layouts()
    assert table.num_layouts == 131
    assert torch.bincount(table.count).tolist() == [1, 10, 40, 80]
    assert torch.equal(table.count, table.obstacle_active.sum(1))
    assert torch.equal(table.obstacle_xy, torch.tensor(PLUS_CELLS).expand(131, 5, 2))
    act = table.obstacle_active
    assert torch.all(torch.where(act, table.obstacle_radius, 0.3) == 0.3)
    assert torch.equal(table.obstacle_height[act].unique(), torch.tensor([LOW, TALL]))
    # every layout is distinct: (cell, height) sets
    keys = {tuple(zip(a.tolist(), h.tolist())) for a, h in zip(act, table.obstacle_height)}
    assert len(keys) == 131
    # spawn_free: inside and clear of every obstacle, low or tall
    centres = cell_centres()
    dist = torch.linalg.vector_norm(centres[None, :, None] - table.obstacle_xy[:, None], dim=-1)
    clear = ((dist > 0.35) | ~act[:, None, :]).all(-1)
    assert torch.equal(table.spawn_free, clear & inside_cells())
    # components: computed on the tall-only grid
    assert torch.equal(table.components, connected_components(blocked_grid(table)))


def test_number_of_disconnecting_layouts():
    table = training_layouts()
    free = table.components >= 0
    batched = [len(set(row[f].tolist())) > 1 for row, f in zip(table.components, free)]
    blocked = (~free).tolist()
    reference = []
    for row in blocked:
        cells = [c for c in range(NUM_CELLS) if not row[c]]
        reference.append(not reference_dfs_feasible(row, cells[1:], cells[0]))
    assert batched == reference
    # 4 adjacent pairs of tall edge obstacles seal a quadrant: 4 layouts with 2 obstacles and
    # 4 * 6 - 4 = 20 with 3 (a third obstacle anywhere; three tall edges hold two such pairs);
    # plus the 2 straight tall walls through the centre.
    assert sum(batched) == 26
    walls = [[(0.0, 0.0), (0.0, 0.6), (0.0, -0.6)], [(0.0, 0.0), (0.6, 0.0), (-0.6, 0.0)]]
    for cells in itertools.chain(walls, [[(0.6, 0.0), (0.0, 0.6)]]):
        slots = [PLUS_CELLS.index(c) for c in cells]
        match = [(set(a.nonzero()[:, 0].tolist()) == set(slots)) and bool((h[slots] == TALL).all())
                 for a, h in zip(table.obstacle_active, table.obstacle_height)]
        assert batched[match.index(True)]
