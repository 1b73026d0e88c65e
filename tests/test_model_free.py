"""SB3's own algorithms (PPO, A2C, DQN, SAC) through ``train()`` and ``sb3-crowd train``.

Each algorithm learns a few dozen steps with the crowd extractor (its weights change), its run
directory is that of a DVL run (model.zip selected on val, checkpoint, hyperparameters.json,
summary.json), its files load safely and a run resumes (and refuses other settings). Behaviour
cloning fits the ORCA demonstrations: held-out accuracy far above chance (1/81), held-out velocity
error below the untrained policy's. The CLI trains PPO and evaluates the run's model.zip.
"""

import json

import numpy as np
import pytest
import stable_baselines3 as sb3
import torch as th
import yaml

import crowd_sim
from crowd_sim.env import CrowdNavVectorEnv, env_config
from crowd_sim.fields import ROBOT
from sb3_crowd.baselines import ORCAPolicy
from sb3_crowd.extractors import CADRLExtractor, LSTMRLExtractor, SARLExtractor
from sb3_crowd.imitation import (
    behaviour_clone,
    collect_dagger_states,
    collect_demonstrations,
    concat_demonstrations,
    discounted_returns,
    nearest_actions,
)
from sb3_crowd.models import load_model
from sb3_crowd.training import train
from sb3_crowd.vec_env import make_crowd_vec_env

ENV_ID = "CrowdNav/CircleCrossing-v0"
CLASSES = {"ppo": sb3.PPO, "a2c": sb3.A2C, "dqn": sb3.DQN, "sac": sb3.SAC}
#: A few dozen env steps' worth of each algorithm, with updates within them.
TINY = {
    "ppo": dict(n_envs=2, n_steps=16, batch_size=16, n_epochs=1, bc_episodes=0),  # the recipe clones 1,000
    "a2c": dict(n_envs=2, n_steps=4, bc_episodes=0),  # the recipe clones 1,000, as PPO's
    "dqn": dict(n_envs=2, batch_size=16, learning_starts=16, buffer_size=400, target_update_interval=20, bc_episodes=0),
    "sac": dict(n_envs=2, batch_size=16, learning_starts=16, buffer_size=400, bc_episodes=0),  # as PPO's
}
RUN = dict(val_cases=3, val_freq=32, progress_bar=False, verbose=0, threads=1)
#: The training reward of the PPO, A2C, DQN and SAC recipes: the paper's plus the progress term.
PROGRESS = {"progress_reward_factor": 1.0, "progress_discount": 1.0}


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def extractors_of(model):
    policy = model.policy
    if hasattr(policy, "q_net"):  # DQN
        return [policy.q_net.features_extractor]
    if hasattr(policy, "actor"):  # SAC: the actor's and the critic's own
        return [policy.actor.features_extractor, policy.critic.features_extractor]
    return [policy.features_extractor]


def fresh_model(algo, **kwargs):
    """The model train() builds at step 0 (same seed, same recipe): what learning must change."""
    from sb3_crowd.budget import sb3_recipe
    from sb3_crowd.model_free import split_averaging, split_bc, split_patience

    params = sb3_recipe(algo, ENV_ID, {**TINY[algo], **kwargs})
    split_bc(params)
    split_averaging(params)
    split_patience(params)
    for key in ("n_timesteps",):
        params.pop(key)
    env = make_crowd_vec_env(ENV_ID, n_envs=params.pop("n_envs"), seed=0, **(params.pop("env_kwargs", None) or {}))
    return CLASSES[algo](params.pop("policy"), env, seed=0, device="cpu", **params)


@pytest.mark.parametrize("algo", list(CLASSES))
def test_train_learns_saves_loads_and_resumes(algo, tmp_path):
    out = tmp_path / algo
    summary = train(algo, "sarl", ENV_ID, str(out), overrides=dict(n_timesteps=64, **TINY[algo]), **RUN)
    assert summary["algo"] == algo and summary["method"] == "sarl"
    assert summary["timesteps"] == 64 and summary["behaviour_cloning"] is None
    assert [p["timesteps"] for p in summary["history"]] == [0, 32, 64]
    assert summary["selected"] == max(summary["history"], key=lambda p: p["success_rate"] + p["reward"])
    for name in ("model.zip", "checkpoint.zip", "validation.jsonl", "hyperparameters.json", "summary.json"):
        assert (out / name).is_file(), name
    assert (out / "replay_buffer.pkl").is_file() == (algo in ("dqn", "sac"))
    hyper = json.loads((out / "hyperparameters.json").read_text())
    assert hyper["algo"] == algo and hyper["n_timesteps"] == 64 and hyper["bc_episodes"] == 0
    assert hyper["env_kwargs"] == ({"action_type": "velocity", **PROGRESS} if algo == "sac" else PROGRESS)

    # the safe loader reads every file of the run, as the algorithm that wrote it
    final = load_model(out / "checkpoint.zip", trusted=False)
    assert type(final) is CLASSES[algo] and final.num_timesteps == 64
    assert all(type(e) is SARLExtractor for e in extractors_of(final))
    assert type(load_model(out / "model.zip", trusted=False)) is CLASSES[algo]
    # a real learn(): the crowd extractor's weights moved away from the step-0 model's
    start = fresh_model(algo)
    moved = [
        any(not th.equal(a, b) for a, b in zip(e0.state_dict().values(), e1.state_dict().values()))
        for e0, e1 in zip(extractors_of(start), extractors_of(final))
    ]
    assert all(moved), "no gradient step reached the crowd extractor"

    # resume: the same settings with more steps extend the run; its curve continues
    summary = train(algo, "sarl", ENV_ID, str(out), overrides=dict(n_timesteps=96, **TINY[algo]), **RUN)
    assert summary["timesteps"] == 96
    assert [p["timesteps"] for p in summary["history"]] == [0, 32, 64, 96]
    assert json.loads((out / "hyperparameters.json").read_text())["extended_from"] == [64]
    assert load_model(out / "checkpoint.zip").num_timesteps == 96
    # other settings are refused, naming them, before anything is written
    with pytest.raises(ValueError, match=r"gamma: 0\.98 in the run, 0\.9 asked"):
        train(algo, "sarl", ENV_ID, str(out), overrides=dict(n_timesteps=96, gamma=0.9, **TINY[algo]), **RUN)
    with pytest.raises(ValueError, match="method: 'sarl' in the run, 'lstm_rl' asked"):
        train(algo, "lstm_rl", ENV_ID, str(out), overrides=dict(n_timesteps=96, **TINY[algo]), **RUN)
    assert load_model(out / "checkpoint.zip").num_timesteps == 96


def test_behaviour_cloning_runs_first_and_only_once(tmp_path):
    out = tmp_path / "ppo_bc"
    overrides = {**TINY["ppo"], "n_timesteps": 32, "bc_episodes": 8, "bc_epochs": 2, "bc_batch_size": 64}
    overrides.update(bc_dagger_rounds=2, bc_dagger_episodes=3)
    summary = train("ppo", "sarl", ENV_ID, str(out), overrides=overrides, **RUN)
    bc = summary["behaviour_cloning"]
    assert bc["kind"] == "discrete" and bc["epochs"] == 2 and len(bc["losses"]) == 2
    assert bc["demo_episodes"] == sum(bc["demo_events"][k] for k in ("success", "collision"))
    # two DAgger rounds of three rollouts each, every rollout kept, all cloned together at the end
    rounds = bc["dagger"]
    assert [sum(r["policy_events"].values()) for r in rounds] == [3, 3]
    assert rounds[0]["transitions"] < rounds[1]["transitions"] == bc["train_transitions"] + bc["held_out_transitions"]
    assert bc["train_transitions"] + bc["held_out_transitions"] > 8 and bc["held_out_transitions"] > 0
    assert 0 < summary["pretrain_s"] <= summary["wall_clock_s"]
    # the first validation point is the cloned policy's; a resumed run keeps the record, no new cloning
    again = train("ppo", "sarl", ENV_ID, str(out), overrides={**overrides, "n_timesteps": 64}, **RUN)
    assert again["behaviour_cloning"] == bc and again["pretrain_s"] == summary["pretrain_s"]
    assert again["timesteps"] == 64


def test_method_extractors_and_their_crowds(tmp_path):
    summary = train(
        "a2c", "lstm_rl", ENV_ID, str(tmp_path / "lstm"), overrides=dict(n_timesteps=8, **TINY["a2c"]), **RUN
    )
    assert type(load_model(summary["model"]).policy.features_extractor) is LSTMRLExtractor
    # CADRL trains among one human (its method's env kwargs) and is selected on the id's five
    summary = train(
        "a2c", "cadrl", ENV_ID, str(tmp_path / "cadrl"), overrides=dict(n_timesteps=8, **TINY["a2c"]), **RUN
    )
    # (over the recipe's own training reward: A2C's adds the progress term)
    assert summary["env_kwargs"] == {"human_num": 1, "max_humans": 5, **PROGRESS}
    model = load_model(summary["model"])
    assert type(model.policy.features_extractor) is CADRLExtractor
    assert model.observation_space["humans"].shape[0] == 5


def test_bad_arguments_are_one_clear_error(tmp_path):
    out = tmp_path / "bad"
    with pytest.raises(ValueError, match=r"unknown algo 'td3' \(available: dvl, ppo, a2c, dqn, sac\)"):
        train("td3", "sarl", ENV_ID, str(out))
    with pytest.raises(ValueError, match="unknown policy 'orca'"):
        train("ppo", "orca", ENV_ID, str(out))
    with pytest.raises(ValueError, match="'sarl_obstacles' reads static obstacles"):
        train("ppo", "sarl_obstacles", ENV_ID, str(out))
    with pytest.raises(ValueError, match=r"hyperparameter 'bc_epochs' \(from the overrides\) must be >= 1, got 0"):
        train("ppo", "sarl", ENV_ID, str(out), overrides=dict(bc_episodes=5, bc_epochs=0))
    with pytest.raises(ValueError, match="'bc_learning_rate'.* must be a number"):
        train("dqn", "sarl", ENV_ID, str(out), overrides=dict(bc_learning_rate="fast"))
    with pytest.raises(ValueError, match=r"unknown hyperparameter\(s\) \['bc_episodes'\] for DVL"):
        train("dvl", "sarl", ENV_ID, str(out), overrides=dict(bc_episodes=5))
    assert not out.exists()


def test_bc_keys_are_for_sb3_algorithms_not_dvl():
    from sb3_crowd.hyperparams import validate_entry

    entry = {"policy": "MultiInputPolicy", "n_timesteps": 10, "bc_episodes": "5", "bc_learning_rate": "1e-3"}
    entry.update(bc_dagger_rounds="2", bc_safety_space="0.3", bc_critic_steps=100)
    checked = validate_entry(entry, "x.yml", ENV_ID, algo="ppo")
    assert checked["bc_episodes"] == 5 and checked["bc_learning_rate"] == 1e-3
    assert checked["bc_dagger_rounds"] == 2 and checked["bc_safety_space"] == 0.3 and checked["bc_critic_steps"] == 100
    with pytest.raises(ValueError, match="'bc_dagger_rounds' must be an integer"):
        validate_entry({**entry, "bc_dagger_rounds": 1.5}, "x.yml", ENV_ID, algo="ppo")
    with pytest.raises(ValueError, match=r"'bc_safety_space' must be >= 0"):
        validate_entry({**entry, "bc_safety_space": -0.1}, "x.yml", ENV_ID, algo="ppo")
    assert (
        validate_entry({**entry, "bc_q_temperature": "0.05"}, "x.yml", ENV_ID, algo="dqn")["bc_q_temperature"] == 0.05
    )
    with pytest.raises(ValueError, match=r"'bc_q_temperature' must be > 0"):
        validate_entry({**entry, "bc_q_temperature": 0}, "x.yml", ENV_ID, algo="dqn")
    with pytest.raises(ValueError, match=r"x\.yml: unknown hyperparameter.*for DVL \(the bc_\* keys .* il_\* keys\)"):
        validate_entry({"bc_episodes": 5}, "x.yml", ENV_ID, algo="dvl")


def test_a2c_dqn_and_sac_recipes_cover_every_env_id():
    from sb3_crowd.budget import sb3_recipe
    from sb3_crowd.hyperparams import config_path

    for algo in ("a2c", "dqn", "sac"):
        with open(config_path(algo)) as f:
            table = yaml.safe_load(f)
        assert sorted(table) == sorted(crowd_sim.ENV_IDS), algo
        for env_id in table:
            params = sb3_recipe(algo, env_id)
            assert params["policy_kwargs"]["features_extractor_class"] is SARLExtractor
            assert params["env_kwargs"] == ({"action_type": "velocity", **PROGRESS} if algo == "sac" else PROGRESS)
            assert env_config(env_id, **(params.get("env_kwargs") or {})).action_type == (
                "velocity" if algo == "sac" else "discrete"
            )


# -- behaviour cloning -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def demos():
    """ORCA demonstrations of 60 train cases, for discrete and for velocity actions."""
    return {
        kind: collect_demonstrations(env_config(ENV_ID, **kwargs), 60)
        for kind, kwargs in (("discrete", {}), ("velocity", {"action_type": "velocity"}))
    }


def _model(algo, velocity):
    env = make_crowd_vec_env(ENV_ID, n_envs=1, seed=0, **({"action_type": "velocity"} if velocity else {}))
    extra = dict(buffer_size=100) if algo in ("dqn", "sac") else {}
    return CLASSES[algo](
        "MultiInputPolicy",
        env,
        policy_kwargs=dict(features_extractor_class=SARLExtractor, net_arch=[150, 100]),
        seed=0,
        device="cpu",
        **extra,
    )


@pytest.mark.parametrize("algo", ["ppo", pytest.param("dqn", marks=pytest.mark.slow)])
def test_cloned_discrete_actions_are_far_above_chance_on_held_out_episodes(algo, demos):
    model = _model(algo, velocity=False)
    untrained = behaviour_clone(model, demos["discrete"], epochs=1, batch_size=64, learning_rate=1e-12)
    record = behaviour_clone(model, demos["discrete"], epochs=6, batch_size=64, learning_rate=2e-3)
    assert record["kind"] == "discrete" and record["held_out_transitions"] > 100
    assert record["losses"][-1] < record["losses"][0]
    # chance is 1/81; the most frequent demonstrated action is ~0.14 of the states
    majority = np.bincount(demos["discrete"].actions).max() / len(demos["discrete"])
    assert untrained["held_out_accuracy"] < 0.1
    assert record["held_out_accuracy"] > max(10 / 81, majority + 0.03), record
    # the model acts as measured: its greedy action on a demonstrated state is the cloned one
    obs = {k: v[:256] for k, v in demos["discrete"].obs.items()}
    hits = np.mean(model.predict(obs, deterministic=True)[0] == demos["discrete"].actions[:256])
    assert hits > 10 / 81
    if algo == "dqn":  # the target network starts from the cloned Q-network
        for a, b in zip(model.policy.q_net.parameters(), model.policy.q_net_target.parameters()):
            assert th.equal(a, b)


@pytest.mark.parametrize("algo", ["sac", pytest.param("a2c", marks=pytest.mark.slow)])
def test_cloned_velocities_beat_the_untrained_policy_on_held_out_episodes(algo, demos):
    model = _model(algo, velocity=True)
    untrained = behaviour_clone(model, demos["velocity"], epochs=1, batch_size=64, learning_rate=1e-12)
    record = behaviour_clone(model, demos["velocity"], epochs=6, batch_size=64, learning_rate=2e-3)
    assert record["kind"] == "velocity"
    assert record["held_out_mse"] < 0.5 * untrained["held_out_mse"], (untrained, record)
    # SB3 rescales SAC's [-1, 1] actions to the Box: predict() gives velocities, as measured
    obs = {k: v[:256] for k, v in demos["velocity"].obs.items()}
    err = np.sum((model.predict(obs, deterministic=True)[0] - demos["velocity"].velocities[:256]) ** 2, axis=1)
    assert err.mean() < 0.5 * untrained["held_out_mse"]


def test_discounted_returns_restart_at_each_episode_end():
    rewards = np.array([1.0, 0.0, 2.0, 0.5, 1.0])
    dones = np.array([False, False, True, False, True])
    expected = [1 + 0.5**2 * 2, 0.5 * 2, 2, 0.5 + 0.5 * 1, 1]
    np.testing.assert_allclose(discounted_returns(rewards, dones, 0.5), expected, rtol=1e-6)


def test_dqn_q_temperature_cloning_learns_values_with_the_demonstrated_move_on_top(demos):
    """bc_q_temperature: Q at the demonstrated move near its return and on top of the others;
    without it the cloned Q-values are logits, on no scale of the returns."""
    d = demos["discrete"]
    model = _model("dqn", velocity=False)
    returns = discounted_returns(d.rewards, d.dones, model.gamma)
    record = behaviour_clone(
        model, d, epochs=8, batch_size=64, learning_rate=2e-3, held_out=0, q_temperature=0.05, q_returns=returns
    )
    assert record["train_accuracy"] > 0.4, record
    with th.no_grad():
        obs = {k: th.as_tensor(v) for k, v in d.obs.items()}
        q = model.policy.q_net(obs).numpy()
    q_demo = q[np.arange(len(d)), d.actions]
    assert np.abs(q_demo - returns).mean() < 0.5 * np.abs(returns).mean(), (q_demo[:5], returns[:5])
    plain = _model("dqn", velocity=False)
    behaviour_clone(plain, d, epochs=8, batch_size=64, learning_rate=2e-3, held_out=0)
    with th.no_grad():
        logits = plain.policy.q_net(obs).numpy()[np.arange(len(d)), d.actions]
    assert np.abs(logits - returns).mean() > 2 * np.abs(q_demo - returns).mean()
    for a, b in zip(model.policy.q_net.parameters(), model.policy.q_net_target.parameters()):
        assert th.equal(a, b)
    # states whose return is unknown (NaN, DAgger's) get the cross-entropy term only
    unknown = np.full(len(d), np.nan, np.float32)
    behaviour_clone(model, d, epochs=1, batch_size=64, learning_rate=1e-3, q_temperature=0.1, q_returns=unknown)
    with pytest.raises(ValueError, match="q_temperature: cloning Q-values is for DQN"):
        behaviour_clone(
            _model("ppo", velocity=False), d, epochs=1, batch_size=64, learning_rate=1e-3, q_temperature=0.1
        )
    with pytest.raises(ValueError, match="q_temperature must be a number > 0"):
        behaviour_clone(model, d, epochs=1, batch_size=64, learning_rate=1e-3, q_temperature=0.0)
    with pytest.raises(ValueError, match="q_returns: one return per transition"):
        behaviour_clone(model, d, epochs=1, batch_size=64, learning_rate=1e-3, q_temperature=0.1, q_returns=returns[:3])


def test_dagger_labels_the_policys_own_states_with_the_orca_expert(demos):
    """collect_dagger_states: the states are the model's greedy rollouts (not ORCA's), each
    labelled with the ORCA robot's action there, timeouts kept, on the cases asked for."""
    config = env_config(ENV_ID)
    model = _model("ppo", velocity=False)
    visited = collect_dagger_states(model, config, 4, first_case=0)
    assert visited.episodes == 4 == sum(visited.events.values())
    assert visited.events["timeout"] >= 1  # an untrained policy wanders; those states are kept
    # the first state is case 0's start, as in the ORCA demonstrations of the same case
    for key in visited.obs:
        np.testing.assert_array_equal(visited.obs[key][0], demos["discrete"].obs[key][0])
    # the policy chose the moves: its next state follows its own greedy action
    greedy = model.predict({k: v[:1] for k, v in visited.obs.items()}, deterministic=True)[0]
    expert = ORCAPolicy(safety_space=0.15, config=config.replace(action_type="velocity"))
    vel, _ = expert.predict(visited.obs)
    theta = visited.obs["robot"][:, ROBOT.theta].astype(np.float64)
    np.testing.assert_allclose(visited.velocities, vel, atol=1e-6)
    np.testing.assert_array_equal(visited.actions, nearest_actions(config, vel, theta))
    venv = CrowdNavVectorEnv(num_envs=1, config=config)
    venv.reset(options={"split": "train", "cases": np.arange(1)})
    stepped = venv.step(greedy)[0]
    for key in visited.obs:
        np.testing.assert_allclose(visited.next_obs[key][0], stepped[key][0], atol=1e-6)
    both = concat_demonstrations(demos["discrete"], visited)
    assert len(both) == len(demos["discrete"]) + len(visited) and both.episodes == demos["discrete"].episodes + 4
    assert both.events["timeout"] == demos["discrete"].events["timeout"] + visited.events["timeout"]
    with pytest.raises(ValueError, match="episodes must be >= 1"):
        collect_dagger_states(model, config, 0)
    with pytest.raises(ValueError, match="holonomic"):
        collect_dagger_states(model, config.replace(kinematics="unicycle"), 2)


def test_patience_does_not_count_the_critic_warm_ups_validations(tmp_path):
    """A cloned PPO with a critic warm-up and patience 1: the validations at 32 and 64 env steps see
    the frozen clone again (no better than the point at 32), so counted they would stop the run at
    64 steps, before its actor had taken one update."""
    overrides = dict(TINY["ppo"], n_timesteps=160, bc_episodes=2, bc_epochs=1, bc_dagger_rounds=0, bc_critic_steps=64)
    out = tmp_path / "run"
    summary = train(
        "ppo",
        "sarl",
        ENV_ID,
        str(out),
        overrides=overrides,
        patience=1,
        val_freq=32,
        val_cases=2,
        progress_bar=False,
        verbose=0,
    )
    steps = [p["timesteps"] for p in summary["history"]]
    assert steps[:3] == [0, 32, 64] and max(steps) > 64, steps
    frozen = [{k: p[k] for k in ("success_rate", "reward")} for p in summary["history"][:3]]
    assert frozen[0] == frozen[1] == frozen[2]  # the warm-up's validations: the clone itself


def test_critic_warm_up_keeps_the_actor_as_cloned_then_lets_it_learn():
    """bc_critic_steps: updates on the first steps change the critic only; later ones the actor too."""
    from sb3_crowd.model_free import CriticWarmUp

    env = make_crowd_vec_env(ENV_ID, n_envs=2, seed=0)
    model = sb3.PPO(
        "MultiInputPolicy",
        env,
        n_steps=16,
        batch_size=16,
        n_epochs=1,
        policy_kwargs=dict(features_extractor_class=SARLExtractor),
        seed=0,
        device="cpu",
    )
    # two rollouts of 2 envs x 16 steps; each learn() below is one rollout and its update, with a
    # new callback, as a resumed run has: the warm-up follows num_timesteps, not the callback's life

    def params():
        return {n: p.detach().clone() for n, p in model.policy.named_parameters()}

    def changed(a, b):
        return {n for n in a if not th.equal(a[n], b[n])}

    seen = [params()]
    for k in range(3):
        model.learn(32, callback=CriticWarmUp(64), reset_num_timesteps=k == 0)
        seen.append(params())
        assert all(p.requires_grad for p in model.policy.parameters())  # learn() leaves nothing frozen
    for before, after in zip(seen[:2], seen[1:3]):  # updates on env steps 1-32 and 33-64
        moved = changed(before, after)
        assert moved and all(n.startswith(CriticWarmUp.CRITIC) for n in moved), moved
    moved = changed(seen[2], seen[3])  # steps 65-96: the actor learns too
    assert any(n.startswith("features_extractor.") for n in moved) and "action_net.weight" in moved
    with pytest.raises(ValueError, match="bc_critic_steps: a critic warm-up is for PPO, A2C and SAC"):
        train("dqn", "sarl", ENV_ID, "unused", overrides=dict(bc_critic_steps=10))


def test_sac_critic_warm_up_trains_its_critics_and_keeps_its_actor():
    from sb3_crowd.model_free import CriticWarmUp

    env = make_crowd_vec_env(ENV_ID, n_envs=1, seed=0, action_type="velocity")
    model = sb3.SAC(
        "MultiInputPolicy",
        env,
        learning_starts=8,
        batch_size=8,
        buffer_size=200,
        policy_kwargs=dict(features_extractor_class=SARLExtractor, net_arch=[32]),
        seed=0,
        device="cpu",
    )

    def state(module):
        return [p.detach().clone() for p in module.parameters()]

    actor, critic = state(model.policy.actor), state(model.policy.critic)
    model.learn(24, callback=CriticWarmUp(1000))
    assert all(th.equal(a, b) for a, b in zip(actor, state(model.policy.actor)))
    assert not all(th.equal(a, b) for a, b in zip(critic, state(model.policy.critic)))
    assert all(p.requires_grad for p in model.policy.parameters())
    model.learn(24, callback=CriticWarmUp(0), reset_num_timesteps=False)  # the warm-up is over: the actor learns
    assert not all(th.equal(a, b) for a, b in zip(actor, state(model.policy.actor)))


def test_orca_cloning_callback_clones_when_learn_starts_and_only_once(monkeypatch):
    """The callback rl-zoo3 runs a recipe's bc_* keys with: the model is cloned before its first
    env step (above chance on its demonstrations),
    and a later learn() on the same model does not clone again."""
    import sb3_crowd.model_free as model_free
    from sb3_crowd.model_free import ORCACloning

    env = make_crowd_vec_env(ENV_ID, n_envs=2, seed=0)
    model = sb3.PPO(
        "MultiInputPolicy", env, n_steps=16, batch_size=16, n_epochs=1, seed=0, device="cpu",
        policy_kwargs=dict(features_extractor_class=SARLExtractor),
    )  # fmt: skip
    calls = []
    real = model_free.clone_orca

    def counted(m, *args, **kwargs):
        assert m.num_timesteps == 0  # before the first env step
        calls.append(kwargs["seed"])
        return real(m, *args, **kwargs)

    monkeypatch.setattr(model_free, "clone_orca", counted)
    cloning = ORCACloning(ENV_ID, bc_episodes=30, bc_epochs=3, verbose=0)
    model.learn(32, callback=cloning)
    assert calls == [0] and cloning.record["kind"] == "discrete" and cloning.record["seconds"] > 0
    assert cloning.record["demo_episodes"] > 0 and cloning.record["train_accuracy"] > 2 / 81  # above chance
    model.learn(32, callback=ORCACloning(ENV_ID, bc_episodes=30), reset_num_timesteps=False)
    assert calls == [0]
    with pytest.raises(ValueError, match=r"unknown behaviour-cloning keys \['bc_epoch'\]"):
        ORCACloning(ENV_ID, bc_epoch=3)


def test_behaviour_clone_checks_its_input(demos):
    model = _model("ppo", velocity=False)
    with pytest.raises(ValueError, match="epochs must be an integer >= 1"):
        behaviour_clone(model, demos["discrete"], epochs=0, batch_size=8, learning_rate=1e-3)
    with pytest.raises(ValueError, match=r"held_out must be in \[0, 1\)"):
        behaviour_clone(model, demos["discrete"], epochs=1, batch_size=8, learning_rate=1e-3, held_out=1.0)
    ten = collect_demonstrations(env_config(ENV_ID, human_num=10), 2)
    with pytest.raises(ValueError, match="demos: observation 'humans'"):
        behaviour_clone(model, ten, epochs=1, batch_size=8, learning_rate=1e-3)
    record = behaviour_clone(model, demos["discrete"], epochs=1, batch_size=512, learning_rate=1e-3, held_out=0)
    assert record["held_out_accuracy"] is None and record["held_out_transitions"] == 0


# -- the command line ------------------------------------------------------------------------------
def test_cli_trains_ppo_then_evaluates_its_model(tmp_path, capsys):
    from sb3_crowd.cli import main

    out = tmp_path / "ppo"
    argv = ["train", "--algo", "ppo", "--env", ENV_ID, "--out", str(out), "--timesteps", "32", "--n-envs", "2"]
    argv += [
        "--hyperparams",
        "n_steps=16",
        "batch_size=16",
        "n_epochs=1",
        "bc_episodes=4",
        "bc_epochs=1",
        "bc_dagger_episodes=2",
    ]
    argv += ["--val-cases", "3", "--val-freq", "16", "--threads", "1", "--no-progress", "--verbose", "0"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert '"algo": "ppo"' in printed and "selected model" in printed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["behaviour_cloning"]["epochs"] == 1 and summary["timesteps"] == 32
    result = tmp_path / "eval.json"
    argv = ["eval", "--model", str(out / "model.zip"), "--episodes", "5", "--no-progress", "--json", str(result)]
    assert main(argv) == 0
    assert f"{ENV_ID}: 5 test cases" in capsys.readouterr().out
    metrics = json.loads(result.read_text())
    assert metrics["episodes"] == 5
    assert metrics["success_rate"] + metrics["collision_rate"] + metrics["timeout_rate"] == pytest.approx(1.0)


def test_eval_gives_a_sac_model_its_velocity_actions(tmp_path, capsys):
    from sb3_crowd.cli import main

    out = tmp_path / "sac"
    # env_kwargs of the overrides (--human-model) add to the recipe's velocity actions
    overrides = dict(n_timesteps=8, env_kwargs={"human_model": "social_force"}, **TINY["sac"])
    summary = train("sac", "sarl", ENV_ID, str(out), overrides=overrides, **{**RUN, "val_freq": 0})
    assert summary["env_kwargs"] == {"action_type": "velocity", "human_model": "social_force", **PROGRESS}
    assert main(["eval", "--model", str(out / "model.zip"), "--episodes", "2", "--no-progress"]) == 0
    assert f"{ENV_ID}: 2 test cases" in capsys.readouterr().out


def test_a_budget_stops_the_run(tmp_path):
    from sb3_crowd.budget import Budget

    out = tmp_path / "budget"
    summary = train(
        "a2c",
        "sarl",
        ENV_ID,
        str(out),
        overrides=dict(n_timesteps=10**6, **TINY["a2c"]),
        budget=Budget(2.0, validations=1),
        **{**RUN, "val_freq": None},
    )
    spent = json.loads((out / "budget.json").read_text())
    assert spent["stopped_by_budget"] and spent["train_seconds"] >= 2.0
    assert 0 < summary["timesteps"] < 10**6
    assert [p["timesteps"] for p in summary["history"]] == [0, summary["timesteps"]]


def test_sac_models_render_and_report_with_velocity_actions(tmp_path):
    from sb3_crowd.cli import main
    from sb3_crowd.report import make_report
    from sb3_crowd.visualize import resolve_policy

    out = tmp_path / "sac"
    train("sac", "sarl", ENV_ID, str(out), overrides=dict(n_timesteps=32, **TINY["sac"]), **RUN)
    model = str(out / "model.zip")
    assert resolve_policy(model).overrides == {"action_type": "velocity"}
    picture = tmp_path / "sac.png"
    assert main(["render", "--model", model, "--out", str(picture)]) == 0
    assert picture.stat().st_size > 0
    report = make_report([model], ENV_ID, tmp_path / "report", episodes=2, worst=1, animation=False, progress=False)
    assert (tmp_path / "report" / "index.html").is_file() and report["runs"]


def test_an_sb3_entrys_patience_is_read_by_the_cli_not_passed_to_the_algorithm(tmp_path):
    """``patience`` in an SB3 entry (what ``sb3-crowd train`` stops with, through
    ``recipe_patience``) never reaches the SB3 constructor, and the run records the patience it
    was given."""
    out = tmp_path / "a2c"
    train("a2c", "sarl", ENV_ID, str(out), overrides=dict(n_timesteps=64, patience=0, **TINY["a2c"]), patience=2, **RUN)
    assert json.loads((out / "hyperparameters.json").read_text())["patience"] == 2
