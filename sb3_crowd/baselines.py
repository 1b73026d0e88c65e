"""The ORCA robot baseline with a Stable-Baselines3-style ``predict``."""

from __future__ import annotations

from typing import Any, Dict, Optional, Tuple

import numpy as np

from crowd_sim.config import CrowdNavConfig
from crowd_sim.fields import HUMAN, ROBOT
from crowd_sim.humans.orca import orca_settings, orca_velocities, preferred_velocities


class ORCAPolicy:
    """The robot runs ORCA itself (docs/settings.md, the ORCA robot baseline).

    It sees every present human (position, velocity, radius from the observation), assumes they
    are reciprocal ORCA agents, and moves toward its goal with a preferred velocity of length at
    most 1 and max speed v_pref: the ORCA human model's functions
    (:func:`crowd_sim.humans.orca.orca_velocities`, :func:`~crowd_sim.humans.orca.preferred_velocities`)
    with the robot as the agent. Every radius, its own and each human's, is enlarged by
    ``orca_radius_margin + safety_space`` (the paper's visible-setting row uses
    ``safety_space=0.1``; imitation demonstrations use 0.15 invisible and 0 visible).

    ``predict(obs)`` takes one observation dict or a batch of them (leading axis) and returns
    ``(velocity, None)``: actions for ``action_type="velocity"`` holonomic environments.

    With static obstacles the robot also avoids the obstacle edges of its observation
    (``obs["obstacles"]`` where ``obs["obstacles_mask"]``), each as a two-sided segment of the
    ORCA kernel, with the config's ``time_horizon_obst``.
    """

    def __init__(self, safety_space: float = 0.0, config: Optional[CrowdNavConfig] = None):
        if not np.isfinite(safety_space) or safety_space < 0:
            raise ValueError(f"safety_space must be a finite number >= 0, got {safety_space!r}")
        self.safety_space = float(safety_space)
        self.config = config or CrowdNavConfig(action_type="velocity")
        if self.config.kinematics != "holonomic":
            raise ValueError("ORCAPolicy drives a holonomic robot (kinematics='holonomic')")

    def predict(
        self,
        observation: Dict[str, np.ndarray],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> Tuple[np.ndarray, None]:
        robot = np.asarray(observation["robot"], dtype=np.float64)
        single = robot.ndim == 1
        robot = robot.reshape(-1, robot.shape[-1])
        humans = np.asarray(observation["humans"], dtype=np.float64).reshape(len(robot), -1, len(HUMAN))
        mask = np.asarray(observation["humans_mask"]).reshape(len(robot), -1) > 0.5
        c = self.config
        n, H = humans.shape[:2]
        # ORCA agent 0 is the robot, agents 1.. the human slots (masked ones are not seen).
        pos = np.concatenate([robot[:, None, ROBOT.pos], humans[..., HUMAN.pos]], axis=1)
        vel = np.concatenate([robot[:, None, ROBOT.vel], humans[..., HUMAN.vel]], axis=1)
        pref = np.zeros_like(pos)
        pref[:, 0] = preferred_velocities(robot[:, ROBOT.pos], robot[:, ROBOT.goal])
        margin = c.orca_radius_margin + self.safety_space
        radii = np.concatenate([robot[:, ROBOT.radius, None], humans[..., HUMAN.radius]], axis=1) + margin
        speeds = np.zeros((n, H + 1))
        speeds[:, 0] = robot[:, ROBOT.v_pref]
        speeds[:, 1:] = c.human_v_pref
        sees = np.zeros((n, H + 1, H + 1), dtype=bool)
        sees[:, 0, 1:] = mask
        settings = orca_settings(c)
        if "obstacles" in observation:
            # The kernel shares one obstacle set per call: rows that see the same edges go together.
            # The observation lists the edges nearest first; in a canonical (sorted) order the same
            # set is the same key at every step, so the kernel's cache of processed obstacles
            # (RVO2's obstacle tree, built in Python) is hit instead of rebuilt for every call.
            edges = np.asarray(observation["obstacles"], dtype=np.float64).reshape(n, -1, 4)
            seen = np.asarray(observation["obstacles_mask"]).reshape(n, -1) > 0.5
            groups: Dict[bytes, list] = {}
            visible = {}
            for i in range(n):
                e = edges[i][seen[i]]
                e = e[np.lexsort(e.T[::-1])]
                visible.setdefault(e.tobytes(), e)
                groups.setdefault(e.tobytes(), []).append(i)
            new = np.empty_like(pos)
            for key, rows in groups.items():
                segments = [e.reshape(2, 2) for e in visible[key]]
                new[rows] = orca_velocities(
                    pos[rows],
                    vel[rows],
                    pref[rows],
                    radii[rows],
                    speeds[rows],
                    sees=sees[rows],
                    obstacles=segments,
                    time_horizon_obst=c.time_horizon_obst,
                    **settings,
                )
        else:
            new = orca_velocities(pos, vel, pref, radii, speeds, sees=sees, **settings)
        action = new[:, 0].astype(np.float32)
        return (action[0] if single else action), None
