"""The compiled environment step (what training runs, `compile_env: true`) is the eager one (what
evaluation runs), in both world profiles, drone contacts included (eager resolves only the envs with
a touching pair; compiled runs the passes on every env, where they change nothing without a touch).
Step by step: at each of 40 steps of random actions the eager env is put into the compiled env's
state and both take the same action. Over whole trajectories the two drift apart by float rounding
(the C++ compiler may fuse a multiply and an add; measured: 6e-8 after one step, up to 3e-4 after
40), so one step from the same state is what can be held to a tight bound."""
import pytest
import torch

from dualcl.env.profiles import WorldConfig
from dualcl.env.pursuit import EnvConfig, PursuitEvasionEnv
from dualcl.env.scenarios import TrainingTaskSampler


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
    worst, contacts = 0.0, []
    for _ in range(steps):
        eager.load_state_dict(compiled.state_dict())
        a = torch.rand(E, 4, 4, generator=g) * 2 - 1
        c, e = compiled.step(a), eager.step(a)
        worst = max(worst, float((c.obs - e.obs).abs().max()), float((c.reward - e.reward).abs().max()))
        assert torch.equal(c.info["captured"], e.info["captured"])
        assert torch.equal(c.info["drone_contacts"], e.info["drone_contacts"])
        contacts.append(c.info["drone_contacts"])
    assert worst < 1e-5, worst
    if profile == "release":  # the contacts the test set up happened, and only there
        assert contacts[0][:4].min() >= 1 and contacts[0][4:].max() == 0
