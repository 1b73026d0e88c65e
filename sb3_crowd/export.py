"""ONNX export of the DVL value policies: the one-step lookahead, the reward and V in one graph.

:func:`export_onnx` writes a value policy (SARL, LM-SARL, LSTM-RL, CADRL) as an ONNX file that
runs without torch, Stable-Baselines3 or the simulator (:class:`sb3_crowd.deploy.Controller`
reads it with onnxruntime). The graph is the policy's ``predict`` with the deployable lookahead
``lookahead="linear"``: the humans' next states are their current ones moved by their velocity ·
dt (constant-velocity prediction), so it needs only what a robot's perception gives.

Inputs (``batch`` and ``humans`` are dynamic axes; any number of human slots, at least 1):

- ``robot`` float32 ``[batch, 9]``: :data:`crowd_sim.fields.ROBOT` = (px, py, vx, vy, radius, gx,
  gy, v_pref, theta), world frame, m, m/s, rad;
- ``humans`` float32 ``[batch, humans, 5]``: :data:`crowd_sim.fields.HUMAN` = (px, py, vx, vy,
  radius) per slot, world frame;
- ``humans_mask`` float32 ``[batch, humans]``: 1 for a present human, 0 for a padded slot.

Outputs:

- ``q_values`` float32 ``[batch, n_actions]``: Q(s, a) = R(s, a) + γ^{dt·v_pref} V(s'_a) of every
  action of the discrete set (the value of an action whose reward ends the episode is its reward
  alone, unless the policy bootstraps terminal actions);
- ``action`` int64 ``[batch]``: argmax_a Q(s, a) (the first of equal maxima), an index into the
  action table of the file's metadata.

Inside the graph, per action a: the robot's next state s'_a (holonomic: velocity = the action's;
unicycle: turn, then move along the new heading), the humans' next states, the reward R(s, a) of
:func:`step_reward_torch` (a torch re-implementation of :func:`crowd_sim.world.step_reward`,
computed in float64 as DVL computes it with numpy; tests/test_deploy.py checks that the two agree
on random states) and the value network V on every s'_a. ONNX cannot call numpy, hence the
re-implementation.

The file's ``metadata_props`` (:data:`METADATA_KEYS`) hold what a controller needs without the
model: the format and its version, the method, the action table (speed m/s, angle rad), the time
step, the kinematics, γ, the input and output names, the field layouts, and the model's whole
:class:`~crowd_sim.config.CrowdNavConfig` as JSON.

**SB3's own algorithms** (``sb3-crowd train --algo ppo|a2c|dqn|sac``) export too
(:class:`PolicyGraph`), on the same inputs. Their policies have no lookahead: the graph builds the
observation the model was trained on (``humans_next`` as the env's ``lookahead="linear"`` gives
it: constant-velocity predictions) and runs the policy's greedy action, as ``model.predict(obs,
deterministic=True)`` does. Outputs by ``policy_kind`` and ``action_type`` (metadata):

- DQN (``"q_network"``, discrete): ``q_values`` ``[batch, n_actions]`` (its Q-network) and
  ``action`` int64 ``[batch]`` (argmax);
- PPO, A2C on discrete actions (``"actor"``, discrete): ``action_logits`` ``[batch, n_actions]``
  and ``action`` int64 ``[batch]`` (the most probable action);
- with ``shield=True`` (``sb3-crowd export --shield``, discrete actions only; metadata ``shield``):
  ``action`` is the best of the actions whose step does not collide with a present human under
  the humans' current velocities (all of them when every action collides), the one-step
  collision shield of :mod:`sb3_crowd.shield` inside the graph; the scores stay unmasked;
- SAC, PPO, A2C on velocity actions (``"actor"``, velocity): ``action`` float32 ``[batch, 2]`` in the
  env's action units ((vx, vy) m/s holonomic; (v, rotation) unicycle): SAC's tanh-squashed mean
  scaled to the action bounds, PPO's and A2C's mean clipped to them.

A model of SB3's own algorithms carries no crowd config: its world (time step, action table,
robot) is the env it is exported for (``env``, default the run's ``hyperparameters.json`` beside
the model file, else ``CrowdNav/CircleCrossing-v0``), checked against the model's action space.
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path
from typing import Any, Dict, Optional, Tuple

import numpy as np
import torch as th
from torch import nn

from crowd_sim.config import CrowdNavConfig
from crowd_sim.fields import HUMAN, ROBOT
from crowd_sim.world import EVENT_COLLISION, EVENT_DISCOMFORT, EVENT_NONE, EVENT_SUCCESS, EVENT_TIMEOUT, action_table
from sb3_crowd.dvl.policies import MaximinValueNetwork, ValuePolicy
from sb3_crowd.extractors import JointStateExtractor, LSTMRLExtractor, SARLExtractor
from sb3_crowd.state import JOINT_STATE, JOINT_STATE_DIM, SELF_STATE_DIM, joint_state, local_maps, self_state

#: The ONNX opset the exporter writes by default (onnxruntime ≥ 1.14 runs it), and the lowest
#: it takes (torch's exporter writes opset 18 and later).
EXPORT_OPSET = 18
MIN_OPSET = 18
#: The value of the ``format`` metadata entry, and its version (``format_version``).
FORMAT = "sb3-crowd-value-policy"
FORMAT_VERSION = 2
INPUT_NAMES = ("robot", "humans", "humans_mask")
#: The outputs of a value policy's export (``policy_kind`` ``"lookahead"``).
OUTPUT_NAMES = ("q_values", "action")
#: The outputs of every kind of export: ``(policy_kind, action_type)`` → names (the module docstring).
OUTPUTS = {
    ("lookahead", "discrete"): OUTPUT_NAMES,
    ("q_network", "discrete"): ("q_values", "action"),
    ("actor", "discrete"): ("action_logits", "action"),
    ("actor", "velocity"): ("action",),
}
#: The ``metadata_props`` keys of an exported file (every value a string; JSON where structured).
METADATA_KEYS = (
    "format",
    "format_version",
    "algorithm",
    "policy_kind",
    "action_type",
    "method",
    "source",
    "kinematics",
    "time_step",
    "gamma",
    "bootstrap_terminal",
    "lookahead",
    "shield",
    "n_actions",
    "action_table",
    "action_bounds",
    "robot_fields",
    "human_fields",
    "inputs",
    "outputs",
    "opset",
    "config",
)
#: The algorithms whose models :func:`export_onnx` takes.
EXPORT_ALGORITHMS = ("dvl", "ppo", "a2c", "dqn", "sac")


# -- the reward, in torch -----------------------------------------------------------------------
def segment_min_distance_torch(rel_pos: th.Tensor, rel_vel: th.Tensor, dt: float) -> th.Tensor:
    """:func:`crowd_sim.world.segment_min_distance` in torch: ``[..., 2]`` → ``[...]`` (m)."""
    seg = rel_vel * dt
    seg_sq = (seg * seg).sum(-1)
    moving = seg_sq > 0
    safe = th.where(moving, seg_sq, th.ones_like(seg_sq))
    u = th.clamp(-(rel_pos * seg).sum(-1) / safe, 0.0, 1.0)
    u = th.where(moving, u, th.zeros_like(u))
    closest = rel_pos + u[..., None] * seg
    return th.sqrt((closest * closest).sum(-1))


def step_reward_torch(
    config: CrowdNavConfig,
    time: th.Tensor,
    robot_pos: th.Tensor,
    robot_vel: th.Tensor,
    robot_goal: th.Tensor,
    robot_radius: th.Tensor,
    human_pos: th.Tensor,
    human_vel: th.Tensor,
    human_radius: th.Tensor,
    human_mask: th.Tensor,
) -> Tuple[th.Tensor, th.Tensor, th.Tensor]:
    """:func:`crowd_sim.world.step_reward` in torch, same arguments, shapes and results.

    ``time``, ``robot_radius``: ``[...]``; ``robot_pos``, ``robot_vel``, ``robot_goal``
    ``[..., 2]``; ``human_pos``, ``human_vel`` ``[..., H, 2]``; ``human_radius``, ``human_mask``
    (bool) ``[..., H]``. Returns ``(reward, event, d_min)`` ``[...]`` (event int64 codes of
    :data:`crowd_sim.world.EVENT_NAMES`, d_min ``inf`` without a present human). Written with
    exportable operations only (no branch on a shape), for the ONNX graph.
    """
    dt = config.time_step
    rel_pos = human_pos - robot_pos[..., None, :]
    rel_vel = human_vel - robot_vel[..., None, :]
    dist = segment_min_distance_torch(rel_pos, rel_vel, dt) - human_radius - robot_radius[..., None]
    inf = th.full_like(dist, math.inf)
    dist = th.where(human_mask, dist, inf)
    # One inf column more: the minimum over no human is inf, without a branch on H.
    d_min = nn.functional.pad(dist, (0, 1), value=math.inf).amin(-1)
    end_pos = robot_pos + robot_vel * dt
    goal_dist = th.sqrt(((end_pos - robot_goal) ** 2).sum(-1))
    timeout = time >= config.timeout_time
    collision = d_min < 0
    success = goal_dist < robot_radius
    discomfort = d_min < config.discomfort_dist
    code = th.full_like(d_min, EVENT_NONE, dtype=th.int64)
    # np.select: the first case that holds wins, so assign in reverse order.
    for case, value in ((discomfort, EVENT_DISCOMFORT), (success, EVENT_SUCCESS), (collision, EVENT_COLLISION)):
        code = th.where(case, th.full_like(code, value), code)
    event = th.where(timeout, th.full_like(code, EVENT_TIMEOUT), code)
    close = th.where(discomfort, d_min, th.full_like(d_min, config.discomfort_dist))
    penalty = (close - config.discomfort_dist) * config.discomfort_penalty_factor * dt
    zero = th.zeros_like(d_min)
    reward = th.where(
        event == EVENT_COLLISION,
        th.full_like(d_min, config.collision_penalty),
        th.where(
            event == EVENT_SUCCESS,
            th.full_like(d_min, config.success_reward),
            th.where(event == EVENT_DISCOMFORT, penalty, zero),
        ),
    )
    return reward, event, d_min


def _lookahead_d_min(
    config: CrowdNavConfig, robot: th.Tensor, humans: th.Tensor, present: th.Tensor, vel: th.Tensor
) -> th.Tensor:
    """d_min ``[B, A]`` (float64, m): the smallest boundary distance to a present human over each
    action's step, with the humans' current velocities (``inf`` without one; ``H`` >= 1)."""
    dt = config.time_step
    r64, h64, v64 = robot.double(), humans.double(), vel.double()
    rel_pos = h64[:, None, :, HUMAN.pos] - r64[:, None, None, ROBOT.pos]  # [B, 1, H, 2]
    seg = (h64[:, None, :, HUMAN.vel] - v64[..., None, :]) * dt  # [B, A, H, 2]
    seg_sq = (seg * seg).sum(-1)
    moving = seg_sq > 0
    u = th.clamp(-(rel_pos * seg).sum(-1) / th.where(moving, seg_sq, th.ones_like(seg_sq)), 0.0, 1.0)
    closest = rel_pos + th.where(moving, u, th.zeros_like(u))[..., None] * seg
    gap = th.sqrt((closest * closest).sum(-1)) - h64[:, None, :, HUMAN.radius] - r64[:, None, ROBOT.radius, None]
    return th.where(present[:, None], gap, th.full_like(gap, math.inf)).amin(-1)


def _lookahead_reward(
    config: CrowdNavConfig, robot: th.Tensor, humans: th.Tensor, present: th.Tensor, vel: th.Tensor
) -> Tuple[th.Tensor, th.Tensor]:
    """R(s, a) ``[B, A]`` (float32) and the terminal flags of every action: :func:`step_reward_torch`
    at time 0 with the humans' current velocities, in float64, in fewer operations (no event
    codes; the humans' relative positions once per human, not per action). ``vel``: ``[A, 2]``
    or ``[B, A, 2]``."""
    dt = config.time_step
    r64, v64 = robot.double(), vel.double()
    d_min = _lookahead_d_min(config, robot, humans, present, vel)
    end = r64[:, None, ROBOT.pos] + v64 * dt - r64[:, None, ROBOT.goal]
    collision = d_min < 0
    success = th.sqrt((end * end).sum(-1)) < r64[:, None, ROBOT.radius]
    penalty = th.where(
        d_min < config.discomfort_dist,
        (d_min - config.discomfort_dist) * config.discomfort_penalty_factor * dt,
        th.zeros_like(d_min),
    )
    reward = th.where(
        collision,
        th.full_like(d_min, config.collision_penalty),
        th.where(success, th.full_like(d_min, config.success_reward), penalty),
    )
    if 0.0 >= config.timeout_time:  # the lookahead's time 0 is already a timeout: no reward, no end
        return th.zeros_like(reward).to(robot.dtype), th.zeros_like(collision)
    return reward.to(robot.dtype), collision | success


# -- value networks without side effects or packed sequences --------------------------------------
class _CrowdValue(nn.Module):
    """V(s) of a trained value network, as operations ONNX can hold: ``forward(robot [N, 9],
    humans [N, H, 5], mask [N, H] float 0/1) -> [N]``. It shares the trained modules (no copy)."""

    def __init__(self, value_net: nn.Module):
        super().__init__()
        # The exact value of an observation without humans, where the network has one.
        self.empty_config = getattr(value_net, "crowd_config", None)
        self.empty_gamma = getattr(value_net, "gamma", None)
        self.extractor = value_net.features_extractor
        self.planning = value_net.planning
        self.holonomic = bool(self.extractor.holonomic)

    def with_empty_crowds(self, robot: th.Tensor, mask: th.Tensor, value: th.Tensor) -> th.Tensor:
        """``value`` ``[N]`` with rows without humans set as the policy's value network sets them
        (its exact empty-crowd value where it has one; otherwise unchanged)."""
        config, gamma = self.empty_config, self.empty_gamma
        if config is None or gamma is None:
            return value
        from sb3_crowd.dvl.policies import empty_crowd_value

        alone = empty_crowd_value(robot, config, gamma).to(value.dtype)
        return th.where((mask > 0.5).any(dim=1), value, alone)


class _AttentionValue(_CrowdValue):
    """SARL and LM-SARL: :meth:`SARLExtractor.forward` without storing the attention weights."""

    def forward(self, robot: th.Tensor, humans: th.Tensor, mask: th.Tensor) -> th.Tensor:
        ex = self.extractor
        present = mask > 0.5
        state = joint_state(robot, humans, mask, self.holonomic)
        if ex.local_map:
            state = th.cat([state, local_maps(humans, mask)], dim=2)
        e = ex.embedding(state)
        h = ex.interaction(e)
        m = mask[..., None].to(e.dtype)
        mean_e = (e * m).sum(dim=1, keepdim=True) / m.sum(dim=1, keepdim=True).clamp(min=1.0)
        scores = ex.attention_scores(e, mean_e).masked_fill(~present, float("-inf"))
        weights = th.softmax(scores, dim=1)
        weights = th.where(present, weights, th.zeros_like(weights))
        crowd = (weights[..., None] * h).sum(dim=1)
        value = self.planning(th.cat([self_state(robot, self.holonomic), crowd], dim=1)).squeeze(-1)
        return self.with_empty_crowds(robot, mask, value)


class _AttentionLookahead(nn.Module):
    """V(s'_a) ``[B, A]`` of SARL and LM-SARL on every next state of a lookahead, written for few
    and large ONNX operations: the same function as :class:`_AttentionValue` on the per-action
    copies, rearranged exactly (up to float rounding) so that

    - the next states stay ``[B, A, ...]`` beside the humans' ``[B, 1, H, ...]`` (broadcast, not
      copied), and the robot-centric frame's cosine and sine are the goal direction (dx, dy) / d_g
      (cos atan2(dy, dx) = dx / d_g), with no angle for a holonomic robot;
    - the joint state's fields come in the order that is cheapest to build, and φ_e's first layer's
      weight columns are permuted to match;
    - every per-human layer is one 2-D matrix product (Gemm, with its bias and ReLU fused by
      onnxruntime);
    - ψ_h's last linear layer W₂ h + b₂ moves after the pooling: Σ_i w_i (W₂ h_i + b₂) =
      W₂ Σ_i w_i h_i + b₂ Σ_i w_i with Σ_i w_i = 1 when anyone is present (0 otherwise), and folds
      into the planning module's first layer (its weight on c times W₂, and a column for b₂);
    - ψ_α's first layer is W_e e_i + (W_ē ē + b), ē's share once per action.

    Its modules' parameters are copies, taken when the graph is built (the export's constants).
    """

    def __init__(self, value: _AttentionValue, config: CrowdNavConfig):
        super().__init__()
        ex = value.extractor
        self.local_map = bool(ex.local_map)
        self.holonomic = value.holonomic
        self.empty_config, self.empty_gamma = value.empty_config, value.empty_gamma
        self.config = config

        def linears(seq):
            return [m for m in seq if isinstance(m, nn.Linear)]

        def const(x: th.Tensor) -> th.Tensor:
            return x.detach().double()

        emb, inter, att, plan = (linears(m) for m in (ex.embedding, ex.interaction, ex.attention, value.planning))
        if len(inter) < 1 or len(att) < 2 or len(plan) < 2 or len(emb) < 1:
            raise ValueError("the attention lookahead needs φ_e, ψ_h, ψ_α and f_v with at least one layer each")
        # φ_e's input here: (s: d_g, v_pref, θ, r, v_x, v_y), (p_x, p_y, v_x, v_y), (d_i), (r_i, r_i + r),
        # then the local map: the joint state's columns in this order.
        order = list(range(6)) + [JOINT_STATE.px_i, JOINT_STATE.py_i, JOINT_STATE.vx_i, JOINT_STATE.vy_i]
        order += [JOINT_STATE.d_i, JOINT_STATE.radius_i, JOINT_STATE.radius_sum]
        order += list(range(len(JOINT_STATE), emb[0].in_features))
        self.embedding = nn.ModuleList(
            [_copy_linear(emb[0], emb[0].weight[:, order])] + [_copy_linear(m) for m in emb[1:]]
        )
        self.interaction = nn.ModuleList([_copy_linear(m) for m in inter[:-1]])
        d = emb[-1].out_features
        first = att[0]
        self.attention_e = _copy_linear(first, first.weight[:, :d], bias=False)
        self.attention_mean = _copy_linear(first, first.weight[:, d:])
        self.attention = nn.ModuleList([_copy_linear(m) for m in att[1:]])
        # f_v's first layer on [s, Σ w_i h_i, Σ w_i]: ψ_h's last layer folded in (float64 products).
        last, p1 = inter[-1], plan[0]
        w_s, w_c = const(p1.weight[:, :SELF_STATE_DIM]), const(p1.weight[:, SELF_STATE_DIM:])
        folded = th.cat([w_s, w_c @ const(last.weight), (w_c @ const(last.bias))[:, None]], dim=1)
        self.planning_first = _copy_linear(p1, folded)
        self.planning = nn.ModuleList([_copy_linear(m) for m in plan[1:]])
        self.n_interaction = len(inter) - 1

    def forward(
        self,
        robot: th.Tensor,
        pos_next: th.Tensor,
        vel: th.Tensor,
        theta_next: th.Tensor,
        humans_next: th.Tensor,
        humans_mask: th.Tensor,
    ) -> th.Tensor:
        """``robot`` ``[B, 9]``, the next positions ``pos_next`` ``[B, A, 2]``, velocities ``vel``
        (``[A, 2]`` or ``[B, A, 2]``) and headings ``theta_next`` ``[B, A]``, the humans' next states
        ``[B, H, 5]`` (zero where absent) and the mask ``[B, H]`` → V ``[B, A]``."""
        b, h = humans_next.shape[:2]
        n_a = pos_next.shape[1]
        present = humans_mask > 0.5
        m4 = humans_mask[:, None, :, None]  # [B, 1, H, 1]
        pm4 = present[:, None, :, None].to(m4.dtype)  # the pooling's mask: present or not
        goal = robot[:, None, ROBOT.goal] - pos_next  # [B, A, 2]: (dx, dy)
        d_g = th.sqrt((goal * goal).sum(-1, keepdim=True))  # [B, A, 1]
        unit = th.tensor([1.0, 0.0], dtype=goal.dtype)  # atan2(0, 0) = 0: the x axis stays
        cs = th.where(d_g > 0, goal / d_g, unit)  # (cos, sin) [B, A, 2]
        cos, sin = cs[..., 0:1], cs[..., 1:2]
        swap = th.tensor([[0.0, -1.0], [1.0, 0.0]], dtype=goal.dtype)  # (x, y) @ swap = (y, -x)
        vel_rot = vel * cos + (vel @ swap) * sin  # (v_x cos + v_y sin, v_y cos − v_x sin)
        if self.holonomic:
            theta = th.zeros_like(d_g)
        else:
            theta = theta_next[..., None] - th.atan2(goal[..., 1:2], goal[..., 0:1])
        v_pref = robot[:, None, ROBOT.v_pref, None].expand(b, n_a, 1)
        radius = robot[:, None, ROBOT.radius, None].expand(b, n_a, 1)
        s = th.cat([d_g, v_pref, theta, radius, vel_rot.expand(b, n_a, 2)], dim=2)  # [B, A, 6]
        rel = humans_next[:, None, :, HUMAN.pos] - pos_next[:, :, None, :]  # [B, A, H, 2]
        c4, s4 = cos[:, :, None], sin[:, :, None]  # [B, A, 1, 1]
        rel_rot = rel * c4 + (rel @ swap) * s4
        hvel = humans_next[:, None, :, HUMAN.vel]  # [B, 1, H, 2]
        hvel_rot = hvel * c4 + (hvel @ swap) * s4
        dist = th.sqrt((rel * rel).sum(-1, keepdim=True))
        hr = humans_next[:, None, :, HUMAN.radius :]  # [B, 1, H, 1]
        radii = th.cat([hr, hr + robot[:, None, None, ROBOT.radius, None]], dim=3).expand(b, n_a, h, 2)
        parts = [s[:, :, None].expand(b, n_a, h, SELF_STATE_DIM), rel_rot, hvel_rot, dist, radii]
        if self.local_map:
            maps = local_maps(humans_next, humans_mask)  # [B, H, 48], the same for every action
            parts.append(maps[:, None].expand(b, n_a, h, maps.shape[2]))
        state = (th.cat(parts, dim=3) * m4).reshape(b * n_a * h, -1)
        e = state
        for layer in self.embedding:
            e = th.relu(layer(e))  # [B·A·H, d]
        hidden = e
        for layer in self.interaction:
            hidden = th.relu(layer(hidden))
        e4 = e.reshape(b, n_a, h, e.shape[1])
        # The poolings as batched products over the humans (MatMul), not Mul + ReduceSum.
        live_w = pm4[:, :, :, 0]  # [B, 1, H]
        pool_w = (live_w / live_w.sum(dim=2, keepdim=True).clamp(min=1.0))[:, :, None, :]  # [B, 1, 1, H]
        mean_e = th.matmul(pool_w, e4)[:, :, 0]  # [B, A, d]
        a = self.attention_e(e).reshape(b, n_a, h, -1) + self.attention_mean(mean_e)[:, :, None]
        for layer in self.attention:
            a = layer(th.relu(a.reshape(b * n_a * h, -1)))
        scores = a.reshape(b, n_a, h)
        live = present[:, None, :]  # [B, 1, H]
        weights = th.softmax(th.where(live, scores, th.full_like(scores, -math.inf)), dim=2)
        weights = th.where(live, weights, th.zeros_like(weights))  # nobody: c = 0
        pooled = th.matmul(weights[:, :, None, :], hidden.reshape(b, n_a, h, -1))[:, :, 0]  # [B, A, 100]
        anyone = present.any(dim=1).to(s.dtype)[:, None, None].expand(b, n_a, 1)
        x = th.relu(self.planning_first(th.cat([s, pooled, anyone], dim=2).reshape(b * n_a, -1)))
        for i, layer in enumerate(self.planning):
            x = layer(x)
            if i < len(self.planning) - 1:
                x = th.relu(x)
        value = x.reshape(b, n_a)
        config, gamma = self.empty_config, self.empty_gamma
        if config is None or gamma is None:
            return value
        if config.kinematics == "holonomic":  # empty_crowd_value's holonomic case, on d_g
            left = (d_g[..., 0] - robot[:, None, ROBOT.radius]).clamp(min=0.0)
            alone = config.success_reward * th.pow(th.full_like(left, float(gamma)), left)
        else:
            from sb3_crowd.dvl.policies import empty_crowd_value

            columns = {name: robot[:, None, i].expand(b, n_a) for i, name in enumerate(ROBOT.fields)}
            columns.update(px=pos_next[..., 0], py=pos_next[..., 1], theta=theta_next)
            flat = th.stack([columns[name] for name in ROBOT.fields], dim=2).reshape(b * n_a, len(ROBOT))
            alone = empty_crowd_value(flat, config, gamma).reshape(b, n_a).to(value.dtype)
        return th.where(present.any(dim=1, keepdim=True), value, alone)


def _copy_linear(layer: nn.Linear, weight: Optional[th.Tensor] = None, bias: bool = True) -> nn.Linear:
    """A new ``nn.Linear`` (float32) with ``weight`` (default: ``layer``'s) and ``layer``'s bias."""
    weight = (layer.weight if weight is None else weight).detach().float()
    out = nn.Linear(weight.shape[1], weight.shape[0], bias=bias)
    with th.no_grad():
        out.weight.copy_(weight)
        if bias:
            out.bias.copy_(layer.bias.detach().float())
    return out.eval()


def _stable_descending_order(key: th.Tensor) -> th.Tensor:
    """``argsort(key, dim=1, descending=True, stable=True)`` ``[N, H]`` by counting (O(H²)).

    The ONNX exporter has no stable sort; a human's rank is the number of humans ahead of it
    (a larger key, or an equal key in an earlier slot), and slot r of the order holds the human of
    rank r.
    """
    slots = th.arange(key.shape[1], device=key.device)
    ahead = (key[:, None, :] > key[:, :, None]) | (
        (key[:, None, :] == key[:, :, None]) & (slots[None, :] < slots[:, None])
    )
    rank = ahead.sum(dim=2)  # [N, i]
    return (rank[:, None, :] == slots[None, :, None]).to(key.dtype).argmax(dim=2)  # [N, r]: the human of rank r


class _LSTMValue(_CrowdValue):
    """LSTM-RL: the humans farthest first through the LSTM, read at the last present human.

    :class:`LSTMRLExtractor` packs the sequences; here the padded sequence runs whole (padding is
    sorted last, so the output at step ``n_present - 1`` is the packed run's final hidden state).
    """

    def forward(self, robot: th.Tensor, humans: th.Tensor, mask: th.Tensor) -> th.Tensor:
        h = _lstm_encode(self.extractor.lstm, joint_state(robot, humans, mask, self.holonomic), mask > 0.5)
        value = self.planning(th.cat([self_state(robot, self.holonomic), h], dim=1)).squeeze(-1)
        return self.with_empty_crowds(robot, mask, value)


def _lstm_encode(lstm: nn.LSTM, state: th.Tensor, present: th.Tensor) -> th.Tensor:
    """:meth:`LSTMRLExtractor.encode` without packed sequences: joint states ``[N, H, 13]`` and
    ``present`` ``[N, H]`` → the hidden state after the last present human ``[N, hidden]`` (0 for
    nobody)."""
    distance = state[..., JOINT_STATE.d_i]
    key = th.where(present, distance, th.full_like(distance, -math.inf))
    ordered = th.gather(state, 1, _stable_descending_order(key)[..., None].expand_as(state))
    out, _ = lstm(ordered)  # [N, H, hidden]
    last = (present.sum(dim=1).clamp(min=1) - 1)[:, None, None].expand(-1, 1, out.shape[2])
    h = th.gather(out, 1, last).squeeze(1)
    return th.where(present.any(dim=1, keepdim=True), h, th.zeros_like(h))


class _MaximinValue(_CrowdValue):
    """CADRL: min over the present humans of the pairwise value (:class:`MaximinValueNetwork`)."""

    def forward(self, robot: th.Tensor, humans: th.Tensor, mask: th.Tensor) -> th.Tensor:
        present = mask > 0.5
        states = joint_state(robot, humans, mask, self.holonomic)
        values = self.planning(states).squeeze(-1)
        values = th.where(present, values, th.full_like(values, math.inf))
        alone = self.planning(th.zeros_like(states[:, 0])).squeeze(-1)
        return self.with_empty_crowds(robot, mask, th.where(present.any(dim=1), values.amin(dim=1), alone))


def exportable_value(policy: ValuePolicy) -> _CrowdValue:
    """The exportable V(s) of ``policy``'s value network; a ``ValueError`` for an unknown kind."""
    net = policy.value_net
    ex = net.features_extractor
    if isinstance(net, MaximinValueNetwork) and type(ex) is JointStateExtractor:
        return _MaximinValue(net)
    if (
        type(net) is not MaximinValueNetwork
        and isinstance(ex, SARLExtractor)
        and type(ex).forward is SARLExtractor.forward
    ):
        return _AttentionValue(net)
    if type(net) is not MaximinValueNetwork and type(ex) is LSTMRLExtractor:
        return _LSTMValue(net)
    raise ValueError(
        f"cannot export a value policy with {type(net).__name__} and extractor {type(ex).__name__}: "
        "the exporter knows SARL, LM-SARL, LSTM-RL and CADRL"
    )


# -- the lookahead graph ------------------------------------------------------------------------
def constant_velocity_next(humans: th.Tensor, present: th.Tensor, dt: float) -> th.Tensor:
    """The humans after one step of ``dt`` s at their current velocities ``[B, H, 5]``, padded
    slots zero: the observation's ``humans_next`` under ``lookahead="linear"``."""
    hpos, hvel = humans[..., HUMAN.pos], humans[..., HUMAN.vel]
    humans_next = th.cat([hpos + hvel * dt, hvel, humans[..., HUMAN.radius :]], dim=2)
    return th.where(present[..., None], humans_next, th.zeros_like(humans_next))


class LookaheadGraph(nn.Module):
    """``forward(robot [B, 9], humans [B, H, 5], humans_mask [B, H]) -> (q_values [B, A], action [B])``.

    The policy's ``q_values`` with the linear lookahead (see the module docstring), in operations
    ONNX holds. Float32 like the policy, the reward in float64 like the policy's numpy reward.
    """

    def __init__(self, policy: ValuePolicy):
        super().__init__()
        c = policy.planning_config  # the env's config with the reward the policy plans with
        self.config = c
        value = exportable_value(policy)
        # SARL and LM-SARL: the lookahead's own arrangement of the network (fewer, larger operations).
        self.attention = _AttentionLookahead(value, c) if isinstance(value, _AttentionValue) else None
        self.value = None if self.attention is not None else value
        self.holonomic = c.kinematics == "holonomic"
        self.bootstrap_terminal = bool(policy.bootstrap_terminal)
        self.gamma = float(policy.gamma)
        # The action set exactly as the policy holds it (float32), and for a holonomic robot the
        # velocities as the policy computes them (float32 torch cos/sin), folded into constants.
        speed = policy.action_speed.detach().float().cpu()[None, :]
        angle = policy.action_angle.detach().float().cpu()[None, :]
        self.register_buffer("speed", speed)
        self.register_buffer("angle", angle)
        self.register_buffer("holonomic_vel", th.stack([speed * th.cos(angle), speed * th.sin(angle)], dim=2))

    def forward(self, robot: th.Tensor, humans: th.Tensor, humans_mask: th.Tensor):
        c = self.config
        dt = c.time_step
        b, h, f = humans.shape
        n_a = self.speed.shape[1]
        present = humans_mask > 0.5
        humans_next = constant_velocity_next(humans, present, dt)
        # s'_a for every action a.
        theta = robot[:, ROBOT.theta, None]  # [b, 1]
        if self.holonomic:
            vel = self.holonomic_vel.expand(b, n_a, 2)
            new_theta = theta.expand(b, n_a)
        else:
            new_theta = th.remainder(theta + self.angle, 2 * np.pi)
            vel = th.stack([self.speed * th.cos(new_theta), self.speed * th.sin(new_theta)], dim=2)
        pos_next = robot[:, None, ROBOT.pos] + vel * dt  # [b, A, 2]
        if self.attention is not None:
            reward, terminal = _lookahead_reward(c, robot, humans, present, vel)
            v_next = self.attention(robot, pos_next, vel, new_theta, humans_next, humans_mask)
            return self._q(robot, reward, terminal, v_next, dt)
        columns = {name: robot[:, None, i].expand(b, n_a) for i, name in enumerate(ROBOT.fields)}
        columns.update(px=pos_next[..., 0], py=pos_next[..., 1], vx=vel[..., 0], vy=vel[..., 1], theta=new_theta)
        robot_next = th.stack([columns[name] for name in ROBOT.fields], dim=2)  # [b, A, 9]
        # R(s, a) in float64, as the policy computes it with numpy (the collision check's human
        # velocities are the current ones: "reference" and, under the linear lookahead, "exact").
        r64, h64 = robot.double(), humans.double()
        reward, event, _ = step_reward_torch(
            c,
            th.zeros((b, n_a), dtype=th.float64),
            r64[:, None, ROBOT.pos],
            vel.double(),
            r64[:, None, ROBOT.goal],
            r64[:, None, ROBOT.radius],
            h64[:, None, :, HUMAN.pos],
            h64[:, None, :, HUMAN.vel],
            h64[:, None, :, HUMAN.radius],
            present[:, None],
        )
        reward = reward.to(robot.dtype)
        terminal = (event == EVENT_COLLISION) | (event == EVENT_SUCCESS)
        v_next = self.value(
            robot_next.reshape(b * n_a, robot.shape[1]),
            humans_next[:, None].expand(b, n_a, h, f).reshape(b * n_a, h, f),
            humans_mask[:, None].expand(b, n_a, h).reshape(b * n_a, h),
        ).reshape(b, n_a)
        return self._q(robot, reward, terminal, v_next, dt)

    def _q(self, robot, reward, terminal, v_next, dt):
        """Q = R(s, a) + γ^{dt·v_pref} V(s'_a) (no future after a terminal action unless
        ``bootstrap_terminal``) ``[b, A]``, and its argmax ``[b]``."""
        discount = th.pow(th.full_like(robot[:, :1], self.gamma), dt * robot[:, ROBOT.v_pref, None])
        future = discount * v_next
        if not self.bootstrap_terminal:
            future = th.where(terminal, th.zeros_like(future), future)
        q = reward + future
        return q, th.argmax(q, dim=1)


# -- the policies of SB3's own algorithms ---------------------------------------------------------
def model_algorithm_name(model: Any) -> Optional[str]:
    """``"dvl"``, ``"ppo"``, ``"a2c"``, ``"dqn"`` or ``"sac"`` for a loaded model of one of
    :data:`EXPORT_ALGORITHMS`, ``None`` for anything else."""
    from stable_baselines3 import A2C, DQN, PPO, SAC

    if isinstance(getattr(model, "policy", None), ValuePolicy):
        return "dvl"
    for name, cls in (("ppo", PPO), ("a2c", A2C), ("dqn", DQN), ("sac", SAC)):
        if isinstance(model, cls):
            return name
    return None


class _Features(nn.Module):
    """A crowd features extractor's ``forward(obs) -> [N, features_dim]`` in exportable
    operations, sharing the extractor's modules: SARL and LM-SARL (with or without
    ``with_next``) without storing the attention weights, LSTM-RL without packed sequences,
    CADRL's nearest human by gather. A ``ValueError`` for any other extractor."""

    def __init__(self, extractor: nn.Module):
        super().__init__()
        from sb3_crowd.extractors import CADRLExtractor

        self.extractor = extractor
        if isinstance(extractor, SARLExtractor) and type(extractor).forward is SARLExtractor.forward:
            self.kind = "attention"
        elif type(extractor) is LSTMRLExtractor:
            self.kind = "lstm"
        elif type(extractor) is CADRLExtractor:
            self.kind = "nearest"
        else:
            raise ValueError(
                f"cannot export a policy with features extractor {type(extractor).__name__}: the exporter knows "
                "SARLExtractor, LMSARLExtractor, LSTMRLExtractor and CADRLExtractor"
            )

    def forward(self, obs: Dict[str, th.Tensor]) -> th.Tensor:
        from sb3_crowd.state import observation_joint_state

        ex = self.extractor
        present = obs["humans_mask"] > 0.5
        local_map = self.kind == "attention" and ex.local_map
        state = observation_joint_state(obs, ex.humans_key, ex.holonomic, local_map)
        if self.kind == "nearest":  # CADRLExtractor.forward: the nearest present human's joint state
            d_i = state[..., JOINT_STATE.d_i]
            nearest = th.where(present, d_i, th.full_like(d_i, math.inf)).argmin(dim=1)
            return th.gather(state, 1, nearest[:, None, None].expand(-1, 1, state.shape[2])).squeeze(1)
        s = self_state(obs["robot"], ex.holonomic)
        if self.kind == "lstm":
            return th.cat([s, _lstm_encode(ex.lstm, state, present)], dim=1)
        if ex.with_next:
            following = observation_joint_state(obs, "humans_next", ex.holonomic)
            state = th.cat([state, following[..., SELF_STATE_DIM:JOINT_STATE_DIM]], dim=2)
        _, c = ex.pool_embeddings(ex.embedding(state), present)
        return th.cat([s, c], dim=1)


class PolicyGraph(nn.Module):
    """``forward(robot [B, 9], humans [B, H, 5], humans_mask [B, H])`` → the greedy action of a
    PPO, A2C, DQN or SAC model (outputs: the module docstring, :data:`OUTPUTS`).

    The observation is the env's under ``lookahead="linear"``: ``humans_next`` is the humans moved
    at their current velocities for one time step of ``config`` (``config.time_step``). The
    policy's modules are shared, not copied.
    """

    def __init__(self, model: Any, config: CrowdNavConfig, shield: bool = False):
        super().__init__()
        from gymnasium import spaces

        algo = model_algorithm_name(model)
        if algo not in ("ppo", "a2c", "dqn", "sac"):
            raise ValueError(f"PolicyGraph takes a PPO, A2C, DQN or SAC model, got {type(model).__name__}")
        policy = model.policy
        self.algorithm = algo
        self.time_step = float(config.time_step)
        space = model.action_space
        self.action_type = "discrete" if isinstance(space, spaces.Discrete) else "velocity"
        if self.action_type == "velocity":
            if not (isinstance(space, spaces.Box) and space.shape == (2,)):
                raise ValueError(f"cannot export a model with action space {space}: Discrete or Box (2,) only")
            self.register_buffer("low", th.as_tensor(space.low, dtype=th.float32))
            self.register_buffer("high", th.as_tensor(space.high, dtype=th.float32))
        self.squash = algo == "sac"
        if algo == "dqn":
            self.policy_kind = "q_network"
            self.features = _Features(policy.q_net.features_extractor)
            self.head = policy.q_net.q_net
        elif algo == "sac":
            self.policy_kind = "actor"
            actor = policy.actor
            if actor.use_sde:
                raise ValueError("cannot export a SAC model with gSDE (use_sde=True)")
            self.features = _Features(actor.features_extractor)
            self.head = nn.Sequential(actor.latent_pi, actor.mu)
        else:
            self.policy_kind = "actor"
            if policy.use_sde or policy.squash_output:
                raise ValueError(f"cannot export a {algo.upper()} model with gSDE or squashed actions")
            self.features = _Features(policy.pi_features_extractor)
            self.head = nn.Sequential(policy.mlp_extractor.policy_net, policy.action_net)
        self.output_names = OUTPUTS[(self.policy_kind, self.action_type)]
        self.shield = bool(shield)
        if self.shield:
            if self.action_type != "discrete":
                raise ValueError("the collision shield masks discrete actions; this model has velocity actions")
            self.config = config
            table = th.as_tensor(action_table(config), dtype=th.float64)
            self.register_buffer("speed", table[None, :, 0])
            self.register_buffer("angle", table[None, :, 1])

    def _action_velocities(self, robot: th.Tensor) -> th.Tensor:
        """Each action's velocity ``[B, A, 2]`` (float64), as :func:`crowd_sim.world.action_velocities`."""
        if self.config.kinematics == "holonomic":
            direction = self.angle.expand(robot.shape[0], -1)
        else:
            direction = th.remainder(robot[:, ROBOT.theta, None].double() + self.angle, 2 * np.pi)
        return th.stack([self.speed * th.cos(direction), self.speed * th.sin(direction)], dim=2)

    def forward(self, robot: th.Tensor, humans: th.Tensor, humans_mask: th.Tensor):
        present = humans_mask > 0.5
        obs = {
            "robot": robot,
            "humans": humans,
            "humans_mask": humans_mask,
            "humans_next": constant_velocity_next(humans, present, self.time_step),
        }
        out = self.head(self.features(obs))
        if self.action_type == "discrete" and self.shield:  # sb3_crowd.shield: the best non-colliding action
            collides = _lookahead_d_min(self.config, robot, humans, present, self._action_velocities(robot)) < 0
            safe = ~collides | collides.all(dim=1, keepdim=True)
            return out, th.argmax(th.where(safe, out, th.full_like(out, -math.inf)), dim=1)
        if self.action_type == "discrete":  # Q values or logits: the greedy action is the argmax
            return out, th.argmax(out, dim=1)
        if self.squash:  # SAC: tanh, then from [-1, 1] to the bounds (SB3's unscale_action)
            return self.low + 0.5 * (th.tanh(out) + 1.0) * (self.high - self.low)
        return th.minimum(th.maximum(out, self.low), self.high)  # PPO, A2C: the mean, clipped


# -- loading and exporting ----------------------------------------------------------------------
def _exportable_names() -> str:
    return "DVL value policies (SARL, LM-SARL, LSTM-RL, CADRL) and PPO, A2C, DQN and SAC models"


def load_export_model(model: Any, trusted: Optional[bool] = None):
    """A model :func:`export_onnx` takes, from a path, a shipped name or a loaded model: DVL,
    PPO, A2C, DQN or SAC; a ``ValueError`` for anything else. ``trusted``: as
    :func:`sb3_crowd.models.load_model`'s."""
    from sb3_crowd.models import load_model

    source = None
    if isinstance(model, (str, Path)):
        source = model
        try:
            model = load_model(model, trusted=trusted)
        except ValueError as exc:
            if "not a DVL model" in str(exc):
                raise ValueError(f"{source}: cannot export it: the exporter takes {_exportable_names()}") from None
            raise
    if model_algorithm_name(model) is None:
        what = f"{source}: a {type(model).__name__} model" if source is not None else f"a {type(model).__name__} model"
        raise ValueError(f"cannot export {what}: the exporter takes {_exportable_names()}")
    return model


def load_value_model(model: Any, trusted: Optional[bool] = None):
    """:func:`load_export_model`, for a DVL model only (a ``ValueError`` for the others)."""
    model = load_export_model(model, trusted=trusted)
    if model_algorithm_name(model) != "dvl":
        raise ValueError(f"not a DVL value policy: a {type(model).__name__} model")
    return model


def _method_name(policy: Any) -> str:
    """The method (:mod:`sb3_crowd.methods`) of a value policy or of a features extractor."""
    from sb3_crowd.methods import method_of_policy, methods

    if isinstance(policy, ValuePolicy):
        method = method_of_policy(policy)
        return method.name if method is not None else type(policy).__name__
    named = [m.name for m in methods().values() if m.extractor is type(policy)]
    return named[0] if named else type(policy).__name__


def _metadata_strings(values: Dict[str, Any]) -> Dict[str, str]:
    assert tuple(values) == METADATA_KEYS, tuple(values)
    return {k: v if isinstance(v, str) else json.dumps(v) for k, v in values.items()}


def _inputs_metadata() -> Dict[str, str]:
    return {
        "robot": "float32 [batch, 9] (robot_fields, world frame)",
        "humans": "float32 [batch, humans, 5] (human_fields, world frame)",
        "humans_mask": "float32 [batch, humans] (1 present, 0 padding)",
    }


def onnx_metadata(policy: ValuePolicy, source: str = "", opset: int = EXPORT_OPSET) -> Dict[str, str]:
    """The ``metadata_props`` of an export of ``policy`` (:data:`METADATA_KEYS`, string values)."""
    c = policy.planning_config.replace(lookahead="linear")
    return _metadata_strings(
        {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "algorithm": "dvl",
            "policy_kind": "lookahead",
            "action_type": "discrete",
            "method": _method_name(policy),
            "source": str(source),
            "kinematics": c.kinematics,
            "time_step": c.time_step,
            "gamma": float(policy.gamma),
            "bootstrap_terminal": bool(policy.bootstrap_terminal),
            "lookahead": "linear",
            "shield": None,
            "n_actions": c.n_actions,
            "action_table": action_table(c).tolist(),
            "action_bounds": None,
            "robot_fields": list(ROBOT.fields),
            "human_fields": list(HUMAN.fields),
            "inputs": _inputs_metadata(),
            "outputs": {"q_values": "float32 [batch, n_actions]", "action": "int64 [batch] (index into action_table)"},
            "opset": opset,
            "config": c.to_dict(),
        }
    )


def policy_graph_metadata(graph: PolicyGraph, model: Any, config: CrowdNavConfig, source: str, opset: int):
    """The ``metadata_props`` of an export of a PPO, A2C, DQN or SAC model (``graph`` its
    :class:`PolicyGraph`, ``config`` the env it acts in)."""
    c = config.replace(lookahead="linear")
    discrete = graph.action_type == "discrete"
    scores = "q_values" if graph.policy_kind == "q_network" else "action_logits"
    units = "(vx, vy) m/s" if c.kinematics == "holonomic" else "(v m/s, rotation rad)"
    outputs = (
        {scores: "float32 [batch, n_actions]", "action": "int64 [batch] (index into action_table)"}
        if discrete
        else {"action": f"float32 [batch, 2] {units}, within action_bounds"}
    )
    return _metadata_strings(
        {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "algorithm": graph.algorithm,
            "policy_kind": graph.policy_kind,
            "action_type": graph.action_type,
            "method": _method_name(graph.features.extractor),
            "source": str(source),
            "kinematics": c.kinematics,
            "time_step": c.time_step,
            "gamma": float(model.gamma),
            "bootstrap_terminal": None,
            "lookahead": "none (humans_next: constant velocity)",
            "shield": graph.shield if discrete else None,
            "n_actions": c.n_actions if discrete else None,
            "action_table": action_table(c).tolist() if discrete else None,
            "action_bounds": None if discrete else [graph.low.tolist(), graph.high.tolist()],
            "robot_fields": list(ROBOT.fields),
            "human_fields": list(HUMAN.fields),
            "inputs": _inputs_metadata(),
            "outputs": outputs,
            "opset": opset,
            "config": c.to_dict(),
        }
    )


def _run_dir_env(source: Any) -> Tuple[Optional[str], Dict[str, Any]]:
    """The env id and env kwargs of the run a model file was trained in (its directory's
    ``hyperparameters.json``), or ``(None, {})``."""
    if not isinstance(source, (str, Path)):
        return None, {}
    path = Path(source).parent / "hyperparameters.json"
    if not path.is_file():
        return None, {}
    try:
        settings = json.loads(path.read_text())
    except (OSError, ValueError):
        return None, {}
    return settings.get("env"), dict(settings.get("env_kwargs") or {})


def policy_env_config(
    model: Any, env: Optional[str] = None, source: Any = None, env_kwargs: Optional[Dict[str, Any]] = None
) -> CrowdNavConfig:
    """The world a PPO, A2C, DQN or SAC model acts in (it saves no crowd config).

    ``env`` (with ``env_kwargs``), else the env and env kwargs of the run ``source`` (a model
    file) was saved in (``hyperparameters.json`` beside it), else ``CrowdNav/CircleCrossing-v0``;
    with the model's action settings (:func:`sb3_crowd.models.model_env_kwargs`). A ``ValueError``
    when the model's action space does not fit the env's, or its features extractor was built for
    the other kinematics (pass ``kinematics`` in ``env_kwargs``)."""
    from crowd_sim.env import env_config
    from sb3_crowd.models import check_model_env, model_env_kwargs

    run_env, run_kwargs = _run_dir_env(source)
    env_id = env or run_env or "CrowdNav/CircleCrossing-v0"
    kwargs = {**(run_kwargs if env is None or env == run_env else {}), **model_env_kwargs(model), **(env_kwargs or {})}
    name = str(source) if source is not None else type(model).__name__
    try:
        config = env_config(env_id, **kwargs)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: env {env_id} with {kwargs}: {exc}") from None
    check_model_env(model, config, name=name)
    extractor = getattr(model.policy, "features_extractor", None) or getattr(
        getattr(model.policy, "actor", None), "features_extractor", None
    )
    holonomic = getattr(extractor, "holonomic", None)
    if holonomic is not None and bool(holonomic) != (config.kinematics == "holonomic"):
        raise ValueError(
            f"{name}: its features extractor was built for a {'holonomic' if holonomic else 'unicycle'} robot; "
            f"the env {env_id} has {config.kinematics} kinematics (pass the kinematics the model was trained with)"
        )
    return config


def _example_inputs(config: CrowdNavConfig, batch: int = 2, humans: int = 3) -> Tuple[th.Tensor, ...]:
    """Representative inputs for tracing (sizes > 1 so no axis is specialised to 1)."""
    g = th.Generator().manual_seed(0)
    robot = th.zeros(batch, len(ROBOT))
    robot[:, ROBOT.pos] = th.rand(batch, 2, generator=g)
    robot[:, ROBOT.goal] = th.tensor([0.0, 4.0])
    robot[:, ROBOT.radius] = config.robot_radius
    robot[:, ROBOT.v_pref] = config.robot_v_pref
    people = th.zeros(batch, humans, len(HUMAN))
    people[..., HUMAN.pos] = th.rand(batch, humans, 2, generator=g) * 4 - 2
    people[..., HUMAN.vel] = th.rand(batch, humans, 2, generator=g) - 0.5
    people[..., HUMAN.radius] = config.human_radius
    mask = th.ones(batch, humans)
    mask[0, -1] = 0.0
    return robot, people, mask


def export_onnx(
    model: Any,
    out: str | Path,
    *,
    opset: int = EXPORT_OPSET,
    verify: bool = True,
    trusted: Optional[bool] = None,
    env: Optional[str] = None,
    env_kwargs: Optional[Dict[str, Any]] = None,
    shield: bool = False,
) -> Path:
    """Write ``model`` (a model, a model file path or a shipped name) as an ONNX file at ``out``.

    DVL value policies export with their lookahead (:class:`LookaheadGraph`); PPO, A2C, DQN and
    SAC models as their greedy action (:class:`PolicyGraph`) in the world of ``env`` and
    ``env_kwargs`` (:func:`policy_env_config`; DVL models carry their own world, and refuse both);
    with ``shield``, a discrete-action model's ``action`` is its best action that does not collide
    within the step (:mod:`sb3_crowd.shield`, inside the graph). The graphs, inputs, outputs and
    metadata: see the module docstring. With ``verify`` (default), onnx's checker validates the
    file and onnxruntime's results on the tracing inputs are compared with torch's. Returns the
    path written. Raises ``ValueError`` for a model of another algorithm, a network the exporter
    does not know, and an opset below :data:`MIN_OPSET`. ``trusted``: how a model file is loaded
    (:func:`sb3_crowd.models.load_model`).
    """
    import onnx

    if isinstance(opset, bool) or not isinstance(opset, int) or opset < MIN_OPSET:
        raise ValueError(f"opset must be an int >= {MIN_OPSET} (torch's ONNX exporter), got {opset!r}")
    source = str(model) if isinstance(model, (str, Path)) else type(model).__name__
    loaded = load_export_model(model, trusted=trusted)
    loaded.policy.set_training_mode(False)
    if model_algorithm_name(loaded) == "dvl":
        if env is not None or env_kwargs:
            raise ValueError("a DVL model carries its own world: export it without env or env_kwargs")
        if shield:
            raise ValueError("a value policy's lookahead already charges collisions: export it without shield")
        graph: nn.Module = LookaheadGraph(loaded.policy).cpu().eval()
        config = loaded.policy.crowd_config
        metadata = onnx_metadata(loaded.policy, source, opset)
        output_names = OUTPUT_NAMES
    else:
        config = policy_env_config(loaded, env, model if isinstance(model, (str, Path)) else None, env_kwargs)
        graph = PolicyGraph(loaded, config, shield=shield).cpu().eval()
        metadata = policy_graph_metadata(graph, loaded, config, source, opset)
        output_names = graph.output_names
    inputs = _example_inputs(config)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    batch, humans = th.export.Dim("batch"), th.export.Dim("humans")
    _clear_rnn_dispatch_cache()
    with th.no_grad(), warnings.catch_warnings():
        # torch.export's notes on axis names and deprecated pytree classes: nothing to act on
        warnings.filterwarnings("ignore", category=UserWarning, module=r"torch\.onnx")
        warnings.filterwarnings("ignore", category=FutureWarning)
        program = th.onnx.export(
            graph,
            inputs,
            dynamo=True,
            input_names=list(INPUT_NAMES),
            output_names=list(output_names),
            opset_version=opset,
            dynamic_shapes=({0: batch}, {0: batch, 1: humans}, {0: batch, 1: humans}),
            external_data=False,
            verbose=False,
        )
    proto = program.model_proto
    _check_dynamic_axes(proto)
    for key, value in metadata.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save_model(proto, str(out))
    if verify:
        try:
            onnx.checker.check_model(str(out))
            _verify(out, graph, inputs, output_names)
            _verify(out, graph, _example_inputs(config, batch=1, humans=5), output_names)
        except Exception:
            out.unlink(missing_ok=True)  # never leave a file that failed its checks
            raise
    return out


def _clear_rnn_dispatch_cache() -> None:
    """Forget torch's cached kernel choice for ``aten.lstm``.

    torch's ONNX exporter swaps in a loop-based LSTM decomposition (dynamic sequence length) for
    the capture, but the operator keeps a dispatch cache across calls: from the second export of
    an LSTM in a process on, the cached unrolled decomposition wins and fixes the number of human
    slots to the tracing example's. Clearing the cache makes every export like the first.
    """
    for op in (th.ops.aten.lstm.input, th.ops.aten.lstm.data):
        cache = getattr(op, "_dispatch_cache", None)
        if cache is not None:
            cache.clear()


def _check_dynamic_axes(proto) -> None:
    """A ``RuntimeError`` if an input's batch or humans axis came out with a fixed size."""
    dynamic = {"robot": 1, "humans": 2, "humans_mask": 2}  # how many leading axes are dynamic
    for value in proto.graph.input:
        dims = value.type.tensor_type.shape.dim
        fixed = [i for i in range(dynamic.get(value.name, 0)) if not dims[i].dim_param]
        if fixed:
            raise RuntimeError(
                f"export fixed the size of input {value.name!r} axis {fixed} ({dims}): not a usable export"
            )


def _verify(path: Path, graph: nn.Module, inputs, output_names=OUTPUT_NAMES) -> None:
    """A ``RuntimeError`` when onnxruntime's float outputs differ from the torch graph's."""
    import onnxruntime as ort

    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    feed = {name: x.numpy() for name, x in zip(INPUT_NAMES, inputs)}
    got = session.run(list(output_names), feed)
    with th.no_grad():
        want = graph(*inputs)
    want = want if isinstance(want, tuple) else (want,)
    for name, a, b in zip(output_names, got, want):
        b = b.numpy()
        if a.dtype.kind == "f" and not np.allclose(a, b, rtol=1e-4, atol=1e-5):
            raise RuntimeError(f"{path}: onnxruntime's {name} differ from torch's (max {np.abs(a - b).max()})")


def policy_q_values(policy: ValuePolicy, obs: Dict[str, np.ndarray]) -> np.ndarray:
    """The torch policy's Q(s, a) ``[batch, A]`` of a batch of observations (no grad)."""
    tensors = {k: th.as_tensor(np.asarray(v), device=policy.device) for k, v in obs.items()}
    with th.no_grad():
        return policy.q_values(tensors).cpu().numpy()


def session_q_values(session, obs: Dict[str, np.ndarray]) -> Tuple[np.ndarray, np.ndarray]:
    """``(q_values, action)`` of an onnxruntime session on a batch of observation dicts."""
    return tuple(session_outputs(session, obs, OUTPUT_NAMES))


def session_outputs(session, obs: Dict[str, np.ndarray], names=None) -> list:
    """The outputs ``names`` (default: all the file's) of an onnxruntime session on a batch of
    observation dicts."""
    feed = {name: np.asarray(obs[name], dtype=np.float32) for name in INPUT_NAMES}
    names = [o.name for o in session.get_outputs()] if names is None else list(names)
    return session.run(names, feed)


def inference_session(path: str | Path, threads: int = 1):
    """An onnxruntime CPU session of an exported file, ``threads`` intra-op threads."""
    import onnxruntime as ort

    from sb3_crowd.deploy import session_options

    return ort.InferenceSession(
        str(path), sess_options=session_options(int(threads)), providers=["CPUExecutionProvider"]
    )


# -- checks on the reference cases ----------------------------------------------------------------
class _ParityRecorder:
    """A policy for :func:`sb3_crowd.evaluation.evaluate` that acts with the torch model's
    ``predict`` and compares the ONNX graph's action on every state it is asked about.

    Discrete actions must be equal; velocity actions equal within ``velocity_tolerance`` m/s
    (float32 rounding of two computations of the same function)."""

    velocity_tolerance = 1e-4

    def __init__(self, model, session):
        self.model, self.session = model, session
        self.value_policy = isinstance(model.policy, ValuePolicy)
        self.states = 0
        self.mismatches: list = []

    def predict(self, obs, deterministic: bool = True):
        actions, _ = self.model.predict(obs, deterministic=True)
        actions = np.asarray(actions)
        outputs = session_outputs(self.session, obs)
        self.states += len(actions)
        if actions.ndim == 2:  # velocity actions
            gap = np.abs(outputs[0] - actions).max(axis=1)
            for i in np.flatnonzero(gap > self.velocity_tolerance):
                self.mismatches.append(
                    {"torch_action": actions[i].tolist(), "onnx_action": outputs[0][i].tolist(), "gap": float(gap[i])}
                )
            return actions, None
        scores, a_onnx = outputs
        differ = np.flatnonzero(a_onnx != actions)
        if len(differ) and not self.value_policy:
            for i in differ:
                self.mismatches.append(
                    {
                        "torch_action": int(actions[i]),
                        "onnx_action": int(a_onnx[i]),
                        "onnx_score_gap": float(scores[i, a_onnx[i]] - scores[i, actions[i]]),
                    }
                )
        elif len(differ):
            sub = {k: np.asarray(v)[differ] for k, v in obs.items()}
            q_torch = policy_q_values(self.model.policy, sub)
            for row, i in enumerate(differ):
                a_t, a_o = int(actions[i]), int(a_onnx[i])
                self.mismatches.append(
                    {
                        "torch_action": a_t,
                        "onnx_action": a_o,
                        "torch_q_gap": float(q_torch[row, a_t] - q_torch[row, a_o]),
                        "onnx_q_gap": float(scores[i, a_o] - scores[i, a_t]),
                        "max_abs_q_diff": float(np.abs(q_torch[row] - scores[i]).max()),
                    }
                )
        return actions, None


def action_parity(
    model: Any, onnx_path: str | Path, env: Any = "CrowdNav/CircleCrossing-v0", episodes: int = 500, **evaluate_kwargs
) -> Dict[str, Any]:
    """The ONNX graph against the torch model on every state the torch model visits.

    Runs :func:`sb3_crowd.evaluation.evaluate` with ``model.predict`` (deterministic, env with
    ``lookahead="linear"``) on ``episodes`` reference cases and, on each state, the exported
    file's action. ``model``: a DVL, PPO, A2C, DQN or SAC model (or its path, or a shipped name).
    Returns ``states``, ``equal``, ``share`` (equal / states), ``mismatches`` (per differing
    state: both actions and, for a value policy, the torch Q gap ``Q_torch(a_torch) -
    Q_torch(a_onnx)``, the ONNX one and the largest |ΔQ| of the state) and ``metrics`` (the
    evaluation's rows, without records).
    """
    from sb3_crowd.evaluation import evaluate
    from sb3_crowd.models import model_env_kwargs

    loaded = load_export_model(model)
    recorder = _ParityRecorder(loaded, inference_session(onnx_path))
    evaluate_kwargs.setdefault("progress", False)
    evaluate_kwargs = {**model_env_kwargs(loaded), **evaluate_kwargs}
    metrics = evaluate(recorder, env, episodes, lookahead="linear", **evaluate_kwargs)
    equal = recorder.states - len(recorder.mismatches)
    return {
        "states": recorder.states,
        "equal": equal,
        "share": equal / recorder.states,
        "mismatches": recorder.mismatches,
        "metrics": {k: v for k, v in metrics.items() if k != "records"},
    }


def closed_loop_evaluate(
    onnx_path: str | Path,
    env: Any = "CrowdNav/CircleCrossing-v0",
    episodes: int = 500,
    *,
    split: str = "test",
    first_case: int = 0,
    shuffle: bool = True,
    seed: int = 0,
    controller_kwargs: Optional[Dict[str, Any]] = None,
) -> Dict[str, Any]:
    """:class:`sb3_crowd.deploy.Controller` driving the simulator from positions only.

    Each of the ``episodes`` reference cases gets its own controller, fed every step with the
    robot's pose, velocity and goal and the present humans' positions and radii (never their
    velocities or next states), in an order shuffled at every step when ``shuffle`` (so it must
    associate them itself); its command is the simulator's velocity action. Returns
    ``success_rate``, ``collision_rate``, ``timeout_rate``, ``nav_time`` (mean time of the
    successes, s), ``reward`` (mean discounted return), as :func:`sb3_crowd.evaluation.evaluate`
    defines them, ``episodes``, ``statuses`` (decisions per :class:`~sb3_crowd.deploy.Decision`
    status) and ``records`` (per case: ``case``, ``event``, ``time``, ``steps``, ``discounted_reward``).
    """
    from crowd_sim.env import CrowdNavVectorEnv, env_config
    from sb3_crowd.deploy import Controller
    from sb3_crowd.paper import GAMMA

    session = inference_session(onnx_path)
    kwargs = dict(controller_kwargs or {})
    controllers = [Controller(session, **kwargs) for _ in range(int(episodes))]
    config = env_config(env, action_type="velocity")
    if config.kinematics != controllers[0].kinematics:
        raise ValueError(
            f"the env's kinematics {config.kinematics!r} differ from the model's {controllers[0].kinematics!r}"
        )
    n = len(controllers)
    cases = np.arange(first_case, first_case + n)
    venv = CrowdNavVectorEnv(num_envs=n, config=config, autoreset=False)
    venv.reset(options={"split": split, "cases": cases})
    world = venv.world
    rng = np.random.default_rng(seed)
    active = np.ones(n, dtype=bool)
    ret, end_time = np.zeros(n), np.zeros(n)
    steps = np.zeros(n, dtype=np.int64)
    event = np.array(["none"] * n, dtype=object)
    statuses: Dict[str, int] = {}
    dt, v_pref = config.time_step, world.robot_v_pref.copy()
    while active.any():
        actions = np.zeros((n, 2))
        for i in np.flatnonzero(active):
            present = np.flatnonzero(world.human_mask[i])
            if shuffle:
                present = rng.permutation(present)
            pose = (world.robot_pos[i, 0], world.robot_pos[i, 1], world.robot_theta[i])
            actions[i] = controllers[i].act(
                pose,
                world.robot_vel[i],
                world.robot_goal[i],
                world.human_pos[i, present],
                world.human_radius[i, present],
                world.time[i],
            )
            status = controllers[i].last.status
            statuses[status] = statuses.get(status, 0) + 1
        _, reward, terminated, truncated, info = venv.step(actions)
        a = active
        ret[a] += reward[a] * np.power(GAMMA, steps[a] * dt * v_pref[a])
        steps[a] += 1
        done = a & (terminated | truncated)
        event[done] = info["event"][done]
        end_time[done] = info["time"][done]
        active = a & ~done
    venv.close()
    success = event == "success"
    return {
        "success_rate": float(success.mean()),
        "collision_rate": float((event == "collision").mean()),
        "timeout_rate": float((event == "timeout").mean()),
        "nav_time": float(end_time[success].mean()) if success.any() else None,
        "reward": float(ret.mean()),
        "episodes": n,
        "statuses": statuses,
        "records": [
            {
                "case": int(cases[i]),
                "event": str(event[i]),
                "time": float(end_time[i]),
                "steps": int(steps[i]),
                "discounted_reward": float(ret[i]),
            }
            for i in range(n)
        ],
    }
