"""Standard SB3 algorithms with the crowd extractors.

Already covered elsewhere: PPO and DQN learn a few steps with ``SARLExtractor`` on the gym env id
(tests/test_dvl.py) and run ``zoo_configs/ppo.yml``/``dqn.yml`` through rl-zoo3 (tests/test_zoo.py).
Here: A2C too, the LSTM-RL extractor, the batched ``make_crowd_vec_env``, gradients reaching the
extractor, save/load giving the same actions and the same evaluated episodes, ``evaluate()`` on the
reference cases, and SAC and PPO on ``action_type="velocity"``. Training them under a time budget
(``sb3_crowd.budget.train_sb3``) is tests/test_budget.py's.
"""

import numpy as np
import pytest
import stable_baselines3 as sb3
import torch as th

from sb3_crowd.evaluation import evaluate
from sb3_crowd.extractors import LSTMRLExtractor, SARLExtractor
from sb3_crowd.vec_env import make_crowd_vec_env

ENV_ID = "CrowdNav/CircleCrossing-v0"

#: A few hundred steps' worth of each algorithm (updates happen within them).
TINY = {
    "A2C": dict(n_steps=8),
    "PPO": dict(n_steps=32, batch_size=64, n_epochs=2),
    "DQN": dict(learning_starts=64, batch_size=32, train_freq=1, target_update_interval=50, buffer_size=2000),
    "SAC": dict(learning_starts=64, batch_size=32, buffer_size=2000),
}


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def extractors_of(model):
    """The crowd features extractor(s) of an SB3 policy (actor and critic ones for SAC)."""
    policy = model.policy
    if hasattr(policy, "q_net"):  # DQN
        return [policy.q_net.features_extractor]
    if hasattr(policy, "actor"):  # SAC: the actor's and the critic's own
        return [policy.actor.features_extractor, policy.critic.features_extractor]
    return [policy.features_extractor]


def snapshot(modules):
    return [{k: v.clone() for k, v in m.state_dict().items()} for m in modules]


def changed(before, modules):
    return all(any(not th.equal(b[k], v) for k, v in m.state_dict().items()) for b, m in zip(before, modules))


def rollout_obs(env, steps=6, seed=0):
    """A batch of observations from a few random steps (humans moving, varied states)."""
    rng = np.random.default_rng(seed)
    obs = env.reset()
    batches = [obs]
    for _ in range(steps):
        if hasattr(env.action_space, "n"):
            actions = rng.integers(0, env.action_space.n, size=env.num_envs)
        else:
            actions = rng.uniform(-1, 1, size=(env.num_envs,) + env.action_space.shape).astype(np.float32)
        obs, *_ = env.step(actions)
        batches.append(obs)
    return {k: np.concatenate([b[k] for b in batches]) for k in obs}


def check_round_trip(model, cls, tmp_path, env, extractor_class, **eval_kwargs):
    path = tmp_path / "model.zip"
    model.save(path)
    loaded = cls.load(path, device="cpu")
    assert all(type(e) is extractor_class for e in extractors_of(loaded))
    obs = rollout_obs(env)
    actions, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(actions, loaded.predict(obs, deterministic=True)[0])
    metrics = evaluate(loaded, ENV_ID, episodes=2, progress=False, **eval_kwargs)
    assert metrics["episodes"] == 2 and len(metrics["records"]) == 2
    assert metrics["success_rate"] + metrics["collision_rate"] + metrics["timeout_rate"] == pytest.approx(1.0)
    assert all(r["steps"] >= 1 for r in metrics["records"])
    # the same episodes, step for step, from the model and from its saved copy
    assert evaluate(model, ENV_ID, episodes=2, progress=False, **eval_kwargs)["records"] == metrics["records"]
    return actions


@pytest.mark.parametrize("extractor", [SARLExtractor, LSTMRLExtractor], ids=["sarl", "lstm_rl"])
@pytest.mark.parametrize("algo", ["A2C", "PPO", "DQN"])
def test_discrete_algorithms_learn_save_load_and_evaluate(algo, extractor, tmp_path):
    env = make_crowd_vec_env(ENV_ID, n_envs=4, seed=0)
    assert env.action_space.n == 81
    cls = getattr(sb3, algo)
    model = cls(
        "MultiInputPolicy",
        env,
        policy_kwargs=dict(features_extractor_class=extractor),
        seed=0,
        device="cpu",
        **TINY[algo],
    )
    assert all(type(e) is extractor for e in extractors_of(model))
    before = snapshot(extractors_of(model))
    model.learn(256)
    assert model.num_timesteps >= 256
    assert changed(before, extractors_of(model)), "no gradient reached the crowd extractor"
    actions = check_round_trip(model, cls, tmp_path, env, extractor)
    assert actions.dtype.kind == "i" and ((0 <= actions) & (actions < 81)).all()
    env.close()


@pytest.mark.parametrize("algo", ["SAC", "PPO"])
def test_velocity_actions_learn_save_load_and_evaluate(algo, tmp_path):
    env = make_crowd_vec_env(ENV_ID, n_envs=2, seed=0, action_type="velocity")
    assert env.action_space.shape == (2,)
    cls = getattr(sb3, algo)
    model = cls(
        "MultiInputPolicy",
        env,
        policy_kwargs=dict(features_extractor_class=SARLExtractor),
        seed=0,
        device="cpu",
        **TINY[algo],
    )
    before = snapshot(extractors_of(model))
    model.learn(200)
    assert changed(before, extractors_of(model)), "no gradient reached the crowd extractor"
    actions = check_round_trip(model, cls, tmp_path, env, SARLExtractor, action_type="velocity")
    assert actions.shape[1:] == (2,) and np.isfinite(actions).all() and (np.abs(actions) <= 1.0).all()
    env.close()


def test_the_extractor_can_read_the_humans_next_states():
    """``with_next=True``: each human's entity also carries its next state (7 more inputs); the
    features then follow ``humans_next``, which the paper's input ignores."""
    env = make_crowd_vec_env(ENV_ID, n_envs=4, seed=0)
    obs = {k: th.as_tensor(v) for k, v in rollout_obs(env).items()}
    moved = dict(obs, humans_next=obs["humans_next"] + th.tensor([0.5, -0.5, 0.0, 0.0, 0.0]))
    th.manual_seed(0)
    plain = SARLExtractor(env.observation_space)
    th.manual_seed(0)
    ahead = SARLExtractor(env.observation_space, with_next=True)
    assert ahead.embedding[0].in_features == plain.embedding[0].in_features + 7
    assert th.equal(plain(obs), plain(moved))
    assert not th.allclose(ahead(obs), ahead(moved))
    from gymnasium import spaces

    without = spaces.Dict({k: v for k, v in env.observation_space.spaces.items() if k != "humans_next"})
    with pytest.raises(ValueError, match="with_next=True reads obs\\['humans_next'\\]"):
        SARLExtractor(without, with_next=True)
    model = sb3.PPO(
        "MultiInputPolicy",
        env,
        **TINY["PPO"],
        policy_kwargs=dict(features_extractor_class=SARLExtractor, features_extractor_kwargs=dict(with_next=True)),
    )
    model.learn(64)
    assert evaluate(model, ENV_ID, 2, progress=False)["episodes"] == 2
