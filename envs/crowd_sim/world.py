"""The crowd world as arrays over a batch of worlds, and its step.

Shapes use ``B`` for the number of worlds and ``H`` for ``config.max_humans`` (human slots; absent
humans are padding, ``human_mask`` False). All positions in m, velocities in m/s, world frame.

One :meth:`CrowdWorld.step` does what the authors' ``CrowdSim.step`` does, for every world at once:

1. the robot's action becomes its new velocity (holonomic: the velocity itself; unicycle: rotate
   by the action's rotation, then move at its speed);
2. the step's reward from :func:`step_reward` (timeout, collision, success, discomfort, in that
   order) on the segment-based closest distance d_min between the robot's and every human's
   boundary;
3. every agent moves (humans with the ORCA velocities computed when this state was observed);
4. the humans' next ORCA velocities are computed from the new state
   (:meth:`CrowdWorld.compute_human_velocities`), so the observation can carry the humans' true
   next states (``humans_next``) before the robot chooses its next action.
"""

from __future__ import annotations

from typing import Dict, Optional, Sequence, Tuple

import numpy as np

from crowd_sim.config import CrowdNavConfig
from crowd_sim.orca import orca_velocities
from crowd_sim.scenarios import HumanSpec, robot_start

# Event codes (``info["event"]`` names in EVENT_NAMES); the reward's case order is
# timeout > collision > success > discomfort > none.
EVENT_NONE, EVENT_DISCOMFORT, EVENT_SUCCESS, EVENT_COLLISION, EVENT_TIMEOUT = 0, 1, 2, 3, 4
EVENT_NAMES = ("none", "discomfort", "success", "collision", "timeout")

#: Robot observation layout (``obs["robot"]``).
ROBOT_FIELDS = ("px", "py", "vx", "vy", "radius", "gx", "gy", "v_pref", "theta")
#: Human observation layout (``obs["humans"]`` and ``obs["humans_next"]`` per slot).
HUMAN_FIELDS = ("px", "py", "vx", "vy", "radius")


def action_table(config: CrowdNavConfig) -> np.ndarray:
    """The discrete action set ``[n_actions, 2]`` as (speed in m/s, heading or rotation in rad).

    Index 0 is stop; index ``1 + speed_samples * h + k`` is heading h at speed k (reference order).
    Speeds are ``(e^{k/5} - 1) / (e - 1) * v_pref`` for k = 1..5; headings are 16 evenly spaced
    angles in [0, 2π) for a holonomic robot (world-frame directions), 16 rotations in
    [-π/4, π/4] for a unicycle.
    """
    n_s, n_r = config.speed_samples, config.rotation_samples
    speeds = (np.exp(np.arange(1, n_s + 1) / n_s) - 1.0) / (np.e - 1.0) * config.robot_v_pref
    if config.kinematics == "holonomic":
        rotations = np.linspace(0.0, 2 * np.pi, n_r, endpoint=False)
    else:
        rotations = np.linspace(-np.pi / 4, np.pi / 4, n_r)
    table = np.zeros((1 + n_s * n_r, 2))
    table[1:, 0] = np.tile(speeds, n_r)
    table[1:, 1] = np.repeat(rotations, n_s)
    return table


def action_velocities(config: CrowdNavConfig, table: np.ndarray, theta: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """World-frame velocities ``[..., 2]`` and new headings ``[...]`` of (speed, angle) actions.

    ``table``: ``[..., 2]`` (speed, heading/rotation); ``theta``: the robot's current heading,
    broadcastable to ``table[..., 0]``. Holonomic: heading is the world direction and theta is
    unchanged; unicycle: the robot first turns by the rotation, then moves along its heading.
    """
    speed, angle = table[..., 0], table[..., 1]
    if config.kinematics == "holonomic":
        direction = angle
        new_theta = np.broadcast_to(theta, np.broadcast_shapes(np.shape(theta), speed.shape)).astype(np.float64)
    else:
        new_theta = np.mod(theta + angle, 2 * np.pi)  # the reference code wraps the heading
        direction = new_theta
    vel = np.stack([speed * np.cos(direction), speed * np.sin(direction)], axis=-1)
    return vel, new_theta


def segment_min_distance(rel_pos: np.ndarray, rel_vel: np.ndarray, dt: float) -> np.ndarray:
    """Closest distance to the origin of the segment ``rel_pos -> rel_pos + rel_vel * dt``.

    ``rel_pos``, ``rel_vel``: ``[..., 2]``; returns ``[...]`` (the reference code's
    ``point_to_segment_dist`` with the robot at the origin).
    """
    seg = rel_vel * dt
    seg_sq = np.sum(seg * seg, axis=-1)
    safe = np.where(seg_sq > 0, seg_sq, 1.0)
    u = np.clip(-np.sum(rel_pos * seg, axis=-1) / safe, 0.0, 1.0)
    u = np.where(seg_sq > 0, u, 0.0)
    closest = rel_pos + u[..., None] * seg
    return np.sqrt(np.sum(closest * closest, axis=-1))


def step_reward(
    config: CrowdNavConfig,
    time: np.ndarray,
    robot_pos: np.ndarray,
    robot_vel: np.ndarray,
    robot_goal: np.ndarray,
    robot_radius: np.ndarray,
    human_pos: np.ndarray,
    human_vel: np.ndarray,
    human_radius: np.ndarray,
    human_mask: np.ndarray,
) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The reward of one step, its event code and d_min (SPEC.md "Reward"), for any batch shape.

    Shapes (``...`` is any batch shape, e.g. ``[B]`` worlds or ``[B, 81]`` candidate actions,
    ``H`` human slots): ``time``, ``robot_radius``: ``[...]``; ``robot_pos``, ``robot_vel`` (the
    robot's velocity during the step, i.e. its action), ``robot_goal``: ``[..., 2]``;
    ``human_pos``, ``human_vel`` (the velocity the collision check assumes for the humans),
    ``[..., H, 2]``; ``human_radius``, ``human_mask``: ``[..., H]``.

    Returns ``(reward, event, d_min)``, each ``[...]``; d_min is the smallest boundary distance
    over the step (``inf`` with no human present). The first case that holds wins:
    timeout (``time >= time_limit - 1``: 0), collision (d_min < 0: ``collision_penalty``),
    success (robot within its radius of the goal at the end of the step: ``success_reward``),
    discomfort (d_min < ``discomfort_dist``: ``(d_min - discomfort_dist) * factor * dt``), else 0.
    """
    dt = config.time_step
    rel_pos = human_pos - robot_pos[..., None, :]
    rel_vel = human_vel - robot_vel[..., None, :]
    dist = segment_min_distance(rel_pos, rel_vel, dt) - human_radius - robot_radius[..., None]
    dist = np.where(human_mask, dist, np.inf)
    d_min = dist.min(axis=-1) if dist.shape[-1] else np.full(dist.shape[:-1], np.inf)
    end_pos = robot_pos + robot_vel * dt
    goal_dist = np.sqrt(np.sum((end_pos - robot_goal) ** 2, axis=-1))
    timeout = time >= config.timeout_time
    collision = d_min < 0
    success = goal_dist < robot_radius
    discomfort = d_min < config.discomfort_dist
    event = np.select(
        [timeout, collision, success, discomfort],
        [EVENT_TIMEOUT, EVENT_COLLISION, EVENT_SUCCESS, EVENT_DISCOMFORT],
        EVENT_NONE,
    )
    close = np.where(discomfort, d_min, config.discomfort_dist)  # finite wherever it is used
    penalty = (close - config.discomfort_dist) * config.discomfort_penalty_factor * dt
    reward = np.select(
        [event == EVENT_COLLISION, event == EVENT_SUCCESS, event == EVENT_DISCOMFORT],
        [config.collision_penalty, config.success_reward, penalty],
        0.0,
    )
    return reward, event, d_min


def preferred_velocities(position: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """ORCA preferred velocity ``[..., 2]``: toward the goal, scaled to length 1 when longer."""
    d = goal - position
    norm = np.sqrt(np.sum(d * d, axis=-1, keepdims=True))
    return np.where(norm > 1.0, d / np.where(norm > 0, norm, 1.0), d)


def human_orca_velocities(
    config: CrowdNavConfig,
    robot_pos: np.ndarray,
    robot_vel: np.ndarray,
    robot_radius: np.ndarray,
    robot_mask: np.ndarray,
    human_pos: np.ndarray,
    human_vel: np.ndarray,
    human_goal: np.ndarray,
    human_radius: np.ndarray,
    human_v_pref: np.ndarray,
    human_mask: np.ndarray,
) -> np.ndarray:
    """The humans' next ORCA velocities ``[B, H, 2]`` among ``R`` robots (SPEC.md "ORCA").

    Shapes: ``robot_pos``, ``robot_vel`` ``[B, R, 2]``; ``robot_radius``, ``robot_mask`` (robot
    present) ``[B, R]``; ``human_pos``, ``human_vel``, ``human_goal`` ``[B, H, 2]``;
    ``human_radius``, ``human_v_pref``, ``human_mask`` ``[B, H]``.

    Each present human sees the other present humans and, when ``config.robot_visible``, every
    present robot (with its current velocity); every radius is enlarged by
    ``orca_radius_margin`` + ``human_safety_space`` (as in the reference ORCA policy, a human
    enlarges every agent it sees, robots too); the max speed is the human's v_pref. Padded
    human slots get zero velocity. ORCA's agent order is the robots first, then the human slots.
    """
    c = config
    n, R = robot_pos.shape[:2]
    H = human_pos.shape[1]
    if H == 0:
        return np.zeros((n, 0, 2))
    pos = np.concatenate([robot_pos, human_pos], axis=1)
    vel = np.concatenate([robot_vel, human_vel], axis=1)
    pref = np.zeros_like(pos)
    pref[:, R:] = preferred_velocities(human_pos, human_goal)
    margin = c.orca_radius_margin + c.human_safety_space
    radii = np.concatenate([robot_radius + margin, human_radius + margin], axis=1)
    speeds = np.concatenate([np.zeros((n, R)), np.where(human_mask, human_v_pref, 0.0)], axis=1)
    sees = np.zeros((n, R + H, R + H), dtype=bool)
    sees[:, R:, R:] = human_mask[:, None, :] & human_mask[:, :, None]
    sees[:, R:, R:] &= ~np.eye(H, dtype=bool)
    if c.robot_visible:
        sees[:, R:, :R] = human_mask[:, :, None] & robot_mask[:, None, :]
    new = orca_velocities(pos, vel, pref, radii, speeds, time_horizon=c.orca_time_horizon,
                          dt=c.time_step, neighbor_dist=c.orca_neighbor_dist,
                          max_neighbors=c.orca_max_neighbors, sees=sees)
    return np.where(human_mask[..., None], new[:, R:], 0.0)


class CrowdWorld:
    """``B`` crowd worlds as arrays, stepped together.

    Attributes (all float64 unless said): ``robot_pos``, ``robot_vel``, ``robot_goal`` ``[B, 2]``;
    ``robot_theta``, ``robot_radius``, ``robot_v_pref``, ``time`` ``[B]``; ``human_pos``,
    ``human_vel``, ``human_goal``, ``human_next_vel`` ``[B, H, 2]``; ``human_radius``,
    ``human_v_pref`` ``[B, H]``; ``human_mask`` ``[B, H]`` bool.
    ``human_next_vel`` holds the ORCA velocities the humans will apply at the next step.
    """

    def __init__(self, config: CrowdNavConfig, n_worlds: int = 1):
        if int(n_worlds) < 1:
            raise ValueError(f"n_worlds must be >= 1, got {n_worlds}")
        self.config = config
        self.n_worlds = B = int(n_worlds)
        H = config.max_humans
        self.robot_pos = np.zeros((B, 2))
        self.robot_vel = np.zeros((B, 2))
        self.robot_goal = np.zeros((B, 2))
        self.robot_theta = np.zeros(B)
        self.robot_radius = np.full(B, config.robot_radius)
        self.robot_v_pref = np.full(B, config.robot_v_pref)
        self.time = np.zeros(B)
        self.human_pos = np.zeros((B, H, 2))
        self.human_vel = np.zeros((B, H, 2))
        self.human_goal = np.zeros((B, H, 2))
        self.human_next_vel = np.zeros((B, H, 2))
        self.human_radius = np.full((B, H), config.human_radius)
        self.human_v_pref = np.full((B, H), config.human_v_pref)
        self.human_mask = np.zeros((B, H), dtype=bool)
        self._actions = action_table(config)

    @property
    def action_set(self) -> np.ndarray:
        """The discrete actions ``[n_actions, 2]`` (speed, angle); see :func:`action_table`."""
        return self._actions

    # -- episodes ---------------------------------------------------------------------------
    def reset_worlds(self, worlds: Sequence[int], specs: Sequence[HumanSpec]) -> None:
        """Start new episodes in ``worlds`` with the humans of ``specs`` (robot per SPEC.md)."""
        worlds = np.asarray(worlds, dtype=np.int64).reshape(-1)
        if len(worlds) != len(specs):
            raise ValueError(f"{len(worlds)} worlds but {len(specs)} human specs")
        H = self.config.max_humans
        (sx, sy), (gx, gy) = robot_start(self.config)
        for w, spec in zip(worlds, specs):
            k = spec.n
            if k > H:
                raise ValueError(f"episode has {k} humans but max_humans is {H}")
            self.robot_pos[w] = (sx, sy)
            self.robot_goal[w] = (gx, gy)
            self.robot_vel[w] = 0.0
            self.robot_theta[w] = np.pi / 2
            self.time[w] = 0.0
            self.human_mask[w] = False
            self.human_mask[w, :k] = True
            self.human_pos[w] = 0.0
            self.human_pos[w, :k] = spec.position
            self.human_goal[w] = 0.0
            self.human_goal[w, :k] = spec.goal
            self.human_vel[w] = 0.0
            self.human_radius[w] = self.config.human_radius
            self.human_radius[w, :k] = spec.radius
            self.human_v_pref[w] = self.config.human_v_pref
            self.human_v_pref[w, :k] = spec.v_pref
        self.compute_human_velocities(worlds)

    # -- ORCA for the humans ----------------------------------------------------------------
    def compute_human_velocities(self, worlds: Optional[np.ndarray] = None) -> None:
        """Set ``human_next_vel`` from the current state (ORCA, SPEC.md settings).

        Each human sees the other present humans and, when ``robot_visible``, the robot (with
        its current velocity); every radius is enlarged by ``orca_radius_margin`` (+ the humans'
        safety space); the max speed is the human's v_pref. See :func:`human_orca_velocities`.
        """
        sl = slice(None) if worlds is None else np.asarray(worlds)
        n = np.arange(self.n_worlds)[sl].size
        if n == 0:
            return
        self.human_next_vel[sl] = human_orca_velocities(
            self.config, self.robot_pos[sl][:, None], self.robot_vel[sl][:, None],
            self.robot_radius[sl][:, None], np.ones((n, 1), dtype=bool),
            self.human_pos[sl], self.human_vel[sl], self.human_goal[sl], self.human_radius[sl],
            self.human_v_pref[sl], self.human_mask[sl])

    # -- stepping ---------------------------------------------------------------------------
    def robot_action_velocity(self, actions: np.ndarray, kind: str) -> Tuple[np.ndarray, np.ndarray]:
        """World-frame robot velocities ``[B, 2]`` and headings ``[B]`` for a batch of actions.

        ``kind="discrete"``: ``actions`` are indices ``[B]`` into :attr:`action_set`;
        ``kind="velocity"``: ``[B, 2]``, (vx, vy) for holonomic, (v, rotation) for unicycle.
        """
        if kind == "discrete":
            table = self._actions[np.asarray(actions, dtype=np.int64)]
            return action_velocities(self.config, table, self.robot_theta)
        actions = np.asarray(actions, dtype=np.float64).reshape(self.n_worlds, 2)
        if self.config.kinematics == "holonomic":
            return actions.copy(), self.robot_theta.copy()
        return action_velocities(self.config, actions, self.robot_theta)

    def step(self, robot_vel: np.ndarray, robot_theta: np.ndarray) -> Dict[str, np.ndarray]:
        """Advance every world by one time step with the robot moving at ``robot_vel`` ``[B, 2]``.

        Returns a dict of ``[B]`` arrays: ``reward``, ``event`` (codes, EVENT_NAMES),
        ``min_dist`` (d_min of the step), ``terminated`` (collision or success), ``truncated``
        (timeout), ``time`` (simulated time after the step).
        """
        c = self.config
        check_vel = self.human_vel if c.collision_check == "reference" else self.human_next_vel
        reward, event, d_min = step_reward(
            c, self.time, self.robot_pos, robot_vel, self.robot_goal, self.robot_radius,
            self.human_pos, check_vel, self.human_radius, self.human_mask,
        )
        dt = c.time_step
        self.robot_pos = self.robot_pos + robot_vel * dt
        self.robot_vel = np.array(robot_vel, dtype=np.float64)
        self.robot_theta = np.array(robot_theta, dtype=np.float64)
        self.human_pos = self.human_pos + self.human_next_vel * dt
        self.human_vel = self.human_next_vel.copy()
        self.time = self.time + dt
        self.compute_human_velocities()
        return {
            "reward": reward,
            "event": event,
            "min_dist": d_min,
            "terminated": (event == EVENT_COLLISION) | (event == EVENT_SUCCESS),
            "truncated": event == EVENT_TIMEOUT,
            "time": self.time.copy(),
        }

    # -- observations -----------------------------------------------------------------------
    def humans_next(self, lookahead: str) -> Tuple[np.ndarray, np.ndarray]:
        """Next human positions and velocities ``[B, H, 2]`` for the observation.

        ``"true"``: the simulator's true next states (position + ORCA velocity · dt);
        ``"linear"``: constant-velocity propagation of the current velocities.
        """
        vel = self.human_next_vel if lookahead == "true" else self.human_vel
        pos = self.human_pos + vel * self.config.time_step
        m = self.human_mask[..., None]
        return np.where(m, pos, 0.0), np.where(m, vel, 0.0)

    def observation(self, dtype=np.float32) -> Dict[str, np.ndarray]:
        """The batched observation dict (world frame; padded human slots are zeros)."""
        m = self.human_mask[..., None]
        robot = np.concatenate([
            self.robot_pos, self.robot_vel, self.robot_radius[:, None], self.robot_goal,
            self.robot_v_pref[:, None], self.robot_theta[:, None]], axis=1)
        humans = np.concatenate([self.human_pos, self.human_vel, self.human_radius[..., None]], axis=2)
        humans = np.where(m, humans, 0.0)
        next_pos, next_vel = self.humans_next(self.config.lookahead)
        humans_next = np.concatenate([next_pos, next_vel, np.where(m, self.human_radius[..., None], 0.0)], axis=2)
        return {
            "robot": robot.astype(dtype),
            "humans": humans.astype(dtype),
            "humans_mask": self.human_mask.astype(dtype),
            "humans_next": humans_next.astype(dtype),
        }
