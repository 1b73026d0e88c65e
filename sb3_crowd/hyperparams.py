"""Hyperparameter files (``zoo_configs/*.yml``, rl-zoo3's format): the one reader and validator.

``sb3-crowd train`` (:mod:`sb3_crowd.training`) and the rl-zoo3 bridge (:mod:`sb3_crowd.zoo`) both
read and check entries through this module, so a file means the same on both paths and a bad
entry gets the same one-line error naming the file and the key.

A file maps env ids to entries; an entry holds the algorithm's constructor arguments plus
rl-zoo3's own keys (:data:`ZOO_KEYS`). ``learning_rate: 'lin_1e-3'`` is rl-zoo3's notation for a
linear decay to 0; ``policy_kwargs`` may be a mapping or rl-zoo3's ``"dict(...)"`` string (only
literals: it is parsed, never ``eval``-ed as code).
"""

from __future__ import annotations

import importlib
import importlib.resources
import inspect
import numbers
import os
from typing import Any, Dict, Optional

import yaml

#: Keys of an rl-zoo3 entry that are not constructor arguments of the algorithm.
ZOO_KEYS = ("policy", "n_timesteps", "n_envs", "policy_kwargs", "env_kwargs")
#: The algorithms whose entries can be checked, by rl-zoo3 name: ``module:class``.
ALGORITHMS = {
    "dvl": "sb3_crowd.dvl:DVL",
    "ppo": "stable_baselines3:PPO",
    "a2c": "stable_baselines3:A2C",
    "dqn": "stable_baselines3:DQN",
    "sac": "stable_baselines3:SAC",
}


def algorithm_class(algo: str) -> type:
    """The class of an algorithm name of :data:`ALGORITHMS`."""
    if algo not in ALGORITHMS:
        raise ValueError(f"unknown algo {algo!r} (available: {', '.join(ALGORITHMS)})")
    module, name = ALGORITHMS[algo].split(":")
    return getattr(importlib.import_module(module), name)


def config_path(algo: str, config: Optional[str] = None, method: Optional[str] = None) -> str:
    """The YAML file of a named config (``None``/``"fast"``: the fast default, ``"paper"``) or a path.

    With a DVL ``method`` other than the base one (SARL), its own generated file of the named
    config is preferred (``dvl_cadrl.yml`` for the fast recipe) when there is one; otherwise the
    shared file (``dvl_paper.yml``), to which :func:`load_entry` applies the method's changes.
    """
    from sb3_crowd.methods import BASE_METHOD

    if config is not None and os.path.isfile(config):
        return config
    base = algo if config in (None, "fast") else f"{algo}_{config}"
    names = ([f"{base}_{method}.yml"] if method not in (None, BASE_METHOD) else []) + [f"{base}.yml"]
    files = importlib.resources.files("sb3_crowd.zoo_configs")
    for name in names:
        path = files.joinpath(name)
        if path.is_file():
            return str(path)
    raise FileNotFoundError(f"no hyperparameter file {config!r} (looked for {' or '.join(names)} in zoo_configs/)")


def read_table(path: str) -> Dict[str, Any]:
    """The mapping of env ids to entries of a YAML file; one ``ValueError`` naming the file."""
    try:
        with open(path) as f:
            table = yaml.safe_load(f) or {}
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: not valid YAML ({exc})") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a text (YAML) file ({exc})") from None
    if not isinstance(table, dict):
        raise ValueError(f"{path}: expected a mapping of env ids to hyperparameters, got a {type(table).__name__}")
    return table


def read_entry(path: str, env_id: str) -> Dict[str, Any]:
    """The entry of ``env_id`` in a YAML file, as written (no method changes, no checks)."""
    table = read_table(path)
    if env_id not in table:
        raise ValueError(f"{path}: no entry for env id {env_id!r} (entries: {sorted(map(str, table))})")
    if not isinstance(table[env_id], dict):
        raise ValueError(f"{path}: the entry of {env_id!r} must be a mapping of hyperparameters, got {table[env_id]!r}")
    return dict(table[env_id])


def apply_method(params: Dict[str, Any], method: str) -> Dict[str, Any]:
    """``params`` (an entry) with the changes of DVL method ``method`` (:mod:`sb3_crowd.methods`).

    Sets ``policy``; the method's ``env_kwargs`` are merged over the entry's (the method's win).
    Idempotent, so applying it to a method's own generated entries changes nothing.
    """
    from sb3_crowd.methods import get_method

    out = dict(params)
    for key, value in get_method(method).changes.items():
        out[key] = {**(out.get(key) or {}), **value} if key == "env_kwargs" else value
    return out


def load_entry(
    algo: str,
    env_id: str,
    config: Optional[str] = None,
    overrides: Optional[Dict[str, Any]] = None,
    method: Optional[str] = None,
) -> Dict[str, Any]:
    """The entry of ``env_id`` in the config file, for DVL ``method`` (``None``: as written),
    with ``overrides`` applied last (not yet validated: see :func:`validate_entry`)."""
    params = read_entry(config_path(algo, config, method), env_id)
    if method is not None and algo == "dvl":
        params = apply_method(params, method)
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


def parse_policy_kwargs(text: str, path_hint: str) -> Dict[str, Any]:
    """rl-zoo3's ``policy_kwargs`` string (``"dict(net_arch=[150, 100])"``) without ``eval`` of
    arbitrary code: only ``dict(...)`` calls and literals (numbers, strings, lists, tuples, dicts)."""
    import ast

    allowed = (
        ast.Expression,
        ast.Call,
        ast.Name,
        ast.Load,
        ast.keyword,
        ast.Constant,
        ast.List,
        ast.Tuple,
        ast.Dict,
        ast.UnaryOp,
        ast.USub,
        ast.UAdd,
    )
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError as exc:
        raise ValueError(f"{path_hint}: policy_kwargs {text!r} is not a Python expression ({exc.msg})") from None
    for node in ast.walk(tree):
        if (
            not isinstance(node, allowed)
            or (isinstance(node, ast.Name) and node.id != "dict")
            or (isinstance(node, ast.Call) and not (isinstance(node.func, ast.Name) and node.func.id == "dict"))
        ):
            raise ValueError(
                f"{path_hint}: policy_kwargs {text!r}: only dict(...) of literal values is allowed "
                f"here (found {type(node).__name__}); or write policy_kwargs as a YAML mapping"
            )
    value = eval(compile(tree, "<policy_kwargs>", "eval"), {"__builtins__": {}, "dict": dict})  # noqa: S307
    if not isinstance(value, dict):
        raise ValueError(f"{path_hint}: policy_kwargs {text!r} must give a dict, got {type(value).__name__}")
    return value


def validate_entry(
    params: Dict[str, Any],
    path_hint: str,
    env_id: Optional[str] = None,
    overrides: Optional[Dict[str, Any]] = None,
    algo: str = "dvl",
) -> Dict[str, Any]:
    """Check the names and types of an entry: one clear ``ValueError`` naming the file and the key.

    Names are checked against the constructor of ``algo``'s class. Returns the entry with YAML's
    number quirks normalised (``1e-3`` is a string in YAML 1.1, ``!!float 1e5`` a float where an
    int is meant); ``env_kwargs`` are checked against the env's config fields.
    """
    signature = inspect.signature(algorithm_class(algo).__init__).parameters
    accepted = set(signature) - {"self", "policy", "env"}
    unknown = sorted(set(params) - accepted - set(ZOO_KEYS))
    if unknown:
        raise ValueError(f"{path_hint}: unknown hyperparameter(s) {unknown} for {algo.upper()}")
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
                from crowd_sim.env import env_config

                try:
                    env_config(env_id, **value)
                except (TypeError, ValueError) as exc:
                    raise ValueError(f"{where(key)}: {exc}") from None
        elif key in ("learning_rate", "clip_range", "clip_range_vf") and isinstance(value, str):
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
