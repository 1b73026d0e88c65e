"""A one-step collision shield for discrete-action SB3 policies (PPO, A2C, DQN).

A policy trained by PPO, A2C or DQN with a crowd extractor maps an observation to an action
without looking ahead. Its failures on the paper's scenes are mostly early collisions with a
human crossing the robot's path. Deep V-learning avoids them through its lookahead: R(s, a)
charges the collision penalty to every action that collides within the step. The shield gives
any discrete-action policy the same one-step check, as an action mask:

- an action is *unsafe* when its step would bring the robot's disc into a human's (or across an
  observed obstacle edge). The check uses the simulator's own rule, with the velocities the
  robot observes (:func:`crowd_sim.world.observed_action_outcomes`, the function the value
  policies' lookahead calls);
- the shielded policy takes the action it prefers among the safe ones: its largest logit
  (actor-critic policies: PPO, A2C) or Q-value (DQN);
- when every action is unsafe, nothing is masked.

It reads only the observation: what a robot's own sensors give it, so it runs on a robot too.
It is a mask over the trained policy, not part of its training: the policy and its selection on
val are unchanged (docs/training.md "A collision shield for model-free policies").

    from sb3_crowd.shield import Shielded
    shielded = Shielded(PPO.load("runs/ppo/model.zip"), "CrowdNav/CircleCrossing-v0")
    evaluate(shielded, "CrowdNav/CircleCrossing-v0")

:func:`safe_actions` (:func:`crowd_sim.world.safe_actions`) is the mask alone, in sb3-contrib's
convention (True: the action may be taken). The envs give it as ``action_masks()``, so
sb3-contrib's ``MaskablePPO`` trains with it (docs/training.md).
"""

from __future__ import annotations

from typing import Any, Dict, Optional, Tuple, Union

import numpy as np
import torch as th

from crowd_sim.config import CrowdNavConfig
from crowd_sim.world import safe_actions

__all__ = ["Shielded", "safe_actions"]


class Shielded:
    """``model`` (a discrete-action PPO, A2C or DQN model) that never takes an action
    :func:`safe_actions` masks: ``predict`` takes, among the safe actions, the largest logit or
    Q-value (``deterministic=True``), or a sample of the policy's distribution renormalised over
    them (actor-critic policies; DQN explores uniformly over them at its ``exploration_rate``).

    ``env``: the env id or :class:`~crowd_sim.config.CrowdNavConfig` the model acts in (its
    action table, time step and collision check). Every other attribute is the model's.
    ``masked_steps`` / ``steps`` count the decisions whose choice the shield changed.
    """

    def __init__(self, model: Any, env: Union[str, CrowdNavConfig], seed: Optional[int] = None):
        from gymnasium import spaces

        from crowd_sim.env import env_config

        scores = _scores(model)
        if scores is None:
            raise TypeError(
                f"the collision shield needs a discrete-action PPO, A2C or DQN model, got {type(model).__name__}"
                + (
                    " (value policies already charge collisions in their lookahead)"
                    if hasattr(model.policy, "q_values")
                    else ""
                )
            )
        if not isinstance(getattr(model, "action_space", None), spaces.Discrete):
            raise TypeError(f"the collision shield masks discrete actions; the model has {model.action_space}")
        self.model = model
        self.config = env_config(env)
        if self.config.n_actions != model.action_space.n:
            raise ValueError(
                f"the model takes Discrete({model.action_space.n}) actions; the env has {self.config.n_actions}"
            )
        self._scores = scores
        self._rng = np.random.default_rng(seed)
        self.steps = 0
        self.masked_steps = 0

    def __getattr__(self, name: str) -> Any:
        if name == "model":  # not set yet (unpickling)
            raise AttributeError(name)
        return getattr(self.model, name)

    def predict(
        self, observation: Dict[str, np.ndarray], state=None, episode_start=None, deterministic: bool = False
    ) -> Tuple[np.ndarray, None]:
        single = np.ndim(observation["robot"]) == 1
        obs = {k: np.asarray(v)[None] if single else np.asarray(v) for k, v in observation.items()}
        safe = safe_actions(self.config, obs)
        obs_tensor, _ = self.model.policy.obs_to_tensor(obs)
        with th.no_grad():
            scores = self._scores(obs_tensor).cpu().numpy().astype(np.float64)  # [b, A]
        masked = np.where(safe, scores, -np.inf)
        if deterministic:
            actions = masked.argmax(axis=1)
        elif hasattr(self.model, "exploration_rate"):  # DQN: ε-greedy over the safe actions
            actions = masked.argmax(axis=1)
            explore = self._rng.random(len(actions)) < self.model.exploration_rate
            for i in np.flatnonzero(explore):
                actions[i] = self._rng.choice(np.flatnonzero(safe[i]))
        else:
            p = np.exp(masked - masked.max(axis=1, keepdims=True))
            p /= p.sum(axis=1, keepdims=True)
            actions = np.array([self._rng.choice(len(row), p=row) for row in p])
        self.steps += len(actions)
        self.masked_steps += int((actions != scores.argmax(axis=1)).sum())
        return (actions[0] if single else actions), None


def _scores(model: Any):
    """The function ``obs tensor -> [b, A]`` of the model's preference over its actions: the
    actor's logits (SB3 actor-critic policies) or the Q-values (DQN); ``None`` for other models."""
    policy = getattr(model, "policy", None)
    if hasattr(policy, "q_net"):
        return policy.q_net
    if hasattr(policy, "get_distribution") and not hasattr(policy, "q_values"):

        def logits(obs):
            return policy.get_distribution(obs).distribution.logits

        return logits
    return None
