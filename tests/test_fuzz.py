"""Property-based fuzzing of ORCA and of the world step over generated scenes (hypothesis).

Scenes go beyond what the scenario samplers produce: 0-50 humans, overlapping and coincident
starts, humans standing at their goals, zero and maximal speeds, the robot on top of a human or
at its goal, every scenario, kinematics, action type and visibility. The properties:

- ORCA and the world never produce NaN or inf; speeds stay within their limits;
- every step's reward is the first of the reward cases that holds (recomputed independently);
- the humans' motion does not depend on an invisible robot (bit for bit the ORCA-only crowd);
- ORCA-only crowds whose starts are separated: whenever both agents of a pair solved their
  linear program (no linearProgram3 fallback) and see each other, they do not overlap at the end
  of the step, nor during it unless they started closer than ORCA's radius margin (0.01 m
  each). ORCA does not promise more with dt = 0.25 s: dense crowds do collide (linearProgram3),
  and pairs that start within the margin can graze during a step; crowds of the paper's size
  never overlap at step ends (results/robustness.md has the measured rates).
- sampling a scene that cannot be placed raises instead of looping forever.

The scene generator and the step checks are :mod:`crowd_sim.checks`'s; its million-step fuzz
loop is the ``slow`` test at the bottom (and part 1 of ``benchmarks/fuzz_long.py``).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from crowd_sim.checks import (
    LAYOUTS,
    assert_reward_cases,
    check_env_step,
    check_step,
    fuzz_steps,
    make_scene,
    pair_min_gaps,
    random_actions,
    state_before,
)
from crowd_sim.config import CrowdNavConfig
from crowd_sim.env import CrowdNavVectorEnv
from crowd_sim.orca import _orca_velocities_info, orca_velocities
from crowd_sim.scenarios import HumanSpec, sample_humans
from crowd_sim.world import EVENT_COLLISION, EVENT_SUCCESS, CrowdWorld, preferred_velocities

FUZZ = settings(
    max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large]
)
SCENARIOS = ("circle_crossing", "square_crossing", "mixed")
#: Largest crowds the circle-crossing sampler always places on the default 4 m circle (beyond,
#: it raises "too crowded": ~22 fixed-size humans, ~15 with randomised attributes).
CIRCLE_MAX = {False: 12, True: 6}
TOL = 1e-9


# -- ORCA ---------------------------------------------------------------------------------------------
@FUZZ
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(0, 50),
    layout=st.sampled_from(LAYOUTS),
    speeds=st.sampled_from(["zero", "max", "mixed"]),
    vel=st.sampled_from(["rest", "bounded", "wild"]),
    at_goal=st.sampled_from([0.0, 0.5, 1.0]),
    radii=st.sampled_from(["paper", "random", "with_zero"]),
    neighbours=st.sampled_from([(10.0, 10), (10.0, 60), (1.0, 3), (0.0, 10)]),
    dt=st.sampled_from([0.25, 0.1, 1.0]),
    batch=st.integers(1, 3),
    sees=st.booleans(),
)
def test_orca_velocities_are_finite_and_within_the_max_speed(
    seed, n, layout, speeds, vel, at_goal, radii, neighbours, dt, batch, sees
):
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
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(2, 50),
    radii=st.sampled_from(["paper", "random"]),
    at_goal=st.sampled_from([0.0, 0.3]),
    speeds=st.sampled_from(["positive", "max"]),
)
def test_orca_only_crowd_from_separated_starts(seed, n, radii, at_goal, speeds):
    """The strongest no-collision property that holds exactly (see the module docstring)."""
    rng = np.random.default_rng(seed)
    pos, goal, rad, vp, vel = make_scene(rng, n, "separated", speeds, at_goal, radii)
    margin, dt = 0.01, 0.25
    assert (pair_min_gaps(pos, vel, rad, dt) > 0).all()
    for _ in range(40):
        new, info, nbr = _orca_velocities_info(
            pos, vel, preferred_velocities(pos, goal), rad + margin, vp, dt=dt, return_neighbors=True
        )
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
        scenario=scenario,
        human_num=n,
        max_humans=max(n, 5 if scenario == "mixed" else 1) + data.draw(st.integers(0, 2)),
        robot_visible=visible,
        randomize_attributes=randomize,
        kinematics=kinematics,
        action_type=action_type,
        collision_check=data.draw(st.sampled_from(["reference", "exact"]), "collision_check"),
        discomfort_penalty_factor=data.draw(st.sampled_from([0.0, 0.5, 1.0]), "discomfort_penalty_factor"),
        time_limit=data.draw(st.sampled_from([2.0, 25.0]), "time_limit"),
        time_step=data.draw(st.sampled_from([0.25, 0.1]), "time_step"),
    )


@FUZZ
@given(
    data=st.data(),
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(0, 50),
    layout=st.sampled_from(LAYOUTS),
    speeds=st.sampled_from(["zero", "max", "mixed"]),
    at_goal=st.sampled_from([0.0, 0.5, 1.0]),
    robot_place=st.sampled_from(["start", "on_a_human", "at_goal"]),
)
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
        before = state_before(world)
        vel, theta = world.robot_action_velocity(random_actions(rng, config, B), config.action_type)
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
        before = state_before(world)
        actions = random_actions(rng, config, env.num_envs)
        vel, _ = world.robot_action_velocity(np.asarray(actions), config.action_type)
        check_env_step(env, config, before, vel, *env.step(actions))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1), scenario=st.sampled_from(SCENARIOS), n=st.integers(0, 12), randomize=st.booleans()
)
def test_invisible_robot_leaves_the_crowd_exactly_as_an_orca_only_crowd(seed, scenario, n, randomize):
    """With ``robot_visible=False`` the humans move bit for bit as ORCA moves them without any robot,
    whatever the robot does."""
    n = min(n, CIRCLE_MAX[randomize]) if scenario == "circle_crossing" else n
    config = CrowdNavConfig(
        scenario=scenario, human_num=n, randomize_attributes=randomize, robot_visible=False, action_type="velocity"
    )
    spec = sample_humans(np.random.default_rng(seed), config)
    world = CrowdWorld(config, 2)
    world.reset_worlds([0, 1], [spec, spec])
    k = spec.n
    pos, vel = spec.position.copy(), np.zeros((k, 2))
    rng = np.random.default_rng(seed)
    for _ in range(40):
        new = orca_velocities(
            pos,
            vel,
            preferred_velocities(pos, spec.goal),
            spec.radius + config.orca_radius_margin,
            spec.v_pref,
            dt=config.time_step,
        )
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


def test_a_jammed_scene_is_drawn_again_and_a_placed_one_is_unchanged(monkeypatch):
    """20 humans jam in val case 213 (no free start for the last one among the 19 before it): the
    scene is drawn again from the continuing stream. A scene placed on its first draw is the same
    with or without redraws allowed."""
    from crowd_sim import scenarios
    from crowd_sim.scenarios import reference_rng

    monkeypatch.setattr(scenarios, "MAX_SAMPLING_ATTEMPTS", 200_000)  # case 213 jams within it too
    config = CrowdNavConfig(human_num=20)
    humans = sample_humans(reference_rng("val", 213), config)
    assert humans.position.shape == (20, 2)
    gaps = np.linalg.norm(humans.position[:, None] - humans.position[None], axis=-1) + np.eye(20) * 9
    assert gaps.min() >= 2 * config.human_radius + config.discomfort_dist
    placed = sample_humans(reference_rng("test", 0), config)
    monkeypatch.setattr(scenarios, "SCENE_REDRAWS", 0)
    with pytest.raises(ValueError, match="too crowded for human_num=20.*drawn 1 times"):
        sample_humans(reference_rng("val", 213), config)
    again = sample_humans(reference_rng("test", 0), config)
    assert np.array_equal(placed.position, again.position) and np.array_equal(placed.goal, again.goal)


def _one_checked_step(collision_check="reference"):
    """A world of two robots heading into a human, its state before one step, the step's velocities
    and result, all of which pass the checks."""
    config = CrowdNavConfig(human_num=1, action_type="velocity", collision_check=collision_check)
    world = CrowdWorld(config, 2)
    world.reset_worlds([0, 1], [sample_humans(np.random.default_rng(s), config) for s in (0, 1)])
    world.robot_pos = world.human_pos[:, 0] + np.array([0.7, 0.0])  # 0.1 m apart: a collision if it moves closer
    world.compute_human_velocities()
    before = state_before(world)
    vel, theta = world.robot_action_velocity(np.array([[-1.0, 0.0], [0.0, 0.0]]), "velocity")
    result = world.step(vel, theta)
    check_step(config, world, before, vel, result)
    return config, world, before, vel, result


def test_the_step_checks_catch_a_wrong_reward_event_or_distance():
    """The checks the fuzzers rely on fail on a step whose outcome is not the reward cases'."""
    config, world, before, vel, result = _one_checked_step()
    assert result["event"][0] == EVENT_COLLISION
    wrong_reward = dict(result, reward=result["reward"] + 0.1)
    with pytest.raises(AssertionError):
        check_step(config, world, before, vel, wrong_reward)
    wrong_event = np.where(result["event"] == EVENT_COLLISION, EVENT_SUCCESS, result["event"])
    with pytest.raises(AssertionError):
        assert_reward_cases(config, before, vel, wrong_event, result["reward"], result["min_dist"])
    with pytest.raises(AssertionError):
        assert_reward_cases(config, before, vel, result["event"], result["reward"], result["min_dist"] + 0.01)
    with pytest.raises(AssertionError):  # an episode that ends where the reward cases say it goes on
        check_step(config, world, before, vel, dict(result, terminated=~result["terminated"]))
    with pytest.raises(AssertionError):  # faster than the robot's v_pref
        check_step(config, world, before, vel * 2.0, result)


def test_fuzz_steps_counts_no_violations_on_a_short_run():
    """The fuzz loop of benchmarks/fuzz_long.py, briefly: every batch checked, none violated."""
    summary = fuzz_steps(2_000, seed=0, worlds=8, horizon=20)
    assert summary["violations"] == 0, summary["first_violations"]
    assert summary["world_steps"] >= 2_000 and summary["batches"] >= 2_000 // (8 * 20)
    assert sum(summary["events"].values()) == summary["world_steps"]


def test_fuzz_steps_counts_a_broken_world_as_violations(monkeypatch):
    """A world whose rewards are off by a little every third step is caught in every batch."""
    original = CrowdWorld.step
    calls = []

    def off_by_a_little(self, *args, **kwargs):
        result = original(self, *args, **kwargs)
        calls.append(1)
        # every third step only: a batch must get some steps done for the run to progress
        return dict(result, reward=result["reward"] + 1e-3) if len(calls) % 3 == 0 else result

    monkeypatch.setattr(CrowdWorld, "step", off_by_a_little)
    summary = fuzz_steps(200, seed=0, worlds=4, horizon=5)
    assert summary["violations"] == summary["batches"] > 0
    assert summary["first_violations"] and {"config", "batch_seed", "error"} <= set(summary["first_violations"][0])


@pytest.mark.slow
def test_fuzz_long_million_steps():
    """The long variant: a million world steps over random settings (benchmarks/fuzz_long.py's part 1)."""
    summary = fuzz_steps(1_000_000, seed=0)
    assert summary["violations"] == 0, summary["first_violations"]
