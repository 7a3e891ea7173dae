"""The paper's TaskFilter: is every drone able to reach the evader? Batched, on a spawn grid.

The arena floor is covered by a 12 x 12 grid of 0.15 m cells over [-0.9, 0.9]^2; cell (i, j) has
its centre at (-0.825 + 0.15 i, -0.825 + 0.15 j) and the flat index i * 12 + j. A cell is *inside*
when its centre is at most R_a - d_col = 0.85 m from the axis (96 cells). A cell is blocked by an
obstacle when its centre lies within r + d_col of the obstacle axis. For connectivity only tall
obstacles block (a low one can be flown over); for spawning every obstacle's cells are excluded.

A task is feasible when the evader's cell and every drone's cell are free and 4-connected. The
components are found for a whole batch at once by min-label propagation with pointer jumping, and
the finite training layout space (131 layouts) is tabulated once in :func:`training_layouts`, so
the samplers decide feasibility by a table look-up. :func:`reference_dfs_feasible` is the plain
DFS the tests compare against.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, fields

import torch

from dualcl.env.task import TaskBatch
from dualcl.sim.geometry import (ARENA_HEIGHT, ARENA_RADIUS, DRONE_COLLISION_RADIUS, LOW_HEIGHT,
                                 MAX_OBSTACLES, OBSTACLE_RADIUS, TALL_HEIGHT)

GRID_SIZE = 12
CELL_SIZE = 0.15
NUM_CELLS = GRID_SIZE * GRID_SIZE
INSIDE_RADIUS = ARENA_RADIUS - DRONE_COLLISION_RADIUS  # a cell centre further out is outside
TALL_THRESHOLD = ARENA_HEIGHT - 1e-6  # obstacles at least this high block the way

# The five training obstacle positions; training layouts keep plus cell k in obstacle slot k.
PLUS_CELLS = ((0.0, 0.0), (0.6, 0.0), (-0.6, 0.0), (0.0, 0.6), (0.0, -0.6))


def cell_centres(device: torch.device | str = "cpu") -> torch.Tensor:
    """Centres of the 144 grid cells, ``[144, 2]``, in flat-index order (i * 12 + j)."""
    c = -ARENA_RADIUS + CELL_SIZE * (torch.arange(GRID_SIZE, device=device, dtype=torch.float32) + 0.5)
    return torch.stack(torch.meshgrid(c, c, indexing="ij"), -1).reshape(NUM_CELLS, 2)


def cell_of(xy: torch.Tensor) -> torch.Tensor:
    """Flat index of the cell holding each point ``[..., 2]`` (points off the grid are clamped)."""
    ij = torch.floor((xy[..., :2] + ARENA_RADIUS) / CELL_SIZE).long().clamp(0, GRID_SIZE - 1)
    return ij[..., 0] * GRID_SIZE + ij[..., 1]


def inside_cells(device: torch.device | str = "cpu") -> torch.Tensor:
    """bool ``[144]``: cells whose centre is at most R_a - d_col from the arena axis."""
    return torch.linalg.vector_norm(cell_centres(device), dim=-1) <= INSIDE_RADIUS


def blocked_grid(obstacles, radius: torch.Tensor | None = None, height: torch.Tensor | None = None,
                 active: torch.Tensor | None = None, tall_only: bool = True) -> torch.Tensor:
    """bool ``[E, 144]``: cells outside the arena or covered by an obstacle.

    ``obstacles`` is either anything with the TaskBatch obstacle fields (a TaskBatch, a
    LayoutTable) or the obstacle_xy tensor ``[E, M, 2]``, given with radius, height and active
    ``[E, M]``. With ``tall_only`` (connectivity) low obstacles do not block; without it (spawning)
    every active obstacle does.
    """
    if hasattr(obstacles, "obstacle_xy"):
        xy, radius = obstacles.obstacle_xy, obstacles.obstacle_radius
        height, active = obstacles.obstacle_height, obstacles.obstacle_active
    else:
        xy = obstacles
    if tall_only:
        active = active & (height >= TALL_THRESHOLD)
    centres = cell_centres(xy.device)[None, :, None, :]
    # squared distances [E, C, M], per coordinate: several times faster than a norm over a size-2 axis
    dist2 = (centres[..., 0] - xy[:, None, :, 0]) ** 2 + (centres[..., 1] - xy[:, None, :, 1]) ** 2
    reach2 = torch.where(active, (radius + DRONE_COLLISION_RADIUS) ** 2, -1.0)  # inactive: no reach
    covered = (dist2 <= reach2[:, None, :]).any(-1)
    return covered | ~inside_cells(xy.device)


def connected_components(blocked: torch.Tensor) -> torch.Tensor:
    """Labels ``[E, 144]`` of the 4-connected components of the free cells; blocked cells get -1.

    A component's label is its smallest flat cell index. Each pass takes the minimum label over
    a cell and its free 4-neighbours, then jumps to the label's own label (a cell of the same
    component with a smaller or equal label), until nothing changes. The fixed point is exact:
    labels are then constant on each component, and the component's smallest cell keeps its own
    index because no label ever leaves its component.
    """
    E, device = blocked.shape[0], blocked.device
    blocked_2d = blocked.reshape(E, GRID_SIZE, GRID_SIZE)
    sentinel = NUM_CELLS  # above every label: blocked cells never win a minimum
    labels = torch.arange(NUM_CELLS, dtype=torch.int32, device=device).repeat(E, 1)  # int32: faster
    labels = labels.masked_fill_(blocked, sentinel).view(E, GRID_SIZE, GRID_SIZE)
    padded = torch.full((E, GRID_SIZE + 2, GRID_SIZE + 2), sentinel, dtype=torch.int32, device=device)
    while True:
        padded[:, 1:-1, 1:-1] = labels
        new = torch.minimum(torch.minimum(padded[:, :-2, 1:-1], padded[:, 2:, 1:-1]),
                            torch.minimum(padded[:, 1:-1, :-2], padded[:, 1:-1, 2:]))
        new = torch.minimum(new, labels).masked_fill_(blocked_2d, sentinel).view(E, NUM_CELLS)
        jumped = new.gather(1, new.clamp(max=NUM_CELLS - 1).long())
        new = torch.minimum(new, jumped).masked_fill_(blocked, sentinel).view(E, GRID_SIZE, GRID_SIZE)
        if torch.equal(new, labels):
            break
        labels = new
    return labels.view(E, NUM_CELLS).long().masked_fill_(blocked, -1)


def feasible_from_labels(labels: torch.Tensor, drone_cells: torch.Tensor,
                         evader_cell: torch.Tensor) -> torch.Tensor:
    """bool ``[E]`` from component labels ``[E, 144]``, drone cells ``[E, N]``, evader cell ``[E]``."""
    evader_label = labels.gather(1, evader_cell[:, None])
    drone_labels = labels.gather(1, drone_cells)
    return (evader_label[:, 0] >= 0) & (drone_labels == evader_label).all(1)


def is_feasible(tasks: TaskBatch) -> torch.Tensor:
    """bool ``[E]``: the evader's cell is free and every drone's cell is in its component."""
    labels = connected_components(blocked_grid(tasks))
    return feasible_from_labels(labels, cell_of(tasks.drone_pos), cell_of(tasks.evader_pos))


def reference_dfs_feasible(blocked_row, drone_cells, evader_cell) -> bool:
    """Plain stack-based DFS on one blocked grid (144 bools): can the evader's cell reach every
    drone's cell through free 4-neighbours? A blocked evader or drone cell is infeasible."""
    blocked = [bool(b) for b in blocked_row]
    start = int(evader_cell)
    if blocked[start]:
        return False
    seen, stack = {start}, [start]
    while stack:
        i, j = divmod(stack.pop(), GRID_SIZE)
        for ni, nj in ((i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1)):
            n = ni * GRID_SIZE + nj
            if 0 <= ni < GRID_SIZE and 0 <= nj < GRID_SIZE and not blocked[n] and n not in seen:
                seen.add(n)
                stack.append(n)
    return all(int(c) in seen for c in drone_cells)


@dataclass
class LayoutTable:
    """Obstacle layouts with their precomputed grids. Shapes (L layouts, M = 5 slots):

    obstacle_xy [L, M, 2], obstacle_height [L, M], obstacle_radius [L, M], obstacle_active [L, M]
    bool, count [L] (active obstacles), components [L, 144] (labels, -1 where blocked; only tall
    obstacles block) and spawn_free [L, 144] bool (inside and clear of every obstacle).
    Inactive slots hold their plus cell's position with zero height and radius.
    """

    obstacle_xy: torch.Tensor
    obstacle_height: torch.Tensor
    obstacle_radius: torch.Tensor
    obstacle_active: torch.Tensor
    count: torch.Tensor
    components: torch.Tensor
    spawn_free: torch.Tensor

    @property
    def num_layouts(self) -> int:
        return self.count.shape[0]

    def to(self, device) -> "LayoutTable":
        return LayoutTable(**{f.name: getattr(self, f.name).to(device) for f in fields(self)})

    @classmethod
    def from_obstacles(cls, obstacle_xy: torch.Tensor, obstacle_height: torch.Tensor,
                       obstacle_radius: torch.Tensor, obstacle_active: torch.Tensor) -> "LayoutTable":
        """Tabulate arbitrary layouts given as ``[L, M, ...]`` obstacle tensors."""
        blocked = blocked_grid(obstacle_xy, obstacle_radius, obstacle_height, obstacle_active)
        spawn_blocked = blocked_grid(obstacle_xy, obstacle_radius, obstacle_height, obstacle_active,
                                     tall_only=False)
        return cls(obstacle_xy, obstacle_height, obstacle_radius, obstacle_active,
                   obstacle_active.sum(1), connected_components(blocked), ~spawn_blocked)


def training_layouts(device: torch.device | str = "cpu") -> LayoutTable:
    """All 131 layouts of the training distribution, ordered by obstacle count (1 + 10 + 40 + 80):
    0 to 3 of the five plus cells, each obstacle low or tall, radius 0.3; slot k is plus cell k."""
    xy, height, active = [], [], []
    for count in range(4):
        for cells in itertools.combinations(range(MAX_OBSTACLES), count):
            for heights in itertools.product((LOW_HEIGHT, TALL_HEIGHT), repeat=count):
                h = [0.0] * MAX_OBSTACLES
                for cell, cell_height in zip(cells, heights):
                    h[cell] = cell_height
                xy.append(PLUS_CELLS)
                height.append(h)
                active.append([k in cells for k in range(MAX_OBSTACLES)])
    active = torch.tensor(active, device=device)
    return LayoutTable.from_obstacles(torch.tensor(xy, device=device),
                                      torch.tensor(height, device=device),
                                      torch.where(active, OBSTACLE_RADIUS, 0.0), active)
