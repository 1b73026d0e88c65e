"""Training under a time budget, for DVL and for the standard SB3 algorithms alike.

``train("dvl", "sarl", env_id, out, budget=480)`` (or ``budget=Budget(...)``) stops ``learn()``
once 480 s of training are spent; :func:`train_sb3` trains PPO, DQN, A2C or SAC with their
``zoo_configs/<algo>.yml`` recipe (the crowd extractors in ``policy_kwargs``) under a budget, with
the same validation-based model selection. Both are driven by :class:`BudgetCallback`:

- the clock (:class:`TrainingClock`, wall-clock or the process's CPU seconds) starts when
  ``learn()`` sets up, so DVL's ORCA imitation pretraining is inside the budget; ``learn()`` stops
  at the first env step past the budget (an on-policy algorithm may finish the update it is in);
- validation on the val cases (model selection, as :class:`~sb3_crowd.callbacks.ValidationCallback`:
  ``model.zip`` is the best by ``selection_score``) runs at the start and ``validations`` times over
  the budget, equally spaced on the training clock, the last when ``learn()`` stops. Validation
  is not training: the clock is paused while it runs, and its seconds are reported apart;
- with ``follow_schedule``, every schedule of the recipe (learning-rate decay, exploration decay)
  runs over the budget instead of over ``n_timesteps``: SB3's progress_remaining falls linearly
  from 1 when the env steps start (after DVL's imitation) to 0 when the budget is spent.

A budget counts the seconds of one ``learn()`` call: a resumed run gets the whole budget again.
At the end the callback writes how the budget was spent to ``<save_dir>/budget.json``
(:meth:`BudgetCallback.report`).
"""

from __future__ import annotations

import contextlib
import os
import re
import time
from dataclasses import dataclass
from typing import Any, Callable, ContextManager, Dict, List, Optional, Sequence, Tuple, Union

from sb3_crowd.callbacks import ValidationCallback, write_json_atomic
from sb3_crowd.training import VALIDATIONS_PER_RUN

#: Where :class:`BudgetCallback` writes its :meth:`~BudgetCallback.report` in its ``save_dir``.
BUDGET_FILE = "budget.json"
CLOCKS = ("wall", "cpu")


class TrainingClock:
    """Seconds of training: wall-clock (or CPU) since :meth:`start`, minus the :meth:`paused` spans.

    ``now``: the time source, a function returning ``(wall, cpu)`` seconds (default
    :meth:`now`: ``time.perf_counter()`` and ``time.process_time()``).
    """

    def __init__(self, kind: str = "wall", now: Optional[Callable[[], Tuple[float, float]]] = None):
        if kind not in CLOCKS:
            raise ValueError(f"clock must be 'wall' or 'cpu', got {kind!r}")
        self.kind = kind
        self._time = now
        self._start: Optional[Tuple[float, float]] = None
        self._paused = [0.0, 0.0]  # wall, cpu

    @staticmethod
    def now() -> Tuple[float, float]:
        """``(wall, cpu)`` seconds of the process's clocks."""
        return time.perf_counter(), time.process_time()

    def _now(self) -> Tuple[float, float]:
        return self._time() if self._time is not None else self.now()

    def start(self) -> None:
        self._start = self._now()
        self._paused = [0.0, 0.0]

    @property
    def started(self) -> bool:
        return self._start is not None

    def both(self) -> Tuple[float, float]:
        """(wall, cpu) seconds of training so far (0 before :meth:`start`)."""
        if self._start is None:
            return 0.0, 0.0
        now = self._now()
        return now[0] - self._start[0] - self._paused[0], now[1] - self._start[1] - self._paused[1]

    def seconds(self) -> float:
        """Training seconds on this clock's kind."""
        return self.both()[0 if self.kind == "wall" else 1]

    @contextlib.contextmanager
    def paused(self):
        """A block whose seconds do not count as training."""
        before = self._now()
        try:
            yield
        finally:
            after = self._now()
            self._paused[0] += after[0] - before[0]
            self._paused[1] += after[1] - before[1]


@dataclass(frozen=True)
class Budget:
    """A training budget: ``seconds`` of training on the ``clock`` (``"wall"`` or ``"cpu"``: the
    process's CPU seconds), ``validations`` equally spaced validations over it (plus one at the
    start), and whether the recipe's schedules run over the budget (``follow_schedule``) rather
    than over its ``n_timesteps``."""

    seconds: float
    validations: int = VALIDATIONS_PER_RUN
    clock: str = "wall"
    follow_schedule: bool = False

    def __post_init__(self):
        if not self.seconds > 0:
            raise ValueError(f"budget seconds must be > 0, got {self.seconds!r}")
        if int(self.validations) != self.validations or self.validations < 1:
            raise ValueError(f"budget validations must be an integer >= 1, got {self.validations!r}")
        if self.clock not in CLOCKS:
            raise ValueError(f"budget clock must be 'wall' or 'cpu', got {self.clock!r}")

    @classmethod
    def of(cls, budget: Union[float, "Budget"]) -> "Budget":
        """``budget`` as a :class:`Budget` (a number: that many wall-clock seconds)."""
        return budget if isinstance(budget, Budget) else cls(float(budget))


def _clock_progress(self, num_timesteps: int, total_timesteps: int) -> None:
    """SB3's progress_remaining from the training clock (see :func:`follow_clock`)."""
    self._current_progress_remaining = type(self)._budget_progress()


def follow_clock(model, progress_remaining: Callable[[], float]) -> type:
    """Make ``model``'s schedules follow ``progress_remaining()``; returns its class, to restore with
    ``model.__class__ = <returned class>``.

    The model's class is swapped for a subclass overriding ``_update_current_progress_remaining``;
    nothing is added to the instance, so the files saved meanwhile are those of the original class.
    """
    base = type(model)
    model.__class__ = type(
        base.__name__,
        (base,),
        {"_update_current_progress_remaining": _clock_progress, "_budget_progress": staticmethod(progress_remaining)},
    )
    return base


class BudgetCallback(ValidationCallback):
    """:class:`~sb3_crowd.callbacks.ValidationCallback` on a training clock with a budget.

    Stops ``learn()`` once ``budget`` training seconds are spent; validates at the start and
    ``budget.validations`` times over the budget, equally spaced, the last at the end (not every
    ``eval_freq`` steps); the clock is paused while validating. With ``budget.follow_schedule``,
    the model's schedules run over the budget (:func:`follow_clock`). Each validation point also
    has ``train_seconds`` and ``train_cpu_seconds``, the training clock's seconds when it ran.

    ``budget``: seconds (wall-clock) or a :class:`Budget`; ``clock``: a :class:`TrainingClock` to
    use instead of a new one of the budget's kind; one already started keeps its start, so work
    done before ``learn()`` (an SB3 policy's ORCA cloning) is charged to the budget. The other
    arguments are ``ValidationCallback``'s.
    """

    def __init__(
        self,
        env_id: Any,
        budget: Union[float, Budget],
        n_cases: int = 500,
        save_dir: Optional[str] = None,
        snapshots: bool = False,
        verbose: int = 0,
        *,
        clock: Optional[TrainingClock] = None,
        averaging: Optional[Callable[[], ContextManager[Any]]] = None,
        crowds: Optional[Sequence[int]] = None,
        selection: str = "score",
        misses: Optional[Callable[[dict], list]] = None,
        planning_discomfort_factor: Optional[float] = None,
        **env_overrides: Any,
    ):
        # eval_freq stays ValidationCallback's default: _on_step below replaces its step-based use
        super().__init__(
            env_id,
            n_cases=n_cases,
            save_dir=save_dir,
            snapshots=snapshots,
            verbose=verbose,
            averaging=averaging,
            crowds=crowds,
            selection=selection,
            misses=misses,
            planning_discomfort_factor=planning_discomfort_factor,
            **env_overrides,
        )
        spec = Budget.of(budget)
        self.budget = float(spec.seconds)
        self.validations = int(spec.validations)
        self.clock = clock if clock is not None else TrainingClock(spec.clock)
        self.follow_schedule = bool(spec.follow_schedule)
        self.validation_seconds = 0.0
        self.stopped_by_budget = False
        self.train_seconds: Optional[float] = None
        self.train_cpu_seconds: Optional[float] = None
        self.progress_remaining_at_end: Optional[float] = None
        self._next_mark = 1
        self._rl_start = 0.0
        self._base_class: Optional[type] = None

    def _init_callback(self) -> None:
        super()._init_callback()
        if self.follow_schedule and self._base_class is None:
            self._base_class = follow_clock(self.model, self.progress_remaining)
        if not self.clock.started:
            self.clock.start()  # before DVL's imitation pretraining (run later in _setup_learn)

    def _on_training_start(self) -> None:
        self._rl_start = self.clock.seconds()  # after DVL's imitation pretraining
        super()._on_training_start()  # the first validation

    def progress_remaining(self) -> float:
        """1 when the env steps start, 0 when the budget is spent: the recipe's schedules (set
        over its RL steps, imitation excluded) run over the time left for them."""
        left = self.budget - self._rl_start
        return max(0.0, 1.0 - (self.clock.seconds() - self._rl_start) / left) if left > 0 else 0.0

    def _on_step(self) -> bool:
        t = self.clock.seconds()
        if t >= self.budget:
            self.stopped_by_budget = True
            return False
        if self._next_mark < self.validations and t >= self._next_mark * self.budget / self.validations:
            while self._next_mark < self.validations and t >= self._next_mark * self.budget / self.validations:
                self._next_mark += 1
            self.validate()
        return True

    def _on_training_end(self) -> None:
        self.train_seconds, self.train_cpu_seconds = self.clock.both()
        self.progress_remaining_at_end = float(self.model._current_progress_remaining)
        super()._on_training_end()  # the final validation (if any step since the last)
        if self._base_class is not None:
            self.model.__class__ = self._base_class
            self._base_class = None
        if self.save_dir:
            write_json_atomic(os.path.join(self.save_dir, BUDGET_FILE), self.report(), indent=1)

    def validate(self) -> Dict[str, Any]:
        if self.train_seconds is not None:  # the final validation, once training has ended
            train_seconds, train_cpu = self.train_seconds, self.train_cpu_seconds
        else:
            train_seconds, train_cpu = self.clock.both()
        start = time.perf_counter()
        with self.clock.paused():
            point = super().validate()
        self.validation_seconds += time.perf_counter() - start
        point.update(train_seconds=train_seconds, train_cpu_seconds=train_cpu)
        return point

    def report(self) -> Dict[str, Any]:
        """How the budget was spent: ``train_seconds`` and ``train_cpu_seconds`` when ``learn()``
        stopped, ``validation_seconds`` (wall-clock, outside the budget), ``stopped_by_budget``
        (else the step count ran out first), ``progress_remaining_at_end``, ``clock``, ``budget``
        and ``env_steps_start_seconds`` (the clock when the env steps started, after imitation)."""
        return dict(
            train_seconds=self.train_seconds,
            train_cpu_seconds=self.train_cpu_seconds,
            validation_seconds=self.validation_seconds,
            stopped_by_budget=self.stopped_by_budget,
            progress_remaining_at_end=self.progress_remaining_at_end,
            clock=self.clock.kind,
            budget=self.budget,
            env_steps_start_seconds=self._rl_start,
        )


# -- standard SB3 algorithms ------------------------------------------------------------------------------
def _policy_kwargs(value: Any, where: str) -> Dict[str, Any]:
    """A recipe's ``policy_kwargs``: a mapping, or rl-zoo3's ``"dict(...)"`` string, read by
    ``sb3_crowd.hyperparams.parse_policy_kwargs`` (literals only) with the names of the methods'
    extractors (``sb3_crowd.methods``: ``SARLExtractor``, ...) allowed as ``features_extractor_class``."""
    from sb3_crowd.hyperparams import parse_policy_kwargs
    from sb3_crowd.methods import methods

    extractors = {m.extractor.__name__: m.extractor for m in methods().values()}
    if not isinstance(value, str):
        kwargs = dict(value or {})
    else:  # the names become string literals for the parser, then classes again
        names = "|".join(map(re.escape, extractors))
        kwargs = parse_policy_kwargs(re.sub(rf"\b({names})\b", r"'\1'", value), where)
    name = kwargs.get("features_extractor_class")
    if isinstance(name, str):
        if name not in extractors:
            raise ValueError(
                f"{where}: policy_kwargs: unknown features_extractor_class {name!r} "
                f"(available: {', '.join(extractors)})"
            )
        kwargs["features_extractor_class"] = extractors[name]
    return kwargs


def sb3_recipe(
    algo: str, env_id: str, overrides: Optional[Dict[str, Any]] = None, config: Optional[str] = None
) -> Dict[str, Any]:
    """The entry of ``zoo_configs/<algo>.yml`` (or ``config``) for ``env_id``, ``overrides`` applied
    and checked (``sb3_crowd.hyperparams.validate_entry``), ready for the SB3 constructor:
    ``n_timesteps`` and ``n_envs`` ints, ``policy_kwargs`` a dict (extractor classes resolved),
    schedule strings (``"lin_3e-4"``) as schedules. The behaviour-cloning keys (``bc_episodes``,
    ...: :data:`sb3_crowd.hyperparams.BC_KEYS`) are accepted and kept: the caller removes them
    before the constructor (:func:`sb3_crowd.model_free.split_bc`)."""
    from sb3_crowd.hyperparams import config_path, load_entry, parse_schedule, validate_entry

    path = config_path(algo, config)
    params = validate_entry(load_entry(algo, env_id, config, overrides), path, env_id, overrides, algo=algo)
    params["n_timesteps"] = int(float(params["n_timesteps"]))
    params["n_envs"] = int(params.get("n_envs", 1))
    params["policy_kwargs"] = _policy_kwargs(params.get("policy_kwargs"), path)
    for key in ("learning_rate", "clip_range", "clip_range_vf"):
        if isinstance(params.get(key), str):
            params[key] = parse_schedule(key, params[key])
    return params


def train_sb3(
    algo: str,
    env_id: str,
    out: str,
    budget: Union[float, Budget],
    *,
    seed: int = 0,
    overrides: Optional[Dict[str, Any]] = None,
    config: Optional[str] = None,
    n_timesteps: Optional[int] = None,
    val_cases: int = 500,
    threads: Optional[int] = None,
    callbacks: Optional[List[Any]] = None,
    count_pretraining: bool = True,
    verbose: int = 1,
) -> Dict[str, Any]:
    """Train SB3 algorithm ``algo`` (``"ppo"``, ``"dqn"``, ``"a2c"``, ``"sac"``, ...) on batched
    worlds of ``env_id`` with its recipe (:func:`sb3_recipe`) under ``budget`` (:class:`BudgetCallback`).

    ``n_timesteps`` caps the env steps (default: the recipe's; with ``follow_schedule`` pass a
    large cap so that the budget ends the run). ``callbacks``: more SB3 callbacks for ``learn()``.
    Writes into ``out``: ``model.zip`` (selected on the first ``val_cases`` val cases),
    ``final.zip`` (the model when ``learn()`` stopped), ``validation.jsonl``, ``budget.json``,
    ``logs/`` (CSV). Returns the callback's :meth:`~BudgetCallback.report` with ``timesteps``,
    ``episodes``, ``history`` (the validation points), ``final_model``, ``selected_model``,
    ``hyperparameters`` (the recipe, as strings) and ``behaviour_cloning``: with ``bc_episodes`` > 0
    in the recipe the policy first clones ORCA demonstrations (:func:`sb3_crowd.model_free.clone_orca`)
    before ``learn()``; this is its record (``None`` without cloning), with its wall-clock
    ``seconds``. With ``count_pretraining`` (default) those seconds are charged to the budget,
    as DVL's imitation is (the clock starts before the cloning, and a cloning longer than the
    budget leaves ``learn()`` one validation of the clone); without, the budget is ``learn()``'s alone.
    """
    import torch as th
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import VecMonitor

    from sb3_crowd.hyperparams import algorithm_class
    from sb3_crowd.model_free import CriticWarmUp, clone_orca, split_averaging, split_bc, split_patience
    from sb3_crowd.training import validation_env_kwargs
    from sb3_crowd.vec_env import make_crowd_vec_env

    if algo == "dvl":
        raise ValueError("train_sb3 is for SB3's own algorithms; train DVL with sb3_crowd.training.train(budget=...)")
    cls = algorithm_class(algo)
    if threads:
        th.set_num_threads(int(threads))
    params = sb3_recipe(algo, env_id, overrides, config)
    recorded = {k: str(v) for k, v in params.items()}
    recipe_steps = params.pop("n_timesteps")
    steps = recipe_steps if n_timesteps is None else int(n_timesteps)
    n_envs = params.pop("n_envs")
    policy = params.pop("policy")
    env_kwargs = params.pop("env_kwargs", None) or {}
    bc = split_bc(params)
    averaging = split_averaging(params)
    split_patience(params)  # a budget run has no patience
    os.makedirs(out, exist_ok=True)
    env = VecMonitor(make_crowd_vec_env(env_id, n_envs=n_envs, seed=seed, **env_kwargs))
    model = cls(policy, env, seed=seed, device="cpu", verbose=0, **params)
    spec = Budget.of(budget)
    clock = TrainingClock(spec.clock)
    cloned = None
    if bc["bc_episodes"]:
        if count_pretraining:
            clock.start()
        started = time.perf_counter()
        cloned = dict(clone_orca(model, env_id, env_kwargs, bc, seed=seed), seconds=time.perf_counter() - started)
    model.set_logger(configure(os.path.join(out, "logs"), ["csv"]))
    callback = BudgetCallback(
        env_id,
        spec,
        n_cases=val_cases,
        save_dir=out,
        verbose=verbose,
        clock=clock,
        averaging=None if averaging is None else averaging.averaged,
        **validation_env_kwargs(env_kwargs),
    )
    warm_up = [CriticWarmUp(bc["bc_critic_steps"])] if bc["bc_critic_steps"] and cloned else []
    first = [] if averaging is None else [averaging]
    model.learn(steps, callback=[*first, *warm_up, callback, *(callbacks or [])], progress_bar=False)
    final = os.path.join(out, "final.zip")
    model.save(final)
    episodes = int(env.episode_count)  # VecMonitor's (PPO does not count episodes itself)
    env.close()
    model.logger.close()  # its CSV file
    return dict(
        callback.report(),
        timesteps=int(model.num_timesteps),
        episodes=episodes,
        history=callback.history,
        final_model=final,
        selected_model=os.path.join(out, "model.zip"),
        hyperparameters=recorded,
        behaviour_cloning=cloned,
    )
