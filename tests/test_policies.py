"""LSTM-RL and CADRL: shape contracts, padding and ordering invariances, maximin."""

import numpy as np
import pytest
import torch as th

from crowd_sim.env import CrowdNavEnv
from sb3_crowd import DVL
from sb3_crowd.extractors import CADRLExtractor, LSTMRLExtractor
from sb3_crowd.state import JOINT_STATE, observation_joint_state
from sb3_crowd.vec_env import make_crowd_vec_env


def batch(obs):
    return {k: th.as_tensor(v)[None] for k, v in obs.items()}


def scene(max_humans=5, case=2):
    env = CrowdNavEnv(human_num=5, max_humans=max_humans)
    obs, _ = env.reset(options={"split": "test", "case": case})
    for _ in range(8):  # let the humans move so velocities are not zero
        obs, *_ = env.step(0)
    return env, obs


def test_lstm_rl_padding_and_slot_order_change_nothing():
    env5, o5 = scene(5)
    env8, o8 = scene(8)
    th.manual_seed(0)
    ext = LSTMRLExtractor(env5.observation_space)
    ext8 = LSTMRLExtractor(env8.observation_space)
    ext8.load_state_dict(ext.state_dict())
    f5 = ext(batch(o5))
    assert f5.shape == (1, 56)
    th.testing.assert_close(f5, ext8(batch(o8)), rtol=1e-5, atol=1e-6)
    perm = np.array([3, 0, 4, 1, 2])  # shuffle the human slots: the distance sort undoes it
    shuffled = dict(o5, humans=o5["humans"][perm], humans_next=o5["humans_next"][perm])
    th.testing.assert_close(f5, ext(batch(shuffled)), rtol=1e-5, atol=1e-6)


def test_lstm_rl_reads_humans_farthest_first():
    env, obs = scene(5)
    th.manual_seed(1)
    ext = LSTMRLExtractor(env.observation_space)
    b = batch(obs)
    state = observation_joint_state(b, holonomic=True)[0]
    order = th.argsort(state[:, JOINT_STATE.d_i], descending=True)
    _, (h_n, _) = ext.lstm(state[order][None])
    th.testing.assert_close(ext(b)[0, 6:], h_n[0, 0])
    _, (h_wrong, _) = ext.lstm(state[order.flip(0)][None])
    assert not th.allclose(h_wrong[0, 0], h_n[0, 0])


def test_cadrl_maximin_on_a_hand_built_scene():
    env = make_crowd_vec_env("CrowdNav/CircleCrossing-v0", n_envs=1, human_num=1, max_humans=5)
    model = DVL("CADRLPolicy", env, il_episodes=0, seed=0)
    robot = np.array([[0.0, -4.0, 0.0, 0.0, 0.3, 0.0, 4.0, 1.0, np.pi / 2]], dtype=np.float32)
    humans = np.zeros((1, 5, 5), dtype=np.float32)
    humans[0, :3] = [[1.0, -2.0, 0.0, 0.5, 0.3], [-2.0, 0.0, 1.0, 0.0, 0.3], [0.0, 2.0, 0.0, -1.0, 0.3]]
    mask = np.array([[1, 1, 1, 0, 0]], dtype=np.float32)
    obs = {"robot": robot, "humans": humans, "humans_mask": mask, "humans_next": humans}
    ot = model.policy.obs_to_tensor(obs)[0]
    with th.no_grad():
        value = model.policy.value(ot)
        pairwise = []
        for i in range(3):  # the same network on each human alone
            single = {k: v.clone() for k, v in ot.items()}
            single["humans_mask"] = th.zeros_like(single["humans_mask"])
            single["humans_mask"][0, i] = 1.0
            pairwise.append(model.policy.value(single))
    th.testing.assert_close(value, th.stack(pairwise).min(dim=0).values)
    assert CADRLExtractor(env.observation_space)(ot).shape == (1, 13)


@pytest.mark.parametrize("policy", ["LSTMRLPolicy", "CADRLPolicy", "LMSARLPolicy"])
def test_policy_learns_saves_and_loads(policy, tmp_path):
    env = make_crowd_vec_env("CrowdNav/CircleCrossing-v0", n_envs=4, seed=0)
    model = DVL(policy, env, il_episodes=10, il_epochs=1, batch_size=16, seed=0)
    model.learn(64)
    model.save(tmp_path / "m.zip")
    loaded = DVL.load(tmp_path / "m.zip")
    obs = env.reset()
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
