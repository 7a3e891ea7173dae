"""Fig. 6 behaviour measures: analytic cases for roles, enclosure gap, distances and directness; the
pooled summary on a hand-made record; a small batched play and the `dualcl behaviour` command."""
import json
import math

import pytest
import torch

from dualcl.eval.behaviour import (directness, distances, grounded, largest_azimuth_gap, largest_gap, play, roles,
                                   summarise, team_split)


def _ring(angles_deg, radius=0.5, centre=(0.2, -0.1, 0.6), z=None):
    """Drones [1, N, 3] at bearings ``angles_deg`` around ``centre``; evader [1, 3] at the centre."""
    c = torch.tensor(centre)
    a = torch.tensor(angles_deg, dtype=torch.float64) * math.pi / 180
    zs = torch.full_like(a, c[2].item()) if z is None else torch.tensor(z, dtype=torch.float64)
    p = torch.stack([c[0] + radius * torch.cos(a), c[1] + radius * torch.sin(a), zs], -1)
    return p.unsqueeze(0), c.double().unsqueeze(0)


@pytest.mark.parametrize("angles,gap", [
    ([0, 90, 180, 270], math.pi / 2),  # four drones evenly around: pi/2
    ([45, 135, 225, 315], math.pi / 2),
    ([0, 0, 0, 0], 2 * math.pi),  # all on one bearing: the whole circle is open
    ([0, 10, 20, 30], 2 * math.pi - math.radians(30)),
    ([170, -170, 175, -175], 2 * math.pi - math.radians(20)),  # a cluster across the +-180 deg seam
    ([0, 180, 90, 91], math.pi),  # gaps 90, 1, 89 deg and 180 deg from 180 back to 360: pi
])
def test_largest_gap_analytic(angles, gap):
    d, e = _ring(angles)
    # _ring is float64: atan2 and a difference, a few ulps of ~6 rad (1e-15); 1e-9 only absorbs the degrees' text
    assert largest_azimuth_gap(d, e).item() == pytest.approx(gap, abs=1e-9)


def test_gap_ignores_height_and_distance_and_marks_enclosure():
    # the same bearings at other heights and radii: the horizontal bearings alone count
    d, e = _ring([0, 90, 180, 270], z=[0.1, 1.1, 0.5, 0.9])
    # default rel 1e-6: float64 here; the one-drone float32 case rounds 2 pi once (4e-8 relative)
    assert largest_azimuth_gap(d, e).item() == pytest.approx(math.pi / 2)
    # three drones in a half-plane: the evader is outside their hull, gap >= pi
    d, e = _ring([0, 60, 120])
    assert largest_azimuth_gap(d, e).item() == pytest.approx(2 * math.pi - 2 * math.pi / 3) and \
        largest_azimuth_gap(d, e).item() > math.pi
    assert largest_gap(torch.tensor([[0.3]])).item() == pytest.approx(2 * math.pi)  # one drone


def test_roles_behind_and_ahead_along_the_evader_velocity():
    e = torch.zeros(1, 3)
    v = torch.tensor([[2.4, 0.0, 0.0]])
    d = torch.tensor([[[-1.0, 0.0, 0.0],  # exactly behind along -v: chasing
                       [1.0, 0.0, 0.0],  # exactly ahead: intercepting
                       [0.0, 1.0, 0.0],  # abreast: neither
                       [-0.1, -5.0, 3.0]]])  # a little behind, far to the side and above: chasing
    ch, ic, valid = roles(d, e, v)
    assert ch.tolist() == [[True, False, False, True]] and ic.tolist() == [[False, True, False, False]]
    assert valid.tolist() == [True] and team_split(ch, ic).tolist() == [True]
    ch, ic, _ = roles(d[:, [0, 3]], e, v)
    assert team_split(ch, ic).tolist() == [False]  # all chasing: no split
    # the evader's frame matters, not the world's: the same geometry turned by 90 deg, and shifted
    R = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    shift = torch.tensor([0.3, -0.2, 0.5])
    ch2, ic2, _ = roles(d @ R.T + shift, e + shift, v @ R.T)
    assert torch.equal(ch2, roles(d, e, v)[0]) and torch.equal(ic2, roles(d, e, v)[1])
    # a standing evader has no roles
    ch, ic, valid = roles(d, e, torch.zeros(1, 3))
    assert valid.tolist() == [False] and not ch.any() and not ic.any()


def test_distances_and_directness():
    e = torch.tensor([[0.0, 0.0, 0.5]])
    d = torch.tensor([[[3.0, 4.0, 0.5], [0.0, 0.0, 1.5], [-1.0, 0.0, 0.5], [-1.0, 0.0, 0.5]]])
    assert distances(d, e).tolist() == [[5.0, 1.0, 1.0, 1.0]]
    vel = torch.tensor([[[-0.6, -0.8, 0.0],  # straight at the evader: 1
                         [0.0, 0.0, 0.0],  # standing: 0
                         [0.0, 2.0, 0.0],  # sideways: 0
                         [-1.0, 0.0, 0.0]]])  # straight away: -1
    # float32 with exact 3-4-5 and axis-aligned inputs: the cosines are +-1 to a rounding (rel 1e-6), the zeros exact
    assert directness(d, vel, e)[0].tolist() == pytest.approx([1.0, 0.0, 0.0, -1.0])


def _record(T=10):
    """Two episodes: env 0 captured at step 4 (split every step, gap 1.0), env 1 never (no split, gap 4.0)."""
    E = 2
    return {"n_chasing": torch.tensor([[2, 4]] * T), "n_intercepting": torch.tensor([[2, 0]] * T),
            "split": torch.tensor([[True, False]] * T), "valid": torch.ones(T, E, dtype=torch.bool),
            "gap": torch.tensor([[1.0, 4.0]] * T), "d_min": torch.linspace(1.05, 0.15, T).unsqueeze(-1).repeat(1, E),
            "d_mean": torch.ones(T, E), "directness": torch.tensor([[0.5, 1.0]] * T),
            # env 0 keeps one drone on the floor all along, env 1 three from step 5 on
            "n_grounded": torch.tensor([[1, 0]] * 5 + [[1, 3]] * (T - 5)),
            "capture_step": torch.tensor([4, T]), "captured": torch.tensor([True, False]), "dt": 0.5, "T": T}


def test_summary_counts_pursuit_steps_and_the_final_approach():
    s = summarise(_record(), window_s=1.0, curve_every=1)  # window: 2 steps of 0.5 s
    p = s["pursuit"]
    assert p["steps"] == 4 + 10  # env 0 before its capture, env 1 all its steps
    # shares and means of small integers and exact floats (1.0, 4.0): one rounding each, inside the default rel 1e-6
    assert p["split_share"] == pytest.approx(4 / 14)
    assert p["mean_intercepting"] == pytest.approx(2 * 4 / 14)
    assert p["intercepting_count_share"] == pytest.approx([10 / 14, 0, 4 / 14, 0, 0])
    assert p["mean_largest_gap_rad"] == pytest.approx((4 * 1.0 + 10 * 4.0) / 14)
    assert p["enclosed_share"] == pytest.approx(4 / 14)  # gap 1.0 < pi; 4.0 is not
    assert p["mean_largest_gap_split_rad"] == 1.0 and p["mean_largest_gap_unsplit_rad"] == 4.0
    assert p["enclosed_share_split"] == 1.0
    f = s["final_approach"]
    assert f["steps"] == 2 and f["split_share"] == 1.0 and f["mean_largest_gap_rad"] == 1.0
    assert s["captured_enclosed_at_capture_share"] == 1.0
    assert s["capture_rate"] == 0.5 and s["capture_timestep"] == 7.0
    c = s["curves"]
    assert c["split_share"][:4] == [0.5] * 4 and c["split_share"][4:] == [0.0] * 6  # env 0 stops pursuing at 4
    assert c["pursuing_share"][3] == 1.0 and c["pursuing_share"][4] == 0.5
    # d_min goes 1.05 -> 0.15 by 0.1 per step of 0.5 s: below 0.3 m first at step 8 (0.25) -> 4.0 s
    assert s["time_to_0.3m_median_s"] == pytest.approx(4.0) and s["reached_0.3m_share"] == 1.0
    assert s["d_min_at_s"]["0"] == pytest.approx(1.05) and s["d_min_at_s"]["1"] == pytest.approx(0.85)
    # d_min is a float32 linspace: 1.05 and 0.85 each within ~1 ulp (6e-8, 1.2e-7; the lane split and FMA pick
    # which); their difference 0.2 can be 2e-7 off = 1e-6 relative, so rel 1e-5 (was the default 1e-6)
    assert s["d_min_closing_speed_first_1s"] == pytest.approx(0.2, rel=1e-5)
    g = s["grounded"]
    assert g["mean_per_step"] == pytest.approx((10 * 1 + 5 * 3) / 20)
    assert g["mean_per_pursuit_step"] == pytest.approx((4 * 1 + 5 * 3) / 14)  # env 0 pursues 4 steps, env 1 all 10
    assert g["at_half_T_share"] == [0.0, 0.5, 0.0, 0.5, 0.0]  # step 5: env 0 has 1, env 1 has 3
    cr = g["capture_rate_by_grounded_at_half_T"]
    assert cr[1] == 1.0 and cr[3] == 0.0 and all(math.isnan(cr[k]) for k in (0, 2, 4))
    assert c["mean_grounded"][4] == 0.5 and c["mean_grounded"][5] == 2.0


def test_grounded_is_the_floor_height_the_env_holds_a_landed_drone_at():
    pos = torch.tensor([[[0.0, 0.0, 0.0125], [0.1, 0.0, 0.0126], [0.0, 0.0, 0.05], [0.0, 0.0, 0.6]]])
    assert grounded(pos, 0.0125).tolist() == [[True, True, False, False]]  # within 1e-4 of the floor
    assert grounded(pos, 0.0).tolist() == [[False, False, False, False]]  # the paper world's floor is z = 0


def test_batched_play_measures_the_env_state():
    from dualcl.env.pursuit import EnvConfig
    from dualcl.env.scenarios import get_scenario
    from dualcl.policies.registry import resolve_policy
    tasks = get_scenario("empty", 0.12, 2.4).sample(8, torch.Generator().manual_seed(3))
    rec = play(resolve_policy("chase"), tasks, EnvConfig(episode_length=30))
    assert rec["gap"].shape == (30, 8) and rec["capture_step"].shape == (8,)
    # step 0 is the reset state: the spawn distances and bearings of the tasks themselves
    # the env's float32 state vs the tasks' float32 positions (the env may re-derive them): a few ulps of ~1 m
    # (1e-6); 1e-5 also covers the gap's float32 atan2 on ~6 rad
    assert torch.allclose(rec["d_min"][0], distances(tasks.drone_pos, tasks.evader_pos).min(-1).values, atol=1e-5)
    assert torch.allclose(rec["gap"][0], largest_azimuth_gap(tasks.drone_pos, tasks.evader_pos), atol=1e-5)
    assert not rec["valid"][0].any() and rec["valid"][5:].all()  # the evader starts at rest, then flees at v_e
    assert (rec["n_chasing"] + rec["n_intercepting"] <= 4).all()


@pytest.mark.slow
def test_drones_without_thrust_fall_and_rest_grounded_hovering_ones_do_not():
    """Zero thrust from the spawn heights (<= 1.2 m; the fall is held to v_p = 1 m/s, so it ends within
    1.2 s = 75 steps): from then on every drone rests on the release world's floor (its collision
    cylinder's half height, 0.0125 m). Hovering drones never touch it without downwash; with the
    release's downwash (up to 65 % of a drone's weight on one 0.8 m below another) some are pushed down."""
    from dualcl.env.profiles import WorldConfig
    from dualcl.env.pursuit import EnvConfig
    from dualcl.env.scenarios import get_scenario
    from dualcl.policies.registry import resolve_policy
    tasks = get_scenario("empty", 0.12, 2.4).sample(8, torch.Generator().manual_seed(3))
    assert (tasks.drone_pos[..., 2] > 0.05).all()

    def no_thrust(obs):
        a = torch.zeros(*obs.shape[:2], 4)
        a[..., 3] = -1.0
        return a
    rec = play(no_thrust, tasks, EnvConfig(episode_length=200))
    assert (rec["n_grounded"][0] == 0).all() and (rec["n_grounded"][80:] == 4).all()
    g = summarise(rec)["grounded"]
    assert g["at_half_T_share"] == [0, 0, 0, 0, 1.0]
    # every drone-step, grounded or flying, asked for thrust -1 (float32 means of equal values: default rel 1e-6)
    assert g["mean_thrust_action_grounded"] == pytest.approx(-1.0) and g["mean_thrust_action_flying"] == pytest.approx(-1.0)
    hover = play(resolve_policy("hover"), tasks, EnvConfig(episode_length=200, world=WorldConfig(downwash=0.0)))
    assert (hover["n_grounded"] == 0).all()
    from dualcl.sim.crazyflie import CrazyflieParams
    gh = summarise(hover)["grounded"]
    # a float32 sum of 6400 equal actions (pairwise, ~log2(6400) ulps at worst; 6e-9 measured): default rel 1e-6
    assert gh["mean_thrust_action_flying"] == pytest.approx(CrazyflieParams().hover_thrust_action)
    assert math.isnan(gh["mean_thrust_action_grounded"])
    washed = play(resolve_policy("hover"), tasks, EnvConfig(episode_length=200))
    assert washed["n_grounded"][-1].sum() > 0


@pytest.mark.slow
def test_behaviour_command_writes_json_png_md(tmp_path, capsys):
    from dualcl.cli import main
    assert main(["behaviour", "--policy", "chase", "--episodes", "6", "--steps", "40", "--out", str(tmp_path),
                 "--no-progress"]) == 0
    data = json.loads((tmp_path / "behaviour-chase.json").read_text())
    assert data["params"]["episodes"] == 6 and data["summary"]["episodes"] == 6
    assert data["command"].startswith("dualcl behaviour --policy chase --episodes 6 --steps 40")
    assert (tmp_path / "behaviour-chase.png").stat().st_size > 10_000
    md = (tmp_path / "behaviour-chase.md").read_text()
    assert data["command"] in md
    # a hand-written reading after the notes marker survives a rerun; --compare draws another result beside it
    (tmp_path / "behaviour-chase.md").write_text(md + "\n<!-- notes -->\nWhat it shows.\n")
    assert main(["behaviour", "--policy", "hover", "--episodes", "4", "--steps", "40", "--out", str(tmp_path),
                 "--no-progress", "--compare", str(tmp_path / "behaviour-chase.json")]) == 0
    assert main(["behaviour", "--policy", "chase", "--episodes", "4", "--steps", "40", "--out", str(tmp_path),
                 "--no-progress"]) == 0
    assert (tmp_path / "behaviour-chase.md").read_text().endswith("<!-- notes -->\nWhat it shows.\n")
    assert main(["behaviour", "--policy", "chase", "--episodes", "0", "--out", str(tmp_path)]) == 2
    assert "--episodes 0: must be >= 1" in capsys.readouterr().err
