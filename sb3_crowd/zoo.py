"""Run rl-zoo3 itself with the crowd envs and :class:`sb3_crowd.DVL`.

    python -m sb3_crowd.zoo train --algo dvl --env CrowdNav/CircleCrossing-v0 -n 300 -f logs/
    python -m sb3_crowd.zoo train --algo dvl --method cadrl --env CrowdNav/CircleCrossing-v0 -f logs/cadrl
    python -m sb3_crowd.zoo enjoy --algo dvl --env CrowdNav/CircleCrossing-v0 -f logs/ -n 50 --no-render
    sb3-crowd zoo train --algo ppo --env CrowdNav/CircleCrossing-v0 -f logs/
    sb3-crowd zoo train --algo dvl --env CrowdNav/CircleCrossing-v0 -f logs/ \\
        --hyperparams il_episodes:10 il_epochs:1 n_envs:2 batch_size:16
    python -m sb3_crowd.zoo train --algo dvl --env CrowdNav/CircleCrossing-v0 -f logs/ \\
        --optimize --n-trials 20          # Optuna study in logs/optuna.db (docs/sweeps.md)
    python -m sb3_crowd.zoo configs [--check]   # regenerate zoo_configs/dvl_<method>.yml

This is a thin bridge, not a reimplementation: it registers DVL with rl-zoo3 (``"dvl"`` in
``rl_zoo3.utils.ALGOS``, the dict ``rl_zoo3.train``/``rl_zoo3.enjoy``/``ExperimentManager``
look algorithms up in, plus a sampler in ``HYPERPARAMS_SAMPLER`` for ``--optimize``), makes the
extractor classes resolvable in YAML strings, adds ``--gym-packages crowd_sim`` and, for
``train``, defaults ``-conf`` to ``zoo_configs/<algo>.yml`` (package data
``sb3_crowd.zoo_configs``) when no ``-conf``/``--conf-file``/``-c`` is given; then it calls
``rl_zoo3.train.train()`` / ``rl_zoo3.enjoy.enjoy()`` with ``sys.argv`` set. All other
arguments are rl-zoo3's own (``python -m sb3_crowd.zoo train -h``). Its own additions to
``train`` (see docs/zoo.md, docs/sweeps.md):

- ``--method sarl|lm_sarl|lstm_rl|cadrl`` (DVL): the method's entries, ``zoo_configs/dvl.yml``
  for SARL and ``zoo_configs/dvl_<method>.yml`` otherwise (the same fast recipe, generated from
  dvl.yml with the method registry, :mod:`sb3_crowd.methods`; ``sb3-crowd train --policy`` reads the same
  files). With an explicit ``-conf`` (e.g. ``zoo_configs/dvl_paper.yml``) the method's changes
  (``policy``, CADRL's ``env_kwargs``) are added to ``--hyperparams`` instead; your own
  ``--hyperparams`` keys win. PPO and DQN ship the SARL extractor only (``--method sarl``).
- ``--optimize`` (or ``--trial-id N``) without ``--storage``: the study is stored in SQLite,
  ``sqlite:///<log folder>/optuna.db``; without ``--study-name`` it is named after the config
  file and the env id (``dvl-CrowdNav-CircleCrossing-v0``), so running the same command again,
  or in a second terminal, adds trials to the same study. The study is created before rl-zoo3
  starts (with retries), so workers started at the same moment do not race on creating it.
  For several machines pass a PostgreSQL URL: ``--storage postgresql+psycopg2://user@host/db``
  (a bare ``postgresql://`` is rewritten so when only psycopg2 is installed: SQLAlchemy >= 2.1
  maps it to psycopg 3).

YAML notes
----------
- ``policy_kwargs`` strings are ``eval``-ed by rl-zoo3 in the namespace of
  ``rl_zoo3.exp_manager`` (and ``--hyperparams`` values in ``rl_zoo3.utils``); the bridge puts
  ``SARLExtractor``, ``LMSARLExtractor``, ``LSTMRLExtractor``, ``CADRLExtractor`` and the DVL
  policy classes there, so ``policy_kwargs: "dict(features_extractor_class=SARLExtractor)"``
  works as is (``features_extractor_kwargs=dict(...)`` too).
- DVL-only keys (``il_episodes``, ``il_epochs``, ``il_learning_rate``, ``il_batch_size``,
  ``il_safety_space``, ``optimizer``, ...) pass straight through to the ``DVL`` constructor;
  ``learning_rate: 'lin_1e-3'`` is rl-zoo3's own notation (linear decay to 0).
- Override on the command line with rl-zoo3's syntax: ``--hyperparams key:value`` (values are
  Python expressions, e.g. ``optimizer:"'sgd'"``). rl-zoo3 keeps only the LAST ``--hyperparams``
  group, so give all overrides in one.
- rl-zoo3 builds envs with ``make_vec_env`` (DummyVecEnv of ``gym.make`` + ``Monitor``); DVL reads
  the world settings with ``env.get_attr("config")``, which SB3's DummyVecEnv resolves through
  the wrappers. rl-zoo3's runs use one Python env per world (slower than ``sb3-crowd train``'s
  batched worlds) and rl-zoo3's own evaluation (``--eval-freq``, ``--eval-episodes``, on the env
  id's default crowd), not the paper's reference test cases; evaluate a zoo model with
  ``sb3-crowd eval --model LOGDIR/dvl/<env>_1/best_model.zip`` (or ``<env>.zip``).
- CADRL's entries train with ``env_kwargs`` ``human_num: 1, max_humans: 5``; rl-zoo3's ``enjoy``
  replays a run with its training ``env_kwargs``, so add ``--env-kwargs human_num:5`` to watch
  it among five humans.

A log folder is data: ``enjoy`` loads it without running its code
-----------------------------------------------------------------
rl-zoo3's ``enjoy`` reads a log folder's ``config.yml`` and ``args.yml`` with
``yaml.UnsafeLoader`` (a YAML tag can call any Python function) and unpickles the model file.
The bridge runs it with both made safe (:func:`safe_enjoy`; ``--trust-model-file`` restores
rl-zoo3's own loading, for folders you trust):

- both YAML files are read with :class:`ZooYAMLLoader`: safe YAML plus the two Python tags
  rl-zoo3 itself writes (``OrderedDict``, tuples); any other Python tag is refused;
- the model is loaded through :func:`sb3_crowd.models.load_sb3` (no unrestricted unpickling, see
  docs/robustness.md) for every algorithm;
- a ``config.yml`` whose settings rl-zoo3 turns into code is refused: ``env_wrapper``,
  ``vec_env_wrapper`` and ``callback`` (classes it imports and calls), and ``normalize`` (a
  Python expression it ``eval``-s, with ``VecNormalize`` statistics it unpickles from
  ``vecnormalize.pkl``).

What remains code: ``train``'s ``policy_kwargs`` (and other) strings in the YAML and the
``--hyperparams`` values, which rl-zoo3 ``eval``-s itself: a training config is code.

Known rl-zoo3 pitfalls
----------------------
- ``enjoy`` and ``--optimize`` need ``requests`` and ``pandas`` (and ``optuna``; PostgreSQL
  storage needs ``psycopg2``): install the ``zoo`` extra, ``pip install "sb3-crowd[zoo]"``.
- ``--trial-id 0`` is ignored by rl-zoo3 (it tests ``if self.trial_id``), so with
  ``--storage/--study-name`` it would silently load nothing from the study: the bridge patches
  ``ExperimentManager.read_hyperparameters`` to load trial 0 too (``--hyperparams`` still win).
  rl-zoo3 indexes ``study.trials[N]``, i.e. trial number N of the study.
- ``--optimize`` with rl-zoo3's PPO/DQN samplers REPLACES ``policy_kwargs`` by a sampled
  ``net_arch`` dict, dropping ``features_extractor_class`` (the crowd extractor): for those algos
  the bridge re-adds the YAML's ``features_extractor_class``/``features_extractor_kwargs`` to
  the sampled ``policy_kwargs``. The ``dvl`` sampler (:func:`sample_dvl_params`) samples no
  ``policy_kwargs`` at all, so the value policy and its extractor are kept.
- rl-zoo3 seeds its Optuna sampler with ``--seed``: give parallel workers different seeds (or
  none: the default is random), else their random start-up trials repeat each other.
- ``enjoy`` passes ``buffer_size=1`` only to the algos it knows as off-policy; DVL loads with its
  saved buffer size (memory is only reserved, not touched).
"""

from __future__ import annotations

import contextlib
import importlib.resources
import os
import random
import sys
import time
from collections import OrderedDict
from typing import Any, Dict, List, Optional, Sequence

_CONF_FLAGS = ("-conf", "--conf-file", "-c")  # rl-zoo3 train's config option (argparse prefixes aside)
_HYPER_FLAGS = ("--hyperparams", "-params")
_LOG_FLAGS = ("-f", "--log-folder")
_registered = False


def extra_names() -> Dict[str, Any]:
    """The names rl-zoo3's ``eval`` of YAML strings may use: ``DVL`` and every registered
    method's policy and extractor classes (:mod:`sb3_crowd.methods`)."""
    from sb3_crowd.dvl import DVL
    from sb3_crowd.methods import registered_classes

    return {"DVL": DVL, **{cls.__name__: cls for cls in registered_classes()}}


def sample_dvl_params(trial, n_actions: int, n_envs: int, additional_args: dict) -> Dict[str, Any]:
    """Optuna sampler for DVL (rl-zoo3 ``HYPERPARAMS_SAMPLER["dvl"]``); keeps the YAML policy.

    Samples optimisation settings only (no ``policy_kwargs``, no ``policy``), so the value
    policy and its crowd extractor from the YAML stay. ``gamma`` is not sampled: DVL's γ is per
    second of the paper's reward and the env's time step.
    """
    return {
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True),
        "batch_size": trial.suggest_categorical("batch_size", [64, 100, 128, 256]),
        "gradient_steps": trial.suggest_int("gradient_steps", 1, 4),
        "target_update_interval": trial.suggest_categorical("target_update_interval", [1000, 2000, 4000, 8000]),
        "exploration_fraction": trial.suggest_float("exploration_fraction", 0.1, 0.5),
        "exploration_initial_eps": trial.suggest_float("exploration_initial_eps", 0.2, 0.5),
        "exploration_final_eps": trial.suggest_float("exploration_final_eps", 0.0, 0.15),
        "optimizer": trial.suggest_categorical("optimizer", ["adam", "sgd"]),
    }


def _convert_dvl_params(params: Dict[str, Any]) -> Dict[str, Any]:
    """rl-zoo3 ``HYPERPARAMS_CONVERTER["dvl"]``: the sampled names are the constructor's."""
    return dict(params)


def _keep_extractor(sampler):
    """Wrap an rl-zoo3 sampler so the sampled ``policy_kwargs`` keep the crowd extractor."""

    def wrapped(trial, n_actions, n_envs, additional_args):
        params = sampler(trial, n_actions, n_envs, additional_args)
        base = _current_policy_kwargs()
        if "policy_kwargs" in params and base:
            kept = {k: base[k] for k in ("features_extractor_class", "features_extractor_kwargs") if k in base}
            params["policy_kwargs"] = {**params["policy_kwargs"], **kept}
        return params

    wrapped.__wrapped__ = sampler
    return wrapped


_ACTIVE_MANAGER: List[Any] = []


def _current_policy_kwargs() -> Dict[str, Any]:
    if not _ACTIVE_MANAGER:
        return {}
    pk = getattr(_ACTIVE_MANAGER[-1], "_hyperparams", {}).get("policy_kwargs") or {}
    return pk if isinstance(pk, dict) else {}


def _read_hyperparameters_with_trial_0(original):
    """Wrap ``ExperimentManager.read_hyperparameters`` so ``--trial-id 0`` loads trial 0."""

    def read_hyperparameters(self):
        hyperparams, saved = original(self)
        if self.trial_id == 0 and self.storage and self.study_name:  # rl-zoo3 skipped it (0 is falsy)
            print("Loading from Optuna study (trial 0)...")
            custom = self.custom_hyperparams or {}
            study = self.load_trial(self.storage, self.study_name, 0)
            hyperparams.update({k: v for k, v in study.items() if k not in custom})
            saved = OrderedDict((key, hyperparams[key]) for key in sorted(hyperparams))
        return hyperparams, saved

    read_hyperparameters.__wrapped__ = original
    return read_hyperparameters


def register() -> None:
    """Register DVL, its sampler and the extractor names with rl-zoo3 (idempotent)."""
    global _registered
    if _registered:
        return
    import rl_zoo3.exp_manager as exp_manager
    import rl_zoo3.hyperparams_opt as hyperparams_opt
    import rl_zoo3.utils as zoo_utils

    import crowd_sim  # noqa: F401  (registers the CrowdNav/ ids)
    from sb3_crowd.dvl import DVL

    zoo_utils.ALGOS["dvl"] = DVL  # the same dict object rl_zoo3.train/enjoy/exp_manager imported
    hyperparams_opt.HYPERPARAMS_SAMPLER["dvl"] = sample_dvl_params
    hyperparams_opt.HYPERPARAMS_CONVERTER["dvl"] = _convert_dvl_params
    for algo in ("ppo", "dqn"):
        sampler = hyperparams_opt.HYPERPARAMS_SAMPLER.get(algo)
        if sampler is not None and not hasattr(sampler, "__wrapped__"):
            hyperparams_opt.HYPERPARAMS_SAMPLER[algo] = _keep_extractor(sampler)
    for module in (exp_manager, zoo_utils):
        for name, value in extra_names().items():
            setattr(module, name, value)

    # Remember the running ExperimentManager so the PPO/DQN sampler wrappers see the YAML's
    # policy_kwargs (rl-zoo3 passes the sampler no hyperparameters).
    manager = exp_manager.ExperimentManager
    original_init = manager.__init__

    def init(self, *args, **kwargs):
        original_init(self, *args, **kwargs)
        _ACTIVE_MANAGER[:] = [self]

    manager.__init__ = init
    if not hasattr(manager.read_hyperparameters, "__wrapped__"):
        manager.read_hyperparameters = _read_hyperparameters_with_trial_0(manager.read_hyperparameters)
    _registered = True


# ------------------------------------------------------------------ configs (zoo_configs/)


def _configs_dir():
    return importlib.resources.files("sb3_crowd.zoo_configs")


def default_config(algo: str, method: Optional[str] = None) -> Optional[str]:
    """Path of ``zoo_configs/<algo>.yml`` (package data), or ``None`` if there is none.

    With a DVL ``method`` other than ``"sarl"``: ``zoo_configs/<algo>_<method>.yml``.
    """
    name = f"{algo}.yml" if method in (None, "sarl") else f"{algo}_{method}.yml"
    path = _configs_dir().joinpath(name)
    return str(path) if path.is_file() else None


def method_config_text(method: str) -> str:
    """The text of ``zoo_configs/dvl_<method>.yml``: dvl.yml's entries with the method's changes."""
    import textwrap

    import yaml

    from sb3_crowd.hyperparams import apply_method, read_table
    from sb3_crowd.methods import BASE_METHOD, methods

    generated = [m for m in methods() if m != BASE_METHOD]
    if method not in generated:
        raise ValueError(f"no generated file for method {method!r} (generated: {generated})")
    spec = methods()[method]
    table = read_table(default_config("dvl"))
    changes = ", ".join(f"{k}: {v}" for k, v in spec.changes.items())
    lines = [
        "# GENERATED by `python -m sb3_crowd.zoo configs`: zoo_configs/dvl.yml (the fast recipe: edit it",
        f"# there) with the changes of the method {method!r} (sb3_crowd.methods):",
        f"#   {changes}",
        "# Do not edit this file: regenerate it (tests/test_zoo.py fails while it is stale).",
        *("# " + line for line in textwrap.wrap(spec.description or method, 96)),
        "# rl-zoo3 format, keyed by env id. Used by `python -m sb3_crowd.zoo train --algo dvl --method",
        f"# {method} --env ID` (= `-conf` this file) and `sb3-crowd train --policy {method} --env ID`.",
    ]
    anchor, first = f"dvl_{method}", None
    if spec.needs_obstacles:  # its extractor refuses an env without obstacles
        from crowd_sim.env import env_config

        table = {env_id: entry for env_id, entry in table.items() if env_config(env_id).obstacles}
    for env_id, entry in table.items():
        entry = apply_method(entry, method)
        if first is not None and entry == first:
            lines += ["", f"{env_id}:", f"  <<: *{anchor}"]
            continue
        lines += ["", f"{env_id}:" + ("" if first is not None else f" &{anchor}")]
        for key, value in entry.items():  # block style, nested mappings (env_kwargs) in flow style
            flow = isinstance(value, (dict, list))
            text = yaml.safe_dump(value if flow else {key: value}, default_flow_style=flow, width=10_000).strip()
            lines.append(f"  {key}: {text}" if flow else f"  {text}")
        first = entry if first is None else first
    return "\n".join(lines) + "\n"


def write_method_configs(check: bool = False) -> List[str]:
    """Write ``zoo_configs/dvl_<method>.yml`` for every built-in method but the base one (SARL).

    Returns the files that were (``check=True``: that would be) changed. Methods registered at run
    time have no file in the package: train them with ``-conf`` a file of your own.
    """
    from sb3_crowd.methods import BASE_METHOD, BUILTIN, get_method

    changed = []
    for method in BUILTIN:
        if method == BASE_METHOD:
            continue
        path = str(_configs_dir().joinpath(get_method(method).config_file))
        text = method_config_text(method)
        old = None
        if os.path.isfile(path):
            with open(path) as f:
                old = f.read()
        if old == text:
            continue
        changed.append(path)
        if not check:
            with open(path + ".tmp", "w") as f:
                f.write(text)
            os.replace(path + ".tmp", path)
    return changed


# ------------------------------------------------------------------ command line


def _has_flag(argv: Sequence[str], flags: Sequence[str]) -> bool:
    return any(a in flags or any(a.startswith(f + "=") for f in flags) for a in argv)


def _option(argv: Sequence[str], flags: Sequence[str]) -> Optional[str]:
    """The value of the last of ``flags`` in ``argv`` (``--flag value`` or ``--flag=value``)."""
    value = None
    for i, a in enumerate(argv):
        if a in flags and i + 1 < len(argv):
            value = argv[i + 1]
        elif "=" in a and a.split("=", 1)[0] in flags:
            value = a.split("=", 1)[1]
    return value


def _pop_option(argv: List[str], flag: str) -> Optional[str]:
    """Remove ``flag value`` / ``flag=value`` (every occurrence) from ``argv``; the last value."""
    value, out, i = None, [], 0
    while i < len(argv):
        a = argv[i]
        if a == flag:
            if i + 1 >= len(argv):
                raise ValueError(f"{flag} needs a value")
            value, i = argv[i + 1], i + 2
            continue
        if a.startswith(flag + "="):
            value = a.split("=", 1)[1]
        else:
            out.append(a)
        i += 1
    argv[:] = out
    return value


def _replace_option(argv: Sequence[str], flags: Sequence[str], value: str) -> List[str]:
    """``argv`` with the value of every one of ``flags`` set to ``value``."""
    out = list(argv)
    for i, a in enumerate(out):
        if a in flags and i + 1 < len(out):
            out[i + 1] = value
        elif "=" in a and a.split("=", 1)[0] in flags:
            out[i] = a.split("=", 1)[0] + "=" + value
    return out


def _only_psycopg2() -> bool:
    import importlib.util

    return importlib.util.find_spec("psycopg") is None and importlib.util.find_spec("psycopg2") is not None


def _algo(argv: Sequence[str]) -> str:
    return _option(argv, ("--algo",)) or "ppo"  # rl-zoo3's default


def _merge_hyperparams(argv: List[str], extra: Dict[str, Any]) -> List[str]:
    """``argv`` whose (last) ``--hyperparams`` group also sets ``extra`` keys it does not set."""
    if not extra:
        return argv
    idx = None
    for i, a in enumerate(argv):
        if a in _HYPER_FLAGS or ("=" in a and a.split("=", 1)[0] in _HYPER_FLAGS):
            idx = i
    items = [f"{k}:{v!r}" for k, v in extra.items()]
    if idx is None:
        return argv + ["--hyperparams", *items]
    if "=" in argv[idx]:
        values, end = [argv[idx].split("=", 1)[1]], idx + 1
    else:
        end = idx + 1
        while end < len(argv) and not argv[end].startswith("-"):
            end += 1
        values = argv[idx + 1 : end]
    given = {v.split(":", 1)[0] for v in values}
    items = [item for item in items if item.split(":", 1)[0] not in given]
    return argv[:idx] + ["--hyperparams", *items, *values] + argv[end:]


def _conf_entry(conf: str, env_id: Optional[str]) -> Dict[str, Any]:
    """The entry of ``env_id`` in a YAML ``conf`` file ({} if it is not YAML or has none)."""
    if not env_id or not conf.endswith((".yml", ".yaml")) or not os.path.isfile(conf):
        return {}
    from sb3_crowd.hyperparams import read_table

    entry = read_table(conf).get(env_id)
    return dict(entry) if isinstance(entry, dict) else {}


def _method_argv(argv: List[str], algo: str, method: str) -> List[str]:
    """``--method``: the method's config file, or its changes as ``--hyperparams`` on ``-conf``."""
    from sb3_crowd.hyperparams import apply_method
    from sb3_crowd.methods import BASE_METHOD, get_method, methods

    conf = _option(argv, _CONF_FLAGS)
    if algo != "dvl":
        if method != BASE_METHOD:
            raise ValueError(
                f"--method {method}: zoo_configs/{algo}.yml ships the SARL extractor only; set "
                'another with --hyperparams policy_kwargs:"dict(features_extractor_class=...)"'
            )
        default = default_config(algo)
        return argv + ["-conf", default] if conf is None and default is not None else argv
    if method not in methods():
        raise ValueError(f"--method {method!r}: unknown DVL method (available: {', '.join(methods())})")
    if conf is None:
        default = default_config(algo, method)
        if default is None:
            raise ValueError(
                f"--method {method}: no zoo_configs/dvl_{method}.yml in the package; give the recipe with -conf FILE"
            )
        return argv + ["-conf", default]
    entry = _conf_entry(conf, _option(argv, ("--env",)))
    changed = apply_method(entry, method)
    return _merge_hyperparams(argv, {k: changed[k] for k in get_method(method).changes})


def default_study_name(argv: Sequence[str], method: Optional[str] = None) -> str:
    """``<config file stem>[-<method>]-<env id with / as ->``, e.g. ``dvl_cadrl-CrowdNav-CircleCrossing-v0``."""
    conf = _option(argv, _CONF_FLAGS) or _algo(argv)
    stem = os.path.basename(conf)
    for ext in (".yml", ".yaml", ".py"):
        stem = stem[: -len(ext)] if stem.endswith(ext) else stem
    env = (_option(argv, ("--env",)) or "CartPole-v1").replace("/", "-")
    return "-".join([stem, *([method] if method else []), env])


def _is_optimize(a: str) -> bool:
    return a == "-optimize" or (a.startswith("--optimize") and "--optimize-hyperparameters".startswith(a))


def build_argv(command: str, argv: Sequence[str]) -> List[str]:
    """The rl-zoo3 arguments for ``command`` (train/enjoy): ``argv`` plus the bridge's defaults."""
    argv = list(argv)
    method = _pop_option(argv, "--method")
    if method is not None and command != "train":
        raise ValueError("--method is a train option (enjoy reads the method from the saved model)")
    if "--gym-packages" in argv:
        i = argv.index("--gym-packages")
        argv.insert(i + 1, "crowd_sim")
    else:
        argv += ["--gym-packages", "crowd_sim"]
    if command != "train" or "-h" in argv or "--help" in argv:
        return argv
    explicit_conf = _has_flag(argv, _CONF_FLAGS)
    if method is not None:
        argv = _method_argv(argv, _algo(argv), method)
    elif not explicit_conf:
        conf = default_config(_algo(argv))
        if conf is not None:
            argv += ["-conf", conf]
    storage = _option(argv, ("--storage",))
    if storage is not None and storage.split("://", 1)[0] in ("postgresql", "postgres") and _only_psycopg2():
        # SQLAlchemy >= 2.1 maps a bare postgresql:// to psycopg 3; the zoo extra ships psycopg2
        argv = _replace_option(argv, ("--storage",), "postgresql+psycopg2://" + storage.split("://", 1)[1])
    if any(_is_optimize(a) for a in argv) or _has_flag(argv, ("--trial-id",)):
        if storage is None:
            folder = os.path.abspath(_option(argv, _LOG_FLAGS) or "logs")
            argv += ["--storage", f"sqlite:///{os.path.join(folder, 'optuna.db')}"]
        if not _has_flag(argv, ("--study-name",)):
            argv += ["--study-name", default_study_name(argv, method if explicit_conf else None)]
    return argv


def _train_only_keys(algo: Optional[str]) -> tuple:
    """The keys rl-zoo3 must not pass to ``algo``'s constructor (``None``: any algorithm's file)."""
    from sb3_crowd.hyperparams import SB3_TRAIN_KEYS, TRAIN_ONLY_KEYS

    return TRAIN_ONLY_KEYS + (SB3_TRAIN_KEYS if algo not in (None, "dvl") else ())


def _entry_for_rl_zoo3(env_id: str, entry: Dict[str, Any], algo: Optional[str] = None) -> Dict[str, Any]:
    """One entry of :func:`conf_for_rl_zoo3`: the ``bc_*`` keys (and an SB3 algorithm's
    ``averaging_tau``) as callbacks, the other keys only ``sb3-crowd train`` reads removed."""
    from sb3_crowd.hyperparams import BC_KEYS

    kept = {k: v for k, v in entry.items() if k not in _train_only_keys(algo)}
    bc = {k: entry[k] for k in BC_KEYS if k in entry}
    callbacks: List[Dict[str, Any]] = []
    if bc.get("bc_episodes"):
        cloning = {k: v for k, v in bc.items() if k != "bc_critic_steps"}
        env_kwargs = entry.get("env_kwargs") or {}
        callbacks.append({"sb3_crowd.model_free.ORCACloning": dict(env_id=env_id, env_kwargs=env_kwargs, **cloning)})
        if bc.get("bc_critic_steps"):
            callbacks.append({"sb3_crowd.model_free.CriticWarmUp": dict(steps=int(bc["bc_critic_steps"]))})
    if algo not in (None, "dvl") and entry.get("averaging_tau") is not None:
        # rl-zoo3 saves the policy learn() ends with: the average, as sb3-crowd train ships it
        tau = float(entry["averaging_tau"])
        callbacks.append({"sb3_crowd.model_free.PolicyAveraging": dict(tau=tau, finish_with_average=True)})
    if not callbacks:
        return kept
    own = kept.get("callback") or []
    kept["callback"] = callbacks + (own if isinstance(own, list) else [own])
    return kept


def _pop_train_only_hyperparams(argv: List[str], algo: Optional[str] = None) -> Dict[str, Any]:
    """Remove the ``--hyperparams`` items whose key only ``sb3-crowd train`` reads
    (:data:`sb3_crowd.hyperparams.TRAIN_ONLY_KEYS`, e.g. ``bc_episodes:100``) from ``argv`` (in
    place; a group left empty goes too) and return them, values read as Python literals."""
    import ast

    train_only = _train_only_keys(algo)
    popped: Dict[str, Any] = {}
    out, i = [], 0
    while i < len(argv):
        a = argv[i]
        if a not in _HYPER_FLAGS:
            out.append(a)
            i += 1
            continue
        end = i + 1
        while end < len(argv) and not argv[end].startswith("-"):
            end += 1
        kept = []
        for item in argv[i + 1 : end]:
            key, _, value = item.partition(":")
            if key in train_only:
                try:
                    popped[key] = ast.literal_eval(value)
                except (ValueError, SyntaxError):
                    raise ValueError(f"--hyperparams {item!r}: {key} takes a number (or None)") from None
            else:
                kept.append(item)
        if kept:
            out += [a, *kept]
        i = end
    argv[:] = out
    return popped


def conf_for_rl_zoo3(
    conf: str, folder: str, overrides: Optional[Dict[str, Any]] = None, algo: Optional[str] = None
) -> str:
    """``conf`` itself, or, when its entries hold keys only ``sb3-crowd train`` reads
    (:data:`sb3_crowd.hyperparams.TRAIN_ONLY_KEYS`), a copy for rl-zoo3 written into ``folder``,
    since rl-zoo3 would pass those keys to the algorithm's constructor:

    - the behaviour-cloning keys (``bc_*``, e.g. the PPO recipe's ORCA cloning) become the entry's
      first callbacks, :class:`sb3_crowd.model_free.ORCACloning` (which clones when ``learn()``
      starts, demonstrations from the entry's env id and ``env_kwargs``) and, with
      ``bc_critic_steps``, :class:`sb3_crowd.model_free.CriticWarmUp`: rl-zoo3 runs the whole
      recipe, in training and in ``--optimize`` trials alike;
    - DVL's ``final_planning_discomfort_factor`` and ``patience`` are dropped: rl-zoo3 has its own
      evaluation and best model, which plans with the recipe's own factor;
    - for an SB3 ``algo`` (DVL's constructor takes it), ``averaging_tau`` becomes the callback
      :class:`sb3_crowd.model_free.PolicyAveraging` with ``finish_with_average``: the model
      rl-zoo3 saves at the end is the average.

    ``overrides``: such keys given on the command line (``--hyperparams bc_episodes:100``), set
    in every entry first. ``algo``: the algorithm the file is for (``None``: DVL's or unknown, so
    ``averaging_tau`` stays a constructor argument)."""
    import yaml

    from sb3_crowd.hyperparams import TRAIN_ONLY_KEYS, read_table

    table = read_table(conf)
    if overrides:
        table = {k: {**e, **overrides} if isinstance(e, dict) else e for k, e in table.items()}
    if not any(isinstance(e, dict) and set(e) & set(_train_only_keys(algo)) for e in table.values()):
        return conf
    rewritten = {
        env_id: _entry_for_rl_zoo3(env_id, entry, algo) if isinstance(entry, dict) else entry
        for env_id, entry in table.items()
    }
    os.makedirs(folder, exist_ok=True)
    copy = os.path.join(os.path.abspath(folder), os.path.basename(conf).rsplit(".", 1)[0] + "_for_rl_zoo3.yml")
    with open(copy, "w") as f:
        f.write(
            f"# {conf} for rl-zoo3: the bc_* keys (and an SB3 algorithm's averaging_tau) as callbacks, without the keys only sb3-crowd train reads "
            f"({', '.join(k for k in TRAIN_ONLY_KEYS if not k.startswith('bc_'))})\n"
        )
        yaml.safe_dump(rewritten, f, sort_keys=False)
    return copy


def argv_for_rl_zoo3(argv: Sequence[str]) -> List[str]:
    """``argv`` with its ``-conf`` YAML through :func:`conf_for_rl_zoo3` (the copy in the log
    folder; ``--hyperparams`` items of keys only ``sb3-crowd train`` reads move into it), and a
    note on stderr when the file was rewritten."""
    argv = list(argv)
    conf = _option(argv, _CONF_FLAGS)
    if conf is None or not conf.endswith((".yml", ".yaml")) or not os.path.isfile(conf):
        return argv
    algo = _algo(argv)
    overrides = _pop_train_only_hyperparams(argv, algo)
    copy = conf_for_rl_zoo3(conf, _option(argv, _LOG_FLAGS) or "logs", overrides, algo)
    if copy == conf:
        return argv
    print(
        f"sb3_crowd.zoo: {conf}: its bc_* keys (and an SB3 algorithm's averaging_tau) run as the callbacks "
        f"sb3_crowd.model_free.ORCACloning, CriticWarmUp (and PolicyAveraging), and the final planning factor "
        f"and patience are sb3-crowd train's only; training with {copy}",
        file=sys.stderr,
    )
    return _replace_option(argv, _CONF_FLAGS, copy)


def check_conf(argv: Sequence[str]) -> None:
    """Validate the ``-conf`` YAML entry of ``--env`` the way ``sb3-crowd train`` does
    (:func:`sb3_crowd.hyperparams.validate_entry`), so both paths reject the same mistakes with the
    same message before rl-zoo3 starts. ``--hyperparams`` values are rl-zoo3's Python expressions and
    are left to it."""
    from sb3_crowd.hyperparams import ALGORITHMS, read_entry, validate_entry

    conf, env_id, algo = _option(argv, _CONF_FLAGS), _option(argv, ("--env",)), _algo(argv)
    if conf is None or env_id is None or algo not in ALGORITHMS or not conf.endswith((".yml", ".yaml")):
        return
    if not os.path.isfile(conf):
        raise FileNotFoundError(f"no hyperparameter file {conf!r}")
    validate_entry(read_entry(conf, env_id), conf, env_id, algo=algo)


def ensure_study(storage: str, study_name: str, attempts: int = 6) -> None:
    """Create the Optuna study rl-zoo3 will load (``direction="maximize"``) if it is missing.

    Several workers starting at once would otherwise race on creating the tables and the study
    (an ``IntegrityError`` or "table already exists" in one of them); this retries instead.
    SQLite files get their folder created.
    """
    import optuna

    if storage.startswith("sqlite:///"):
        path = storage[len("sqlite:///") :]
        if path and path != ":memory:":
            os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    if storage.endswith(".log"):  # rl-zoo3's journal-file storage
        os.makedirs(os.path.dirname(os.path.abspath(storage)), exist_ok=True)
        target: Any = optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(storage))
    else:
        target = storage
    for attempt in range(attempts):
        try:
            optuna.create_study(storage=target, study_name=study_name, direction="maximize", load_if_exists=True)
            return
        except Exception:  # noqa: BLE001  (sqlalchemy errors of a concurrent creation)
            if attempt == attempts - 1:
                raise
            time.sleep(0.2 * (attempt + 1) + random.random() * 0.3)


# ------------------------------------------------------------------ enjoy: a log folder is data

TRUST_FLAG = "--trust-model-file"
#: ``config.yml`` keys that rl-zoo3's enjoy turns into code: classes it imports and calls, and
#: ``normalize`` (``eval``-ed; its statistics are unpickled from ``vecnormalize.pkl``).
CODE_KEYS = ("env_wrapper", "vec_env_wrapper", "callback", "normalize")
#: The callbacks the bridge itself writes (:func:`conf_for_rl_zoo3`): a ``callback`` naming only
#: these is this package's, not code from the log folder.
BRIDGE_CALLBACKS = (
    "sb3_crowd.model_free.ORCACloning",
    "sb3_crowd.model_free.CriticWarmUp",
    "sb3_crowd.model_free.PolicyAveraging",
)


def _bridge_callbacks_only(value: Any) -> bool:
    entries = value if isinstance(value, list) else [value]
    names = [next(iter(e)) if isinstance(e, dict) and len(e) == 1 else e for e in entries]
    return all(isinstance(n, str) and n in BRIDGE_CALLBACKS for n in names)


class UntrustedLogFolder(ValueError):
    """A log folder (YAML or model file) that ``enjoy`` would have to run code to read."""


def _refusal(what: str) -> str:
    return (
        f"{what}; rl-zoo3 would run code to read it. Only for a log folder you trust: "
        f"sb3-crowd zoo enjoy ... {TRUST_FLAG}"
    )


def _construct_ordered_dict(loader, node):
    """``!!python/object/apply:collections.OrderedDict [[[key, value], ...]]``, as yaml.dump writes it."""
    import yaml

    if isinstance(node, yaml.SequenceNode):
        args = loader.construct_sequence(node, deep=True)
    elif isinstance(node, yaml.MappingNode):
        value = loader.construct_mapping(node, deep=True)
        if set(value) - {"args"}:
            raise UntrustedLogFolder(_refusal(f"{node.start_mark.name}: an OrderedDict tag with {sorted(value)}"))
        args = value.get("args", [])
    else:
        args = []
    if len(args) > 1 or not all(
        isinstance(pair, (list, tuple)) and len(pair) == 2 for pair in (args[0] if args else [])
    ):
        raise UntrustedLogFolder(_refusal(f"{node.start_mark.name}: an OrderedDict tag that is not a list of pairs"))
    return OrderedDict((k, v) for k, v in (args[0] if args else []))


def _zoo_yaml_loader():
    import yaml

    class ZooYAMLLoader(yaml.SafeLoader):
        """Safe YAML plus what rl-zoo3 writes into a log folder (``OrderedDict``, tuples); any
        other tag (``!!python/object/apply:os.system``, ...) raises :class:`UntrustedLogFolder`."""

        def construct_undefined(self, node):
            raise UntrustedLogFolder(
                _refusal(
                    f"{node.start_mark.name}: YAML tag {node.tag!r} (line {node.start_mark.line + 1}) names Python code"
                )
            )

    ZooYAMLLoader.add_constructor(
        "tag:yaml.org,2002:python/object/apply:collections.OrderedDict", _construct_ordered_dict
    )
    ZooYAMLLoader.add_constructor(
        "tag:yaml.org,2002:python/tuple", lambda loader, node: tuple(loader.construct_sequence(node, deep=True))
    )
    ZooYAMLLoader.add_constructor(None, ZooYAMLLoader.construct_undefined)
    return ZooYAMLLoader


class _SafeYAML:
    """Stands in for the ``yaml`` module inside rl-zoo3: ``yaml.UnsafeLoader`` is the safe loader."""

    def __init__(self, loader):
        import yaml

        self._yaml, self.UnsafeLoader = yaml, loader

    def __getattr__(self, name: str):
        return getattr(self._yaml, name)


def check_saved_hyperparams(stats_path: str, loader=None) -> None:
    """Refuse a log folder's ``config.yml`` that names code (:data:`CODE_KEYS`) or Python tags."""
    import yaml

    path = os.path.join(stats_path, "config.yml")
    if not os.path.isfile(path):
        return
    with open(path) as f:
        hyperparams = yaml.load(f, Loader=loader or _zoo_yaml_loader())
    hyperparams = hyperparams if isinstance(hyperparams, dict) else {}
    named = [k for k in CODE_KEYS if hyperparams.get(k)]
    if "callback" in named and _bridge_callbacks_only(hyperparams["callback"]):
        named.remove("callback")
    if named:
        raise UntrustedLogFolder(_refusal(f"{path}: sets {', '.join(named)}"))


def _safe_algo(cls):
    """``cls`` whose ``load`` goes through :func:`sb3_crowd.models.load_sb3` (restricted unpickling)."""
    from sb3_crowd.models import load_sb3

    class Safe(cls):
        @classmethod
        def load(klass, path, *args, **kwargs):
            try:
                return load_sb3(cls, path, *args, trusted=False, **kwargs)
            except ValueError as exc:
                raise UntrustedLogFolder(str(exc)) from None

    Safe.__name__, Safe.__qualname__, Safe.__module__ = cls.__name__, cls.__qualname__, cls.__module__
    return Safe


@contextlib.contextmanager
def safe_enjoy():
    """Within the block, rl-zoo3's ``enjoy`` reads YAML with :class:`ZooYAMLLoader`, refuses a
    ``config.yml`` with :data:`CODE_KEYS` and loads models without unrestricted unpickling."""
    import rl_zoo3.enjoy as enjoy_module
    import rl_zoo3.utils as zoo_utils

    loader = _zoo_yaml_loader()
    original_get = enjoy_module.get_saved_hyperparams

    def get_saved_hyperparams(stats_path, *args, **kwargs):
        check_saved_hyperparams(stats_path, loader)
        return original_get(stats_path, *args, **kwargs)

    algos = dict(zoo_utils.ALGOS)
    saved = {m: m.yaml for m in (enjoy_module, zoo_utils)}
    try:
        for module in saved:
            module.yaml = _SafeYAML(loader)
        enjoy_module.get_saved_hyperparams = get_saved_hyperparams
        zoo_utils.ALGOS.update({k: _safe_algo(v) for k, v in algos.items()})  # the dict enjoy imported
        yield
    finally:
        for module, original in saved.items():
            module.yaml = original
        enjoy_module.get_saved_hyperparams = original_get
        zoo_utils.ALGOS.update(algos)


def run(command: str, argv: Sequence[str]) -> int:
    """Run rl-zoo3's ``train`` or ``enjoy`` with ``argv`` (as on its command line).

    ``enjoy`` runs inside :func:`safe_enjoy` unless ``argv`` has ``--trust-model-file``.
    """
    if command not in ("train", "enjoy"):
        raise ValueError(f"unknown zoo command {command!r} (available: train, enjoy)")
    argv = list(argv)
    trusted = TRUST_FLAG in argv
    argv = [a for a in argv if a != TRUST_FLAG]
    if trusted and command != "enjoy":
        print(f"sb3_crowd.zoo: error: {TRUST_FLAG} is an enjoy option", file=sys.stderr)
        return 2
    try:
        full = build_argv(command, argv)
    except ValueError as exc:
        print(f"sb3_crowd.zoo: error: {exc}", file=sys.stderr)
        return 2
    if command == "train" and "-h" not in full and "--help" not in full:
        try:
            check_conf(full)  # the user's file, before the bridge rewrites it for rl-zoo3
            full = argv_for_rl_zoo3(full)
        except (ValueError, FileNotFoundError) as exc:
            print(f"sb3_crowd.zoo: error: {exc}", file=sys.stderr)
            return 2
    register()
    if command == "train" and any(_is_optimize(a) for a in full):
        storage, study_name = _option(full, ("--storage",)), _option(full, ("--study-name",))
        if storage and study_name:
            ensure_study(storage, study_name)
            print(f"sb3_crowd.zoo: Optuna study {study_name!r} in {storage}", file=sys.stderr)
    if command == "train":
        from rl_zoo3.train import train as entry
    else:
        from rl_zoo3.enjoy import enjoy as entry
    saved = sys.argv
    sys.argv = [f"rl_zoo3.{command}", *full]
    guard = safe_enjoy() if command == "enjoy" and not trusted else contextlib.nullcontext()
    try:
        with guard:
            entry()
    except SystemExit as exc:  # argparse errors and -h
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    except UntrustedLogFolder as exc:
        print(f"sb3_crowd.zoo: error: {exc}", file=sys.stderr)
        return 2
    finally:
        sys.argv = saved
    return 0


def _configs_command(argv: Sequence[str]) -> int:
    check = "--check" in argv
    changed = write_method_configs(check=check)
    for path in changed:
        print(("stale: " if check else "wrote: ") + path)
    if not changed:
        print("zoo_configs/dvl_<method>.yml are up to date")
    return 1 if check and changed else 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "configs":
        return _configs_command(argv[1:])
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in ("train", "enjoy"):
        print(
            __doc__.split("\n\n")[0] + "\n\nusage: python -m sb3_crowd.zoo {train,enjoy} [rl-zoo3 arguments]"
            "\n       python -m sb3_crowd.zoo configs [--check]",
            file=sys.stderr if argv and argv[0] not in ("-h", "--help") else sys.stdout,
        )
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    return run(argv[0], argv[1:])


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
