"""The evader's direction against Eq. (1), computed by hand."""
import math

import pytest
import torch

from dualcl.sim.evader import evader_direction
from dualcl.sim.geometry import Arena

ARENA = Arena()  # R_a = 0.9, h = 1.2


def direction(evader, drones, obstacles=()):
    e = torch.tensor([evader], dtype=torch.float32)
    d = torch.tensor([drones], dtype=torch.float32)
    M = max(1, len(obstacles))
    xy, r, h, act = torch.zeros(1, M, 2), torch.zeros(1, M), torch.zeros(1, M), torch.zeros(1, M, dtype=torch.bool)
    for k, (x, y, height, radius) in enumerate(obstacles):
        xy[0, k] = torch.tensor([x, y])
        h[0, k], r[0, k], act[0, k] = height, radius, True
    return evader_direction(e, d, ARENA, xy, r, h, act)[0]


def unit(*v):
    n = math.sqrt(sum(c * c for c in v))
    return torch.tensor([c / n for c in v])


def symmetric_drones(e, a=0.2):
    """Four drones whose pushes cancel exactly: +-a along x and y around the evader."""
    x, y, z = e
    return [[x + a, y, z], [x - a, y, z], [x, y + a, z], [x, y - a, z]]


def test_one_drone_pushes_straight_away():
    # Evader at the centre, mid-height: floor and ceiling cancel (1/0.6 - 1/0.6), the wall term
    # vanishes on the axis, so only the drone acts: direction = -(drone - evader)/|.|.
    e = [0.0, 0.0, 0.6]
    far = [[0.1, 0.2, 0.6]] * 4  # four drones on one spot act as one
    # float32 sums of a few repulsion terms (1/0.6 floor and ceiling cancel to a rounding), then normalised:
    # a few ulps of a unit vector (6e-8 each), bound 1e-6
    assert torch.allclose(direction(e, far), unit(-0.1, -0.2, 0.0), atol=1e-6)


def test_drone_term_is_inverse_distance():
    # Drone A at 0.1 m on +x, drone B at 0.3 m on +y: pushes 1/0.1 = 10 along -x, 1/0.3 along -y.
    e = [0.0, 0.0, 0.6]
    drones = [[0.1, 0.0, 0.6], [0.1, 0.0, 0.6], [0.0, 0.3, 0.6], [0.0, 0.3, 0.6]]
    # float32 terms up to 20 summed (ulp 1.9e-6), then normalised: ~1e-7 on the unit vector, bound 1e-5
    assert torch.allclose(direction(e, drones), unit(-20.0, -2 / 0.3, 0.0), atol=1e-5)


def test_tall_obstacle_in_the_way():
    # Evader at (0.5, 0, 0.4), tall obstacle at the origin (r 0.3): gap 0.2 -> +x / 0.2 = 5;
    # wall: r = 0.5, d = 0.4 -> -x / 0.4 = -2.5; floor 1/0.4 = 2.5, ceiling -1/0.8 = -1.25.
    e = [0.5, 0.0, 0.4]
    got = direction(e, symmetric_drones(e), [(0.0, 0.0, 1.2, 0.3)])
    # (here and below) float32 sums of terms up to 10 (ulp 9.5e-7) that partly cancel, normalised: bound 1e-5
    assert torch.allclose(got, unit(5 - 2.5, 0.0, 2.5 - 1.25), atol=1e-5)


def test_low_obstacle_pushes_only_below_its_top():
    below = [0.5, 0.0, 0.4]
    got = direction(below, symmetric_drones(below), [(0.0, 0.0, 0.6, 0.3)])
    assert torch.allclose(got, unit(5 - 2.5, 0.0, 2.5 - 1.25), atol=1e-5)
    # Above the 0.6 m top at z = 0.8: no obstacle term; floor 1/0.8, ceiling -1/0.4.
    above = [0.5, 0.0, 0.8]
    got = direction(above, symmetric_drones(above), [(0.0, 0.0, 0.6, 0.3)])
    assert torch.allclose(got, unit(-2.5, 0.0, 1.25 - 2.5), atol=1e-5)


def test_near_the_wall():
    # Evader at (0, 0.8, 0.3): wall d = 0.1 -> -y / 0.1 = -10; floor 1/0.3, ceiling -1/0.9.
    e = [0.0, 0.8, 0.3]
    drones = [[0.0, 0.8, 0.3 + 0.2], [0.0, 0.8, 0.3 - 0.2], [0.2, 0.8, 0.3], [-0.2, 0.8, 0.3]]
    got = direction(e, drones)  # float32 terms up to 10 (ulp 9.5e-7) summed and normalised: bound 1e-5
    assert torch.allclose(got, unit(0.0, -10.0, 1 / 0.3 - 1 / 0.9), atol=1e-5)


def test_inactive_obstacle_is_ignored():
    e = [0.5, 0.0, 0.4]
    xy = torch.tensor([[[0.0, 0.0]]])
    args = (torch.tensor([e]), torch.tensor([symmetric_drones(e)]), ARENA, xy, torch.tensor([[0.3]]),
            torch.tensor([[1.2]]))
    off = evader_direction(*args, torch.tensor([[False]]))[0]  # float32 unit vector, as above: 1e-5
    assert torch.allclose(off, unit(-2.5, 0.0, 1.25), atol=1e-5)


def test_direction_is_unit_and_finite_on_a_drone():
    e = [0.2, 0.1, 0.5]
    got = direction(e, [e] * 4)  # all drones exactly on the evader: clamped, no NaN
    assert torch.isfinite(got).all()
    assert torch.linalg.vector_norm(got).item() == pytest.approx(1.0, abs=1e-5)  # float32 unit vector: a few ulps
