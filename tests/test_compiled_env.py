"""The compiled environment step (what training runs, `compile_env: true`) is the eager one (what
evaluation runs), in both world profiles, drone contacts included (eager resolves only the envs with
a touching pair; compiled runs the passes on every env, where they change nothing without a touch).
Step by step: at each of 40 steps of random actions the eager env is put into the compiled env's
state and both take the same action. Over whole trajectories the two drift apart by float rounding
(the C++ compiler may fuse a multiply and an add; measured: 6e-8 after one step, up to 3e-4 after
40), so one step from the same state is what can be held to a tight bound: 1e-5, except the evader's
velocity (its own and relative to each drone), which is v_e times the direction of a sum of
repulsions that partly cancel, so rounding in the sum turns the direction further: 1.1e-5 there on
an AMD EPYC with AVX-512 (paper profile, drones' velocities 1.5e-8 apart in the same step), bound 1e-4."""
import pytest
import torch

from dualcl.env.profiles import WorldConfig
from dualcl.env.pursuit import OBS_LAYOUT, EnvConfig, PursuitEvasionEnv
from dualcl.env.scenarios import TrainingTaskSampler

pytestmark = pytest.mark.slow  # torch.compile of the env step: every test here compiles

EVADER_VEL = [i for k in ("evader_rel_vel", "evader_vel") for i in range(OBS_LAYOUT[k].start, OBS_LAYOUT[k].stop)]


@pytest.mark.parametrize("profile", ["release", "paper"])
def test_compiled_step_is_the_eager_step(profile):
    E, steps = 8, 40
    tasks = TrainingTaskSampler(0.3, 2.4).sample(E, torch.Generator().manual_seed(3))
    # envs 0-3: drone 1 starts 5 cm beside drone 0, so the release world's contact acts from step 1
    tasks.drone_pos[:4, 1] = tasks.drone_pos[:4, 0] + torch.tensor([0.05, 0.0, 0.0])
    g = torch.Generator().manual_seed(4)
    torch._dynamo.reset()
    compiled = PursuitEvasionEnv(E, EnvConfig(world=WorldConfig(profile)), seed=0).compile()
    eager = PursuitEvasionEnv(E, EnvConfig(world=WorldConfig(profile)), seed=0)
    compiled.reset(tasks)
    eager.reset(tasks)
    worst, worst_evader_vel, contacts = 0.0, 0.0, []
    for _ in range(steps):
        eager.load_state_dict(compiled.state_dict())
        a = torch.rand(E, 4, 4, generator=g) * 2 - 1
        c, e = compiled.step(a), eager.step(a)
        diff = (c.obs - e.obs).abs()
        worst_evader_vel = max(worst_evader_vel, float(diff[..., EVADER_VEL].max()))
        diff[..., EVADER_VEL] = 0
        worst = max(worst, float(diff.max()), float((c.reward - e.reward).abs().max()))
        assert torch.equal(c.info["captured"], e.info["captured"])
        assert torch.equal(c.info["drone_contacts"], e.info["drone_contacts"])
        contacts.append(c.info["drone_contacts"])
    assert worst < 1e-5, worst
    assert worst_evader_vel < 1e-4, worst_evader_vel
    if profile == "release":  # the contacts the test set up happened, and only there
        assert contacts[0][:4].min() >= 1 and contacts[0][4:].max() == 0
