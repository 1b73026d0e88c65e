"""Robot-centric joint states and LM-SARL local maps, batched in torch.

The observation (``crowd_sim`` Dict, world frame) becomes what the paper's value networks read:

- the robot's self state ``s`` ``[batch, 6]`` = (d_g, v_pref, θ, r, v_x, v_y) in the robot-centric
  frame (origin at the robot, x axis toward the goal; θ is the heading relative to that axis for
  a unicycle robot and 0 for a holonomic one, as in the authors' code);
- each human's joint state ``[batch, humans, 13]`` = (s, w_i) with
  w_i = (p_x, p_y, v_x, v_y, r_i, d_i, r_i + r) in that frame (the authors' ``rotate``);
- each human's local map ``[batch, humans, 48]``: a 4 × 4 grid of 1 m cells centred on the human
  in its velocity-aligned frame, 3 channels per cell (occupancy, mean v_x, mean v_y of the other
  humans in the cell; cell-major order: cell 0's three channels first).

Padded human slots (``humans_mask`` 0) give zero rows and never enter another human's local map.
"""

from __future__ import annotations

from typing import Dict

import torch as th

#: Length of the robot's self state s.
SELF_STATE_DIM = 6
#: Length of one human's joint state (s, w_i).
JOINT_STATE_DIM = 13
#: Local map grid: cells per side, cell size (m), channels per cell.
LOCAL_MAP_CELLS = 4
LOCAL_MAP_CELL_SIZE = 1.0
LOCAL_MAP_CHANNELS = 3
LOCAL_MAP_DIM = LOCAL_MAP_CELLS * LOCAL_MAP_CELLS * LOCAL_MAP_CHANNELS


def _robot_frame(robot: th.Tensor):
    """Per-sample rotation (cos, sin) of the robot-centric frame and d_g: each ``[batch, 1]``."""
    dx = robot[:, 5:6] - robot[:, 0:1]
    dy = robot[:, 6:7] - robot[:, 1:2]
    rot = th.atan2(dy, dx)
    return th.cos(rot), th.sin(rot), rot, th.sqrt(dx * dx + dy * dy)


def self_state(robot: th.Tensor, holonomic: bool = True) -> th.Tensor:
    """The robot's self state s ``[batch, 6]`` from ``obs["robot"]`` ``[batch, 9]``."""
    cos, sin, rot, d_g = _robot_frame(robot)
    vx = robot[:, 2:3] * cos + robot[:, 3:4] * sin
    vy = robot[:, 3:4] * cos - robot[:, 2:3] * sin
    theta = th.zeros_like(d_g) if holonomic else robot[:, 8:9] - rot
    return th.cat([d_g, robot[:, 7:8], theta, robot[:, 4:5], vx, vy], dim=1)


def joint_state(robot: th.Tensor, humans: th.Tensor, mask: th.Tensor, holonomic: bool = True) -> th.Tensor:
    """Joint states ``[batch, humans, 13]`` (s, w_i) in the robot-centric frame.

    ``robot``: ``[batch, 9]`` (px, py, vx, vy, radius, gx, gy, v_pref, theta);
    ``humans``: ``[batch, humans, 5]`` (px, py, vx, vy, radius); ``mask``: ``[batch, humans]``.
    """
    cos, sin, _, _ = _robot_frame(robot)
    s = self_state(robot, holonomic)
    cos, sin = cos[:, :, None], sin[:, :, None]  # [batch, 1, 1]
    rel_x = humans[..., 0:1] - robot[:, None, 0:1]
    rel_y = humans[..., 1:2] - robot[:, None, 1:2]
    px = rel_x * cos + rel_y * sin
    py = rel_y * cos - rel_x * sin
    vx = humans[..., 2:3] * cos + humans[..., 3:4] * sin
    vy = humans[..., 3:4] * cos - humans[..., 2:3] * sin
    radius = humans[..., 4:5]
    dist = th.sqrt(rel_x * rel_x + rel_y * rel_y)
    radius_sum = radius + robot[:, None, 4:5]
    w = th.cat([px, py, vx, vy, radius, dist, radius_sum], dim=2)
    state = th.cat([s[:, None, :].expand(-1, humans.shape[1], -1), w], dim=2)
    return state * mask[..., None].to(state.dtype)


def local_maps(humans: th.Tensor, mask: th.Tensor) -> th.Tensor:
    """LM-SARL local maps ``[batch, humans, 48]`` of every human (see the module docstring).

    For human i, every other present human j is placed in i's frame (origin at i, x axis along
    i's velocity; x along world x when i stands still) and counted in the cell
    ``floor(p / cell_size + cells / 2)`` if inside the grid; a cell holds (1 if occupied,
    mean v_x, mean v_y) of its humans' velocities rotated into i's frame.
    """
    b, h = humans.shape[:2]
    pos, vel = humans[..., 0:2], humans[..., 2:4]
    heading = th.atan2(vel[..., 1], vel[..., 0])  # [b, h]
    cos, sin = th.cos(heading)[:, :, None], th.sin(heading)[:, :, None]  # frame of i: [b, h, 1]
    rel = pos[:, None, :, :] - pos[:, :, None, :]  # [b, i, j, 2]: j relative to i
    x = rel[..., 0] * cos + rel[..., 1] * sin
    y = rel[..., 1] * cos - rel[..., 0] * sin
    vx = vel[:, None, :, 0] * cos + vel[:, None, :, 1] * sin
    vy = vel[:, None, :, 1] * cos - vel[:, None, :, 0] * sin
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


def observation_joint_state(obs: Dict[str, th.Tensor], humans_key: str = "humans", holonomic: bool = True,
                            with_local_map: bool = False) -> th.Tensor:
    """Joint states (and local maps) of an observation dict: ``[batch, humans, 13 (+48)]``."""
    humans, mask = obs[humans_key], obs["humans_mask"]
    state = joint_state(obs["robot"], humans, mask, holonomic)
    if with_local_map:
        state = th.cat([state, local_maps(humans, mask)], dim=2)
    return state
