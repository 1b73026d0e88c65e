"""Deep V-learning: the extractor, the value policy's lookahead, training, save/load."""

import json

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.evaluation import evaluate_policy

import crowd_sim  # noqa: F401
from crowd_sim.env import CrowdNavEnv
from crowd_sim.fields import ROBOT
from sb3_crowd import DVL, SARLExtractor
from sb3_crowd.paper import GAMMA
from sb3_crowd.vec_env import make_crowd_vec_env

ENV_ID = "CrowdNav/CircleCrossing-v0"


def tiny_model(n_envs=4, **kwargs):
    env = make_crowd_vec_env(ENV_ID, n_envs=n_envs, seed=0)
    kwargs.setdefault("il_episodes", 0)
    return DVL("SARLPolicy", env, seed=0, device="cpu", **kwargs)


def zero_value(model):
    """Make V ≡ 0 (last layer zero), so Q(s, a) = R(s, a)."""
    last = model.policy.value_net.planning[-1]
    th.nn.init.zeros_(last.weight)
    th.nn.init.zeros_(last.bias)


def obs_tensor(model, obs):
    return model.policy.obs_to_tensor(obs)[0]


# -- extractor -----------------------------------------------------------------------------------
def test_extractor_padding_changes_nothing_and_attention_is_a_softmax():
    env5 = CrowdNavEnv(human_num=5, max_humans=5)
    env8 = CrowdNavEnv(human_num=5, max_humans=8)
    o5, _ = env5.reset(options={"split": "test", "case": 3})
    o8, _ = env8.reset(options={"split": "test", "case": 3})
    th.manual_seed(0)
    ext5 = SARLExtractor(env5.observation_space)
    ext8 = SARLExtractor(env8.observation_space)
    ext8.load_state_dict(ext5.state_dict())
    t5 = {k: th.as_tensor(v)[None] for k, v in o5.items()}
    t8 = {k: th.as_tensor(v)[None] for k, v in o8.items()}
    f5, f8 = ext5(t5), ext8(t8)
    assert f5.shape == (1, 56)
    th.testing.assert_close(f5, f8, rtol=1e-5, atol=1e-6)
    w = ext8.attention_weights
    assert w.shape == (1, 8)
    assert float(w[0, :5].sum()) == pytest.approx(1.0, abs=1e-6)
    assert th.all(w[0, 5:] == 0)


def test_extractor_rejects_non_crowd_space():
    import gymnasium as gym

    with pytest.raises(ValueError, match="crowd_sim Dict observation space"):
        SARLExtractor(gym.spaces.Box(-1, 1, (3,)))


def test_attention_scores_are_psi_alpha_of_the_concatenation():
    """ψ_α's first layer is computed in two halves; it must be ψ_α([e_i, mean e]) of the paper."""
    env = CrowdNavEnv(human_num=5, max_humans=5)
    th.manual_seed(1)
    ext = SARLExtractor(env.observation_space)
    e = th.rand(7, 5, 100)
    mean_e = e.mean(dim=1, keepdim=True)
    reference = ext.attention(th.cat([e, mean_e.expand_as(e)], dim=2)).squeeze(2)
    th.testing.assert_close(ext.attention_scores(e, mean_e), reference, rtol=1e-5, atol=1e-6)
    # ... with the same gradients for every parameter (the in-place ReLUs included)
    obs = {
        k: th.as_tensor(np.stack([env.reset(seed=i)[0][k] for i in range(16)])) for k in env.observation_space.spaces
    }
    ext(obs).sum().backward()
    grads = {n: p.grad.clone() for n, p in ext.named_parameters()}
    ext.zero_grad()
    reference_ext = SARLExtractor(env.observation_space)
    reference_ext.load_state_dict(ext.state_dict())
    for m in reference_ext.modules():
        if isinstance(m, th.nn.ReLU):
            m.inplace = False
    reference_ext.attention_scores = lambda e, m: reference_ext.attention(th.cat([e, m.expand_as(e)], dim=2)).squeeze(2)
    reference_ext(obs).sum().backward()
    for n, p in reference_ext.named_parameters():
        th.testing.assert_close(grads[n], p.grad, rtol=1e-4, atol=1e-4, msg=n)


@pytest.mark.parametrize("algo", ["PPO", "DQN"])
def test_extractor_works_under_ppo_and_dqn(algo):
    import stable_baselines3 as sb3

    cls = getattr(sb3, algo)
    kwargs = dict(n_steps=32, batch_size=32) if algo == "PPO" else dict(learning_starts=0, batch_size=16)
    model = cls(
        "MultiInputPolicy",
        ENV_ID,
        policy_kwargs=dict(features_extractor_class=SARLExtractor),
        seed=0,
        device="cpu",
        **kwargs,
    )
    model.learn(64)
    action, _ = model.predict(model.env.reset(), deterministic=True)
    assert 0 <= int(action[0]) < 81


# -- lookahead -------------------------------------------------------------------------------------
def test_lookahead_rewards_agree_with_the_simulator():
    """R(s, a) of the policy equals the reward the env then returns, over many random steps."""
    model = tiny_model()
    venv = make_crowd_vec_env(ENV_ID, n_envs=64, seed=1)
    obs = venv.reset()
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(60):
        look = model.policy.lookahead(obs_tensor(model, obs))
        actions = rng.integers(0, 81, size=64)
        predicted = look["reward"].numpy()[np.arange(64), actions]
        time_before = venv.venv.world.time.copy()
        obs, rewards, dones, infos = venv.step(actions)
        keep = time_before < venv.config.timeout_time  # the lookahead does not know the clock
        np.testing.assert_allclose(predicted[keep], rewards[keep], atol=1e-5)
        checked += int(keep.sum())
    assert checked > 3000


def test_lookahead_picks_argmax_of_reward_plus_discounted_value():
    model = tiny_model()
    venv = make_crowd_vec_env(ENV_ID, n_envs=8, seed=2)
    obs = venv.reset()
    ot = obs_tensor(model, obs)
    with th.no_grad():
        look = model.policy.lookahead(ot)
        v_next = model.policy.value_net(look["next_obs"]).reshape(8, 81)
        discount = GAMMA ** (0.25 * obs["robot"][:, ROBOT.v_pref, None])
        expected_q = look["reward"].numpy() + np.where(look["terminal"].numpy(), 0.0, discount * v_next.numpy())
        q = model.policy.q_values(ot).numpy()
    np.testing.assert_allclose(q, expected_q, rtol=1e-5, atol=1e-6)
    action, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(action, expected_q.argmax(axis=1))


def test_lookahead_next_states_are_the_actions_and_true_human_states():
    model = tiny_model()
    venv = make_crowd_vec_env(ENV_ID, n_envs=2, seed=3)
    obs = venv.reset()
    look = model.policy.lookahead(obs_tensor(model, obs))
    robot_next = look["next_obs"]["robot"].reshape(2, 81, len(ROBOT)).numpy()
    table = venv.venv.world.action_set
    a = 1 + 5 * 4 + 2  # heading 4 of 16 (π/2), speed 3 of 5
    speed = table[a, 0]
    np.testing.assert_allclose(robot_next[:, a, ROBOT.vel], [[0.0, speed]] * 2, atol=1e-6)
    np.testing.assert_allclose(robot_next[:, a, ROBOT.pos], obs["robot"][:, ROBOT.pos] + [0.0, speed * 0.25], atol=1e-6)
    # radius, goal and v_pref carry over
    for name in ("radius", "gx", "gy", "v_pref"):
        np.testing.assert_array_equal(robot_next[:, a, ROBOT.index[name]], obs["robot"][:, ROBOT.index[name]])
    humans = look["next_obs"]["humans"].reshape(2, 81, 5, 5).numpy()
    np.testing.assert_allclose(humans[:, a], obs["humans_next"])


def test_hand_built_scene_goal_and_collision():
    """With V ≡ 0 the robot takes a goal-reaching action next to its goal and avoids a collision."""
    model = tiny_model()
    zero_value(model)
    robot = np.array(
        [[0.0, 3.8, 0.0, 0.0, 0.3, 0.0, 4.0, 1.0, np.pi / 2], [0.0, 0.0, 0.0, 0.0, 0.3, 0.0, 4.0, 1.0, np.pi / 2]],
        dtype=np.float32,
    )
    humans = np.zeros((2, 5, 5), dtype=np.float32)
    humans[:, :, 0] = 9.0
    humans[:, :, 4] = 0.3
    humans[1, 0] = [0.0, 0.62, 0.0, 0.0, 0.3]  # just ahead of robot 1
    mask = np.ones((2, 5), dtype=np.float32)
    obs = {"robot": robot, "humans": humans, "humans_mask": mask, "humans_next": humans.copy()}
    q = model.policy.q_values(obs_tensor(model, obs)).detach().numpy()
    action, _ = model.predict(obs, deterministic=True)
    assert q[0, action[0]] == pytest.approx(1.0)  # success reward
    assert q[1].min() == pytest.approx(-0.25)  # some actions collide ...
    assert q[1, action[1]] == pytest.approx(0.0)  # ... the chosen one does not


def test_epsilon_greedy():
    model = tiny_model()
    venv = make_crowd_vec_env(ENV_ID, n_envs=64, seed=4)
    obs = venv.reset()
    greedy, _ = model.predict(obs, deterministic=True)
    model.exploration_rate = 0.0
    np.testing.assert_array_equal(model.predict(obs, deterministic=False)[0], greedy)
    model.exploration_rate = 1.0
    np.random.seed(0)
    random_actions = model.predict(obs, deterministic=False)[0]
    assert np.mean(random_actions != greedy) > 0.8
    model.exploration_rate = 1.0
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], greedy)


# -- TD targets ------------------------------------------------------------------------------------
def test_td_targets_terminal_and_truncated():
    model = tiny_model()
    venv = make_crowd_vec_env(ENV_ID, n_envs=3, seed=5)
    obs = obs_tensor(model, venv.reset())
    rewards = th.tensor([1.0, -0.25, 0.0])
    dones = th.tensor([1.0, 1.0, 0.0])  # success, collision, a timeout (SB3 stores done=0 for it)
    y = model.td_targets(rewards, obs, dones, obs)
    v = model.policy.value(obs, target=True).detach()
    discount = GAMMA ** (0.25 * 1.0)
    th.testing.assert_close(y, th.tensor([1.0, -0.25, float(discount * v[2])]))


def test_timeouts_are_stored_as_not_done():
    model = tiny_model(n_envs=1, learning_starts=10**9)
    model.learn(100)  # one timeout at most; random-ish actions
    buf = model.replay_buffer
    assert buf.handle_timeout_termination
    n = buf.pos
    assert np.all(buf.timeouts[:n] <= buf.dones[:n])


# -- training end to end ---------------------------------------------------------------------------
def test_learn_save_load_predict(tmp_path):
    model = tiny_model(il_episodes=20, il_epochs=2, learning_starts=0, batch_size=32)
    model.learn(200)
    assert model.pretrained and model.num_timesteps >= 200
    assert model.replay_buffer.size() > 200  # demonstrations seeded the buffer
    path = tmp_path / "dvl.zip"
    model.save(path)
    loaded = DVL.load(path, device="cpu")
    venv = make_crowd_vec_env(ENV_ID, n_envs=8, seed=6)
    obs = venv.reset()
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    assert loaded.pretrained
    assert loaded.crowd_config == model.crowd_config
    mean, _ = evaluate_policy(loaded, venv, n_eval_episodes=4)
    assert np.isfinite(mean)


def test_pretraining_learns_the_demonstration_returns():
    model = tiny_model(il_episodes=0)
    summary = model.pretrain(episodes=60, epochs=15, learning_rate=1e-3)
    assert summary["episodes"] > 40 and summary["transitions"] > 1000
    # far better than the best constant fit (whose mean squared error is the returns' variance)
    assert summary["loss"] < 0.3 * summary["returns_var"]


def test_load_against_other_observation_space_fails_clearly(tmp_path):
    model = tiny_model()
    path = tmp_path / "m.zip"
    model.save(path)
    other = make_crowd_vec_env(ENV_ID, n_envs=1, human_num=10)
    with pytest.raises(ValueError, match="[Oo]bservation spaces do not match"):
        DVL.load(path, env=other)


def test_rejects_continuous_env_and_bad_optimizer():
    with pytest.raises(ValueError, match="optimizer"):
        tiny_model(optimizer="rmsprop")
    env = make_crowd_vec_env(ENV_ID, n_envs=1, action_type="velocity")
    with pytest.raises((ValueError, AssertionError)):
        DVL("SARLPolicy", env)


def test_sgd_option_matches_reference_optimizer():
    model = tiny_model(optimizer="sgd")
    assert isinstance(model.policy.optimizer, th.optim.SGD)
    assert model.policy.optimizer.defaults["momentum"] == 0.9


def test_train_cli_writes_run_and_resumes(tmp_path):
    from sb3_crowd.cli import main

    out = tmp_path / "run"
    args = [
        "train",
        "--out",
        str(out),
        "--timesteps",
        "64",
        "--n-envs",
        "8",
        "--val-cases",
        "8",
        "--patience",
        "0",  # a run that stopped early would not train on when extended
        "--hyperparams",
        "il_episodes=10",
        "il_epochs=1",
        "batch_size=16",
        "--no-progress",
        "--verbose",
        "0",
    ]
    assert main(args) == 0
    for name in ("model.zip", "checkpoint.zip", "replay_buffer.pkl", "validation.jsonl", "summary.json"):
        assert (out / name).exists(), name
    args[args.index("64")] = "128"
    assert main(args) == 0
    import json

    summary = json.loads((out / "summary.json").read_text())
    assert summary["timesteps"] == 128
    assert main(["eval", "--model", str(out / "model.zip"), "--episodes", "4", "--no-progress"]) == 0


# -- model files -----------------------------------------------------------------------------------
def test_load_model_errors_name_the_file(tmp_path):
    from sb3_crowd.models import load_model

    with pytest.raises(FileNotFoundError, match="no-such-model"):
        load_model("no-such-model")
    truncated = tmp_path / "truncated.zip"
    model = tiny_model()
    model.save(tmp_path / "good.zip")
    truncated.write_bytes((tmp_path / "good.zip").read_bytes()[:5000])
    with pytest.raises(ValueError, match="truncated.zip"):
        load_model(truncated)
    import zipfile

    foreign = tmp_path / "foreign.zip"
    with zipfile.ZipFile(foreign, "w") as zf:
        zf.writestr("hello.txt", "not a model")
    with pytest.raises(ValueError, match="foreign.zip.*not a Stable-Baselines3 model"):
        load_model(foreign)
    assert load_model(tmp_path / "good").num_timesteps == 0  # the .zip suffix is optional


def test_model_selection_weighs_success_against_reward():
    from sb3_crowd.callbacks import ValidationCallback, selection_score

    def point(success, reward):
        return dict(success_rate=success, reward=reward)

    # a val case or two (1.000 vs 0.996) does not outweigh a robot 0.2-0.3 s slower (lower reward)
    assert selection_score(point(0.992, 0.344)) > selection_score(point(0.998, 0.328))
    assert selection_score(point(0.996, 0.340)) > selection_score(point(1.0, 0.333))
    # ... but many cases do: collisions are not bought with speed
    assert selection_score(point(0.99, 0.33)) > selection_score(point(0.97, 0.345))
    # equal success: reward decides
    assert max([point(0.95, 0.2), point(1.0, 0.1), point(1.0, 0.3)], key=selection_score)["reward"] == 0.3
    assert ValidationCallback("CrowdNav/CircleCrossing-v0").best_score < selection_score(point(0.0, -1.0))


def test_validation_keeps_the_selected_point_and_reads_it_back(tmp_path):
    from stable_baselines3.common.logger import configure

    from sb3_crowd.callbacks import ValidationCallback, selection_score

    model = tiny_model()
    model.set_logger(configure(None, []))
    callback = ValidationCallback(ENV_ID, eval_freq=10**9, n_cases=2, save_dir=str(tmp_path))
    assert callback.best is None
    callback.init_callback(model)
    point = callback.validate()
    assert callback.best is point and point["best"] and callback.best_score == selection_score(point)
    # a resumed run selects from the curve on disk (an older point without the newer keys too)
    old = {k: point[k] for k in ("success_rate", "collision_rate", "nav_time", "reward", "timesteps", "wall_clock")}
    (tmp_path / "validation.jsonl").write_text(
        "\n".join(json.dumps(p) for p in (dict(old, reward=-1.0), old, dict(old, success_rate=0.0))) + "\n"
    )
    resumed = ValidationCallback(ENV_ID, eval_freq=10**9, n_cases=2, save_dir=str(tmp_path))
    resumed.init_callback(model)
    assert resumed.best == old and resumed.best_score == selection_score(old)


# -- averaged value network ----------------------------------------------------------------------
def _params(net):
    return [p.detach().clone() for p in net.parameters()]


def test_averaged_value_net_is_a_polyak_average_that_validation_saves(tmp_path):
    from sb3_crowd.callbacks import ValidationCallback

    tau = 0.25
    model = tiny_model(averaging_tau=tau, learning_starts=0, batch_size=16)
    policy = model.policy
    model.learn(8)  # sets up the buffer and the logger
    before = _params(policy.value_net_average)
    online_before = _params(policy.value_net)
    model.train(gradient_steps=1, batch_size=16)
    online = _params(policy.value_net)
    assert any(not th.equal(a, b) for a, b in zip(online, online_before))
    for avg, old, new in zip(policy.value_net_average.parameters(), before, online):
        th.testing.assert_close(avg.detach(), (1 - tau) * old + tau * new)

    average = _params(policy.value_net_average)
    assert any(not th.equal(a, b) for a, b in zip(average, online))
    with model.averaged_value_net():
        assert all(th.equal(p, a) for p, a in zip(policy.value_net.parameters(), average))
    assert all(th.equal(p, o) for p, o in zip(policy.value_net.parameters(), online))  # restored exactly

    callback = ValidationCallback(ENV_ID, eval_freq=10**9, n_cases=4, save_dir=str(tmp_path))
    callback.init_callback(model)
    callback.validate()
    assert all(th.equal(p, o) for p, o in zip(policy.value_net.parameters(), online))
    selected = DVL.load(tmp_path / "model.zip", device="cpu")
    assert all(th.equal(p, a) for p, a in zip(selected.policy.value_net.parameters(), average))
    assert selected.averaging_tau == tau


def test_averaging_off_by_default_and_checked():
    model = tiny_model()
    assert not hasattr(model.policy, "value_net_average")
    with model.averaged_value_net():  # a no-op without an average
        pass
    with pytest.raises(ValueError, match="averaging_tau"):
        tiny_model(averaging_tau=1.5)


def test_averaging_does_not_change_training():
    """The average is only read at validation: the online network learns exactly as without it."""

    def trained(tau):  # one after the other: the seed sets the global RNGs that learn() draws from
        return tiny_model(averaging_tau=tau, il_episodes=4, il_epochs=1, learning_starts=0, batch_size=16).learn(64)

    plain, averaged = trained(None), trained(0.1)
    assert all(
        th.equal(a, b) for a, b in zip(plain.policy.value_net.parameters(), averaged.policy.value_net.parameters())
    )
