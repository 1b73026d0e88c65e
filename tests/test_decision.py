"""The value policies' decision path: the lookahead without per-action copies gives, value for
value, the Q values of the generic path (the value network's forward on the observation repeated
for every action), for every shipped model and for unicycle policies; ``predict``'s direct
conversion gives SB3's results; onnxruntime's session options are checked."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest
import torch as th

import sb3_crowd
from crowd_sim.config import CrowdNavConfig
from crowd_sim.env import CrowdNavVectorEnv, env_config, make_spaces
from sb3_crowd.dvl.policies import lookahead_joint_state
from sb3_crowd.models import load_model, shipped_models
from sb3_crowd.state import joint_state, self_state

ENV = {"invisible": "CrowdNav/CircleCrossing-v0", "visible": "CrowdNav/CircleCrossingVisible-v0"}


@contextlib.contextmanager
def generic(policy):
    """``policy`` evaluating the expanded next observations with the network's forward."""
    policy.value_net.lookahead_values = lambda *args: None
    try:
        yield
    finally:
        del policy.value_net.lookahead_values


def visited(model, env, cases=8, steps=10):
    venv = CrowdNavVectorEnv(num_envs=cases, config=env_config(env), autoreset=False)
    obs, _ = venv.reset(options={"split": "test", "cases": np.arange(cases)})
    seen = []
    for _ in range(steps):
        seen.append(obs)
        actions, _ = model.predict(obs, deterministic=True)
        obs, *_ = venv.step(actions)
    return {k: np.concatenate([o[k] for o in seen]) for k in seen[0]}


def variants(obs):
    """The observations, with two humans absent, and with nobody at all."""
    fewer = {k: v.copy() for k, v in obs.items()}
    for key in ("humans", "humans_next", "humans_mask"):
        fewer[key][:, 3:] = 0.0
    nobody = {k: v.copy() for k, v in obs.items()}
    for key in ("humans", "humans_next", "humans_mask"):
        nobody[key][:] = 0.0
    return [obs, fewer, nobody]


def q_both(policy, obs):
    tensors = {k: th.as_tensor(v) for k, v in obs.items()}
    with th.no_grad():
        fast = policy.q_values(tensors)
        with generic(policy):
            slow = policy.q_values(tensors)
    return fast, slow


def test_lookahead_joint_state_is_joint_state_of_the_copies():
    rng = np.random.default_rng(0)
    b, a, h = 3, 81, 4
    robot = th.as_tensor(rng.uniform(-4, 4, (b, a, 9)), dtype=th.float32)
    humans = th.as_tensor(rng.uniform(-4, 4, (b, h, 5)), dtype=th.float32)
    mask = th.as_tensor(rng.random((b, h)) < 0.7, dtype=th.float32)
    for holonomic in (True, False):
        state, s = lookahead_joint_state(robot, humans, mask, holonomic)
        flat = robot.reshape(b * a, 9)
        copies = humans[:, None].expand(b, a, h, 5).reshape(b * a, h, 5)
        want = joint_state(flat, copies, mask[:, None].expand(b, a, h).reshape(b * a, h), holonomic)
        assert th.equal(state, want)
        assert th.equal(s, self_state(flat, holonomic))


@pytest.mark.parametrize("name", shipped_models())
def test_decision_path_equals_the_generic_path_exactly(name, one_thread):
    """Every shipped model: the same Q values to the last bit (so the same actions), also with
    absent humans and an empty crowd."""
    model = load_model(name)
    model.policy.set_training_mode(False)
    for obs in variants(visited(model, ENV[name.rsplit("-", 1)[1]])):
        fast, slow = q_both(model.policy, obs)
        assert th.equal(fast, slow), f"{name}: max |dQ| {float((fast - slow).abs().max())}"


@pytest.mark.parametrize("policy", ["SARLPolicy", "LMSARLPolicy", "LSTMRLPolicy", "CADRLPolicy"])
def test_decision_path_unicycle(policy):
    config = CrowdNavConfig(kinematics="unicycle")
    obs_space, act_space = make_spaces(config)
    th.manual_seed(0)
    pol = getattr(sb3_crowd, policy)(obs_space, act_space, lambda _: 1e-3, crowd_config=config).eval()
    venv = CrowdNavVectorEnv(num_envs=4, config=config, autoreset=False)
    obs, _ = venv.reset(options={"split": "test", "cases": np.arange(4)})
    rng = np.random.default_rng(1)
    for _ in range(3):
        obs["robot"][:, 8] = rng.uniform(-7, 7, 4)  # any heading
        fast, slow = q_both(pol, obs)
        assert th.equal(fast, slow)
        obs, *_ = venv.step(rng.integers(0, 81, 4))


def test_predict_matches_sb3_conversion():
    """One observation and a batch: the direct conversion gives SB3's actions, shapes and dtypes;
    an observation of the wrong shape still gets SB3's error."""
    from stable_baselines3.common.policies import BasePolicy

    model = load_model("sarl-invisible")
    obs = visited(model, ENV["invisible"], cases=4, steps=2)
    for sample in ({k: v[0] for k, v in obs.items()}, obs):
        got, _ = model.predict(sample, deterministic=True)
        want, _ = BasePolicy.predict(model.policy, sample, deterministic=True)
        assert got.shape == want.shape and got.dtype == want.dtype
        np.testing.assert_array_equal(got, want)
    bad = {k: v[0] for k, v in obs.items()}
    bad["robot"] = bad["robot"][:5]
    with pytest.raises(ValueError):
        model.predict(bad, deterministic=True)


def test_session_options_threads_checked():
    pytest.importorskip("onnxruntime")
    from sb3_crowd.deploy import session_options

    assert session_options(1).intra_op_num_threads == 1
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="threads"):
            session_options(bad)


@pytest.fixture
def one_thread():
    threads = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(threads)
