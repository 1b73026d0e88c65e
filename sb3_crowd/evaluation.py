"""The paper's evaluation protocol: any policy with ``predict()`` over fixed reference cases.

``evaluate(policy, env_id, episodes=500)`` runs the policy on reference cases 0..N-1 of a split
(the paper's 500 test scenes by default), all worlds batched in one vector env, each episode to
its end, and returns every metric of the registry :data:`METRICS` plus the per-episode
``records`` (a list of :class:`EpisodeRecord` as dicts).

**The metric registry.** Each metric is one :class:`Metric`: its key, how it is computed from the
episode records, and how it is shown (label, unit, decimals, which of ``higher``/``lower`` is
better). Its flags say which outputs carry it: ``row`` (the JSON row of ``sb3-crowd eval`` and
``reproduce``'s results), ``validation`` (each point of ``validation.jsonl``), ``headline``
(logged as ``val/<key>`` while training, the training curves, one-line summaries) and
``paper_column`` (a column of the paper-style tables). Every reader takes its keys from here
(:data:`ROW_KEYS`, :data:`RESULT_KEYS`, :data:`VALIDATION_KEYS`, :data:`HEADLINE_KEYS`,
:data:`TABLE_KEYS`, always in registry order and always current), so a new metric is one
:func:`register_metric` call::

    register_metric(Metric("mean_steps", lambda ep: float(ep.steps.mean()), "steps", better="lower",
                           digits=1, row=True, doc="mean steps per episode"))

**Trajectory metrics and intervals.** A metric with a ``measure`` is computed from the steps
:func:`evaluate` records for the whole batch (:class:`Trajectories`; :func:`trajectory_metric`
builds such an entry), and a metric with an ``interval`` has a 95% interval over the episodes
(:func:`intervals`: Wilson for shares of episodes, BCa bootstrap with a fixed seed for means).
``sb3-crowd eval --json`` writes :func:`json_row`: the paper row, the :data:`REPORT_KEYS` metrics
and their ``<key>_ci``; ``--episodes-out`` writes :func:`write_episodes`. Definitions, sources and
which episodes each mean is over: docs/evaluation.md.

The built-in metrics (the env settings they depend on, such as the discomfort distance:
docs/settings.md):
"""

from __future__ import annotations

import csv
import json
import keyword
import math
import warnings
from collections.abc import Sequence as SequenceABC
from dataclasses import asdict, dataclass, field, fields
from functools import cached_property
from pathlib import Path
from typing import Any, Callable, Dict, Iterator, List, Optional, Sequence, Tuple, Union

import numpy as np

from crowd_sim.config import CrowdNavConfig
from crowd_sim.env import CrowdNavVectorEnv, env_config  # noqa: F401  (env_config: re-exported)
from crowd_sim.fields import ROBOT
from sb3_crowd.paper import GAMMA


@dataclass
class EpisodeRecord:
    """One evaluated episode."""

    case: int
    event: str  # "success", "collision" or "timeout"
    time: float  # simulated s at the end
    steps: int
    discounted_reward: float
    discomfort_steps: int
    min_separation: float  # smallest d_min over the episode (m)
    path_length: float  # m
    #: The episode's value of every metric computed from its trajectory (:attr:`Metric.measure`),
    #: by metric key; NaN where the metric does not count the episode.
    values: Dict[str, float] = field(default_factory=dict)


class Episodes:
    """The records of a set of episodes as arrays, the input of every :attr:`Metric.compute`.

    One attribute per :class:`EpisodeRecord` field, each ``[episodes]`` in record order:
    ``event`` (str), ``time`` (s), ``steps``, ``discounted_reward``, ``discomfort_steps``,
    ``min_separation`` (m, ``inf`` for an episode that never had a human), ``path_length`` (m),
    ``case``; ``values`` maps each trajectory metric's key to its ``[episodes]`` values (NaN where
    a record lacks it, e.g. records written before the metric existed; :meth:`value`);
    ``records`` is the list of :class:`EpisodeRecord` itself.
    """

    def __init__(self, records: Sequence[EpisodeRecord]):
        self.records: List[EpisodeRecord] = list(records)
        for f in fields(EpisodeRecord):
            if f.name != "values":
                setattr(self, f.name, np.array([getattr(r, f.name) for r in self.records]))
        keys = dict.fromkeys(k for r in self.records for k in r.values)
        self.values: Dict[str, np.ndarray] = {
            k: np.array([_float_or_nan(r.values.get(k)) for r in self.records], dtype=np.float64) for k in keys
        }

    @classmethod
    def of(cls, metrics: Dict[str, Any]) -> "Episodes":
        """The episodes of :func:`evaluate`'s (or :func:`summarize`'s) output, from its ``records``."""
        return cls([_record(r) for r in metrics["records"]])

    def value(self, key: str) -> np.ndarray:
        """The ``[episodes]`` values of trajectory metric ``key`` (all NaN if no record has it)."""
        return self.values.get(key, np.full(len(self.records), np.nan))

    def __len__(self) -> int:
        return len(self.records)


def _float_or_nan(x: Any) -> float:
    return np.nan if x is None else float(x)


@dataclass
class Trajectories:
    """What :func:`evaluate` records of a batch of episodes: the input of every :attr:`Metric.measure`.

    ``E`` episodes, ``H`` human slots, ``T`` the most steps any episode of the batch ran. Time
    index ``t = 0 .. T``: entry ``t`` is the state after step ``t`` (``t = 0``: the start);
    entries past an episode's end (``t > steps[e]``) are padding, masked by :attr:`state_mask` and
    :attr:`step_mask`. Positions in m, velocities in m/s, world frame.

    - ``dt``: time step (s); ``steps`` ``[E]`` int: steps each episode ran; ``event`` ``[E]`` str.
    - ``robot_pos`` ``[E, T+1, 2]``; ``robot_vel`` ``[E, T+1, 2]``: entry ``t`` is the velocity
      of step ``t`` (the action; entry 0 the velocity at the start, zero after a reset).
    - ``robot_goal`` ``[E, 2]``, ``robot_radius`` ``[E]``.
    - ``human_pos``, ``human_vel`` ``[E, T+1, H, 2]`` (entry ``t`` of ``human_vel``: the velocity
      the human moved with during step ``t``); ``human_radius`` ``[E, H]``; ``human_mask``
      ``[E, H]`` bool (padded slots False).
    """

    dt: float
    steps: np.ndarray
    event: np.ndarray
    robot_pos: np.ndarray
    robot_vel: np.ndarray
    robot_goal: np.ndarray
    robot_radius: np.ndarray
    human_pos: np.ndarray
    human_vel: np.ndarray
    human_radius: np.ndarray
    human_mask: np.ndarray

    def __len__(self) -> int:
        return len(self.steps)

    @cached_property
    def t(self) -> np.ndarray:
        """Time indices ``[T+1]``."""
        return np.arange(self.robot_pos.shape[1])

    @cached_property
    def state_mask(self) -> np.ndarray:
        """``[E, T+1]``: the states of each episode (``t = 0 .. steps``)."""
        return self.t[None, :] <= np.asarray(self.steps)[:, None]

    @cached_property
    def step_mask(self) -> np.ndarray:
        """``[E, T+1]``: the states after each step of the episode (``t = 1 .. steps``)."""
        return self.state_mask & (self.t[None, :] >= 1)

    @cached_property
    def success(self) -> np.ndarray:
        """``[E]`` bool: the episode reached its goal."""
        return np.asarray(self.event) == "success"

    @cached_property
    def has_humans(self) -> np.ndarray:
        """``[E]`` bool: the episode has at least one human."""
        return np.asarray(self.human_mask).any(axis=1)

    @cached_property
    def speed(self) -> np.ndarray:
        """``[E, T+1]``: the robot's speed ``|v_t|`` (m/s)."""
        return np.linalg.norm(self.robot_vel, axis=-1)

    @cached_property
    def path_length(self) -> np.ndarray:
        """``[E]``: ``sum_t |p_t - p_{t-1}|`` over the episode's steps (m)."""
        moved = np.linalg.norm(np.diff(self.robot_pos, axis=1), axis=-1)  # [E, T]: step t = k + 1
        return _masked_sum(moved, self.step_mask[:, 1:])

    @cached_property
    def goal_dist(self) -> np.ndarray:
        """``[E, T+1]``: the robot centre's distance to its goal (m)."""
        return np.linalg.norm(self.robot_pos - self.robot_goal[:, None, :], axis=-1)

    @cached_property
    def human_dist(self) -> np.ndarray:
        """``[E, T+1, H]``: edge-to-edge distance ``|q - p| - r_h - r`` of each human at each state
        (m; negative when they overlap; ``inf`` for padded slots)."""
        d = np.linalg.norm(self.human_pos - self.robot_pos[:, :, None, :], axis=-1)
        d = d - self.human_radius[:, None, :] - self.robot_radius[:, None, None]
        return np.where(self.human_mask[:, None, :], d, np.inf)

    @cached_property
    def nearest(self) -> np.ndarray:
        """``[E, T+1]``: edge distance to the nearest human at each state (m; ``inf`` without humans)."""
        d = self.human_dist
        return d.min(axis=2) if d.shape[2] else np.full(d.shape[:2], np.inf)


@dataclass(frozen=True)
class Metric:
    """One entry of the metric registry.

    :param key: the name in every output (JSON, CSV, ``val/<key>``).
    :param compute: ``compute(episodes: Episodes) -> value`` (a float, an int, or ``None`` when it
        is undefined, e.g. ``nav_time`` without a success).
    :param label: short name in tables and prints ("success", "time").
    :param doc: what it measures, with its unit.
    :param unit: appended to the table header, "time (s)".
    :param better: ``"higher"``, ``"lower"`` or ``None`` (not a score: a count, a speed).
    :param digits: decimals in tables and prints.
    :param rate: a share in [0, 1] (of episodes or steps).
    :param row: in the JSON row of ``sb3-crowd eval``; with ``better`` set, also in ``reproduce``'s
        results (:data:`RESULT_KEYS`).
    :param validation: in each validation point (``validation.jsonl``).
    :param headline: logged as ``val/<key>`` during training, plotted as a training curve and
        printed in one-line summaries; implies ``validation``.
    :param paper_column: a column of the paper-style tables (``sb3-crowd eval``'s table line,
        ``reproduce``'s tables and bar plots).
    :param report: in ``sb3-crowd eval``'s JSON after the row's keys and in ``sb3-crowd report``'s
        table (:data:`REPORT_KEYS`; row metrics are there too).
    :param measure: ``measure(trajectories: Trajectories) -> [episodes]`` float array: the value
        of each episode computed from its recorded trajectory (NaN where the metric does not count
        the episode). :func:`evaluate` records trajectories only when a registered metric has a
        measure, and stores the values in each record's ``values[key]``.
    :param per_episode: ``per_episode(episodes: Episodes) -> [episodes]`` float array: each
        episode's value (NaN where it does not count), the column of ``--episodes-out`` and the
        report's distributions. Default for a metric with a ``measure``: its stored values.
    :param interval: ``interval(episodes: Episodes) -> (low, high)`` or ``None``: the 95%
        interval, ``<key>_ci`` in the JSON (:func:`wilson_interval`, :func:`bootstrap_mean`,
        :func:`bootstrap_ratio` build them).
    """

    key: str
    compute: Callable[[Episodes], Any]
    label: str
    doc: str = ""
    unit: str = ""
    better: Optional[str] = "higher"
    digits: int = 3
    rate: bool = False
    row: bool = False
    validation: bool = False
    headline: bool = False
    paper_column: bool = False
    report: bool = False
    measure: Optional[Callable[["Trajectories"], np.ndarray]] = None
    per_episode: Optional[Callable[[Episodes], np.ndarray]] = None
    interval: Optional[Callable[[Episodes], Optional[Tuple[float, float]]]] = None

    def __post_init__(self) -> None:
        if not self.key.isidentifier() or keyword.iskeyword(self.key) or self.key in _RESERVED_KEYS:
            raise ValueError(f"metric key must be an identifier other than {sorted(_RESERVED_KEYS)}, got {self.key!r}")
        if self.better not in ("higher", "lower", None):
            raise ValueError(f"metric {self.key!r}: better must be 'higher', 'lower' or None, got {self.better!r}")
        if not callable(self.compute):
            raise TypeError(f"metric {self.key!r}: compute must be callable, got {self.compute!r}")
        if int(self.digits) != self.digits or self.digits < 0:
            raise ValueError(f"metric {self.key!r}: digits must be an int >= 0, got {self.digits!r}")
        if self.headline and not self.validation:
            raise ValueError(
                f"metric {self.key!r}: a headline metric is logged from the validation point; set validation=True"
            )
        for name in ("measure", "per_episode", "interval"):
            fn = getattr(self, name)
            if fn is not None and not callable(fn):
                raise TypeError(f"metric {self.key!r}: {name} must be callable or None, got {fn!r}")

    def episode_values(self, episodes: Episodes) -> Optional[np.ndarray]:
        """Each episode's value ``[episodes]`` (NaN where it does not count), or ``None`` if the
        metric has none (a count such as ``episodes``)."""
        if self.per_episode is not None:
            return np.asarray(self.per_episode(episodes), dtype=np.float64)
        if self.measure is not None:
            return episodes.value(self.key)
        return None

    @property
    def header(self) -> str:
        """The table header: the label and the unit, "time (s)"."""
        return f"{self.label} ({self.unit})" if self.unit else self.label

    def format(self, value: Optional[float], missing: str = "n/a") -> str:
        """``value`` with :attr:`digits` decimals (``missing`` for ``None``)."""
        return missing if value is None else f"{value:.{self.digits}f}"


#: Keys that :func:`summarize` uses for something else.
_RESERVED_KEYS = frozenset({"records"})

#: The metric registry, in output order: key -> :class:`Metric`. Change it with
#: :func:`register_metric` and :func:`unregister_metric`.
METRICS: Dict[str, Metric] = {}


def register_metric(metric: Metric, replace: bool = False) -> Metric:
    """Add ``metric`` to :data:`METRICS` (at the end; in place with ``replace``); returns it."""
    if not isinstance(metric, Metric):
        raise TypeError(f"register_metric takes a Metric, got {type(metric).__name__}")
    if metric.key in METRICS and not replace:
        raise ValueError(f"metric {metric.key!r} is already registered (pass replace=True to change it)")
    METRICS[metric.key] = metric
    return metric


def unregister_metric(key: str) -> Metric:
    """Remove the metric ``key`` from :data:`METRICS`; returns its entry."""
    if key not in METRICS:
        raise KeyError(f"no metric {key!r} (registered: {list(METRICS)})")
    return METRICS.pop(key)


class MetricKeys(SequenceABC):
    """The keys of the registered metrics that pass a test, in registry order, read at each use
    (a metric registered later appears in it). Compares equal to the tuple of those keys."""

    def __init__(self, name: str, test: Callable[[Metric], bool]):
        self._name, self._test = name, test

    def _keys(self) -> tuple:
        return tuple(k for k, m in METRICS.items() if self._test(m))

    def __getitem__(self, i):
        return self._keys()[i]

    def __len__(self) -> int:
        return len(self._keys())

    def __iter__(self) -> Iterator[str]:
        return iter(self._keys())

    def __eq__(self, other: object) -> bool:
        if isinstance(other, (MetricKeys, tuple, list)):
            return self._keys() == tuple(other)
        return NotImplemented

    __hash__ = None  # it changes with the registry

    def __add__(self, other: Sequence[str]) -> tuple:
        return self._keys() + tuple(other)

    def __radd__(self, other: Sequence[str]) -> tuple:
        return tuple(other) + self._keys()

    def __repr__(self) -> str:
        return f"{self._name}{self._keys()}"


#: The paper-table row's keys (the first keys of ``sb3-crowd eval``'s JSON, see :func:`row`).
ROW_KEYS = MetricKeys("ROW_KEYS", lambda m: m.row)
#: The row's scores (without the episode count): ``reproduce``'s results and the benchmarks' rows.
RESULT_KEYS = MetricKeys("RESULT_KEYS", lambda m: m.row and m.better is not None)
#: The metrics of each validation point.
VALIDATION_KEYS = MetricKeys("VALIDATION_KEYS", lambda m: m.validation)
#: The metrics logged during training, plotted as curves and printed in one-line summaries.
HEADLINE_KEYS = MetricKeys("HEADLINE_KEYS", lambda m: m.headline)
#: The columns of the paper-style tables.
TABLE_KEYS = MetricKeys("TABLE_KEYS", lambda m: m.paper_column)
#: The metrics of ``sb3-crowd eval``'s JSON (with their intervals, :func:`json_row`), of
#: ``--episodes-out`` and of ``sb3-crowd report``: the row, then every ``report`` metric.
REPORT_KEYS = MetricKeys("REPORT_KEYS", lambda m: m.row or m.report)


# -- intervals ------------------------------------------------------------------------------------
#: Coverage of every interval.
CONFIDENCE = 0.95
#: Bootstrap resamples (BCa) and their seed: the same records give the same interval.
BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 0

Interval = Callable[[Episodes], Optional[Tuple[float, float]]]


def wilson_interval(successes: int, n: int, confidence: float = CONFIDENCE) -> Optional[Tuple[float, float]]:
    """Wilson score interval of a binomial share ``successes / n`` (``None`` for ``n = 0``).

    Wilson (1927), as recommended over the normal approximation by Brown, Cai & DasGupta (2001):
    it stays inside [0, 1] and keeps its coverage at rates near 0 or 1 (SARL's 0.998).
    """
    if n <= 0:
        return None
    from scipy.stats import binomtest

    ci = binomtest(int(successes), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


def _bootstrap(samples: Tuple[np.ndarray, ...], statistic: Callable, value: float) -> Optional[Tuple[float, float]]:
    """BCa bootstrap interval of ``statistic`` over paired episode samples (scipy.stats.bootstrap)."""
    n = len(samples[0])
    if n < 2:
        return None
    from scipy.stats import bootstrap

    with warnings.catch_warnings():
        # constant data (every episode the same) has no BCa interval: it is [value, value]
        warnings.simplefilter("ignore")
        res = bootstrap(
            samples,
            statistic,
            n_resamples=BOOTSTRAP_RESAMPLES,
            confidence_level=CONFIDENCE,
            method="BCa",
            paired=len(samples) > 1,
            vectorized=True,
            rng=np.random.default_rng(BOOTSTRAP_SEED),
        )
    low, high = float(res.confidence_interval.low), float(res.confidence_interval.high)
    if not (math.isfinite(low) and math.isfinite(high)):
        return (value, value)
    return low, high


def _kind(fn: Interval, kind: str) -> Interval:
    fn.kind = kind  # what the report draws: a share with its bar, or a distribution
    return fn


def wilson_share(per_episode: Callable[[Episodes], np.ndarray]) -> Interval:
    """The interval of a share of episodes: Wilson over the episodes whose value (0 or 1) is not NaN."""

    def interval(ep: Episodes) -> Optional[Tuple[float, float]]:
        x = np.asarray(per_episode(ep), dtype=np.float64)
        x = x[~np.isnan(x)]
        return wilson_interval(int(np.count_nonzero(x)), len(x))

    return _kind(interval, "wilson")


def bootstrap_mean(per_episode: Callable[[Episodes], np.ndarray]) -> Interval:
    """The interval of a mean over episodes: BCa bootstrap over the episodes with a finite value."""

    def interval(ep: Episodes) -> Optional[Tuple[float, float]]:
        x = np.asarray(per_episode(ep), dtype=np.float64)
        x = x[np.isfinite(x)]
        if len(x) == 0:
            return None
        return _bootstrap((x,), lambda a, axis=-1: np.mean(a, axis=axis), float(np.mean(x)))

    return _kind(interval, "bootstrap")


def bootstrap_ratio(
    numerator: Callable[[Episodes], np.ndarray], denominator: Callable[[Episodes], np.ndarray]
) -> Interval:
    """The interval of a pooled ratio ``sum(numerator) / sum(denominator)`` (e.g. discomfort steps
    over all steps): BCa bootstrap over episodes, which keeps the steps of an episode together
    (they are not independent draws, so a Wilson interval over steps would be too narrow)."""

    def interval(ep: Episodes) -> Optional[Tuple[float, float]]:
        a = np.asarray(numerator(ep), dtype=np.float64)
        b = np.asarray(denominator(ep), dtype=np.float64)
        if b.sum() <= 0:
            return None
        return _bootstrap((a, b), lambda x, y, axis=-1: np.sum(x, axis=axis) / np.sum(y, axis=axis), a.sum() / b.sum())

    return _kind(interval, "bootstrap")


def interval_kind(metric: Metric) -> Optional[str]:
    """``"wilson"`` (a share of episodes), ``"bootstrap"`` (a mean) or ``None`` (no interval)."""
    return None if metric.interval is None else getattr(metric.interval, "kind", "bootstrap")


def intervals(metrics: Dict[str, Any], keys: Optional[Sequence[str]] = None) -> Dict[str, Optional[List[float]]]:
    """``{"<key>_ci": [low, high]}`` (95%) of every metric of ``keys`` (default: all registered)
    that has an interval, from ``metrics["records"]`` (:func:`evaluate`'s or :func:`summarize`'s
    output); ``None`` where undefined (no episode counts, or one episode for a bootstrap)."""
    episodes = Episodes.of(metrics)
    out: Dict[str, Optional[List[float]]] = {}
    for key in METRICS if keys is None else keys:
        m = METRICS[key]
        if m.interval is not None:
            ci = m.interval(episodes)
            out[f"{key}_ci"] = None if ci is None else [float(ci[0]), float(ci[1])]
    return out


def seed_interval(
    values: Sequence[Optional[float]], rate: bool = False, confidence: float = CONFIDENCE
) -> Optional[List[float]]:
    """The ``confidence`` interval of the mean of one metric over training seeds (Student t with
    ``n - 1`` degrees of freedom over the seeds' values, ``None`` ignored; ``None`` for fewer than
    two values). ``rate``: the metric is a share, so the interval is clipped to [0, 1].

    Every seed is evaluated on the same cases, so this is the spread of training, not of the
    cases: it says where the recipe's mean on these cases lies, which is what a table comparing
    the mean of a few seeds with the paper's one number needs. Three seeds give wide intervals
    (t = 4.30 at 95%)."""
    x = np.asarray([v for v in values if v is not None], dtype=float)
    if len(x) < 2:
        return None
    from scipy.stats import t

    half = float(t.ppf(0.5 + confidence / 2, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)))
    low, high = float(x.mean()) - half, float(x.mean()) + half
    return [max(low, 0.0), min(high, 1.0)] if rate else [low, high]


def format_interval(metric: Metric, ci: Optional[Sequence[float]], missing: str = "n/a") -> str:
    """``[low, high]`` with the metric's decimals: "[0.989, 1.000]"."""
    if ci is None:
        return missing
    return f"[{ci[0]:.{metric.digits}f}, {ci[1]:.{metric.digits}f}]"


# -- trajectory measures --------------------------------------------------------------------------
#: Below this speed (m/s) the robot counts as stalled (the action set's slowest move is 0.13 m/s).
STALL_SPEED = 0.05
#: Failure to progress: the robot gets less than PROGRESS_MIN (m) closer to its goal over some
#: PROGRESS_WINDOW (s) of the episode.
PROGRESS_WINDOW = 5.0
PROGRESS_MIN = 0.5
#: Personal-space radius (m): beyond the robot's edge, Hall's intimate zone (0.45 m).
PERSONAL_RADIUS = 0.45
#: The default social radius (m) of ``social_space_intrusion``: Hall's personal zone (1.2 m).
SOCIAL_RADIUS = 1.2


def _masked_sum(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``[E]``: the sum over time of ``x`` ``[E, T+1]`` where ``mask``, added in time order, so an
    episode's value does not depend on how long the other episodes of its batch ran (the padding
    adds exact zeros; numpy's pairwise ``sum`` would round differently for another length)."""
    return np.cumsum(np.where(mask, x, 0.0), axis=1)[:, -1] if x.shape[1] else np.zeros(len(x))


def _masked_mean(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    n = mask.sum(axis=1)
    return np.divide(_masked_sum(x, mask), n, out=np.full(len(n), np.nan), where=n > 0)


def _masked_max(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    out = np.where(mask, x, -np.inf).max(axis=1, initial=-np.inf)
    return np.where(mask.any(axis=1), out, np.nan)


def _spl(tr: Trajectories) -> np.ndarray:
    """SPL_i = S_i * l_i / max(P_i, l_i): l_i the start-goal straight line, P_i the path (m)."""
    line = tr.goal_dist[:, 0]
    longest = np.maximum(tr.path_length, line)
    ratio = np.divide(line, longest, out=np.ones_like(line), where=longest > 0)
    return np.where(tr.success, ratio, 0.0)


def _stalled_time(tr: Trajectories) -> np.ndarray:
    """dt * #{t in 1..T : |v_t| < STALL_SPEED} (s)."""
    return tr.dt * (tr.step_mask & (tr.speed < STALL_SPEED)).sum(axis=1)


def _failure_to_progress(tr: Trajectories) -> np.ndarray:
    """1 if some window t .. t + W inside the episode (W = PROGRESS_WINDOW / dt steps) has
    g_t - g_{t+W} < PROGRESS_MIN (g: distance to the goal), else 0."""
    w = max(1, int(round(PROGRESS_WINDOW / tr.dt)))
    g = tr.goal_dist
    if g.shape[1] <= w:
        return np.zeros(len(tr))
    progress = g[:, :-w] - g[:, w:]  # [E, T+1-w]: window starting at t
    inside = (tr.t[None, : g.shape[1] - w] + w) <= np.asarray(tr.steps)[:, None]
    return (inside & (progress < PROGRESS_MIN)).any(axis=1).astype(np.float64)


def _acceleration(tr: Trajectories) -> np.ndarray:
    """``[E, T+1]``: |a_t| = |v_t - v_{t-1}| / dt for t >= 1 (0 at t = 0)."""
    a = np.linalg.norm(np.diff(tr.robot_vel, axis=1), axis=-1) / tr.dt
    return np.concatenate([np.zeros((len(tr), 1)), a], axis=1)


def _jerk(tr: Trajectories) -> Tuple[np.ndarray, np.ndarray]:
    """``([E, T+1], mask)``: |j_t| = |a_t - a_{t-1}| / dt (vectors) for t = 2 .. steps."""
    a = np.diff(tr.robot_vel, axis=1) / tr.dt  # [E, T, 2]: a_t at index t - 1
    j = np.linalg.norm(np.diff(a, axis=1), axis=-1) / tr.dt  # [E, T-1]: j_t at index t - 2
    j = np.concatenate([np.zeros((len(tr), 2)), j], axis=1)[:, : tr.robot_pos.shape[1]]
    return j, tr.step_mask & (tr.t[None, :] >= 2)


def _path_irregularity(tr: Trajectories) -> np.ndarray:
    """sum |wrap(theta_t - theta_t')| / path length (rad/m): theta_t the heading of v_t, over the
    steps where the robot moves (|v_t| >= STALL_SPEED), t' the previous such step."""
    moving = tr.step_mask & (tr.speed >= STALL_SPEED)
    theta = np.arctan2(tr.robot_vel[..., 1], tr.robot_vel[..., 0])
    last = np.maximum.accumulate(np.where(moving, tr.t[None, :], -1), axis=1)
    prev = np.concatenate([np.full((len(tr), 1), -1), last[:, :-1]], axis=1)  # last moving step before t
    has_prev = moving & (prev >= 0)
    prev_theta = np.take_along_axis(theta, np.maximum(prev, 0), axis=1)
    turn = np.abs((theta - prev_theta + np.pi) % (2 * np.pi) - np.pi)
    total = _masked_sum(turn, has_prev)
    path = tr.path_length
    return np.divide(total, path, out=np.full(len(tr), np.nan), where=path > 0)


def _min_dist(tr: Trajectories) -> np.ndarray:
    """min over t = 0 .. T and humans of |q - p| - r_h - r (m)."""
    d = np.where(tr.state_mask, tr.nearest, np.inf).min(axis=1)
    return np.where(tr.has_humans, d, np.nan)


def space_intrusion(radius: float) -> Callable[[Trajectories], np.ndarray]:
    """The measure "share of an episode's steps with a human's edge within ``radius`` (m) of the
    robot's edge": mean over t = 1 .. T of [min_h (|q - p| - r_h - r) < radius]."""
    radius = float(radius)
    if not radius > 0:
        raise ValueError(f"radius must be > 0 m, got {radius}")

    def measure(tr: Trajectories) -> np.ndarray:
        share = _masked_mean((tr.nearest < radius).astype(np.float64), tr.step_mask)
        return np.where(tr.has_humans, share, np.nan)

    return measure


def time_to_collision(rel_pos: np.ndarray, rel_vel: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Constant-velocity time to collision (s): the smallest tau >= 0 with
    |rel_pos + rel_vel * tau| <= radius; 0 if they overlap now, ``inf`` if they never meet.

    ``rel_pos``, ``rel_vel``: ``[..., 2]`` (the other agent relative to the robot); ``radius``
    ``[...]`` (the sum of both radii).
    """
    a = np.sum(rel_vel * rel_vel, axis=-1)
    b = 2.0 * np.sum(rel_pos * rel_vel, axis=-1)
    c = np.sum(rel_pos * rel_pos, axis=-1) - radius**2
    disc = b * b - 4.0 * a * c
    meets = (b < 0) & (disc >= 0) & (a > 0)
    root = np.sqrt(np.where(meets, disc, 0.0))
    tau = np.divide(-b - root, 2.0 * a, out=np.full(np.shape(a), np.inf), where=meets)
    return np.where(c <= 0, 0.0, tau)


def _min_ttc(tr: Trajectories) -> np.ndarray:
    """min over t = 1 .. T and humans of the constant-velocity time to collision at state t (s)."""
    rel_pos = tr.human_pos - tr.robot_pos[:, :, None, :]
    rel_vel = tr.human_vel - tr.robot_vel[:, :, None, :]
    radius = tr.human_radius[:, None, :] + tr.robot_radius[:, None, None]
    ttc = time_to_collision(rel_pos, rel_vel, radius)
    ttc = np.where(tr.step_mask[:, :, None] & tr.human_mask[:, None, :], ttc, np.inf)
    per = ttc.reshape(len(tr), -1).min(axis=1, initial=np.inf)
    return np.where(tr.has_humans, per, np.nan)


# -- the built-in metrics ---------------------------------------------------------------------------
def _share(event: str) -> Callable[[Episodes], float]:
    return lambda ep: float((ep.event == event).mean())


def _is(event: str) -> Callable[[Episodes], np.ndarray]:
    return lambda ep: (ep.event == event).astype(np.float64)


def _nav_time(ep: Episodes) -> Optional[float]:
    success = ep.event == "success"
    return float(np.mean(ep.time[success])) if success.any() else None


def _success_time(ep: Episodes) -> np.ndarray:
    return np.where(ep.event == "success", ep.time, np.nan)


def _discomfort_freq(ep: Episodes) -> float:
    # Python ints: the exact step counts, one division.
    return float(int(ep.discomfort_steps.sum()) / int(ep.steps.sum()))


def _min_separation(ep: Episodes) -> Optional[float]:
    finite = np.isfinite(ep.min_separation)
    return float(np.mean(ep.min_separation[finite])) if finite.any() else None


def _finite_mean(values: np.ndarray) -> Optional[float]:
    finite = np.isfinite(values)
    return float(np.mean(values[finite])) if finite.any() else None


def trajectory_metric(
    key: str,
    measure: Callable[[Trajectories], np.ndarray],
    label: str,
    doc: str,
    *,
    share: bool = False,
    **kwargs: Any,
) -> Metric:
    """A metric that is the mean over episodes of a value each episode's trajectory gives.

    ``measure(trajectories) -> [episodes]`` (NaN or ``inf`` where the episode does not count).
    The metric is the mean of the finite values (``None`` if there is none); its interval is
    Wilson's with ``share`` (values 0 or 1: a share of episodes), else a bootstrap of the mean.
    ``kwargs``: the other :class:`Metric` fields (``unit``, ``better``, ``digits``, ``report``...).
    """

    def values(ep: Episodes) -> np.ndarray:
        return ep.value(key)

    interval = wilson_share(values) if share else bootstrap_mean(values)
    return Metric(
        key,
        lambda ep: _finite_mean(values(ep)),
        label,
        doc,
        measure=measure,
        per_episode=values,
        interval=interval,
        rate=kwargs.pop("rate", share),
        **kwargs,
    )


def intrusion_metric(key: str, radius: float, label: Optional[str] = None, **kwargs: Any) -> Metric:
    """A space-intrusion metric at ``radius`` m (:func:`space_intrusion`): the mean over the
    episodes with humans of the share of steps some human's edge is within ``radius`` of the
    robot's edge. ``register_metric(intrusion_metric("social_space_intrusion", 1.5), replace=True)``
    changes the social radius."""
    return trajectory_metric(
        key,
        space_intrusion(radius),
        label or f"within {radius:g} m",
        f"mean over episodes with humans of the share of steps t = 1..T with min_h (|q_h - p| - r_h - r) "
        f"< {radius:g} m (edge to edge, positions at each step)",
        unit="",
        better="lower",
        rate=True,
        report=kwargs.pop("report", True),
        **kwargs,
    )


for _metric in (
    Metric(
        "success_rate",
        _share("success"),
        "success",
        "share of episodes that reach the goal",
        rate=True,
        row=True,
        validation=True,
        headline=True,
        paper_column=True,
        per_episode=_is("success"),
        interval=wilson_share(_is("success")),
    ),
    Metric(
        "collision_rate",
        _share("collision"),
        "collision",
        "share of episodes that end in a collision",
        better="lower",
        rate=True,
        row=True,
        validation=True,
        headline=True,
        paper_column=True,
        per_episode=_is("collision"),
        interval=wilson_share(_is("collision")),
    ),
    Metric(
        "timeout_rate",
        _share("timeout"),
        "timeout",
        "share of episodes that reach the time limit",
        better="lower",
        rate=True,
        row=True,
        validation=True,
        per_episode=_is("timeout"),
        interval=wilson_share(_is("timeout")),
    ),
    Metric(
        "nav_time",
        _nav_time,
        "time",
        "mean simulated time of the successful episodes (s; None if none succeeded)",
        unit="s",
        better="lower",
        digits=2,
        row=True,
        validation=True,
        headline=True,
        paper_column=True,
        per_episode=_success_time,
        interval=bootstrap_mean(_success_time),
    ),
    Metric(
        "discomfort_freq",
        _discomfort_freq,
        "discomfort",
        "share of all steps whose event is discomfort (d_min < 0.2 m on a step that is not a collision, "
        "success or timeout, as the authors' code counts its Danger infos; their denominator counts a "
        "timeout as time_limit / dt steps, ours counts the steps run)",
        better="lower",
        rate=True,
        row=True,
        validation=True,
        paper_column=True,
        per_episode=lambda ep: ep.discomfort_steps / ep.steps,
        interval=bootstrap_ratio(lambda ep: ep.discomfort_steps, lambda ep: ep.steps),
    ),
    Metric(
        "reward",
        lambda ep: float(np.mean(ep.discounted_reward)),
        "reward",
        "mean over episodes of the discounted return Σ_t γ^{t·dt·v_pref} r_t",
        row=True,
        validation=True,
        headline=True,
        paper_column=True,
        per_episode=lambda ep: ep.discounted_reward,
        interval=bootstrap_mean(lambda ep: ep.discounted_reward),
    ),
    Metric("episodes", len, "episodes", "number of episodes", better=None, digits=0, row=True),
    Metric(
        "min_separation",
        _min_separation,
        "min separation",
        "mean over episodes of the smallest d_min (m; episodes without humans left out)",
        unit="m",
        per_episode=lambda ep: ep.min_separation,
        interval=bootstrap_mean(lambda ep: ep.min_separation),
    ),
    Metric(
        "danger_episodes",
        lambda ep: int((ep.discomfort_steps > 0).sum()),
        "danger episodes",
        "number of episodes with at least one discomfort step",
        better="lower",
        digits=0,
    ),
    Metric(
        "path_length",
        lambda ep: float(np.mean(ep.path_length)),
        "path",
        "mean over all episodes of the robot's path Σ_t |p_t − p_{t−1}| (m)",
        unit="m",
        better="lower",
        report=True,
        per_episode=lambda ep: ep.path_length,
        interval=bootstrap_mean(lambda ep: ep.path_length),
    ),
    trajectory_metric(
        "spl",
        _spl,
        "SPL",
        "success weighted by path length, mean over all episodes of S_i · l_i / max(P_i, l_i) (S_i: 1 for a "
        "success; l_i: start-to-goal straight line; P_i: path; Anderson et al. 2018)",
        report=True,
    ),
    trajectory_metric(
        "stalled_time",
        _stalled_time,
        "stalled",
        f"mean over all episodes of the time the robot's speed is below {STALL_SPEED:g} m/s, "
        "dt · #{t : |v_t| < v_stall} (s; Francis et al. 2025, as SocNavGym)",
        unit="s",
        better="lower",
        digits=2,
        report=True,
    ),
    trajectory_metric(
        "failure_to_progress",
        _failure_to_progress,
        "no progress",
        f"share of episodes with a {PROGRESS_WINDOW:g} s window in which the robot gets less than "
        f"{PROGRESS_MIN:g} m closer to its goal, g_t − g_(t+W) < {PROGRESS_MIN:g} m (Francis et al. 2025's "
        "failure to progress)",
        share=True,
        better="lower",
        report=True,
    ),
    trajectory_metric(
        "speed_mean",
        lambda tr: _masked_mean(tr.speed, tr.step_mask),
        "speed",
        "mean over all episodes of the mean over steps of the robot's speed |v_t| (m/s)",
        unit="m/s",
        better=None,
        digits=2,
        report=True,
    ),
    trajectory_metric(
        "speed_max",
        lambda tr: _masked_max(tr.speed, tr.step_mask),
        "max speed",
        "mean over all episodes of the largest |v_t| (m/s)",
        unit="m/s",
        better=None,
        digits=2,
        report=True,
    ),
    trajectory_metric(
        "acceleration_mean",
        lambda tr: _masked_mean(_acceleration(tr), tr.step_mask),
        "acceleration",
        "mean over all episodes of the mean over steps of |a_t| = |v_t − v_(t−1)| / dt (m/s², from rest "
        "at the start; Francis et al. 2025)",
        unit="m/s²",
        better="lower",
        digits=2,
        report=True,
    ),
    trajectory_metric(
        "acceleration_max",
        lambda tr: _masked_max(_acceleration(tr), tr.step_mask),
        "max acceleration",
        "mean over all episodes of the largest |a_t| (m/s²)",
        unit="m/s²",
        better="lower",
        digits=2,
        report=True,
    ),
    trajectory_metric(
        "jerk_mean",
        lambda tr: _masked_mean(*_jerk(tr)),
        "jerk",
        "mean over episodes of at least 2 steps of the mean over t ≥ 2 of |j_t| = |a_t − a_(t−1)| / dt "
        "(m/s³; Francis et al. 2025)",
        unit="m/s³",
        better="lower",
        digits=1,
        report=True,
    ),
    trajectory_metric(
        "jerk_max",
        lambda tr: _masked_max(*_jerk(tr)),
        "max jerk",
        "mean over episodes of at least 2 steps of the largest |j_t| (m/s³)",
        unit="m/s³",
        better="lower",
        digits=1,
        report=True,
    ),
    trajectory_metric(
        "path_irregularity",
        _path_irregularity,
        "irregularity",
        f"mean over episodes that moved of the heading change per metre, Σ |Δθ_t| / P (rad/m; θ_t the "
        f"direction of v_t on steps with |v_t| ≥ {STALL_SPEED:g} m/s; after Guzzi et al. 2013)",
        unit="rad/m",
        better="lower",
        report=True,
    ),
    trajectory_metric(
        "min_dist",
        _min_dist,
        "min distance",
        "mean over episodes with humans of the smallest edge-to-edge distance to any human at the states "
        "t = 0..T, min_t,h (|q_h − p| − r_h − r) (m; min_separation is the collision check's d_min instead)",
        unit="m",
        report=True,
    ),
    intrusion_metric("personal_space_intrusion", PERSONAL_RADIUS, "personal space"),
    intrusion_metric("social_space_intrusion", SOCIAL_RADIUS, "social space"),
    trajectory_metric(
        "min_ttc",
        _min_ttc,
        "min TTC",
        "mean over the episodes where some human was ever on a collision course of the smallest "
        "constant-velocity time to collision over the steps t = 1..T and humans (s; inf in an episode's "
        "values otherwise)",
        unit="s",
        digits=2,
        report=True,
    ),
):
    register_metric(_metric)
del _metric

if __doc__:  # None under python -OO
    __doc__ += "".join(f"\n- ``{m.key}``: {m.doc}." for m in METRICS.values()) + "\n"


def evaluate(
    policy: Any,
    env: Union[str, CrowdNavConfig, None] = "CrowdNav/CircleCrossing-v0",
    episodes: int = 500,
    *,
    split: str = "test",
    first_case: int = 0,
    batch_size: int = 500,
    gamma: float = GAMMA,
    deterministic: bool = True,
    progress: bool = True,
    **env_overrides: Any,
) -> Dict[str, Any]:
    """Run ``policy`` on reference cases ``first_case .. first_case + episodes - 1`` of ``split``.

    ``policy``: anything with an SB3-style ``predict(obs, deterministic=...) -> (actions, state)``
    that accepts a batch of observation dicts (SB3 models, :class:`~sb3_crowd.baselines.ORCAPolicy`).
    ``env``: a registered id or a :class:`CrowdNavConfig`; ``env_overrides`` change its fields
    (e.g. ``action_type="velocity"`` for the ORCA robot, ``human_num=10``).
    Worlds are run ``batch_size`` at a time. Returns :func:`summarize` of the episodes: every
    metric of :data:`METRICS` and ``records`` (a list of :class:`EpisodeRecord` as dicts).
    A model trained with another action set, time step or kinematics than the env's is refused
    with a ``ValueError`` naming the differences (:func:`sb3_crowd.models.check_model_env`).
    """
    if int(episodes) < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if not hasattr(policy, "predict"):
        raise TypeError(f"policy must have a predict(obs) method, got {type(policy).__name__}")
    config = env_config(env, **env_overrides)
    from sb3_crowd.models import check_model_env  # a model only acts right with its action set

    check_model_env(policy, config)
    records: List[EpisodeRecord] = []
    bar = _progress(int(episodes), progress)
    start = int(first_case)
    remaining = int(episodes)
    while remaining > 0:
        n = min(remaining, int(batch_size))
        records.extend(_run_batch(policy, config, split, np.arange(start, start + n), gamma, deterministic, bar))
        start += n
        remaining -= n
    if bar is not None:
        bar.close()
    return summarize(records)


def _progress(total: int, enabled: bool):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc="evaluating", unit="ep", leave=False)


def _run_batch(
    policy, config: CrowdNavConfig, split: str, cases: np.ndarray, gamma: float, deterministic: bool, bar
) -> List[EpisodeRecord]:
    n = len(cases)
    venv = CrowdNavVectorEnv(num_envs=n, config=config, autoreset=False)  # each world runs one case
    obs, _ = venv.reset(options={"split": split, "cases": cases})
    active = np.ones(n, dtype=bool)
    ret = np.zeros(n)
    steps = np.zeros(n, dtype=np.int64)
    discomfort = np.zeros(n, dtype=np.int64)
    min_sep = np.full(n, np.inf)
    path = np.zeros(n)
    event = np.array(["none"] * n, dtype=object)
    end_time = np.zeros(n)
    v_pref = venv.world.robot_v_pref.copy()
    dt = config.time_step
    measured = [m for m in METRICS.values() if m.measure is not None]
    # The trajectory metrics' input, one [n, ...] state per time index (the ended worlds' tails
    # are padding); recorded only when a registered metric needs it.
    states: Optional[Dict[str, list]] = _new_states(venv.world) if measured else None
    while active.any():
        actions = _predict_active(policy, obs, active, deterministic)
        before = venv.world.robot_pos.copy()
        obs, reward, terminated, truncated, info = venv.step(actions)
        if states is not None:
            _add_state(states, venv.world)
        moved = np.linalg.norm(_end_positions(venv, info, before) - before, axis=1)
        a = active
        # the paper's reward, whatever the env's training reward options (crowd_sim.world.shape_reward)
        reward = info.get("paper_reward", reward)
        ret[a] += reward[a] * np.power(gamma, steps[a] * dt * v_pref[a])
        path[a] += moved[a]
        min_sep[a] = np.minimum(min_sep[a], info["min_dist"][a])
        discomfort[a] += info["event"][a] == "discomfort"
        steps[a] += 1
        done = a & (terminated | truncated)
        event[done] = info["event"][done]
        end_time[done] = info["time"][done]
        if bar is not None and done.any():
            bar.update(int(done.sum()))
        active = a & ~done
    world = venv.world
    values: Dict[str, np.ndarray] = {}
    if states is not None:
        traj = Trajectories(
            dt=dt,
            steps=steps.copy(),
            event=event.astype(str),
            robot_goal=world.robot_goal.copy(),
            robot_radius=world.robot_radius.copy(),
            human_radius=world.human_radius.copy(),
            human_mask=world.human_mask.copy(),
            **{k: np.stack(v, axis=1) for k, v in states.items()},
        )
        values = {m.key: _measure(m, traj) for m in measured}
    venv.close()
    return [
        EpisodeRecord(
            int(cases[i]),
            str(event[i]),
            float(end_time[i]),
            int(steps[i]),
            float(ret[i]),
            int(discomfort[i]),
            float(min_sep[i]),
            float(path[i]),
            {k: float(v[i]) for k, v in values.items()},
        )
        for i in range(n)
    ]


_STATE_FIELDS = ("robot_pos", "robot_vel", "human_pos", "human_vel")


def _new_states(world) -> Dict[str, list]:
    states: Dict[str, list] = {k: [] for k in _STATE_FIELDS}
    _add_state(states, world)
    return states


def _add_state(states: Dict[str, list], world) -> None:
    for k in _STATE_FIELDS:
        states[k].append(getattr(world, k).copy())


def _measure(metric: Metric, traj: Trajectories) -> np.ndarray:
    values = np.asarray(metric.measure(traj), dtype=np.float64)
    if values.shape != (len(traj),):
        raise ValueError(f"metric {metric.key!r}: measure must return [episodes] = ({len(traj)},), got {values.shape}")
    return values


def _predict_active(policy, obs: Dict[str, np.ndarray], active: np.ndarray, deterministic: bool) -> np.ndarray:
    """Actions for every world; only the worlds still running are passed to the policy."""
    if active.all():
        return policy.predict(obs, deterministic=deterministic)[0]
    sub, _ = policy.predict({k: v[active] for k, v in obs.items()}, deterministic=deterministic)
    sub = np.asarray(sub)
    actions = np.zeros((len(active),) + sub.shape[1:], dtype=sub.dtype)  # ended worlds: stop
    actions[active] = sub
    return actions


def _end_positions(venv: CrowdNavVectorEnv, info: Dict[str, Any], before: np.ndarray) -> np.ndarray:
    """Robot positions at the end of the step (from ``final_obs`` for worlds that were reset)."""
    pos = venv.world.robot_pos.copy()
    if "_final_obs" in info:
        ended = info["_final_obs"]
        pos[ended] = info["final_obs"]["robot"][ended, ROBOT.pos]
    return pos


def _record(r: Union[EpisodeRecord, dict]) -> EpisodeRecord:
    return r if isinstance(r, EpisodeRecord) else EpisodeRecord(**r)


def summarize(records: Sequence[Union[EpisodeRecord, dict]]) -> Dict[str, Any]:
    """Every metric of :data:`METRICS` over episode records, in registry order, then ``records``."""
    recs = [_record(r) for r in records]
    if not recs:
        raise ValueError("no episodes to summarize")
    episodes = Episodes(recs)
    out: Dict[str, Any] = {key: metric.compute(episodes) for key, metric in METRICS.items()}
    out["records"] = [asdict(r) for r in recs]
    return out


def row(metrics: Dict[str, Any]) -> Dict[str, Any]:
    """The paper-table row: exactly :data:`ROW_KEYS` (the first keys of :func:`json_row`)."""
    return {k: metrics[k] for k in ROW_KEYS}


def json_row(metrics: Dict[str, Any]) -> Dict[str, Any]:
    """The JSON of ``sb3-crowd eval --json``: :func:`row`, then the other :data:`REPORT_KEYS`
    metrics, then ``<key>_ci`` = ``[low, high]`` (95%, :func:`intervals`) of each of them."""
    out = row(metrics)
    out.update({k: metrics[k] for k in REPORT_KEYS if k not in out})
    out.update(intervals(metrics, REPORT_KEYS))
    return out


def episode_columns() -> List[str]:
    """The columns of :func:`episode_rows`: ``case``, ``event``, then every :data:`REPORT_KEYS`
    metric with per-episode values (not ``episodes``)."""
    return ["case", "event", *(k for k in REPORT_KEYS if METRICS[k].per_episode or METRICS[k].measure)]


def episode_rows(metrics: Dict[str, Any]) -> Dict[str, list]:
    """One value per episode of each of :func:`episode_columns`, from ``metrics["records"]``:
    ``{column: [episodes]}`` (NaN where a metric does not count the episode, e.g. ``nav_time``
    of a collision; 1.0 / 0.0 for the shares of episodes)."""
    episodes = Episodes.of(metrics)
    cols = episode_columns()
    out: Dict[str, list] = {"case": [int(c) for c in episodes.case], "event": [str(e) for e in episodes.event]}
    for key in cols[2:]:
        out[key] = [float(x) for x in METRICS[key].episode_values(episodes)]
    return out


#: File types of ``write_episodes`` (``sb3-crowd eval --episodes-out``).
EPISODES_EXTS = (".csv", ".parquet")


class EpisodesDependencyError(ImportError):
    """pyarrow is missing for writing ``.parquet``."""


def check_episodes_path(path: Union[str, Path]) -> str:
    """The file type of an ``--episodes-out`` path; a clear error before any evaluation runs for a
    wrong extension (``ValueError``) or ``.parquet`` without pyarrow (:class:`EpisodesDependencyError`)."""
    ext = Path(path).suffix.lower()
    if ext not in EPISODES_EXTS:
        raise ValueError(f"--episodes-out must end with {' or '.join(EPISODES_EXTS)}; got {str(path)!r}")
    if ext == ".parquet":
        try:
            import pyarrow  # noqa: F401
            import pyarrow.parquet  # noqa: F401
        except ImportError as exc:
            raise EpisodesDependencyError(
                "writing .parquet needs pyarrow (pip install pyarrow); or write a .csv"
            ) from exc
    return ext


def write_episodes(metrics: Dict[str, Any], path: Union[str, Path]) -> None:
    """One row per episode (:func:`episode_rows`) as CSV (empty cell for NaN, ``inf`` as such) or
    Parquet (pyarrow; NaN kept), e.g. for ``pandas.read_csv`` / ``pandas.read_parquet``."""
    ext = check_episodes_path(path)
    data = episode_rows(metrics)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    if ext == ".parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        pq.write_table(pa.table(data), str(path))
        return
    cols = list(data)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for i in range(len(data["case"])):
            w.writerow([_csv_cell(data[c][i]) for c in cols])


def _csv_cell(x: Any) -> Any:
    if isinstance(x, float):
        return "" if math.isnan(x) else repr(x)
    return x


def table_header() -> str:
    """The header of :func:`format_row`'s table (two Markdown lines): one column per :data:`TABLE_KEYS`."""
    headers = [METRICS[k].header for k in TABLE_KEYS]
    return "| method | " + " | ".join(headers) + " |\n|---|" + "---|" * len(headers)


def format_row(name: str, metrics: Dict[str, Any]) -> str:
    """A paper-style table line: every :data:`TABLE_KEYS` metric with its registry decimals."""
    return f"| {name} | " + " | ".join(METRICS[k].format(metrics[k]) for k in TABLE_KEYS) + " |"


def format_intervals(metrics: Dict[str, Any], keys: Optional[Sequence[str]] = None) -> str:
    """One line of 95% intervals of ``keys`` (default :data:`TABLE_KEYS`), from ``metrics["records"]``
    or from ``<key>_ci`` entries already in ``metrics``: "95% intervals: success [0.989, 1.000], ..."."""
    keys = list(TABLE_KEYS if keys is None else keys)
    cis = {f"{k}_ci": metrics[f"{k}_ci"] for k in keys if f"{k}_ci" in metrics}
    missing = [k for k in keys if f"{k}_ci" not in cis]
    if missing and "records" in metrics:
        cis.update(intervals(metrics, missing))
    parts = [f"{METRICS[k].label} {format_interval(METRICS[k], cis[f'{k}_ci'])}" for k in keys if f"{k}_ci" in cis]
    return "95% intervals: " + ", ".join(parts)


def __getattr__(name: str) -> Any:
    # TABLE_HEADER follows the registry: computed at each access.
    if name == "TABLE_HEADER":
        return table_header()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def write_json(metrics: Dict[str, Any], path: str, full: bool = False) -> None:
    """Write :func:`json_row` (or, with ``full``, every metric, every interval and the records) as JSON."""
    if full:
        data = {k: v for k, v in metrics.items() if k != "records"}
        data.update(intervals(metrics))
        data["records"] = metrics["records"]
    else:
        data = json_row(metrics)
    with open(path, "w") as f:
        json.dump(data, f, indent=2)
        f.write("\n")
