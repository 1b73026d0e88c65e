"""ORCA demonstrations and value-regression pretraining (the paper's imitation learning).

:func:`collect_demonstrations` runs the ORCA robot (:class:`~sb3_crowd.baselines.ORCAPolicy`,
with the safety space of docs/settings.md: 0.15 m when the robot is invisible, 0 when visible) on
reference training cases, all worlds batched, and keeps the episodes that end in success or
collision, as the authors' code does. Each state's value target is its discounted return
``Σ_{t≥i} γ^{(t-i)·dt·v_pref} r_t``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Optional

import numpy as np

from crowd_sim.config import CrowdNavConfig
from crowd_sim.env import CrowdNavVectorEnv
from crowd_sim.fields import ROBOT
from crowd_sim.world import action_table, action_velocities
from sb3_crowd.baselines import ORCAPolicy
from sb3_crowd.paper import GAMMA

#: ORCA robot safety space for demonstrations (docs/settings.md): invisible 0.15 m, visible 0.
DEMO_SAFETY_SPACE = {False: 0.15, True: 0.0}


@dataclass
class Demonstrations:
    """Transitions of demonstration episodes (N of them, in episode order).

    ``obs`` and ``next_obs``: dicts of ``[N, ...]`` float32 arrays (``next_obs`` of a final step
    is the terminal observation); ``actions``: ``[N]`` the discrete action nearest to the ORCA
    velocity; ``velocities`` ``[N, 2]``; ``rewards``, ``returns`` ``[N]``; ``dones`` ``[N]``
    (episode ends); ``episodes``: number kept; ``events``: outcome counts of all collected.
    """

    obs: Dict[str, np.ndarray]
    next_obs: Dict[str, np.ndarray]
    actions: np.ndarray
    velocities: np.ndarray
    rewards: np.ndarray
    returns: np.ndarray
    dones: np.ndarray
    episodes: int
    events: Dict[str, int]

    def __len__(self) -> int:
        return len(self.rewards)


def nearest_actions(config: CrowdNavConfig, velocities: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Index of the discrete action whose velocity is nearest to each of ``velocities`` ``[N, 2]``."""
    table = action_table(config)
    vel, _ = action_velocities(config, table[None, :, :], theta[:, None])
    return np.argmin(np.sum((vel - velocities[:, None, :]) ** 2, axis=2), axis=1)


def collect_demonstrations(
    config: CrowdNavConfig,
    episodes: int,
    *,
    safety_space: Optional[float] = None,
    split: str = "train",
    first_case: int = 0,
    gamma: float = GAMMA,
    batch_size: int = 500,
    keep_timeouts: bool = False,
) -> Demonstrations:
    """Run ``episodes`` ORCA-robot episodes on ``split`` cases and return their transitions."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if config.kinematics != "holonomic":
        raise ValueError("ORCA demonstrations need a holonomic robot")
    if safety_space is None:
        safety_space = DEMO_SAFETY_SPACE[config.robot_visible]
    demo_config = config.replace(action_type="velocity", case_split=None)
    policy = ORCAPolicy(safety_space=safety_space, config=demo_config)
    parts = []
    events = {"success": 0, "collision": 0, "timeout": 0}
    start = first_case
    while start < first_case + episodes:
        n = min(batch_size, first_case + episodes - start)
        parts.extend(_run(policy, demo_config, split, np.arange(start, start + n), gamma, events, keep_timeouts))
        start += n
    if not parts:
        raise RuntimeError(f"no demonstration episode ended in success or collision ({events})")
    cat = lambda key: np.concatenate([p[key] for p in parts])  # noqa: E731
    obs = {k: np.concatenate([p["obs"][k] for p in parts]) for k in parts[0]["obs"]}
    next_obs = {k: np.concatenate([p["next_obs"][k] for p in parts]) for k in parts[0]["obs"]}
    velocities = cat("vel")
    actions = nearest_actions(config, velocities, obs["robot"][:, ROBOT.theta].astype(np.float64))
    return Demonstrations(
        obs, next_obs, actions, velocities, cat("reward"), cat("ret"), cat("done"), len(parts), events
    )


def _run(policy, config, split, cases, gamma, events, keep_timeouts):
    n = len(cases)
    venv = CrowdNavVectorEnv(num_envs=n, config=config)
    obs, _ = venv.reset(options={"split": split, "cases": cases})
    traj = [dict(obs=[], next_obs=[], vel=[], reward=[]) for _ in range(n)]
    active = np.ones(n, dtype=bool)
    outcome = [None] * n
    while active.any():
        vel, _ = policy.predict(obs)
        next_obs, reward, terminated, truncated, info = venv.step(vel)
        done = terminated | truncated
        real_next = {k: v.copy() for k, v in next_obs.items()}
        if "_final_obs" in info:
            for k in real_next:
                real_next[k][done] = info["final_obs"][k][done]
        for i in np.flatnonzero(active):
            t = traj[i]
            t["obs"].append({k: v[i] for k, v in obs.items()})
            t["next_obs"].append({k: v[i] for k, v in real_next.items()})
            t["vel"].append(vel[i])
            t["reward"].append(reward[i])
            if done[i]:
                outcome[i] = info["event"][i]
        active &= ~done
        obs = next_obs
    venv.close()
    dt, v_pref = config.time_step, config.robot_v_pref
    discount = gamma ** (dt * v_pref)
    parts = []
    for i in range(n):
        events[outcome[i]] = events.get(outcome[i], 0) + 1
        if outcome[i] == "timeout" and not keep_timeouts:
            continue
        r = np.asarray(traj[i]["reward"], dtype=np.float64)
        ret = np.zeros_like(r)
        acc = 0.0
        for k in range(len(r) - 1, -1, -1):
            acc = r[k] + discount * acc
            ret[k] = acc
        done = np.zeros(len(r), dtype=bool)
        done[-1] = outcome[i] != "timeout"
        parts.append(
            dict(
                obs={k: np.stack([o[k] for o in traj[i]["obs"]]) for k in obs},
                next_obs={k: np.stack([o[k] for o in traj[i]["next_obs"]]) for k in obs},
                vel=np.asarray(traj[i]["vel"], dtype=np.float32),
                reward=r.astype(np.float32),
                ret=ret.astype(np.float32),
                done=done,
            )
        )
    return parts
