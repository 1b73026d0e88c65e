"""The compiled world step equals the numpy functions it replaces, bit for bit.

``CrowdWorld`` steps its worlds with one numba call (``crowd_sim.world._step_kernel``) when the
humans are the built-in ORCA model and there are no obstacles; the reward is also written once
in numpy (:func:`crowd_sim.world.step_reward`, which the lookahead of the DVL policies uses).
These tests run both on random states and demand equal arrays (``assert_array_equal``, not a
tolerance), and check the grid neighbour search of the ORCA kernel against RVO2's rule and
pyrvo at 200 humans.
"""

from __future__ import annotations

import numpy as np
import pytest

from crowd_sim.config import CrowdNavConfig
from crowd_sim.humans.orca import GRID_MIN_AGENTS, _orca_velocities_info, orca_velocities
from crowd_sim.scenarios import reference_rng, sample_humans
from crowd_sim.world import (
    COLLIDED_HUMAN,
    COLLIDED_NONE,
    EVENT_COLLISION,
    CrowdWorld,
    _reward_kernel,
    _step_settings,
    next_human_velocities,
    observation_dict,
    robot_vectors,
    step_outcome,
    step_reward,
)


def _random_states(rng, N, H):
    """Random reward inputs that hit every case: collisions, discomfort, success, timeouts."""
    robot_pos = rng.uniform(-2, 2, (N, 2))
    robot_vel = rng.uniform(-1, 1, (N, 2)) * (rng.random((N, 1)) < 0.9)  # some stand still
    goal = robot_pos + rng.uniform(-0.5, 0.5, (N, 2))
    human_pos = robot_pos[:, None] + rng.uniform(-1.5, 1.5, (N, H, 2))
    human_vel = rng.uniform(-1, 1, (N, H, 2))
    same = rng.random((N, H)) < 0.2  # moving with the robot: a zero-length relative segment
    human_vel[same] = np.broadcast_to(robot_vel[:, None], (N, H, 2))[same]
    return (
        rng.choice([0.0, 5.0, 23.75, 24.0, 30.0], N),
        robot_pos,
        robot_vel,
        goal,
        rng.uniform(0.2, 0.4, N),
        human_pos,
        human_vel,
        rng.uniform(0.2, 0.5, (N, H)),
        rng.random((N, H)) < 0.8,
    )


@pytest.mark.parametrize("factor", [0.0, 0.5])
def test_compiled_reward_equals_step_reward(factor):
    """The kernel's reward, event and d_min equal step_reward's on random states (the parity
    that keeps one source of truth for the reward)."""
    config = CrowdNavConfig(discomfort_penalty_factor=factor)
    rng = np.random.default_rng(0)
    seen = set()
    for H in (0, 1, 5, 12):
        N = 400
        args = _random_states(rng, N, H)
        want = step_reward(config, *args)
        out = (np.empty(N), np.empty(N, dtype=np.int64), np.empty(N))
        _reward_kernel(_step_settings(config), *args, out)
        for w, g in zip(want, out):
            np.testing.assert_array_equal(g, w)
        assert out[1].dtype == want[1].dtype
        seen |= set(out[1].tolist())
    assert seen == {0, 1, 2, 3, 4}  # every case was hit


def _numpy_step(world, robot_vel, robot_theta):
    """What CrowdWorld.step computed before it was compiled: the numpy functions, in order."""
    c = world.config
    check = world.human_vel if c.collision_check == "reference" else world.human_next_vel
    result = step_outcome(
        c,
        world.time,
        world.robot_pos,
        robot_vel,
        world.robot_goal,
        world.robot_radius,
        world.human_pos,
        check,
        world.human_radius,
        world.human_mask,
    )
    result["collision_with"] = np.where(result["event"] == EVENT_COLLISION, COLLIDED_HUMAN, COLLIDED_NONE)
    state = dict(
        robot_pos=world.robot_pos + robot_vel * c.time_step,
        robot_vel=np.array(robot_vel, dtype=np.float64),
        robot_theta=np.array(robot_theta, dtype=np.float64),
        human_pos=world.human_pos + world.human_next_vel * c.time_step,
        human_vel=world.human_next_vel.copy(),
        time=world.time + c.time_step,
    )
    B = world.n_worlds
    state["human_next_vel"] = next_human_velocities(
        world.human_model,
        c,
        state["robot_pos"][:, None],
        state["robot_vel"][:, None],
        world.robot_radius[:, None],
        np.ones((B, 1), bool),
        state["human_pos"],
        state["human_vel"],
        world.human_goal,
        world.human_radius,
        world.human_v_pref,
        world.human_mask,
    )
    result["time"] = state["time"].copy()
    result["paper_reward"] = result["reward"]  # no training reward options in these configs
    return result, state


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(),
        dict(robot_visible=True, discomfort_penalty_factor=0.5, randomize_attributes=True),
        dict(collision_check="exact", human_num=3, max_humans=6, kinematics="unicycle"),
        dict(scenario="square_crossing", human_num=40, square_width=20.0, circle_radius=6.0, robot_visible=True),
    ],
)
def test_compiled_step_equals_the_numpy_step(kwargs):
    """Every result, every new state array and the observation, over whole episodes of 6 worlds
    with random robot velocities (40 humans: the grid neighbour search is used)."""
    config = CrowdNavConfig(**kwargs)
    B = 6
    world = CrowdWorld(config, B)
    assert world._compiled
    world.reset_worlds(np.arange(B), [sample_humans(reference_rng("test", k), config) for k in range(B)])
    rng = np.random.default_rng(1)
    events = set()
    for _ in range(60):
        vel = rng.uniform(-0.5, 0.5, (B, 2)) + (0.0, 0.5)  # through the crowd, toward the goal
        theta = rng.uniform(0, 2 * np.pi, B)
        want, state = _numpy_step(world, vel, theta)
        got = world.step(vel, theta)
        assert sorted(got) == sorted(want)
        for k in want:
            np.testing.assert_array_equal(got[k], want[k], err_msg=k)
            assert got[k].dtype == want[k].dtype, k
        for k, v in state.items():
            np.testing.assert_array_equal(getattr(world, k), v, err_msg=k)
        events |= set(got["event"].tolist())
        for dtype in (np.float32, np.float64):
            obs = world.observation(dtype)
            ref = observation_dict(
                config,
                robot_vectors(world),
                world.human_pos,
                world.human_vel,
                world.human_radius,
                world.human_mask,
                world.human_next_vel if config.lookahead == "true" else world.human_vel,
                dtype,
            )
            assert sorted(obs) == sorted(ref)
            for k in ref:
                np.testing.assert_array_equal(obs[k], ref[k], err_msg=k)
                assert obs[k].dtype == ref[k].dtype
    assert EVENT_COLLISION in events and len(events) >= 3


def test_step_leaves_the_arrays_it_replaced_untouched():
    """As before, a step makes new state arrays: references taken earlier keep the old state."""
    config = CrowdNavConfig()
    world = CrowdWorld(config, 2)
    world.reset_worlds([0, 1], [sample_humans(reference_rng("val", k), config) for k in range(2)])
    before = {k: getattr(world, k) for k in ("robot_pos", "human_pos", "human_vel", "time")}
    copies = {k: v.copy() for k, v in before.items()}
    world.step(np.full((2, 2), 0.5), world.robot_theta)
    for k in before:
        np.testing.assert_array_equal(before[k], copies[k])
        assert getattr(world, k) is not before[k]


def test_numpy_path_for_obstacles_and_other_models():
    """Obstacles and other human models keep the numpy step."""
    from crowd_sim import ENV_IDS

    assert not CrowdWorld(CrowdNavConfig.from_kwargs(**ENV_IDS["CrowdNav/Corridor-v0"]))._compiled
    assert not CrowdWorld(CrowdNavConfig(human_model="social_force"))._compiled


def _reference_neighbors(pos, i, sees_row, nd, mn):
    """RVO2's rule: seen agents with dist^2 < nd^2, nearest first, ties by index."""
    d = ((pos - pos[i]) ** 2).sum(-1)
    cand = [int(j) for j in np.argsort(d, kind="stable") if j != i and sees_row[j] and d[j] < nd * nd]
    return cand[:mn]


@pytest.mark.parametrize("n", [GRID_MIN_AGENTS + 1, 90, 250])
def test_grid_neighbors_follow_rvo2_rule_with_ties(n):
    """The grid search keeps RVO2's lists: exact ties (integer positions), sees masks, cut-offs,
    collinear and clustered crowds."""
    rng = np.random.default_rng(n)
    ties = 0
    for s in range(12):
        kind = s % 4
        if kind == 0:
            pos = rng.integers(-6, 7, (n, 2)).astype(np.float64)
        elif kind == 1:
            pos = np.stack([rng.uniform(-20, 20, n), np.zeros(n)], -1)  # collinear
        elif kind == 2:
            pos = np.concatenate([rng.normal(0, 0.3, (n // 2, 2)), rng.uniform(-30, 30, (n - n // 2, 2))])
        else:
            pos = rng.uniform(-15, 15, (n, 2))
        sees = rng.random((n, n)) < 0.8
        mn = int(rng.integers(1, 12))
        nd = float(rng.choice([1.5, 4.0, 10.0, np.inf]))
        z = np.zeros((n, 2))
        _, info, nbr = _orca_velocities_info(
            pos, z, z, np.full(n, 0.2), np.ones(n), sees=sees, max_neighbors=mn, neighbor_dist=nd, return_neighbors=True
        )
        for i in range(n):
            ref = _reference_neighbors(pos, i, sees[i], nd, mn)
            got = [int(j) for j in nbr[i] if j >= 0]
            assert got == ref, (s, i)
            d = ((pos[got] - pos[i]) ** 2).sum(-1)
            ties += int((np.diff(d) == 0).sum())
    assert ties > 50


def test_matches_rvo2_at_200_humans():
    """A 200-human scene (grid search) against RVO2 itself: neighbour lists and velocities."""
    pyrvo = pytest.importorskip("pyrvo")
    rng = np.random.default_rng(5)
    n = 200
    f32 = lambda a: np.asarray(a, np.float32).astype(np.float64)  # noqa: E731  (pyrvo's precision)
    pos = f32(rng.uniform(-12, 12, (n, 2)))
    vel = f32(rng.uniform(-1, 1, (n, 2)))
    pref = f32(rng.uniform(-1.2, 1.2, (n, 2)))
    rad = f32(rng.uniform(0.25, 0.4, n))
    ms = f32(rng.uniform(0.8, 1.4, n))
    sim = pyrvo.RVOSimulator(0.25, 10.0, 10, 5.0, 5.0, 0.3, 1.0)
    for i in range(n):
        sim.add_agent(tuple(pos[i]), 10.0, 10, 5.0, 5.0, float(rad[i]), float(ms[i]), tuple(vel[i]))
        sim.set_agent_pref_velocity(i, tuple(pref[i]))
    sim.do_step()
    ref = np.array([[sim.get_agent_velocity(i).x, sim.get_agent_velocity(i).y] for i in range(n)])
    out, info, nbr = _orca_velocities_info(pos, vel, pref, rad, ms, return_neighbors=True)
    same = 0
    for i in range(n):
        ids = [sim.get_agent_agent_neighbor(i, k) for k in range(sim.get_agent_num_agent_neighbors(i))]
        same += ids == [int(j) for j in nbr[i] if j >= 0]
    assert same == n
    assert (np.abs(out - ref).max(-1) <= 1e-3).mean() >= 0.99
    np.testing.assert_array_equal(out, orca_velocities(pos, vel, pref, rad, ms))


_WORLD_ARRAYS = (
    "time",
    "robot_pos",
    "robot_vel",
    "robot_goal",
    "robot_theta",
    "robot_radius",
    "robot_v_pref",
    "human_pos",
    "human_vel",
    "human_next_vel",
    "human_goal",
    "human_radius",
    "human_v_pref",
    "human_mask",
)


def _assert_same_worlds(a, b):
    for k in _WORLD_ARRAYS:
        x, y = getattr(a, k), getattr(b, k)
        np.testing.assert_array_equal(x, y, err_msg=k)
        assert x.dtype == y.dtype, k


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(),
        dict(lookahead="linear", robot_visible=True, discomfort_penalty_factor=0.5, randomize_attributes=True),
        dict(collision_check="exact", human_num=3, max_humans=6, kinematics="unicycle"),
    ],
)
def test_step_and_observe_equals_step_then_observation(kwargs):
    """The fused compiled call (and, for one world, the scalar step of the single env) gives the
    results, new state and observation of step() then observation()."""
    config = CrowdNavConfig(**kwargs)
    for B in (1, 5):
        worlds = [CrowdWorld(config, B) for _ in range(3)]
        specs = [sample_humans(reference_rng("val", k), config) for k in range(B)]
        for w in worlds:
            w.reset_worlds(np.arange(B), specs)
        rng = np.random.default_rng(B)
        for _ in range(40):
            vel = rng.uniform(-0.5, 0.5, (B, 2)) + (0.0, 0.6)
            theta = rng.uniform(0, 2 * np.pi, B)
            want = worlds[0].step(vel, theta)
            want_obs = worlds[0].observation()
            got, obs = worlds[1].step_and_observe(vel, theta)
            assert list(got) == list(want)
            for k in want:
                np.testing.assert_array_equal(got[k], want[k], err_msg=k)
                assert got[k].dtype == want[k].dtype and got[k].shape == want[k].shape, k
            assert list(obs) == list(want_obs)
            for k in want_obs:
                np.testing.assert_array_equal(obs[k], want_obs[k], err_msg=k)
                assert obs[k].dtype == want_obs[k].dtype, k
            _assert_same_worlds(worlds[0], worlds[1])
            if B == 1 and worlds[2]._fast_one:
                scalars, one = worlds[2]._step_one(vel, theta)
                names = ("reward", "min_dist", "time", "event", "collision_with", "terminated", "truncated")
                assert scalars == tuple(want[k].item() for k in names)
                for k in want_obs:
                    np.testing.assert_array_equal(one[k], want_obs[k][0], err_msg=k)
                    assert one[k].dtype == want_obs[k].dtype and one[k].shape == want_obs[k].shape[1:], k
                _assert_same_worlds(worlds[0], worlds[2])
            else:
                worlds[2].step(vel, theta)


@pytest.mark.parametrize(
    "kwargs",
    [dict(), dict(max_humans=7, robot_visible=True, collision_check="exact"), dict(human_num=1, max_humans=1)],
)
def test_step_one_scratch_reuse_matches_fresh_steps(kwargs):
    """The single world's step keeps its scratch space in the state buffers it reuses: over
    episodes of different human counts, resets mid-episode, and another world (of other
    max_humans) stepping in between, its steps give what the batched (allocating) step gives."""
    config = CrowdNavConfig(**kwargs)
    other_config = CrowdNavConfig(human_num=2, max_humans=config.max_humans + 3)
    one, ref, other = CrowdWorld(config, 1), CrowdWorld(config, 1), CrowdWorld(other_config, 1)
    assert one._fast_one and other._fast_one
    other.reset_worlds([0], [sample_humans(reference_rng("val", 99), other_config)])
    names = ("reward", "min_dist", "time", "event", "collision_with", "terminated", "truncated")
    rng = np.random.default_rng(7)
    for episode in range(4):
        humans = 1 + episode % config.max_humans
        spec = sample_humans(reference_rng("val", episode), CrowdNavConfig(**{**kwargs, "human_num": humans}))
        for w in (one, ref):
            w.reset_worlds([0], [spec])
        _assert_same_worlds(one, ref)
        for _ in range(3 + 5 * episode):
            vel = rng.uniform(-0.5, 0.5, (1, 2)) + (0.0, 0.6)
            theta = rng.uniform(0, 2 * np.pi, 1)
            want = ref.step(vel, theta)
            want_obs = ref.observation()
            scalars, obs = one._step_one(vel, theta)
            other._step_one(vel, theta)
            assert scalars == tuple(want[k].item() for k in names)
            for k in want_obs:
                np.testing.assert_array_equal(obs[k], want_obs[k][0], err_msg=k)
            _assert_same_worlds(one, ref)
            if want["terminated"][0] or want["truncated"][0]:
                break


def test_compiled_reset_equals_the_per_world_reset():
    """reset_worlds in one compiled call sets what the per-world numpy assignments set (then the
    humans' next velocities): any number of humans, repeated and negative world indices, specs
    that broadcast, worlds that were mid-episode."""
    from crowd_sim.scenarios import HumanSpec

    config = CrowdNavConfig(human_num=4, max_humans=6, randomize_attributes=True, robot_visible=True)
    B, H = 5, config.max_humans
    fast, slow = CrowdWorld(config, B), CrowdWorld(config, B)
    assert fast._compiled
    slow._compiled = False  # the per-world loop and compute_human_velocities
    rng = np.random.default_rng(4)
    for w in (fast, slow):
        w.reset_worlds(np.arange(B), [sample_humans(np.random.default_rng(s), config) for s in range(B)])
    for _ in range(5):
        for w in (fast, slow):
            w.step(np.full((B, 2), 0.4), w.robot_theta)
    _assert_same_worlds(fast, slow)
    broadcast = 0
    for worlds in ([2], [0, 3], [4, 1, 4], [-1, 0], list(range(B))):
        specs = []
        for _ in worlds:
            k = int(rng.integers(0, H + 1))
            spec = HumanSpec(
                position=rng.uniform(-4, 4, (k, 2)),
                goal=rng.uniform(-4, 4, (k, 2)),
                radius=rng.uniform(0.2, 0.5, k),
                v_pref=rng.uniform(0.5, 1.5, k),
            )
            if k and rng.random() < 0.3:  # one value for every human, as numpy's assignment broadcasts it
                spec.position, spec.v_pref = spec.position[:1].copy(), np.array([1.1])
                broadcast += 1
            specs.append(spec)
        fast.reset_worlds(worlds, specs)
        slow.reset_worlds(worlds, specs)
        _assert_same_worlds(fast, slow)
        for w in (fast, slow):
            w.step(np.full((B, 2), 0.3), w.robot_theta)
        _assert_same_worlds(fast, slow)
    assert broadcast
    with pytest.raises(ValueError, match="max_humans"):
        fast.reset_worlds([0], [sample_humans(np.random.default_rng(0), config.replace(human_num=7, max_humans=7))])
    with pytest.raises(IndexError):
        fast.reset_worlds([B], [specs[0]])
