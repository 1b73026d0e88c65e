"""Resumable training runs: hyperparameters from zoo_configs/, validation-based model selection.

``train("dvl", "sarl", "CrowdNav/CircleCrossing-v0", "runs/sarl")`` (or ``sb3-crowd train``)
writes into the run directory:

- ``model.zip``: the selected model, the one with the best validation score
  (:func:`sb3_crowd.callbacks.selection_score`: val success rate + reward); evaluate and ship it;
- ``checkpoint.zip`` + ``replay_buffer.pkl``: the latest state, written atomically; rerunning
  with the same directory resumes from them;
- ``validation.jsonl``: the learning curve (validation success, collision, time and reward
  against env steps and wall-clock seconds); ``logs/``: SB3 logs (stdout, CSV, tensorboard);
- ``hyperparameters.json`` and ``summary.json`` (wall-clock of imitation and of the whole run, the
  selected model's validation point as ``selected``).
"""

from __future__ import annotations

import json
import os
import time
from typing import TYPE_CHECKING, Any, Dict, Optional

if TYPE_CHECKING:
    from sb3_crowd.budget import Budget

#: Default number of validations over a run (val_freq = n_timesteps // this). Quality swings between
#: checkpoints, so frequent validation on all 500 val cases is what makes selection reliable.
VALIDATIONS_PER_RUN = 16

#: Names that moved to :mod:`sb3_crowd.hyperparams` / :mod:`sb3_crowd.methods`, still importable
#: from here for one release (with a ``DeprecationWarning``).
_MOVED = {
    "load_hyperparameters": ("sb3_crowd.hyperparams", "load_entry"),
    "apply_method": ("sb3_crowd.hyperparams", "apply_method"),
    "config_path": ("sb3_crowd.hyperparams", "config_path"),
    "parse_schedule": ("sb3_crowd.hyperparams", "parse_schedule"),
}


def __getattr__(name: str):
    import importlib
    import warnings

    if name in _MOVED:
        module, new = _MOVED[name]
        warnings.warn(f"sb3_crowd.training.{name} is deprecated: use {module}.{new}", DeprecationWarning, stacklevel=2)
        return getattr(importlib.import_module(module), new)
    if name in ("METHODS", "POLICIES"):
        from sb3_crowd.methods import methods

        warnings.warn(
            f"sb3_crowd.training.{name} is deprecated: use sb3_crowd.methods.methods()",
            DeprecationWarning,
            stacklevel=2,
        )
        if name == "POLICIES":
            return {n: m.policy.__name__ for n, m in methods().items()}
        return {n: m.changes for n, m in methods().items()}
    raise AttributeError(f"module 'sb3_crowd.training' has no attribute {name!r}")


def validation_env_kwargs(env_kwargs: Dict[str, Any]) -> Dict[str, Any]:
    """Validation runs on the env id's own crowd (the test setting), whatever the training crowd.

    CADRL trains with ``human_num=1`` (its method entry) but is selected, like every method, on
    the five-human validation cases; the other env kwargs (``max_humans``, ...) are kept.
    """
    return {k: v for k, v in env_kwargs.items() if k != "human_num"}


def train(
    algo: str = "dvl",
    policy: str = "sarl",
    env_id: str = "CrowdNav/CircleCrossing-v0",
    out: str = "runs/sarl",
    *,
    config: Optional[str] = None,
    seed: int = 0,
    overrides: Optional[Dict[str, Any]] = None,
    val_freq: Optional[float] = None,
    val_cases: int = 500,
    threads: Optional[int] = None,
    progress_bar: bool = True,
    snapshots: bool = False,
    verbose: int = 1,
    callbacks: Optional[list] = None,
    budget: Optional[float | Budget] = None,
) -> Dict[str, Any]:
    """Train (or resume) a run in ``out``; returns the summary written to ``summary.json``.

    ``callbacks``: more SB3 callbacks for ``learn()``, after the run's own. ``budget``: stop
    ``learn()`` after that many seconds of training (wall-clock, validation excluded), or a
    :class:`sb3_crowd.budget.Budget` (CPU clock, number of validations, schedules over the
    budget); validation then runs at equally spaced times over the budget instead of every
    ``val_freq`` steps, and ``budget.json`` records how the budget was spent. The recipe's
    ``n_timesteps`` still caps the run.
    """
    import torch as th
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import VecMonitor

    from sb3_crowd.callbacks import (
        AtomicCheckpointCallback,
        ValidationCallback,
        recover_checkpoint,
        selection_score,
        write_json_atomic,
    )
    from sb3_crowd.dvl import DVL
    from sb3_crowd.hyperparams import config_path, load_entry, parse_policy_kwargs, parse_schedule, validate_entry
    from sb3_crowd.methods import get_method, methods
    from sb3_crowd.vec_env import make_crowd_vec_env

    if algo != "dvl":
        raise ValueError(f"unknown algo {algo!r} (available: dvl)")
    if policy not in methods():
        raise ValueError(f"unknown policy {policy!r} for dvl (available: {', '.join(methods())})")
    get_method(policy)
    if threads:
        th.set_num_threads(int(threads))
    params = load_entry(algo, env_id, config, overrides, method=policy)
    params = validate_entry(params, config_path(algo, config, policy), env_id, overrides, algo=algo)
    n_timesteps = int(float(params.pop("n_timesteps")))
    n_envs = int(params.pop("n_envs", 1))
    policy_name = params.pop("policy")
    policy_kwargs = params.pop("policy_kwargs", None)
    if isinstance(policy_kwargs, str):  # rl-zoo3 writes policy_kwargs as a string
        policy_kwargs = parse_policy_kwargs(policy_kwargs, config_path(algo, config, policy))
    env_kwargs = params.pop("env_kwargs", None) or {}
    for key in ("learning_rate",):
        if isinstance(params.get(key), str):
            params[key] = parse_schedule(key, params[key])
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "hyperparameters.json"), "w") as f:
        json.dump(
            dict(
                algo=algo,
                policy=policy_name,
                env=env_id,
                seed=seed,
                n_timesteps=n_timesteps,
                n_envs=n_envs,
                config=config_path(algo, config, policy),
                env_kwargs=env_kwargs,
                policy_kwargs=policy_kwargs,
                **params,
            ),
            f,
            indent=2,
            default=str,
        )

    env = VecMonitor(make_crowd_vec_env(env_id, n_envs=n_envs, seed=seed, **env_kwargs))
    checkpoint = os.path.join(out, "checkpoint.zip")
    buffer_path = os.path.join(out, "replay_buffer.pkl")
    recover_checkpoint(out)  # finish or discard a checkpoint save that a kill interrupted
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
    val_freq = int(val_freq) if val_freq else max(n_timesteps // VALIDATIONS_PER_RUN, n_envs)
    from sb3_crowd.budget import BudgetCallback

    callbacks = [
        ValidationCallback(
            env_id,
            eval_freq=val_freq,
            n_cases=val_cases,
            save_dir=out,
            snapshots=snapshots,
            verbose=verbose,
            **validation_env_kwargs(env_kwargs),
        )
        if budget is None
        else BudgetCallback(
            env_id,
            budget,
            n_cases=val_cases,
            save_dir=out,
            snapshots=snapshots,
            verbose=verbose,
            **validation_env_kwargs(env_kwargs),
        ),
        AtomicCheckpointCallback(out, save_freq=val_freq),
        *(callbacks or []),
    ]
    start = time.perf_counter()
    remaining = max(n_timesteps - model.num_timesteps, 0)
    if remaining > 0 or not resumed:
        model.learn(remaining, callback=callbacks, progress_bar=progress_bar, reset_num_timesteps=not resumed)
        callbacks[1].save()
    else:  # killed after its last checkpoint: nothing to train, read the curve back for the summary
        callbacks[0].init_callback(model)
    seconds = time.perf_counter() - start
    history = callbacks[0].history
    summary_path = os.path.join(out, "summary.json")
    previous = _read_summary(summary_path) if resumed else {}
    summary = {
        "env": env_id,
        "policy": policy_name,
        "seed": seed,
        "timesteps": int(model.num_timesteps),
        "episodes": int(model._episode_num),
        "wall_clock_s": previous.get("wall_clock_s", 0.0) + seconds,
        "pretrain_s": model.wall_clock["pretrain"] or previous.get("pretrain_s", 0.0),
        "selected": max(history, key=selection_score) if history else None,
        "model": os.path.join(out, "model.zip"),
        "history": history,
    }
    write_json_atomic(summary_path, summary, indent=2)  # a kill never truncates it
    env.close()
    return summary


def _read_summary(path: str) -> Dict[str, Any]:
    """The previous summary of a resumed run ({} if absent or unreadable, e.g. cut by a kill)."""
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError):
        return {}
