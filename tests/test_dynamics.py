"""Physics of the Crazyflie model against analytic cases."""
import math

import pytest
import torch

from dualcl.sim.crazyflie import GRAVITY, CrazyflieParams
from dualcl.sim.dynamics import DT, CrazyflieDynamics, DroneState

P = CrazyflieParams()


def hover_action(n_envs=1, n_drones=1, rates=(0.0, 0.0, 0.0)):
    a = torch.zeros(n_envs, n_drones, 4)
    a[..., :3] = torch.tensor(rates)
    a[..., 3] = P.hover_thrust_action
    return a


def test_release_numbers():
    # 2315^2 * 2.88e-8 = 0.15435 N per rotor, thrust-to-weight 4 * 0.15435 / (0.028 * 9.81) = 2.248 (float64;
    # the tolerances only absorb the 6- and 4-digit decimal text: 0.154346 is 1.8e-6 off the product)
    assert P.max_rotor_thrust == pytest.approx(0.154346, rel=1e-5)
    assert P.max_total_thrust / (P.mass * GRAVITY) == pytest.approx(2.248, abs=1e-3)
    # Hover throttle: thrust ~ throttle^2, so sqrt(weight / max thrust).
    assert P.hover_throttle == pytest.approx(math.sqrt(0.028 * 9.81 / (4 * 0.154346)), rel=1e-5)


def test_mixer_inverts_allocation():
    A = P.allocation_matrix()
    # float64 4 x 4 inverse: ulps (2e-16) times the matrix's condition number; 1e-12 is loose
    assert torch.allclose(A @ torch.linalg.inv(A), torch.eye(4, dtype=torch.float64), atol=1e-12)
    # Equal thrusts give no torque (the X layout and the alternating spins cancel). float64 sums of +-terms
    # ~3e-3: exact without FMA, an FMA leaves a product's rounding (~4e-19), far under 1e-15.
    wrench = A @ torch.full((4,), 0.1, dtype=torch.float64)
    assert torch.allclose(wrench[:3], torch.zeros(3, dtype=torch.float64), atol=1e-15)
    assert wrench[3] == pytest.approx(0.4)


def test_hover_holds_altitude_within_1cm_for_2s():
    dyn = CrazyflieDynamics()
    s = dyn.hover_state(torch.tensor([[[0.1, -0.2, 0.6]]]))
    z0 = s.pos[..., 2].clone()
    for _ in range(round(2.0 / DT)):
        s, _ = dyn.step(s, hover_action())
        assert (s.pos[..., 2] - z0).abs().max() < 0.01
    assert (s.pos[..., :2] - torch.tensor([0.1, -0.2])).abs().max() < 0.01


def test_zero_thrust_free_fall_is_exact_without_drag_and_speed_limit():
    params = CrazyflieParams(drag_coefficient=0.0)
    dyn = CrazyflieDynamics(params, max_speed=None)
    s = dyn.hover_state(torch.tensor([[[0.0, 0.0, 1.0]]]))
    s.throttle.zero_()  # rotors stopped: no thrust at all
    a = torch.zeros(1, 1, 4)
    a[..., 3] = -1.0  # zero collective thrust
    for k in range(1, 20):
        s, _ = dyn.step(s, a)
        t = k * DT
        # trapezoid exact for free fall; float32 roundings of z ~1 m (1.2e-7) over <= 19 steps: ~2e-6, bound 1e-5
        assert s.pos[0, 0, 2].item() == pytest.approx(1.0 - 0.5 * GRAVITY * t * t, abs=1e-5)
        assert s.vel[0, 0, 2].item() == pytest.approx(-GRAVITY * t, abs=1e-5)


def test_zero_thrust_fall_with_drag_then_speed_limit_then_floor():
    """Default model: v = -(g/c)(1 - e^-ct) until |v| = v_p = 1 m/s, then 1 m/s down, then the
    floor holds it (done by the environment; here the dynamics alone keep the limit)."""
    dyn = CrazyflieDynamics()
    s = dyn.hover_state(torch.tensor([[[0.0, 0.0, 1.0]]]))
    s.throttle.zero_()
    a = torch.zeros(1, 1, 4)
    a[..., 3] = -1.0
    c, g = P.drag_coefficient, GRAVITY
    t_limit = -math.log(1 - c / g) / c  # when the drag solution reaches 1 m/s (~0.102 s)
    for k in range(1, 40):
        s, _ = dyn.step(s, a)
        t = k * DT
        vz = s.vel[0, 0, 2].item()
        if t < t_limit - DT:
            # the step's discretisation of the drag ODE against its exact solution, not arithmetic
            assert vz == pytest.approx(-(g / c) * (1 - math.exp(-c * t)), abs=2e-3)
        elif t > t_limit + DT:
            assert vz == pytest.approx(-1.0, abs=1e-6)  # v * (1 / |v|) in float32: a few ulps of 1 (1.2e-7)
        assert torch.linalg.vector_norm(s.vel) <= 1.0 + 1e-6


@pytest.mark.parametrize("axis,rate", [(0, 0.2), (1, -0.3), (2, 0.3)])
def test_body_rate_reached_within_settling_time(axis, rate):
    """Linearised, each axis is tau s^2 + s + K with rotor time constant tau = -dt / ln(1 - 0.43)
    = 28.5 ms; the envelope decays as exp(-t / (2 tau)) for roll and pitch (underdamped), so the
    2 % settling time is 8 tau = 0.23 s. Yaw (K = 11.5 1/s) is near critically damped and
    settles about as fast. We require 5 % from 0.25 s on."""
    dyn = CrazyflieDynamics()
    s = dyn.hover_state(torch.tensor([[[0.0, 0.0, 0.6]]]))
    rates = [0.0, 0.0, 0.0]
    rates[axis] = rate
    target = rate * math.pi
    tau = -DT / math.log(1 - P.rotor_lag_per_step)
    settle_steps = math.ceil(max(8 * tau, 0.25) / DT)
    for k in range(1, 45):
        s, _ = dyn.step(s, hover_action(rates=rates))
        if k >= settle_steps:
            assert abs(s.ang_vel[0, 0, axis].item() - target) < 0.05 * abs(target), k
    others = [i for i in range(3) if i != axis]
    assert s.ang_vel[0, 0, others].abs().max() < 0.01 * abs(target) + 1e-4


@pytest.mark.slow
def test_quaternion_stays_unit_and_speed_limited_over_long_random_runs():
    dyn = CrazyflieDynamics()
    g = torch.Generator().manual_seed(3)
    s = dyn.hover_state(torch.rand(64, 4, 3, generator=g) + torch.tensor([0.0, 0.0, 10.0]))
    for _ in range(1500):
        a = torch.rand(64, 4, 4, generator=g) * 2 - 1
        s, asked = dyn.step(s, a)
        # renormalised every substep in float32: the norm is 1 to a few ulps (1.2e-7); 1e-5 also allows the norm's
        # own float32 sum
        assert (torch.linalg.vector_norm(s.quat, dim=-1) - 1).abs().max() < 1e-5
        assert torch.linalg.vector_norm(s.vel, dim=-1).max() <= 1.0 + 1e-6
        assert torch.isfinite(s.ang_vel).all()
    assert asked.max() > 1.0  # the random flight did push against the limit


def test_actions_are_clipped_to_unit_box():
    dyn = CrazyflieDynamics()
    rates, thrust = dyn.action_to_command(torch.tensor([[[2.0, -3.0, 0.5, 5.0]]]))  # float32: default rel 1e-6
    assert rates[0].item() == pytest.approx(math.pi) and rates[1].item() == pytest.approx(-math.pi)
    assert rates[2].item() == pytest.approx(0.5 * math.pi)
    assert thrust.item() == pytest.approx(P.max_total_thrust)


def test_bad_dynamics_arguments():
    with pytest.raises(ValueError, match="substeps"):
        CrazyflieDynamics(substeps=0)
    with pytest.raises(ValueError, match="max_speed"):
        CrazyflieDynamics(max_speed=-1.0)


def test_state_clone_is_independent():
    dyn = CrazyflieDynamics()
    s = dyn.hover_state(torch.zeros(2, 4, 3))
    c = s.clone()
    c.pos += 1
    assert isinstance(c, DroneState) and s.pos.abs().max() == 0
