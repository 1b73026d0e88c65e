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

#: The DVL methods and what each changes in the shared recipe: ``zoo_configs/dvl.yml`` holds the
#: fast recipe (with SARL), ``zoo_configs/dvl_<method>.yml`` is that recipe with these changes
#: (generated: ``python -m sb3_crowd.zoo configs``; tests/test_zoo.py checks they are in sync).
#: CADRL is trained with one human in five observation slots, so its model runs in the 5-human envs.
METHODS: Dict[str, Dict[str, Any]] = {
    "sarl": {"policy": "SARLPolicy"},
    "lm_sarl": {"policy": "LMSARLPolicy"},
    "lstm_rl": {"policy": "LSTMRLPolicy"},
    "cadrl": {"policy": "CADRLPolicy", "env_kwargs": {"human_num": 1, "max_humans": 5}},
}
POLICIES = {name: method["policy"] for name, method in METHODS.items()}
#: Default number of validations over a run (val_freq = n_timesteps // this). Quality swings between
#: checkpoints, so frequent validation on all 500 val cases is what makes selection reliable.
VALIDATIONS_PER_RUN = 16
#: Keys of an rl-zoo3 entry that are not algorithm arguments.
_ZOO_KEYS = ("policy", "n_timesteps", "n_envs", "policy_kwargs", "env_kwargs")


def validation_env_kwargs(env_kwargs: Dict[str, Any]) -> Dict[str, Any]:
    """Validation runs on the env id's own crowd (the test setting), whatever the training crowd.

    CADRL trains with ``human_num=1`` (SPEC.md) but is selected, like every method, on the
    five-human validation cases; the other env kwargs (``max_humans``, ...) are kept.
    """
    return {k: v for k, v in env_kwargs.items() if k != "human_num"}


def config_path(algo: str, config: Optional[str] = None, policy: Optional[str] = None) -> str:
    """The YAML file of a named config (``None``: the fast default, ``"paper"``) or a path.

    With a ``policy`` (method) other than ``"sarl"``, the method's own file of the named config is
    preferred (``dvl_cadrl.yml`` for the fast recipe) when there is one; otherwise the shared file
    (``dvl_paper.yml``), to which :func:`load_hyperparameters` applies the method's changes.
    """
    if config is not None and os.path.isfile(config):
        return config
    base = algo if config in (None, "fast") else f"{algo}_{config}"
    names = ([f"{base}_{policy}.yml"] if policy not in (None, "sarl") else []) + [f"{base}.yml"]
    files = importlib.resources.files("sb3_crowd.zoo_configs")
    for name in names:
        path = files.joinpath(name)
        if path.is_file():
            return str(path)
    raise FileNotFoundError(f"no hyperparameter file {config!r} (looked for {' or '.join(names)} in zoo_configs/)")


def apply_method(params: Dict[str, Any], method: str) -> Dict[str, Any]:
    """``params`` (an rl-zoo3 entry) with the changes of DVL method ``method`` (:data:`METHODS`).

    Sets ``policy``; the method's ``env_kwargs`` are merged over the entry's (the method's win).
    Idempotent, so applying it to ``dvl_<method>.yml``'s own entries changes nothing.
    """
    if method not in METHODS:
        raise ValueError(f"unknown policy {method!r} for dvl (available: {sorted(METHODS)})")
    out = dict(params)
    for key, value in METHODS[method].items():
        out[key] = {**(out.get(key) or {}), **value} if key == "env_kwargs" else value
    return out


def load_hyperparameters(algo: str, env_id: str, config: Optional[str] = None,
                         overrides: Optional[Dict[str, Any]] = None, policy: Optional[str] = None) -> Dict[str, Any]:
    """The rl-zoo3 entry of ``env_id`` in the config file, for ``policy`` (a DVL method, see
    :data:`METHODS`; ``None``: the entry as written), with ``overrides`` applied last."""
    path = config_path(algo, config, policy)
    try:
        with open(path) as f:
            table = yaml.safe_load(f) or {}
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: not valid YAML ({exc})") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a text (YAML) file ({exc})") from None
    if not isinstance(table, dict):
        raise ValueError(f"{path}: expected a mapping of env ids to hyperparameters, got a {type(table).__name__}")
    if env_id not in table:
        raise ValueError(f"{path}: no entry for env id {env_id!r} (entries: {sorted(map(str, table))})")
    if not isinstance(table[env_id], dict):
        raise ValueError(f"{path}: the entry of {env_id!r} must be a mapping of hyperparameters, "
                         f"got {table[env_id]!r}")
    params = dict(table[env_id])
    if policy is not None and algo == "dvl":
        params = apply_method(params, policy)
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


def _validate_params(params: Dict[str, Any], path_hint: str, env_id: Optional[str] = None,
                     overrides: Optional[Dict[str, Any]] = None) -> Dict[str, Any]:
    """Check the names and types of an entry: one clear ``ValueError`` naming the file and the key.

    Returns the entry with YAML's number quirks normalised (``1e-3`` is a string in YAML 1.1,
    ``!!float 1e5`` a float where an int is meant); ``env_kwargs`` are checked against the env's
    config fields.
    """
    import inspect
    import numbers

    from sb3_crowd.dvl import DVL

    signature = inspect.signature(DVL.__init__).parameters
    accepted = set(signature) - {"self", "policy", "env"}
    unknown = sorted(set(params) - accepted - set(_ZOO_KEYS))
    if unknown:
        raise ValueError(f"{path_hint}: unknown hyperparameter(s) {unknown} for DVL")
    out = dict(params)

    def where(key: str) -> str:
        return f"{path_hint}: hyperparameter {key!r}" + (" (from the overrides)" if key in (overrides or {}) else "")

    def as_float(key: str, value: Any) -> float:
        if isinstance(value, str):
            try:
                value = float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise ValueError(f"{where(key)} must be a number, got {value!r}")
        return float(value)

    def as_int(key: str, value: Any) -> int:
        number = as_float(key, value)
        if number != number or number in (float("inf"), float("-inf")) or number != int(number):
            raise ValueError(f"{where(key)} must be an integer, got {value!r}")
        return int(number)

    for key, value in params.items():
        if key in ("n_timesteps", "n_envs"):
            out[key] = as_int(key, value)
            if out[key] < 1:
                raise ValueError(f"{where(key)} must be >= 1, got {value!r}")
        elif key == "policy":
            if not isinstance(value, str):
                raise ValueError(f"{where(key)} must be a policy name, got {value!r}")
        elif key == "policy_kwargs":
            if value is not None and not isinstance(value, (dict, str)):
                raise ValueError(f"{where(key)} must be a mapping (or a 'dict(...)' string), got {value!r}")
        elif key == "env_kwargs":
            if value is None:
                continue
            if not isinstance(value, dict):
                raise ValueError(f"{where(key)} must be a mapping of env settings, got {value!r}")
            if env_id is not None:
                from sb3_crowd.evaluation import env_config

                try:
                    env_config(env_id, **value)
                except (TypeError, ValueError) as exc:
                    raise ValueError(f"{where(key)}: {exc}") from None
        elif key == "learning_rate" and isinstance(value, str):
            try:
                parse_schedule(key, value)
            except ValueError as exc:
                raise ValueError(f"{path_hint}: hyperparameter {exc}") from None
        elif key == "train_freq" and isinstance(value, (list, tuple)):
            if len(value) != 2 or value[1] not in ("step", "episode"):
                raise ValueError(f"{where(key)} must be an int or [int, 'step' or 'episode'], got {value!r}")
            out[key] = (as_int(key, value[0]), value[1])
        else:
            default = signature[key].default
            if value is None and default is None:
                continue
            if isinstance(default, bool):
                if not isinstance(value, bool):
                    raise ValueError(f"{where(key)} must be true or false, got {value!r}")
            elif isinstance(default, int) or key in ("train_freq", "seed"):
                out[key] = as_int(key, value)
            elif isinstance(default, float) or key in ("learning_rate", "il_safety_space"):
                out[key] = as_float(key, value)
            elif isinstance(default, str) and not isinstance(value, str):
                raise ValueError(f"{where(key)} must be a string, got {value!r}")
            elif key in ("replay_buffer_kwargs",) and not isinstance(value, dict):
                raise ValueError(f"{where(key)} must be a mapping, got {value!r}")
    return out


def _parse_policy_kwargs(text: str, path_hint: str) -> Dict[str, Any]:
    """rl-zoo3's ``policy_kwargs`` string (``"dict(net_arch=[150, 100])"``) without ``eval`` of
    arbitrary code: only ``dict(...)`` calls and literals (numbers, strings, lists, tuples, dicts)."""
    import ast

    allowed = (ast.Expression, ast.Call, ast.Name, ast.Load, ast.keyword, ast.Constant, ast.List, ast.Tuple,
               ast.Dict, ast.UnaryOp, ast.USub, ast.UAdd)
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError as exc:
        raise ValueError(f"{path_hint}: policy_kwargs {text!r} is not a Python expression ({exc.msg})") from None
    for node in ast.walk(tree):
        if (not isinstance(node, allowed) or (isinstance(node, ast.Name) and node.id != "dict")
                or (isinstance(node, ast.Call) and not (isinstance(node.func, ast.Name) and node.func.id == "dict"))):
            raise ValueError(f"{path_hint}: policy_kwargs {text!r}: only dict(...) of literal values is allowed "
                             f"here (found {type(node).__name__}); or write policy_kwargs as a YAML mapping")
    value = eval(compile(tree, "<policy_kwargs>", "eval"), {"__builtins__": {}, "dict": dict})  # noqa: S307
    if not isinstance(value, dict):
        raise ValueError(f"{path_hint}: policy_kwargs {text!r} must give a dict, got {type(value).__name__}")
    return value


def train(algo: str = "dvl", policy: str = "sarl", env_id: str = "CrowdNav/CircleCrossing-v0",
          out: str = "runs/sarl", *, config: Optional[str] = None, seed: int = 0,
          overrides: Optional[Dict[str, Any]] = None, val_freq: Optional[float] = None,
          val_cases: int = 500, threads: Optional[int] = None, progress_bar: bool = True,
          snapshots: bool = False, verbose: int = 1) -> Dict[str, Any]:
    """Train (or resume) a run in ``out``; returns the summary written to ``summary.json``."""
    import torch as th
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import VecMonitor

    from sb3_crowd.callbacks import CheckpointCallback, ValidationCallback, recover_checkpoint, write_json_atomic
    from sb3_crowd.dvl import DVL
    from sb3_crowd.vec_env import make_crowd_vec_env

    if algo != "dvl":
        raise ValueError(f"unknown algo {algo!r} (available: dvl)")
    if policy not in POLICIES:
        raise ValueError(f"unknown policy {policy!r} for dvl (available: {sorted(POLICIES)})")
    if threads:
        th.set_num_threads(int(threads))
    params = load_hyperparameters(algo, env_id, config, overrides, policy=policy)
    params = _validate_params(params, config_path(algo, config, policy), env_id, overrides)
    n_timesteps = int(float(params.pop("n_timesteps")))
    n_envs = int(params.pop("n_envs", 1))
    policy_name = params.pop("policy")
    policy_kwargs = params.pop("policy_kwargs", None)
    if isinstance(policy_kwargs, str):  # rl-zoo3 writes policy_kwargs as a string
        policy_kwargs = _parse_policy_kwargs(policy_kwargs, config_path(algo, config, policy))
    env_kwargs = params.pop("env_kwargs", None) or {}
    for key in ("learning_rate",):
        if isinstance(params.get(key), str):
            params[key] = parse_schedule(key, params[key])
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "hyperparameters.json"), "w") as f:
        json.dump(dict(algo=algo, policy=policy_name, env=env_id, seed=seed, n_timesteps=n_timesteps,
                       n_envs=n_envs, config=config_path(algo, config, policy), env_kwargs=env_kwargs,
                       policy_kwargs=policy_kwargs, **params), f, indent=2, default=str)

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
    callbacks = [
        ValidationCallback(env_id, eval_freq=val_freq, n_cases=val_cases, save_dir=out, snapshots=snapshots,
                           verbose=verbose, **validation_env_kwargs(env_kwargs)),
        CheckpointCallback(out, save_freq=val_freq),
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
        "env": env_id, "policy": policy_name, "seed": seed, "timesteps": int(model.num_timesteps),
        "episodes": int(model._episode_num), "wall_clock_s": previous.get("wall_clock_s", 0.0) + seconds,
        "pretrain_s": model.wall_clock["pretrain"] or previous.get("pretrain_s", 0.0),
        "best_val_reward": callbacks[0].best_reward, "model": os.path.join(out, "model.zip"),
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
