"""The adapters' edges (dualcl.adapters): strict action shapes (a transposed batch is refused, not
reshaped into other actions; an unknown agent is refused by name) and PettingZoo's render_test,
with render_mode="human" showing the rgb_array frames through matplotlib (the Agg backend here).
Each test is skipped, naming the extra, where its library is not installed."""
import numpy as np
import pytest

from dualcl import OBS_LAYOUT

TIME = OBS_LAYOUT["time_fraction"].start  # t / T in each drone's observation
KW = dict(episode_length=20, catch_radius=0.8, evader_speed=1.0)


def need(lib: str, extra: str | None = None):
    return pytest.importorskip(lib, reason=f"{lib} is not installed (pip install 'dualcl[{extra or lib}]')")


# ---------------------------------------------------------------------- Gymnasium
def test_gymnasium_refuses_a_transposed_or_misshaped_action_batch_naming_both_shapes():
    need("gymnasium")
    from dualcl.adapters.gymnasium import PursuitEvasionGymEnv, PursuitEvasionVectorEnv
    envs = PursuitEvasionVectorEnv(2, **KW)
    envs.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(16, 2\), expected \(2, 16\)"):
        envs.step(np.zeros((16, 2), np.float32))  # 32 numbers, as a (2, 16) batch has
    for bad in ((2, 4, 4), (32,), (1, 2, 16)):
        with pytest.raises(ValueError, match=rf"expected \(2, 16\)"):
            envs.step(np.zeros(bad, np.float32))
    envs.step(np.zeros((2, 16), np.float32))  # the space's shape passes
    env = PursuitEvasionGymEnv(**KW)
    env.reset(seed=0)
    for bad in ((4, 4), (1, 16)):
        with pytest.raises(ValueError, match=rf"shape \({bad[0]}, {bad[1]}\), expected \(16,\)"):
            env.step(np.zeros(bad, np.float32))
    env.step(env.action_space.sample())


# ---------------------------------------------------------------------- PettingZoo
def test_pettingzoo_refuses_an_unknown_agent_and_names_the_agent_of_a_misshaped_action():
    need("pettingzoo")
    from dualcl.adapters.pettingzoo import PursuitEvasionParallelEnv
    env = PursuitEvasionParallelEnv(**KW)
    env.reset(seed=0)
    ok = {a: np.zeros(4, np.float32) for a in env.agents}
    with pytest.raises(ValueError, match="drone_9"):
        env.step({**ok, "drone_9": np.zeros(4, np.float32)})
    with pytest.raises(ValueError, match=r"action of drone_2 has shape \(3,\), expected \(4,\)"):
        env.step({**ok, "drone_2": np.zeros(3, np.float32)})
    with pytest.raises(ValueError, match=r"action of drone_1 has shape \(1, 4\)"):
        env.step({**ok, "drone_1": np.zeros((1, 4), np.float32)})
    obs, *_ = env.step(ok)
    # the refused calls stepped nothing (float32 t/T = 1/20: one rounding, inside the default rel 1e-6)
    assert obs["drone_0"][TIME] == pytest.approx(1 / 20)


def test_pettingzoo_render_test_passes_and_human_shows_the_rgb_array_frames():
    need("pettingzoo")
    import matplotlib
    matplotlib.use("Agg")  # headless: the figure is drawn, not shown (dualcl.eval.plots does the same)
    import matplotlib.pyplot as plt
    from pettingzoo.test import render_test

    from dualcl.adapters import pettingzoo as P
    render_test(lambda render_mode=None: P.env(render_mode=render_mode, **KW))  # "human" and "rgb_array"
    human, rgb = P.parallel_env(render_mode="human", **KW), P.parallel_env(render_mode="rgb_array", **KW)
    assert human.metadata["render_modes"] == ["human", "rgb_array"]
    human.reset(seed=3)
    rgb.reset(seed=3)
    for _ in range(3):
        actions = {a: np.full(4, 0.3, np.float32) for a in human.agents}
        human.step(actions)
        rgb.step(actions)
        assert human.render() is None
        shown = np.asarray(human._view.image.get_array())
        assert np.array_equal(shown, rgb.render())  # the same frame, in the figure
    fig = human._view.fig
    assert plt.fignum_exists(fig.number)
    human.close()
    assert not plt.fignum_exists(fig.number)
    with pytest.raises(ValueError, match="render_mode 'ansi'"):
        P.parallel_env(render_mode="ansi", **KW)
