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
from sb3_crowd.models import load_model, parse_shipped_name, shipped_models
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
    for obs in variants(visited(model, ENV[parse_shipped_name(name)[1]])):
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


# -- the compiled lookahead -------------------------------------------------------------------
def random_lookahead(rng, b=6, h=5, config=None):
    """Observations around random robots: humans near and far (some touching, some padded, one
    observation with nobody), goals within reach of some actions, and every action's next state."""
    config = config or CrowdNavConfig()
    obs_space, act_space = make_spaces(config)
    policy = sb3_crowd.SARLPolicy(obs_space, act_space, lambda _: 1e-3, crowd_config=config).eval()
    robot = np.zeros((b, 9), np.float32)
    robot[:, 0:2] = rng.uniform(-2, 2, (b, 2))
    robot[:, 2:4] = rng.uniform(-1, 1, (b, 2))
    robot[:, 4], robot[:, 7] = 0.3, 1.0
    robot[:, 5:7] = robot[:, 0:2] + rng.uniform(-0.5, 0.5, (b, 2))
    robot[:, 8] = rng.uniform(-7, 7, b)
    humans = np.zeros((b, h, 5), np.float32)
    humans[..., 0:2] = robot[:, None, 0:2] + rng.uniform(-1.2, 1.2, (b, h, 2))
    humans[..., 2:4] = rng.uniform(-1, 1, (b, h, 2))
    humans[0, :, 2:4] = 0.0  # standing still: no segment
    humans[..., 4] = rng.uniform(0.2, 0.4, (b, h))
    mask = (rng.random((b, h)) < 0.8).astype(np.float32)
    mask[1] = 0.0
    humans *= mask[..., None]
    nxt = humans.copy()
    nxt[..., 0:2] += nxt[..., 2:4] * config.time_step
    obs = {"robot": robot, "humans": humans, "humans_next": nxt, "humans_mask": mask}
    return policy, {k: th.as_tensor(v) for k, v in obs.items()}


@contextlib.contextmanager
def torch_only(monkeypatch):
    """The lookahead without its compiled kernels (torch's and numpy's operations throughout)."""
    from sb3_crowd.dvl import policies

    with monkeypatch.context() as m:
        m.setattr(policies, "_compiled", lambda *tensors: False)
        yield


@pytest.mark.parametrize("kinematics", ["holonomic", "unicycle"])
def test_compiled_next_states_and_joint_states_equal_torch(kinematics, monkeypatch):
    rng = np.random.default_rng(3)
    policy, obs = random_lookahead(rng, config=CrowdNavConfig(kinematics=kinematics))
    holonomic = kinematics == "holonomic"
    with th.no_grad():
        vel, robot_next = policy.next_robot(obs["robot"])
        state, s = lookahead_joint_state(robot_next, obs["humans_next"], obs["humans_mask"], holonomic)
        with torch_only(monkeypatch):
            vel_t, robot_next_t = policy.next_robot(obs["robot"])
            state_t, s_t = lookahead_joint_state(robot_next_t, obs["humans_next"], obs["humans_mask"], holonomic)
    assert th.equal(vel, vel_t) and th.equal(robot_next, robot_next_t)
    assert th.equal(state, state_t) and th.equal(s, s_t)


@pytest.mark.parametrize("check", ["exact", "reference"])
@pytest.mark.parametrize("factor", [0.0, 0.5])
def test_compiled_rewards_equal_the_simulators(check, factor, monkeypatch):
    """The kernel's R(s, a) and terminal flags are those of crowd_sim.world.step_reward (float64,
    then float32) on states that reach collisions, successes and discomfort."""
    rng = np.random.default_rng(4)
    config = CrowdNavConfig(collision_check=check, discomfort_penalty_factor=factor)
    seen = set()
    for _ in range(5):
        policy, obs = random_lookahead(rng, b=40, config=config)
        obs["humans_next"][..., 2:4] += 0.3  # next velocities differ from the current ones
        with th.no_grad():
            vel, robot_next = policy.next_robot(obs["robot"])
            reward, terminal = policy._lookahead_rewards(obs, robot_next)
            want, event = policy._rewards(obs, vel)
        assert reward.dtype == th.float32 and th.equal(reward, want)
        assert th.equal(terminal, (event == 3) | (event == 2))
        seen |= set(np.unique(event.numpy()).tolist())
    assert {0, 1, 2, 3} <= seen, "the random states should reach every event but the timeout"


def test_attention_pool_equals_the_extractors():
    from sb3_crowd.dvl.policies import _attention_pool

    rng = np.random.default_rng(5)
    policy, obs = random_lookahead(rng)
    ex = policy.value_net.features_extractor
    state = th.as_tensor(rng.uniform(-2, 2, (12, 5, 13)), dtype=th.float32)
    present = th.as_tensor(rng.random((12, 5)) < 0.7)
    present[0] = False
    with th.no_grad():
        for everyone, mask in ((False, present), (True, th.ones_like(present))):
            got = _attention_pool(ex, state, mask, everyone)
            weights = ex.attention_weights
            assert th.equal(got, ex.pool(state, mask)) and th.equal(weights, ex.attention_weights)
