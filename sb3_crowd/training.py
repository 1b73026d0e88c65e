"""Resumable training runs: hyperparameters from zoo_configs/, validation-based model selection.

``train("dvl", "sarl", "CrowdNav/CircleCrossing-v0", "runs/sarl")`` (or ``sb3-crowd train``)
writes into the run directory:

- ``model.zip``: the model with the best validation reward (the one to evaluate and ship);
- ``checkpoint.zip`` + ``replay_buffer.pkl``: the latest state, written atomically; rerunning
  with the same directory resumes from them;
- ``validation.jsonl``: the learning curve (validation success, collision, time and reward
  against env steps and wall-clock seconds); ``logs/``: SB3 logs (stdout, CSV, tensorboard);
- ``hyperparameters.json`` and ``summary.json`` (wall-clock of imitation and of the whole run).
"""

from __future__ import annotations

import importlib.resources
import json
import os
import time
from typing import Any, Dict, Optional

import yaml

POLICIES = {"sarl": "SARLPolicy", "lm_sarl": "LMSARLPolicy", "lstm_rl": "LSTMRLPolicy", "cadrl": "CADRLPolicy"}
#: Keys of an rl-zoo3 entry that are not algorithm arguments.
_ZOO_KEYS = ("policy", "n_timesteps", "n_envs", "policy_kwargs", "env_kwargs")


def config_path(algo: str, config: Optional[str] = None) -> str:
    """The YAML file of a named config (``None``: the fast default, ``"paper"``) or a path."""
    if config is not None and os.path.isfile(config):
        return config
    name = f"{algo}.yml" if config in (None, "fast") else f"{algo}_{config}.yml"
    path = importlib.resources.files("sb3_crowd.zoo_configs").joinpath(name)
    if not path.is_file():
        raise FileNotFoundError(f"no hyperparameter file {config!r} (looked for {name} in zoo_configs/)")
    return str(path)


def load_hyperparameters(algo: str, env_id: str, config: Optional[str] = None,
                         overrides: Optional[Dict[str, Any]] = None) -> Dict[str, Any]:
    """The rl-zoo3 entry of ``env_id`` in the config file, with ``overrides`` applied."""
    path = config_path(algo, config)
    with open(path) as f:
        table = yaml.safe_load(f) or {}
    if env_id not in table:
        raise ValueError(f"{path}: no entry for env id {env_id!r} (entries: {sorted(table)})")
    params = dict(table[env_id])
    params.update(overrides or {})
    return params


def parse_schedule(name: str, value: str):
    """rl-zoo3's schedule strings: ``"lin_0.001"`` decays linearly from 0.001 to 0 over training."""
    from stable_baselines3.common.utils import LinearSchedule

    if value.startswith("lin_"):
        return LinearSchedule(float(value[4:]), 0.0, 1.0)
    try:
        return float(value)
    except ValueError:
        raise ValueError(f"{name}: expected a number or 'lin_<number>', got {value!r}") from None


def _validate_params(params: Dict[str, Any], path_hint: str) -> None:
    import inspect

    from sb3_crowd.dvl import DVL

    accepted = set(inspect.signature(DVL.__init__).parameters) - {"self", "policy", "env"}
    unknown = sorted(set(params) - accepted - set(_ZOO_KEYS))
    if unknown:
        raise ValueError(f"{path_hint}: unknown hyperparameter(s) {unknown} for DVL")


def train(algo: str = "dvl", policy: str = "sarl", env_id: str = "CrowdNav/CircleCrossing-v0",
          out: str = "runs/sarl", *, config: Optional[str] = None, seed: int = 0,
          overrides: Optional[Dict[str, Any]] = None, val_freq: Optional[float] = None,
          val_cases: int = 500, threads: Optional[int] = None, progress_bar: bool = True,
          snapshots: bool = False, verbose: int = 1) -> Dict[str, Any]:
    """Train (or resume) a run in ``out``; returns the summary written to ``summary.json``."""
    import torch as th
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import VecMonitor

    from sb3_crowd.callbacks import CheckpointCallback, ValidationCallback
    from sb3_crowd.dvl import DVL
    from sb3_crowd.vec_env import make_crowd_vec_env

    if algo != "dvl":
        raise ValueError(f"unknown algo {algo!r} (available: dvl)")
    if policy not in POLICIES:
        raise ValueError(f"unknown policy {policy!r} for dvl (available: {sorted(POLICIES)})")
    if threads:
        th.set_num_threads(int(threads))
    params = load_hyperparameters(algo, env_id, config, overrides)
    _validate_params(params, config_path(algo, config))
    params["policy"] = POLICIES[policy] if "policy" not in (overrides or {}) else params["policy"]
    n_timesteps = int(float(params.pop("n_timesteps")))
    n_envs = int(params.pop("n_envs", 1))
    policy_name = params.pop("policy")
    policy_kwargs = params.pop("policy_kwargs", None)
    if isinstance(policy_kwargs, str):
        policy_kwargs = eval(policy_kwargs, {"dict": dict})  # rl-zoo3 writes policy_kwargs as a string
    env_kwargs = params.pop("env_kwargs", None) or {}
    for key in ("learning_rate",):
        if isinstance(params.get(key), str):
            params[key] = parse_schedule(key, params[key])
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "hyperparameters.json"), "w") as f:
        json.dump(dict(algo=algo, policy=policy_name, env=env_id, seed=seed, n_timesteps=n_timesteps,
                       n_envs=n_envs, config=config_path(algo, config), **params), f, indent=2, default=str)

    env = VecMonitor(make_crowd_vec_env(env_id, n_envs=n_envs, seed=seed, **env_kwargs))
    checkpoint = os.path.join(out, "checkpoint.zip")
    buffer_path = os.path.join(out, "replay_buffer.pkl")
    resumed = os.path.exists(checkpoint)
    if resumed:
        model = DVL.load(checkpoint, env=env, device="cpu")
        if os.path.exists(buffer_path):
            model.load_replay_buffer(buffer_path)
        if verbose:
            print(f"resuming {out} at {model.num_timesteps} steps")
    else:
        model = DVL(policy_name, env, policy_kwargs=policy_kwargs, seed=seed, verbose=0, device="cpu", **params)
    model.set_logger(configure(os.path.join(out, "logs"), ["csv", "tensorboard"] + (["stdout"] if verbose > 1 else [])))
    val_freq = int(val_freq) if val_freq else max(n_timesteps // 8, n_envs)
    callbacks = [
        ValidationCallback(env_id, eval_freq=val_freq, n_cases=val_cases, save_dir=out, snapshots=snapshots,
                           verbose=verbose, **env_kwargs),
        CheckpointCallback(out, save_freq=val_freq),
    ]
    start = time.perf_counter()
    remaining = max(n_timesteps - model.num_timesteps, 0)
    if remaining > 0 or not resumed:
        model.learn(remaining, callback=callbacks, progress_bar=progress_bar, reset_num_timesteps=not resumed)
    callbacks[1].save()
    seconds = time.perf_counter() - start
    history = callbacks[0].history
    summary_path = os.path.join(out, "summary.json")
    previous = json.load(open(summary_path)) if resumed and os.path.exists(summary_path) else {}
    summary = {
        "env": env_id, "policy": policy_name, "seed": seed, "timesteps": int(model.num_timesteps),
        "episodes": int(model._episode_num), "wall_clock_s": previous.get("wall_clock_s", 0.0) + seconds,
        "pretrain_s": model.wall_clock["pretrain"] or previous.get("pretrain_s", 0.0),
        "best_val_reward": callbacks[0].best_reward, "model": os.path.join(out, "model.zip"),
        "history": history,
    }
    with open(summary_path, "w") as f:
        json.dump(summary, f, indent=2)
    env.close()
    return summary
