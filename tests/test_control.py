"""The cascaded velocity controller (issue #3, point 1), flown through the full Crazyflie model,
in both world profiles (downwash off: the four drones of the test env fly one controller test
each, and another drone's rotor wash is not the controller's business).

Stated bounds: from hover, a 0.5 m/s step in x, y, +z or -z reaches and stays within 5 % of the
command (+-0.025 m/s) within 0.8 s, with at most OVERSHOOTS (paper 10 %, release 35 %)
overshoot; the other horizontal axis stays still (< 0.01 m/s) and the vertical transient of a
horizontal step stays below VERTICAL_TRANSIENT (paper 0.2 m/s, release 0.1 m/s); a zero command
holds position within 2 cm over 5 s, from hover and after braking from a step. Each profile flies
its own gains (dualcl.policies.control.PROFILE_GAINS): the release's once-per-step rate loop is
flown with a stiff velocity loop (k_vel 20) that captures best, so it overshoots more.
(Measured, paper / release: settling 0.37 / 0.75 s horizontal, 0.42-0.43 / 0.18-0.19 s vertical,
overshoot 3.0 % / 27 % horizontal, 0 % / 7.5 % vertical, vertical transient 0.16 / 0.075 m/s,
drift 0.0 cm from hover and 0.38 / 0.82 cm after braking.) The controller is given the mass the
world's physics integrates (release 0.0274 kg), as the evaluation harness does.
"""
import math

import pytest
import torch

from dualcl.env.profiles import WorldConfig
from dualcl.env.pursuit import OBS_LAYOUT, EnvConfig, PursuitEvasionEnv
from dualcl.env.task import TaskBatch
from dualcl.policies.control import PROFILE_GAINS, VelocityController
from dualcl.sim.dynamics import DT

SETTLING_S = 0.8
VERTICAL_TRANSIENT = {"paper": 0.2, "release": 0.1}
OVERSHOOTS = {"paper": 0.10, "release": 0.35}
PROFILES = ("paper", "release")
BAND = 0.05
STEP = 0.5  # m/s

# One drone per step direction, started where its 1.5 s path stays well inside the arena.
STARTS = [[-0.4, -0.5, 0.6], [0.5, -0.4, 0.6], [-0.5, 0.3, 0.3], [0.0, 0.2, 1.0]]
COMMANDS = [[STEP, 0, 0], [0, STEP, 0], [0, 0, STEP], [0, 0, -STEP]]
AXES = [0, 1, 2, 2]


def fly(starts, command, seconds, prelude=(), profile="release"):
    """Velocities and positions [T + 1, N, 3] of drones tracking a constant command [N, 3] for
    ``seconds``, after flying the (command, seconds) pairs of ``prelude``."""
    steps = math.ceil(seconds / DT)
    pre = [(torch.tensor(c, dtype=torch.float32)[None], math.ceil(s / DT)) for c, s in prelude]
    tasks = TaskBatch.single(starts, [0.0, -0.85, 0.6], catch_radius=1e-3, evader_speed=0.0)
    env = PursuitEvasionEnv(1, EnvConfig(episode_length=steps + sum(n for _, n in pre) + 1,
                                         world=WorldConfig(profile, downwash=0.0)))
    obs, _ = env.reset(tasks)
    ctrl = VelocityController(gains=PROFILE_GAINS[profile], mass=env.dynamics.mass)
    with torch.no_grad():
        for v_pre, n in pre:
            for _ in range(n):
                obs = env.step(ctrl(obs, v_pre)).obs
        v_des = torch.tensor(command, dtype=torch.float32)[None]
        vel, pos = [obs[0, :, OBS_LAYOUT["vel"]]], [obs[0, :, OBS_LAYOUT["pos"]]]
        for _ in range(steps):
            obs = env.step(ctrl(obs, v_des)).obs
            vel.append(obs[0, :, OBS_LAYOUT["vel"]])
            pos.append(obs[0, :, OBS_LAYOUT["pos"]])
    return torch.stack(vel), torch.stack(pos)


def step_metrics(v: torch.Tensor, target: float) -> tuple[float, float]:
    """(settling time [s] into the +-BAND band, overshoot as a fraction of the step)."""
    err = (v - target).abs() > BAND * abs(target)
    outside = torch.nonzero(err).flatten()
    settle = 0.0 if len(outside) == 0 else (int(outside[-1]) + 1) * DT
    overshoot = max(0.0, float((v * math.copysign(1, target)).max()) / abs(target) - 1.0)
    return settle, overshoot


@pytest.mark.parametrize("profile", PROFILES)
def test_step_response_in_each_axis(profile):
    vel, _ = fly(STARTS, COMMANDS, 1.5, profile=profile)
    for i, (axis, cmd) in enumerate(zip(AXES, COMMANDS)):
        settle, overshoot = step_metrics(vel[:, i, axis], cmd[axis])
        assert settle <= SETTLING_S, f"drone {i}: settles in {settle:.3f} s > {SETTLING_S} s"
        bound = OVERSHOOTS[profile]
        assert overshoot <= bound, f"drone {i}: overshoot {overshoot:.1%} > {bound:.0%}"
        for k in range(3):
            if k != axis:
                bound = VERTICAL_TRANSIENT[profile] if k == 2 else 0.01  # tilting costs lift for a moment
                cross = vel[:, i, k].abs().max().item()
                assert cross < bound, f"drone {i}: velocity {cross:.3f} m/s along axis {k}"
        # the step response is a real step: it gets going at all within the first 0.2 s
        assert abs(vel[round(0.2 / DT), i, axis]) > 0.2 * STEP


@pytest.mark.slow
@pytest.mark.parametrize("profile", PROFILES)
def test_zero_command_holds_position_for_5_s(profile):
    starts = [[-0.4, -0.4, 0.3], [0.4, -0.4, 0.6], [-0.4, 0.4, 0.9], [0.4, 0.4, 1.1]]
    _, pos = fly(starts, [[0.0, 0.0, 0.0]] * 4, 5.0, profile=profile)
    drift = torch.linalg.vector_norm(pos - pos[0], dim=-1).max().item()
    assert drift < 0.02, f"drifted {drift * 100:.2f} cm in 5 s"


@pytest.mark.slow
@pytest.mark.parametrize("profile", PROFILES)
def test_zero_command_holds_position_after_braking_from_a_step(profile):
    # 1 s at 0.5 m/s, 0.5 s of zero command to brake, then 5 s more of zero command.
    zero = [[0.0, 0.0, 0.0]] * 4
    vel, pos = fly(STARTS, zero, 5.0, prelude=[(COMMANDS, 1.0), (zero, 0.5)], profile=profile)
    drift = torch.linalg.vector_norm(pos - pos[0], dim=-1).max().item()
    assert drift < 0.02, f"drifted {drift * 100:.2f} cm in 5 s after braking"
    # the controller's settling 5 s after braking (1 mm/s left), not arithmetic: float32 rounding is ~1e-7 m/s
    assert vel[-1].abs().max().item() < 1e-3
