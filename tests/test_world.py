"""The world step: reward cases, segment d_min, collision-check variants, actions, human motion."""

from __future__ import annotations

import numpy as np
import pytest

import crowd_sim  # noqa: F401
from crowd_sim.config import CrowdNavConfig
from crowd_sim.env import CrowdNavEnv
from crowd_sim.scenarios import HumanSpec, reference_rng, sample_humans
from crowd_sim.world import (
    EVENT_COLLISION,
    EVENT_DISCOMFORT,
    EVENT_NAMES,
    EVENT_NONE,
    EVENT_SUCCESS,
    EVENT_TIMEOUT,
    CrowdWorld,
    action_table,
    action_velocities,
    segment_min_distance,
    step_reward,
)

CFG = CrowdNavConfig()
GOAL = (0.0, 4.0)


def reward_of(config=CFG, t=0.0, robot_pos=(0.0, 0.0), robot_vel=(0.0, 0.0), humans=(), goal=GOAL, robot_radius=0.3):
    """step_reward on one hand-built scene; humans: list of (px, py, vx, vy, radius)."""
    h = np.array(humans, dtype=np.float64).reshape(-1, 5)
    r, e, d = step_reward(
        config,
        np.array(t),
        np.array(robot_pos, float),
        np.array(robot_vel, float),
        np.array(goal, float),
        np.array(robot_radius, float),
        h[:, 0:2],
        h[:, 2:4],
        h[:, 4],
        np.ones(len(h), dtype=bool),
    )
    return float(r), EVENT_NAMES[int(e)], float(d)


# -- reward cases ---------------------------------------------------------------------------
def test_event_names_order():
    assert EVENT_NAMES[EVENT_NONE] == "none"
    assert EVENT_NAMES[EVENT_DISCOMFORT] == "discomfort"
    assert EVENT_NAMES[EVENT_SUCCESS] == "success"
    assert EVENT_NAMES[EVENT_COLLISION] == "collision"
    assert EVENT_NAMES[EVENT_TIMEOUT] == "timeout"


def test_timeout_wins_over_collision_at_24s():
    overlapping = [(0.3, 0.0, 0.0, 0.0, 0.3)]
    assert reward_of(t=24.0, humans=overlapping)[:2] == (0.0, "timeout")
    assert reward_of(t=30.0, humans=overlapping)[:2] == (0.0, "timeout")
    assert reward_of(t=23.75, humans=overlapping)[:2] == (-0.25, "collision")


def test_timeout_wins_over_success():
    assert reward_of(t=24.0, robot_pos=(0.0, 3.9))[:2] == (0.0, "timeout")
    assert reward_of(t=23.75, robot_pos=(0.0, 3.9))[:2] == (1.0, "success")


def test_timeout_uses_time_limit_minus_one():
    c = CrowdNavConfig(time_limit=10.0)
    assert reward_of(c, t=9.0)[1] == "timeout"
    assert reward_of(c, t=8.75)[1] == "none"


def test_collision_wins_over_reaching_the_goal():
    # the robot ends exactly on its goal, but a human stands there
    r, e, d = reward_of(robot_pos=(0.0, 3.8), robot_vel=(0.0, 0.8), humans=[(0.0, 4.2, 0, 0, 0.3)])
    assert (r, e) == (-0.25, "collision")
    assert d < 0


def test_collision_penalty_is_configurable():
    c = CrowdNavConfig(collision_penalty=-1.0)
    assert reward_of(c, humans=[(0.5, 0, 0, 0, 0.3)])[:2] == (-1.0, "collision")


def test_success_when_end_position_within_one_radius_of_goal():
    # end of step: (0, 3.75), 0.25 m from the goal
    assert reward_of(robot_pos=(0.0, 3.5), robot_vel=(0.0, 1.0))[:2] == (1.0, "success")
    # the *end* position counts: starting within the radius but leaving it is no success
    assert reward_of(robot_pos=(0.0, 3.8), robot_vel=(0.0, -1.0))[1] == "none"  # ends at 3.55
    # just outside one robot radius
    assert reward_of(robot_pos=(0.0, 3.69), robot_vel=(0.0, 0.0))[1] == "none"
    assert reward_of(robot_pos=(0.0, 3.71), robot_vel=(0.0, 0.0))[1] == "success"
    # the radius used is the robot's
    assert reward_of(robot_pos=(0.0, 3.55), robot_radius=0.5)[1] == "success"
    assert reward_of(robot_pos=(0.0, 3.55), robot_radius=0.3)[1] == "none"


def test_success_wins_over_discomfort():
    r, e, d = reward_of(robot_pos=(0.0, 3.9), humans=[(0.7, 3.9, 0, 0, 0.3)])
    assert 0 < d < 0.2
    assert (r, e) == (1.0, "success")


@pytest.mark.parametrize("gap", [0.01, 0.1, 0.19])
def test_discomfort_reward_formula(gap):
    r, e, d = reward_of(humans=[(0.6 + gap, 0.0, 0.0, 0.0, 0.3)])
    assert e == "discomfort"
    assert d == pytest.approx(gap, abs=1e-12)
    assert r == pytest.approx((gap - 0.2) * 0.5 * 0.25, abs=1e-12)


def test_discomfort_with_zero_factor_is_zero_but_still_discomfort():
    c = CrowdNavConfig(discomfort_penalty_factor=0.0)
    r, e, d = reward_of(c, humans=[(0.7, 0.0, 0.0, 0.0, 0.3)])
    assert (r, e) == (0.0, "discomfort")
    assert d == pytest.approx(0.1)


def test_discomfort_uses_the_closest_human_and_the_configured_distance():
    humans = [(0.75, 0.0, 0, 0, 0.3), (-0.65, 0.0, 0, 0, 0.3), (0.0, 3.0, 0, 0, 0.3)]
    r, e, d = reward_of(humans=humans)
    assert d == pytest.approx(0.05)
    assert r == pytest.approx((0.05 - 0.2) * 0.5 * 0.25)
    c = CrowdNavConfig(discomfort_dist=0.5, discomfort_penalty_factor=1.0)
    r, e, d = reward_of(c, humans=[(1.0, 0.0, 0, 0, 0.3)])
    assert e == "discomfort" and r == pytest.approx((0.4 - 0.5) * 1.0 * 0.25)


def test_nothing_happens_reward_zero():
    r, e, d = reward_of(humans=[(0.8 + 1e-9, 0.0, 0, 0, 0.3), (3.0, 3.0, -1, 0, 0.3)])
    assert (r, e) == (0.0, "none")
    assert d >= 0.2
    # no humans at all: d_min is inf
    r, e, d = reward_of(humans=[])
    assert (r, e, d) == (0.0, "none", float("inf"))


def test_padded_humans_are_ignored():
    h = np.array([[0.0, 0.0], [3.0, 0.0]])
    r, e, d = step_reward(
        CFG,
        np.array(0.0),
        np.zeros(2),
        np.zeros(2),
        np.array(GOAL),
        np.array(0.3),
        h,
        np.zeros((2, 2)),
        np.full(2, 0.3),
        np.array([False, True]),
    )
    assert EVENT_NAMES[int(e)] == "none" and float(d) == pytest.approx(2.4)


def test_segment_d_min_catches_a_human_passing_through_the_robot():
    # the human jumps from (-1.5, 0.1) to (1.5, 0.1) within the step: start and end boundary
    # distances are 0.9 m, but it passes right over the robot
    r, e, d = reward_of(humans=[(-1.5, 0.1, 12.0, 0.0, 0.3)])
    assert (r, e) == (-0.25, "collision")
    assert d == pytest.approx(0.1 - 0.6)
    # the robot's own motion counts too (relative motion)
    r, e, d = reward_of(robot_vel=(12.0, 0.0), humans=[(1.5, 0.1, 0.0, 0.0, 0.3)])
    assert (e, d) == ("collision", pytest.approx(-0.5))
    # both moving the same way: no relative motion, no collision
    r, e, d = reward_of(robot_vel=(12.0, 0.0), humans=[(-1.5, 0.1, 12.0, 0.0, 0.3)])
    assert e == "none" and d == pytest.approx(np.hypot(1.5, 0.1) - 0.6)


def test_segment_min_distance():
    np.testing.assert_allclose(segment_min_distance(np.array([3.0, 4.0]), np.zeros(2), 0.25), 5.0)
    np.testing.assert_allclose(segment_min_distance(np.array([-2.0, 1.0]), np.array([16.0, 0.0]), 0.25), 1.0)
    # closest point at the end of the segment
    np.testing.assert_allclose(segment_min_distance(np.array([-2.0, 1.0]), np.array([4.0, 0.0]), 0.25), np.hypot(1, 1))
    # moving away: closest at the start
    np.testing.assert_allclose(segment_min_distance(np.array([2.0, 0.0]), np.array([4.0, 0.0]), 0.25), 2.0)
    batch = segment_min_distance(np.zeros((3, 4, 2)) + [1.0, 0.0], np.zeros((3, 4, 2)), 0.25)
    assert batch.shape == (3, 4)


def _one_human_world(collision_check: str) -> CrowdWorld:
    c = CrowdNavConfig(human_num=1, collision_check=collision_check)
    w = CrowdWorld(c, 1)
    spec = HumanSpec(
        position=np.array([[1.0, 0.0]]), goal=np.array([[-3.0, 0.0]]), radius=np.array([0.3]), v_pref=np.array([1.0])
    )
    w.reset_worlds([0], [spec])
    w.robot_pos[0] = (0.0, 0.0)
    w.robot_goal[0] = (0.0, 4.0)
    return w


def test_reference_collision_check_uses_the_humans_old_velocities():
    # old velocity: at rest; applied velocity: 4 m/s toward the robot (reaches it in the step)
    for check, expected in [("reference", "none"), ("exact", "collision")]:
        w = _one_human_world(check)
        w.human_vel[0, 0] = (0.0, 0.0)
        w.human_next_vel[0, 0] = (-4.0, 0.0)
        out = w.step(np.zeros((1, 2)), w.robot_theta.copy())
        assert EVENT_NAMES[int(out["event"][0])] == expected, check
        # either way the human moves with its applied (ORCA) velocity
        np.testing.assert_allclose(w.human_pos[0, 0], (0.0, 0.0), atol=1e-12)
        np.testing.assert_allclose(w.human_vel[0, 0], (-4.0, 0.0))


def test_reference_collision_check_old_velocity_can_cause_a_collision():
    # old velocity toward the robot, applied velocity away: only "reference" sees a collision
    for check, expected in [("reference", "collision"), ("exact", "none")]:
        w = _one_human_world(check)
        w.human_vel[0, 0] = (-4.0, 0.0)
        w.human_next_vel[0, 0] = (1.0, 0.0)
        out = w.step(np.zeros((1, 2)), w.robot_theta.copy())
        assert EVENT_NAMES[int(out["event"][0])] == expected, check
        assert bool(out["terminated"][0]) == (expected == "collision")
        np.testing.assert_allclose(w.human_pos[0, 0], (1.25, 0.0))


def test_world_step_outputs():
    w = _one_human_world("reference")
    w.time[0] = 24.0
    out = w.step(np.zeros((1, 2)), w.robot_theta.copy())
    assert EVENT_NAMES[int(out["event"][0])] == "timeout"
    assert bool(out["truncated"][0]) and not bool(out["terminated"][0])
    assert out["time"][0] == 24.25
    w = _one_human_world("reference")
    w.robot_pos[0] = (0.0, 3.6)
    out = w.step(np.array([[0.0, 1.0]]), w.robot_theta.copy())
    assert EVENT_NAMES[int(out["event"][0])] == "success" and out["reward"][0] == 1.0
    assert bool(out["terminated"][0]) and not bool(out["truncated"][0])
    np.testing.assert_allclose(w.robot_pos[0], (0.0, 3.85))
    np.testing.assert_allclose(w.robot_vel[0], (0.0, 1.0))


# -- actions --------------------------------------------------------------------------------
def test_action_table_holonomic():
    t = action_table(CFG)
    assert t.shape == (81, 2)
    np.testing.assert_array_equal(t[0], (0.0, 0.0))
    speeds = [(np.exp(k / 5) - 1) / (np.e - 1) for k in range(1, 6)]
    assert speeds[-1] == pytest.approx(1.0)
    for h in range(16):
        for k in range(5):
            np.testing.assert_allclose(t[1 + 5 * h + k], (speeds[k], 2 * np.pi * h / 16), atol=1e-12)
    # world-frame velocities: index 25 = heading 4 (pi/2, toward the goal) at full speed
    vel, theta = action_velocities(CFG, t[25], np.array(1.234))
    np.testing.assert_allclose(vel, (0.0, 1.0), atol=1e-12)
    assert float(theta) == 1.234  # holonomic: heading unchanged
    vel, _ = action_velocities(CFG, t, np.array(0.0))
    np.testing.assert_allclose(np.linalg.norm(vel, axis=1), t[:, 0], atol=1e-12)


def test_action_table_scales_with_v_pref():
    t = action_table(CrowdNavConfig(robot_v_pref=2.0))
    np.testing.assert_allclose(t[1:6, 0], [2 * (np.exp(k / 5) - 1) / (np.e - 1) for k in range(1, 6)])


def test_action_table_unicycle():
    c = CrowdNavConfig(kinematics="unicycle")
    t = action_table(c)
    assert t.shape == (81, 2)
    np.testing.assert_array_equal(t[0], (0.0, 0.0))
    rot = t[1:, 1].reshape(16, 5)
    assert np.all(rot == rot[:, :1])
    np.testing.assert_allclose(rot[:, 0], np.linspace(-np.pi / 4, np.pi / 4, 16))
    assert rot.min() == pytest.approx(-np.pi / 4) and rot.max() == pytest.approx(np.pi / 4)
    # unicycle: turn by the rotation first, then move along the new heading
    vel, theta = action_velocities(c, t[80], np.array(np.pi / 2))
    assert float(theta) == pytest.approx(np.pi / 2 + np.pi / 4)
    np.testing.assert_allclose(vel, (np.cos(3 * np.pi / 4), np.sin(3 * np.pi / 4)), atol=1e-12)


# -- human motion ---------------------------------------------------------------------------
def _run(env, actions, case):
    obs, _ = env.reset(options={"split": "test", "case": case})
    traj, rewards, events = [obs], [], []
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        traj.append(obs)
        rewards.append(r)
        events.append(info["event"])
        if term or trunc:
            break
    return traj, rewards, events


@pytest.mark.parametrize("visible", [False, True])
def test_humans_next_is_the_true_next_state(visible):
    env = CrowdNavEnv(robot_visible=visible)
    rng = np.random.default_rng(0)
    n_checked = 0
    for case in range(4):
        traj, _, _ = _run(env, rng.integers(0, 81, size=100), case)
        for now, nxt in zip(traj[:-1], traj[1:]):
            np.testing.assert_array_equal(now["humans_next"], nxt["humans"])
            n_checked += 1
    assert n_checked > 20


def test_linear_lookahead_is_constant_velocity():
    env = CrowdNavEnv(lookahead="linear")
    traj, _, _ = _run(env, [25] * 30, 0)
    moving = 0
    for obs in traj:
        h, hn = obs["humans"].astype(np.float64), obs["humans_next"].astype(np.float64)
        np.testing.assert_allclose(hn[:, 0:2], h[:, 0:2] + h[:, 2:4] * 0.25, atol=1e-5)
        np.testing.assert_allclose(hn[:, 2:5], h[:, 2:5], atol=1e-6)
        moving += np.any(h[:, 2:4] != 0)
    assert moving > 10
    # and it differs from the true lookahead (the ORCA velocities change)
    true_env = CrowdNavEnv(lookahead="true")
    traj_true, _, _ = _run(true_env, [25] * 30, 0)
    assert any(not np.allclose(a["humans_next"], b["humans_next"]) for a, b in zip(traj, traj_true))
    # the humans themselves move the same way whatever the lookahead
    for a, b in zip(traj, traj_true):
        np.testing.assert_array_equal(a["humans"], b["humans"])


def _two_worlds(visible):
    c = CrowdNavConfig(robot_visible=visible)
    w = CrowdWorld(c, 2)
    spec = sample_humans(reference_rng("test", 0), c)
    w.reset_worlds([0, 1], [spec, spec])
    return w


def test_invisible_robot_does_not_influence_humans():
    w = _two_worlds(visible=False)
    rng = np.random.default_rng(1)
    table = action_table(w.config)
    for _ in range(60):
        vel0 = np.zeros(2)
        vel1 = np.array(action_velocities(w.config, table[rng.integers(81)], np.array(0.0))[0])
        w.step(np.stack([vel0, vel1]), w.robot_theta.copy())
        np.testing.assert_array_equal(w.human_pos[0], w.human_pos[1])
        np.testing.assert_array_equal(w.human_next_vel[0], w.human_next_vel[1])
    assert not np.allclose(w.robot_pos[0], w.robot_pos[1])


def test_invisible_robot_env_level_different_actions_same_humans():
    env_a, env_b = CrowdNavEnv(), CrowdNavEnv()
    rng = np.random.default_rng(5)
    ta, _, _ = _run(env_a, [0] * 100, 3)
    tb, _, _ = _run(env_b, rng.integers(0, 81, size=100), 3)
    n = min(len(ta), len(tb))
    assert n > 5
    for a, b in zip(ta[:n], tb[:n]):
        np.testing.assert_array_equal(a["humans"], b["humans"])
        np.testing.assert_array_equal(a["humans_next"], b["humans_next"])


def test_visible_robot_influences_humans_but_not_within_the_same_step():
    w = _two_worlds(visible=True)
    stop, go = np.zeros(2), np.array([0.0, 1.0])
    # step 1: humans apply velocities computed before the robot acted -> identical
    w.step(np.stack([stop, go]), w.robot_theta.copy())
    np.testing.assert_array_equal(w.human_pos[0], w.human_pos[1])
    differed = False
    for _ in range(40):
        w.step(np.stack([stop, go]), w.robot_theta.copy())
        differed |= not np.allclose(w.human_pos[0], w.human_pos[1], atol=1e-6)
    assert differed


def test_humans_keep_running_after_reaching_goal_and_stand_there():
    w = CrowdWorld(CFG, 1)
    w.reset_worlds([0], [sample_humans(reference_rng("test", 0), CFG)])
    for _ in range(120):
        w.step(np.zeros((1, 2)) + [[10.0, 0.0]], w.robot_theta.copy())  # robot far away quickly
    np.testing.assert_allclose(w.human_pos[0], w.human_goal[0], atol=0.05)
    assert np.all(np.linalg.norm(w.human_vel[0], axis=1) < 0.05)


@pytest.mark.parametrize("visible", [False, True])
def test_padding_does_not_change_the_episode(visible):
    small = CrowdNavEnv(human_num=3, max_humans=3, robot_visible=visible)
    big = CrowdNavEnv(human_num=3, max_humans=6, robot_visible=visible)
    rng = np.random.default_rng(2)
    for case in range(4):
        actions = np.where(rng.random(100) < 0.6, 25, rng.integers(0, 81, size=100))
        ts, rs, es = _run(small, actions, case)
        tb, rb, eb = _run(big, actions, case)
        assert rs == rb and es == eb
        for a, b in zip(ts, tb):
            np.testing.assert_array_equal(a["robot"], b["robot"])
            np.testing.assert_array_equal(a["humans"], b["humans"][:3])
            np.testing.assert_array_equal(a["humans_next"], b["humans_next"][:3])
            np.testing.assert_array_equal(b["humans"][3:], 0.0)
            np.testing.assert_array_equal(b["humans_mask"], [1, 1, 1, 0, 0, 0])


def test_env_discomfort_rewards_follow_the_formula():
    env = CrowdNavEnv(robot_visible=True)  # factor 0.5 by default
    seen = 0
    for case in range(6):
        env.reset(options={"split": "test", "case": case})
        done = False
        while not done:
            _, r, term, trunc, info = env.step(25)
            done = term or trunc
            if info["event"] == "discomfort":
                seen += 1
                assert 0 <= info["min_dist"] < 0.2
                assert r == pytest.approx((info["min_dist"] - 0.2) * 0.5 * 0.25, abs=1e-12)
            elif info["event"] == "none":
                assert r == 0.0 and info["min_dist"] >= 0.2
    assert seen > 0


# -- the humans' ORCA inputs (what each human sees), against a per-human reference computation --
def _reference_human_velocities(world, w=0):
    """Each human's ORCA velocity as the authors' code computes it: its own RVO simulation with
    itself and every agent it sees, every radius r + 0.01 + safety_space, max speed its v_pref."""
    from crowd_sim.humans.orca import orca_velocities, preferred_velocities

    c = world.config
    s = c.human_safety_space
    present = np.flatnonzero(world.human_mask[w])
    out = np.zeros((len(present), 2))
    for row, i in enumerate(present):
        others = [j for j in present if j != i]
        pos = [world.human_pos[w, i]] + [world.human_pos[w, j] for j in others]
        vel = [world.human_vel[w, i]] + [world.human_vel[w, j] for j in others]
        rad = [world.human_radius[w, i]] + [world.human_radius[w, j] for j in others]
        if c.robot_visible:
            pos.append(world.robot_pos[w])
            vel.append(world.robot_vel[w])
            rad.append(world.robot_radius[w])
        n = len(pos)
        pref = np.zeros((n, 2))
        pref[0] = preferred_velocities(world.human_pos[w, i], world.human_goal[w, i])
        speeds = np.zeros(n)
        speeds[0] = world.human_v_pref[w, i]
        sees = np.zeros((n, n), dtype=bool)
        sees[0, 1:] = True
        v = orca_velocities(
            np.array(pos),
            np.array(vel),
            pref,
            np.array(rad) + 0.01 + s,
            speeds,
            time_horizon=c.orca_time_horizon,
            dt=c.time_step,
            neighbor_dist=c.orca_neighbor_dist,
            max_neighbors=c.orca_max_neighbors,
            sees=sees,
        )
        out[row] = v[0]
    return out


@pytest.mark.parametrize("visible", [False, True])
def test_human_orca_velocities_match_a_per_human_computation(visible):
    c = CrowdNavConfig(robot_visible=visible, randomize_attributes=True)
    w = CrowdWorld(c, 1)
    w.reset_worlds([0], [sample_humans(reference_rng("test", 7), c)])
    for step in range(30):
        np.testing.assert_allclose(w.human_next_vel[0], _reference_human_velocities(w), atol=1e-12)
        w.step(np.array([[0.3 * np.sin(step), 0.8]]), w.robot_theta.copy())


def _safety_scene():
    c = CrowdNavConfig(human_num=2, robot_visible=True, human_safety_space=0.2)
    w = CrowdWorld(c, 1)
    # human 0 walks straight at the robot (0, -4); human 1 is far from everyone
    spec = HumanSpec(
        position=np.array([[0.3, -2.0], [3.0, 2.0]]),
        goal=np.array([[0.3, -8.0], [-3.0, 2.0]]),
        radius=np.array([0.3, 0.3]),
        v_pref=np.array([1.0, 1.0]),
    )
    w.reset_worlds([0], [spec])
    return w


def test_human_safety_space_enlarges_the_robot_too():
    w = _safety_scene()
    np.testing.assert_allclose(w.human_next_vel[0], _reference_human_velocities(w), atol=1e-12)


# -- the observation is built from the named layouts of crowd_sim.fields --------------------------
def test_observation_columns_follow_the_field_layouts():
    from crowd_sim import world as world_mod
    from crowd_sim.fields import HUMAN, ROBOT

    assert world_mod.ROBOT_FIELDS == ROBOT.fields and world_mod.HUMAN_FIELDS == HUMAN.fields
    c = CrowdNavConfig(human_num=3, max_humans=4, randomize_attributes=True)
    w = CrowdWorld(c, 2)
    w.reset_worlds([0, 1], [sample_humans(reference_rng("test", k), c) for k in range(2)])
    w.step(np.array([[0.2, 0.5], [-0.1, 0.3]]), np.array([0.1, 0.2]))
    obs = w.observation(dtype=np.float64)
    assert obs["robot"].shape == (2, len(ROBOT)) and obs["humans"].shape == (2, 4, len(HUMAN))
    for name in ("pos", "vel", "goal", "radius", "v_pref", "theta"):
        np.testing.assert_array_equal(obs["robot"][:, getattr(ROBOT, name)], getattr(w, "robot_" + name))
    m = w.human_mask
    for name in ("pos", "vel", "radius"):
        np.testing.assert_array_equal(obs["humans"][..., getattr(HUMAN, name)][m], getattr(w, "human_" + name)[m])
    np.testing.assert_array_equal(obs["humans"][~m], 0.0)
    next_pos = w.human_pos + w.human_next_vel * c.time_step
    np.testing.assert_array_equal(obs["humans_next"][..., HUMAN.pos][m], next_pos[m])
    np.testing.assert_array_equal(obs["humans_next"][..., HUMAN.vel][m], w.human_next_vel[m])


def test_pack_needs_every_field_once():
    from crowd_sim.fields import HUMAN
    from crowd_sim.world import pack

    out = pack(HUMAN, pos=np.ones((3, 2)), vel=np.zeros((3, 2)), radius=np.full(3, 0.3))
    np.testing.assert_array_equal(out, [[1, 1, 0, 0, 0.3]] * 3)
    with pytest.raises(ValueError, match=r"missing \['radius'\]"):
        pack(HUMAN, pos=np.ones((3, 2)), vel=np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"given twice \['px'\]"):
        pack(HUMAN, pos=np.ones((3, 2)), px=np.ones(3), vel=np.zeros((3, 2)), radius=np.full(3, 0.3))
