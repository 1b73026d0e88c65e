"""The multi-robot PettingZoo env (crowd_sim.multi_agent) and its SB3 bridge (sb3_crowd.multi_agent)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

from crowd_sim.config import CrowdNavConfig
from crowd_sim.env import CrowdNavEnv
from crowd_sim.fields import HUMAN, ROBOT
from crowd_sim.multi_agent import CrowdNavParallelEnv, agent_config, parallel_env
from crowd_sim.multi_agent import env as aec_env
from crowd_sim.world import action_table

pytestmark = pytest.mark.filterwarnings("ignore:ignoring unknown reset option")

#: Heading h at top speed (index 1 + 5 h + 4): up (+y) and left (-x).
UP, LEFT, RIGHT, STOP = 1 + 5 * 4 + 4, 1 + 5 * 8 + 4, 1 + 5 * 0 + 4, 0


def run_episode(env, policy):
    """Step ``env`` to the end; returns each agent's final (event, reward, terminated, truncated, step)."""
    ends, step = {}, 0
    while env.agents:
        obs, rew, term, trunc, info = env.step({a: policy(a) for a in env.agents})
        step += 1
        for a in info:
            if term[a] or trunc[a]:
                ends[a] = (info[a]["event"], rew[a], term[a], trunc[a], step)
    return ends


# -- PettingZoo API -------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs",
    [
        dict(n_robots=3, human_num=5, robot_visible=True),
        dict(n_robots=2, human_num=3, all_learning=True),
        dict(n_robots=2, human_num=2, action_type="velocity", kinematics="unicycle"),
    ],
)
def test_parallel_api(kwargs):
    parallel_api_test(parallel_env(**kwargs), num_cycles=1000)


def test_parallel_seed():
    parallel_seed_test(lambda: parallel_env(n_robots=3, human_num=4, robot_visible=True), num_cycles=200)


def test_aec_env_api():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # PettingZoo's AEC test nags about Dict observations
        api_test(aec_env(n_robots=2, human_num=2), num_cycles=200)


def test_seeded_resets_repeat_and_unseeded_copies_differ():
    a, b = parallel_env(n_robots=3), parallel_env(n_robots=3)
    oa, _ = a.reset(seed=7)
    ob, _ = b.reset(seed=7)
    assert all(np.array_equal(oa[k]["humans"], ob[k]["humans"]) for k in oa)
    oc, _ = a.reset(seed=8)
    assert not np.array_equal(oa["robot_1"]["robot"], oc["robot_1"]["robot"])


# -- observation layout ---------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, slots",
    [
        (dict(n_robots=3, human_num=5), 7),
        (dict(n_robots=2, human_num=4, max_humans=6), 7),
        (dict(n_robots=1, human_num=5), 5),
        (dict(n_robots=2, human_num=3, all_learning=True), 4),
    ],
)
def test_observation_layout_equals_the_single_robot_env(kwargs, slots):
    env = parallel_env(**kwargs)
    single = CrowdNavEnv(human_num=slots)
    assert env.config.max_humans == slots
    assert CrowdNavEnv(config=env.config).observation_space == single.observation_space
    obs, _ = env.reset(seed=0)
    for agent in env.possible_agents:
        assert env.observation_space(agent) == single.observation_space
        assert env.action_space(agent) == single.action_space == spaces.Discrete(81)
        assert env.observation_space(agent).contains(obs[agent])
        assert {k: (v.shape, v.dtype) for k, v in obs[agent].items()} == {
            k: (s.shape, s.dtype) for k, s in single.observation_space.spaces.items()
        }


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(robot_visible=True, discomfort_penalty_factor=0.5),
        dict(scenario="square_crossing", randomize_attributes=True),
        dict(kinematics="unicycle"),
    ],
)
def test_one_robot_is_the_single_robot_env(kwargs):
    """Same generator, same actions: the same observations, rewards, flags and infos (the same
    world, placement and reward function). Only the final ``humans_next`` may differ in the
    visible setting: a finished robot leaves the world, so the humans no longer avoid it."""
    for seed in range(3):
        multi, single = parallel_env(n_robots=1, **kwargs), CrowdNavEnv(**kwargs)
        om, _ = multi.reset(seed=seed)
        os_, _ = single.reset(seed=seed)
        single.action_space.seed(seed)
        done = False
        while not done:
            a = single.action_space.sample()
            om, rm, tm, trm, im = multi.step({"robot_0": a})
            os_, rs, ts, trs, is_ = single.step(a)
            done = ts or trs
            for k in os_:
                if not (done and k == "humans_next"):
                    np.testing.assert_array_equal(om["robot_0"][k], os_[k])
            assert (rm["robot_0"], tm["robot_0"], trm["robot_0"], im["robot_0"]) == (rs, ts, trs, is_)
        assert multi.agents == []


def test_reference_test_case_places_the_papers_humans():
    env = parallel_env(n_robots=1)
    obs, infos = env.reset(options={"split": "test", "case": 0})
    np.testing.assert_allclose(obs["robot_0"]["humans"][0, :2], (-2.6626, -2.838), atol=1e-4)
    assert infos["robot_0"] == {"split": "test", "case": 0}


# -- robots see each other, humans see robots -----------------------------------------------
def test_robots_see_each_other_like_humans():
    env = parallel_env(n_robots=3, human_num=2)
    obs, _ = env.reset(seed=1)
    obs, *_ = env.step({"robot_0": UP, "robot_1": LEFT, "robot_2": STOP})
    w = env.world
    for i, agent in enumerate(env.possible_agents):
        o = obs[agent]
        np.testing.assert_array_equal(o["humans_mask"], [1, 1, 1, 1])
        np.testing.assert_allclose(o["humans"][:2], np.c_[w.human_pos, w.human_vel, w.human_radius], rtol=1e-6)
        others = [j for j in range(3) if j != i]
        expected = np.c_[w.robot_pos[others], w.robot_vel[others], w.robot_radius[others]]
        np.testing.assert_allclose(o["humans"][2:], expected, rtol=1e-6)
        # the other robots' next states: constant velocity (their next actions are not known yet)
        np.testing.assert_allclose(
            o["humans_next"][2:, HUMAN.pos], expected[:, HUMAN.pos] + expected[:, HUMAN.vel] * 0.25, rtol=1e-6
        )
        np.testing.assert_allclose(o["humans_next"][:2, HUMAN.vel], w.human_next_vel, rtol=1e-6)
    np.testing.assert_allclose(
        obs["robot_0"]["humans"][2, HUMAN.vel], action_table(env.config)[LEFT, 0] * np.array([-1, 0]), atol=1e-6
    )


def test_a_finished_robot_leaves_the_world():
    env = parallel_env(n_robots=2, human_num=0, circle_radius=4.0)
    obs, _ = env.reset(seed=0)
    while "robot_0" in env.agents:
        assert obs["robot_1"]["humans_mask"][-1] == 1  # robot_0 is seen while it is on its way
        obs, rew, term, trunc, info = env.step({a: UP if a == "robot_0" else STOP for a in env.agents})
    assert info["robot_0"]["event"] == "success" and term["robot_0"] and not trunc["robot_0"]
    assert rew["robot_0"] == 1.0 and env.agents == ["robot_1"]
    assert obs["robot_1"]["humans_mask"][-1] == 0  # gone from the step it finished on
    np.testing.assert_array_equal(obs["robot_1"]["humans"][-1], 0)
    _, _, _, _, info = env.step({"robot_1": STOP})
    assert info["robot_1"]["min_dist"] == np.inf  # and no obstacle any more


def test_robot_robot_collision_terminates_both():
    env = parallel_env(n_robots=2, human_num=0)
    env.reset(seed=0)
    env.world.robot_pos[:] = [(0.0, 0.0), (0.7, 0.0)]
    _, rew, term, trunc, info = env.step({"robot_0": RIGHT, "robot_1": LEFT})
    assert all(info[a]["event"] == "collision" and rew[a] == -0.25 and term[a] and not trunc[a] for a in rew)
    assert env.agents == []


def test_visible_humans_avoid_robots_invisible_ones_ignore_them():
    def human_paths(visible, action):
        env = parallel_env(n_robots=3, human_num=4, robot_visible=visible)
        env.reset(seed=3)
        paths = []
        for _ in range(12):
            env.step({a: action for a in env.agents})
            paths.append(env.world.human_pos.copy())
        return np.array(paths)

    np.testing.assert_array_equal(human_paths(False, STOP), human_paths(False, UP))
    assert not np.allclose(human_paths(True, STOP), human_paths(True, UP))


def test_humans_see_every_robot_in_the_visible_setting():
    env = parallel_env(n_robots=2, human_num=1, robot_visible=True)
    env.reset(seed=0)
    w = env.world
    w.human_pos[0], w.human_goal[0] = (0.0, 0.0), (4.0, 0.0)
    w.robot_pos[:] = [(50.0, 50.0), (1.0, 0.0)]  # robot_1 stands in the human's way
    w.compute_human_velocities()
    blocked = w.human_next_vel[0].copy()
    w.robot_active[1] = False  # a finished robot is no obstacle any more
    w.compute_human_velocities()
    np.testing.assert_allclose(w.human_next_vel[0], (1.0, 0.0), atol=1e-9)
    assert np.linalg.norm(blocked - (1.0, 0.0)) > 0.1


def test_timeouts_are_truncations():
    env = parallel_env(n_robots=3, human_num=0, time_limit=2.0)
    env.reset(seed=0)
    ends = run_episode(env, lambda a: STOP)
    assert ends == {a: ("timeout", 0.0, False, True, 5) for a in env.possible_agents}  # t >= 1.0 s


def test_all_learning_has_no_orca_humans():
    env = parallel_env(n_robots=2, human_num=3, all_learning=True)
    obs, _ = env.reset(seed=0)
    assert env.possible_agents == [f"robot_{i}" for i in range(5)]
    assert env.world.human_slots == 0 and env.config.max_humans == 4
    for agent in env.agents:
        np.testing.assert_array_equal(obs[agent]["humans_mask"], 1)
        assert obs[agent]["robot"][ROBOT.radius] == env.config.robot_radius
        assert obs[agent]["robot"][ROBOT.v_pref] == env.config.robot_v_pref
    start = np.linalg.norm(env.world.robot_pos[2:], axis=1)  # where the humans would start
    assert np.all(np.abs(start - 4.0) < 0.8)


def test_render_rgb_array():
    env = parallel_env(n_robots=2, human_num=2, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    env.close()


# -- clear errors ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, error",
    [
        (dict(n_robots=0), ValueError),
        (dict(n_robots="2"), TypeError),
        (dict(n_robots=True), TypeError),
        (dict(all_learning=1), TypeError),
        (dict(n_robots=1, human_num=0, all_learning=True), ValueError),
        (dict(n_robots=2, scenario="mixed"), ValueError),
        (dict(n_robots=2, bogus=1), TypeError),
        (dict(render_mode="human"), ValueError),
        (dict(human_num=-1), ValueError),
    ],
)
def test_bad_construction(kwargs, error):
    with pytest.raises(error):
        parallel_env(**kwargs)


def test_bad_steps():
    env = parallel_env(n_robots=2, human_num=1)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({"robot_0": 0, "robot_1": 0})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="no action"):
        env.step({"robot_0": 0})
    with pytest.raises(ValueError, match="unknown agent"):
        env.step({"robot_0": 0, "robot_1": 0, "robot_7": 0})
    with pytest.raises(ValueError, match="out of range"):
        env.step({"robot_0": 81, "robot_1": 0})
    with pytest.raises(TypeError):
        env.step([0, 0])
    with pytest.raises(KeyError):
        env.observation_space("human_0")
    with pytest.warns(UserWarning, match="unknown reset option"):
        env.reset(options={"nonsense": 1})
    with pytest.raises(ValueError, match="split"):
        env.reset(options={"split": "exam"})


def test_agent_config_is_the_single_robot_view():
    c = CrowdNavConfig(human_num=4, robot_visible=True)
    assert agent_config(c, 3) == c.replace(human_num=6, max_humans=6)
    assert agent_config(c, 1) == c
    assert agent_config(c, 2, all_learning=True).max_humans == 5
    assert isinstance(parallel_env(config=c, n_robots=2), CrowdNavParallelEnv)
    assert parallel_env(config=c, n_robots=2).world_config.human_num == 4


# -- SB3 through SuperSuit ------------------------------------------------------------------
@pytest.fixture
def supersuit():
    return pytest.importorskip("supersuit")


def test_black_death_pads_finished_agents():
    from sb3_crowd.multi_agent import black_death

    env = black_death(parallel_env(n_robots=2, human_num=0, time_limit=10.0))
    env.reset(seed=0)
    steps = 0
    while env.agents:
        obs, rew, term, trunc, info = env.step({"robot_0": UP, "robot_1": STOP})
        steps += 1
        assert set(obs) == {"robot_0", "robot_1"}
        if info["robot_0"].get("event") == "success":
            assert term["robot_0"] and rew["robot_0"] == 1.0
            assert env.agents == ["robot_0", "robot_1"]
        elif "black_death" in info["robot_0"]:
            assert rew["robot_0"] == 0.0 and term["robot_0"] and not trunc["robot_0"]
            assert all(np.all(v == 0) for v in obs["robot_0"].values())
    assert steps == 37 and trunc["robot_1"] and not term["robot_1"] and env.agents == []
    with pytest.raises(RuntimeError):
        env.step({})
    with pytest.raises(TypeError):
        black_death(CrowdNavEnv())


def test_sb3_vec_env_keeps_timeouts_as_truncations_in_the_replay_buffer(supersuit):
    from stable_baselines3.common.buffers import DictReplayBuffer

    from sb3_crowd.multi_agent import make_multi_robot_vec_env

    # robot_0 of each copy walks to its goal (success after 31 steps), robot_1 stands still
    # until the time limit (t >= 9 s: step 37).
    venv = make_multi_robot_vec_env(n_envs=2, seed=0, n_robots=2, human_num=0, time_limit=10.0)
    assert venv.num_envs == 4 and venv.get_attr("config")[0] == venv.config
    buffer = DictReplayBuffer(400, venv.observation_space, venv.action_space, n_envs=4, handle_timeout_termination=True)
    obs = venv.reset()
    actions = np.array([UP, STOP, UP, STOP])
    for step in range(1, 38):
        next_obs, rewards, dones, infos = venv.step(actions)
        real_next = {k: v.copy() for k, v in next_obs.items()}
        for i in np.flatnonzero(dones):
            for k in real_next:
                real_next[k][i] = infos[i]["terminal_observation"][k]
        buffer.add(obs, real_next, actions[:, None], rewards, dones, infos)
        if step == 31:  # success: a termination, and the slot pads from now on
            assert dones.tolist() == [True, False, True, False]
            assert not infos[0]["TimeLimit.truncated"] and infos[0]["is_success"]
            assert infos[0]["episode"] == {"r": 1.0, "l": 31, "t": infos[0]["episode"]["t"]}
            assert infos[0]["terminal_observation"]["robot"][1] == pytest.approx(3.75)
            assert np.all(next_obs["robot"][0] == 0) and np.all(next_obs["humans_mask"][0] == 0)
        elif 31 < step < 37:  # padding: one-step terminal transitions, no timeout, no episode
            assert dones[0] and not infos[0]["TimeLimit.truncated"] and "episode" not in infos[0]
            assert rewards[0] == 0.0
        elif step == 37:  # the time limit: truncation for robot_1, then the copies reset
            assert dones.all()
            assert infos[1]["TimeLimit.truncated"] and infos[3]["TimeLimit.truncated"]
            assert infos[1]["episode"]["l"] == 37 and not infos[1]["is_success"]
            assert infos[1]["terminal_observation"]["robot"][0] == pytest.approx(obs["robot"][1][0])
            np.testing.assert_allclose(next_obs["robot"][[0, 2], :2], [[0, -4], [0, -4]])  # new episodes
        else:
            assert not dones.any()
        obs = next_obs
    pos = buffer.pos
    timeouts, stored_dones = buffer.timeouts[:pos], buffer.dones[:pos]
    assert timeouts[36].tolist() == [False, True, False, True]
    assert timeouts.sum() == 2  # only the two timeouts; no collision, success or padding
    assert stored_dones[30].tolist() == [1, 0, 1, 0]
    # what the buffer's samples use as "done": done * (1 - timeout), so the timeouts bootstrap
    assert (stored_dones[36] * (1 - timeouts[36])).tolist() == [1.0, 0.0, 1.0, 0.0]


def test_sb3_vec_env_unwraps_supersuits_sb3_wrapper_and_rejects_others(supersuit):
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_crowd.multi_agent import SB3MultiAgentVecEnv, black_death

    par = black_death(parallel_env(n_robots=2, human_num=1, time_limit=2.0))
    ss_venv = supersuit.concat_vec_envs_v1(
        supersuit.pettingzoo_env_to_vec_env_v1(par), 1, base_class="stable_baselines3"
    )
    venv = SB3MultiAgentVecEnv(ss_venv)  # the config is found on the wrapped env
    assert venv.config == par.unwrapped.config
    venv.seed(0)
    venv.reset()
    for _ in range(5):
        _, _, dones, infos = venv.step(np.array([STOP, STOP]))
    assert dones.all() and all(i["TimeLimit.truncated"] for i in infos)
    with pytest.raises(TypeError, match="gymnasium-style"):
        SB3MultiAgentVecEnv(DummyVecEnv([lambda: CrowdNavEnv()]))


def test_dvl_and_ppo_train_a_shared_policy(supersuit):
    import torch as th
    from stable_baselines3 import PPO

    from sb3_crowd import DVL, SARLExtractor
    from sb3_crowd.multi_agent import evaluate_shared_policy, make_multi_robot_vec_env

    th.set_num_threads(1)
    venv = make_multi_robot_vec_env(n_envs=1, seed=0, n_robots=3, human_num=2, robot_visible=True, time_limit=6.0)
    dvl = DVL("SARLPolicy", venv, il_episodes=0, learning_starts=30, batch_size=32, seed=0).learn(240)
    assert dvl.num_timesteps == 240 and dvl.crowd_config == venv.config
    assert dvl.replay_buffer.timeouts[: dvl.replay_buffer.pos].any()  # 6 s episodes end in timeouts
    assert len(dvl.ep_info_buffer) > 0
    ppo = PPO(
        "MultiInputPolicy",
        venv,
        n_steps=32,
        batch_size=48,
        n_epochs=2,
        seed=0,
        policy_kwargs=dict(features_extractor_class=SARLExtractor),
    ).learn(240)
    assert ppo.num_timesteps >= 240
    # The shared policy runs on the multi-robot env and, unchanged, on the single-robot env.
    stats = evaluate_shared_policy(
        ppo, parallel_env(n_robots=3, human_num=2, robot_visible=True, time_limit=6.0), n_episodes=1, seed=0
    )
    assert stats["agent_episodes"] == 3
    assert stats["success_rate"] + stats["collision_rate"] + stats["timeout_rate"] == pytest.approx(1.0)
    single = CrowdNavEnv(config=venv.config)
    obs, _ = single.reset(seed=0)
    for model in (dvl, ppo):
        action, _ = model.predict(obs, deterministic=True)
        assert single.action_space.contains(int(action))
    with pytest.raises(ValueError):
        evaluate_shared_policy(ppo, parallel_env(n_robots=2), n_episodes=0)
