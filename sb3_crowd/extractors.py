"""Stable-Baselines3 features extractors for crowd observations.

``SARLExtractor`` is the paper's SARL (Section III-B) up to the planning module:

- **interaction module**: each human's joint state (robot-centric, 13 numbers, + its 48-number
  local map for LM-SARL) is embedded by φ_e into e_i, and ψ_h turns e_i into the pairwise
  interaction feature h_i;
- **pooling module** (self-attention): ψ_α scores [e_i, mean_k e_k] into α_i; a softmax over the
  present humans gives the weights, and the crowd feature is c = Σ_i softmax(α)_i h_i;
- it returns [s, c]: the robot's self state (6) and c (50), ready for the **planning module**
  f_v (the value head of :class:`sb3_crowd.dvl.policies.ValuePolicy`, or any SB3 policy head).

``SARLObstaclesExtractor`` adds the static obstacle edges of envs with obstacles as entities of
their own (own embedding φ_o, SARL's pooling over humans and edges together).

It plugs into any SB3 algorithm on a crowd env::

    PPO("MultiInputPolicy", env, policy_kwargs=dict(features_extractor_class=SARLExtractor))
"""

from __future__ import annotations

from typing import Dict, Optional, Sequence

import gymnasium as gym
import torch as th
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from sb3_crowd.state import (
    JOINT_STATE,
    JOINT_STATE_DIM,
    LOCAL_MAP_DIM,
    OBSTACLE_STATE_DIM,
    SELF_STATE_DIM,
    observation_joint_state,
    observation_obstacle_state,
    self_state,
)


def mlp(input_dim: int, dims: Sequence[int], last_relu: bool = False) -> nn.Sequential:
    """Linear layers of sizes ``dims`` with ReLU between them (and after the last if asked)."""
    layers = []
    for i, d in enumerate(dims):
        layers.append(nn.Linear(input_dim, d))
        if i < len(dims) - 1 or last_relu:
            layers.append(nn.ReLU(inplace=True))  # in place: no extra activation copy
        input_dim = d
    return nn.Sequential(*layers)


def _check_crowd_space(observation_space: gym.Space) -> None:
    if not isinstance(observation_space, gym.spaces.Dict) or not {"robot", "humans", "humans_mask"} <= set(
        observation_space.spaces
    ):
        raise ValueError(
            "crowd extractors need a crowd_sim Dict observation space with 'robot', 'humans' and "
            f"'humans_mask'; got {observation_space}"
        )


#: The human part w_i of a joint state (after the robot's self state s).
_HUMAN_PART_DIM = JOINT_STATE_DIM - SELF_STATE_DIM


class SARLExtractor(BaseFeaturesExtractor):
    """SARL's interaction and pooling modules: obs → [s, c] ``[batch, 6 + interaction_dims[-1]]``.

    :param observation_space: a ``crowd_sim`` Dict observation space.
    :param local_map: LM-SARL: append each human's 4 × 4 × 3 local map to its joint state.
    :param embedding_dims: φ_e hidden sizes (150, 100) (ReLU after the last layer too).
    :param interaction_dims: ψ_h sizes (100, 50).
    :param attention_dims: ψ_α sizes (100, 100, 1), on [e_i, mean e].
    :param holonomic: the robot's kinematics (θ of the self state is 0 for holonomic).
    :param humans_key: which humans the features describe (``"humans"``).
    :param with_next: append each human's part w_i of the joint state of ``obs["humans_next"]``
        (its next state, in the same robot-centric frame: 7 numbers) to its joint state, so a
        policy without a lookahead (PPO, DQN, ...) sees what DVL's one-step lookahead sees. The
        attention still runs over the present humans, one entity each. Default off (the paper's
        input).

    After each forward pass, ``attention_weights`` holds the softmax weights ``[batch, humans]``
    (0 for padded slots) for plots.
    """

    def __init__(
        self,
        observation_space: gym.spaces.Dict,
        local_map: bool = False,
        embedding_dims: Sequence[int] = (150, 100),
        interaction_dims: Sequence[int] = (100, 50),
        attention_dims: Sequence[int] = (100, 100, 1),
        holonomic: bool = True,
        humans_key: str = "humans",
        with_next: bool = False,
    ):
        _check_crowd_space(observation_space)
        if with_next and "humans_next" not in observation_space.spaces:
            raise ValueError("with_next=True reads obs['humans_next']: the observation space has no 'humans_next'")
        if attention_dims[-1] != 1:
            raise ValueError(f"attention_dims must end with 1 (one score per human), got {attention_dims}")
        super().__init__(observation_space, features_dim=SELF_STATE_DIM + interaction_dims[-1])
        self.local_map = bool(local_map)
        self.holonomic = bool(holonomic)
        self.humans_key = humans_key
        self.with_next = bool(with_next)
        input_dim = JOINT_STATE_DIM + (LOCAL_MAP_DIM if local_map else 0) + (_HUMAN_PART_DIM if with_next else 0)
        # Interaction module.
        self.embedding = mlp(input_dim, embedding_dims, last_relu=True)  # φ_e
        self.interaction = mlp(embedding_dims[-1], interaction_dims)  # ψ_h
        # Pooling module.
        self.attention = mlp(2 * embedding_dims[-1], attention_dims)  # ψ_α
        self.attention_weights: Optional[th.Tensor] = None

    def forward(self, observations: Dict[str, th.Tensor]) -> th.Tensor:
        state = observation_joint_state(observations, self.humans_key, self.holonomic, self.local_map)
        if self.with_next:
            following = observation_joint_state(observations, "humans_next", self.holonomic)
            state = th.cat([state, following[..., SELF_STATE_DIM:JOINT_STATE_DIM]], dim=2)
        mask = observations["humans_mask"] > 0.5
        s = self_state(observations["robot"], self.holonomic)
        return th.cat([s, self.pool(state, mask)], dim=1)

    def pool(self, state: th.Tensor, mask: th.Tensor) -> th.Tensor:
        """Crowd feature c ``[batch, interaction_dims[-1]]`` of joint states ``[batch, humans, in]``."""
        weights, c = self.pool_embeddings(self.embedding(state), mask)  # e: [b, h, 100]
        self.attention_weights = weights
        return c

    def pool_embeddings(self, e: th.Tensor, mask: th.Tensor):
        """SARL's pooling of entity embeddings ``e`` ``[batch, n, d]`` (present where ``mask``
        ``[batch, n]``): ``(weights [batch, n], c [batch, interaction_dims[-1]])``."""
        h = self.interaction(e)  # [b, h, 50]
        m = mask[..., None].to(e.dtype)
        mean_e = (e * m).sum(dim=1, keepdim=True) / m.sum(dim=1, keepdim=True).clamp(min=1.0)  # [b, 1, 100]
        scores = self.attention_scores(e, mean_e)  # [b, h]
        scores = scores.masked_fill(~mask, float("-inf"))
        weights = th.softmax(scores, dim=1)
        weights = th.where(mask, weights, th.zeros_like(weights))  # no human at all: c = 0
        return weights.detach(), (weights[..., None] * h).sum(dim=1)

    def attention_scores(self, e: th.Tensor, mean_e: th.Tensor) -> th.Tensor:
        """ψ_α([e_i, mean e]) ``[b, h]`` for ``e`` ``[b, h, d]`` and ``mean_e`` ``[b, 1, d]``.

        ψ_α's first layer W [e_i, ē] + b is computed as W_e e_i + (W_ē ē + b), the two halves of
        the same weight: ē's share once per observation instead of once per human, and no
        concatenated ``[b, h, 2d]`` copy (the same parameters and function as the concatenation).
        """
        first, rest = self.attention[0], self.attention[1:]
        d = e.shape[-1]
        hidden = nn.functional.linear(e, first.weight[:, :d])
        hidden += nn.functional.linear(mean_e, first.weight[:, d:], first.bias)
        return rest(hidden).squeeze(-1)


OBSTACLE_KEYS = ("obstacles", "obstacles_mask")


def obstacle_keys_error(keys) -> ValueError:
    return ValueError(
        "SARLObstaclesExtractor needs an env with static obstacles (observation keys 'obstacles' and "
        f"'obstacles_mask', e.g. CrowdNav/CircleCrossingObstacles-v0); the observation has {sorted(keys)}"
    )


class SARLObstaclesExtractor(SARLExtractor):
    """SARL with static obstacles: attention over the humans *and* the obstacle edges the robot
    observes: obs → [s, c] ``[batch, 6 + interaction_dims[-1]]``.

    Every edge j of ``obs["obstacles"]`` ``[batch, segments, 4]`` (present where
    ``obs["obstacles_mask"]`` ``[batch, segments]``) is an entity of its own: its obstacle state
    (s, o_j) ``[batch, segments, 13]`` (:data:`sb3_crowd.state.OBSTACLE_STATE`: the endpoints, the
    closest point and the clearance, robot-centric) is embedded by its own φ_o into e_j, in the same
    space as the humans' e_i = φ_e(s, w_i). SARL's **interaction** ψ_h and **pooling** ψ_α then
    treat humans and edges alike: ψ_α scores [e_k, mean e] over every present entity (humans and
    edges), the softmax runs over all of them, and c = Σ_k softmax(α)_k ψ_h(e_k). c is invariant to
    the order of the edges (and of the humans), and a padded slot changes nothing.

    :param observation_space: a ``crowd_sim`` Dict observation space with ``obstacles`` and
        ``obstacles_mask`` (a ``ValueError`` names the keys otherwise).
    :param obstacle_embedding_dims: φ_o hidden sizes (ReLU after the last layer too); ``None``:
        ``embedding_dims``. The last size must be ``embedding_dims[-1]``.
    :param nearest_segments: attend to the first k slots of ``obs["obstacles"]`` only (the env
        lists the edges nearest first; a lookahead state keeps the order of the state it was
        observed in, a step of at most 0.25 m away); ``None``: every slot. Fewer entities make the
        81-state lookahead proportionally cheaper; the lookahead's collision check still sees
        every observed edge.
    :param kwargs: :class:`SARLExtractor`'s (``embedding_dims``, ``interaction_dims``,
        ``attention_dims``, ``holonomic``, ``local_map``, ``humans_key``).

    After each forward pass, ``attention_weights`` ``[batch, humans]`` and
    ``obstacle_attention_weights`` ``[batch, segments]`` hold the softmax weights (together they
    sum to 1 per observation that has an entity; 0 for padded slots).
    """

    def __init__(
        self,
        observation_space: gym.spaces.Dict,
        obstacle_embedding_dims: Optional[Sequence[int]] = None,
        nearest_segments: Optional[int] = None,
        **kwargs,
    ):
        _check_crowd_space(observation_space)
        if not set(OBSTACLE_KEYS) <= set(observation_space.spaces):
            raise obstacle_keys_error(observation_space.spaces)
        if nearest_segments is not None and (isinstance(nearest_segments, bool) or int(nearest_segments) < 1):
            raise ValueError(f"nearest_segments must be >= 1 (or None: every edge slot), got {nearest_segments!r}")
        self.nearest_segments = None if nearest_segments is None else int(nearest_segments)
        super().__init__(observation_space, **kwargs)
        embedding_dims = tuple(m.out_features for m in self.embedding if isinstance(m, nn.Linear))
        dims = embedding_dims if obstacle_embedding_dims is None else tuple(obstacle_embedding_dims)
        if dims[-1] != embedding_dims[-1]:
            raise ValueError(
                f"obstacle_embedding_dims must end with embedding_dims[-1] = {embedding_dims[-1]} (edges and "
                f"humans share one embedding space), got {dims}"
            )
        self.obstacle_embedding = mlp(OBSTACLE_STATE_DIM, dims, last_relu=True)  # φ_o
        self.obstacle_attention_weights: Optional[th.Tensor] = None

    def forward(self, observations: Dict[str, th.Tensor]) -> th.Tensor:
        if not all(k in observations for k in OBSTACLE_KEYS):
            raise obstacle_keys_error(observations)
        if self.nearest_segments is not None:  # the k nearest edges: the first k slots
            k = self.nearest_segments
            observations = {
                **observations,
                "obstacles": observations["obstacles"][:, :k],
                "obstacles_mask": observations["obstacles_mask"][:, :k],
            }
        humans = observation_joint_state(observations, self.humans_key, self.holonomic, self.local_map)
        obstacles = observation_obstacle_state(observations, self.holonomic)
        e = th.cat([self.embedding(humans), self.obstacle_embedding(obstacles)], dim=1)  # [b, h + o, 100]
        mask = th.cat([observations["humans_mask"] > 0.5, observations["obstacles_mask"] > 0.5], dim=1)
        weights, c = self.pool_embeddings(e, mask)
        n_humans = humans.shape[1]
        self.attention_weights, self.obstacle_attention_weights = weights[:, :n_humans], weights[:, n_humans:]
        return th.cat([self_state(observations["robot"], self.holonomic), c], dim=1)


class LMSARLExtractor(SARLExtractor):
    """LM-SARL: :class:`SARLExtractor` with local maps (``local_map=True``)."""

    def __init__(self, observation_space: gym.spaces.Dict, **kwargs):
        kwargs.setdefault("local_map", True)
        super().__init__(observation_space, **kwargs)


class LSTMRLExtractor(BaseFeaturesExtractor):
    """LSTM-RL: the humans' joint states, farthest first, through an LSTM: obs → [s, h_n].

    Present humans are sorted by decreasing distance to the robot (so the closest one is read
    last, as in the authors' code) and packed, so padding never enters the LSTM. Returns
    ``[batch, 6 + hidden_size]``: the self state and the LSTM's final hidden state.

    :param hidden_size: the LSTM's hidden size (50).
    :param holonomic: the robot's kinematics (θ of the self state is 0 for holonomic).
    """

    def __init__(
        self,
        observation_space: gym.spaces.Dict,
        hidden_size: int = 50,
        holonomic: bool = True,
        humans_key: str = "humans",
    ):
        _check_crowd_space(observation_space)
        super().__init__(observation_space, features_dim=SELF_STATE_DIM + hidden_size)
        self.holonomic = bool(holonomic)
        self.humans_key = humans_key
        self.lstm = nn.LSTM(JOINT_STATE_DIM, hidden_size, batch_first=True)

    def forward(self, observations: Dict[str, th.Tensor]) -> th.Tensor:
        state = observation_joint_state(observations, self.humans_key, self.holonomic)
        mask = observations["humans_mask"] > 0.5
        s = self_state(observations["robot"], self.holonomic)
        return th.cat([s, self.encode(state, mask)], dim=1)

    def encode(self, state: th.Tensor, mask: th.Tensor) -> th.Tensor:
        """Final hidden state ``[batch, hidden]`` of joint states ``[batch, humans, 13]``."""
        distance = state[..., JOINT_STATE.d_i]  # the robot-human distance
        key = th.where(mask, distance, th.full_like(distance, -float("inf")))
        order = th.argsort(key, dim=1, descending=True, stable=True)  # farthest first, padding last
        ordered = th.gather(state, 1, order[..., None].expand_as(state))
        lengths = mask.sum(dim=1).clamp(min=1).cpu()
        packed = nn.utils.rnn.pack_padded_sequence(ordered, lengths, batch_first=True, enforce_sorted=False)
        _, (h_n, _) = self.lstm(packed)
        h = h_n[0]
        return th.where(mask.any(dim=1, keepdim=True), h, th.zeros_like(h))


class JointStateExtractor(BaseFeaturesExtractor):
    """Every human's joint state, unpooled: obs → ``[batch, humans, 13]`` (``features_dim`` = 13 per human).

    The input of CADRL's pairwise value network (see :class:`sb3_crowd.dvl.policies.CADRLPolicy`).
    """

    def __init__(self, observation_space: gym.spaces.Dict, holonomic: bool = True, humans_key: str = "humans"):
        _check_crowd_space(observation_space)
        super().__init__(observation_space, features_dim=JOINT_STATE_DIM)
        self.holonomic = bool(holonomic)
        self.humans_key = humans_key

    def forward(self, observations: Dict[str, th.Tensor]) -> th.Tensor:
        return observation_joint_state(observations, self.humans_key, self.holonomic)


class CADRLExtractor(JointStateExtractor):
    """CADRL's input for a standard SB3 head: the joint state (s, w) of the nearest human ``[batch, 13]``.

    CADRL is a pairwise model (one robot, one human). Under deep V-learning the paper's maximin
    over all humans is :class:`sb3_crowd.dvl.policies.CADRLPolicy`; this extractor is the
    single-human view for PPO, DQN, ...
    """

    def forward(self, observations: Dict[str, th.Tensor]) -> th.Tensor:
        state = super().forward(observations)
        mask = observations["humans_mask"] > 0.5
        d_i = state[..., JOINT_STATE.d_i]
        distance = th.where(mask, d_i, th.full_like(d_i, float("inf")))
        nearest = distance.argmin(dim=1)
        return state[th.arange(state.shape[0], device=state.device), nearest]
