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

The built-in metrics (the env settings they depend on, such as the discomfort distance:
docs/settings.md):
"""

from __future__ import annotations

import json
import keyword
from collections.abc import Sequence as SequenceABC
from dataclasses import asdict, dataclass, fields
from typing import Any, Callable, Dict, Iterator, List, Optional, Sequence, Union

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


class Episodes:
    """The records of a set of episodes as arrays, the input of every :attr:`Metric.compute`.

    One attribute per :class:`EpisodeRecord` field, each ``[episodes]`` in record order:
    ``event`` (str), ``time`` (s), ``steps``, ``discounted_reward``, ``discomfort_steps``,
    ``min_separation`` (m, ``inf`` for an episode that never had a human), ``path_length`` (m),
    ``case``; ``records`` is the list of :class:`EpisodeRecord` itself.
    """

    def __init__(self, records: Sequence[EpisodeRecord]):
        self.records: List[EpisodeRecord] = list(records)
        for f in fields(EpisodeRecord):
            setattr(self, f.name, np.array([getattr(r, f.name) for r in self.records]))

    def __len__(self) -> int:
        return len(self.records)


@dataclass(frozen=True)
class Metric:
    """One entry of the metric registry.

    :param key: the name in every output (JSON, CSV, ``val/<key>``).
    :param compute: ``compute(episodes: Episodes) -> value`` (a float, an int, or ``None`` when it
        is undefined, e.g. ``nav_time`` without a success).
    :param label: short name in tables and prints ("success", "time").
    :param doc: what it measures, with its unit.
    :param unit: appended to the table header, "time (s)".
    :param better: ``"higher"``, ``"lower"`` or ``None`` (a count, not a score).
    :param digits: decimals in tables and prints.
    :param rate: a share in [0, 1] (of episodes or steps).
    :param row: in the JSON row of ``sb3-crowd eval``; with ``better`` set, also in ``reproduce``'s
        results (:data:`RESULT_KEYS`).
    :param validation: in each validation point (``validation.jsonl``).
    :param headline: logged as ``val/<key>`` during training, plotted as a training curve and
        printed in one-line summaries; implies ``validation``.
    :param paper_column: a column of the paper-style tables (``sb3-crowd eval``'s table line,
        ``reproduce``'s tables and bar plots).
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


#: The keys of the JSON written by ``sb3-crowd eval`` (one paper-table row).
ROW_KEYS = MetricKeys("ROW_KEYS", lambda m: m.row)
#: The row's scores (without the episode count): ``reproduce``'s results and the benchmarks' rows.
RESULT_KEYS = MetricKeys("RESULT_KEYS", lambda m: m.row and m.better is not None)
#: The metrics of each validation point.
VALIDATION_KEYS = MetricKeys("VALIDATION_KEYS", lambda m: m.validation)
#: The metrics logged during training, plotted as curves and printed in one-line summaries.
HEADLINE_KEYS = MetricKeys("HEADLINE_KEYS", lambda m: m.headline)
#: The columns of the paper-style tables.
TABLE_KEYS = MetricKeys("TABLE_KEYS", lambda m: m.paper_column)


def _share(event: str) -> Callable[[Episodes], float]:
    return lambda ep: float((ep.event == event).mean())


def _nav_time(ep: Episodes) -> Optional[float]:
    success = ep.event == "success"
    return float(np.mean(ep.time[success])) if success.any() else None


def _discomfort_freq(ep: Episodes) -> float:
    # Python ints: the exact step counts, one division.
    return float(int(ep.discomfort_steps.sum()) / int(ep.steps.sum()))


def _min_separation(ep: Episodes) -> Optional[float]:
    finite = np.isfinite(ep.min_separation)
    return float(np.mean(ep.min_separation[finite])) if finite.any() else None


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
        paper_column=True,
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
    ),
    Metric("episodes", len, "episodes", "number of episodes", better=None, digits=0, row=True),
    Metric(
        "min_separation",
        _min_separation,
        "min separation",
        "mean over episodes of the smallest d_min (m; episodes without humans left out)",
        unit="m",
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
        "mean robot path (m)",
        unit="m",
        better="lower",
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
    """
    if int(episodes) < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if not hasattr(policy, "predict"):
        raise TypeError(f"policy must have a predict(obs) method, got {type(policy).__name__}")
    config = env_config(env, **env_overrides)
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
    while active.any():
        actions = _predict_active(policy, obs, active, deterministic)
        before = venv.world.robot_pos.copy()
        obs, reward, terminated, truncated, info = venv.step(actions)
        moved = np.linalg.norm(_end_positions(venv, info, before) - before, axis=1)
        a = active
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
        )
        for i in range(n)
    ]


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


def summarize(records: Sequence[Union[EpisodeRecord, dict]]) -> Dict[str, Any]:
    """Every metric of :data:`METRICS` over episode records, in registry order, then ``records``."""
    recs = [r if isinstance(r, EpisodeRecord) else EpisodeRecord(**r) for r in records]
    if not recs:
        raise ValueError("no episodes to summarize")
    episodes = Episodes(recs)
    out: Dict[str, Any] = {key: metric.compute(episodes) for key, metric in METRICS.items()}
    out["records"] = [asdict(r) for r in recs]
    return out


def row(metrics: Dict[str, Any]) -> Dict[str, Any]:
    """The JSON row of ``sb3-crowd eval``: exactly :data:`ROW_KEYS`."""
    return {k: metrics[k] for k in ROW_KEYS}


def table_header() -> str:
    """The header of :func:`format_row`'s table (two Markdown lines): one column per :data:`TABLE_KEYS`."""
    headers = [METRICS[k].header for k in TABLE_KEYS]
    return "| method | " + " | ".join(headers) + " |\n|---|" + "---|" * len(headers)


def format_row(name: str, metrics: Dict[str, Any]) -> str:
    """A paper-style table line: every :data:`TABLE_KEYS` metric with its registry decimals."""
    return f"| {name} | " + " | ".join(METRICS[k].format(metrics[k]) for k in TABLE_KEYS) + " |"


def __getattr__(name: str) -> Any:
    # TABLE_HEADER follows the registry: computed at each access.
    if name == "TABLE_HEADER":
        return table_header()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def write_json(metrics: Dict[str, Any], path: str, full: bool = False) -> None:
    """Write the row (or, with ``full``, every metric and record) as JSON."""
    with open(path, "w") as f:
        json.dump(metrics if full else row(metrics), f, indent=2)
        f.write("\n")
