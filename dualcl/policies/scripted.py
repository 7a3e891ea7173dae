"""Simple built-in policies: hover, random, chase, posts, cage, lid. A policy maps observations [E, N, OBS_DIM] to
CTBR actions [E, N, 4]; it sees only what a learned policy sees."""
from __future__ import annotations

import functools
import itertools
import math

import torch

from dualcl.env.pursuit import OBS_LAYOUT
from dualcl.policies.control import VelocityController, VelocityGains
from dualcl.sim.crazyflie import CrazyflieParams
from dualcl.sim.geometry import ARENA_HEIGHT, ARENA_RADIUS, MAX_OBSTACLES

#: the 24 ways to give 3 posts to 3 of 4 drones (the drone, in a drone's own view, of each post)
THREE_OF_FOUR = torch.tensor(list(itertools.permutations(range(4), 3)))


def assign_three_posts(team: torch.Tensor, posts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Three posts [3, 2] (xy) to the three of four drones that make the summed distance smallest.
    team [E, N=4, 4, 3]: each drone's view of the team, itself first. Returns (I am the drone left
    over [E, N] bool, my post's xy [E, N, 2]; meaningless for the one left over). Every drone works
    out the same assignment from its own view, so the roles agree."""
    maps = THREE_OF_FOUR.to(team.device)
    d = (team[..., None, :2] - posts).norm(dim=-1)  # [E, N, 4 drones, 3 posts]
    best = maps[d[:, :, maps, torch.arange(3, device=team.device)].sum(-1).argmin(-1)]  # [E, N, 3]
    mine = best == 0
    return ~mine.any(-1), posts[mine.long().argmax(-1)]


def team_view(obs: torch.Tensor) -> torch.Tensor:
    """[E, N, N, 3]: each drone's view of the team's positions, itself first."""
    E, N, _ = obs.shape
    pos = obs[..., OBS_LAYOUT["pos"]]
    return torch.cat([pos[:, :, None], obs[..., OBS_LAYOUT["others_rel_pos"]].reshape(E, N, N - 1, 3)
                      + pos[:, :, None]], 2)


def fly_to(target: torch.Tensor, pos: torch.Tensor, slow_within: float = 0.1) -> torch.Tensor:
    """Velocity of 1 m/s towards ``target``, slowing linearly in the last ``slow_within`` m."""
    d = target - pos
    n = torch.linalg.vector_norm(d, dim=-1, keepdim=True).clamp(min=1e-6)
    return d / n * torch.clamp(n / slow_within, max=1.0)


class HoverPolicy:
    """Zero body rates and the thrust that carries the weight."""

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        a = torch.zeros(*obs.shape[:2], 4, device=obs.device)
        a[..., 3] = CrazyflieParams().hover_thrust_action
        return a


class RandomPolicy:
    """Uniform actions in [-1, 1]^4 from its own seeded generator."""

    def __init__(self, seed: int = 0):
        self.seed = seed
        self.eval_seed = 0
        self.generator = None

    def reseed(self, eval_seed: int) -> None:
        """Restart the draws for evaluation seed ``eval_seed`` (run_seed calls it)."""
        self.eval_seed, self.generator = eval_seed, None

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        if self.generator is None or self.generator.device != obs.device:
            self.generator = torch.Generator(device=obs.device).manual_seed(self.seed + self.eval_seed)
        return torch.rand(*obs.shape[:2], 4, generator=self.generator, device=obs.device) * 2 - 1


class ChasePolicy:
    """Fly straight at the evader at full speed, sliding around obstacles and off the wall.

    Desired velocity = v_max * unit(to evader) + a push away from (and along, towards the evader's
    side) any obstacle side within ``avoid_distance`` that is taller than the drone, and from the
    wall; renormalised to v_max.
    """

    def __init__(self, v_max: float = 1.0, avoid_distance: float = 0.15, controller: VelocityController | None = None):
        self.v_max, self.avoid = v_max, avoid_distance
        self.controller = controller or VelocityController()

    def desired_velocity(self, obs: torch.Tensor) -> torch.Tensor:
        to_e = obs[..., OBS_LAYOUT["evader_rel_pos"]]
        v = to_e / torch.linalg.vector_norm(to_e, dim=-1, keepdim=True).clamp(min=1e-6)
        pos = obs[..., OBS_LAYOUT["pos"]]
        slots = obs[..., OBS_LAYOUT["obstacles"]].reshape(*obs.shape[:2], MAX_OBSTACLES, 5)
        rel, height, radius, active = slots[..., :2], slots[..., 2], slots[..., 3], slots[..., 4]
        dist = torch.linalg.vector_norm(rel, dim=-1)  # drone to obstacle axis
        gap = dist - radius
        w = ((self.avoid - gap) / self.avoid).clamp(0, 1) * active * (pos[..., None, 2] < height + 0.05)
        away = -rel / dist[..., None].clamp(min=1e-6)
        # Slide round the obstacle: the tangent on the side the evader is on, so a drone does not
        # stall behind a tower pressing straight at the evader.
        tangent = torch.stack([-away[..., 1], away[..., 0]], -1)
        side = torch.sign((tangent * to_e[..., None, :2]).sum(-1, keepdim=True) + 1e-9)
        push = (w[..., None] * (away + side * tangent)).sum(-2)
        r = torch.linalg.vector_norm(pos[..., :2], dim=-1, keepdim=True)
        wall = ((self.avoid - (ARENA_RADIUS - r)) / self.avoid).clamp(0, 1) * -pos[..., :2] / r.clamp(min=1e-6)
        v = v + 2 * torch.cat([push + wall, torch.zeros_like(r)], -1)
        return self.v_max * v / torch.linalg.vector_norm(v, dim=-1, keepdim=True).clamp(min=1e-6)

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        return self.controller(obs, self.desired_velocity(obs))


class WallPostsPolicy:
    """An open-arena strategy, not learned: three drones hold posts on the ring R - ``wall_gap`` at
    azimuths 0, a, 2a (a = ``spacing_deg``, each at the evader's height), the fourth chases (ChasePolicy's
    velocity). The evader, which orbits near the wall, is turned back by the posts and caught in the
    pocket a post makes with the wall and the chaser (lab/dualcl.md, "The open arena is
    catchable here"; the teacher of ``dualcl distill``).

    The roles come from the state, the same for every drone, so one shared actor can imitate it (no
    drone index in the observation). ``chaser="nearest"`` (the default, the teacher of the kept
    distillations): the chaser is the drone nearest the evader, and the other three take the posts in
    the order that makes their summed distance to them smallest. ``chaser="unassigned"`` (built-in
    ``posts-assigned``): the three posts go to the three of the four drones that make the summed
    distance smallest and the fourth chases, so a post holder stays on its post when the evader comes
    near it (with "nearest" it turns chaser and leaves its post open, and the old chaser has to cross
    the arena to fill it), so "unassigned" catches more in the open arena. Each drone works the
    assignment out from its own observation (own position, the others' relative positions, the
    evader's position) and flies its own part. ``gains``: the velocity loop's; the default (k_vel 6,
    k_att 6) is softer in attitude than VelocityController's (6, 12), which a network imitates badly,
    and keeps the fast velocity loop the posts need (a slower k_vel hardly catches). The measurements
    behind both choices: lab/dualcl.md, "DualCL with a demonstration" and "The posts' roles kept
    stable: `posts-assigned`".
    """

    PERMUTATIONS = torch.tensor(list(itertools.permutations(range(3))))  # the 6 orders of 3 posts

    CHASER_RULES = ("nearest", "unassigned")

    def __init__(self, spacing_deg: float = 100.0, wall_gap: float = 0.25, gains: VelocityGains | None = None,
                 chaser: str = "nearest"):
        if chaser not in self.CHASER_RULES:
            raise ValueError(f"chaser must be one of {self.CHASER_RULES}, got {chaser!r}")
        self.chaser_rule = chaser
        if not 0 < wall_gap < ARENA_RADIUS:
            raise ValueError(f"wall_gap must be in (0, {ARENA_RADIUS}) m, got {wall_gap}")
        if not 0 < spacing_deg <= 180:
            raise ValueError(f"spacing_deg must be in (0, 180], got {spacing_deg}")
        self.controller = VelocityController(gains=gains or VelocityGains(k_vel=6.0, k_att=6.0))
        self.chase = ChasePolicy(controller=self.controller)
        az = torch.tensor([math.radians(k * spacing_deg) for k in range(3)], dtype=torch.float64)
        self.posts = torch.stack([az.cos(), az.sin()], -1).float() * (ARENA_RADIUS - wall_gap)  # [3, 2]

    def roles(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(is_chaser [E, N] bool, post xy [E, N, 2]; the post is meaningless for the chaser)."""
        E, N, _ = obs.shape
        team = team_view(obs)
        posts = self.posts.to(obs.device)
        if self.chaser_rule == "unassigned":
            if N != 4:
                raise ValueError(f"posts with chaser='unassigned' needs 4 drones, got {N}")
            return assign_three_posts(team, posts)
        chaser = (team - obs[..., None, OBS_LAYOUT["evader_pos"]]).norm(dim=-1).argmin(-1)  # [E, N], 0 = me
        view = torch.arange(N, device=obs.device).expand(E, N, N)
        rest = view[view != chaser[..., None]].reshape(E, N, N - 1)  # the three post holders, in view order
        rest_xy = torch.gather(team[..., :2], 2, rest[..., None].expand(-1, -1, -1, 2))  # [E, N, 3, 2]
        perms = self.PERMUTATIONS.to(obs.device)
        cost = (rest_xy[:, :, None] - posts[perms][None, None]).norm(dim=-1).sum(-1)  # [E, N, 6]
        order = perms[cost.argmin(-1)]  # [E, N, 3]: post of each holder
        mine = (rest == 0).long()  # which holder am I (none for the chaser)
        return chaser == 0, posts[(order * mine).sum(-1)]

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        is_chaser, post = self.roles(obs)
        pos = obs[..., OBS_LAYOUT["pos"]]
        target = torch.cat([post, obs[..., OBS_LAYOUT["evader_pos"]][..., 2:]], -1)
        v = torch.where(is_chaser[..., None], self.chase.desired_velocity(obs), fly_to(target, pos))
        return self.controller(obs, v)


class CentralCagePolicy:
    """A strategy for a lone central tower, not learned (lab/dualcl.md, "The lone central
    tower"): the arena is then an annulus round which the evader circulates; two gates of two drones
    come round it from both sides and close on the evader, and in each gate the drone nearer the
    corner the wall makes with the floor (evader below mid-height) or the ceiling (above) blocks at
    the evader's radius and height, the other pushes from the diagonal away from that corner, so the
    evader is caged against the corner between the two gates.

    Roles from the state, the same for every drone (as WallPostsPolicy): the two drones with the
    smallest counter-clockwise angle to the evader come counter-clockwise (gate A), the other two
    clockwise (gate B). Targets: blockers at the evader's (r, z), ``blocker_arc`` m short of it along
    the ring; pushers ``pusher_offset`` m from it along the corner diagonal, half that arc short of
    it. Each drone flies along the ring to its target azimuth (the drone ahead in its gate waiting
    for the other over ``wait_arc`` m) and to the target's radius and height, velocity = ``gain`` x
    the error, at most 1 m/s. It catches round a lone tall central tower at phase 19's d_c 0.198, far
    less at the target's 0.12 (its blockers stop ``blocker_arc`` short, beyond d_c: ``cage-tight``
    closes them) and not over a low cylinder the evader flies over; it works in a narrow band of
    ``gain`` and needs the fast attitude loop (k_att 12). The measurements: lab/dualcl.md, "The lone
    central tower: a scripted cage".
    """

    def __init__(self, blocker_arc: float = 0.2, pusher_offset: float = 0.15, gain: float = 5.0,
                 wait_arc: float = 0.2, gains: VelocityGains | None = None):
        for name, value in (("blocker_arc", blocker_arc), ("pusher_offset", pusher_offset), ("gain", gain),
                            ("wait_arc", wait_arc)):
            if not value > 0:
                raise ValueError(f"{name} must be > 0, got {value}")
        self.blocker_arc, self.pusher_offset, self.gain, self.wait_arc = blocker_arc, pusher_offset, gain, wait_arc
        self.controller = VelocityController(gains=gains or VelocityGains(k_vel=6.0, k_att=12.0))

    def roles(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(counter-clockwise gate [E, N] bool, blocker [E, N] bool, arc still to go to the evader's
        azimuth of the drone ahead of me in my gate minus mine [E, N], >= 0 when I lead)."""
        E, N, _ = obs.shape
        pos, e = obs[..., OBS_LAYOUT["pos"]], obs[..., OBS_LAYOUT["evader_pos"]]
        team = torch.cat([pos[:, :, None], obs[..., OBS_LAYOUT["others_rel_pos"]].reshape(E, N, N - 1, 3)
                          + pos[:, :, None]], 2)  # each drone's view of the team, itself first
        ccw_angle = torch.remainder(torch.atan2(e[..., 1], e[..., 0])[..., None]
                                    - torch.atan2(team[..., 1], team[..., 0]), 2 * math.pi)  # [E, N, N]
        ccw = ccw_angle.argsort(-1).argsort(-1) < 2
        same = ccw == ccw[..., :1]  # in my gate, me included
        corner_z = torch.where(e[..., 2] < 0.5 * ARENA_HEIGHT, 0.0, ARENA_HEIGHT)[..., None]
        corner_d = torch.hypot(team[..., :2].norm(dim=-1) - ARENA_RADIUS, team[..., 2] - corner_z)
        blocker = ((corner_d < corner_d[..., :1]) & same).sum(-1) == 0  # nobody in my gate nearer the corner
        approach = torch.where(ccw, ccw_angle, 2 * math.pi - ccw_angle)  # angle still to go, each its own way
        partner = torch.where(same & (torch.arange(N, device=obs.device) > 0), approach,
                              torch.full_like(approach, -1.0)).amax(-1)
        lead_by = (partner - approach[..., 0]).clamp(min=0) * pos[..., :2].norm(dim=-1)
        return ccw[..., 0], blocker, lead_by

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        ccw, blocker, lead_by = self.roles(obs)
        pos, e = obs[..., OBS_LAYOUT["pos"]], obs[..., OBS_LAYOUT["evader_pos"]]
        re, ze = e[..., :2].norm(dim=-1).clamp(0.35, 0.85), e[..., 2]
        corner_z = torch.where(ze < 0.5 * ARENA_HEIGHT, 0.0, ARENA_HEIGHT)
        dr, dz = re - ARENA_RADIUS, ze - corner_z  # the diagonal from the corner to the evader
        n = torch.hypot(dr, dz).clamp(min=1e-6)
        r_t = torch.where(blocker, re, re + self.pusher_offset * dr / n).clamp(0.38, 0.85)
        z_t = torch.where(blocker, ze, ze + self.pusher_offset * dz / n).clamp(0.05, 1.15)
        sign = torch.where(ccw, 1.0, -1.0)
        arc_short = torch.where(blocker, self.blocker_arc, 0.5 * self.blocker_arc)
        th_t = torch.atan2(e[..., 1], e[..., 0]) - sign * arc_short / re
        th = torch.atan2(pos[..., 1], pos[..., 0])
        togo = torch.remainder(sign * (th_t - th), 2 * math.pi)
        togo = torch.where(togo > 1.9 * math.pi, torch.zeros_like(togo), togo)  # just past it: arrived
        r = pos[..., :2].norm(dim=-1)
        wait = (1 - lead_by / self.wait_arc).clamp(0, 1)
        tangent = torch.stack([-th.sin(), th.cos()], -1) * sign[..., None]
        radial = torch.stack([th.cos(), th.sin()], -1)
        v = torch.cat([tangent * (wait * (self.gain * togo * r).clamp(max=1.0))[..., None]
                       + radial * (self.gain * (r_t - r))[..., None], (self.gain * (z_t - pos[..., 2]))[..., None]], -1)
        return self.controller(obs, v / v.norm(dim=-1, keepdim=True).clamp(min=1.0))  # at most 1 m/s


class LidPolicy:
    """A strategy for the open arena and a low central cylinder, not learned (lab/dualcl.md,
    "The lid"): three drones hold low posts on a ring near the wall (azimuths 0, 120, 240 degrees,
    radius ``post_radius``, height ``post_height``), the fourth, the lid, climbs to ``lid_height``,
    flies over the evader and comes straight down on it once it is within ``over`` m of the
    evader's vertical.

    Why it catches (the evader law of the paper, Eq. (1)): the low posts push the evader up and,
    with the wall's term, to the middle of the arena, where their pushes cancel; a drone straight
    above it pushes it only down, and the floor's 1 / z grows slowly enough that the evader, whose
    speed is fixed but whose direction is then nearly vertical, hardly moves sideways while the lid
    comes within d_c. Over a low cylinder the evader lands on its top, which does not push back at
    all. Roles from the state, the same for every drone: the posts go to the three of the four
    drones that make the summed distance smallest (as ``posts-assigned``), the fourth is the lid.
    It catches in the open arena and over a low central cylinder at the target's d_c 0.12, where the
    posts and the cage do not; the posts must be low (``post_height``: the one setting that matters
    over the cylinder), the lid near the ceiling (``lid_height``) and the attitude loop fast (k_att 12). With a
    tall tower it does not work: the evader runs round the tower ahead of the lid. The measurements:
    lab/dualcl.md, "The lid: the open arena and the low central cylinder" (lab/probes/lid-teams.py,
    docs/results/lid-teams.json).
    """

    def __init__(self, post_radius: float = 0.8, post_height: float = 0.2, lid_height: float = 1.1,
                 over: float = 0.08, gains: VelocityGains | None = None):
        if not 0 < post_radius < ARENA_RADIUS:
            raise ValueError(f"post_radius must be in (0, {ARENA_RADIUS}) m, got {post_radius}")
        for name, value in (("post_height", post_height), ("lid_height", lid_height)):
            if not 0 < value < ARENA_HEIGHT:
                raise ValueError(f"{name} must be in (0, {ARENA_HEIGHT}) m, got {value}")
        if not over > 0:
            raise ValueError(f"over must be > 0, got {over}")
        self.post_height, self.lid_height, self.over = post_height, lid_height, over
        self.controller = VelocityController(gains=gains or VelocityGains(k_vel=6.0, k_att=12.0))
        az = torch.tensor([math.radians(k * 120.0) for k in range(3)], dtype=torch.float64)
        self.posts = torch.stack([az.cos(), az.sin()], -1).float() * post_radius  # [3, 2]

    def desired_velocity(self, obs: torch.Tensor) -> torch.Tensor:
        """[E, N, 3] world velocity each drone asks of its velocity loop."""
        E, N, _ = obs.shape
        if N != 4:
            raise ValueError(f"lid needs 4 drones, got {N}")
        pos, e = obs[..., OBS_LAYOUT["pos"]], obs[..., OBS_LAYOUT["evader_pos"]]
        is_lid, post_xy = assign_three_posts(team_view(obs), self.posts.to(obs.device))
        post = torch.cat([post_xy, torch.full_like(post_xy[..., :1], self.post_height)], -1)
        above = (e[..., :2] - pos[..., :2]).norm(dim=-1, keepdim=True) < self.over
        high = pos[..., 2:] > self.lid_height - 0.15
        # climb where it stands, then over the evader at lid height, then down on it
        lid_xy = torch.where(high | above, e[..., :2], pos[..., :2])
        lid_z = torch.where(above, e[..., 2:], torch.full_like(e[..., 2:], self.lid_height))
        target = torch.where(is_lid[..., None], torch.cat([lid_xy, lid_z], -1), post)
        return fly_to(target, pos)

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        return self.controller(obs, self.desired_velocity(obs))


POLICIES = {"hover": HoverPolicy, "random": RandomPolicy, "chase": ChasePolicy, "posts": WallPostsPolicy,
            "posts-assigned": functools.partial(WallPostsPolicy, chaser="unassigned"), "cage": CentralCagePolicy,
            "lid": LidPolicy,
            # the cage closed tighter (blocker_arc 0.2 -> 0.12, pusher_offset 0.15 -> 0.14): the default's
            # blockers stop 0.2 m of arc short of the evader, beyond the target's d_c 0.12; blockers no
            # farther than d_c catch at the target (the sweep that chose these values: lab/dualcl.md,
            # "Evidence moved out of the code")
            "cage-tight": functools.partial(CentralCagePolicy, blocker_arc=0.12, pusher_offset=0.14)}

