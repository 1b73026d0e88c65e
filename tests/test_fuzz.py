"""Property-based fuzzing of ORCA and of the world step over generated scenes (hypothesis).

Scenes go beyond what the scenario samplers produce: 0-50 humans, overlapping and coincident
starts, humans standing at their goals, zero and maximal speeds, the robot on top of a human or
at its goal, every scenario, kinematics, action type and visibility. The properties:

- ORCA and the world never produce NaN or inf; speeds stay within their limits;
- every step's reward is one of SPEC.md's cases, in SPEC.md's order (recomputed independently);
- the humans' motion does not depend on an invisible robot (bit for bit the ORCA-only crowd);
- ORCA-only crowds whose starts are separated: whenever both agents of a pair solved their
  linear program (no linearProgram3 fallback) and see each other, they do not overlap at the end
  of the step, nor during it unless they started closer than ORCA's radius margin (0.01 m
  each). ORCA does not promise more with dt = 0.25 s: dense crowds do collide (linearProgram3),
  and pairs that start within the margin can graze during a step; crowds of the paper's size
  never overlap at step ends (results/robustness.md has the measured rates).
- sampling a scene that cannot be placed raises instead of looping forever.

The million-step variant is ``benchmarks/fuzz_long.py`` (and the ``slow`` test at the bottom).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from crowd_sim.config import CrowdNavConfig
from crowd_sim.env import CrowdNavVectorEnv
from crowd_sim.orca import _orca_velocities_info, orca_velocities
from crowd_sim.scenarios import HumanSpec, sample_humans
from crowd_sim.world import (
    EVENT_COLLISION,
    EVENT_DISCOMFORT,
    EVENT_NAMES,
    EVENT_NONE,
    EVENT_SUCCESS,
    EVENT_TIMEOUT,
    CrowdWorld,
    preferred_velocities,
)

FUZZ = settings(max_examples=100, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
LAYOUTS = ("separated", "overlapping", "coincident", "clustered", "line")
SCENARIOS = ("circle_crossing", "square_crossing", "mixed")
#: Largest crowds the circle-crossing sampler always places on the default 4 m circle (beyond,
#: it raises "too crowded": ~22 fixed-size humans, ~15 with randomised attributes).
CIRCLE_MAX = {False: 12, True: 6}
TOL = 1e-9


# -- scene generation -------------------------------------------------------------------------------
def make_scene(rng: np.random.Generator, n: int, layout: str, speeds: str, at_goal: float,
               radii: str = "paper", vel: str = "rest"):
    """Positions, goals ``[n, 2]``, radii, v_pref ``[n]`` and current velocities ``[n, 2]``."""
    if radii == "paper":
        radius = np.full(n, 0.3)
    elif radii == "random":
        radius = rng.uniform(0.3, 0.5, n)
    else:  # "with_zero": some point agents
        radius = np.where(rng.random(n) < 0.3, 0.0, rng.uniform(0.3, 0.5, n))
    if layout == "separated":  # a jittered grid: centres >= 1.1 m apart, radii <= 0.5 m
        side = max(int(np.ceil(np.sqrt(n))), 1)
        cells = rng.permutation(side * side)[:n]
        pos = np.stack([cells % side, cells // side], axis=1) * 1.3 + rng.uniform(-0.1, 0.1, (n, 2))
        pos -= pos.mean(axis=0) if n else 0.0
    elif layout == "overlapping":
        pos = rng.uniform(-1, 1, (n, 2)) * (0.15 * np.sqrt(n) + 0.05)
    elif layout == "coincident":
        pos = np.tile(rng.uniform(-2, 2, (1, 2)), (n, 1))
    elif layout == "clustered":
        centres = rng.uniform(-3, 3, (max(n // 4, 1), 2))
        pos = centres[rng.integers(0, len(centres), n)] + rng.choice([0.0, 1e-9, 1e-3], (n, 1)) * rng.normal(size=(n, 2))
    else:  # "line": every agent on one line, so many ORCA lines are parallel
        pos = np.stack([rng.uniform(-5, 5, n), np.zeros(n)], axis=1)
    goal = np.where(rng.random((n, 1)) < 0.5, -pos, rng.uniform(-6, 6, (n, 2)))
    goal = np.where(rng.random((n, 1)) < at_goal, pos, goal)
    if speeds == "zero":
        v_pref = np.zeros(n)
    elif speeds == "max":
        v_pref = np.full(n, 1.5)
    elif speeds == "positive":
        v_pref = rng.choice([0.5, 1.0, 1.5], n)
    else:  # "mixed"
        v_pref = rng.choice([0.0, 0.5, 1.0, 1.5], n)
    if vel == "rest":
        v = np.zeros((n, 2))
    elif vel == "bounded":  # any velocity an ORCA human can have
        ang, mag = rng.uniform(0, 2 * np.pi, n), rng.random(n) * v_pref
        v = np.stack([mag * np.cos(ang), mag * np.sin(ang)], axis=1)
    else:  # "wild": arbitrary inputs, faster than the max speed
        v = rng.normal(0, 2, (n, 2))
    return pos.astype(np.float64), goal.astype(np.float64), radius, v_pref, v


def pair_min_gaps(pos, vel, radius, dt):
    """Smallest boundary gap of every pair during a step of straight motion ``[..., n, n]`` (inf on
    the diagonal), by the closed-form closest approach of the relative motion."""
    p = pos[..., None, :, :] - pos[..., :, None, :]
    v = (vel[..., None, :, :] - vel[..., :, None, :]) * dt
    vv = np.sum(v * v, axis=-1)
    t = np.clip(-np.sum(p * v, axis=-1) / np.where(vv > 0, vv, 1.0), 0.0, 1.0) * (vv > 0)
    closest = p + t[..., None] * v
    gap = np.linalg.norm(closest, axis=-1) - radius[..., None, :] - radius[..., :, None]
    n = pos.shape[-2]
    gap[..., np.arange(n), np.arange(n)] = np.inf
    return gap


# -- ORCA ---------------------------------------------------------------------------------------------
@FUZZ
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(0, 50), layout=st.sampled_from(LAYOUTS),
       speeds=st.sampled_from(["zero", "max", "mixed"]), vel=st.sampled_from(["rest", "bounded", "wild"]),
       at_goal=st.sampled_from([0.0, 0.5, 1.0]), radii=st.sampled_from(["paper", "random", "with_zero"]),
       neighbours=st.sampled_from([(10.0, 10), (10.0, 60), (1.0, 3), (0.0, 10)]),
       dt=st.sampled_from([0.25, 0.1, 1.0]), batch=st.integers(1, 3), sees=st.booleans())
def test_orca_velocities_are_finite_and_within_the_max_speed(seed, n, layout, speeds, vel, at_goal, radii,
                                                             neighbours, dt, batch, sees):
    rng = np.random.default_rng(seed)
    scenes = [make_scene(rng, n, layout, speeds, at_goal, radii, vel) for _ in range(batch)]
    pos, goal, rad, ms, v = (np.stack(x) for x in zip(*scenes))
    pref = preferred_velocities(pos, goal) * 2.0  # beyond the max speed: the disc must clip it
    mask = rng.random((batch, n, n)) < 0.7 if sees else None
    nd, mn = neighbours
    out = orca_velocities(pos, v, pref, rad + 0.01, ms, dt=dt, neighbor_dist=nd, max_neighbors=mn, sees=mask)
    assert out.shape == (batch, n, 2)
    assert np.isfinite(out).all()
    speed = np.hypot(out[..., 0], out[..., 1])
    assert (speed <= ms * (1 + 1e-9)).all()  # rounding in linearProgram3 reaches ~1e-11 m/s
    assert (out[ms == 0] == 0).all()
    again = orca_velocities(pos, v, pref, rad + 0.01, ms, dt=dt, neighbor_dist=nd, max_neighbors=mn, sees=mask)
    np.testing.assert_array_equal(out, again)  # deterministic, bit for bit


@FUZZ
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 50), radii=st.sampled_from(["paper", "random"]),
       at_goal=st.sampled_from([0.0, 0.3]), speeds=st.sampled_from(["positive", "max"]))
def test_orca_only_crowd_from_separated_starts(seed, n, radii, at_goal, speeds):
    """The strongest no-collision property that holds exactly (see the module docstring)."""
    rng = np.random.default_rng(seed)
    pos, goal, rad, vp, vel = make_scene(rng, n, "separated", speeds, at_goal, radii)
    margin, dt = 0.01, 0.25
    assert (pair_min_gaps(pos, vel, rad, dt) > 0).all()
    for _ in range(40):
        new, info, nbr = _orca_velocities_info(pos, vel, preferred_velocities(pos, goal), rad + margin, vp,
                                               dt=dt, return_neighbors=True)
        assert np.isfinite(new).all()
        assert (np.hypot(new[:, 0], new[:, 1]) <= vp * (1 + 1e-9)).all()
        start_gap = pair_min_gaps(pos, np.zeros_like(pos), rad, dt)
        during = pair_min_gaps(pos, new, rad, dt)
        end = pair_min_gaps(pos + new * dt, np.zeros_like(pos), rad, dt)
        sees = np.zeros((n, n), bool)
        for i in range(n):
            sees[i, nbr[i][nbr[i] >= 0]] = True
        feasible = info[:, 2] == 0
        reciprocal = sees & sees.T & feasible[:, None] & feasible[None, :]
        assert (end[reciprocal] >= -TOL).all(), "pair overlaps after a step both solved"
        apart = reciprocal & (start_gap >= 2 * margin + TOL)
        assert (during[apart] >= -TOL).all(), "pair overlapped during a step both solved"
        pos, vel = pos + new * dt, new


# -- the world step --------------------------------------------------------------------------------------
def _world_config(data, n, scenario, sampled):
    visible = data.draw(st.booleans(), "robot_visible")
    kinematics = data.draw(st.sampled_from(["holonomic", "unicycle"]), "kinematics")
    action_type = data.draw(st.sampled_from(["discrete", "velocity"]), "action_type")
    randomize = data.draw(st.booleans(), "randomize_attributes") if sampled else False
    if sampled and scenario == "circle_crossing":
        n = min(n, CIRCLE_MAX[randomize])
    return CrowdNavConfig(
        scenario=scenario, human_num=n, max_humans=max(n, 5 if scenario == "mixed" else 1) + data.draw(st.integers(0, 2)),
        robot_visible=visible, randomize_attributes=randomize, kinematics=kinematics, action_type=action_type,
        collision_check=data.draw(st.sampled_from(["reference", "exact"]), "collision_check"),
        discomfort_penalty_factor=data.draw(st.sampled_from([0.0, 0.5, 1.0]), "discomfort_penalty_factor"),
        time_limit=data.draw(st.sampled_from([2.0, 25.0]), "time_limit"),
        time_step=data.draw(st.sampled_from([0.25, 0.1]), "time_step"),
    )


def _actions(rng, config, B):
    """A batch of actions: random, stop, or at the limits of the action space."""
    kind = rng.integers(0, 3)
    if config.action_type == "discrete":
        if kind == 0:
            return np.zeros(B, dtype=np.int64)
        if kind == 1:  # full speed: the last speed sample of a random heading
            return 1 + config.speed_samples * rng.integers(0, config.rotation_samples, B) + config.speed_samples - 1
        return rng.integers(0, config.n_actions, B)
    v = config.robot_v_pref
    if config.kinematics == "holonomic":
        if kind == 0:
            return np.zeros((B, 2))
        if kind == 1:
            return rng.choice([-v, v], (B, 2))  # the box's corners
        return rng.uniform(-v, v, (B, 2))
    speed = np.full(B, v) if kind == 1 else rng.uniform(0, v, B)
    rot = rng.choice([-np.pi / 4, np.pi / 4], B) if kind == 1 else rng.uniform(-np.pi / 4, np.pi / 4, B)
    return np.stack([speed * (kind != 0), rot], axis=1)


def expected_outcome(config, time, robot_pos, robot_vel, robot_goal, robot_radius, human_pos, check_vel,
                     human_radius, mask):
    """SPEC.md's reward cases recomputed from scratch: ``(event, reward, d_min)`` ``[B]`` each.

    d_min by the closest approach of each human's straight motion relative to the robot (own
    formula, not the simulator's ``segment_min_distance``); the cases in SPEC.md's order.
    """
    dt = config.time_step
    p = human_pos - robot_pos[:, None]
    s = (check_vel - robot_vel[:, None]) * dt
    ss = np.einsum("bhi,bhi->bh", s, s)
    u = np.where(ss > 0, np.clip(-np.einsum("bhi,bhi->bh", p, s) / np.where(ss > 0, ss, 1.0), 0.0, 1.0), 0.0)
    c = p + u[..., None] * s
    gap = np.where(mask, np.hypot(c[..., 0], c[..., 1]) - human_radius - robot_radius[:, None], np.inf)
    d_min = gap.min(axis=1) if gap.shape[1] else np.full(len(time), np.inf)
    end = robot_pos + robot_vel * dt
    reached = np.hypot(*(end - robot_goal).T) < robot_radius
    timeout = time >= config.time_limit - 1
    events = np.select([timeout, d_min < 0, reached, d_min < config.discomfort_dist],
                       [EVENT_TIMEOUT, EVENT_COLLISION, EVENT_SUCCESS, EVENT_DISCOMFORT], EVENT_NONE)
    penalty = (np.minimum(d_min, config.discomfort_dist) - config.discomfort_dist) * config.discomfort_penalty_factor * dt
    rewards = np.select([events == EVENT_COLLISION, events == EVENT_SUCCESS, events == EVENT_DISCOMFORT],
                        [config.collision_penalty, config.success_reward, penalty], 0.0)
    return events, rewards, d_min


def check_step(config, world, before, robot_vel, result):
    """Every property of one world step (``before``: the state arrays before it)."""
    B = world.n_worlds
    for name in ("robot_pos", "robot_vel", "robot_theta", "human_pos", "human_vel", "human_next_vel", "time"):
        assert np.isfinite(getattr(world, name)).all(), name
    for k, v in world.observation().items():
        assert np.isfinite(v).all(), k
    assert np.isfinite(result["reward"]).all()
    assert not np.isnan(result["min_dist"]).any()
    assert (np.isfinite(result["min_dist"]) | ~world.human_mask.any(axis=1)).all()  # inf only without humans
    # speeds within their limits
    human_speed = np.hypot(world.human_next_vel[..., 0], world.human_next_vel[..., 1])
    assert (human_speed <= world.human_v_pref * (1 + 1e-9)).all()
    assert (world.human_next_vel[~world.human_mask] == 0).all()
    robot_speed = np.hypot(robot_vel[:, 0], robot_vel[:, 1])
    if config.action_type == "velocity" and config.kinematics == "holonomic":
        assert (np.abs(robot_vel) <= config.robot_v_pref * (1 + 1e-12)).all()
    else:
        assert (robot_speed <= config.robot_v_pref * (1 + 1e-12)).all()
    # the reward is one of SPEC.md's cases, the first that holds
    assert_spec_outcome(config, before, robot_vel, result["event"], result["reward"], result["min_dist"])
    np.testing.assert_array_equal(result["terminated"], np.isin(result["event"], [EVENT_COLLISION, EVENT_SUCCESS]))
    np.testing.assert_array_equal(result["truncated"], result["event"] == EVENT_TIMEOUT)


def assert_spec_outcome(config, before, robot_vel, event, reward, min_dist=None):
    """``event`` and ``reward`` ``[B]`` are SPEC.md's first case that holds (recomputed from ``before``)."""
    check_vel = before["human_vel"] if config.collision_check == "reference" else before["human_next_vel"]
    events, rewards, d_min = expected_outcome(config, before["time"], before["robot_pos"], robot_vel,
                                              before["robot_goal"], before["robot_radius"], before["human_pos"],
                                              check_vel, before["human_radius"], before["human_mask"])
    finite = np.isfinite(d_min)
    if min_dist is not None:
        np.testing.assert_allclose(min_dist[finite], d_min[finite], rtol=0, atol=1e-9)
        assert (np.isinf(min_dist) == ~finite).all()
    # where d_min or the goal distance is within rounding of a threshold, either side is right
    near = (np.abs(d_min) < 1e-9) | (np.abs(d_min - config.discomfort_dist) < 1e-9)
    goal_dist = np.hypot(*(before["robot_pos"] + robot_vel * config.time_step - before["robot_goal"]).T)
    near |= np.abs(goal_dist - before["robot_radius"]) < 1e-9
    sure = ~near
    np.testing.assert_array_equal(event[sure], events[sure])
    np.testing.assert_allclose(reward[sure], rewards[sure], rtol=0, atol=1e-12)
    allowed = np.isin(reward, [0.0, config.collision_penalty, config.success_reward])
    penalty_floor = -config.discomfort_dist * config.discomfort_penalty_factor * config.time_step
    allowed |= (event == EVENT_DISCOMFORT) & (reward <= 0) & (reward >= penalty_floor)
    assert allowed.all(), reward[~allowed]


_STATE = ("time", "robot_pos", "robot_goal", "robot_radius", "human_pos", "human_vel", "human_next_vel",
          "human_radius", "human_mask")


@FUZZ
@given(data=st.data(), seed=st.integers(0, 2**32 - 1), n=st.integers(0, 50),
       layout=st.sampled_from(LAYOUTS), speeds=st.sampled_from(["zero", "max", "mixed"]),
       at_goal=st.sampled_from([0.0, 0.5, 1.0]), robot_place=st.sampled_from(["start", "on_a_human", "at_goal"]))
def test_world_step_on_generated_scenes(data, seed, n, layout, speeds, at_goal, robot_place):
    """Hand-made scenes the samplers never produce, through every robot setting."""
    config = _world_config(data, n, "circle_crossing", sampled=False)
    rng = np.random.default_rng(seed)
    B = 3
    world = CrowdWorld(config, B)
    specs = []
    for _ in range(B):
        pos, goal, rad, vp, _ = make_scene(rng, n, layout, speeds, at_goal, "random")
        specs.append(HumanSpec(pos, goal, rad, vp))
    world.reset_worlds(np.arange(B), specs)
    if robot_place == "on_a_human" and n:
        world.robot_pos = world.human_pos[:, 0].copy()
    elif robot_place == "at_goal":
        world.robot_pos = world.robot_goal.copy()
    world.compute_human_velocities()
    for _ in range(30):
        before = {k: np.array(getattr(world, k), copy=True) for k in _STATE}
        vel, theta = world.robot_action_velocity(_actions(rng, config, B), config.action_type)
        result = world.step(vel, theta)
        check_step(config, world, before, vel, result)


@FUZZ
@given(data=st.data(), seed=st.integers(0, 2**32 - 1), n=st.integers(0, 50), scenario=st.sampled_from(SCENARIOS))
def test_vector_env_on_sampled_episodes(data, seed, n, scenario):
    """Every scenario, kinematics, action type and visibility through the batched env (autoreset)."""
    config = _world_config(data, n, scenario, sampled=True)
    env = CrowdNavVectorEnv(num_envs=3, config=config)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    assert env.observation_space.contains(obs)
    for _ in range(40):
        world = env.world
        before = {k: np.array(getattr(world, k), copy=True) for k in _STATE}
        actions = _actions(rng, config, env.num_envs)
        vel, _ = world.robot_action_velocity(np.asarray(actions), config.action_type)
        obs, reward, terminated, truncated, info = env.step(actions)
        assert env.observation_space.contains(obs)
        for k, v in obs.items():
            assert np.isfinite(v).all(), k
        event = np.array([EVENT_NAMES.index(e) for e in info["event"]])
        assert_spec_outcome(config, before, vel, event, reward, info["min_dist"])
        np.testing.assert_array_equal(terminated, np.isin(event, [EVENT_COLLISION, EVENT_SUCCESS]))
        np.testing.assert_array_equal(truncated, event == EVENT_TIMEOUT)
        assert np.isfinite(reward).all()


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), scenario=st.sampled_from(SCENARIOS), n=st.integers(0, 12),
       randomize=st.booleans())
def test_invisible_robot_leaves_the_crowd_exactly_as_an_orca_only_crowd(seed, scenario, n, randomize):
    """With ``robot_visible=False`` the humans move bit for bit as ORCA moves them without any robot,
    whatever the robot does."""
    n = min(n, CIRCLE_MAX[randomize]) if scenario == "circle_crossing" else n
    config = CrowdNavConfig(scenario=scenario, human_num=n, randomize_attributes=randomize, robot_visible=False,
                            action_type="velocity")
    spec = sample_humans(np.random.default_rng(seed), config)
    world = CrowdWorld(config, 2)
    world.reset_worlds([0, 1], [spec, spec])
    k = spec.n
    pos, vel = spec.position.copy(), np.zeros((k, 2))
    rng = np.random.default_rng(seed)
    for _ in range(40):
        new = orca_velocities(pos, vel, preferred_velocities(pos, spec.goal), spec.radius + config.orca_radius_margin,
                              spec.v_pref, dt=config.time_step)
        np.testing.assert_array_equal(world.human_next_vel[0, :k], new)
        np.testing.assert_array_equal(world.human_next_vel[1, :k], new)
        actions = rng.uniform(-1, 1, (2, 2))  # two different robots, the same crowd
        world.step(*world.robot_action_velocity(actions, "velocity"))
        pos, vel = pos + new * config.time_step, new
        np.testing.assert_array_equal(world.human_pos[0, :k], pos)


def _crowd_overlaps(config, worlds, steps, seed):
    """Human-human overlaps of an ORCA-only crowd (robot invisible) run in the world: counts of
    overlapping pair-steps during the steps and at their ends, of those during a step whose pair
    started apart by ORCA's radius margin or more, and the pair-steps in all."""
    world = CrowdWorld(config, worlds)
    rng = np.random.default_rng(seed)
    world.reset_worlds(np.arange(worlds), [sample_humans(rng, config) for _ in range(worlds)])
    n, dt, margin = config.human_num, config.time_step, config.orca_radius_margin
    iu = np.triu_indices(n, 1)
    still = np.zeros_like(world.human_pos)
    counts = dict(during=0, at_end=0, started_apart=0, pairs=0)
    for _ in range(steps):
        start = pair_min_gaps(world.human_pos, still, world.human_radius, dt)[:, iu[0], iu[1]]
        during = pair_min_gaps(world.human_pos, world.human_next_vel, world.human_radius, dt)[:, iu[0], iu[1]]
        world.step(np.zeros((worlds, 2)), world.robot_theta)
        end = pair_min_gaps(world.human_pos, still, world.human_radius, dt)[:, iu[0], iu[1]]
        counts["during"] += int((during < 0).sum())
        counts["at_end"] += int((end < 0).sum())
        counts["started_apart"] += int(((during < 0) & (start >= 2 * margin)).sum())
        counts["pairs"] += during.size
    return counts


@pytest.mark.parametrize("scenario,n", [("circle_crossing", 5), ("square_crossing", 5), ("circle_crossing", 10)])
def test_paper_sized_orca_crowds_do_not_collide(scenario, n):
    """The paper's crowds, 64 x 100 steps: no two humans overlap at the end of any step, and an
    overlap during a step (the million-step run found 1 of 2e6 pair-steps, 1 mm deep, in the
    paper's setting) only ever comes from a pair that started closer than ORCA's 2 x 0.01 m margin."""
    config = CrowdNavConfig(scenario=scenario, human_num=n, robot_visible=False, action_type="velocity")
    counts = _crowd_overlaps(config, worlds=64, steps=100, seed=0)
    assert counts["pairs"] > 0
    assert counts["at_end"] == 0 and counts["started_apart"] == 0
    assert counts["during"] <= 1e-4 * counts["pairs"]


def test_too_crowded_scenes_raise_instead_of_hanging(monkeypatch):
    """The reference sampler loops forever when the humans cannot be placed; here it raises."""
    from crowd_sim import scenarios

    monkeypatch.setattr(scenarios, "MAX_SAMPLING_ATTEMPTS", 20_000)  # the real limit takes ~1 min here
    config = CrowdNavConfig(scenario="circle_crossing", human_num=40)
    with pytest.raises(ValueError, match="too crowded for human_num=40"):
        sample_humans(np.random.default_rng(0), config)


def test_dense_but_feasible_crowds_are_placed():
    """20 humans on the 4 m circle (reproduce's ``humans20`` variant) are hard but feasible: test
    case 66 needs ~380,000 draws in all, more than an earlier limit of 100,000 per human allowed."""
    from crowd_sim.scenarios import reference_rng

    humans = sample_humans(reference_rng("test", 66), CrowdNavConfig(human_num=20))
    assert humans.position.shape == (20, 2) and np.isfinite(humans.position).all()


@pytest.mark.slow
def test_fuzz_long_million_steps(tmp_path):
    """The long variant: a million world steps over random settings (benchmarks/fuzz_long.py)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "fuzz_long.py"
    spec = importlib.util.spec_from_file_location("fuzz_long", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    summary = module.run(total_steps=1_000_000, seed=0, out=str(tmp_path / "fuzz_long.json"))
    assert summary["violations"] == 0, summary["first_violations"]
