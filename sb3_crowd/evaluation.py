"""The paper's evaluation protocol: any policy with ``predict()`` over fixed reference cases.

``evaluate(policy, env_id, episodes=500)`` runs the policy on reference cases 0..N-1 of a split
(the paper's 500 test scenes by default), all worlds batched in one vector env, each episode to
its end, and returns the paper's metrics:

- ``success_rate``, ``collision_rate``, ``timeout_rate``;
- ``nav_time``: mean simulated time of the successful episodes (s; ``None`` if none succeeded);
- ``discomfort_freq``: share of all steps whose event is discomfort (d_min < 0.2 m on a step that
  is not a collision, success or timeout, as the authors' code counts its ``Danger`` infos;
  their denominator counts a timeout as ``time_limit / dt`` steps, ours counts the steps run);
- ``reward``: mean over episodes of the discounted return ``Σ_t γ^{t·dt·v_pref} r_t``;
- extras: ``min_separation`` (mean over episodes of the smallest d_min), ``danger_min_dist``
  (mean d_min over discomfort steps, the reference code's "min separate distance in danger"),
  ``path_length`` (mean robot path, m), ``episodes``, and per-episode ``records``.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from typing import Any, Dict, List, Optional, Sequence, Union

import numpy as np

from crowd_sim.config import CrowdNavConfig
from crowd_sim.env import CrowdNavVectorEnv
from sb3_crowd.paper import GAMMA

#: The keys of the JSON written by ``sb3-crowd eval`` (one paper-table row).
ROW_KEYS = ("success_rate", "collision_rate", "timeout_rate", "nav_time", "discomfort_freq", "reward", "episodes")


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


def env_config(env: Union[str, CrowdNavConfig, None] = None, **overrides: Any) -> CrowdNavConfig:
    """The config of a registered id (its kwargs applied to the defaults) or a given config."""
    if isinstance(env, CrowdNavConfig):
        return env.replace(**overrides) if overrides else env
    import gymnasium

    import crowd_sim  # noqa: F401  (registers the ids)

    env_id = env or "CrowdNav/CircleCrossing-v0"
    if env_id.startswith("crowd_sim:"):
        env_id = env_id.split(":", 1)[1]
    spec = gymnasium.registry.get(env_id)
    if spec is None or spec.entry_point != "crowd_sim.env:CrowdNavEnv":
        known = sorted(k for k in gymnasium.registry if k.startswith("CrowdNav/"))
        what = "unknown env id" if spec is None else "not a crowd_sim env id"
        raise ValueError(f"{what} {env_id!r}; registered CrowdNav ids: {known}")
    kwargs = dict(gymnasium.registry[env_id].kwargs)
    kwargs.update(overrides)
    return CrowdNavConfig.from_kwargs(**kwargs)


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
    Worlds are run ``batch_size`` at a time. Returns the metrics dict described in the module
    docstring, with ``records`` (a list of :class:`EpisodeRecord` as dicts).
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


def _run_batch(policy, config: CrowdNavConfig, split: str, cases: np.ndarray, gamma: float,
               deterministic: bool, bar) -> List[EpisodeRecord]:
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
        EpisodeRecord(int(cases[i]), str(event[i]), float(end_time[i]), int(steps[i]), float(ret[i]),
                      int(discomfort[i]), float(min_sep[i]), float(path[i]))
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
        pos[ended] = info["final_obs"]["robot"][ended, 0:2]
    return pos


def summarize(records: Sequence[Union[EpisodeRecord, dict]]) -> Dict[str, Any]:
    """The paper's metrics over episode records (see the module docstring)."""
    recs = [r if isinstance(r, EpisodeRecord) else EpisodeRecord(**r) for r in records]
    n = len(recs)
    if n == 0:
        raise ValueError("no episodes to summarize")
    events = np.array([r.event for r in recs])
    success = events == "success"
    total_steps = sum(r.steps for r in recs)
    danger = [r for r in recs if r.discomfort_steps > 0]
    return {
        "success_rate": float(success.mean()),
        "collision_rate": float((events == "collision").mean()),
        "timeout_rate": float((events == "timeout").mean()),
        "nav_time": float(np.mean([r.time for r in recs if r.event == "success"])) if success.any() else None,
        "discomfort_freq": float(sum(r.discomfort_steps for r in recs) / total_steps),
        "reward": float(np.mean([r.discounted_reward for r in recs])),
        "episodes": n,
        "min_separation": float(np.mean([r.min_separation for r in recs if math.isfinite(r.min_separation)]))
        if any(math.isfinite(r.min_separation) for r in recs) else None,
        "danger_episodes": len(danger),
        "path_length": float(np.mean([r.path_length for r in recs])),
        "records": [asdict(r) for r in recs],
    }


def row(metrics: Dict[str, Any]) -> Dict[str, Any]:
    """The JSON row of ``sb3-crowd eval``: exactly :data:`ROW_KEYS`."""
    return {k: metrics[k] for k in ROW_KEYS}


def format_row(name: str, metrics: Dict[str, Any]) -> str:
    """A paper-style table line: success, collision, time, discomfort, reward."""
    t = metrics["nav_time"]
    time_s = f"{t:.2f}" if t is not None else "  n/a"
    return (f"| {name} | {metrics['success_rate']:.2f} | {metrics['collision_rate']:.2f} | {time_s} | "
            f"{metrics['discomfort_freq']:.2f} | {metrics['reward']:.3f} |")


TABLE_HEADER = "| method | success | collision | time (s) | discomfort | reward |\n|---|---|---|---|---|---|"


def write_json(metrics: Dict[str, Any], path: str, full: bool = False) -> None:
    """Write the row (or, with ``full``, every metric and record) as JSON."""
    with open(path, "w") as f:
        json.dump(metrics if full else row(metrics), f, indent=2)
        f.write("\n")
