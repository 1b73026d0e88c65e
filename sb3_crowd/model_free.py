"""Resumable runs of SB3's own algorithms (PPO, A2C, DQN, SAC) with the crowd extractors.

``train("ppo", "sarl", "CrowdNav/CircleCrossing-v0", "runs/ppo_sarl")`` (``sb3-crowd train --algo
ppo``; :func:`sb3_crowd.training.train` dispatches here for every algo but ``dvl``) builds the
algorithm from its recipe, ``zoo_configs/<algo>.yml`` (:func:`sb3_crowd.budget.sb3_recipe`), with
the method's features extractor (:mod:`sb3_crowd.methods`: ``sarl`` → ``SARLExtractor``, ...) as
``policy_kwargs["features_extractor_class"]``; optionally clones the ORCA robot's actions first
(:func:`sb3_crowd.imitation.behaviour_clone`, the recipe's ``bc_*`` keys, :data:`BC_DEFAULTS`),
then runs ``learn()`` with the DVL run's model selection, checkpoints and resume: the run
directory holds the same files (``model.zip`` selected on the val cases, ``checkpoint.zip`` (+
``replay_buffer.pkl`` for DQN and SAC), ``validation.jsonl``, ``hyperparameters.json``,
``summary.json``, ``logs/``), and an ``out`` that holds a run resumes it, with the same settings
only (:func:`sb3_crowd.training.check_resume`).
"""

from __future__ import annotations

import contextlib
import os
import time
import warnings
from typing import Any, Dict, Iterator, List, Optional, Union

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from sb3_crowd.callbacks import CHECKPOINT, REPLAY_BUFFER, AtomicCheckpointCallback

#: The SB3 algorithms ``sb3-crowd train --algo`` trains besides DVL (``zoo_configs/<algo>.yml``).
MODEL_FREE_ALGOS = ("ppo", "a2c", "dqn", "sac")
#: Behaviour cloning's settings when a recipe does not give them; ``bc_episodes: 0``: no cloning.
#: ``bc_dagger_rounds``: rounds of DAgger after the cloning, each rolling out the cloned policy in
#: ``bc_dagger_episodes`` episodes, labelling its states with the ORCA expert's actions and cloning
#: again on everything so far (:func:`sb3_crowd.imitation.collect_dagger_states`);
#: ``bc_safety_space``: the ORCA expert's safety space (``None``: the demonstrations' default,
#: :data:`sb3_crowd.imitation.DEMO_SAFETY_SPACE`); ``bc_critic_steps``: PPO, A2C and SAC's first env
#: steps in which only the critic learns (:class:`CriticWarmUp`; with cloning only: a random actor
#: has nothing to keep); ``bc_q_temperature``: DQN clones Q-values, not logits (the cross-entropy
#: of Q / temperature, and Q at the demonstrated move regressed to its return:
#: :func:`sb3_crowd.imitation.behaviour_clone`; ``None``: the plain cross-entropy).
BC_DEFAULTS = {
    "bc_episodes": 0,
    "bc_epochs": 10,
    "bc_batch_size": 256,
    "bc_learning_rate": 1e-3,
    "bc_dagger_rounds": 0,
    "bc_dagger_episodes": 500,
    "bc_safety_space": None,
    "bc_critic_steps": 0,
    "bc_q_temperature": None,
}


class CriticWarmUp(BaseCallback):
    """For the run's first ``steps`` env steps, PPO, A2C and SAC update only their critic.

    A cloned actor comes with an untrained critic: the first policy updates would follow a random
    value (PPO and A2C's advantages, SAC's Q) and undo the cloning. Here the actor's parameters do
    not take gradients until ``num_timesteps`` passes ``steps``, so the critic first learns the
    cloned policy's values. PPO and A2C's actor is everything but ``value_net``,
    ``mlp_extractor.value_net`` and a separate ``vf_features_extractor``; SAC's is
    ``policy.actor`` (its own features extractor included; SAC's entropy coefficient still
    adapts). Decided by ``num_timesteps``, so a resumed run is frozen exactly when an
    uninterrupted one would be; the warm-up's env steps count as the run's.
    """

    CRITIC = ("value_net.", "mlp_extractor.value_net.", "vf_features_extractor.")

    def __init__(self, steps: int):
        super().__init__()
        self.steps = int(steps)

    def _init_callback(self) -> None:
        check_critic_warm_up(type(self.model))

    def actor_parameters(self):
        from stable_baselines3 import SAC

        if isinstance(self.model, SAC):
            return list(self.model.policy.actor.parameters())
        return [p for name, p in self.model.policy.named_parameters() if not name.startswith(self.CRITIC)]

    def _set_frozen(self, frozen: bool) -> None:
        for p in self.actor_parameters():
            p.requires_grad_(not frozen)

    def _on_training_start(self) -> None:
        self._set_frozen(self.model.num_timesteps < self.steps)

    def _on_rollout_end(self) -> None:
        # called after each rollout, before the update on it: frozen for updates on the first steps only
        self._set_frozen(self.model.num_timesteps <= self.steps)

    def _on_training_end(self) -> None:
        self._set_frozen(False)

    def _on_step(self) -> bool:
        return True


def check_critic_warm_up(cls: type) -> None:
    """A ``ValueError`` unless ``cls`` has an actor and a critic to warm up (PPO, A2C, SAC)."""
    from stable_baselines3 import SAC
    from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

    if not issubclass(cls, (OnPolicyAlgorithm, SAC)):
        raise ValueError(
            f"bc_critic_steps: a critic warm-up is for PPO, A2C and SAC (actor and critic), not {cls.__name__}"
        )


class ORCACloning(BaseCallback):
    """Clone the ORCA robot into the model when ``learn()`` starts (:func:`clone_orca`).

    How a recipe's ``bc_*`` keys run where no ``sb3-crowd train`` builds the model: rl-zoo3 makes
    it from the YAML and only takes callbacks, so the bridge turns the keys into this callback
    (and a :class:`CriticWarmUp`; :func:`sb3_crowd.zoo.conf_for_rl_zoo3`). ``env_id`` and
    ``env_kwargs``: the training env's world (the demonstrations are drawn from its train cases);
    ``bc``: the ``bc_*`` keys (:data:`BC_DEFAULTS` for the missing ones, ``bc_critic_steps`` is
    :class:`CriticWarmUp`'s and ignored here). A model that has taken env steps (a second
    ``learn()``, a loaded checkpoint) is not cloned again. ``record``: :func:`clone_orca`'s record
    with its ``seconds`` (``None`` until it cloned).
    """

    def __init__(self, env_id: str, env_kwargs: Optional[Dict[str, Any]] = None, verbose: int = 1, **bc: Any):
        super().__init__(verbose)
        unknown = sorted(set(bc) - set(BC_DEFAULTS))
        if unknown:
            raise ValueError(f"ORCACloning: unknown behaviour-cloning keys {unknown} (known: {', '.join(BC_DEFAULTS)})")
        self.env_id = env_id
        self.env_kwargs = dict(env_kwargs or {})
        self.bc = {**BC_DEFAULTS, **bc}
        self.record: Optional[Dict[str, Any]] = None

    def _on_training_start(self) -> None:
        if self.model.num_timesteps > 0 or not self.bc["bc_episodes"]:
            return
        started = time.perf_counter()
        seed = self.model.seed if self.model.seed is not None else 0
        record = clone_orca(self.model, self.env_id, self.env_kwargs, self.bc, seed=seed)
        self.record = dict(record, seconds=time.perf_counter() - started)
        if self.verbose:
            which = "accuracy" if record["kind"] == "discrete" else "mse"
            held_out = record[f"held_out_{which}"]
            print(
                f"ORCA cloning: {record['demo_episodes']} episodes and {len(record['dagger'])} DAgger rounds, "
                f"held-out {which} {'n/a' if held_out is None else f'{held_out:.3f}'} "
                f"({self.record['seconds']:.0f} s)",
                flush=True,
            )

    def _on_step(self) -> bool:
        return True


class PolicyAveraging(BaseCallback):
    """A Polyak average of the policy's parameters, θ̄ ← (1 − τ) θ̄ + τ θ after every update (the
    recipe key ``averaging_tau``, as DVL's average of V): validated, selected and saved in place of
    the online policy, which keeps learning.

    The average starts from the policy when ``learn()`` starts (after an :class:`ORCACloning`
    earlier in the callback list has cloned it) and is updated when each rollout starts, i.e.
    after each of PPO/A2C's updates (after each ``train_freq`` collection and its gradient steps
    for DQN and SAC), and when ``learn()`` ends (after its last update); callbacks that validate
    or save the average come after it. :meth:`averaged` holds it in
    the policy for a block (evaluations and saves there see the average). ``finish_with_average``:
    the policy keeps the average after ``learn()`` (the rl-zoo3 bridge's choice, so its final model
    is the average); ``sb3-crowd train`` selects among validated averages instead. For resuming,
    :meth:`save` writes ``policy_average_<env steps>.pt`` beside each checkpoint (the checkpoint's
    file is kept until the next checkpoint is written) and :meth:`load` reads the one of the
    checkpoint's step.
    """

    PREFIX = "policy_average_"

    def __init__(self, tau: float, finish_with_average: bool = False, verbose: int = 0):
        super().__init__(verbose)
        if not 0.0 < float(tau) <= 1.0:
            raise ValueError(f"averaging_tau must be in (0, 1], got {tau!r}")
        self.tau = float(tau)
        self.finish_with_average = bool(finish_with_average)
        self.average: Optional[List[Any]] = None
        self._updated_at: Optional[int] = None

    def _parameters(self) -> List[Any]:
        return list(self.model.policy.parameters())

    def _on_training_start(self) -> None:
        # here, not at init: a cloning callback before this one (rl-zoo3's order) has cloned by now
        if self.average is None:
            self.average = [p.detach().clone() for p in self._parameters()]
        self._updated_at = self.model.num_timesteps

    def _on_rollout_start(self) -> None:
        # a rollout starts after the previous one's update: one averaging step per update
        if self.model.num_timesteps > self._updated_at:
            from stable_baselines3.common.utils import polyak_update

            polyak_update(self._parameters(), self.average, self.tau)
            self._updated_at = self.model.num_timesteps

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        # the last update has no rollout after it: averaged here, before the final validation
        # (a callback after this one) and the run's last checkpoint see the average
        self._on_rollout_start()
        if self.finish_with_average:
            self._load_into_policy(self.average)

    def _load_into_policy(self, values: List[Any]) -> None:
        import torch as th

        with th.no_grad():
            for p, v in zip(self._parameters(), values):
                p.copy_(v)

    @contextlib.contextmanager
    def averaged(self) -> Iterator["PolicyAveraging"]:
        """Within the block the policy holds the average; on exit its own weights come back exactly
        (before ``learn()`` starts there is no average yet: the policy is left as it is)."""
        if self.average is None:
            yield self
            return
        online = [p.detach().clone() for p in self._parameters()]
        self._load_into_policy(self.average)
        try:
            yield self
        finally:
            self._load_into_policy(online)

    def path(self, save_dir: str, timesteps: int) -> str:
        return os.path.join(save_dir, f"{self.PREFIX}{int(timesteps)}.pt")

    def save(self, save_dir: str, timesteps: int) -> None:
        import torch as th

        path = self.path(save_dir, timesteps)
        th.save({"timesteps": int(timesteps), "tau": self.tau, "average": self.average}, path + ".tmp")
        os.replace(path + ".tmp", path)

    def prune(self, save_dir: str, keep: int) -> None:
        """Delete the average files of other steps than ``keep`` (once its checkpoint is written)."""
        for name in os.listdir(save_dir):
            if name.startswith(self.PREFIX) and name != os.path.basename(self.path(save_dir, keep)):
                os.remove(os.path.join(save_dir, name))

    def load(self, model: Any, save_dir: str) -> bool:
        """Read the average of ``model``'s checkpoint (the file of its ``num_timesteps``) before
        ``learn()`` resumes; ``False`` (the average then starts afresh from the checkpoint's
        policy, with a warning) when that file is missing or does not fit the policy."""
        import torch as th

        path = self.path(save_dir, model.num_timesteps)
        if os.path.exists(path):
            average = th.load(path, weights_only=True)["average"]
            if [tuple(v.shape) for v in average] == [tuple(p.shape) for p in model.policy.parameters()]:
                self.average = average
                return True
        warnings.warn(
            f"{save_dir}: no policy average for the checkpoint at {model.num_timesteps} env steps "
            f"({os.path.basename(path)}): the average starts afresh from the checkpoint's policy",
            stacklevel=2,
        )
        return False


class _CheckpointWithAverage(AtomicCheckpointCallback):
    """The checkpoint and, written before it, the policy average of its step (:meth:`PolicyAveraging.save`);
    the averages of earlier steps go once the checkpoint is written."""

    def __init__(self, averaging: PolicyAveraging, save_dir: str, **kwargs: Any):
        super().__init__(save_dir, **kwargs)
        self.averaging = averaging

    def save(self) -> None:
        if self.averaging.average is None:  # learn() has not started: the checkpoint's policy is the average
            super().save()
            return
        steps = self.model.num_timesteps
        self.averaging.save(self.save_dir, steps)
        super().save()
        self.averaging.prune(self.save_dir, steps)


class EpisodeCounter(BaseCallback):
    """Counts finished episodes in ``model._episode_num`` for on-policy algorithms (SB3 counts
    them for off-policy ones only), so that the validation points, the checkpoint and the summary
    have the run's episode count across resumes."""

    def _on_step(self) -> bool:
        dones = self.locals.get("dones")
        if dones is not None:
            self.model._episode_num += int(sum(bool(d) for d in dones))
        return True


def split_bc(params: Dict[str, Any]) -> Dict[str, Any]:
    """Remove the behaviour-cloning keys from a recipe ``params`` (in place); return them, with
    :data:`BC_DEFAULTS` for the missing ones."""
    return {key: params.pop(key, default) for key, default in BC_DEFAULTS.items()}


def split_averaging(params: Dict[str, Any]) -> Optional[PolicyAveraging]:
    """Remove ``averaging_tau`` from a recipe ``params`` (in place); return its
    :class:`PolicyAveraging` (``None`` without the key)."""
    tau = params.pop("averaging_tau", None)
    return None if tau is None else PolicyAveraging(float(tau))


def split_patience(params: Dict[str, Any]) -> Optional[int]:
    """Remove the recipe's ``patience`` from ``params`` (in place) and return it (``None`` without
    the key): ``sb3-crowd train`` reads it (:func:`sb3_crowd.training.recipe_patience`) and passes
    it to :func:`train` as an argument; SB3's constructors do not take it."""
    return params.pop("patience", None)


def clone_orca(
    model: Any, env_id: str, env_kwargs: Dict[str, Any], bc: Dict[str, Any], seed: int = 0
) -> Dict[str, Any]:
    """Collect ``bc["bc_episodes"]`` ORCA demonstrations on the train cases of ``env_id`` (with
    ``env_kwargs``: the training env's world) and clone them into ``model``, then run
    ``bc["bc_dagger_rounds"]`` rounds of DAgger on the next train cases; returns the last
    :func:`~sb3_crowd.imitation.behaviour_clone`'s record with ``demo_episodes`` (kept: the ones
    that ended in success or collision), ``demo_events``, ``demo_seconds`` and ``dagger`` (per
    round: the cloned policy's outcomes in its rollouts, which it is labelled on, the transitions
    cloned and the accuracies or errors after cloning)."""
    from crowd_sim.env import env_config
    from sb3_crowd.imitation import (
        behaviour_clone,
        collect_dagger_states,
        collect_demonstrations,
        concat_demonstrations,
        discounted_returns,
    )

    config = env_config(env_id, **env_kwargs)
    safety = bc.get("bc_safety_space")
    safety = None if safety is None else float(safety)
    n_demos = int(bc["bc_episodes"])
    started = time.perf_counter()
    demos = collect_demonstrations(config, n_demos, split="train", safety_space=safety)
    demo_seconds = time.perf_counter() - started
    first = dict(demo_episodes=demos.episodes, demo_events=dict(demos.events), demo_seconds=demo_seconds)
    fit = dict(
        epochs=int(bc["bc_epochs"]),
        batch_size=int(bc["bc_batch_size"]),
        learning_rate=float(bc["bc_learning_rate"]),
        seed=seed,
    )
    if bc.get("bc_q_temperature") is not None:  # the returns of ORCA's own moves; DAgger's states have none
        fit.update(
            q_temperature=float(bc["bc_q_temperature"]),
            q_returns=discounted_returns(demos.rewards, demos.dones, model.gamma),
        )
    record = behaviour_clone(model, demos, **fit)
    rounds = []
    n_rollouts = int(bc.get("bc_dagger_episodes", BC_DEFAULTS["bc_dagger_episodes"]))
    for k in range(int(bc.get("bc_dagger_rounds", 0))):
        visited = collect_dagger_states(
            model, config, n_rollouts, safety_space=safety, split="train", first_case=n_demos + k * n_rollouts
        )
        demos = concat_demonstrations(demos, visited)
        if "q_returns" in fit:
            fit["q_returns"] = np.concatenate([fit["q_returns"], np.full(len(visited), np.nan, np.float32)])
        record = behaviour_clone(model, demos, **fit)
        which = "accuracy" if record["kind"] == "discrete" else "mse"
        rounds.append(
            dict(
                policy_events=dict(visited.events),
                transitions=len(demos),
                **{f"train_{which}": record[f"train_{which}"], f"held_out_{which}": record[f"held_out_{which}"]},
            )
        )
    return dict(record, **first, dagger=rounds)


def _method_for(policy: Optional[str], policy_kwargs: Dict[str, Any]) -> str:
    """``policy``, or the method whose extractor the recipe names (the base method if none)."""
    from sb3_crowd.methods import BASE_METHOD, methods

    if policy is not None:
        return policy
    named = policy_kwargs.get("features_extractor_class")
    return next((m.name for m in methods().values() if m.extractor is named), BASE_METHOD)


def _checkpoint_view(cls: type, settings: Dict[str, Any], params: Dict[str, Any]) -> Dict[str, Any]:
    """The new run's values of what a checkpoint records (:func:`sb3_crowd.training.checkpoint_settings`:
    those of :data:`sb3_crowd.training.CHECKPOINT_KEYS` the algorithm has, ``n_timesteps`` and
    ``learning_rate``), to compare with the checkpoint's own record before resuming it."""
    import inspect

    from stable_baselines3.common.utils import LinearSchedule

    from sb3_crowd.training import CHECKPOINT_KEYS, _json

    defaults = inspect.signature(cls.__init__).parameters
    view = {
        k: settings[k] if k in settings else defaults[k].default
        for k in CHECKPOINT_KEYS
        if k in settings or (k in defaults and defaults[k].default is not inspect.Parameter.empty)
    }
    view["n_timesteps"] = settings["n_timesteps"]
    lr = params.get("learning_rate", defaults["learning_rate"].default)
    view["learning_rate"] = (
        dict(start=lr.start, end=lr.end, end_fraction=lr.end_fraction) if isinstance(lr, LinearSchedule) else lr
    )
    return _json(view)


def train(
    algo: str,
    policy: Optional[str] = None,
    env_id: str = "CrowdNav/CircleCrossing-v0",
    out: str = "runs/ppo_sarl",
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
    callbacks: Optional[List[Any]] = None,
    budget: Optional[Union[float, Any]] = None,
    overwrite: bool = False,
    patience: Optional[int] = None,
    confirm: int = 0,
) -> Dict[str, Any]:
    """Train (or resume) SB3 algorithm ``algo`` (:data:`MODEL_FREE_ALGOS`) with method ``policy``'s
    features extractor in ``out``; returns the summary written to ``summary.json``.

    The arguments are :func:`sb3_crowd.training.train`'s. ``policy``: a method of
    :mod:`sb3_crowd.methods` (``None``: the one whose extractor the recipe names, SARL). The
    method's env kwargs (CADRL trains among one human) apply as for DVL; validation runs on the
    env id's own crowd. With ``bc_episodes`` > 0 in the recipe or ``overrides`` the policy first
    clones that many ORCA demonstration episodes of the train split (``bc_epochs``,
    ``bc_batch_size``, ``bc_learning_rate``); a resumed run does not clone again. The cloning is
    in ``wall_clock_s`` and ``pretrain_s``, and in a ``budget`` (as DVL's imitation; a resumed run's
    ``learn()`` gets the whole budget again).

    ``summary.json`` has DVL's keys (``selected``, ``history``, ``wall_clock_s``, ...) plus
    ``algo`` and ``behaviour_cloning`` (the cloning's record, ``None`` without it).
    """
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
    from stable_baselines3.common.vec_env import VecMonitor

    from crowd_sim.env import env_config
    from sb3_crowd.budget import Budget, BudgetCallback, TrainingClock, sb3_recipe
    from sb3_crowd.callbacks import (
        AtomicCheckpointCallback,
        ValidationCallback,
        save_checkpoint,
        stop_index,
        write_json_atomic,
    )
    from sb3_crowd.hyperparams import algorithm_class, config_path, read_entry
    from sb3_crowd.methods import get_method, methods
    from sb3_crowd.training import (
        VALIDATIONS_PER_RUN,
        RunClock,
        _check_run_arguments,
        _clock_base,
        _json,
        _load_checkpoint,
        _load_replay_buffer,
        _read_summary,
        check_stopping,
        confirm_selection,
        open_run_dir,
        selected_point,
        stopped_early,
        stopping_settings,
        validation_env_kwargs,
    )
    from sb3_crowd.vec_env import make_crowd_vec_env

    if algo not in MODEL_FREE_ALGOS:
        raise ValueError(f"unknown algo {algo!r} (available: dvl, {', '.join(MODEL_FREE_ALGOS)})")
    cls = algorithm_class(algo)
    if policy is not None and policy not in methods():
        raise ValueError(f"unknown policy {policy!r} for {algo} (available: {', '.join(methods())})")
    _check_run_arguments(out, seed, val_freq, val_cases, threads, overrides)
    check_stopping(patience, confirm, val_cases, budget)
    if budget is not None:
        budget = Budget.of(budget)  # checks it
    path = config_path(algo, config)
    params = sb3_recipe(algo, env_id, overrides, config)
    policy_kwargs = dict(params.pop("policy_kwargs") or {})
    method = get_method(_method_for(policy, policy_kwargs))
    if policy_kwargs.get("features_extractor_class") is not method.extractor:
        policy_kwargs.pop("features_extractor_kwargs", None)  # the recipe's extractor's, not this one's
    policy_kwargs["features_extractor_class"] = method.extractor
    # the method's training crowd over the file's (SAC's velocity actions), the user's own over both
    # (an override of env_kwargs, e.g. --human-model, adds to the file's instead of replacing them)
    params.pop("env_kwargs", None)
    env_kwargs = {
        **(read_entry(path, env_id).get("env_kwargs") or {}),
        **method.env_kwargs,
        **((overrides or {}).get("env_kwargs") or {}),
    }
    try:
        env_cfg = env_config(env_id, **env_kwargs)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: env_kwargs {env_kwargs}: {exc}") from None
    if method.needs_obstacles and not env_cfg.obstacles:
        raise ValueError(f"policy {method.name!r} reads static obstacles: {env_id} has none (use an obstacle env)")
    bc = split_bc(params)
    averaging = split_averaging(params)
    split_patience(params)
    if bc["bc_episodes"] and env_cfg.kinematics != "holonomic":
        raise ValueError("bc_episodes: the ORCA demonstrations need a holonomic robot (kinematics='holonomic')")
    if bc["bc_critic_steps"]:
        check_critic_warm_up(cls)
    n_timesteps = params.pop("n_timesteps")
    n_envs = params.pop("n_envs")
    policy_name = params.pop("policy")
    default_freq = max(n_timesteps // VALIDATIONS_PER_RUN, n_envs)
    eval_freq = default_freq if val_freq is None else max(int(val_freq), 0)  # 0: no periodic validation
    checkpoint_freq = eval_freq or default_freq
    settings = _json(
        dict(
            algo=algo,
            policy=policy_name,
            method=method.name,
            env=env_id,
            seed=seed,
            n_timesteps=n_timesteps,
            n_envs=n_envs,
            config=path,
            env_kwargs=env_kwargs,
            policy_kwargs=policy_kwargs,
            **params,
            **bc,
            **({} if averaging is None else {"averaging_tau": averaging.tau}),
            val_freq=eval_freq,
            val_cases=int(val_cases),
            **stopping_settings(patience, confirm),
        )
    )
    budget_clock = None  # a clock already started charges the cloning to the budget
    open_run_dir(
        out, settings, _checkpoint_view(cls, settings, params), overwrite=overwrite, threads=threads, verbose=verbose
    )
    env = VecMonitor(make_crowd_vec_env(env_id, n_envs=n_envs, seed=seed, **env_kwargs))
    checkpoint = os.path.join(out, CHECKPOINT)
    buffer_path = os.path.join(out, REPLAY_BUFFER)
    resumed = os.path.exists(checkpoint)
    summary_path = os.path.join(out, "summary.json")
    previous = _read_summary(summary_path) if resumed else {}
    off_policy = not issubclass(cls, OnPolicyAlgorithm)
    if resumed:
        model = _load_checkpoint(cls, checkpoint, env)
        if off_policy and os.path.exists(buffer_path):
            _load_replay_buffer(model, buffer_path)
        elif off_policy:
            warnings.warn(
                f"{out}: {REPLAY_BUFFER} is missing: resuming with an empty replay buffer (the run will "
                "differ from an uninterrupted one). Start afresh with --overwrite to avoid this.",
                stacklevel=2,
            )
        if not isinstance(getattr(model, "wall_clock", None), dict):
            model.wall_clock = {}
        clock = RunClock(*_clock_base(model, previous, out))
        if averaging is not None:
            averaging.load(model, out)
        if verbose:
            print(f"resuming {out} at {model.num_timesteps} steps")
    else:
        clock = RunClock()  # from here: the cloning counts in the run's seconds
        model = cls(policy_name, env, policy_kwargs=policy_kwargs, seed=seed, verbose=0, device="cpu", **params)
        # saved with the model (plain JSON in its data): the run's seconds and the cloning's record
        model.wall_clock = {"pretrain": 0.0}
        model.behaviour_cloning = None
        if bc["bc_episodes"]:
            if budget is not None:  # the budget's clock starts before the cloning, as before DVL's imitation
                budget_clock = TrainingClock(budget.clock)
                budget_clock.start()
            started = time.perf_counter()
            model.behaviour_cloning = clone_orca(model, env_id, env_kwargs, bc, seed=seed)
            model.wall_clock["pretrain"] = time.perf_counter() - started
            if verbose:
                record = model.behaviour_cloning
                which = "accuracy" if record["kind"] == "discrete" else "mse"
                print(
                    f"behaviour cloning: {record['demo_episodes']} ORCA episodes, {record['epochs']} epochs, "
                    f"train {which} {record[f'train_{which}']:.3f}, held-out {which} "
                    f"{record[f'held_out_{which}'] if record[f'held_out_{which}'] is None else round(record[f'held_out_{which}'], 3)}"
                    f" ({model.wall_clock['pretrain']:.0f} s)",
                    flush=True,
                )
                for k, r in enumerate(record["dagger"]):
                    events = r["policy_events"]
                    print(
                        f"DAgger round {k + 1}: the cloned policy's rollouts {events} (labelled by ORCA), "
                        f"{r['transitions']} transitions cloned, held-out {which} {r[f'held_out_{which}']:.3f}",
                        flush=True,
                    )
            clock.update(model)
            save_checkpoint(model, out)  # a kill from here on does not clone again
    model.set_logger(configure(os.path.join(out, "logs"), ["csv", "tensorboard"] + (["stdout"] if verbose > 1 else [])))
    validation_kwargs = dict(
        n_cases=val_cases,
        save_dir=out,
        snapshots=snapshots,
        verbose=verbose,
        averaging=None if averaging is None else averaging.averaged,
    )
    # the critic warm-up's validations see the cloned actor again: not counted by the patience
    warm_up = bc["bc_critic_steps"] if bc["bc_critic_steps"] and bc["bc_episodes"] else 0
    validation = (
        ValidationCallback(
            env_id,
            eval_freq=eval_freq,
            patience=patience,
            pretrained_until=warm_up,
            keep_top=confirm,
            **validation_kwargs,
            **validation_env_kwargs(env_kwargs),
        )
        if budget is None
        else BudgetCallback(
            env_id, budget, clock=budget_clock, **validation_kwargs, **validation_env_kwargs(env_kwargs)
        )
    )
    checkpoints = (
        AtomicCheckpointCallback(out, save_freq=checkpoint_freq)
        if averaging is None
        else _CheckpointWithAverage(averaging, out, save_freq=checkpoint_freq)
    )
    counter = [] if off_policy else [EpisodeCounter()]
    if averaging is not None:  # first: each rollout's checkpoint and validation see the updated average
        counter.insert(0, averaging)
    if warm_up:  # a warm-up for the critic of a cloned actor
        counter.append(CriticWarmUp(warm_up))
    remaining = max(n_timesteps - model.num_timesteps, 0)
    if resumed and stopped_early(out, patience, warm_up):
        remaining = 0  # it stopped: nothing left to gain
    if remaining > 0 or not resumed:
        # the clock is before the checkpoint callback: each checkpoint holds the run's seconds
        model.learn(
            remaining,
            callback=[*counter, validation, clock, checkpoints, *(callbacks or [])],
            progress_bar=progress_bar,
            reset_num_timesteps=not resumed,
        )
        clock.update(model)
        checkpoints.save()
    else:  # killed after its last checkpoint: nothing to train, read the curve back for the summary
        validation.init_callback(model)
    history = validation.history
    confirmation = confirm_selection(out, history, confirm, env_id, val_cases, env_kwargs, verbose)
    summary = {
        "env": env_id,
        "algo": algo,
        "policy": policy_name,
        "method": method.name,
        "env_kwargs": env_kwargs,
        "seed": seed,
        "timesteps": int(model.num_timesteps),
        "episodes": int(model._episode_num),
        "wall_clock_s": clock.seconds()[0],
        "pretrain_s": model.wall_clock.get("pretrain") or previous.get("pretrain_s", 0.0),
        "behaviour_cloning": getattr(model, "behaviour_cloning", None),
        "selected": selected_point(history, confirmation),
        "stopped_early": stop_index(history, patience, warm_up) is not None,
        "confirmation": confirmation,
        "model": os.path.join(out, "model.zip"),
        "history": history,
    }
    write_json_atomic(summary_path, summary, indent=2)  # a kill never truncates it
    env.close()
    model.logger.close()  # its CSV and TensorBoard files
    return summary
