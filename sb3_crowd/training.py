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
import math
import numbers
import os
import time
import warnings
from typing import TYPE_CHECKING, Any, Dict, Optional, Sequence

from stable_baselines3.common.callbacks import BaseCallback

from sb3_crowd.callbacks import CHECKPOINT, REPLAY_BUFFER, TARGET_SELECTIONS

if TYPE_CHECKING:
    from sb3_crowd.budget import Budget

#: Default number of validations over a run (val_freq = n_timesteps // this). Quality swings between
#: checkpoints, so frequent validation on all 500 val cases is what makes selection reliable.
VALIDATIONS_PER_RUN = 16
#: Default number of val cases each validation runs (a recipe entry's ``val_cases`` or
#: ``--val-cases`` changes it).
DEFAULT_VAL_CASES = 500

#: ``sb3-crowd train``'s early stopping (``--patience``): stop after this many validations in a row
#: without a better model (:func:`sb3_crowd.callbacks.stop_index`). Chosen on a development split
#: (results/selection_study_invisible.md): on the dev-seed runs it picked a model at least as good
#: as running to the end, sooner. :func:`train` itself runs to the end unless given ``patience``.
DEFAULT_PATIENCE: Optional[int] = 4
#: ``sb3-crowd train``'s confirmation pass (``--confirm``): off. Re-validating the best 3 models on
#: val cases 500-999 picked a model with a lower success rate on the development split on each dev
#: seed (results/selection_study_invisible.md).
DEFAULT_CONFIRM = 0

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


def recipe_patience(
    algo: str,
    policy: Optional[str],
    env_id: str,
    config: Optional[str] = None,
    overrides: Optional[Dict[str, Any]] = None,
) -> Optional[int]:
    """The early stopping ``sb3-crowd train`` uses without ``--patience``: the recipe entry's
    ``patience`` (0: none, train all ``n_timesteps``) or else :data:`DEFAULT_PATIENCE`, for DVL
    and SB3's algorithms alike. The visible recipe trains to the end: its models late in RL,
    planning with its final factor, met the line on more dev seeds than the earlier ones patience 4
    stops at (docs/training.md)."""
    from sb3_crowd.hyperparams import config_path, entry_method, load_entry, validate_entry
    from sb3_crowd.methods import methods

    if policy is not None and policy not in methods():
        return DEFAULT_PATIENCE  # train() names what is wrong with the policy
    method = (policy or entry_method(algo, env_id, config)) if algo == "dvl" else None
    params = load_entry(algo, env_id, config, overrides, method=method)
    if "patience" not in params:
        return DEFAULT_PATIENCE
    value = validate_entry(
        {"patience": params["patience"]}, config_path(algo, config, method), env_id, overrides, algo=algo
    )["patience"]
    return value or None


def validation_env_kwargs(env_kwargs: Dict[str, Any]) -> Dict[str, Any]:
    """Validation runs on the env id's own crowd (the test setting), whatever the training crowd.

    CADRL trains with ``human_num=1`` (its method entry), a varied crowd with ``min_humans``, but
    each is selected, like every method, on the five-human validation cases; the other env kwargs
    (``max_humans``, ...) are kept.
    """
    return {k: v for k, v in env_kwargs.items() if k not in ("human_num", "min_humans")}


def train(
    algo: str = "dvl",
    policy: Optional[str] = None,
    env_id: str = "CrowdNav/CircleCrossing-v0",
    out: str = "runs/sarl",
    *,
    config: Optional[str] = None,
    seed: int = 0,
    overrides: Optional[Dict[str, Any]] = None,
    val_freq: Optional[float] = None,
    val_cases: Optional[int] = None,
    threads: Optional[int] = None,
    progress_bar: bool = True,
    snapshots: bool = False,
    verbose: int = 1,
    callbacks: Optional[list] = None,
    budget: Optional[float | Budget] = None,
    overwrite: bool = False,
    patience: Optional[int] = None,
    confirm: int = 0,
    init_from: Optional[str] = None,
) -> Dict[str, Any]:
    """Train (or resume) a run in ``out``; returns the summary written to ``summary.json``.

    ``policy``: the method (:mod:`sb3_crowd.methods`); ``None``: the one whose policy the config's
    entry names (``policy: 'SARLPolicy'``), SARL if it names none. ``val_freq``: validate every
    that many env steps (default ``n_timesteps / validations``, the recipe entry's ``validations``
    or :data:`VALIDATIONS_PER_RUN`); 0 or negative: no periodic validation, one when training ends
    (``model.zip`` is then the final model). ``val_cases``: validation cases (1 to 1,000; default
    the recipe entry's ``val_cases`` or :data:`DEFAULT_VAL_CASES`). The recipe entry's
    ``val_crowds`` (human counts; ``--hyperparams "val_crowds=[5, 20]"``) validates on those
    cases at each of these crowd sizes and selects on the pooled metrics
    (:func:`sb3_crowd.callbacks.validation_metrics`); without it, on the env's own crowd.

    An ``out`` that holds a run resumes it only with the same settings (algo, method, env and its
    kwargs, seed, every hyperparameter, ``val_cases``): otherwise a ``ValueError`` names the
    differences, and ``overwrite=True`` deletes the run's files (:data:`RUN_FILES`, nothing
    else) and starts afresh. Every argument is checked before anything is written.

    ``callbacks``: more SB3 callbacks for ``learn()``, after the run's own. ``budget``: stop
    ``learn()`` after that many seconds of training (wall-clock, validation excluded), or a
    :class:`sb3_crowd.budget.Budget` (CPU clock, number of validations, schedules over the
    budget); validation then runs at equally spaced times over the budget instead of every
    ``val_freq`` steps, and ``budget.json`` records how the budget was spent. The recipe's
    ``n_timesteps`` still caps the run.

    ``init_from`` (DVL): a shipped model's name or a ``model.zip`` whose value network the run
    starts from instead of ORCA imitation (``il_episodes`` is then 0): fine-tuning a trained
    model on another crowd, human model or reward. The method must be the model's (same network);
    ``hyperparameters.json`` records the model and its SHA-256, so a resume starts from the same.
    ``patience``: stop after that many validations in a row without a better model
    (:func:`sb3_crowd.callbacks.stop_index`; ``None``: run all ``n_timesteps``); rerunning a run
    that stopped does not train on. ``confirm``: when the run ends, re-validate its best
    ``confirm`` models on ``val_cases`` more val cases and keep the best on all of them
    (:func:`confirm_selection`; 0: off). Neither applies to a ``budget`` run.

    ``summary.json``'s ``wall_clock_s`` is the training seconds that led to the final model: a run
    resumed after a kill counts the seconds up to the checkpoint it resumed from (kept in the
    checkpoint) plus its own; the work lost after that checkpoint is not counted.
    """
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import VecMonitor

    from sb3_crowd.callbacks import (
        AtomicCheckpointCallback,
        ValidationCallback,
        stop_index,
        write_json_atomic,
    )
    from sb3_crowd.dvl import DVL
    from sb3_crowd.hyperparams import (
        config_path,
        entry_method,
        load_entry,
        parse_policy_kwargs,
        parse_schedule,
        validate_entry,
    )
    from sb3_crowd.methods import get_method, methods
    from sb3_crowd.vec_env import make_crowd_vec_env

    if init_from is not None and algo != "dvl":
        raise ValueError(f"init_from: only DVL runs start from a trained model, not algo={algo!r}")
    if algo != "dvl":  # SB3's own algorithms: PPO, A2C, DQN, SAC
        from sb3_crowd.model_free import train as train_model_free

        val_cases = DEFAULT_VAL_CASES if val_cases is None else val_cases

        return train_model_free(
            algo,
            policy,
            env_id,
            out,
            config=config,
            seed=seed,
            overrides=overrides,
            val_freq=val_freq,
            val_cases=val_cases,
            threads=threads,
            progress_bar=progress_bar,
            snapshots=snapshots,
            verbose=verbose,
            callbacks=callbacks,
            budget=budget,
            overwrite=overwrite,
            patience=patience,
            confirm=confirm,
        )
    if policy is None:
        policy = entry_method(algo, env_id, config)
    if policy not in methods():
        raise ValueError(f"unknown policy {policy!r} for dvl (available: {', '.join(methods())})")
    get_method(policy)
    _check_run_arguments(out, seed, val_freq, DEFAULT_VAL_CASES if val_cases is None else val_cases, threads, overrides)
    params = load_entry(algo, env_id, config, overrides, method=policy)
    params = validate_entry(params, config_path(algo, config, policy), env_id, overrides, algo=algo)
    recipe_val_cases = params.pop("val_cases", None)  # validate_entry checked its range
    validations = params.pop("validations", None) or VALIDATIONS_PER_RUN
    val_crowds = params.pop("val_crowds", None)  # validate_entry checked it
    val_cases = (recipe_val_cases or DEFAULT_VAL_CASES) if val_cases is None else val_cases
    check_stopping(patience, confirm, val_cases, budget)
    if budget is not None:
        from sb3_crowd.budget import Budget

        budget = Budget.of(budget)  # checks it
    n_timesteps = int(float(params.pop("n_timesteps")))
    n_envs = int(params.pop("n_envs", 1))
    init = None
    if init_from is not None:
        from sb3_crowd.models import resolve_model_path

        init_path = resolve_model_path(init_from)  # a missing model is refused before anything is written
        init = dict(model=str(init_from), sha256=_sha256(init_path))
        params["il_episodes"] = 0  # the model's network replaces the imitation
    final_factor = params.pop("final_planning_discomfort_factor", None)
    selection = params.pop("selection", None) or "score"
    validation_planning = params.pop("validation_planning", None) or "training"
    if validation_planning == "final" and final_factor is None:
        raise ValueError(
            f"{config_path(algo, config, policy)}: validation_planning 'final' needs the entry's "
            "final_planning_discomfort_factor (the factor the selected model plans with)"
        )
    if selection in TARGET_SELECTIONS and confirm:
        raise ValueError(
            f"selection {selection!r} and confirm: the confirmation pass ranks by the score alone; use one"
        )
    # the target of the validation world: the five-human test setting, not a training crowd
    val_world = None if val_crowds else validation_env_kwargs(params.get("env_kwargs") or {})
    selection, misses = selection_rule(selection, policy, env_id, val_world)
    params.pop("patience", None)  # the CLI's default (recipe_patience); train() takes it as an argument
    policy_name = params.pop("policy")
    policy_kwargs = params.pop("policy_kwargs", None)
    if isinstance(policy_kwargs, str):  # rl-zoo3 writes policy_kwargs as a string
        policy_kwargs = parse_policy_kwargs(policy_kwargs, config_path(algo, config, policy))
    env_kwargs = params.pop("env_kwargs", None) or {}
    _check_val_crowds(env_id, env_kwargs, val_crowds, config_path(algo, config, policy))
    for key in ("learning_rate",):
        if isinstance(params.get(key), str):
            params[key] = parse_schedule(key, params[key])
    default_freq = max(n_timesteps // validations, n_envs)
    eval_freq = default_freq if val_freq is None else max(int(val_freq), 0)  # 0: no periodic validation
    checkpoint_freq = eval_freq or default_freq  # a checkpoint after each validation
    settings = _json(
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
            **({} if final_factor is None else {"final_planning_discomfort_factor": final_factor}),
            # recorded only when not the default, so a run made before these existed resumes
            **({} if selection == "score" else {"selection": selection}),
            **({} if validation_planning == "training" else {"validation_planning": validation_planning}),
            val_freq=eval_freq,
            val_cases=int(val_cases),
            **({} if not val_crowds else {"val_crowds": list(val_crowds)}),
            **stopping_settings(patience, confirm),
            **({} if init is None else {"init_from": init}),
        )
    )
    from crowd_sim.env import env_config

    open_run_dir(
        out,
        settings,
        _checkpoint_view(settings, params, env_config(env_id, **env_kwargs)),
        overwrite=overwrite,
        threads=threads,
        verbose=verbose,
    )
    env = VecMonitor(make_crowd_vec_env(env_id, n_envs=n_envs, seed=seed, **env_kwargs))
    checkpoint = os.path.join(out, CHECKPOINT)
    buffer_path = os.path.join(out, REPLAY_BUFFER)
    resumed = os.path.exists(checkpoint)
    summary_path = os.path.join(out, "summary.json")
    previous = _read_summary(summary_path) if resumed else {}
    if resumed:
        model = _load_checkpoint(DVL, checkpoint, env)
        if os.path.exists(buffer_path):
            _load_replay_buffer(model, buffer_path)
        else:
            warnings.warn(
                f"{out}: {REPLAY_BUFFER} is missing: resuming with an empty replay buffer (the "
                "demonstrations and past transitions are lost; the run will differ from an "
                "uninterrupted one). Start afresh with --overwrite to avoid this.",
                stacklevel=2,
            )
        if verbose:
            print(f"resuming {out} at {model.num_timesteps} steps")
    else:
        model = DVL(policy_name, env, policy_kwargs=policy_kwargs, seed=seed, verbose=0, device="cpu", **params)
        if init is not None:
            start_from(model, init_path, init_from)
    model.set_logger(configure(os.path.join(out, "logs"), ["csv", "tensorboard"] + (["stdout"] if verbose > 1 else [])))
    from sb3_crowd.budget import BudgetCallback

    selecting = dict(
        selection=selection,
        misses=misses,
        planning_discomfort_factor=final_factor if validation_planning == "final" else None,
    )
    validation = (
        ValidationCallback(
            env_id,
            eval_freq=eval_freq,
            n_cases=val_cases,
            save_dir=out,
            snapshots=snapshots,
            verbose=verbose,
            patience=patience,
            keep_top=confirm,
            crowds=val_crowds,
            **selecting,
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
            crowds=val_crowds,
            **selecting,
            **validation_env_kwargs(env_kwargs),
        )
    )
    clock = RunClock(*_clock_base(model, previous, out) if resumed else (0.0, 0.0))
    checkpoints = AtomicCheckpointCallback(out, save_freq=checkpoint_freq)
    remaining = max(n_timesteps - model.num_timesteps, 0)
    if resumed and stopped_early(out, patience):
        remaining = 0  # it stopped: nothing left to gain
    if remaining > 0 or not resumed:
        # the clock is before the checkpoint callback: each checkpoint holds the run's seconds
        model.learn(
            remaining,
            callback=[validation, clock, checkpoints, *(callbacks or [])],
            progress_bar=progress_bar,
            reset_num_timesteps=not resumed,
        )
        clock.update(model)
        checkpoints.save()
    else:  # killed after its last checkpoint: nothing to train, read the curve back for the summary
        validation.init_callback(model)
    history = validation.history
    confirmation = confirm_selection(out, history, confirm, env_id, val_cases, env_kwargs, verbose, val_crowds)
    selected = selected_point(history, confirmation, selection, misses)
    planning_s = None
    if final_factor is not None and selected is not None:
        began = time.perf_counter()
        selected = plan_final_model(out, selected, final_factor, env_id, val_cases, env_kwargs, verbose, val_crowds)
        planning_s = time.perf_counter() - began  # after the run: not in wall_clock_s
    summary = {
        "env": env_id,
        "policy": policy_name,
        "method": policy,
        "env_kwargs": env_kwargs,
        "seed": seed,
        "timesteps": int(model.num_timesteps),
        "episodes": int(model._episode_num),
        "wall_clock_s": clock.seconds()[0],
        "pretrain_s": model.wall_clock["pretrain"] or previous.get("pretrain_s", 0.0),
        **({"planned_precision": model.planned_precision} if hasattr(model, "planned_precision") else {}),
        "selected": selected,
        "stopped_early": stop_index(history, patience) is not None,
        "confirmation": confirmation,
        **({} if planning_s is None else {"final_planning_s": planning_s}),
        "model": os.path.join(out, "model.zip"),
        "history": history,
    }
    write_json_atomic(summary_path, summary, indent=2)  # a kill never truncates it
    env.close()
    model.logger.close()  # its CSV and TensorBoard files
    return summary


#: What ``train()`` writes into a run directory: ``overwrite=True`` deletes these and nothing else.
RUN_FILES = (
    "checkpoint.zip",
    "replay_buffer.pkl",
    "model.zip",
    "validation.jsonl",
    "summary.json",
    "hyperparameters.json",
    "budget.json",
    "checkpoint.tmp.zip",
    "replay_buffer.tmp.pkl",
    "model.tmp.zip",
    "summary.json.tmp",
    "validation.jsonl.tmp",
    "hyperparameters.json.tmp",
    "confirmation.json",
    "confirmation.json.tmp",
)
#: The confirmation pass's evaluations in a run directory (:func:`confirm_selection`).
CONFIRMATION = "confirmation.json"
#: The directories ``train()`` writes into a run directory (deleted with it, never counted as a run).
RUN_DIRS = ("logs", "snapshots", "candidates")
#: Settings a resume may change: the config file's path (its values are compared) and the
#: validation cadence (a curve with another spacing is still one curve).
NOT_COMPARED = ("config", "val_freq", "extended_from", "patience")
#: DVL settings a checkpoint holds as plain JSON, compared before resuming it.
CHECKPOINT_KEYS = (
    "seed",
    "n_envs",
    "buffer_size",
    "batch_size",
    "learning_starts",
    "tau",
    "gamma",
    "gradient_steps",
    "target_update_interval",
    "exploration_fraction",
    "exploration_initial_eps",
    "exploration_final_eps",
    "max_grad_norm",
    "averaging_tau",
    "il_episodes",
    "il_epochs",
    "il_learning_rate",
    "il_batch_size",
    "il_safety_space",
    "lookahead_precision",
)


def _json(obj: Any) -> Any:
    """``obj`` as it reads back from JSON (schedules as their repr), to compare with a file."""
    return json.loads(json.dumps(obj, default=str))


def paper_target(
    method_name: Optional[str], env_id: Optional[str], env_kwargs: Optional[Dict[str, Any]] = None
) -> Optional[tuple]:
    """The paper's target for a run of ``method_name`` on ``env_id``, as ``(what, misses)``:
    ``what`` describes it, ``misses(metrics)`` lists what ``metrics`` miss (``[]``: cleared). SARL:
    the line of :data:`sb3_crowd.paper.SARL_LINE`; the other methods: their paper row within the
    reproduce tolerance. ``None`` outside the paper's two settings, for a method the paper has no
    row of, or when ``env_kwargs`` (the validation env's) change the world: a reward shaping and
    more observation slots (``max_humans``) do not."""
    from crowd_sim.config import TRAINING_REWARD_FIELDS
    from sb3_crowd.evaluation import METRICS
    from sb3_crowd.methods import methods
    from sb3_crowd.paper import SARL_LINE, line_misses
    from sb3_crowd.reproduce import SETTINGS, TOLERANCE, within_tolerance

    setting = next((name for name, env in SETTINGS.items() if env == env_id), None)
    method = methods().get(method_name or "")
    if setting is None or method is None or set(env_kwargs or {}) - {*TRAINING_REWARD_FIELDS, "max_humans"}:
        return None
    if method.name == "sarl":
        line = SARL_LINE[setting]
        sign = {">=": "≥", "<=": "≤"}
        bounds = ", ".join(f"{METRICS[k].label} {sign[op]} {bound:g}" for k, (op, bound) in line.items())
        return f"the paper's SARL {setting} line ({bounds})", lambda metrics: line_misses(metrics, line)
    if setting not in method.paper_rows:
        return None
    row = method.paper_rows[setting]
    amounts = ", ".join(f"{METRICS[k].label} {direction}{amount:g}" for k, (direction, amount) in TOLERANCE.items())

    def misses(metrics: Dict[str, Any]) -> list:
        return [k for k, ok in within_tolerance(metrics, row).items() if not ok]

    return f"the paper's {method.label} {setting} row within the tolerance ({amounts})", misses


def selection_rule(
    selection: str, method_name: Optional[str], env_id: Optional[str], env_kwargs: Optional[Dict[str, Any]] = None
) -> tuple:
    """A run's ``selection`` rule as :func:`sb3_crowd.callbacks.best_point` takes it:
    ``(selection, misses)``, ``misses`` the :func:`paper_target`'s for ``"line_first"`` and
    ``"line_first_comfort"``, whose ``env_kwargs`` are the validation world's (``None``:
    validation pools several crowds). Where the paper has no target for it (another env, a changed
    world, pooled crowds), they fall back to ``"score"`` with a warning."""
    if selection not in TARGET_SELECTIONS:
        return selection, None
    target = None if env_kwargs is None else paper_target(method_name, env_id, env_kwargs)
    if target is None:
        warnings.warn(
            f"selection {selection!r}: the paper has no target for {method_name} on {env_id} with these env "
            "kwargs; selecting by the score alone",
            stacklevel=3,
        )
        return "score", None
    return selection, target[1]


def selection_report(summary: Dict[str, Any]) -> list:
    """What a finished run tells its user, as lines: the selected model's metrics on the val split
    and, in the paper's two settings, whether they clear the paper's line there (SARL: the line of
    :data:`sb3_crowd.paper.SARL_LINE`; the other methods: the reproduce tolerance of their paper
    row). The val split is not the test set: ``sb3-crowd eval`` on the 500 test cases reports."""
    from sb3_crowd.evaluation import METRICS

    point = summary.get("selected")
    if not point:
        return ["no validation ran: model.zip is the final model, unchecked"]
    shown = [k for k in ("success_rate", "collision_rate", "nav_time", "discomfort_freq", "reward") if k in point]
    metrics = ", ".join(f"{METRICS[k].label} {METRICS[k].format(point[k])}" for k in shown)
    planning = (
        f", planning with discomfort factor {point['planning_discomfort_factor']:g} (the recipe's final factor)"
        if point.get("planning_discomfort_factor") is not None
        else ""
    )
    lines = [
        f"selected model {summary['model']} (validated at {point['timesteps']} env steps, "
        f"{point['wall_clock']:.0f} s into the run{planning}), on the val split: {metrics}"
        + (" (pooled over the crowd sizes it was validated on)" if point.get("crowds") else "")
    ]
    for humans, crowd in (point.get("crowds") or {}).items():
        each = ", ".join(f"{METRICS[k].label} {METRICS[k].format(crowd[k])}" for k in shown if k in crowd)
        lines.append(f"  {humans} humans: {each}")
    world = None if point.get("crowds") else validation_env_kwargs(summary.get("env_kwargs") or {})
    target = None if world is None else paper_target(summary.get("method"), summary.get("env"), world)
    if target is None:
        return lines
    what, misses = target
    missed = misses(point)
    lines.append(f"{what} on the val split: " + ("cleared" if not missed else "missed (" + "; ".join(missed) + ")"))
    lines.append(f"the 500 test cases report it: sb3-crowd eval --model {summary['model']} --env {summary['env']}")
    return lines


def check_stopping(patience: Optional[int], confirm: int, val_cases: int, budget: Any) -> None:
    """The early-stopping arguments of :func:`train`: one ``ValueError``/``TypeError`` each."""
    from crowd_sim.config import SPLIT_SIZE

    for name, value in (("patience", patience), ("confirm", confirm)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, numbers.Integral)):
            raise TypeError(f"{name} must be an integer, got {value!r}")
    if patience is not None and patience < 1:
        raise ValueError(f"patience must be >= 1 validation (or None: train to the end), got {patience}")
    if confirm is None or confirm < 0:
        raise ValueError(f"confirm must be >= 0 models (0: no confirmation pass), got {confirm}")
    if confirm and val_cases * 2 > SPLIT_SIZE["val"]:
        raise ValueError(
            f"confirm needs as many more val cases as val_cases: {val_cases} + {val_cases} > {SPLIT_SIZE['val']} "
            "(use val_cases <= 500, or confirm=0)"
        )
    if budget is not None and (patience is not None or confirm):
        raise ValueError("patience and confirm are not for a budget run (its validations are spaced over the budget)")


def stopping_settings(patience: Optional[int], confirm: int) -> Dict[str, Any]:
    """The early-stopping settings a run records in ``hyperparameters.json`` (none when off, so a
    run made before they existed resumes with the defaults)."""
    return {
        **({"patience": int(patience)} if patience is not None else {}),
        **({"confirm": int(confirm)} if confirm else {}),
    }


def stopped_early(out: str, patience: Optional[int], pretrained_until: int = 0) -> bool:
    """Whether the curve in ``out/validation.jsonl`` already stops a run with ``patience``
    (:func:`~sb3_crowd.callbacks.stop_index`, with its ``pretrained_until``)."""
    from sb3_crowd.callbacks import _read_jsonl, stop_index

    path = os.path.join(out, "validation.jsonl")
    return os.path.exists(path) and stop_index(_read_jsonl(path), patience, pretrained_until) is not None


def selected_point(
    history: list, confirmation: Optional[Dict[str, Any]], selection: str = "score", misses=None
) -> Optional[Dict[str, Any]]:
    """The point of the model in ``model.zip``: the confirmation pass's choice (its metrics on all
    the val cases it saw), else the best of ``history`` by the run's ``selection`` rule
    (:func:`sb3_crowd.callbacks.best_point`; ``None`` without a validation)."""
    from sb3_crowd.callbacks import best_point

    if confirmation is not None:
        return confirmation["chosen"]
    return best_point(history, selection, misses)


def plan_final_model(
    out: str,
    selected: Dict[str, Any],
    factor: float,
    env_id: str,
    val_cases: int,
    env_kwargs: Dict[str, Any],
    verbose: int = 1,
    crowds: Optional[Sequence[int]] = None,
) -> Dict[str, Any]:
    """The recipe's ``final_planning_discomfort_factor``: ``out/model.zip`` (the selected model)
    then plans with discomfort penalty ``factor`` (its network unchanged), and is validated again
    on the same val cases (and ``crowds``, as the run validated). Returns the selected point with those val metrics, the factor, and the
    metrics it was selected on (``selected_on``); a point validated planning with ``factor``
    already (the recipe's ``validation_planning: final``) is returned as it is. Idempotent: a
    finished run rerun gives the same."""
    from sb3_crowd.callbacks import atomic_save, validation_metrics
    from sb3_crowd.evaluation import VALIDATION_KEYS
    from sb3_crowd.models import load_model

    path = os.path.join(out, "model.zip")
    model = load_model(path, device="cpu")
    model.policy.set_planning_discomfort_factor(factor)
    # the saved file rebuilds its policy from policy_kwargs: the factor goes there too
    model.policy_kwargs = {**(model.policy_kwargs or {}), "planning_discomfort_factor": float(factor)}
    atomic_save(model, path)
    if selected.get("planning_discomfort_factor") == float(factor) and "selected_on" not in selected:
        return selected  # validated planning with it (validation_planning 'final'): nothing to measure again
    metrics = validation_metrics(model, env_id, val_cases, crowds=crowds, **validation_env_kwargs(env_kwargs))
    base = selected.get("selected_on", selected)
    point = {**base, **{k: metrics[k] for k in VALIDATION_KEYS}, **({"crowds": metrics["crowds"]} if crowds else {})}
    point.update(planning_discomfort_factor=float(factor), selected_on={k: base[k] for k in VALIDATION_KEYS})
    if verbose:
        print(
            f"model.zip (validated at {base['timesteps']} env steps) plans with discomfort factor "
            f"{factor:g}: val success {metrics['success_rate']:.3f}, discomfort {metrics['discomfort_freq']:.3f}"
        )
    return point


def confirm_selection(
    out: str,
    history: list,
    top: int,
    env_id: str,
    val_cases: int,
    env_kwargs: Dict[str, Any],
    verbose: int = 1,
    crowds: Optional[Sequence[int]] = None,
) -> Optional[Dict[str, Any]]:
    """The confirmation pass at the end of a run in ``out``: re-validate the ``top`` best points of
    ``history`` on val cases ``val_cases .. 2 val_cases - 1`` (their models are in
    ``out/candidates/``), copy the best on all ``2 val_cases`` cases to ``model.zip``, and return
    the record (``chosen``: its pooled point; ``candidates``: every pooled point); ``None`` with
    ``top`` 0 or no history. The pass's evaluations are kept in ``confirmation.json``, so a run
    killed during it does not redo them. ``crowds``: the crowd sizes the run validated on."""
    import shutil

    from sb3_crowd.callbacks import candidate_path, confirmed_choice, validation_metrics, write_json_atomic
    from sb3_crowd.evaluation import VALIDATION_KEYS
    from sb3_crowd.models import load_model

    if not top or not history:
        return None
    cache_path = os.path.join(out, CONFIRMATION)
    cache = _read_summary(cache_path) if os.path.exists(cache_path) else {}
    cache.setdefault("points", {})

    def confirm(point: Dict[str, Any]) -> Dict[str, Any]:
        key = str(int(point["timesteps"]))
        if key not in cache["points"]:
            path = candidate_path(out, point)
            if not os.path.exists(path):
                raise FileNotFoundError(f"{path}: the candidate model of the confirmation pass is missing")
            metrics = validation_metrics(
                load_model(path),
                env_id,
                val_cases,
                crowds=crowds,
                first_case=val_cases,
                **validation_env_kwargs(env_kwargs),
            )
            cache["points"][key] = {k: metrics[k] for k in VALIDATION_KEYS}
            write_json_atomic(cache_path, cache, indent=1)
        return cache["points"][key]

    chosen, pooled = confirmed_choice(history, confirm, top)
    shutil.copyfile(candidate_path(out, chosen), os.path.join(out, "model.tmp.zip"))
    os.replace(os.path.join(out, "model.tmp.zip"), os.path.join(out, "model.zip"))
    pooled_chosen = next(p for p in pooled if p["timesteps"] == chosen["timesteps"])
    record = dict(
        cases=dict(split="val", first_case=int(val_cases), n_cases=int(val_cases)),
        candidates=pooled,
        chosen=pooled_chosen,
    )
    cache["result"] = record
    write_json_atomic(cache_path, cache, indent=1)
    if verbose:
        print(
            f"confirmation pass: {len(pooled)} best models re-validated on val cases {val_cases}-{2 * val_cases - 1}; "
            f"kept the one of {chosen['timesteps']} env steps",
            flush=True,
        )
    return record


def _check_val_crowds(env_id: str, env_kwargs: Dict[str, Any], crowds: Optional[Sequence[int]], where: str) -> None:
    """Each of the recipe's ``val_crowds`` is a crowd the validation env takes (with the run's
    env kwargs, ``max_humans`` included): a ``ValueError`` naming the recipe otherwise."""
    from crowd_sim.env import env_config

    for humans in crowds or ():
        try:
            env_config(env_id, **{**validation_env_kwargs(env_kwargs), "human_num": int(humans)})
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}: hyperparameter 'val_crowds': {humans} humans: {exc}") from None


def _check_run_arguments(out, seed, val_freq, val_cases, threads, overrides) -> None:
    """The arguments of :func:`train` that no config checks: one ``ValueError``/``TypeError`` each."""
    from crowd_sim.config import SPLIT_SIZE

    def integer(name: str, value: Any) -> int:
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise TypeError(f"{name} must be an integer, got {value!r}")
        return int(value)

    if not isinstance(out, (str, os.PathLike)) or not str(out):
        raise TypeError(f"out must be a directory path, got {out!r}")
    if os.path.exists(out) and not os.path.isdir(out):
        raise ValueError(f"out {str(out)!r} is a file, not a run directory")
    if not 0 <= integer("seed", seed) < 2**32:
        raise ValueError(f"seed must be in [0, 2**32), got {seed}")
    if not 1 <= integer("val_cases", val_cases) <= SPLIT_SIZE["val"]:
        raise ValueError(
            f"val_cases must be in [1, {SPLIT_SIZE['val']}] (the validation split's cases), got {val_cases}"
        )
    if threads is not None and integer("threads", threads) < 1:
        raise ValueError(f"threads must be >= 1 (or None: torch's default), got {threads}")
    if val_freq is not None:
        if isinstance(val_freq, bool) or not isinstance(val_freq, numbers.Real) or not math.isfinite(val_freq):
            raise ValueError(f"val_freq must be a finite number of env steps, got {val_freq!r}")
        if 0 < val_freq < 1:
            raise ValueError(f"val_freq must be >= 1 env step, or <= 0 for no periodic validation, got {val_freq!r}")
    if overrides is not None and not isinstance(overrides, dict):
        raise TypeError(f"overrides must be a dict of hyperparameters, got {overrides!r}")


def _checkpoint_view(settings: Dict[str, Any], params: Dict[str, Any], env_cfg) -> Dict[str, Any]:
    """The new run's values of what a checkpoint records (see :func:`checkpoint_settings`)."""
    import inspect

    from stable_baselines3.common.utils import LinearSchedule

    from sb3_crowd.dvl import DVL

    defaults = inspect.signature(DVL.__init__).parameters
    view = {k: settings.get(k, defaults[k].default if k in defaults else None) for k in CHECKPOINT_KEYS}
    view.update(n_timesteps=settings["n_timesteps"], optimizer=settings.get("optimizer", defaults["optimizer"].default))
    lr = params.get("learning_rate", defaults["learning_rate"].default)
    view["learning_rate"] = (
        dict(start=lr.start, end=lr.end, end_fraction=lr.end_fraction) if isinstance(lr, LinearSchedule) else lr
    )
    view["env config"] = env_cfg.to_dict()
    return _json(view)


def checkpoint_settings(path: str) -> Dict[str, Any]:
    """The settings ``checkpoint.zip`` records as plain JSON, read without unpickling anything:
    :data:`CHECKPOINT_KEYS`, ``n_timesteps``, ``optimizer``, ``learning_rate`` (a number, or a
    linear schedule's ``start``/``end``/``end_fraction``) and ``"env config"`` (the world the
    policy's lookahead simulates: every field of :class:`crowd_sim.config.CrowdNavConfig`)."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as zf:
            data = json.loads(zf.read("data"))
    except (OSError, zipfile.BadZipFile, KeyError, ValueError) as exc:
        raise ValueError(
            f"{path}: not a readable checkpoint ({type(exc).__name__}: {exc}); delete the run with --overwrite"
        ) from None
    out = {k: data[k] for k in CHECKPOINT_KEYS if k in data and not isinstance(data[k], dict)}
    if "_total_timesteps" in data:
        out["n_timesteps"] = data["_total_timesteps"]
    if "optimizer_name" in data:
        out["optimizer"] = data["optimizer_name"]
    lr = data.get("learning_rate")
    if isinstance(lr, dict):
        lr = {k: lr[k] for k in ("start", "end", "end_fraction") if k in lr} or None
    if lr is not None:
        out["learning_rate"] = lr
    crowd = data.get("policy_kwargs", {}).get("crowd_config") if isinstance(data.get("policy_kwargs"), dict) else None
    if isinstance(crowd, dict):
        out["env config"] = crowd
    return out


def _differences(old: Dict[str, Any], new: Dict[str, Any], skip: tuple = ()) -> list:
    """``"key: OLD in the run, NEW asked"`` for every key whose values differ (an ``env config``
    dict is compared field by field); keys only one side has are compared only if ``old`` has them."""
    out = []
    for key in old:
        if key in skip or key in NOT_COMPARED:
            continue
        a, b = old[key], new.get(key, "(not set)")
        if key == "env config" and isinstance(a, dict) and isinstance(b, dict):
            out += [f"env field {k}: {a.get(k)!r} in the run, {b.get(k)!r} asked" for k in b if a.get(k) != b.get(k)]
        elif a != b:
            out.append(f"{key}: {a!r} in the run, {b!r} asked")
    out += [
        f"{key}: not in the run, {new[key]!r} asked" for key in new if key not in old and key not in skip + NOT_COMPARED
    ]
    return out


def check_resume(
    out: str, settings: Dict[str, Any], checkpoint_view: Optional[Dict[str, Any]] = None
) -> Optional[Dict[str, Any]]:
    """Refuse to resume a run directory made with other settings: a ``ValueError`` naming every
    difference between ``settings`` (as :func:`train` writes them to ``hyperparameters.json``) and
    the run's ``hyperparameters.json``, and, when given ``checkpoint_view`` (the new run's values
    of :func:`checkpoint_settings`), the checkpoint's own record. Returns the run's
    ``hyperparameters.json`` (``None`` when ``out`` holds no run or has none).

    One change is allowed: a larger ``n_timesteps`` extends the run (its schedules then continue
    over the new total; :func:`train` records the earlier totals as ``extended_from``).
    """
    if not os.path.isdir(out):
        return None
    present = [name for name in RUN_FILES if os.path.exists(os.path.join(out, name))]
    if not present:
        return None
    hyper = os.path.join(out, "hyperparameters.json")
    differences = []
    old = None
    asked_steps = settings["n_timesteps"]
    settings = dict(settings)
    if os.path.exists(hyper):
        try:
            with open(hyper) as f:
                old = json.load(f)
        except (OSError, ValueError) as exc:
            raise ValueError(f"{hyper}: not readable ({exc}); start afresh with --overwrite") from None
        if isinstance(old.get("n_timesteps"), int) and old["n_timesteps"] < settings["n_timesteps"]:
            settings["n_timesteps"] = old["n_timesteps"]  # extending the run
        # keys older runs did not record: not compared
        differences += _differences(old, settings, skip=tuple(k for k in ("val_cases",) if k not in old))
    checkpoint = os.path.join(out, CHECKPOINT)
    if checkpoint_view is not None and os.path.exists(checkpoint):
        recorded = checkpoint_settings(checkpoint)
        if recorded.get("n_timesteps", 0) <= asked_steps:  # the same total, or one the run was extended from
            recorded.pop("n_timesteps", None)
        seen = {d.split(":")[0] for d in differences}
        if seen & {"env", "env_kwargs"}:  # the env's own difference is already named
            seen |= {f"env field {k}" for k in checkpoint_view.get("env config", {})}
        differences += [
            f"{CHECKPOINT} {d}"
            for d in _differences(recorded, {k: checkpoint_view[k] for k in recorded if k in checkpoint_view})
            if d.split(":")[0] not in seen
        ]
    elif not os.path.exists(hyper):
        raise ValueError(
            f"{out} holds run files ({', '.join(present)}) but no hyperparameters.json to tell which "
            "settings made them: start afresh with --overwrite (overwrite=True), or choose another --out"
        )
    if differences:
        raise ValueError(
            f"{out} holds a run with other settings ({'; '.join(differences)}): resuming it would continue "
            "its checkpoint under the new names. Rerun with the run's settings to resume it, start afresh "
            "with --overwrite (overwrite=True; deletes the run's files), or choose another --out"
        )
    return old


def open_run_dir(
    out: str,
    settings: Dict[str, Any],
    checkpoint_view: Optional[Dict[str, Any]],
    *,
    overwrite: bool,
    threads: Optional[int],
    verbose: int,
) -> None:
    """Ready ``out`` for a run of ``settings`` (what ``hyperparameters.json`` records), in place.

    Finishes or discards a checkpoint save a kill interrupted; then clears the run (``overwrite``)
    or checks that a run already there has the same settings (:func:`check_resume`), recording in
    ``settings["extended_from"]`` the earlier totals of a run extended to more env steps. Sets the
    torch threads and writes ``hyperparameters.json``. Shared by DVL's :func:`train` and the
    model-free algorithms' (:func:`sb3_crowd.model_free.train`).
    """
    import torch as th

    from sb3_crowd.callbacks import recover_checkpoint, write_json_atomic

    n_timesteps = settings["n_timesteps"]
    if os.path.isdir(out):
        recover_checkpoint(out)  # finish or discard a checkpoint save that a kill interrupted
    if overwrite:
        clear_run(out)
    else:
        old = check_resume(out, settings, checkpoint_view)
        if old and "extended_from" in old:
            settings["extended_from"] = old["extended_from"]
        if old and old.get("n_timesteps", n_timesteps) < n_timesteps:
            settings["extended_from"] = [*old.get("extended_from", []), old["n_timesteps"]]
            if verbose:
                print(f"extending {out} from {old['n_timesteps']} to {n_timesteps} env steps")
    if threads:
        th.set_num_threads(int(threads))
    os.makedirs(out, exist_ok=True)
    write_json_atomic(os.path.join(out, "hyperparameters.json"), settings, indent=2)


def start_from(model, path, name: str) -> None:
    """Load the value network V of the model file ``path`` (``name``, for errors) into the new DVL
    ``model``; its target and its average (``averaging_tau``) start from V too. The optimizer
    starts afresh. Only V's weights are read (SB3's ``load_from_zip_file``, no pickled data): the
    planning settings are the run's own."""
    from stable_baselines3.common.save_util import load_from_zip_file

    _, params, _ = load_from_zip_file(str(path), device="cpu", load_data=False)
    prefix = "value_net."
    state = {k[len(prefix) :]: v for k, v in (params or {}).get("policy", {}).items() if k.startswith(prefix)}
    if not state:
        raise ValueError(f"init_from {name!r}: not a DVL model (no value network in {path})")
    policy = model.policy
    try:
        policy.value_net.load_state_dict(state)
    except RuntimeError as exc:
        raise ValueError(
            f"init_from {name!r}: its value network does not fit this run's method and settings: {exc}"
        ) from None
    policy.value_net_target.load_state_dict(policy.value_net.state_dict())
    if getattr(policy, "value_net_average", None) is not None:
        policy.value_net_average.load_state_dict(policy.value_net.state_dict())


def _sha256(path) -> str:
    import hashlib

    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def clear_run(out: str) -> list:
    """Delete what :func:`train` writes into ``out`` (:data:`RUN_FILES`, and :data:`RUN_DIRS` when
    ``out`` holds a run), nothing else; returns the names deleted."""
    import shutil

    if not os.path.isdir(out) or not any(os.path.exists(os.path.join(out, n)) for n in RUN_FILES):
        return []
    removed = []
    for name in (*RUN_FILES, *RUN_DIRS):
        path = os.path.join(out, name)
        if os.path.isdir(path) and not os.path.islink(path):
            shutil.rmtree(path)
        elif os.path.lexists(path):
            os.remove(path)
        else:
            continue
        removed.append(name)
    return removed


def _load_checkpoint(cls, path: str, env):
    from sb3_crowd.models import load_sb3

    try:  # the restricted loader: a run folder is a file a user may have been handed too
        return load_sb3(cls, path, env=env, device="cpu")
    except ValueError as exc:  # load_sb3's one line, which names the file
        raise ValueError(f"cannot resume: {exc}; start afresh with --overwrite") from exc
    except Exception as exc:  # any failure to rebuild the model: one line naming the file
        raise ValueError(
            f"{path}: cannot resume from it ({type(exc).__name__}: {exc}); start afresh with --overwrite"
        ) from exc


def _load_replay_buffer(model, path: str) -> None:
    try:
        model.load_replay_buffer(path)
    except Exception as exc:  # a corrupt pickle raises many kinds (UnpicklingError, EOFError, ...)
        raise ValueError(
            f"{path}: not a readable replay buffer ({type(exc).__name__}: {exc}); delete it to resume with "
            "an empty buffer, or start afresh with --overwrite"
        ) from exc
    rows = model.replay_buffer.buffer_size
    if model.replay_buffer.n_envs != model.n_envs or rows != max(model.buffer_size // model.n_envs, 1):
        raise ValueError(
            f"{path}: a replay buffer of {rows} rows x {model.replay_buffer.n_envs} worlds, not the "
            f"checkpoint's {max(model.buffer_size // model.n_envs, 1)} x {model.n_envs}; start afresh with --overwrite"
        )


class RunClock(BaseCallback):
    """The run's training seconds, wall-clock and CPU, across resumes: ``base`` (the seconds of
    earlier sessions, up to the checkpoint resumed from) plus this session's. Before each
    checkpoint (it must come before :class:`~sb3_crowd.callbacks.AtomicCheckpointCallback` in the
    callback list) it writes them to the model's ``wall_clock["run"]`` and ``["run_cpu"]``, which
    the checkpoint saves."""

    def __init__(self, base_wall: float = 0.0, base_cpu: float = 0.0):
        super().__init__()
        self.base = (float(base_wall), float(base_cpu))
        self.start = (time.perf_counter(), time.process_time())

    def seconds(self) -> tuple:
        """(wall, cpu) seconds of the run so far."""
        return (
            self.base[0] + time.perf_counter() - self.start[0],
            self.base[1] + time.process_time() - self.start[1],
        )

    def update(self, model) -> None:
        model.wall_clock["run"], model.wall_clock["run_cpu"] = self.seconds()

    def _on_rollout_start(self) -> None:
        self.update(self.model)

    def _on_step(self) -> bool:
        return True


def _clock_base(model, previous: Dict[str, Any], out: str) -> tuple:
    """The run's (wall, cpu) seconds up to the checkpoint ``model`` was loaded from: recorded in it,
    or, for a checkpoint written before it recorded them, the last summary's or the curve's."""
    clock = getattr(model, "wall_clock", {})
    if "run" in clock:
        return clock["run"], clock.get("run_cpu", 0.0)
    if "wall_clock_s" in previous:
        return previous["wall_clock_s"], 0.0
    from sb3_crowd.callbacks import _read_jsonl

    path = os.path.join(out, "validation.jsonl")
    points = [p for p in (_read_jsonl(path) if os.path.exists(path) else []) if p["timesteps"] <= model.num_timesteps]
    return (points[-1]["wall_clock"], points[-1].get("cpu_time", 0.0)) if points else (0.0, 0.0)


def _read_summary(path: str) -> Dict[str, Any]:
    """The previous summary of a resumed run ({} if absent or unreadable, e.g. cut by a kill)."""
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError):
        return {}
