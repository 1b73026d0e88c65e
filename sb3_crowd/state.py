"""Robot-centric joint states and LM-SARL local maps, batched in torch.

The observation (``crowd_sim`` Dict, world frame) becomes what the paper's value networks read:

- the robot's self state ``s`` ``[batch, 6]`` = (d_g, v_pref, θ, r, v_x, v_y) (:data:`SELF_STATE`)
  in the robot-centric frame (origin at the robot, x axis toward the goal; θ is the heading
  relative to that axis for a unicycle robot and 0 for a holonomic one, as in the authors' code);
- each human's joint state ``[batch, humans, 13]`` = (s, w_i) (:data:`JOINT_STATE`) with
  w_i = (p_x, p_y, v_x, v_y, r_i, d_i, r_i + r) in that frame (the authors' ``rotate``);
- each human's local map ``[batch, humans, 48]``: a 4 × 4 grid of 1 m cells centred on the human
  in its velocity-aligned frame, 3 channels per cell (occupancy, mean v_x, mean v_y of the other
  humans in the cell; cell-major order: cell 0's three channels first).

- each static obstacle edge's obstacle state ``[batch, segments, 13]`` = (s, o_j)
  (:data:`OBSTACLE_STATE`) with o_j = (a_x, a_y, b_x, b_y, c_x, c_y, d_j − r) in that frame: the
  edge's two endpoints, its point closest to the robot and the clearance (distance to the robot's
  centre minus the robot's radius; negative when they overlap).

Padded human slots (``humans_mask`` 0) give zero rows and never enter another human's local map;
padded edge slots (``obstacles_mask`` 0) give zero rows.
"""

from __future__ import annotations

from typing import Dict, Sequence

import torch as th

from crowd_sim.fields import HUMAN, ROBOT, Layout

#: The robot's self state s ``[..., 6]``: distance to the goal (m), preferred speed (m/s), heading
#: relative to the goal direction (rad), radius (m), velocity (m/s), robot-centric.
SELF_STATE = Layout(("d_g", "v_pref", "theta", "radius", "vx", "vy"), groups={"vel": ("vx", "vy")})
#: Human i's part w_i of the joint state: its position, velocity (m/s) and radius in the
#: robot-centric frame, its distance to the robot (centre to centre, m), the sum of the two radii.
_HUMAN_PART = ("px_i", "py_i", "vx_i", "vy_i", "radius_i", "d_i", "radius_sum")
#: One human's joint state (s, w_i) ``[..., 13]``; the groups ``self`` and ``human`` are s and w_i.
JOINT_STATE = Layout(
    SELF_STATE.fields + _HUMAN_PART,
    groups={"self": SELF_STATE.fields, "human": _HUMAN_PART, "pos_i": ("px_i", "py_i"), "vel_i": ("vx_i", "vy_i")},
)

#: Obstacle edge j's part o_j of its obstacle state: its endpoints a, b and its point c closest to
#: the robot, in the robot-centric frame (m), and the clearance d_j − r (m) between the edge and the
#: robot's disc.
_OBSTACLE_PART = ("ax_j", "ay_j", "bx_j", "by_j", "cx_j", "cy_j", "clearance_j")
#: One obstacle edge's state (s, o_j) ``[..., 13]``; the groups ``self`` and ``obstacle`` are s and o_j.
OBSTACLE_STATE = Layout(
    SELF_STATE.fields + _OBSTACLE_PART,
    groups={"self": SELF_STATE.fields, "obstacle": _OBSTACLE_PART, "closest_j": ("cx_j", "cy_j")},
)

#: Length of the robot's self state s.
SELF_STATE_DIM = len(SELF_STATE)
#: Length of one human's joint state (s, w_i).
JOINT_STATE_DIM = len(JOINT_STATE)
#: Length of one obstacle edge's state (s, o_j).
OBSTACLE_STATE_DIM = len(OBSTACLE_STATE)
#: Local map grid: cells per side, cell size (m), channels per cell.
LOCAL_MAP_CELLS = 4
LOCAL_MAP_CELL_SIZE = 1.0
LOCAL_MAP_CHANNELS = 3
LOCAL_MAP_DIM = LOCAL_MAP_CELLS * LOCAL_MAP_CELLS * LOCAL_MAP_CHANNELS


def _in_order(names: Sequence[str], columns: Dict[str, th.Tensor], dim: int) -> th.Tensor:
    """Concatenate the named ``[..., 1]`` columns along ``dim`` in the order of ``names``."""
    return th.cat([columns[name] for name in names], dim=dim)


def _robot_frame(robot: th.Tensor):
    """Per-sample rotation (cos, sin) of the robot-centric frame and d_g: each ``[batch, 1]``."""
    dx = robot[:, ROBOT.gx, None] - robot[:, ROBOT.px, None]
    dy = robot[:, ROBOT.gy, None] - robot[:, ROBOT.py, None]
    rot = th.atan2(dy, dx)
    return th.cos(rot), th.sin(rot), rot, th.sqrt(dx * dx + dy * dy)


def self_state(robot: th.Tensor, holonomic: bool = True) -> th.Tensor:
    """The robot's self state s ``[batch, 6]`` (:data:`SELF_STATE`) from ``obs["robot"]`` ``[batch, 9]``."""
    cos, sin, rot, d_g = _robot_frame(robot)
    vx, vy = robot[:, ROBOT.vx, None], robot[:, ROBOT.vy, None]
    theta = th.zeros_like(d_g) if holonomic else robot[:, ROBOT.theta, None] - rot
    return _in_order(
        SELF_STATE.fields,
        dict(
            d_g=d_g,
            v_pref=robot[:, ROBOT.v_pref, None],
            theta=theta,
            radius=robot[:, ROBOT.radius, None],
            vx=vx * cos + vy * sin,
            vy=vy * cos - vx * sin,
        ),
        dim=1,
    )


def joint_state(robot: th.Tensor, humans: th.Tensor, mask: th.Tensor, holonomic: bool = True) -> th.Tensor:
    """Joint states ``[batch, humans, 13]`` (s, w_i) (:data:`JOINT_STATE`) in the robot-centric frame.

    ``robot``: ``[batch, 9]`` (:data:`crowd_sim.fields.ROBOT`); ``humans``: ``[batch, humans, 5]``
    (:data:`crowd_sim.fields.HUMAN`); ``mask``: ``[batch, humans]``.
    """
    cos, sin, _, _ = _robot_frame(robot)
    s = self_state(robot, holonomic)
    cos, sin = cos[:, :, None], sin[:, :, None]  # [batch, 1, 1]
    rel_x = humans[..., HUMAN.px, None] - robot[:, None, ROBOT.px, None]
    rel_y = humans[..., HUMAN.py, None] - robot[:, None, ROBOT.py, None]
    vx, vy = humans[..., HUMAN.vx, None], humans[..., HUMAN.vy, None]
    radius = humans[..., HUMAN.radius, None]
    w = _in_order(
        _HUMAN_PART,
        dict(
            px_i=rel_x * cos + rel_y * sin,
            py_i=rel_y * cos - rel_x * sin,
            vx_i=vx * cos + vy * sin,
            vy_i=vy * cos - vx * sin,
            radius_i=radius,
            d_i=th.sqrt(rel_x * rel_x + rel_y * rel_y),
            radius_sum=radius + robot[:, None, ROBOT.radius, None],
        ),
        dim=2,
    )
    state = th.cat([s[:, None, :].expand(-1, humans.shape[1], -1), w], dim=2)
    return state * mask[..., None].to(state.dtype)


def obstacle_state(robot: th.Tensor, segments: th.Tensor, mask: th.Tensor, holonomic: bool = True) -> th.Tensor:
    """Obstacle states ``[batch, segments, 13]`` (s, o_j) (:data:`OBSTACLE_STATE`), robot-centric.

    ``robot``: ``[batch, 9]`` (:data:`crowd_sim.fields.ROBOT`); ``segments``: ``[batch, segments, 4]``
    world-frame endpoints (ax, ay, bx, by) (``obs["obstacles"]``); ``mask``: ``[batch, segments]``.
    """
    cos, sin, _, _ = _robot_frame(robot)
    cos, sin = cos[:, :, None], sin[:, :, None]  # [batch, 1, 1]
    px, py = robot[:, None, ROBOT.px, None], robot[:, None, ROBOT.py, None]

    def to_robot(x: th.Tensor, y: th.Tensor):
        dx, dy = x - px, y - py
        return dx * cos + dy * sin, dy * cos - dx * sin

    ax, ay = to_robot(segments[..., 0, None], segments[..., 1, None])
    bx, by = to_robot(segments[..., 2, None], segments[..., 3, None])
    # The robot is the origin: the closest point is a + t (b - a) with t = clip(-a·e / |e|², 0, 1).
    ex, ey = bx - ax, by - ay
    length_sq = ex * ex + ey * ey
    t = (-(ax * ex + ay * ey) / th.where(length_sq > 0, length_sq, th.ones_like(length_sq))).clamp(0.0, 1.0)
    cx, cy = ax + t * ex, ay + t * ey
    clearance = th.sqrt(cx * cx + cy * cy) - robot[:, None, ROBOT.radius, None]
    o = _in_order(
        _OBSTACLE_PART,
        dict(ax_j=ax, ay_j=ay, bx_j=bx, by_j=by, cx_j=cx, cy_j=cy, clearance_j=clearance),
        dim=2,
    )
    s = self_state(robot, holonomic)
    state = th.cat([s[:, None, :].expand(-1, segments.shape[1], -1), o], dim=2)
    present = mask[..., None] > 0.5
    return th.where(present, state, th.zeros_like(state))  # padded slots: zeros, even from NaN or inf


def local_maps(humans: th.Tensor, mask: th.Tensor) -> th.Tensor:
    """LM-SARL local maps ``[batch, humans, 48]`` of every human (see the module docstring).

    For human i, every other present human j is placed in i's frame (origin at i, x axis along
    i's velocity; x along world x when i stands still) and counted in the cell
    ``floor(p / cell_size + cells / 2)`` if inside the grid; a cell holds (1 if occupied,
    mean v_x, mean v_y) of its humans' velocities rotated into i's frame.
    """
    b, h = humans.shape[:2]
    px, py = humans[..., HUMAN.px], humans[..., HUMAN.py]  # [b, h]
    hvx, hvy = humans[..., HUMAN.vx], humans[..., HUMAN.vy]
    heading = th.atan2(hvy, hvx)  # [b, h]
    cos, sin = th.cos(heading)[:, :, None], th.sin(heading)[:, :, None]  # frame of i: [b, h, 1]
    rel_x = px[:, None, :] - px[:, :, None]  # [b, i, j]: j relative to i
    rel_y = py[:, None, :] - py[:, :, None]
    x = rel_x * cos + rel_y * sin
    y = rel_y * cos - rel_x * sin
    vx = hvx[:, None, :] * cos + hvy[:, None, :] * sin
    vy = hvy[:, None, :] * cos - hvx[:, None, :] * sin
    n = LOCAL_MAP_CELLS
    ix = th.floor(x / LOCAL_MAP_CELL_SIZE + n / 2)
    iy = th.floor(y / LOCAL_MAP_CELL_SIZE + n / 2)
    present = mask > 0.5
    valid = (ix >= 0) & (ix < n) & (iy >= 0) & (iy < n)
    valid &= present[:, None, :] & present[:, :, None]
    valid &= ~th.eye(h, dtype=th.bool, device=humans.device)[None]
    cell = (n * iy + ix).clamp(0, n * n - 1).long()
    onehot = th.nn.functional.one_hot(cell, n * n).to(humans.dtype) * valid[..., None].to(humans.dtype)  # [b,i,j,16]
    count = onehot.sum(dim=2)  # [b, i, 16]
    mean_vx = (onehot * vx[..., None]).sum(dim=2) / count.clamp(min=1.0)
    mean_vy = (onehot * vy[..., None]).sum(dim=2) / count.clamp(min=1.0)
    occupancy = (count > 0).to(humans.dtype)
    maps = th.stack([occupancy, mean_vx, mean_vy], dim=3).reshape(b, h, LOCAL_MAP_DIM)
    return maps * mask[..., None].to(maps.dtype)


def observation_joint_state(
    obs: Dict[str, th.Tensor], humans_key: str = "humans", holonomic: bool = True, with_local_map: bool = False
) -> th.Tensor:
    """Joint states (and local maps) of an observation dict: ``[batch, humans, 13 (+48)]``."""
    humans, mask = obs[humans_key], obs["humans_mask"]
    state = joint_state(obs["robot"], humans, mask, holonomic)
    if with_local_map:
        state = th.cat([state, local_maps(humans, mask)], dim=2)
    return state


def observation_obstacle_state(obs: Dict[str, th.Tensor], holonomic: bool = True) -> th.Tensor:
    """Obstacle states of an observation dict with ``obstacles`` and ``obstacles_mask``:
    ``[batch, segments, 13]``."""
    return obstacle_state(obs["robot"], obs["obstacles"], obs["obstacles_mask"], holonomic)
