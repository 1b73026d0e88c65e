"""Run rl-zoo3 itself with the crowd envs and :class:`sb3_crowd.DVL`.

    python -m sb3_crowd.zoo train --algo dvl --env CrowdNav/CircleCrossing-v0 -n 300 -f logs/
    python -m sb3_crowd.zoo enjoy --algo dvl --env CrowdNav/CircleCrossing-v0 -f logs/ -n 50 --no-render
    sb3-crowd zoo train --algo ppo --env CrowdNav/CircleCrossing-v0 -f logs/
    sb3-crowd zoo train --algo dvl --env CrowdNav/CircleCrossing-v0 -f logs/ \\
        --hyperparams il_episodes:10 il_epochs:1 n_envs:2 batch_size:16

This is a thin bridge, not a reimplementation: it registers DVL with rl-zoo3 (``"dvl"`` in
``rl_zoo3.utils.ALGOS``, the dict ``rl_zoo3.train``/``rl_zoo3.enjoy``/``ExperimentManager``
look algorithms up in, plus a sampler in ``HYPERPARAMS_SAMPLER`` for ``--optimize``), makes the
extractor classes resolvable in YAML strings, adds ``--gym-packages crowd_sim`` and, for
``train``, defaults ``-conf`` to ``zoo_configs/<algo>.yml`` (package data
``sb3_crowd.zoo_configs``: dvl.yml, ppo.yml, dqn.yml) when no ``-conf``/``--conf-file``/
``-c`` is given; then it calls ``rl_zoo3.train.train()`` / ``rl_zoo3.enjoy.enjoy()`` with
``sys.argv`` set. All other arguments are rl-zoo3's own (``python -m sb3_crowd.zoo train -h``).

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
  Python expressions, e.g. ``optimizer:"'sgd'"``).
- rl-zoo3 builds envs with ``make_vec_env`` (DummyVecEnv of ``gym.make`` + ``Monitor``); DVL reads
  the world settings with ``env.get_attr("config")``, which SB3's DummyVecEnv resolves through
  the wrappers. rl-zoo3's runs use one Python env per world (slower than ``sb3-crowd train``'s
  batched worlds) and rl-zoo3's own evaluation (``--eval-freq``, ``--eval-episodes``), not the
  paper's reference test cases; evaluate a zoo model with
  ``sb3-crowd eval --model LOGDIR/dvl/<env>_1/best_model.zip`` (or ``<env>.zip``).

Known rl-zoo3 pitfalls
----------------------
- ``enjoy`` and ``--optimize`` need ``requests`` and ``pandas`` (and ``optuna``): install the
  ``zoo`` extra, ``pip install "sb3-crowd[zoo]"``.
- ``--trial-id 0`` is ignored by rl-zoo3 (it tests ``if self.trial_id``): with
  ``--storage/--study-name`` it silently loads nothing from the study. The bridge warns; pass the
  parameters of trial 0 with ``--hyperparams`` instead.
- ``--optimize`` with rl-zoo3's PPO/DQN samplers REPLACES ``policy_kwargs`` by a sampled
  ``net_arch`` dict, dropping ``features_extractor_class`` (the crowd extractor): for those algos
  the bridge re-adds the YAML's ``features_extractor_class``/``features_extractor_kwargs`` to
  the sampled ``policy_kwargs``. The ``dvl`` sampler (:func:`sample_dvl_params`) samples no
  ``policy_kwargs`` at all, so the value policy and its extractor are kept.
- ``enjoy`` passes ``buffer_size=1`` only to the algos it knows as off-policy; DVL loads with its
  saved buffer size (memory is only reserved, not touched).
"""

from __future__ import annotations

import importlib.resources
import sys
import warnings
from typing import Any, Dict, List, Optional, Sequence

#: Names made available to rl-zoo3's ``eval`` of YAML strings.
EXTRA_NAMES = ("SARLExtractor", "LMSARLExtractor", "LSTMRLExtractor", "CADRLExtractor",
               "SARLPolicy", "LMSARLPolicy", "LSTMRLPolicy", "CADRLPolicy", "DVL")
_CONF_FLAGS = ("-conf", "--conf-file", "-c")  # rl-zoo3 train's config option (argparse prefixes aside)
_registered = False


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


def register() -> None:
    """Register DVL, its sampler and the extractor names with rl-zoo3 (idempotent)."""
    global _registered
    if _registered:
        return
    import crowd_sim  # noqa: F401  (registers the CrowdNav/ ids)
    import rl_zoo3.exp_manager as exp_manager
    import rl_zoo3.hyperparams_opt as hyperparams_opt
    import rl_zoo3.utils as zoo_utils

    import sb3_crowd
    from sb3_crowd.dvl import DVL

    zoo_utils.ALGOS["dvl"] = DVL  # the same dict object rl_zoo3.train/enjoy/exp_manager imported
    hyperparams_opt.HYPERPARAMS_SAMPLER["dvl"] = sample_dvl_params
    hyperparams_opt.HYPERPARAMS_CONVERTER["dvl"] = _convert_dvl_params
    for algo in ("ppo", "dqn"):
        sampler = hyperparams_opt.HYPERPARAMS_SAMPLER.get(algo)
        if sampler is not None and not hasattr(sampler, "__wrapped__"):
            hyperparams_opt.HYPERPARAMS_SAMPLER[algo] = _keep_extractor(sampler)
    for module in (exp_manager, zoo_utils):
        for name in EXTRA_NAMES:
            setattr(module, name, getattr(sb3_crowd, name))

    # Remember the running ExperimentManager so the PPO/DQN sampler wrappers see the YAML's
    # policy_kwargs (rl-zoo3 passes the sampler no hyperparameters).
    original_init = exp_manager.ExperimentManager.__init__

    def init(self, *args, **kwargs):
        original_init(self, *args, **kwargs)
        _ACTIVE_MANAGER[:] = [self]

    exp_manager.ExperimentManager.__init__ = init
    _registered = True


def default_config(algo: str) -> Optional[str]:
    """Path of ``zoo_configs/<algo>.yml`` (package data), or ``None`` if there is none."""
    path = importlib.resources.files("sb3_crowd.zoo_configs").joinpath(f"{algo}.yml")
    return str(path) if path.is_file() else None


def _has_flag(argv: Sequence[str], flags: Sequence[str]) -> bool:
    return any(a in flags or any(a.startswith(f + "=") for f in flags) for a in argv)


def _algo(argv: Sequence[str]) -> str:
    for i, a in enumerate(argv):
        if a == "--algo" and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith("--algo="):
            return a.split("=", 1)[1]
    return "ppo"  # rl-zoo3's default


def build_argv(command: str, argv: Sequence[str]) -> List[str]:
    """The rl-zoo3 arguments for ``command`` (train/enjoy): ``argv`` plus the bridge's defaults."""
    argv = list(argv)
    if "--gym-packages" in argv:
        i = argv.index("--gym-packages")
        argv.insert(i + 1, "crowd_sim")
    else:
        argv += ["--gym-packages", "crowd_sim"]
    if command == "train" and not _has_flag(argv, _CONF_FLAGS) and "-h" not in argv and "--help" not in argv:
        conf = default_config(_algo(argv))
        if conf is not None:
            argv += ["-conf", conf]
    if command == "train" and "--trial-id" in argv:
        i = argv.index("--trial-id")
        if i + 1 < len(argv) and argv[i + 1].strip() == "0":
            warnings.warn("rl-zoo3 ignores --trial-id 0 (it loads nothing from the study); pass trial 0's "
                          "parameters with --hyperparams instead", stacklevel=2)
    return argv


def run(command: str, argv: Sequence[str]) -> int:
    """Run rl-zoo3's ``train`` or ``enjoy`` with ``argv`` (as on its command line)."""
    if command not in ("train", "enjoy"):
        raise ValueError(f"unknown zoo command {command!r} (available: train, enjoy)")
    register()
    full = build_argv(command, argv)
    if command == "train":
        from rl_zoo3.train import train as entry
    else:
        from rl_zoo3.enjoy import enjoy as entry
    saved = sys.argv
    sys.argv = [f"rl_zoo3.{command}", *full]
    try:
        entry()
    except SystemExit as exc:  # argparse errors and -h
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    finally:
        sys.argv = saved
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in ("train", "enjoy"):
        print(__doc__.split("\n\n")[0] + "\n\nusage: python -m sb3_crowd.zoo {train,enjoy} [rl-zoo3 arguments]",
              file=sys.stderr if argv and argv[0] not in ("-h", "--help") else sys.stdout)
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    return run(argv[0], argv[1:])


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
