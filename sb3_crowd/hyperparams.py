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
import math
import numbers
import os
from typing import Any, Callable, Dict, List, Mapping, Optional, Union

import yaml

#: Keys of an rl-zoo3 entry that are not constructor arguments of the algorithm.
ZOO_KEYS = ("policy", "n_timesteps", "n_envs", "policy_kwargs", "env_kwargs")
#: Behaviour-cloning keys of SB3 algorithms' entries (:mod:`sb3_crowd.model_free`), never passed
#: to the constructor: ``sb3-crowd train`` clones before ``learn()``, and the rl-zoo3 bridge turns
#: them into the callbacks ``ORCACloning`` and ``CriticWarmUp`` (:func:`sb3_crowd.zoo.conf_for_rl_zoo3`).
#: ``bc_episodes: 0`` (the default) means no cloning.
BC_KEYS = (
    "bc_episodes",
    "bc_epochs",
    "bc_batch_size",
    "bc_learning_rate",
    "bc_dagger_rounds",
    "bc_dagger_episodes",
    "bc_safety_space",
    "bc_critic_steps",
    "bc_q_temperature",
)
_BC_FLOATS = ("bc_learning_rate", "bc_safety_space", "bc_q_temperature")
#: Keys of DVL entries read by ``sb3-crowd train`` after model selection, never passed to DVL's
#: constructor (rl-zoo3, which would, does not get them: :func:`sb3_crowd.zoo.conf_for_rl_zoo3`).
#: ``final_planning_discomfort_factor``: the selected model (``model.zip``) then plans with this
#: discomfort penalty factor (:meth:`sb3_crowd.dvl.policies.ValuePolicy.set_planning_discomfort_factor`);
#: training and selection plan with the recipe's own ``policy_kwargs``. ``patience``: the
#: entry's early stopping, what ``sb3-crowd train`` uses without ``--patience`` (0: train all
#: ``n_timesteps``; absent: :data:`sb3_crowd.training.DEFAULT_PATIENCE`). ``val_cases`` and
#: ``validations``: the entry's validation, on that many val cases (absent: 500, or ``--val-cases``)
#: that many times over the run (absent: :data:`sb3_crowd.training.VALIDATIONS_PER_RUN`, or
#: ``--val-freq``). ``val_crowds``: crowd sizes (human counts) to validate on, each on the
#: ``val_cases``, selecting on the pooled metrics (absent: the env's own crowd, the test setting;
#: for a model trained on varied crowds, :func:`sb3_crowd.callbacks.validation_metrics`).
#: ``selection``: the rule that picks the run's model among its validation points
#: (:data:`sb3_crowd.callbacks.SELECTIONS`; absent: ``score``). ``validation_planning``: how the
#: validations plan (:data:`VALIDATION_PLANNING`; absent: ``training``, as the model plans while
#: it trains; ``final``: with ``final_planning_discomfort_factor``, as the selected model will).
DVL_TRAIN_KEYS = (
    "final_planning_discomfort_factor",
    "patience",
    "val_cases",
    "validations",
    "val_crowds",
    "selection",
    "validation_planning",
)
#: The values of a DVL entry's ``validation_planning`` (see :data:`DVL_TRAIN_KEYS`).
VALIDATION_PLANNING = ("training", "final")
_DVL_TRAIN_INTS = ("patience", "val_cases", "validations")
#: Keys of SB3 algorithms' entries that are not SB3 constructor arguments:
#: ``averaging_tau``, a Polyak average of the policy's parameters validated and saved in place of
#: the policy (:class:`sb3_crowd.model_free.PolicyAveraging`; DVL averages its V). ``sb3-crowd
#: train`` makes it a callback, and so does the rl-zoo3 bridge (:func:`sb3_crowd.zoo.conf_for_rl_zoo3`).
#: ``patience``: as in DVL entries, the early stopping ``sb3-crowd train`` uses without
#: ``--patience`` (0: train all ``n_timesteps``); rl-zoo3 does not get it.
SB3_TRAIN_KEYS = ("averaging_tau", "patience")
#: Every key ``sb3-crowd train`` reads and rl-zoo3 must not see.
TRAIN_ONLY_KEYS = BC_KEYS + DVL_TRAIN_KEYS
#: The algorithms whose entries can be checked, by rl-zoo3 name: ``module:class``.
ALGORITHMS = {
    "dvl": "sb3_crowd.dvl:DVL",
    "ppo": "stable_baselines3:PPO",
    "a2c": "stable_baselines3:A2C",
    "dqn": "stable_baselines3:DQN",
    "sac": "stable_baselines3:SAC",
}

_INF = float("inf")
#: The accepted range of each hyperparameter (of any algorithm of :data:`ALGORITHMS` that has it),
#: as ``(low, high, low_included, high_included)``: values outside it would train "successfully"
#: and mean nothing (``gamma: 5``, ``buffer_size: 0``) or fail mid-training (``batch_size: -4``).
#: Every number must also be finite. ``gradient_steps`` also accepts SB3's -1 (as many gradient
#: steps as env steps in the rollout).
RANGES = {
    "gamma": (0.0, 1.0, True, True),
    "tau": (0.0, 1.0, False, True),
    "averaging_tau": (0.0, 1.0, False, True),
    "learning_rate": (0.0, _INF, False, False),
    "il_learning_rate": (0.0, _INF, False, False),
    "buffer_size": (1, _INF, True, False),
    "batch_size": (1, _INF, True, False),
    "il_batch_size": (1, _INF, True, False),
    "learning_starts": (0, _INF, True, False),
    "train_freq": (1, _INF, True, False),
    "gradient_steps": (1, _INF, True, False),
    "target_update_interval": (1, _INF, True, False),
    "exploration_fraction": (0.0, 1.0, False, True),
    "exploration_initial_eps": (0.0, 1.0, True, True),
    "exploration_final_eps": (0.0, 1.0, True, True),
    "max_grad_norm": (0.0, _INF, False, False),
    "il_episodes": (0, _INF, True, False),
    "il_epochs": (0, _INF, True, False),
    "il_safety_space": (0.0, _INF, True, False),
    "bc_episodes": (0, _INF, True, False),
    "bc_epochs": (1, _INF, True, False),
    "bc_batch_size": (1, _INF, True, False),
    "bc_learning_rate": (0.0, _INF, False, False),
    "bc_dagger_rounds": (0, _INF, True, False),
    "bc_dagger_episodes": (1, _INF, True, False),
    "bc_safety_space": (0.0, _INF, True, False),
    "bc_critic_steps": (0, _INF, True, False),
    "bc_q_temperature": (0.0, _INF, False, False),
    "final_planning_discomfort_factor": (0.0, _INF, True, False),
    "patience": (0, _INF, True, False),
    "val_cases": (1, 1000, True, True),
    "validations": (1, _INF, True, False),
    "n_steps": (1, _INF, True, False),
    "n_epochs": (1, _INF, True, False),
    "gae_lambda": (0.0, 1.0, True, True),
    "clip_range": (0.0, _INF, False, False),
    "ent_coef": (0.0, _INF, True, False),
    "vf_coef": (0.0, _INF, True, False),
    "stats_window_size": (1, _INF, True, False),
    "seed": (0, 2**32 - 1, True, True),
}

#: Keys whose value may be a string (a schedule, or SAC's ``ent_coef: 'auto'``), checked elsewhere.
_STRINGS_OK = ("learning_rate", "clip_range", "clip_range_vf", "ent_coef")


def _range_text(low: float, high: float, low_in: bool, high_in: bool) -> str:
    if high == _INF:
        return f"{'>=' if low_in else '>'} {low:g}"
    return f"in {'[' if low_in else '('}{low:g}, {high:g}{']' if high_in else ')'}"


def check_ranges(params: Mapping[str, Any], where: Union[str, Callable[[str], str]]) -> None:
    """Check the values of ``params`` whose names are in :data:`RANGES`: a ``ValueError``
    ``"<where> must be in [0, 1], got 5"`` (``TypeError`` for a value that is not a number).

    ``where``: a prefix (``"DVL: gamma"`` is made of ``"DVL"``) or a function of the key giving
    the message's start. Schedules (callables, rl-zoo3 strings such as ``'lin_1e-3'``, read by
    :func:`parse_schedule`), SAC's ``ent_coef: 'auto'`` and ``None`` are left alone; ``train_freq``
    may be ``(n, unit)``.
    """
    for key, value in params.items():
        if key not in RANGES or value is None or callable(value) or (isinstance(value, str) and key in _STRINGS_OK):
            continue
        label = where(key) if callable(where) else f"{where}: {key}"
        if key == "train_freq" and isinstance(value, (tuple, list)) and value:
            value = value[0]
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise TypeError(f"{label} must be a number, got {value!r}")
        if not math.isfinite(float(value)):
            raise ValueError(f"{label} must be finite, got {value!r}")
        if key == "gradient_steps" and value == -1:
            continue
        low, high, low_in, high_in = RANGES[key]
        if value < low or value > high or (value == low and not low_in) or (value == high and not high_in):
            extra = " (or -1: one per env step)" if key == "gradient_steps" else ""
            raise ValueError(f"{label} must be {_range_text(*RANGES[key])}{extra}, got {value!r}")


def check_val_crowds(value: Any, label: str) -> List[int]:
    """``val_crowds`` as a list of distinct human counts (>= 1): a ``ValueError`` starting with
    ``label`` otherwise. Whether the env takes each count is checked with the run's env kwargs
    (:func:`sb3_crowd.training.train`)."""
    if isinstance(value, (bool, str)) or not isinstance(value, (list, tuple)) or not value:
        raise ValueError(f"{label} must be a non-empty list of human counts (e.g. [5, 20]), got {value!r}")
    crowds: List[int] = []
    for humans in value:
        if isinstance(humans, bool) or not isinstance(humans, numbers.Integral) or humans < 1:
            raise ValueError(f"{label} must hold human counts >= 1, got {humans!r} in {value!r}")
        if int(humans) in crowds:
            raise ValueError(f"{label} lists {humans} twice: {value!r}")
        crowds.append(int(humans))
    return crowds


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
    if config is not None and (os.sep in config or config.endswith((".yml", ".yaml"))):
        raise FileNotFoundError(f"no hyperparameter file {config!r}")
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


def entry_method(algo: str, env_id: str, config: Optional[str] = None) -> str:
    """The DVL method whose policy the config's entry names (``policy: 'LMSARLPolicy'`` gives
    ``"lm_sarl"``), or the base method (SARL) when the entry names none; a ``ValueError`` naming
    the file when the policy is not a method's."""
    from sb3_crowd.methods import BASE_METHOD, methods

    path = config_path(algo, config)
    name = read_entry(path, env_id).get("policy")
    if name is None:
        return BASE_METHOD
    for method in methods().values():
        if method.policy.__name__ == name:
            return method.name
    policies = ", ".join(f"{m.policy.__name__} ({m.name})" for m in methods().values())
    raise ValueError(
        f"{path}: policy {name!r} is not the policy of a method (available: {policies}); name the method with --policy"
    )


def parse_schedule(name: str, value: str):
    """rl-zoo3's schedule strings: ``"lin_0.001"`` decays linearly from 0.001 to 0 over training."""
    from stable_baselines3.common.utils import LinearSchedule

    try:
        start = float(value[4:] if value.startswith("lin_") else value)
    except ValueError:
        raise ValueError(f"{name}: expected a number or 'lin_<number>', got {value!r}") from None
    if not (math.isfinite(start) and start > 0):
        raise ValueError(f"{name}: the schedule's value must be a finite number > 0, got {value!r}")
    return LinearSchedule(start, 0.0, 1.0) if value.startswith("lin_") else start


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
    """Check the names, types and ranges of an entry: one clear ``ValueError`` naming the file
    and the key.

    An SB3 algorithm's entry may hold the :data:`BC_KEYS` and :data:`SB3_TRAIN_KEYS`, which never
    reach its constructor (``sb3-crowd train`` clones before ``learn()`` and averages in a callback,
    the rl-zoo3 bridge turns them into callbacks).
    DVL entries may hold the :data:`DVL_TRAIN_KEYS`, which the rl-zoo3 bridge strips.

    Names are checked against the constructor of ``algo``'s class, values against
    :data:`RANGES` (finite numbers; ``gamma`` in [0, 1], ``buffer_size`` >= 1, ...). Returns the entry with YAML's
    number quirks normalised (``1e-3`` is a string in YAML 1.1, ``!!float 1e5`` a float where an
    int is meant); ``env_kwargs`` are checked against the env's config fields.
    """
    signature = inspect.signature(algorithm_class(algo).__init__).parameters
    accepted = set(signature) - {"self", "policy", "env"}
    bc_keys = set(BC_KEYS) if algo != "dvl" else set()
    sb3_keys = set(SB3_TRAIN_KEYS) if algo != "dvl" else set()  # DVL's are constructor arguments
    dvl_keys = set(DVL_TRAIN_KEYS) if algo == "dvl" else set()  # the zoo path strips them first
    unknown = sorted(set(params) - accepted - set(ZOO_KEYS) - bc_keys - sb3_keys - dvl_keys)
    if unknown:
        hint = ""
        if set(unknown) & set(BC_KEYS):
            hint = " (the bc_* keys clone ORCA into an SB3 algorithm; DVL imitates ORCA with its il_* keys)"
        raise ValueError(f"{path_hint}: unknown hyperparameter(s) {unknown} for {algo.upper()}{hint}")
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
        if not math.isfinite(float(value)):
            raise ValueError(f"{where(key)} must be finite, got {value!r}")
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
        elif key in bc_keys:
            if key in ("bc_safety_space", "bc_q_temperature") and value is None:
                continue
            out[key] = as_float(key, value) if key in _BC_FLOATS else as_int(key, value)
        elif key in sb3_keys:
            out[key] = as_int(key, value) if key == "patience" else as_float(key, value)
        elif key in ("selection", "validation_planning") and key in dvl_keys:
            from sb3_crowd.callbacks import SELECTIONS

            allowed = SELECTIONS if key == "selection" else VALIDATION_PLANNING
            if value not in allowed:
                raise ValueError(f"{where(key)} must be one of {', '.join(allowed)}, got {value!r}")
        elif key == "val_crowds" and key in dvl_keys:
            if value is not None:
                out[key] = check_val_crowds(value, where(key))
        elif key in dvl_keys:
            if value is not None:
                out[key] = as_int(key, value) if key in _DVL_TRAIN_INTS else as_float(key, value)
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
    try:
        check_ranges(out, where)
    except TypeError as exc:  # a YAML value of the wrong kind: one ValueError, as above
        raise ValueError(str(exc)) from None
    return out
