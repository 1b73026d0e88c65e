"""SB3 callbacks: model selection on the validation cases, and atomic checkpoints."""

from __future__ import annotations

import contextlib
import json
import os
import time
from typing import Any, Callable, ContextManager, Dict, List, Optional, Sequence

from stable_baselines3.common.callbacks import BaseCallback

from sb3_crowd.evaluation import HEADLINE_KEYS, METRICS, VALIDATION_KEYS, evaluate, summarize


def write_json_atomic(path: str, obj: Any, **dump_kwargs: Any) -> None:
    """``json.dump`` to ``path`` so that a kill never leaves a truncated file (write, then rename)."""
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    with open(path + ".tmp", "w") as f:
        json.dump(obj, f, **dump_kwargs)
    os.replace(path + ".tmp", path)


def atomic_save(model, path: str) -> None:
    """Save an SB3 model so that a kill never leaves a truncated file (write, then rename)."""
    path = path if path.endswith(".zip") else path + ".zip"
    tmp = path[:-4] + ".tmp.zip"
    model.save(tmp)
    os.replace(tmp, path)


def validation_metrics(
    model: Any,
    env_id: Any,
    n_cases: int,
    *,
    crowds: Optional[Sequence[int]] = None,
    first_case: int = 0,
    **env_overrides: Any,
) -> Dict[str, Any]:
    """``model``'s metrics on val cases ``first_case .. first_case + n_cases - 1`` (``evaluate``'s
    dict, ``records`` included).

    ``crowds`` (human counts, e.g. ``(5, 20)``): those cases at each crowd size in turn, pooled
    into one set of metrics (each size weighs the same: ``n_cases`` episodes each), with each
    size's own :data:`~sb3_crowd.evaluation.VALIDATION_KEYS` metrics under ``"crowds"``
    (``{"5": {...}, "20": {...}}``). A model trained on varied crowds is then selected on the
    crowds it is meant for, not on the five-human test setting alone. ``None``: the env's own crowd.
    """
    if not crowds:
        return evaluate(model, env_id, n_cases, split="val", first_case=first_case, progress=False, **env_overrides)
    records: List[Dict[str, Any]] = []
    per_crowd: Dict[str, Dict[str, Any]] = {}
    for humans in crowds:
        metrics = evaluate(
            model,
            env_id,
            n_cases,
            split="val",
            first_case=first_case,
            progress=False,
            **{**env_overrides, "human_num": int(humans)},
        )
        records.extend(metrics["records"])
        per_crowd[str(int(humans))] = {k: metrics[k] for k in VALIDATION_KEYS}
    return {**summarize(records), "crowds": per_crowd}


#: Model selection's exchange rate between val success rate and discounted reward: one val case in
#: 500 turned from a collision into a success (+0.002 success, and about +0.0014 of mean reward by
#: itself) is worth 0.002 of mean reward on top, about 0.06 s of mean navigation time.
SELECTION_SUCCESS_WEIGHT = 1.0


def selection_score(point: Dict[str, Any]) -> tuple:
    """Model selection order on validation metrics: ``SELECTION_SUCCESS_WEIGHT * success + reward``,
    then reward (larger is better).

    The reward already pays for every success and collision and for time; the success term adds a
    margin for collisions. Heavier success weights (5 x, or success first) and a hard 0.99 success
    line were tried: on six training runs judged on the test cases (``results/selection_rules.md``)
    they let one or two val cases (1.000 against 0.996) outweigh a robot 0.2-0.3 s slower, and kept
    slower models that missed the paper's time and reward.
    """
    return (SELECTION_SUCCESS_WEIGHT * point["success_rate"] + point["reward"], point["reward"])


#: The weight ``"line_first_comfort"`` charges the val discomfort frequency with: 0.01 more
#: discomfort costs as much as 0.02 of mean reward, about 0.6 s of mean navigation time. Chosen on
#: the development split (results/recipe_candidates_visible_discomfort.md): weight 1 kept calmer
#: models on fewer seeds, 4 the same ones as 2.
DISCOMFORT_SELECTION_WEIGHT = 2.0


def comfort_score(point: Dict[str, Any]) -> tuple:
    """:func:`selection_score` charged for discomfort: ``success + reward -``
    :data:`DISCOMFORT_SELECTION_WEIGHT` ``x discomfort_freq``, then reward. The visible robot's
    score alone prefers its fastest models, which pass closest to people."""
    return (
        SELECTION_SUCCESS_WEIGHT * point["success_rate"]
        + point["reward"]
        - DISCOMFORT_SELECTION_WEIGHT * point["discomfort_freq"],
        point["reward"],
    )


#: The rules that pick a run's model among its validation points (the recipe's ``selection``):
#: ``"score"``, the best by :func:`selection_score`; ``"line_first"``, the best by it among the
#: points whose val metrics clear the paper's target for the run; ``"line_first_comfort"``, the
#: best among those by :func:`comfort_score` (:func:`best_point`).
SELECTIONS = ("score", "line_first", "line_first_comfort")
#: The rules that need the paper's target for the run (``misses``).
TARGET_SELECTIONS = ("line_first", "line_first_comfort")


def best_point(
    history: List[Dict[str, Any]], selection: str = "score", misses: Optional[Callable[[Dict[str, Any]], list]] = None
) -> Optional[Dict[str, Any]]:
    """The point of ``history`` whose model a run keeps (``None`` for an empty history).

    ``selection="score"``: the best by :func:`selection_score`. ``"line_first"``: the best by it
    among the points for which ``misses(point)`` is empty (the paper's target cleared on the val
    split, e.g. :func:`sb3_crowd.paper.line_misses` with the SARL line), else among all. The score
    trades a val case of success for 0.002 of reward, so it can prefer a fast model just under the
    discomfort line to a slower one at the line; a run that held a model at the line on val then
    ends with one (results/recipe_candidates_visible_selection.md). ``"line_first_comfort"``: the
    same, by :func:`comfort_score` (results/recipe_candidates_visible_discomfort.md)."""
    if selection not in SELECTIONS:
        raise ValueError(f"selection must be one of {', '.join(SELECTIONS)}, got {selection!r}")
    if not history:
        return None
    if selection in TARGET_SELECTIONS:
        if misses is None:
            raise ValueError(f"selection={selection!r} needs the target's misses(point)")
        clear = [p for p in history if not misses(p)]
        return max(clear or history, key=comfort_score if selection == "line_first_comfort" else selection_score)
    return max(history, key=selection_score)


def stop_index(history: List[Dict[str, Any]], patience: Optional[int], pretrained_until: int = 0) -> Optional[int]:
    """The index of the validation after which a run with ``patience`` stops: the first one that
    ends ``patience`` validations in a row without a better :func:`selection_score` than the best
    RL model before them. The point before RL (index 0, the pretrained model) is neither one of
    them nor a model to beat: where RL starts below its imitation (the first ε-greedy updates of a
    harder crowd), stopping would end the run before RL had a chance. Nor are the points at or
    before env step ``pretrained_until``: in a critic warm-up (``bc_critic_steps``) the actor is
    still the cloned one, so those validations see the pretrained policy again and would use up
    the patience before the actor has learned at all. ``None``: it does not stop within
    ``history`` (or ``patience`` is ``None``, no early stopping). The model a run ends with is
    chosen among all its points, index 0 included (:func:`selection_score`).

    Computed from the curve alone, so a resumed run stops where an uninterrupted one would."""
    if patience is None:
        return None
    best, since = None, 0
    for i, point in enumerate(history):
        if i == 0 or point["timesteps"] <= pretrained_until:
            continue
        if best is None or selection_score(point) > selection_score(best):
            best, since = point, 0
        else:
            since += 1
        if since >= patience:
            return i
    return None


def pooled_point(point: Dict[str, Any], confirmation: Dict[str, Any]) -> Dict[str, Any]:
    """``point``'s validation metrics with its confirmation pass's (equal case counts), as one point
    on all those cases: the means of the rates, the reward and (over successes) the time."""
    out = dict(point)
    for key in VALIDATION_KEYS:
        a, b = point.get(key), confirmation.get(key)
        out[key] = None if a is None or b is None else (a + b) / 2
    return out


def confirmed_choice(history: List[Dict[str, Any]], confirm, top: int) -> tuple:
    """The confirmation pass: re-validate the ``top`` best points of ``history`` (by
    :func:`selection_score`) with ``confirm(point)`` (their metrics on other val cases) and return
    ``(chosen point, [pooled points])``, the chosen one the best on all the cases. Validation on
    500 cases ranks models a case or two apart by noise; the pass spends more cases on the few that
    could be selected."""
    candidates = sorted(history, key=selection_score, reverse=True)[: max(int(top), 1)]
    pooled = [pooled_point(p, confirm(p)) for p in candidates]
    best = max(range(len(pooled)), key=lambda i: selection_score(pooled[i]))
    return candidates[best], pooled


class ValidationCallback(BaseCallback):
    """Evaluate on the reference validation cases every ``eval_freq`` env steps; keep the best.

    With ``snapshots``, every validated model is also kept in ``<save_dir>/snapshots/``.
    Each point holds the :data:`~sb3_crowd.evaluation.VALIDATION_KEYS` metrics. Logs
    ``val/<key>`` of the :data:`~sb3_crowd.evaluation.HEADLINE_KEYS` metrics (success, collision,
    time when defined, reward) and ``val/wall_clock`` (s since training started; ``cpu_time`` is
    the process's CPU seconds, the wall-clock a dedicated core would have taken for a
    single-threaded run; ``validation_s`` is the validation's own wall-clock, included in
    ``wall_clock``), appends each point to ``<save_dir>/validation.jsonl`` (the learning curve),
    and saves the best model so far (by
    :func:`selection_score`: success rate + reward) to ``<save_dir>/model.zip``; ``best`` is that
    point (``None`` before the first validation). Validation uses the val split only, never the
    test cases.

    ``eval_freq`` ``None``, 0 or negative (rl-zoo3's "no evaluation"): no periodic validation, only
    one when training ends, so ``model.zip`` is the final model. Resuming (a ``validation.jsonl``
    in ``save_dir``) keeps the curve: no step already validated is validated again, and the clock
    continues from the model's ``wall_clock["run"]`` (the run's seconds when its checkpoint was
    saved, see :func:`sb3_crowd.training.train`) or else from the curve's last point.

    ``patience``: stop training after that many validations in a row without a better model
    (:func:`stop_index`; ``None``: train to the end), not counting the validations at or before
    env step ``pretrained_until`` (a critic warm-up's, whose actor is still the pretrained one).
    ``keep_top``: keep the models of the
    ``keep_top`` best points in ``<save_dir>/candidates/`` (for the confirmation pass of
    :func:`sb3_crowd.training.train`; 0: none kept). ``averaging``: a context manager factory in
    whose block the model holds its averaged weights, for validating and saving the average
    (:meth:`sb3_crowd.model_free.PolicyAveraging.averaged`; default: a DVL model's own
    ``averaged_value_net``, if any). ``crowds``: validate on each of these crowd sizes and select
    on the pooled metrics (:func:`validation_metrics`; each point then holds ``crowds``, the metrics
    per size). ``selection`` and ``misses``: the rule that picks the best point
    (:func:`best_point`; the early stopping's patience still counts by :func:`selection_score`).
    ``planning_discomfort_factor``: validate with the policy planning with this discomfort factor
    (restored afterwards; ``None``: as it plans while training), the factor the selected model
    will plan with (``final_planning_discomfort_factor``), so selection sees the model it ships;
    each point then records the factor.
    """

    def __init__(
        self,
        env_id: Any,
        eval_freq: Optional[int] = 20_000,
        n_cases: int = 300,
        save_dir: Optional[str] = None,
        snapshots: bool = False,
        verbose: int = 0,
        patience: Optional[int] = None,
        keep_top: int = 0,
        averaging: Optional[Callable[[], ContextManager[Any]]] = None,
        crowds: Optional[Sequence[int]] = None,
        pretrained_until: int = 0,
        selection: str = "score",
        misses: Optional[Callable[[Dict[str, Any]], list]] = None,
        planning_discomfort_factor: Optional[float] = None,
        **env_overrides: Any,
    ):
        super().__init__(verbose)
        best_point([], selection, misses)  # a bad rule fails here, not at the first validation
        if selection in TARGET_SELECTIONS and misses is None:
            raise ValueError(f"selection={selection!r} needs the target's misses(point)")
        self.selection, self.misses = selection, misses
        self.planning_discomfort_factor = (
            None if planning_discomfort_factor is None else float(planning_discomfort_factor)
        )
        self.pretrained_until = int(pretrained_until)
        self.averaging = averaging
        self.crowds = tuple(int(c) for c in crowds) if crowds else None
        if patience is not None and int(patience) < 1:
            raise ValueError(f"patience must be >= 1 (or None: no early stopping), got {patience}")
        if int(keep_top) < 0:
            raise ValueError(f"keep_top must be >= 0, got {keep_top}")
        self.patience = None if patience is None else int(patience)
        self.keep_top = int(keep_top)
        self.stopped_early = False
        self.snapshots = snapshots
        self.env_id = env_id
        self.eval_freq = int(eval_freq) if eval_freq is not None and eval_freq > 0 else 0  # 0: off
        self.n_cases = int(n_cases)
        self.save_dir = save_dir
        self.env_overrides = env_overrides
        self.best: Optional[Dict[str, Any]] = None
        self.history: List[Dict[str, Any]] = []
        self._last_eval = 0
        self._start = 0.0
        self._cpu_start = 0.0

    @property
    def best_score(self) -> tuple:
        """:func:`selection_score` of :attr:`best` (minus infinity before the first validation)."""
        return selection_score(self.best) if self.best is not None else (-float("inf"), -float("inf"))

    def _init_callback(self) -> None:
        if self.save_dir:
            os.makedirs(self.save_dir, exist_ok=True)
            path = os.path.join(self.save_dir, "validation.jsonl")
            if os.path.exists(path):  # resuming: keep the curve and the best so far
                self.history = _read_jsonl(path)
                self.best = best_point(self.history, self.selection, self.misses)
        last = self.history[-1] if self.history else {}
        clock = getattr(self.model, "wall_clock", None)
        clock = clock if isinstance(clock, dict) else {}
        self._start = time.perf_counter() - clock.get("run", last.get("wall_clock", 0.0))
        self._cpu_start = time.process_time() - clock.get("run_cpu", last.get("cpu_time", 0.0))
        # BaseCallback only reads the model's step count in on_step: a resumed model starts ahead
        self.num_timesteps = int(self.model.num_timesteps)
        # a step validated before a kill (after the checkpoint resumed from) is not validated again
        self._last_eval = max(self.num_timesteps, int(last.get("timesteps", 0)))

    def _on_training_start(self) -> None:
        if not self.history and self.eval_freq:
            self.validate()  # the curve's first point: after imitation, before RL

    def _on_step(self) -> bool:
        if self.eval_freq and self.num_timesteps - self._last_eval >= self.eval_freq:
            self.validate()
            if stop_index(self.history, self.patience, self.pretrained_until) is not None:
                self.stopped_early = True
                if self.verbose:
                    print(
                        f"stopping: {self.patience} validations without a better model "
                        f"(the best is at {self.best['timesteps']} steps)",
                        flush=True,
                    )
                return False
        return True

    def _on_training_end(self) -> None:
        if not self.stopped_early and (self.num_timesteps > self._last_eval or not self.history):
            self.validate()

    def validate(self) -> Dict[str, Any]:
        self._last_eval = self.num_timesteps
        began = time.perf_counter()
        # A model with averaging_tau is validated (and saved) as its average: DVL's averaged value
        # network, an SB3 algorithm's averaged policy (``averaging``, model_free.PolicyAveraging).
        averaged = self.averaging or getattr(self.model, "averaged_value_net", contextlib.nullcontext)
        with averaged(), self._planning():
            self._validate(began)
        return self.history[-1]

    @contextlib.contextmanager
    def _planning(self):
        """The policy plans with :attr:`planning_discomfort_factor` inside the block, if one is set."""
        factor = self.planning_discomfort_factor
        if factor is None:
            yield
            return
        policy = self.model.policy
        before = policy.planning_discomfort_factor
        policy.set_planning_discomfort_factor(factor)
        try:
            yield
        finally:
            policy.set_planning_discomfort_factor(before)

    def _validate(self, began: float) -> None:
        metrics = validation_metrics(self.model, self.env_id, self.n_cases, crowds=self.crowds, **self.env_overrides)
        point = {k: metrics[k] for k in VALIDATION_KEYS}
        if "crowds" in metrics:
            point["crowds"] = metrics["crowds"]
        if self.planning_discomfort_factor is not None:
            point["planning_discomfort_factor"] = self.planning_discomfort_factor
        point.update(
            timesteps=int(self.num_timesteps),
            wall_clock=time.perf_counter() - self._start,
            validation_s=time.perf_counter() - began,
            cpu_time=time.process_time() - self._cpu_start,
            episodes=int(getattr(self.model, "_episode_num", 0)),
        )
        self.history.append(point)
        for k in (*HEADLINE_KEYS, "wall_clock"):
            if point[k] is not None:  # nav_time without a success
                self.logger.record(f"val/{k}", point[k])
        best = best_point(self.history, self.selection, self.misses)
        improved = best is point
        self.best = best
        if self.save_dir:
            if improved:
                atomic_save(self.model, os.path.join(self.save_dir, "model.zip"))
            if self.keep_top:
                self._keep_candidate(point)
            if self.snapshots:  # every validated model, for studies of the learning curve
                point["snapshot"] = os.path.join(self.save_dir, "snapshots", f"step_{self.num_timesteps}.zip")
                os.makedirs(os.path.dirname(point["snapshot"]), exist_ok=True)
                atomic_save(self.model, point["snapshot"])
            point["best"] = improved
            with open(os.path.join(self.save_dir, "validation.jsonl"), "a") as f:
                f.write(json.dumps(point) + "\n")
        if self.verbose:
            brief = " ".join(f"{METRICS[k].label} {METRICS[k].format(point[k])}" for k in HEADLINE_KEYS)
            if self.crowds:
                brief += (
                    " ("
                    + "; ".join(f"{n} humans: success {m['success_rate']:.3f}" for n, m in point["crowds"].items())
                    + ")"
                )
            print(
                f"[val {self.num_timesteps:>8d} steps, {point['wall_clock']:6.0f} s] {brief}"
                f"{'  *best*' if improved else ''}",
                flush=True,
            )

    def _keep_candidate(self, point: Dict[str, Any]) -> None:
        """Save this point's model in ``candidates/`` if it is among the ``keep_top`` best so far,
        and delete the model that drops out."""
        ranked = sorted(self.history, key=selection_score, reverse=True)
        keep = {p["timesteps"] for p in ranked[: self.keep_top]}
        directory = os.path.join(self.save_dir, CANDIDATES)
        os.makedirs(directory, exist_ok=True)
        if point["timesteps"] in keep:
            atomic_save(self.model, candidate_path(self.save_dir, point))
        for name in os.listdir(directory):
            step = name[len("step_") : -len(".zip")] if name.startswith("step_") and name.endswith(".zip") else None
            if step is not None and step.isdigit() and int(step) not in keep:
                os.remove(os.path.join(directory, name))


#: The folder of a run where :class:`ValidationCallback` keeps the best few models.
CANDIDATES = "candidates"


def candidate_path(save_dir: str, point: Dict[str, Any]) -> str:
    """Where a validation point's model is kept among the candidates of the confirmation pass."""
    return os.path.join(save_dir, CANDIDATES, f"step_{int(point['timesteps'])}.zip")


def _read_jsonl(path: str) -> List[Dict[str, Any]]:
    """The records of a JSON-lines file. A last line cut short by a kill mid-append is dropped and
    the file rewritten without it (atomically), so that later appends start on a fresh line."""
    with open(path) as f:
        lines = [line for line in f.read().split("\n") if line.strip()]
    records = []
    for i, line in enumerate(lines):
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            if i < len(lines) - 1:
                raise ValueError(f"{path}: line {i + 1} is not JSON: {line[:80]!r}") from None
            tmp = path + ".tmp"
            with open(tmp, "w") as f:
                f.writelines(json.dumps(r) + "\n" for r in records)
            os.replace(tmp, path)
    return records


class AtomicCheckpointCallback(BaseCallback):
    """Every ``save_freq`` env steps, atomically save the model and its replay buffer (for resuming).

    Unlike SB3's ``CheckpointCallback`` (numbered files, ``save_path``/``name_prefix``), it keeps
    one ``checkpoint.zip`` + ``replay_buffer.pkl`` pair that a kill never leaves half-written
    (:func:`save_checkpoint`).

    The save happens when the next rollout starts, not in ``on_step``: SB3 calls ``on_step``
    after counting a step but before storing its transition, updating the schedules and
    training on it, so a checkpoint written there resumes one step short (one transition, one
    target-update count and that step's gradient steps fewer than an uninterrupted run).
    """

    def __init__(self, save_dir: str, save_freq: int = 20_000, save_replay_buffer: bool = True, verbose: int = 0):
        super().__init__(verbose)
        self.save_dir = save_dir
        self.save_freq = int(save_freq)
        self.save_replay_buffer = save_replay_buffer
        self._last = 0

    def _init_callback(self) -> None:
        os.makedirs(self.save_dir, exist_ok=True)
        self._last = self.model.num_timesteps

    def _on_rollout_start(self) -> None:
        # the previous rollout's transitions are stored and trained on: a consistent state
        if self.model.num_timesteps - self._last >= self.save_freq:
            self.save()

    def _on_step(self) -> bool:
        return True

    def save(self) -> None:
        self._last = self.model.num_timesteps
        save_checkpoint(self.model, self.save_dir, self.save_replay_buffer)


class CheckpointCallback(AtomicCheckpointCallback):
    """Deprecated name of :class:`AtomicCheckpointCallback` (it shadowed SB3's ``CheckpointCallback``,
    which has another signature)."""

    def __init__(self, *args: Any, **kwargs: Any):
        import warnings

        warnings.warn(
            "sb3_crowd.callbacks.CheckpointCallback is deprecated: use AtomicCheckpointCallback "
            "(SB3's own CheckpointCallback is a different class)",
            DeprecationWarning,
            stacklevel=2,
        )
        super().__init__(*args, **kwargs)


CHECKPOINT, REPLAY_BUFFER = "checkpoint.zip", "replay_buffer.pkl"
_TMP_CHECKPOINT, _TMP_REPLAY_BUFFER = "checkpoint.tmp.zip", "replay_buffer.tmp.pkl"


def save_checkpoint(model, save_dir: str, save_replay_buffer: bool = True) -> None:
    """Write ``checkpoint.zip`` (+ ``replay_buffer.pkl``) so that a kill at any point leaves a usable pair.

    Both files are first written under temporary names (buffer first, then model), then renamed
    (buffer first, then model). A kill leaves either the previous pair, or, between the two renames,
    the new buffer next to the previous model and a complete ``checkpoint.tmp.zip`` without a
    ``replay_buffer.tmp.pkl``: :func:`recover_checkpoint` (run by ``train()`` before resuming)
    finishes that last rename, so the model and its buffer always come from the same step.
    """
    path = os.path.join(save_dir, CHECKPOINT)
    buffer = getattr(model, "replay_buffer", None) if save_replay_buffer else None
    if buffer is None:
        atomic_save(model, path)
        return
    tmp_buffer = os.path.join(save_dir, _TMP_REPLAY_BUFFER)
    tmp_model = os.path.join(save_dir, _TMP_CHECKPOINT)
    model.save_replay_buffer(tmp_buffer)
    model.save(tmp_model)
    os.replace(tmp_buffer, os.path.join(save_dir, REPLAY_BUFFER))
    os.replace(tmp_model, path)


def _complete_zip(path: str) -> bool:
    import zipfile

    try:
        with zipfile.ZipFile(path) as zf:
            return zf.testzip() is None and "data" in zf.namelist()
    except (zipfile.BadZipFile, OSError, EOFError, ValueError):
        return False


def recover_checkpoint(save_dir: str) -> Optional[str]:
    """Repair a run directory after a kill during :func:`save_checkpoint`; returns what was done.

    Finishes an interrupted save (``"rolled forward"``: the buffer was renamed, the model not yet)
    and removes the temporary files of a save that did not get that far (``"discarded"``), whose
    previous checkpoint pair is intact. ``None`` when there was nothing to do.
    """
    tmp_model = os.path.join(save_dir, _TMP_CHECKPOINT)
    tmp_buffer = os.path.join(save_dir, _TMP_REPLAY_BUFFER)
    if not os.path.exists(tmp_model) and not os.path.exists(tmp_buffer):
        return None
    if (
        os.path.exists(tmp_model)
        and not os.path.exists(tmp_buffer)
        and os.path.exists(os.path.join(save_dir, REPLAY_BUFFER))
        and _complete_zip(tmp_model)
    ):
        os.replace(tmp_model, os.path.join(save_dir, CHECKPOINT))
        return "rolled forward"
    for tmp in (tmp_model, tmp_buffer):
        if os.path.exists(tmp):
            os.remove(tmp)
    return "discarded"
