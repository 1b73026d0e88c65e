"""Standard SB3 algorithms with the crowd extractors, and the equal-budget benchmark's smoke run.

Already covered elsewhere: PPO and DQN learn a few steps with ``SARLExtractor`` on the gym env id
(tests/test_dvl.py) and run ``zoo_configs/ppo.yml``/``dqn.yml`` through rl-zoo3 (tests/test_zoo.py).
Here: A2C too, the LSTM-RL extractor, the batched ``make_crowd_vec_env``, gradients reaching the
extractor, save/load giving the same actions and the same evaluated episodes, ``evaluate()`` on the
reference cases, SAC and PPO on ``action_type="velocity"``, and benchmarks/bench_sb3_algorithms.py
(its budget callback, and a ``--quick`` run: results files, caching, restart of a killed run).
"""

import importlib.util
import json
import os
import pathlib
import time

import numpy as np
import pytest
import stable_baselines3 as sb3
import torch as th

from sb3_crowd.evaluation import evaluate
from sb3_crowd.extractors import LSTMRLExtractor, SARLExtractor
from sb3_crowd.vec_env import make_crowd_vec_env

ENV_ID = "CrowdNav/CircleCrossing-v0"
BENCH = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "bench_sb3_algorithms.py"

#: A few hundred steps' worth of each algorithm (updates happen within them).
TINY = {
    "A2C": dict(n_steps=8),
    "PPO": dict(n_steps=32, batch_size=64, n_epochs=2),
    "DQN": dict(learning_starts=64, batch_size=32, train_freq=1, target_update_interval=50, buffer_size=2000),
    "SAC": dict(learning_starts=64, batch_size=32, buffer_size=2000),
}


@pytest.fixture(autouse=True)
def one_thread():
    threads = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(threads)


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
    model = cls("MultiInputPolicy", env, policy_kwargs=dict(features_extractor_class=extractor), seed=0,
                device="cpu", **TINY[algo])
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
    model = cls("MultiInputPolicy", env, policy_kwargs=dict(features_extractor_class=SARLExtractor), seed=0,
                device="cpu", **TINY[algo])
    before = snapshot(extractors_of(model))
    model.learn(200)
    assert changed(before, extractors_of(model)), "no gradient reached the crowd extractor"
    actions = check_round_trip(model, cls, tmp_path, env, SARLExtractor, action_type="velocity")
    assert actions.shape[1:] == (2,) and np.isfinite(actions).all() and (np.abs(actions) <= 1.0).all()
    env.close()


# -- benchmarks/bench_sb3_algorithms.py ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_sb3_algorithms", BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_budget_callback_stops_learn_and_runs_the_schedules_over_the_budget(bench, tmp_path):
    env = make_crowd_vec_env(ENV_ID, n_envs=2, seed=0)
    model = sb3.DQN("MultiInputPolicy", env, policy_kwargs=dict(features_extractor_class=SARLExtractor), seed=0,
                    device="cpu", exploration_fraction=0.5, exploration_final_eps=0.05, **TINY["DQN"])
    callback = bench.budget_callback_class()(ENV_ID, n_cases=2, save_dir=str(tmp_path), budget=1.0, validations=2)
    start = time.perf_counter()
    model.learn(10 ** 9, callback=callback)  # the budget, not the steps, ends it
    assert time.perf_counter() - start < 30
    report = callback.report()
    assert report["stopped_by_budget"] and 1.0 <= report["train_seconds"] < 5.0
    assert type(model) is sb3.DQN  # the clock-driven class is gone once learn() returns
    assert report["progress_remaining_at_end"] < 0.05 and model.exploration_rate == pytest.approx(0.05)
    # validations: at the start, at the mark half-way, at the end; clock paused meanwhile
    assert [p["timesteps"] for p in callback.history][0] == 0 and len(callback.history) == 3
    assert all(0 <= p["train_seconds"] <= report["train_seconds"] for p in callback.history)
    assert os.path.isfile(tmp_path / "model.zip")
    env.close()


def test_benchmark_quick_run_caches_and_restarts(bench, tmp_path, capsys):
    root, results = str(tmp_path / "runs"), str(tmp_path / "results")
    args = ["--quick", "--root", root, "--results", results]
    assert bench.main(args) == 0
    with open(os.path.join(results, "sb3_algorithms.json")) as f:
        report = json.load(f)
    md = open(os.path.join(results, "sb3_algorithms.md")).read()
    assert "--quick" in report["command"] and "Smoke run" in md
    assert [r["algo"] for r in report["runs"]] == ["dvl", "ppo", "dqn"]
    budget = report["settings"]["budget"]
    for run in report["runs"]:
        assert run["stopped_by_budget"] and budget <= run["train_seconds"] < budget + 15, run["algo"]
        assert run["timesteps"] > 0 and len(run["history"]) >= 2
        for kind in ("final", "selected"):
            m = run["test"][kind]
            assert m["episodes"] == bench.QUICK["episodes"]
            assert m["success_rate"] + m["collision_rate"] + m["timeout_rate"] == pytest.approx(1.0)
        assert os.path.isfile(run["final_model"]) and os.path.isfile(run["selected_model"])
        assert f"| {bench.LABELS[run['algo']]} | 0 | final |" in md
    by_algo = {r["algo"]: r for r in report["runs"]}
    assert by_algo["dqn"]["progress_remaining_at_end"] < 0.05  # --schedule time: schedules ran to the end
    assert by_algo["dvl"]["pretrain_seconds"] > 0  # ORCA imitation, inside the budget

    # a rerun reads the finished runs and their cached test evaluations: nothing is trained again
    run_dirs = {r["algo"]: os.path.dirname(r["final_model"]) for r in report["runs"]}
    stamps = {a: os.path.getmtime(os.path.join(d, "trained.json")) for a, d in run_dirs.items()}
    assert bench.main(args) == 0
    assert {a: os.path.getmtime(os.path.join(d, "trained.json")) for a, d in run_dirs.items()} == stamps
    assert "trained already" in capsys.readouterr().out

    # a killed run (no trained.json) is trained again from scratch; the others are kept
    os.remove(os.path.join(run_dirs["dqn"], "trained.json"))
    open(os.path.join(run_dirs["dqn"], "leftover"), "w").close()
    assert bench.main(args + ["--algos", "ppo", "dqn"]) == 0
    assert not os.path.exists(os.path.join(run_dirs["dqn"], "leftover"))
    assert os.path.getmtime(os.path.join(run_dirs["ppo"], "trained.json")) == stamps["ppo"]
    with open(os.path.join(results, "sb3_algorithms.json")) as f:
        assert [r["algo"] for r in json.load(f)["runs"]] == ["ppo", "dqn"]

    # --schedule steps: the recipe's step-based schedules, cut at the budget (they barely start)
    assert bench.main(args + ["--algos", "dqn", "--schedule", "steps"]) == 0
    with open(os.path.join(results, "sb3_algorithms.json")) as f:
        (steps_run,) = json.load(f)["runs"]
    assert steps_run["stopped_by_budget"] and steps_run["progress_remaining_at_end"] > 0.9
    assert os.path.dirname(steps_run["final_model"]) != run_dirs["dqn"]

    # other settings in the same directory are refused rather than mixed up
    with pytest.raises(ValueError, match="other settings"):
        bench.main(args + ["--validations", "3", "--algos", "ppo"])
