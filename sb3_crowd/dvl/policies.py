"""Value policies for deep V-learning: V(s) networks that act by one-step lookahead.

A :class:`ValuePolicy` holds a value network V (a crowd features extractor followed by the
planning module f_v) and its target copy. It acts as the paper does (Section III-A): for every
action a of the discrete set, the robot's next state s'_a is its state propagated by a, the
humans' next states come from the observation's ``humans_next`` (the simulator's true next states,
or constant-velocity predictions with ``lookahead="linear"``), the reward R(s, a) comes from the
simulator's own reward function (:func:`crowd_sim.world.step_reward`), and

    a* = argmax_a  R(s, a) + γ^{dt·v_pref} V(s'_a),

all 81 actions of all observations evaluated in one batched forward pass.

**A crowd of zero.** The value networks only ever see observations with humans while they
train, so what they give for an observation without any (``humans_mask`` all 0) is arbitrary (a
robot alone would walk away from its goal on it). For such an observation V is not learned but
exact (:func:`empty_crowd_value`): with nobody to avoid, the best the robot can do under the
paper's reward is to go straight to its goal at v_pref, so V(s) is the success reward discounted
by the time that takes (docs/robustness.md, "A crowd of zero"). Observations with at least one
human are evaluated exactly as before.
"""

from __future__ import annotations

import contextlib
from typing import Any, Dict, Iterator, Optional, Sequence, Tuple, Type

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BaseModel, BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from crowd_sim.config import CrowdNavConfig
from crowd_sim.fields import ROBOT
from crowd_sim.world import EVENT_COLLISION, EVENT_SUCCESS, action_table, observed_action_outcomes
from sb3_crowd.dvl import lookahead as compiled
from sb3_crowd.extractors import (
    OBSTACLE_KEYS,
    JointStateExtractor,
    LMSARLExtractor,
    LSTMRLExtractor,
    SARLExtractor,
    SARLObstaclesExtractor,
    mlp,
    obstacle_keys_error,
)
from sb3_crowd.paper import GAMMA
from sb3_crowd.state import JOINT_STATE_DIM, SELF_STATE_DIM, _robot_frame, local_maps

#: What :func:`~crowd_sim.world.observed_action_outcomes` reads of an observation.
_OUTCOME_KEYS = ("robot", "humans", "humans_next", "humans_mask", *OBSTACLE_KEYS)
#: Hidden sizes of the planning module f_v (its output layer of size 1 is added).
PLANNING_DIMS = (150, 100, 100)
#: The precisions the lookahead's hidden layers can run in (:meth:`ValueNetwork.lookahead_precision`).
#: bfloat16 keeps float32's range with an 8-bit mantissa; CPUs with bf16 instructions (AVX512-BF16,
#: AMX) multiply it about twice as fast as float32 (results/lookahead_precision.md).
LOOKAHEAD_PRECISIONS = {"float32": th.float32, "bfloat16": th.bfloat16}
#: The setting that picks a precision per network and machine (:func:`resolve_lookahead_precision`).
AUTO_PRECISION = "auto"
#: Observations per lookahead forward pass (× 81 actions × humans rows); larger batches are split.
LOOKAHEAD_CHUNK = 32


def empty_crowd_value(robot: th.Tensor, config: CrowdNavConfig, gamma: float) -> th.Tensor:
    """The exact value V(s) ``[batch]`` of robots ``[batch, 9]`` (``obs["robot"]``) alone in the world.

    Under the paper's reward (docs/settings.md "Reward") a robot without humans around only
    collects the success reward, so its value is that reward discounted by the time t to reach
    the goal at v_pref, with the discount of DVL, γ^{t·v_pref} (γ^{Δt·v_pref} per step):

        V(s) = success_reward · γ^{v_pref·t},   t = (d_g − r)₊ / v_pref + t_turn,

    i.e. γ to the power of the distance left to cover, (d_g − r)₊ (m; the episode succeeds once
    the robot is within its radius r of the goal). A unicycle robot must first turn towards the
    goal: t_turn = Δt · (|φ| − ω)₊ / ω for a heading error φ and a largest rotation per step ω
    (the action table's, π/4). This is the continuous-time value of the straight path; the
    discrete one rounds the step count, γ^{v_pref·Δt·⌊(d_g − r)/(v_pref·Δt)⌋}, which is
    larger by less than one step's discount γ^{Δt·v_pref} and piecewise constant, so it would tie
    every action that arrives in the same number of steps; the continuous one orders the actions
    of a one-step lookahead strictly by the distance (and heading) they leave.
    """
    dx = robot[:, ROBOT.gx] - robot[:, ROBOT.px]
    dy = robot[:, ROBOT.gy] - robot[:, ROBOT.py]
    left = (th.sqrt(dx * dx + dy * dy) - robot[:, ROBOT.radius]).clamp(min=0.0)  # m
    if config.kinematics != "holonomic":
        table = action_table(config)
        omega = float(np.abs(table[1:, 1]).max()) if len(table) > 1 else 0.0
        if omega > 0:
            heading = th.remainder(robot[:, ROBOT.theta] - th.atan2(dy, dx) + np.pi, 2 * np.pi) - np.pi
            turn_steps = ((heading.abs() - omega).clamp(min=0.0) / omega) * config.time_step
            left = left + robot[:, ROBOT.v_pref] * turn_steps  # the distance v_pref covers while turning
    return config.success_reward * th.pow(th.as_tensor(float(gamma), dtype=robot.dtype, device=robot.device), left)


# -- the lookahead's joint states ------------------------------------------------------------------
def lookahead_joint_state(
    robot_next: th.Tensor, humans: th.Tensor, mask: th.Tensor, holonomic: bool = True
) -> Tuple[th.Tensor, th.Tensor]:
    """Joint states ``[b·A, H, 13]`` and self states ``[b·A, 6]`` of the lookahead's next states.

    ``robot_next``: ``[b, A, 9]`` (the robot after each action a); ``humans``: ``[b, H, 5]``,
    ``mask``: ``[b, H]`` (the humans' next states, the same for every action). The result is
    :func:`sb3_crowd.state.joint_state` and :func:`sb3_crowd.state.self_state` of the flattened
    ``[b·A, ...]`` next observations, value for value (the same formulas on the same numbers, and
    the rotation's atan2/cos/sin on the same contiguous ``[b·A]`` layout), without copying the
    humans for every action first: their part of the joint state broadcasts against the robot's.

    What depends on the action: the robot-centric frame (origin at the robot's next position,
    x axis toward the goal from there), hence every rotated human field; only the humans' radii
    and the sums of radii do not. So the humans' embeddings φ_e(s'_a, w_i) are per (action, human)
    and cannot be computed once per human.
    """
    b, n_a, _ = robot_next.shape
    h = humans.shape[1]
    flat = robot_next.reshape(b * n_a, robot_next.shape[2])
    if _compiled(robot_next, humans, mask):
        return _compiled_joint_state(flat, humans, mask, holonomic)
    cos, sin, rot, d_g = _robot_frame(flat)  # [b·A, 1]
    col = flat.unbind(1)  # the robot's fields, [b·A] each
    # self_state's formulas on _robot_frame's values (it would compute the frame a second time).
    vx, vy = col[ROBOT.vx][:, None], col[ROBOT.vy][:, None]
    theta = th.zeros_like(d_g) if holonomic else col[ROBOT.theta][:, None] - rot
    s = th.cat(
        (d_g, col[ROBOT.v_pref][:, None], theta, col[ROBOT.radius][:, None], vx * cos + vy * sin, vy * cos - vx * sin),
        1,
    )
    cos, sin = cos.reshape(b, n_a, 1), sin.reshape(b, n_a, 1)
    hx, hy, hvx, hvy, radius = humans[:, None].unbind(3)  # [b, 1, H] each
    rel_x = hx - col[ROBOT.px].reshape(b, n_a, 1)  # [b, A, H]
    rel_y = hy - col[ROBOT.py].reshape(b, n_a, 1)
    shape = (b, n_a, h)
    w = (
        rel_x * cos + rel_y * sin,
        rel_y * cos - rel_x * sin,
        (hvx * cos + hvy * sin).expand(shape),
        (hvy * cos - hvx * sin).expand(shape),
        radius.expand(shape),
        th.sqrt(rel_x * rel_x + rel_y * rel_y),
        (radius + col[ROBOT.radius].reshape(b, n_a, 1)).expand(shape),
    )
    state = th.cat((s.reshape(b, n_a, 1, s.shape[1]).expand(b, n_a, h, s.shape[1]), th.stack(w, dim=3)), dim=3)
    state = state * mask[:, None, :, None].to(state.dtype)
    return state.reshape(b * n_a, h, state.shape[3]), s


def _compiled(*tensors: th.Tensor) -> bool:
    """Whether the compiled lookahead (:mod:`sb3_crowd.dvl.lookahead`) takes these tensors: float32
    on the CPU, outside autograd (numba reads their memory as numpy arrays)."""
    return all(t.dtype == th.float32 and t.device.type == "cpu" and not t.requires_grad for t in tensors)


def _compiled_joint_state(flat: th.Tensor, humans: th.Tensor, mask: th.Tensor, holonomic: bool):
    """:func:`lookahead_joint_state` of ``flat`` ``[b·A, 9]`` next robots by the compiled kernels;
    the frame's angle, cosine and sine and the square roots by torch, as
    :func:`sb3_crowd.state._robot_frame` and :func:`sb3_crowd.state.joint_state` compute them (the
    same operations on arrays of the same layout)."""
    n, h = flat.shape[0], humans.shape[1]
    robot, people = flat.contiguous().numpy(), humans.contiguous().numpy()
    dx, dy, goal_sq = (np.empty((n, 1), np.float32) for _ in range(3))
    dist_sq = np.empty((n, h), np.float32)
    compiled.frame_parts(robot, people, dx, dy, goal_sq, dist_sq)
    rot = th.atan2(th.from_numpy(dy), th.from_numpy(dx))
    cos, sin = th.cos(rot), th.sin(rot)
    d_g, dist = th.sqrt(th.from_numpy(goal_sq)), th.sqrt(th.from_numpy(dist_sq))
    state = np.empty((n, h, JOINT_STATE_DIM), np.float32)
    s = np.empty((n, SELF_STATE_DIM), np.float32)
    arrays = (rot, cos, sin, d_g, dist)
    compiled.joint_states(
        robot, *(x.numpy() for x in arrays), people, mask.contiguous().numpy(), bool(holonomic), state, s
    )
    return th.from_numpy(state), th.from_numpy(s)


class ValueNetwork(BaseModel):
    """V(s): features extractor → planning module f_v → one value per observation ``[batch]``.

    With ``crowd_config`` and ``gamma`` given (as :class:`ValuePolicy` does), an observation without
    any human gets :func:`empty_crowd_value` instead of f_v's output.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        net_arch: Sequence[int] = PLANNING_DIMS,
        normalize_images: bool = False,
        crowd_config: Optional[CrowdNavConfig] = None,
        gamma: Optional[float] = None,
    ):
        super().__init__(
            observation_space, action_space, features_extractor=features_extractor, normalize_images=normalize_images
        )
        self.net_arch = list(net_arch)
        self.planning = mlp(features_dim, [*self.net_arch, 1])  # f_v
        self.crowd_config = crowd_config
        self.gamma = gamma

    def forward(self, obs: PyTorchObs) -> th.Tensor:
        return self.value_of_features(obs, self.extract_features(obs, self.features_extractor))

    def value_of_features(self, obs: PyTorchObs, features: th.Tensor) -> th.Tensor:
        """V ``[batch]`` from the extractor's ``features`` of ``obs`` (``obs`` needs only
        ``robot`` and the masks here)."""
        return self.with_empty_crowds(obs, self.planning(features).squeeze(-1))

    def lookahead_values(self, robot_next: th.Tensor, humans: th.Tensor, mask: th.Tensor) -> Optional[th.Tensor]:
        """V(s'_a) ``[b·A]`` of the next states of a lookahead without obstacles, or ``None``
        for an extractor this does not know (then the caller evaluates the expanded observations).

        ``robot_next`` ``[b, A, 9]``, ``humans`` ``[b, H, 5]`` and ``mask`` ``[b, H]`` as
        :func:`lookahead_joint_state` takes them. Equal, value for value, to this network's
        ``forward`` on the ``[b·A, ...]`` observations (robot_next, the humans and mask repeated
        for every action), with the joint states built by broadcasting instead of from copies and
        an LM-SARL local map (which depends on the humans only) computed once per observation.
        """
        ex = self.features_extractor
        kind = _lookahead_kind(ex)
        if kind is None:
            return None
        b, n_a = robot_next.shape[:2]
        state, s = lookahead_joint_state(robot_next, humans, mask, ex.holonomic)
        h = humans.shape[1]
        flat_mask = mask[:, None].expand(b, n_a, h).reshape(b * n_a, h)
        present = flat_mask > 0.5
        if kind == "attention":
            if ex.local_map:
                maps = local_maps(humans, mask)  # [b, H, 48]
                maps = maps[:, None].expand(b, n_a, *maps.shape[1:]).reshape(b * n_a, h, maps.shape[2])
                state = th.cat([state, maps], dim=2)
            if _plain_attention(self):
                # Everyone present (the usual decision): the masks' operations are identities.
                everyone = bool(present.all())
                with _hidden_precision(self.lookahead_dtype, state.device.type):
                    features = th.cat([s, _attention_pool(ex, state, present, everyone)], dim=1)
                    value = _layers(self.planning, features).squeeze(-1)
                if everyone:
                    return value
                obs = {"robot": robot_next.reshape(b * n_a, robot_next.shape[2]), "humans_mask": flat_mask}
                return self.with_empty_crowds(obs, value)
            features = th.cat([s, ex.pool(state, present)], dim=1)
        elif kind == "lstm":
            features = th.cat([s, ex.encode(state, present)], dim=1)
        else:
            features = state
        obs = {"robot": robot_next.reshape(b * n_a, robot_next.shape[2]), "humans_mask": flat_mask}
        return self.value_of_features(obs, features)

    #: The dtype of the lookahead's hidden layers (:meth:`lookahead_precision`); float32 outside it.
    lookahead_dtype: th.dtype = th.float32

    @contextlib.contextmanager
    def lookahead_precision(self, precision: str) -> Iterator[None]:
        """Within the block, :meth:`lookahead_values` runs the hidden layers of SARL's and
        LM-SARL's attention value network in ``precision`` (a key of :data:`LOOKAHEAD_PRECISIONS`)
        under ``torch.autocast``; the two layers with one output (the attention scores and V itself)
        stay in float32, so V's values are not rounded to bfloat16's steps of about 0.001, which
        would tie neighbouring actions. Everything else (``forward``, the TD updates, gradients)
        is untouched. A ``ValueError`` for another network or an unknown precision.
        """
        dtype = check_lookahead_precision(precision, self)
        previous = self.lookahead_dtype
        self.lookahead_dtype = dtype
        try:
            yield
        finally:
            self.lookahead_dtype = previous

    def with_empty_crowds(self, obs: PyTorchObs, value: th.Tensor) -> th.Tensor:
        """``value`` ``[batch]`` with the rows of observations without humans set to
        :func:`empty_crowd_value` (unchanged without a crowd config)."""
        if self.crowd_config is None or self.gamma is None:
            return value
        present = self.occupied(obs)
        if bool(present.all()):
            return value
        return th.where(present, value, empty_crowd_value(obs["robot"], self.crowd_config, self.gamma).to(value.dtype))

    def occupied(self, obs: PyTorchObs) -> th.Tensor:
        """``[batch]`` bool: observations whose value is learned, not :func:`empty_crowd_value`
        (those with at least one human)."""
        return (obs["humans_mask"] > 0.5).any(dim=1)


def check_lookahead_precision(precision: str, net: "ValueNetwork") -> th.dtype:
    """The dtype of ``precision`` for ``net``'s lookahead, or a ``ValueError``: an unknown name, or
    a reduced precision for a network other than SARL's or LM-SARL's attention (the only one whose
    lookahead keeps its output layers in float32)."""
    if precision not in LOOKAHEAD_PRECISIONS:
        names = sorted([*LOOKAHEAD_PRECISIONS, AUTO_PRECISION])
        raise ValueError(f"lookahead_precision must be one of {names}, got {precision!r}")
    dtype = LOOKAHEAD_PRECISIONS[precision]
    if dtype != th.float32 and not (_lookahead_kind(net.features_extractor) == "attention" and _plain_attention(net)):
        raise ValueError(
            f"lookahead_precision={precision!r} is for SARL's and LM-SARL's attention value networks, "
            f"not {type(net.features_extractor).__name__}: use 'float32'"
        )
    return dtype


def native_bfloat16(device_type: str = "cpu") -> bool:
    """Whether ``device_type`` multiplies bfloat16 in hardware: a CPU with AVX512-BF16 or AMX (as
    oneDNN, torch's CPU kernels, reports it), a CUDA GPU torch says supports it. Elsewhere torch
    emulates bfloat16, more slowly than float32."""
    try:
        if device_type == "cuda":
            return bool(th.cuda.is_available() and th.cuda.is_bf16_supported())
        check = getattr(th.ops.mkldnn, "_is_mkldnn_bf16_supported", None)
        return bool(device_type == "cpu" and th.backends.mkldnn.is_available() and check is not None and check())
    except (RuntimeError, AttributeError):
        return False


def resolve_lookahead_precision(precision: str, net: "ValueNetwork") -> str:
    """The precision ``net``'s lookahead runs in for the setting ``precision``: ``"auto"`` is
    ``"bfloat16"`` for SARL's and LM-SARL's attention network on a device with
    :func:`native_bfloat16`, ``"float32"`` for any other network or device; ``"float32"`` and
    ``"bfloat16"`` are themselves (:func:`check_lookahead_precision`)."""
    if precision == AUTO_PRECISION:
        device = next(net.parameters()).device.type
        fits = _lookahead_kind(net.features_extractor) == "attention" and _plain_attention(net)
        return "bfloat16" if fits and native_bfloat16(device) else "float32"
    check_lookahead_precision(precision, net)
    return precision


def _hidden_precision(dtype: th.dtype, device_type: str):
    """``torch.autocast`` to ``dtype`` (nothing for float32)."""
    if dtype == th.float32:
        return contextlib.nullcontext()
    return th.autocast(device_type, dtype=dtype)


def _layers(sequence: nn.Sequential, x: th.Tensor) -> th.Tensor:
    """``sequence(x)`` for an :func:`~sb3_crowd.extractors.mlp`, its layers' functions called
    directly (the same operations without a module call per layer). Under autocast
    (:meth:`ValueNetwork.lookahead_precision`) a layer with one output runs in float32."""
    for layer in sequence:
        kind = type(layer)
        if kind is nn.Linear:
            if layer.out_features == 1 and x.dtype != layer.weight.dtype:
                with th.autocast(x.device.type, enabled=False):
                    x = nn.functional.linear(x.to(layer.weight.dtype), layer.weight, layer.bias)
                continue
            x = nn.functional.linear(x, layer.weight, layer.bias)
        elif kind is nn.ReLU:
            x = th.relu_(x) if layer.inplace else th.relu(x)
        else:
            x = layer(x)
    return x


def _plain_attention(net: "ValueNetwork") -> bool:
    """Whether ``net`` is a :class:`ValueNetwork` whose attention extractor's pooling and value
    head are SARLExtractor's and ValueNetwork's own (then :func:`_attention_pool` is its pooling)."""
    ex, cls = net.features_extractor, type(net)
    return (
        cls.value_of_features is ValueNetwork.value_of_features
        and cls.with_empty_crowds is ValueNetwork.with_empty_crowds
        and cls.occupied is ValueNetwork.occupied
        and all(getattr(type(ex), name) is getattr(SARLExtractor, name) for name in _POOLING)
    )


_POOLING = ("pool", "pool_embeddings", "attention_scores")


def _attention_pool(ex: SARLExtractor, state: th.Tensor, present: th.Tensor, everyone: bool) -> th.Tensor:
    """:meth:`SARLExtractor.pool` of joint states ``state`` ``[N, H, in]`` (``present`` ``[N, H]``),
    value for value: the same operations, through :func:`_layers`, without the masks' where
    ``everyone`` is present (multiplying by 1, filling and selecting nothing)."""
    e = _layers(ex.embedding, state)
    h = _layers(ex.interaction, e)
    if everyone:
        mean_e = e.sum(dim=1, keepdim=True) / float(e.shape[1])
    else:
        m = present[..., None].to(e.dtype)
        mean_e = (e * m).sum(dim=1, keepdim=True) / m.sum(dim=1, keepdim=True).clamp(min=1.0)
    first = ex.attention[0]
    d = e.shape[-1]
    hidden = nn.functional.linear(e, first.weight[:, :d])
    hidden += nn.functional.linear(mean_e, first.weight[:, d:], first.bias)
    scores = _layers(ex.attention[1:], hidden).squeeze(-1)
    if everyone:
        weights = th.softmax(scores, dim=1)
    else:
        weights = th.softmax(scores.masked_fill(~present, float("-inf")), dim=1)
        weights = th.where(present, weights, th.zeros_like(weights))
    ex.attention_weights = weights.detach()
    return (weights[..., None] * h).sum(dim=1)


def _lookahead_kind(extractor: BaseFeaturesExtractor) -> Optional[str]:
    """How :meth:`ValueNetwork.lookahead_values` evaluates ``extractor``'s features: ``"attention"``
    (SARL, LM-SARL), ``"lstm"`` (LSTM-RL), ``"joint"`` (CADRL's joint states) or ``None`` (any
    other extractor, a subclass with its own ``forward``, or one reading another humans key:
    evaluated on the expanded observations)."""
    if getattr(extractor, "humans_key", None) != "humans":
        return None
    if isinstance(extractor, SARLExtractor) and type(extractor).forward is SARLExtractor.forward:
        return "attention"
    if type(extractor) is LSTMRLExtractor:
        return "lstm"
    if type(extractor) is JointStateExtractor:
        return "joint"
    return None


class ObstacleValueNetwork(ValueNetwork):
    """:class:`ValueNetwork` for a world with static obstacles: a robot without humans around but
    with obstacle edges in view still has something to avoid, so the exact empty-crowd value is
    used only when it observes neither a human nor an edge."""

    def occupied(self, obs: PyTorchObs) -> th.Tensor:
        return super().occupied(obs) | (obs["obstacles_mask"] > 0.5).any(dim=1)


class MaximinValueNetwork(ValueNetwork):
    """CADRL's crowd value: V(s) = min_i f_v(s, w_i), a pairwise network over each present human."""

    def value_of_features(self, obs: PyTorchObs, features: th.Tensor) -> th.Tensor:
        states = features  # [batch, humans, 13]
        values = self.planning(states).squeeze(-1)  # [batch, humans]
        mask = obs["humans_mask"] > 0.5
        values = th.where(mask, values, th.full_like(values, float("inf")))
        if values.shape[1] == 0:  # no human slot at all
            return self.with_empty_crowds(obs, values.new_zeros(values.shape[0]))
        value = values.min(dim=1).values
        if self.crowd_config is None or self.gamma is None:
            return th.where(mask.any(dim=1), value, self.planning(th.zeros_like(states[:, 0])).squeeze(-1))
        return self.with_empty_crowds(obs, value)


def _planning_factor(value: Optional[float]) -> Optional[float]:
    """``planning_discomfort_factor`` checked: ``None`` or a finite number >= 0."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"planning_discomfort_factor must be a number or None, got {value!r}")
    value = float(value)
    if not np.isfinite(value) or value < 0:
        raise ValueError(f"planning_discomfort_factor must be finite and >= 0, got {value}")
    return value


class ValuePolicy(BasePolicy):
    """Deep V-learning policy: value network + target network + one-step lookahead.

    :param observation_space: a ``crowd_sim`` Dict observation space.
    :param action_space: ``Discrete(n)``: the crowd env's discrete action set.
    :param lr_schedule: learning-rate schedule (SB3).
    :param net_arch: hidden sizes of the planning module f_v (150, 100, 100).
    :param features_extractor_class: the crowd extractor (SARL by default).
    :param crowd_config: the env's :class:`CrowdNavConfig` (or its dict): action set, time
        step and reward function of the lookahead. :class:`sb3_crowd.DVL` fills it in from the
        env and saves it with the model.
    :param gamma: discount γ (per second at v_pref = 1: the lookahead uses γ^{dt·v_pref}).
    :param bootstrap_terminal: add γ̄ V(s'_a) also for actions whose reward ends the episode
        (collision, success), as the authors' code does; ``False`` (default) counts only their
        reward, which is what the TD targets learn.
    :param planning_discomfort_factor: the discomfort penalty factor of the lookahead's reward
        R(s, a), the one the policy plans with (``None``, the default: the env's
        ``discomfort_penalty_factor``, as in the paper). It changes only the choice of action: the
        TD targets learn the rewards the env gave, and evaluation reports the env's reward. Not in
        the paper; docs/training.md "Planning with a discomfort penalty" says what it does.

    A policy class with ``reads_obstacles = True`` (:class:`SARLObstaclesPolicy`) also looks at
    the static obstacles of its observations (``obstacles``, ``obstacles_mask``): s'_a keeps the
    observed edges (they are static), and R(s, a) counts an action whose move touches one as the
    simulator does (:func:`crowd_sim.obstacles.swept_disc_hits`, merged by
    :func:`crowd_sim.world.apply_obstacle_collisions`: the collision penalty, the episode ends).
    """

    #: Whether the lookahead reads the observation's static obstacles (see the class docstring).
    reads_obstacles = False

    value_net: ValueNetwork
    value_net_target: ValueNetwork

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        net_arch: Optional[Sequence[int]] = None,
        features_extractor_class: Type[BaseFeaturesExtractor] = SARLExtractor,
        features_extractor_kwargs: Optional[Dict[str, Any]] = None,
        normalize_images: bool = False,
        optimizer_class: Type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: Optional[Dict[str, Any]] = None,
        crowd_config: Optional[Dict[str, Any] | CrowdNavConfig] = None,
        gamma: float = GAMMA,
        bootstrap_terminal: bool = False,
        planning_discomfort_factor: Optional[float] = None,
    ):
        if crowd_config is None:
            crowd_config = CrowdNavConfig()
        if isinstance(crowd_config, dict):
            crowd_config = CrowdNavConfig(**crowd_config)
        self.crowd_config = crowd_config
        self.set_planning_discomfort_factor(planning_discomfort_factor)
        if not isinstance(action_space, spaces.Discrete) or action_space.n != crowd_config.n_actions:
            raise ValueError(
                f"ValuePolicy needs the crowd env's Discrete({crowd_config.n_actions}) action space "
                f"(action_type='discrete'), got {action_space}"
            )
        features_extractor_kwargs = dict(features_extractor_kwargs or {})
        if issubclass(features_extractor_class, (SARLExtractor, LSTMRLExtractor, JointStateExtractor)):
            features_extractor_kwargs.setdefault("holonomic", crowd_config.kinematics == "holonomic")
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            normalize_images=normalize_images,
        )
        self.net_arch = list(PLANNING_DIMS if net_arch is None else net_arch)
        self.gamma = float(gamma)
        self.bootstrap_terminal = bool(bootstrap_terminal)
        table = action_table(crowd_config)
        self.register_buffer("action_speed", th.as_tensor(table[:, 0], dtype=th.float32), persistent=False)
        self.register_buffer("action_angle", th.as_tensor(table[:, 1], dtype=th.float32), persistent=False)
        # A holonomic action's velocity does not depend on the state: computed once, as next_robot
        # would compute it ([1, A, 2], float32).
        speed, angle = self.action_speed[None, :], self.action_angle[None, :]
        velocities = th.stack([speed * th.cos(angle), speed * th.sin(angle)], dim=2)
        self.register_buffer("holonomic_velocities", velocities, persistent=False)
        self._build(lr_schedule)

    def set_planning_discomfort_factor(self, factor: Optional[float]) -> None:
        """Plan with discomfort penalty factor ``factor`` from now on (``None``: the env's); also
        for a trained model (``model.policy.set_planning_discomfort_factor(2.0)``), whose network
        does not change. Sets :attr:`planning_config`, the config of the lookahead's reward."""
        self.planning_discomfort_factor = _planning_factor(factor)
        c = self.crowd_config
        self.planning_config = (
            c if factor is None else c.replace(discomfort_penalty_factor=self.planning_discomfort_factor)
        )

    @property
    def _holonomic_steps(self) -> Tuple[np.ndarray, np.ndarray]:
        """The holonomic actions' velocities and their moves velocity · dt ``[A, 2]`` (float32, as
        :meth:`next_robot` multiplies them), for :func:`~sb3_crowd.dvl.lookahead.holonomic_next_robot`."""
        vel = self.holonomic_velocities[0]
        cached = getattr(self, "_steps_cache", None)
        if cached is None or cached[0] is not vel:
            steps = (vel.numpy(), (vel * self.crowd_config.time_step).numpy())
            self._steps_cache = cached = (vel, steps)
        return cached[1]

    def _build(self, lr_schedule: Schedule) -> None:
        self.value_net = self.make_value_net()
        self.value_net_target = self.make_value_net()
        self.value_net_target.load_state_dict(self.value_net.state_dict())
        self.value_net_target.set_training_mode(False)
        self.optimizer = self.optimizer_class(self.value_net.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    value_network_class = ValueNetwork

    def make_value_net(self) -> ValueNetwork:
        extractor = self.make_features_extractor()
        return self.value_network_class(
            self.observation_space,
            self.action_space,
            extractor,
            extractor.features_dim,
            self.net_arch,
            crowd_config=self.crowd_config,
            gamma=self.gamma,
        ).to(self.device)

    # -- the lookahead ------------------------------------------------------------------------
    def next_robot(self, robot: th.Tensor) -> Tuple[th.Tensor, th.Tensor]:
        """The robot after every action: ``(vel [b, A, 2], robot_next [b, A, 9])`` from ``obs["robot"]``
        ``[b, 9]``: s'_a is the robot moved by action a (holonomic: the action's velocity; unicycle:
        turn, then move along the new heading, wrapped like the simulator's); every other field
        (radius, goal, v_pref) carries over."""
        c = self.crowd_config
        b, n_a = robot.shape[0], self.action_speed.shape[0]
        if c.kinematics == "holonomic" and _compiled(robot, self.holonomic_velocities):
            robot_next = np.empty((b, n_a, robot.shape[1]), np.float32)
            compiled.holonomic_next_robot(robot.contiguous().numpy(), *self._holonomic_steps, robot_next)
            return self.holonomic_velocities.expand(b, n_a, 2), th.from_numpy(robot_next)
        theta = robot[:, ROBOT.theta, None]
        if c.kinematics == "holonomic" and robot.dtype == th.float32:  # the actions' fixed velocities
            vel, new_theta = self.holonomic_velocities.expand(b, n_a, 2), theta.expand(b, n_a)
        else:
            speed = self.action_speed.to(robot.dtype)[None, :]  # [1, A]
            angle = self.action_angle.to(robot.dtype)[None, :]
            if c.kinematics == "holonomic":
                direction, new_theta = angle.expand(b, -1), theta.expand(b, n_a)
            else:
                new_theta = th.remainder(theta + angle, 2 * np.pi)
                direction = new_theta
            vel = th.stack([speed * th.cos(direction), speed * th.sin(direction)], dim=2)  # [b, A, 2]
        robot_next = robot[:, None].expand(b, n_a, robot.shape[1]).clone()  # [b, A, 9]
        robot_next[..., ROBOT.pos] = robot[:, None, ROBOT.pos] + vel * c.time_step
        robot_next[..., ROBOT.vel] = vel
        robot_next[..., ROBOT.theta] = new_theta
        return vel, robot_next

    def lookahead(self, obs: PyTorchObs) -> Dict[str, th.Tensor]:
        """Next states and rewards of every action: ``next_obs`` with ``[batch·A, ...]`` entries,
        ``reward`` and ``terminal`` ``[batch, A]``, ``discount`` γ^{dt·v_pref} ``[batch, 1]``."""
        robot, humans_next, mask = obs["robot"], obs["humans_next"], obs["humans_mask"]
        if self.reads_obstacles and not all(k in obs for k in OBSTACLE_KEYS):
            raise obstacle_keys_error(obs)
        vel, robot_next = self.next_robot(robot)
        b, n_a = vel.shape[:2]
        reward, event = self._rewards(obs, vel)
        h, f = humans_next.shape[1:]
        next_obs = {
            "robot": robot_next.reshape(b * n_a, robot.shape[1]),
            "humans": humans_next[:, None].expand(b, n_a, h, f).reshape(b * n_a, h, f),
            "humans_mask": mask[:, None].expand(b, n_a, h).reshape(b * n_a, h),
        }
        if self.reads_obstacles:  # static: s'_a sees the edges s saw
            for key in OBSTACLE_KEYS:
                value = obs[key]
                next_obs[key] = value[:, None].expand(b, n_a, *value.shape[1:]).reshape(b * n_a, *value.shape[1:])
        terminal = (event == EVENT_COLLISION) | (event == EVENT_SUCCESS)
        return {"next_obs": next_obs, "reward": reward, "terminal": terminal, "discount": self._discount(robot)}

    def _discount(self, robot: th.Tensor) -> th.Tensor:
        """γ^{dt·v_pref} ``[b, 1]``."""
        dt = self.crowd_config.time_step
        return th.pow(th.as_tensor(self.gamma, dtype=robot.dtype), dt * robot[:, ROBOT.v_pref, None])

    def _rewards(self, obs: PyTorchObs, vel: th.Tensor):
        """R(s, a) ``[batch, A]`` and event codes from the simulator's reward function (numpy,
        float64: the one definition of the reward, called directly rather than copied), with
        :attr:`planning_config`'s reward settings."""
        obs_np = {k: v.detach().cpu().numpy() for k, v in obs.items() if k in _OUTCOME_KEYS}
        if not self.reads_obstacles:
            obs_np = {k: v for k, v in obs_np.items() if k not in OBSTACLE_KEYS}
        reward, event = observed_action_outcomes(self.planning_config, obs_np, vel.detach().cpu().numpy())
        dev = vel.device
        return th.as_tensor(reward, dtype=vel.dtype, device=dev), th.as_tensor(event, device=dev)

    def _lookahead_rewards(self, obs: PyTorchObs, robot_next: th.Tensor) -> Tuple[th.Tensor, th.Tensor]:
        """R(s, a) ``[b, A]`` (``robot_next``'s dtype) and the terminal flags of a lookahead without
        obstacles: :meth:`_rewards`'s values, by the compiled kernel for CPU float32 tensors."""
        robot, humans, mask = obs["robot"], obs["humans"], obs["humans_mask"]
        check = obs["humans_next"] if self.crowd_config.collision_check == "exact" else humans
        if not _compiled(robot, robot_next, humans, check, mask):
            reward, event = self._rewards(obs, robot_next[..., ROBOT.vel])
            return reward, (event == EVENT_COLLISION) | (event == EVENT_SUCCESS)
        b, n_a = robot_next.shape[:2]
        reward, terminal = np.empty((b, n_a)), np.empty((b, n_a), dtype=bool)
        compiled.lookahead_rewards(
            compiled.reward_settings(self.planning_config),
            robot.contiguous().numpy(),
            robot_next.contiguous().numpy(),
            humans.contiguous().numpy(),
            check.contiguous().numpy(),
            mask.contiguous().numpy(),
            reward,
            terminal,
        )
        return th.from_numpy(reward.astype(np.float32)), th.from_numpy(terminal)

    def q_values(self, obs: PyTorchObs, target: bool = False) -> th.Tensor:
        """Q(s, a) = R(s, a) + γ^{dt·v_pref} V(s'_a) for every action: ``[batch, A]``.

        Large batches are evaluated ``LOOKAHEAD_CHUNK`` observations at a time, which keeps the
        activations small (cache-resident, no page-fault churn) without changing the result.
        """
        b = obs["robot"].shape[0]
        if b > LOOKAHEAD_CHUNK:
            return th.cat(
                [
                    self._q_values({k: v[i : i + LOOKAHEAD_CHUNK] for k, v in obs.items()}, target)
                    for i in range(0, b, LOOKAHEAD_CHUNK)
                ]
            )
        return self._q_values(obs, target)

    def _q_values(self, obs: PyTorchObs, target: bool) -> th.Tensor:
        net = self.value_net_target if target else self.value_net
        v_next = None
        if not self.reads_obstacles and obs["robot"].dtype == obs["humans_next"].dtype == th.float32:
            # The next states stay [b, A, ...] + [b, H, ...]: no per-action copy of the humans.
            vel, robot_next = self.next_robot(obs["robot"])
            v_next = net.lookahead_values(robot_next, obs["humans_next"], obs["humans_mask"])
        if v_next is None:
            look = self.lookahead(obs)
            reward, terminal, discount = look["reward"], look["terminal"], look["discount"]
            v_next = net(look["next_obs"])
        else:
            reward, terminal = self._lookahead_rewards(obs, robot_next)
            discount = self._discount(obs["robot"])
        future = discount * v_next.reshape(reward.shape)
        if not self.bootstrap_terminal:
            future = th.where(terminal, th.zeros_like(future), future)
        return reward + future

    def value(self, obs: PyTorchObs, target: bool = False) -> th.Tensor:
        """V(s) ``[batch]``."""
        return (self.value_net_target if target else self.value_net)(obs)

    def forward(self, obs: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        return self._predict(obs, deterministic=deterministic)

    def _predict(self, obs: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        return self.q_values(obs).argmax(dim=1)

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = False):
        """SB3's ``predict``, also for a crowd of another size than the training one.

        Every value network here (attention, LSTM, maximin) is indifferent to the number of human
        slots, so an observation with ``[.., H', 5]`` humans (H' ≠ the space's H, e.g. a model
        trained on 5 humans tested with 20) is evaluated directly; SB3's shape check would reject it.
        Keys the model was not trained with (an obstacle env's ``obstacles`` for a model of the
        empty circle) are not its input and are dropped: such a model simply cannot see them.
        Everything else goes through SB3's ``predict`` unchanged.
        """
        space = self.observation_space
        if (
            isinstance(observation, dict)
            and isinstance(space, spaces.Dict)
            and observation.keys() - space.spaces.keys()
        ):
            observation = {k: v for k, v in observation.items() if k in space.spaces}
        if not self._other_crowd_size(observation):
            obs = self._crowd_obs_to_tensor(observation)
            if obs is None:  # anything unusual: SB3's conversion, checks and errors
                return super().predict(observation, state, episode_start, deterministic)
            obs, batched = obs
            self._eval_mode()
            with th.no_grad():
                actions = self._predict(obs, deterministic=deterministic).cpu().numpy()
            return (actions if batched else actions.squeeze(axis=0)), state
        batched = np.asarray(observation["robot"]).ndim == 2
        obs = {k: th.as_tensor(np.asarray(v), device=self.device) for k, v in observation.items()}
        if not batched:
            obs = {k: v.unsqueeze(0) for k, v in obs.items()}
        self.set_training_mode(False)
        with th.no_grad():
            actions = self._predict(obs, deterministic=deterministic).cpu().numpy()
        return (actions if batched else actions[0]), state

    def _eval_mode(self) -> None:
        """``set_training_mode(False)``, skipped when every module already is in eval mode (the
        recursive switch costs more than a check, once per decision)."""
        net = self.value_net
        cached = getattr(self, "_value_modules", None)
        if cached is None or cached[0] is not net:
            self._value_modules = cached = (net, list(net.modules()))
        if self.training or any(m.training for m in cached[1]):
            self.set_training_mode(False)

    def _crowd_obs_to_tensor(self, observation) -> Optional[Tuple[Dict[str, th.Tensor], bool]]:
        """``(tensors [n, ...], batched)`` of a crowd observation dict of arrays shaped as the
        space says (or with one batch axis in front), as SB3's ``obs_to_tensor`` gives them but
        without its deep copy and per-key checks (a decision's fixed cost); ``None`` for anything
        else (SB3 handles it)."""
        space = self.observation_space
        if (
            not isinstance(observation, dict)
            or not isinstance(space, spaces.Dict)
            or observation.keys() != space.spaces.keys()
        ):
            return None
        batched = None
        for key, value in observation.items():
            if not isinstance(value, np.ndarray):
                return None
            shape = space.spaces[key].shape
            if value.shape == shape:
                this = False
            elif value.shape[1:] == shape and value.ndim == len(shape) + 1:
                this = True
            else:
                return None
            if batched is not None and this != batched:
                return None
            batched = this
        out = {}
        device = self.device  # a search of the parameters: once, not per key
        for key, value in observation.items():
            value = value if value.flags.writeable else value.copy()  # torch warns on read-only arrays
            tensor = th.from_numpy(value) if device.type == "cpu" else th.as_tensor(value, device=device)
            out[key] = tensor if batched else tensor.unsqueeze(0)
        return out, bool(batched)

    def _other_crowd_size(self, observation) -> bool:
        if not isinstance(observation, dict) or not isinstance(self.observation_space, spaces.Dict):
            return False
        space = self.observation_space
        try:
            humans, robot = np.shape(observation["humans"]), np.shape(observation["robot"])
        except KeyError:
            return False
        return (
            robot[-1:] == space["robot"].shape
            and humans[-1:] == space["humans"].shape[-1:]
            and len(humans) >= 2
            and humans[-2] != space["humans"].shape[0]
        )

    @property
    def attention_weights(self) -> Optional[th.Tensor]:
        """The value network's latest attention weights ``[batch, humans]`` (SARL extractors)."""
        return getattr(self.value_net.features_extractor, "attention_weights", None)

    def _get_constructor_parameters(self) -> Dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            net_arch=self.net_arch,
            lr_schedule=self._dummy_schedule,
            optimizer_class=self.optimizer_class,
            optimizer_kwargs=self.optimizer_kwargs,
            features_extractor_class=self.features_extractor_class,
            features_extractor_kwargs=self.features_extractor_kwargs,
            crowd_config=self.crowd_config.to_dict(),
            gamma=self.gamma,
            bootstrap_terminal=self.bootstrap_terminal,
            planning_discomfort_factor=self.planning_discomfort_factor,
        )
        return data

    def set_training_mode(self, mode: bool) -> None:
        self.value_net.set_training_mode(mode)
        self.training = mode


class SARLPolicy(ValuePolicy):
    """SARL: attention over the humans' joint states (paper Section III-B)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("features_extractor_class", SARLExtractor)
        super().__init__(*args, **kwargs)


class LMSARLPolicy(ValuePolicy):
    """LM-SARL: SARL with a local map of the crowd around each human."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("features_extractor_class", LMSARLExtractor)
        super().__init__(*args, **kwargs)


class SARLObstaclesPolicy(ValuePolicy):
    """SARL with static obstacles: :class:`~sb3_crowd.extractors.SARLObstaclesExtractor` (attention
    over the humans and the observed obstacle edges), an obstacle-aware lookahead (an action whose
    step touches an edge is a collision: penalty, terminal) and :class:`ObstacleValueNetwork`.
    Needs an env with obstacles (``CrowdNav/CircleCrossingObstacles-v0``, ``CrowdNav/Corridor-v0``).

    The lookahead decides with the edges of the observation: exactly the simulator's decision when
    they are all the edges the step can reach, which the default ``max_obstacle_segments`` (every
    edge) guarantees; with fewer slots an edge beyond the observed ones goes unseen.
    """

    reads_obstacles = True
    value_network_class = ObstacleValueNetwork

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("features_extractor_class", SARLObstaclesExtractor)
        super().__init__(*args, **kwargs)


class LSTMRLPolicy(ValuePolicy):
    """LSTM-RL: the humans, farthest first, through an LSTM (hidden 50), then f_v."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("features_extractor_class", LSTMRLExtractor)
        super().__init__(*args, **kwargs)


class CADRLPolicy(ValuePolicy):
    """CADRL: a pairwise value network f_v(s, w_i) (150, 100, 100, 1); the crowd's value is the
    minimum over the humans (maximin). Trained with one human, it runs with any number."""

    value_network_class = MaximinValueNetwork

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("features_extractor_class", JointStateExtractor)
        super().__init__(*args, **kwargs)


#: Any crowd extractor (``features_extractor_class`` in policy_kwargs); SARL by default.
MultiInputPolicy = ValuePolicy
