"""The crowd world as arrays over a batch of worlds, and its step.

Shapes use ``B`` for the number of worlds and ``H`` for ``config.max_humans`` (human slots; absent
humans are padding, ``human_mask`` False). All positions in m, velocities in m/s, world frame.

One :meth:`CrowdWorld.step` does what the authors' ``CrowdSim.step`` does, for every world at once:

1. the robot's action becomes its new velocity (holonomic: the velocity itself; unicycle: rotate
   by the action's rotation, then move at its speed);
2. the step's reward from :func:`step_reward` (timeout, collision, success, discomfort, in that
   order) on the segment-based closest distance d_min between the robot's and every human's
   boundary; with static obstacles (``config.obstacles``), the robot's disc touching one during
   the step is a collision too (:func:`apply_obstacle_collisions`);
3. every agent moves (humans with the velocities their model gave when this state was observed);
4. the humans' next velocities are computed from the new state by the config's human model
   (:mod:`crowd_sim.humans`, ORCA by default; :meth:`CrowdWorld.compute_human_velocities`), so
   the observation can carry the humans' true next states (``humans_next``) before the robot
   chooses its next action.

The multi-robot world (:class:`crowd_sim.multi_agent.MultiRobotWorld`) runs the same step on its
own arrays through the functions here: :func:`actions_to_velocities`, :func:`step_outcome`,
:func:`next_human_velocities`, :func:`move_humans`, :func:`robot_vectors` and
:func:`observation_dict`.
"""

from __future__ import annotations

from sys import getrefcount
from typing import Dict, Optional, Sequence, Tuple
from weakref import getweakrefcount

import numpy as np
from numba import njit

from crowd_sim.config import CrowdNavConfig
from crowd_sim.fields import HUMAN, HUMAN_FIELDS, ROBOT, ROBOT_FIELDS, Layout
from crowd_sim.humans import HumanModel, make_human_model
from crowd_sim.humans.orca import (
    ORCAHumans,
    _human_orca_kernel,
    human_orca_settings,
    preferred_velocities,  # noqa: F401  (imported from here by tests/benchmarks)
)
from crowd_sim.obstacles import as_polygons, obstacle_segments, swept_disc_hits, swept_disc_overlaps, visible_segments
from crowd_sim.scenarios import HumanSpec, robot_start

# Event codes (``info["event"]`` names in EVENT_NAMES); the reward's case order is
# timeout > collision > success > discomfort > none.
EVENT_NONE, EVENT_DISCOMFORT, EVENT_SUCCESS, EVENT_COLLISION, EVENT_TIMEOUT = 0, 1, 2, 3, 4
EVENT_NAMES = ("none", "discomfort", "success", "collision", "timeout")
# What a collision was with (``info["collision_with"]`` names in COLLISION_WITH_NAMES).
COLLIDED_NONE, COLLIDED_HUMAN, COLLIDED_OBSTACLE = 0, 1, 2
COLLISION_WITH_NAMES = ("", "human", "obstacle")

__all__ = [
    "CrowdWorld",
    "EVENT_NAMES",
    "ROBOT_FIELDS",
    "HUMAN_FIELDS",
    "action_table",
    "action_velocities",
    "actions_to_velocities",
    "segment_min_distance",
    "step_reward",
    "step_outcome",
    "apply_obstacle_collisions",
    "COLLISION_WITH_NAMES",
    "collision_check_velocities",
    "next_human_velocities",
    "move_humans",
    "pack",
    "robot_vectors",
    "lookahead_velocities",
    "observation_dict",
]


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
    """The reward of one step, its event code and d_min (docs/settings.md, Reward), for any batch shape.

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


def actions_to_velocities(
    config: CrowdNavConfig, table: np.ndarray, actions: np.ndarray, theta: np.ndarray, kind: str
) -> Tuple[np.ndarray, np.ndarray]:
    """World-frame velocities ``[N, 2]`` (m/s) and headings ``[N]`` (rad) of ``N`` robots' actions.

    ``kind="discrete"``: ``actions`` are indices ``[N]`` into ``table`` (:func:`action_table`);
    ``kind="velocity"``: ``[N, 2]``, (vx, vy) for holonomic, (v, rotation) for unicycle.
    ``theta``: the robots' current headings ``[N]``.
    """
    if kind == "discrete":
        return action_velocities(config, table[np.asarray(actions, dtype=np.int64)], theta)
    actions = np.asarray(actions, dtype=np.float64).reshape(len(theta), 2)
    if config.kinematics == "holonomic":
        return actions.copy(), theta.copy()
    return action_velocities(config, actions, theta)


def step_outcome(
    config: CrowdNavConfig,
    time: np.ndarray,
    robot_pos: np.ndarray,
    robot_vel: np.ndarray,
    robot_goal: np.ndarray,
    robot_radius: np.ndarray,
    other_pos: np.ndarray,
    other_vel: np.ndarray,
    other_radius: np.ndarray,
    other_mask: np.ndarray,
    active: Optional[np.ndarray] = None,
) -> Dict[str, np.ndarray]:
    """The outcome of one step of ``N`` robots, each among its ``K`` others (:func:`step_reward`).

    ``time``, ``robot_radius`` ``[N]``; ``robot_pos``, ``robot_vel`` (during the step),
    ``robot_goal`` ``[N, 2]``; ``other_*``: the others each robot can collide with,
    ``[N, K, 2]`` / ``[N, K]``. ``active`` ``[N]`` bool (optional): robots not in the episode
    any more get reward 0, event none, d_min inf and neither flag.

    Returns ``[N]`` arrays ``reward``, ``event``, ``min_dist``, ``terminated`` (collision or
    success) and ``truncated`` (timeout).
    """
    reward, event, d_min = step_reward(
        config, time, robot_pos, robot_vel, robot_goal, robot_radius, other_pos, other_vel, other_radius, other_mask
    )
    if active is not None:
        reward = np.where(active, reward, 0.0)
        event = np.where(active, event, EVENT_NONE)
        d_min = np.where(active, d_min, np.inf)
    return {
        "reward": reward,
        "event": event,
        "min_dist": d_min,
        "terminated": (event == EVENT_COLLISION) | (event == EVENT_SUCCESS),
        "truncated": event == EVENT_TIMEOUT,
    }


def shape_reward(
    config: CrowdNavConfig,
    result: Dict[str, np.ndarray],
    robot_pos: np.ndarray,
    robot_next_pos: np.ndarray,
    robot_goal: np.ndarray,
) -> Dict[str, np.ndarray]:
    """The training reward of a step from its paper reward, in place; returns ``result``.

    ``result["paper_reward"]`` always keeps the paper's reward (what every evaluation reports).
    ``result["reward"]`` is the paper's with the config's training options (both off by
    default, so that it equals the paper's):

    - ``terminal_reward_scale`` multiplies the reward of a success or a collision;
    - ``progress_reward_factor`` w adds the potential-based progress term (Ng et al., 1999)
      w · (γ Φ(s') − Φ(s)) with Φ = −(distance from the robot to its goal) and
      γ = ``progress_discount``: with γ the learner's per-step discount it leaves the optimal
      policy unchanged; with γ = 1 it sums to w · (Φ(end) − Φ(start)) over an episode.

    Shapes: ``robot_pos``, ``robot_next_pos`` (before and after the step), ``robot_goal``
    ``[N, 2]``; ``result`` holds ``[N]`` arrays with ``reward`` and ``event``.
    """
    paper = result["reward"]
    result["paper_reward"] = paper
    scale, w = config.terminal_reward_scale, config.progress_reward_factor
    if scale == 1.0 and w == 0.0:
        return result
    ends = (result["event"] == EVENT_SUCCESS) | (result["event"] == EVENT_COLLISION)
    reward = np.where(ends, paper * scale, paper)
    if w != 0.0:
        before = np.sqrt(np.sum((robot_pos - robot_goal) ** 2, axis=-1))
        after = np.sqrt(np.sum((robot_next_pos - robot_goal) ** 2, axis=-1))
        reward = reward + w * (before - config.progress_discount * after)
    result["reward"] = reward
    return result


def apply_obstacle_collisions(config: CrowdNavConfig, result: Dict[str, np.ndarray], hit: np.ndarray) -> None:
    """Make the steps whose robot hit an obstacle (``hit`` ``[N]`` bool) collisions, in place.

    A step that is already a timeout or a collision with a human stays so (the reward's case
    order); any other becomes a collision (``collision_penalty``, terminated). Sets
    ``result["collision_with"]`` ``[N]`` (codes of :data:`COLLISION_WITH_NAMES`: human,
    obstacle, or none for a step that is no collision).
    """
    human = result["event"] == EVENT_COLLISION
    obstacle = hit & ~human & (result["event"] != EVENT_TIMEOUT)
    result["event"] = np.where(obstacle, EVENT_COLLISION, result["event"])
    result["reward"] = np.where(obstacle, config.collision_penalty, result["reward"])
    result["terminated"] = result["terminated"] | obstacle
    result["collision_with"] = np.select([human, obstacle], [COLLIDED_HUMAN, COLLIDED_OBSTACLE], COLLIDED_NONE)


def collision_check_velocities(config: CrowdNavConfig, human_vel: np.ndarray, human_next_vel: np.ndarray) -> np.ndarray:
    """The human velocities the step's collision check assumes (``config.collision_check``).

    ``"reference"``: their velocities from before the step (the authors' code); ``"exact"``: the
    ones they move with during it.
    """
    return human_vel if config.collision_check == "reference" else human_next_vel


def observed_action_outcomes(
    config: CrowdNavConfig, obs: Dict[str, np.ndarray], vel: np.ndarray
) -> Tuple[np.ndarray, np.ndarray]:
    """R(s, a) and the event code ``[b, A]`` of every candidate action, from what the robot observes.

    ``obs``: a batch of observations (numpy): ``robot`` ``[b, 9]``, ``humans`` and ``humans_next``
    ``[b, H, 5]``, ``humans_mask`` ``[b, H]``, and with obstacles ``obstacles`` ``[b, S, 4]`` and
    ``obstacles_mask`` ``[b, S]``; ``vel``: each action's velocity ``[b, A, 2]``. The simulator's
    own rule and ``config``'s settings (:func:`step_reward`, the collision check of
    ``config.collision_check``, and the robot's disc swept along the step against the observed
    edges, :func:`apply_obstacle_collisions`), at time 0. The one definition that the value
    policies' lookahead and the collision shield (:mod:`sb3_crowd.shield`) both read.
    """

    def f64(x) -> np.ndarray:
        return np.asarray(x, dtype=np.float64)

    robot, humans = f64(obs["robot"]), f64(obs["humans"])
    mask = np.asarray(obs["humans_mask"]) > 0.5
    check_vel = f64(obs["humans_next"] if config.collision_check == "exact" else obs["humans"])[..., HUMAN.vel]
    v = f64(vel)
    reward, event, _ = step_reward(
        config,
        np.zeros(v.shape[:2]),
        robot[:, None, ROBOT.pos],
        v,
        robot[:, None, ROBOT.goal],
        robot[:, None, ROBOT.radius],
        humans[:, None, :, HUMAN.pos],
        check_vel[:, None],
        humans[:, None, :, HUMAN.radius],
        mask[:, None],
    )
    if "obstacles" in obs:
        start = robot[:, None, ROBOT.pos]  # [b, 1, 2]
        hit = swept_disc_hits(
            start,
            start + v * config.time_step,  # [b, A, 2]
            robot[:, None, ROBOT.radius],
            f64(obs["obstacles"])[:, None],  # [b, 1, S, 4]
            np.asarray(obs["obstacles_mask"])[:, None] > 0.5,
        )
        result = {"reward": reward, "event": event, "terminated": np.zeros(event.shape, dtype=bool)}
        apply_obstacle_collisions(config, result, hit)
        reward, event = result["reward"], result["event"]
    return reward, event


def safe_actions(config: CrowdNavConfig, obs: Dict[str, np.ndarray]) -> np.ndarray:
    """``[b, n_actions]`` bool: True where a discrete action's step does not collide, by
    :func:`observed_action_outcomes` on a batch of observations; a row where every action
    collides is all True (nothing to choose between). sb3-contrib's ``action_masks`` convention:
    the envs' ``action_masks()`` (``MaskablePPO``) and the collision shield
    (:mod:`sb3_crowd.shield`) read it."""
    if config.action_type != "discrete":
        raise ValueError(f"the collision mask is over discrete actions; the env has {config.action_type} actions")
    robot = np.asarray(obs["robot"], dtype=np.float64)
    vel, _ = action_velocities(config, action_table(config)[None], robot[:, ROBOT.theta, None])  # [b, A, 2]
    _, event = observed_action_outcomes(config, obs, vel)
    safe = event != EVENT_COLLISION
    safe[~safe.any(axis=1)] = True
    return safe


def move_humans(
    config: CrowdNavConfig, human_pos: np.ndarray, human_next_vel: np.ndarray
) -> Tuple[np.ndarray, np.ndarray]:
    """The humans' positions and velocities after one step at ``human_next_vel`` (new arrays)."""
    return human_pos + human_next_vel * config.time_step, human_next_vel.copy()


def next_human_velocities(
    model: HumanModel,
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
    """The humans' next velocities ``[B, H, 2]`` from ``model`` (:meth:`HumanModel.velocities`).

    Shapes as there: robots ``[B, R, ...]``, humans ``[B, H, ...]``. Checks the model's result
    (shape, finite) and zeroes the padded slots; returns a new float64 array.
    """
    out = np.asarray(
        model.velocities(
            config,
            robot_pos,
            robot_vel,
            robot_radius,
            robot_mask,
            human_pos,
            human_vel,
            human_goal,
            human_radius,
            human_v_pref,
            human_mask,
        ),
        dtype=np.float64,
    )
    if out.shape != human_pos.shape:
        raise ValueError(
            f"human model {model.name!r} returned velocities of shape {out.shape}, expected {human_pos.shape}"
        )
    if not np.isfinite(out).all():
        raise ValueError(f"human model {model.name!r} returned non-finite velocities")
    return np.where(human_mask[..., None], out, 0.0)


def pack(layout: Layout, **values: np.ndarray) -> np.ndarray:
    """Vectors of ``layout`` ``[..., len(layout)]`` (float64) from one array per field or group.

    A field takes ``[...]``, a group ``[..., size]`` (e.g. ``pack(HUMAN, pos=p, vel=v,
    radius=r)``); every field must be given exactly once, so a new field of
    :mod:`crowd_sim.fields` fails here until its value is supplied.
    """
    first_name, first = next(iter(values.items()))
    lead = np.shape(first)[:-1] if first_name in layout.groups else np.shape(first)
    out = np.empty(tuple(lead) + (len(layout),))
    filled = np.zeros(len(layout), dtype=np.int64)
    for name, value in values.items():
        index = getattr(layout, name)
        out[..., index] = value
        filled[index] += 1
    if (filled != 1).any():
        missing = [f for f, k in zip(layout.fields, filled) if k == 0]
        twice = [f for f, k in zip(layout.fields, filled) if k > 1]
        raise ValueError(f"pack({layout!r}): fields missing {missing}, given twice {twice}")
    return out


def robot_vectors(world) -> np.ndarray:
    """The robots' observation vectors ``[N, len(ROBOT)]`` (float64, :data:`~crowd_sim.fields.ROBOT`).

    ``world``: anything with the arrays ``robot_pos``, ``robot_vel``, ``robot_goal`` ``[N, 2]`` and
    ``robot_radius``, ``robot_v_pref``, ``robot_theta`` ``[N]`` (a :class:`CrowdWorld`: ``N = B``
    worlds; a multi-robot world: ``N = R`` robots).
    """
    return pack(
        ROBOT,
        pos=world.robot_pos,
        vel=world.robot_vel,
        radius=world.robot_radius,
        goal=world.robot_goal,
        v_pref=world.robot_v_pref,
        theta=world.robot_theta,
    )


def lookahead_velocities(lookahead: str, human_vel: np.ndarray, human_next_vel: np.ndarray) -> np.ndarray:
    """The human velocities ``humans_next`` assumes: ``"true"`` the model's next ones, ``"linear"``
    the current ones (constant-velocity propagation)."""
    return human_next_vel if lookahead == "true" else human_vel


def observation_dict(
    config: CrowdNavConfig,
    robot: np.ndarray,
    other_pos: np.ndarray,
    other_vel: np.ndarray,
    other_radius: np.ndarray,
    other_mask: np.ndarray,
    next_vel: np.ndarray,
    dtype=np.float32,
) -> Dict[str, np.ndarray]:
    """The observation dict of ``N`` robots (world frame), with ``K`` slots each.

    ``robot``: ``[N, len(ROBOT)]`` (:func:`robot_vectors`);
    ``other_pos``, ``other_vel`` ``[N, K, 2]``, ``other_radius``, ``other_mask`` ``[N, K]``: what
    each robot sees in its slots; ``next_vel`` ``[N, K, 2]``: the velocities ``humans_next``
    assumes for the next step (its positions are ``other_pos + next_vel * dt``). Masked slots
    are zeros.
    """
    m = other_mask[..., None]
    humans = np.where(m, pack(HUMAN, pos=other_pos, vel=other_vel, radius=other_radius), 0.0)
    humans_next = np.where(
        m, pack(HUMAN, pos=other_pos + next_vel * config.time_step, vel=next_vel, radius=other_radius), 0.0
    )
    return {
        "robot": robot.astype(dtype),
        "humans": humans.astype(dtype),
        "humans_mask": other_mask.astype(dtype),
        "humans_next": humans_next.astype(dtype),
    }


# -- the compiled step ------------------------------------------------------------------------
# One numba call per step does what the numpy functions above do, in the same floating-point
# operations and order, so its results are bit for bit theirs (tests/test_world_fast.py checks
# it on random states). CrowdWorld uses it when its humans are the built-in ORCA model and there
# are no obstacles; every other world runs the numpy functions.
# Slots of the packed scalar settings (``_step_settings``): the reward's and the collision
# check's, then (for the compiled step) the ORCA humans' scalars of human_orca_settings.
_P_DT, _P_TIMEOUT, _P_DISCOMFORT, _P_FACTOR, _P_COLLISION, _P_SUCCESS, _P_EXACT = range(7)
_P_VISIBLE, _P_MARGIN, _P_HORIZON, _P_ORCA_DT, _P_NEIGHBOR_DIST, _P_MAX_NEIGHBORS, _P_HORIZON_OBST = range(7, 14)
_P_LINEAR = 14  # 1.0 for ``lookahead="linear"`` (the observation's humans_next)
_N_SETTINGS = 15
# Rows of the compiled step's result buffers (float64, int64 and bool).
_F_REWARD, _F_DMIN, _F_TIME = range(3)
_I_EVENT, _I_COLLISION_WITH = range(2)
_B_TERMINATED, _B_TRUNCATED = range(2)


def _step_settings(config: CrowdNavConfig, orca: Optional[tuple] = None) -> np.ndarray:
    """The reward's and the collision check's settings, packed for the kernels; with ``orca``
    (:func:`crowd_sim.humans.orca.human_orca_settings` of a world without obstacles) also the
    ORCA humans' scalars, for :func:`_step_kernel`."""
    p = np.zeros(_N_SETTINGS)
    p[_P_DT] = config.time_step
    p[_P_TIMEOUT] = config.timeout_time
    p[_P_DISCOMFORT] = config.discomfort_dist
    p[_P_FACTOR] = config.discomfort_penalty_factor
    p[_P_COLLISION] = config.collision_penalty
    p[_P_SUCCESS] = config.success_reward
    p[_P_EXACT] = 1.0 if config.collision_check == "exact" else 0.0
    p[_P_LINEAR] = 1.0 if config.lookahead == "linear" else 0.0
    if orca is not None:
        visible, margin, horizon, dt, neighbor_dist, max_neighbors, n_obst, horizon_obst = orca[:8]
        if n_obst:
            raise ValueError("the compiled step serves worlds without obstacles")
        p[_P_VISIBLE] = 1.0 if visible else 0.0
        p[_P_MARGIN] = margin
        p[_P_HORIZON] = horizon
        p[_P_ORCA_DT] = dt
        p[_P_NEIGHBOR_DIST] = neighbor_dist
        p[_P_MAX_NEIGHBORS] = max_neighbors  # a small int: exact as a float
        p[_P_HORIZON_OBST] = horizon_obst
    return p


@njit(cache=True, error_model="numpy")
def swept_gap(px, py, sx, sy):
    """Distance from the origin to the segment from (px, py) to (px + sx, py + sy): the closest a
    human at (px, py) relative to the robot comes over a step whose relative displacement is
    (sx, sy) (``step_reward``'s collision check, before the radii are subtracted)."""
    seg_sq = sx * sx + sy * sy
    if seg_sq > 0:
        u = -(px * sx + py * sy) / seg_sq
        if u < 0.0:
            u = 0.0
        elif u > 1.0:
            u = 1.0
    else:
        u = 0.0
    cx = px + u * sx
    cy = py + u * sy
    return np.sqrt(cx * cx + cy * cy)


@njit(cache=True, error_model="numpy")
def step_event(timed_out, dmin, goal_dist, robot_radius, prm):
    """``(event, reward)`` of one robot's step (``step_reward``'s rule, in its order): timeout,
    collision (``dmin`` < 0), success (within its radius of the goal), discomfort (``dmin`` below
    the discomfort distance, penalised in proportion), else nothing. ``prm``:
    :func:`_step_settings`'s array."""
    if timed_out:
        return EVENT_TIMEOUT, 0.0
    if dmin < 0:
        return EVENT_COLLISION, prm[_P_COLLISION]
    if goal_dist < robot_radius:
        return EVENT_SUCCESS, prm[_P_SUCCESS]
    if dmin < prm[_P_DISCOMFORT]:
        return EVENT_DISCOMFORT, (dmin - prm[_P_DISCOMFORT]) * prm[_P_FACTOR] * prm[_P_DT]
    return EVENT_NONE, 0.0


@njit(cache=True, error_model="numpy")
def _reward_kernel(
    prm, time, robot_pos, robot_vel, robot_goal, robot_radius, human_pos, check_vel, human_radius, human_mask, out
):
    """:func:`step_reward` of ``N`` robots among ``H`` slots, flat shapes (``[N, 2]``, ``[N, H, 2]``),
    written to ``out``: ``reward`` (float64), ``event`` (int64), ``d_min`` (float64) ``[N]``."""
    reward, event, d_min = out
    dt = prm[_P_DT]
    N = robot_pos.shape[0]
    H = human_pos.shape[1]
    for b in range(N):
        rx = robot_pos[b, 0]
        ry = robot_pos[b, 1]
        vx = robot_vel[b, 0]
        vy = robot_vel[b, 1]
        rr = robot_radius[b]
        dmin = np.inf
        for h in range(H):
            if not human_mask[b, h]:
                continue
            gap = swept_gap(
                human_pos[b, h, 0] - rx,
                human_pos[b, h, 1] - ry,
                (check_vel[b, h, 0] - vx) * dt,
                (check_vel[b, h, 1] - vy) * dt,
            )
            d = gap - human_radius[b, h] - rr
            if d < dmin or d != d:
                dmin = d
        ex = rx + vx * dt - robot_goal[b, 0]
        ey = ry + vy * dt - robot_goal[b, 1]
        goal_dist = np.sqrt(ex * ex + ey * ey)
        e, r = step_event(time[b] >= prm[_P_TIMEOUT], dmin, goal_dist, rr, prm)
        reward[b] = r
        event[b] = e
        d_min[b] = dmin


@njit(cache=True, inline="always", error_model="numpy")
def _view2(a, n0, n1):
    """The start of the contiguous 1-d array ``a`` as a C-ordered ``[n0, n1]`` view, unchecked (for
    slices of a scratch buffer: numba's reshape costs as much as allocating the array)."""
    s = a.itemsize
    return np.lib.stride_tricks.as_strided(a, shape=(n0, n1), strides=(n1 * s, s))


@njit(cache=True, inline="always", error_model="numpy")
def _view3(a, n0, n1, n2):
    """:func:`_view2` as a C-ordered ``[n0, n1, n2]`` view."""
    s = a.itemsize
    return np.lib.stride_tricks.as_strided(a, shape=(n0, n1, n2), strides=(n1 * n2 * s, n2 * s, s))


# The ORCA kernel's obstacle arrays for a world without obstacles (crowd_sim.humans.orca's
# _NO_OBSTACLES): compile-time constants of _step_kernel and _reset_kernel, never written.
_NO_OB_POINT = np.zeros((1, 2))
_NO_OB_DIRECTION = np.zeros((1, 2))
_NO_OB_NEXT = np.zeros(1, dtype=np.int64)
_NO_OB_PREV = np.zeros(1, dtype=np.int64)
_NO_OB_CONVEX = np.zeros(1, dtype=np.uint8)
_NO_OB_TREE_OBST = np.zeros(1, dtype=np.int64)
_NO_OB_TREE_LEFT = np.full(1, -1, dtype=np.int64)
_NO_OB_TREE_RIGHT = np.full(1, -1, dtype=np.int64)


@njit(cache=True, error_model="numpy")
def _step_kernel(
    prm,
    time,
    robot_pos,
    robot_vel,
    robot_goal,
    robot_radius,
    human_pos,
    human_vel,
    human_next_vel,
    human_goal,
    human_radius,
    human_v_pref,
    human_mask,
    res_f,
    res_i,
    res_b,
    new_time,
    new_robot_pos,
    new_robot_vel,
    new_human_pos,
    new_human_vel,
    work,
):
    """:meth:`CrowdWorld.step` after the robots' velocities: the outcome, the move, and the humans'
    next ORCA velocities (settings in ``prm``, :func:`_step_settings`; no obstacles), written to
    ``human_next_vel`` in place.

    Everything goes to arrays the caller allocated (returning arrays from a compiled function
    costs more than the step itself for one world): the results to the rows of ``res_f``
    (float64 ``[3, B]``: reward, d_min, time), ``res_i`` (int64 ``[2, B]``: event,
    collision_with) and ``res_b`` (bool ``[2, B]``: terminated, truncated), the new state to
    ``new_*``. Returns whether every new velocity is finite (if not, ``human_next_vel`` is left
    as it was). ``work``: None (scratch arrays allocated per call), or a float64 buffer of at
    least :func:`_step_work_len` that holds them."""
    B = robot_pos.shape[0]
    H = human_pos.shape[1]
    dt = prm[_P_DT]
    reward = res_f[_F_REWARD]
    d_min = res_f[_F_DMIN]
    event = res_i[_I_EVENT]
    check = human_next_vel if prm[_P_EXACT] != 0.0 else human_vel
    _reward_kernel(
        prm,
        time,
        robot_pos,
        robot_vel,
        robot_goal,
        robot_radius,
        human_pos,
        check,
        human_radius,
        human_mask,
        (reward, event, d_min),
    )
    for b in range(B):
        e = event[b]
        res_b[_B_TERMINATED, b] = e == EVENT_COLLISION or e == EVENT_SUCCESS
        res_b[_B_TRUNCATED, b] = e == EVENT_TIMEOUT
        res_i[_I_COLLISION_WITH, b] = COLLIDED_HUMAN if e == EVENT_COLLISION else COLLIDED_NONE
        new_time[b] = time[b] + dt
        res_f[_F_TIME, b] = new_time[b]
        for k in range(2):
            new_robot_pos[b, k] = robot_pos[b, k] + robot_vel[b, k] * dt
            new_robot_vel[b, k] = robot_vel[b, k]
        for h in range(H):
            for k in range(2):
                v = human_next_vel[b, h, k]
                new_human_pos[b, h, k] = human_pos[b, h, k] + v * dt
                new_human_vel[b, h, k] = v
    # The humans' model sees one robot per world: [B, 1, ...] copies (any input layout works).
    if work is None:
        rp = np.empty((B, 1, 2))
        rv = np.empty((B, 1, 2))
        rr = np.empty((B, 1))
        new_next_vel = np.empty((B, H, 2))
        robot_mask = np.ones((B, 1), dtype=np.bool_)
        rows = np.arange(B)
    else:
        # The same arrays as consecutive slices of ``work`` (_step_work_len's layout).
        rp = _view3(work[: 2 * B], B, 1, 2)
        rv = _view3(work[2 * B : 4 * B], B, 1, 2)
        rr = _view2(work[4 * B : 5 * B], B, 1)
        new_next_vel = _view3(work[5 * B : (5 + 2 * H) * B], B, H, 2)
        o = (5 + 2 * H) * B
        rows = work[o : o + B].view(np.int64)
        o += B
        robot_mask = _view2(work[o : o + (B + 7) // 8].view(np.bool_)[:B], B, 1)
        o += (B + 7) // 8
        for b in range(B):
            rows[b] = b
            robot_mask[b, 0] = True
    for b in range(B):
        rr[b, 0] = robot_radius[b]
        for k in range(2):
            rp[b, 0, k] = new_robot_pos[b, k]
            rv[b, 0, k] = new_robot_vel[b, k]
    finite = _human_orca_kernel(
        rp,
        rv,
        rr,
        robot_mask,
        new_human_pos,
        new_human_vel,
        human_goal,
        human_radius,
        human_v_pref,
        human_mask,
        rows,
        prm[_P_VISIBLE] != 0.0,
        prm[_P_MARGIN],
        prm[_P_HORIZON],
        prm[_P_ORCA_DT],
        prm[_P_NEIGHBOR_DIST],
        int(prm[_P_MAX_NEIGHBORS]),
        0,
        prm[_P_HORIZON_OBST],
        _NO_OB_POINT,
        _NO_OB_DIRECTION,
        _NO_OB_NEXT,
        _NO_OB_PREV,
        _NO_OB_CONVEX,
        _NO_OB_TREE_OBST,
        _NO_OB_TREE_LEFT,
        _NO_OB_TREE_RIGHT,
        new_next_vel,
    )
    if finite:  # otherwise the caller raises and the world keeps its velocities
        human_next_vel[...] = new_next_vel
    return finite


@njit(cache=True, error_model="numpy")
def _step_observation_kernel(
    prm,
    time,
    robot_pos,
    robot_vel,
    robot_goal,
    robot_radius,
    human_pos,
    human_vel,
    human_next_vel,
    human_goal,
    human_radius,
    human_v_pref,
    human_mask,
    res_f,
    res_i,
    res_b,
    new_time,
    new_robot_pos,
    new_robot_vel,
    new_human_pos,
    new_human_vel,
    robot_v_pref,
    new_robot_theta,
    robot_cols,
    human_cols,
    robot,
    humans,
    mask,
    humans_next,
    work,
):
    """:func:`_step_kernel`, then (if the new velocities are finite) the observation of the new
    state (:func:`_observation_kernel`, headings ``new_robot_theta``) in the same call; ``work``
    as :func:`_step_kernel`'s."""
    finite = _step_kernel(
        prm,
        time,
        robot_pos,
        robot_vel,
        robot_goal,
        robot_radius,
        human_pos,
        human_vel,
        human_next_vel,
        human_goal,
        human_radius,
        human_v_pref,
        human_mask,
        res_f,
        res_i,
        res_b,
        new_time,
        new_robot_pos,
        new_robot_vel,
        new_human_pos,
        new_human_vel,
        work,
    )
    if finite:
        _observation_kernel(
            prm[_P_DT],
            new_robot_pos,
            new_robot_vel,
            robot_radius,
            robot_goal,
            robot_v_pref,
            new_robot_theta,
            new_human_pos,
            new_human_vel,
            human_radius,
            human_mask,
            new_human_vel if prm[_P_LINEAR] != 0.0 else human_next_vel,
            robot_cols,
            human_cols,
            robot,
            humans,
            mask,
            humans_next,
        )
    return finite


@njit(cache=True, error_model="numpy")
def _reset_kernel(
    prm,
    reset_prm,
    rows,
    counts,
    position,
    goal,
    radius,
    v_pref,
    time,
    robot_pos,
    robot_vel,
    robot_goal,
    robot_theta,
    robot_radius,
    human_pos,
    human_vel,
    human_next_vel,
    human_goal,
    human_radius,
    human_v_pref,
    human_mask,
):
    """:meth:`CrowdWorld.reset_worlds` of the worlds ``rows`` in one call: world ``rows[q]`` gets
    the ``counts[q]`` humans that follow in ``position``, ``goal`` (``[n, 2]``), ``radius`` and
    ``v_pref`` (``[n]``), in order (a world listed twice keeps its last scene); ``reset_prm``:
    the robot's start and goal and the padded slots' radius and v_pref. Then the humans' next
    ORCA velocities of those rows (settings in ``prm``), as ``_orca_into``. Returns whether they
    are finite (if not, ``human_next_vel`` is left as it was)."""
    B = human_pos.shape[0]
    H = human_pos.shape[1]
    o = 0
    for q in range(rows.shape[0]):
        w = rows[q]
        k = counts[q]
        robot_pos[w, 0] = reset_prm[0]
        robot_pos[w, 1] = reset_prm[1]
        robot_goal[w, 0] = reset_prm[2]
        robot_goal[w, 1] = reset_prm[3]
        robot_vel[w, 0] = 0.0
        robot_vel[w, 1] = 0.0
        robot_theta[w] = np.pi / 2
        time[w] = 0.0
        for h in range(H):
            present = h < k
            human_mask[w, h] = present
            for j in range(2):
                human_pos[w, h, j] = position[o + h, j] if present else 0.0
                human_goal[w, h, j] = goal[o + h, j] if present else 0.0
                human_vel[w, h, j] = 0.0
            human_radius[w, h] = radius[o + h] if present else reset_prm[4]
            human_v_pref[w, h] = v_pref[o + h] if present else reset_prm[5]
        o += k
    # The humans' model sees one robot per world: [B, 1, ...] copies (any input layout works).
    rp = np.empty((B, 1, 2))
    rv = np.empty((B, 1, 2))
    rr = np.empty((B, 1))
    for b in range(B):
        rr[b, 0] = robot_radius[b]
        for j in range(2):
            rp[b, 0, j] = robot_pos[b, j]
            rv[b, 0, j] = robot_vel[b, j]
    out = np.empty((B, H, 2))
    finite = _human_orca_kernel(
        rp,
        rv,
        rr,
        np.ones((B, 1), dtype=np.bool_),
        human_pos,
        human_vel,
        human_goal,
        human_radius,
        human_v_pref,
        human_mask,
        rows,
        prm[_P_VISIBLE] != 0.0,
        prm[_P_MARGIN],
        prm[_P_HORIZON],
        prm[_P_ORCA_DT],
        prm[_P_NEIGHBOR_DIST],
        int(prm[_P_MAX_NEIGHBORS]),
        0,
        prm[_P_HORIZON_OBST],
        _NO_OB_POINT,
        _NO_OB_DIRECTION,
        _NO_OB_NEXT,
        _NO_OB_PREV,
        _NO_OB_CONVEX,
        _NO_OB_TREE_OBST,
        _NO_OB_TREE_LEFT,
        _NO_OB_TREE_RIGHT,
        out,
    )
    if finite:
        for q in range(rows.shape[0]):
            w = rows[q]
            for h in range(H):
                for j in range(2):
                    human_next_vel[w, h, j] = out[w, h, j]
    return finite


@njit(cache=True, error_model="numpy")
def _step_work_len(B, H):
    """The float64s a ``work`` buffer of :func:`_step_kernel` needs for ``B`` worlds of ``H``
    human slots."""
    return (6 + 2 * H) * B + (B + 7) // 8


@njit(cache=True, error_model="numpy")
def _one_work_len(H):
    """The float64s of :func:`_step_one_kernel`'s scratch space after the state in ``state``:
    its results (3 float64, 2 int64, 2 bool in one float64), then :func:`_step_kernel`'s."""
    return 6 + _step_work_len(1, H)


@njit(cache=True, error_model="numpy")
def _step_one_kernel(
    prm,
    time,
    robot_pos,
    robot_vel,
    robot_goal,
    robot_radius,
    human_pos,
    human_vel,
    human_next_vel,
    human_goal,
    human_radius,
    human_v_pref,
    human_mask,
    robot_v_pref,
    robot_theta,
    state,
    obs,
):
    """:func:`_step_observation_kernel` of one world with its results returned as scalars:
    ``(finite, (reward, d_min, time, event, collision_with, terminated, truncated))``.

    The new state goes to ``state`` (float64; the new heading is ``robot_theta[0]``), the
    observation to ``obs`` (float32), in :func:`_one_step_arrays`' layout: two buffers instead of
    ten arrays, since every array argument costs the call an unboxing. The rest of ``state`` holds
    the scratch arrays of this call and :func:`_step_kernel` (:func:`_one_work_len`), 9 allocations
    a step otherwise; the ORCA kernel keeps allocating its own, as its loops run slower on arrays
    passed in (measured: results/env_profile.md)."""
    H = human_pos.shape[1]
    o = _S_HUMANS + 2 * H
    w = o + 2 * H
    if state.shape[0] < w + _one_work_len(H):
        raise ValueError("the state buffer has no room for the step's scratch space")
    state[_S_THETA] = robot_theta[0]
    res_f = _view2(state[w : w + 3], 3, 1)
    res_i = _view2(state[w + 3 : w + 5].view(np.int64), 2, 1)
    res_b = _view2(state[w + 5 : w + 6].view(np.bool_)[:2], 2, 1)
    finite = _step_observation_kernel(
        prm,
        time,
        robot_pos,
        robot_vel,
        robot_goal,
        robot_radius,
        human_pos,
        human_vel,
        human_next_vel,
        human_goal,
        human_radius,
        human_v_pref,
        human_mask,
        res_f,
        res_i,
        res_b,
        state[_S_TIME : _S_TIME + 1],
        _view2(state[_S_ROBOT_POS : _S_ROBOT_POS + 2], 1, 2),
        _view2(state[_S_ROBOT_VEL : _S_ROBOT_VEL + 2], 1, 2),
        _view3(state[_S_HUMANS:o], 1, H, 2),
        _view3(state[o : o + 2 * H], 1, H, 2),
        robot_v_pref,
        state[_S_THETA : _S_THETA + 1],
        _ROBOT_COLS,
        _HUMAN_COLS,
        _view2(obs[:_N_ROBOT], 1, _N_ROBOT),
        _view3(obs[_N_ROBOT : _N_ROBOT + _N_HUMAN * H], 1, H, _N_HUMAN),
        _view2(obs[_N_ROBOT + _N_HUMAN * H : _N_ROBOT + (_N_HUMAN + 1) * H], 1, H),
        _view3(obs[_N_ROBOT + (_N_HUMAN + 1) * H :], 1, H, _N_HUMAN),
        state[w + 6 :],
    )
    return finite, (
        res_f[_F_REWARD, 0],
        res_f[_F_DMIN, 0],
        res_f[_F_TIME, 0],
        res_i[_I_EVENT, 0],
        res_i[_I_COLLISION_WITH, 0],
        res_b[_B_TERMINATED, 0],
        res_b[_B_TRUNCATED, 0],
    )


@njit(cache=True, error_model="numpy")
def _observation_kernel(
    dt,
    robot_pos,
    robot_vel,
    robot_radius,
    robot_goal,
    robot_v_pref,
    robot_theta,
    human_pos,
    human_vel,
    human_radius,
    human_mask,
    next_vel,
    robot_cols,
    human_cols,
    robot,
    humans,
    mask,
    humans_next,
):
    """:func:`observation_dict` of the robots, written to ``robot``, ``humans``, ``mask`` and
    ``humans_next`` (any float dtype). ``robot_cols``: the ROBOT columns of px, py, vx, vy,
    radius, gx, gy, v_pref, theta; ``human_cols``: the HUMAN columns of px, py, vx, vy, radius."""
    B = robot_pos.shape[0]
    H = human_pos.shape[1]
    for b in range(B):
        robot[b, robot_cols[0]] = robot_pos[b, 0]
        robot[b, robot_cols[1]] = robot_pos[b, 1]
        robot[b, robot_cols[2]] = robot_vel[b, 0]
        robot[b, robot_cols[3]] = robot_vel[b, 1]
        robot[b, robot_cols[4]] = robot_radius[b]
        robot[b, robot_cols[5]] = robot_goal[b, 0]
        robot[b, robot_cols[6]] = robot_goal[b, 1]
        robot[b, robot_cols[7]] = robot_v_pref[b]
        robot[b, robot_cols[8]] = robot_theta[b]
        for h in range(H):
            if human_mask[b, h]:
                px = human_pos[b, h, 0]
                py = human_pos[b, h, 1]
                nvx = next_vel[b, h, 0]
                nvy = next_vel[b, h, 1]
                r = human_radius[b, h]
                humans[b, h, human_cols[0]] = px
                humans[b, h, human_cols[1]] = py
                humans[b, h, human_cols[2]] = human_vel[b, h, 0]
                humans[b, h, human_cols[3]] = human_vel[b, h, 1]
                humans[b, h, human_cols[4]] = r
                humans_next[b, h, human_cols[0]] = px + nvx * dt
                humans_next[b, h, human_cols[1]] = py + nvy * dt
                humans_next[b, h, human_cols[2]] = nvx
                humans_next[b, h, human_cols[3]] = nvy
                humans_next[b, h, human_cols[4]] = r
                mask[b, h] = 1.0
            else:
                for k in range(5):
                    humans[b, h, k] = 0.0
                    humans_next[b, h, k] = 0.0
                mask[b, h] = 0.0


_ROBOT_COLS = np.array(
    [ROBOT.px, ROBOT.py, ROBOT.vx, ROBOT.vy, ROBOT.radius, ROBOT.gx, ROBOT.gy, ROBOT.v_pref, ROBOT.theta],
    dtype=np.int64,
)
_HUMAN_COLS = np.array([HUMAN.px, HUMAN.py, HUMAN.vx, HUMAN.vy, HUMAN.radius], dtype=np.int64)
#: The fields the compiled observation writes: a layout with other fields takes the numpy path.
_N_ROBOT, _N_HUMAN = len(ROBOT), len(HUMAN)
_FAST_LAYOUTS = _N_ROBOT == 9 and _N_HUMAN == 5


# -- the single world's reused step outputs ------------------------------------------------------
# CrowdWorld._step_one (the single env's step) writes the new state into views of one float64
# buffer and the observation into views of one float32 buffer (one set of arrays per step). A set
# is written again only when nothing outside this module can reach it: together its arrays have
# exactly the references they had when it was made (the set's tuple, and the views' hold on their
# buffers; none of these can go away, so an equal sum means every count is as made), and no weak
# reference. Every way to read an array from Python (a name, a container, a view of it or of its
# buffer, a memoryview, torch.from_numpy, ...) holds a reference to it or to its buffer, so an
# array anyone can still read is never written: it keeps its values, and the step makes new arrays.
# Offsets in the state buffer: time, robot_pos, robot_vel, robot_theta, then human_pos and human_vel.
_S_TIME, _S_ROBOT_POS, _S_ROBOT_VEL, _S_THETA, _S_HUMANS = 0, 1, 3, 5, 6


def _one_step_arrays(H: int, work: int) -> Tuple[tuple, int]:
    """A new set of one world's step outputs and its reference count as made (see above):
    ``(state, time, robot_pos, robot_vel, robot_theta, human_pos, human_vel, obs, robot, humans,
    humans_mask, humans_next)``, the state arrays views of the float64 buffer ``state``, the
    observation's (``[9]``, ``[H, 5]``, ``[H]``, ``[H, 5]``) views of the float32 buffer ``obs``.
    ``state`` ends with ``work`` float64s of scratch space for the step (:func:`_one_work_len`)."""
    state = np.empty(_S_HUMANS + 4 * H + work)
    obs = np.empty(_N_ROBOT + (2 * _N_HUMAN + 1) * H, dtype=np.float32)
    o = _S_HUMANS + 2 * H
    a, b, c = _N_ROBOT, _N_ROBOT + _N_HUMAN * H, _N_ROBOT + (_N_HUMAN + 1) * H
    arrays = (
        state,
        state[_S_TIME : _S_TIME + 1],
        state[_S_ROBOT_POS : _S_ROBOT_POS + 2].reshape(1, 2),
        state[_S_ROBOT_VEL : _S_ROBOT_VEL + 2].reshape(1, 2),
        state[_S_THETA : _S_THETA + 1],
        state[_S_HUMANS:o].reshape(1, H, 2),
        state[o : o + 2 * H].reshape(1, H, 2),
        obs,
        obs[:a],
        obs[a:b].reshape(H, _N_HUMAN),
        obs[b:c],
        obs[c:].reshape(H, _N_HUMAN),
    )
    del state, obs
    return arrays, sum(map(getrefcount, arrays))


class CrowdWorld:
    """``B`` crowd worlds as arrays, stepped together.

    Attributes (all float64 unless said): ``robot_pos``, ``robot_vel``, ``robot_goal`` ``[B, 2]``;
    ``robot_theta``, ``robot_radius``, ``robot_v_pref``, ``time`` ``[B]``; ``human_pos``,
    ``human_vel``, ``human_goal``, ``human_next_vel`` ``[B, H, 2]``; ``human_radius``,
    ``human_v_pref`` ``[B, H]``; ``human_mask`` ``[B, H]`` bool.
    ``human_next_vel`` holds the velocities the humans will apply at the next step, from
    ``human_model`` (the :class:`~crowd_sim.humans.HumanModel` that ``config.human_model`` names).
    ``obstacles``: the config's static obstacles as arrays ``[k, 2]`` (shared by every world);
    ``obstacle_segments`` ``[S, 4]``: their edges.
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
        self.human_model = make_human_model(config.human_model)
        if config.obstacles and not self.human_model.handles_obstacles:
            raise ValueError(
                f"human_model {config.human_model!r} does not avoid obstacles (its class does not set "
                "handles_obstacles = True): use 'orca' or 'social_force', or a world without obstacles"
            )
        self.obstacles = as_polygons(config.obstacles)
        self.obstacle_segments = obstacle_segments(self.obstacles)
        self._actions = action_table(config)
        # The compiled step (_step_kernel) serves the built-in ORCA humans without obstacles;
        # a subclass of ORCAHumans may change velocities(), so it takes the numpy path.
        self._compiled = type(self.human_model) is ORCAHumans and not config.obstacles
        self._orca_args = human_orca_settings(config) if type(self.human_model) is ORCAHumans else None
        self._step_prm = _step_settings(config, self._orca_args if self._compiled else None)
        (sx, sy), (gx, gy) = robot_start(config)
        self._reset_prm = np.array([sx, sy, gx, gy, config.human_radius, config.human_v_pref], dtype=np.float64)
        # One compiled world whose training reward is the paper's: _step_one serves its step.
        self._fast_one = (
            self._compiled
            and _FAST_LAYOUTS
            and B == 1
            and config.terminal_reward_scale == 1.0
            and config.progress_reward_factor == 0.0
        )
        # _step_one's sets of arrays (_one_step_arrays): the spare one and the last step's.
        self._one_spare: Optional[Tuple[tuple, int]] = None
        self._one_last: Optional[Tuple[tuple, int]] = None
        # A holonomic robot's discrete actions do not depend on its heading: their velocities
        # once, from action_velocities itself (row i is what it gives for action i alone).
        self._action_vel = (
            action_velocities(config, self._actions, np.zeros(len(self._actions)))[0]
            if config.kinematics == "holonomic"
            else None
        )

    def __getstate__(self) -> dict:
        # A copy's (deepcopy, pickle) views are not views of its buffers: it makes its own sets.
        state = self.__dict__.copy()
        state["_one_spare"] = state["_one_last"] = None
        return state

    @property
    def action_set(self) -> np.ndarray:
        """The discrete actions ``[n_actions, 2]`` (speed, angle); see :func:`action_table`."""
        return self._actions

    # -- episodes ---------------------------------------------------------------------------
    def reset_worlds(self, worlds: Sequence[int], specs: Sequence[HumanSpec]) -> None:
        """Start new episodes in ``worlds`` with the humans of ``specs`` (robot per docs/settings.md)."""
        worlds = np.asarray(worlds, dtype=np.int64).reshape(-1)
        if len(worlds) != len(specs):
            raise ValueError(f"{len(worlds)} worlds but {len(specs)} human specs")
        H = self.config.max_humans
        if (
            self._compiled
            and type(self).compute_human_velocities is _OWN_COMPUTE
            and "compute_human_velocities" not in self.__dict__
        ):
            self._compiled_reset(worlds, specs)
            return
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

    def _compiled_reset(self, worlds: np.ndarray, specs: Sequence[HumanSpec]) -> None:
        """:meth:`reset_worlds` in one compiled call (the state, then the humans' next velocities)."""
        rows = np.arange(self.n_worlds)[worlds]  # negative indices as numpy's, IndexError past the end
        if rows.size == 0:
            return
        H = self.config.max_humans
        counts = np.empty(len(specs), dtype=np.int64)
        parts: Tuple[list, list, list, list] = ([], [], [], [])
        for q, spec in enumerate(specs):
            k = spec.n
            if k > H:
                raise ValueError(f"episode has {k} humans but max_humans is {H}")
            counts[q] = k
            # as assigning them to the world's slots would: broadcast to [k, 2] and [k]
            for part, value, shape in zip(
                parts, (spec.position, spec.goal, spec.radius, spec.v_pref), ((k, 2), (k, 2), (k,), (k,))
            ):
                value = np.asarray(value, dtype=np.float64)
                part.append(value if value.shape == shape else np.broadcast_to(value, shape))
        position, goal, radius, v_pref = (np.concatenate(part) for part in parts)
        ok = _reset_kernel(
            self._step_prm,
            self._reset_prm,
            rows,
            counts,
            position,
            goal,
            radius,
            v_pref,
            self.time,
            self.robot_pos,
            self.robot_vel,
            self.robot_goal,
            self.robot_theta,
            self.robot_radius,
            self.human_pos,
            self.human_vel,
            self.human_next_vel,
            self.human_goal,
            self.human_radius,
            self.human_v_pref,
            self.human_mask,
        )
        if not ok:
            raise ValueError(f"human model {self.human_model.name!r} returned non-finite velocities")

    # -- the humans' model ------------------------------------------------------------------
    def compute_human_velocities(self, worlds: Optional[np.ndarray] = None) -> None:
        """Set ``human_next_vel`` of ``worlds`` (default: all) from the current state.

        The human model sees the robot as one robot per world (``[n, 1, ...]``, with its current
        velocity; the ORCA model lets the humans avoid it only when ``robot_visible``).
        """
        if self._orca_args is not None:
            rows = np.arange(self.n_worlds) if worlds is None else np.arange(self.n_worlds)[np.asarray(worlds)]
            if rows.size == 0:
                return
            self._orca_into(rows.astype(np.int64).reshape(-1))
            return
        sl = slice(None) if worlds is None else np.asarray(worlds)
        n = np.arange(self.n_worlds)[sl].size
        if n == 0:
            return
        self.human_next_vel[sl] = next_human_velocities(
            self.human_model,
            self.config,
            self.robot_pos[sl][:, None],
            self.robot_vel[sl][:, None],
            self.robot_radius[sl][:, None],
            np.ones((n, 1), dtype=bool),
            self.human_pos[sl],
            self.human_vel[sl],
            self.human_goal[sl],
            self.human_radius[sl],
            self.human_v_pref[sl],
            self.human_mask[sl],
        )

    # -- stepping ---------------------------------------------------------------------------
    def robot_action_velocity(self, actions: np.ndarray, kind: str) -> Tuple[np.ndarray, np.ndarray]:
        """World-frame robot velocities ``[B, 2]`` and headings ``[B]`` for a batch of actions.

        ``kind="discrete"``: ``actions`` are indices ``[B]`` into :attr:`action_set`;
        ``kind="velocity"``: ``[B, 2]``, (vx, vy) for holonomic, (v, rotation) for unicycle.
        """
        if kind == "discrete" and self._action_vel is not None:
            return np.take(self._action_vel, np.asarray(actions, dtype=np.int64), axis=0), self.robot_theta.astype(
                np.float64
            )
        return actions_to_velocities(self.config, self._actions, actions, self.robot_theta, kind)

    def step(self, robot_vel: np.ndarray, robot_theta: np.ndarray) -> Dict[str, np.ndarray]:
        """Advance every world by one time step with the robot moving at ``robot_vel`` ``[B, 2]``.

        Returns a dict of ``[B]`` arrays: ``reward``, ``event`` (codes, EVENT_NAMES),
        ``min_dist`` (d_min of the step), ``terminated`` (collision or success), ``truncated``
        (timeout), ``time`` (simulated time after the step), ``collision_with`` (codes,
        COLLISION_WITH_NAMES: what a collision was with).
        """
        before = self.robot_pos
        if self._compiled:
            result = self._compiled_step(robot_vel, robot_theta, None)
        else:
            result = self._numpy_step(robot_vel, robot_theta)
        return shape_reward(self.config, result, before, self.robot_pos, self.robot_goal)

    def step_and_observe(
        self, robot_vel: np.ndarray, robot_theta: np.ndarray, dtype=np.float32
    ) -> Tuple[Dict[str, np.ndarray], Dict[str, np.ndarray]]:
        """:meth:`step`, then :meth:`observation` of the new state: ``(result, observation)``.

        The same arrays as the two calls; the built-in ORCA worlds without obstacles do both in
        one compiled call (what the environments' ``step`` uses).
        """
        if not (self._compiled and _FAST_LAYOUTS and dtype is np.float32 and self._own_step()):
            result = self.step(robot_vel, robot_theta)
            return result, self.observation(dtype)
        before = self.robot_pos
        B, H = self.human_mask.shape
        obs = {
            "robot": np.empty((B, _N_ROBOT), dtype=dtype),
            "humans": np.empty((B, H, _N_HUMAN), dtype=dtype),
            "humans_mask": np.empty((B, H), dtype=dtype),
            "humans_next": np.empty((B, H, _N_HUMAN), dtype=dtype),
        }
        result = self._compiled_step(robot_vel, robot_theta, obs)
        return shape_reward(self.config, result, before, self.robot_pos, self.robot_goal), obs

    def _own_step(self) -> bool:
        """Whether :meth:`step` and :meth:`observation` are CrowdWorld's own (not overridden or
        patched): only then may one compiled call do their work in their stead."""
        cls, mine = type(self), self.__dict__
        return (
            cls.step is _OWN_STEP
            and cls.observation is _OWN_OBSERVATION
            and "step" not in mine
            and "observation" not in mine
        )

    def _step_one(self, robot_vel: np.ndarray, robot_theta: np.ndarray):
        """:meth:`step_and_observe` of a one-world compiled world whose training reward is the
        paper's (``_fast_one``, and ``_own_step()``), with the results as scalars: ``(reward, d_min, time, event,
        collision_with, terminated, truncated), observation`` (the single env's step), the
        observation as one world's arrays (``robot`` ``[9]``, ``humans`` ``[H, 5]``, ...).

        ``robot_vel``: float64 ``[1, 2]``; ``robot_theta``: ``[1]``. As :meth:`step`, the new state
        and the observation are arrays no one else holds: those of the step before last when nothing
        can reach them any more (:func:`_one_step_arrays`), else new ones."""
        made = self._one_spare
        # reused only if no one else can reach its arrays (the comment of _one_step_arrays)
        if made is None or sum(map(getrefcount, made[0])) != made[1] or any(map(getweakrefcount, made[0])):
            H = self.human_mask.shape[1]
            made = _one_step_arrays(H, _one_work_len(H))
        arrays = made[0]
        finite, results = _step_one_kernel(
            self._step_prm,
            self.time,
            self.robot_pos,
            robot_vel,
            self.robot_goal,
            self.robot_radius,
            self.human_pos,
            self.human_vel,
            self.human_next_vel,
            self.human_goal,
            self.human_radius,
            self.human_v_pref,
            self.human_mask,
            self.robot_v_pref,
            robot_theta,
            arrays[0],
            arrays[7],
        )
        # The replaced set is the next spare: the world's attributes (which reset_worlds writes in
        # place) and the caller's hold on the last observation keep it from reuse until released.
        self._one_spare, self._one_last = self._one_last, made
        _, self.time, self.robot_pos, self.robot_vel, self.robot_theta, self.human_pos, self.human_vel = arrays[:7]
        if not finite:
            raise ValueError(f"human model {self.human_model.name!r} returned non-finite velocities")
        return results, {"robot": arrays[8], "humans": arrays[9], "humans_mask": arrays[10], "humans_next": arrays[11]}

    def _numpy_step(self, robot_vel: np.ndarray, robot_theta: np.ndarray) -> Dict[str, np.ndarray]:
        c = self.config
        check_vel = collision_check_velocities(c, self.human_vel, self.human_next_vel)
        result = step_outcome(
            c,
            self.time,
            self.robot_pos,
            robot_vel,
            self.robot_goal,
            self.robot_radius,
            self.human_pos,
            check_vel,
            self.human_radius,
            self.human_mask,
        )
        end = self.robot_pos + robot_vel * c.time_step
        hit = swept_disc_overlaps(self.robot_pos, end, self.robot_radius, self.obstacles)
        apply_obstacle_collisions(c, result, hit)
        self.robot_pos = self.robot_pos + robot_vel * c.time_step
        self.robot_vel = np.array(robot_vel, dtype=np.float64)
        self.robot_theta = np.array(robot_theta, dtype=np.float64)
        self.human_pos, self.human_vel = move_humans(c, self.human_pos, self.human_next_vel)
        self.time = self.time + c.time_step
        self.compute_human_velocities()
        result["time"] = self.time.copy()
        return result

    # -- observations -----------------------------------------------------------------------
    def humans_next(self, lookahead: str) -> Tuple[np.ndarray, np.ndarray]:
        """Next human positions and velocities ``[B, H, 2]`` for the observation.

        ``"true"``: the simulator's true next states (position + the model's velocity · dt);
        ``"linear"``: constant-velocity propagation of the current velocities.
        """
        vel = lookahead_velocities(lookahead, self.human_vel, self.human_next_vel)
        pos = self.human_pos + vel * self.config.time_step
        m = self.human_mask[..., None]
        return np.where(m, pos, 0.0), np.where(m, vel, 0.0)

    def observation(self, dtype=np.float32) -> Dict[str, np.ndarray]:
        """The batched observation dict (world frame; padded human slots are zeros).

        With obstacles it also holds ``obstacles`` ``[B, max_obstacle_segments, 4]`` (the edges
        nearest the robot, nearest first, as endpoints (ax, ay, bx, by)) and ``obstacles_mask``.
        """
        next_vel = lookahead_velocities(self.config.lookahead, self.human_vel, self.human_next_vel)
        if _FAST_LAYOUTS and (dtype is np.float32 or dtype is np.float64):
            obs = self._compiled_observation(next_vel, dtype)
        else:
            obs = observation_dict(
                self.config,
                robot_vectors(self),
                self.human_pos,
                self.human_vel,
                self.human_radius,
                self.human_mask,
                next_vel,
                dtype,
            )
        if self.config.obstacles:
            edges, mask = visible_segments(self.obstacle_segments, self.robot_pos, self.config.max_obstacle_segments)
            obs["obstacles"] = edges.astype(dtype)
            obs["obstacles_mask"] = mask.astype(dtype)
        return obs

    # -- the compiled paths (same results as the numpy functions, bit for bit) ----------------
    def _orca_into(self, rows: np.ndarray) -> None:
        """``human_next_vel[rows]`` from the built-in ORCA model, in one compiled call."""
        B, H = self.human_mask.shape
        out = np.empty((B, H, 2))
        ok = _human_orca_kernel(
            self.robot_pos[:, None],
            self.robot_vel[:, None],
            self.robot_radius[:, None],
            np.ones((B, 1), dtype=bool),
            self.human_pos,
            self.human_vel,
            self.human_goal,
            self.human_radius,
            self.human_v_pref,
            self.human_mask,
            rows,
            *self._orca_args,
            out,
        )
        if not ok:
            raise ValueError(f"human model {self.human_model.name!r} returned non-finite velocities")
        self.human_next_vel[rows] = out[rows]

    def _compiled_step(
        self, robot_vel: np.ndarray, robot_theta: np.ndarray, obs: Optional[Dict[str, np.ndarray]]
    ) -> Dict[str, np.ndarray]:
        """The step in one compiled call; with ``obs`` (float32 arrays of :meth:`observation`'s
        shapes) it also writes the new state's observation there."""
        robot_vel = np.asarray(robot_vel, dtype=np.float64)
        theta = np.array(robot_theta, dtype=np.float64)
        B, H = self.human_mask.shape
        # New arrays for the new state (a step never writes to the arrays it replaces) and one
        # buffer per dtype for the results, whose rows are the returned arrays.
        res_f = np.empty((3, B))
        res_i = np.empty((2, B), dtype=np.int64)
        res_b = np.empty((2, B), dtype=np.bool_)
        time = np.empty(B)
        robot_pos = np.empty((B, 2))
        new_robot_vel = np.empty((B, 2))
        human_pos = np.empty((B, H, 2))
        human_vel = np.empty((B, H, 2))
        args = (
            self._step_prm,
            self.time,
            self.robot_pos,
            robot_vel,
            self.robot_goal,
            self.robot_radius,
            self.human_pos,
            self.human_vel,
            self.human_next_vel,
            self.human_goal,
            self.human_radius,
            self.human_v_pref,
            self.human_mask,
            res_f,
            res_i,
            res_b,
            time,
            robot_pos,
            new_robot_vel,
            human_pos,
            human_vel,
        )
        if obs is None:
            finite = _step_kernel(*args, None)
        else:
            finite = _step_observation_kernel(
                *args,
                self.robot_v_pref,
                theta,
                _ROBOT_COLS,
                _HUMAN_COLS,
                obs["robot"],
                obs["humans"],
                obs["humans_mask"],
                obs["humans_next"],
                None,
            )
        self.time, self.robot_pos, self.robot_vel, self.human_pos, self.human_vel = (
            time,
            robot_pos,
            new_robot_vel,
            human_pos,
            human_vel,
        )
        self.robot_theta = theta
        if not finite:  # as the numpy path: the world has moved, human_next_vel is unchanged
            raise ValueError(f"human model {self.human_model.name!r} returned non-finite velocities")
        return {
            "reward": res_f[_F_REWARD],
            "event": res_i[_I_EVENT],
            "min_dist": res_f[_F_DMIN],
            "terminated": res_b[_B_TERMINATED],
            "truncated": res_b[_B_TRUNCATED],
            "collision_with": res_i[_I_COLLISION_WITH],
            "time": res_f[_F_TIME],
        }

    def _compiled_observation(self, next_vel: np.ndarray, dtype) -> Dict[str, np.ndarray]:
        B, H = self.human_mask.shape
        robot = np.empty((B, _N_ROBOT), dtype=dtype)
        humans = np.empty((B, H, _N_HUMAN), dtype=dtype)
        mask = np.empty((B, H), dtype=dtype)
        humans_next = np.empty((B, H, _N_HUMAN), dtype=dtype)
        _observation_kernel(
            self.config.time_step,
            self.robot_pos,
            self.robot_vel,
            self.robot_radius,
            self.robot_goal,
            self.robot_v_pref,
            self.robot_theta,
            self.human_pos,
            self.human_vel,
            self.human_radius,
            self.human_mask,
            next_vel,
            _ROBOT_COLS,
            _HUMAN_COLS,
            robot,
            humans,
            mask,
            humans_next,
        )
        return {"robot": robot, "humans": humans, "humans_mask": mask, "humans_next": humans_next}


#: CrowdWorld's own methods, which its compiled calls stand in for while they are not replaced.
_OWN_STEP, _OWN_OBSERVATION, _OWN_COMPUTE = CrowdWorld.step, CrowdWorld.observation, CrowdWorld.compute_human_velocities
