"""ORCA demonstrations, and behaviour cloning of them into SB3's own algorithms.

:func:`collect_demonstrations` runs the ORCA robot (:class:`~sb3_crowd.baselines.ORCAPolicy`,
with the safety space of docs/settings.md: 0.15 m when the robot is invisible, 0 when visible) on
reference training cases, all worlds batched, and keeps the episodes that end in success or
collision, as the authors' code does. Each state's value target is its discounted return
``Σ_{t≥i} γ^{(t-i)·dt·v_pref} r_t`` (DVL's value-regression pretraining reads it).

:func:`behaviour_clone` fits the policy of a PPO, A2C, DQN or SAC model to the demonstrations'
actions by supervised learning, before its reinforcement learning (``sb3-crowd train --algo ppo
--hyperparams bc_episodes=500``, docs/training.md "SB3's own algorithms").
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Dict, Optional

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


def heading_of_motion(robot: np.ndarray) -> np.ndarray:
    """Robot states ``[N, 9]`` with ``theta`` set to the direction of their velocity.

    A holonomic ORCA robot keeps its start heading while it moves in any direction; a unicycle
    moving with velocity (vx, vy) faces atan2(vy, vx). The authors' code pretrains a unicycle on
    the holonomic states as they are (a constant heading of π/2); the heading of motion makes each
    demonstrated state one the unicycle could be in. A robot at rest keeps its heading.
    """
    robot = robot.copy()
    vx, vy = robot[:, ROBOT.vx], robot[:, ROBOT.vy]
    moving = vx * vx + vy * vy > 1e-12
    robot[moving, ROBOT.theta] = np.mod(np.arctan2(vy[moving], vx[moving]), 2 * np.pi)
    return robot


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
    if safety_space is None:
        safety_space = DEMO_SAFETY_SPACE[config.robot_visible]
    # ORCA steers a holonomic robot; a unicycle's demonstrations are the same paths, with the
    # heading of motion as the robot's heading (heading_of_motion)
    demo_config = config.replace(action_type="velocity", case_split=None, kinematics="holonomic")
    policy = ORCAPolicy(safety_space=safety_space, config=demo_config)

    def act(obs):
        vel, _ = policy.predict(obs)
        return vel, vel

    parts, events = _episodes(act, demo_config, split, first_case, episodes, batch_size, gamma, keep_timeouts)
    if not parts:
        raise RuntimeError(f"no demonstration episode ended in success or collision ({events})")
    return _demonstrations(parts, config, events)


def collect_dagger_states(
    model: Any,
    config: CrowdNavConfig,
    episodes: int,
    *,
    safety_space: Optional[float] = None,
    split: str = "train",
    first_case: int = 0,
    gamma: float = GAMMA,
    batch_size: int = 500,
) -> Demonstrations:
    """The states ``model``'s own greedy policy visits in ``episodes`` episodes on ``split``
    cases, each labelled with what the ORCA robot (the expert) would do there: one round of
    DAgger (Ross, Gordon & Bagnell 2011).

    Cloning the expert's own episodes only (:func:`collect_demonstrations`) teaches the policy
    the states ORCA visits; its first mistakes take it to states no demonstration shows, where
    it has learnt nothing (covariate shift). The labels here are those states' expert actions.

    ``config``: the model's env (holonomic; its action type is the model's: the labels are the
    discrete action nearest to the ORCA velocity, and that velocity). Every episode is kept,
    timeouts too (their states are the ones the policy gets stuck in); ``events``: the
    *policy's* outcomes, a measure of the cloned policy on these training cases.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if config.kinematics != "holonomic":
        raise ValueError("collect_dagger_states: the ORCA expert drives a holonomic robot (kinematics='holonomic')")
    if safety_space is None:
        safety_space = DEMO_SAFETY_SPACE[config.robot_visible]
    config = config.replace(case_split=None)
    expert = ORCAPolicy(safety_space=safety_space, config=config.replace(action_type="velocity"))

    def act(obs):
        action, _ = model.predict(obs, deterministic=True)
        label, _ = expert.predict(obs)
        return action, label

    parts, events = _episodes(act, config, split, first_case, episodes, batch_size, gamma, keep_timeouts=True)
    return _demonstrations(parts, config, events)


def concat_demonstrations(*parts: Demonstrations) -> Demonstrations:
    """The transitions of ``parts`` one after the other (episodes and event counts added)."""
    if not parts:
        raise ValueError("concat_demonstrations: nothing to concatenate")
    cat = lambda name: np.concatenate([getattr(p, name) for p in parts])  # noqa: E731
    obs = {k: np.concatenate([p.obs[k] for p in parts]) for k in parts[0].obs}
    next_obs = {k: np.concatenate([p.next_obs[k] for p in parts]) for k in parts[0].obs}
    events: Dict[str, int] = {}
    for p in parts:
        for key, count in p.events.items():
            events[key] = events.get(key, 0) + count
    return Demonstrations(
        obs,
        next_obs,
        cat("actions"),
        cat("velocities"),
        cat("rewards"),
        cat("returns"),
        cat("dones"),
        sum(p.episodes for p in parts),
        events,
    )


def _episodes(act, config, split, first_case, episodes, batch_size, gamma, keep_timeouts):
    """Run cases ``first_case ..`` of ``split`` in batches; ``act(obs) -> (env actions, demonstrated
    velocities)``. Returns the kept episodes' parts and every episode's outcome count."""
    parts = []
    events = {"success": 0, "collision": 0, "timeout": 0}
    start = first_case
    while start < first_case + episodes:
        n = min(batch_size, first_case + episodes - start)
        parts.extend(_run(act, config, split, np.arange(start, start + n), gamma, events, keep_timeouts))
        start += n
    return parts, events


def _demonstrations(parts, config, events) -> Demonstrations:
    """One :class:`Demonstrations` of episode ``parts`` (:func:`_run`); the discrete action nearest
    to each demonstrated velocity, in ``config``'s action set."""
    cat = lambda key: np.concatenate([p[key] for p in parts])  # noqa: E731
    obs = {k: np.concatenate([p["obs"][k] for p in parts]) for k in parts[0]["obs"]}
    next_obs = {k: np.concatenate([p["next_obs"][k] for p in parts]) for k in parts[0]["obs"]}
    velocities = cat("vel")
    if config.kinematics == "unicycle":
        for part in (obs, next_obs):
            part["robot"] = heading_of_motion(part["robot"])
    actions = nearest_actions(config, velocities, obs["robot"][:, ROBOT.theta].astype(np.float64))
    return Demonstrations(
        obs, next_obs, actions, velocities, cat("reward"), cat("ret"), cat("done"), len(parts), events
    )


def _run(act, config, split, cases, gamma, events, keep_timeouts):
    n = len(cases)
    venv = CrowdNavVectorEnv(num_envs=n, config=config)
    obs, _ = venv.reset(options={"split": split, "cases": cases})
    traj = [dict(obs=[], next_obs=[], vel=[], reward=[]) for _ in range(n)]
    active = np.ones(n, dtype=bool)
    outcome = [None] * n
    while active.any():
        action, vel = act(obs)
        next_obs, reward, terminated, truncated, info = venv.step(action)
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


# -- behaviour cloning ------------------------------------------------------------------------------
def discounted_returns(rewards: np.ndarray, dones: np.ndarray, gamma: float) -> np.ndarray:
    """``Σ_{t≥i} γ^(t−i) r_t`` within each episode (``dones`` marks the last step of each; the
    transitions in episode order, as :class:`Demonstrations` keeps them), ``γ`` per step."""
    rewards = np.asarray(rewards, dtype=np.float64)
    out = np.zeros_like(rewards)
    acc = 0.0
    for k in range(len(rewards) - 1, -1, -1):
        if dones[k]:
            acc = 0.0
        acc = rewards[k] + gamma * acc
        out[k] = acc
    return out.astype(np.float32)


def _episode_ids(dones: np.ndarray) -> np.ndarray:
    """The episode index of each transition (episodes are contiguous and end with a done)."""
    dones = np.asarray(dones, dtype=bool)
    return np.concatenate([[0], np.cumsum(dones[:-1])]).astype(np.int64) if len(dones) else np.zeros(0, np.int64)


class _Cloner:
    """The loss and the greedy action of one kind of SB3 model, on a batch of demonstrations."""

    def __init__(self, model: Any, q_temperature: Optional[float] = None):
        from gymnasium import spaces
        from stable_baselines3 import DQN, SAC
        from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

        self.policy = model.policy
        self.discrete = isinstance(model.action_space, spaces.Discrete)
        if isinstance(model, OnPolicyAlgorithm):  # PPO, A2C: the actor's log-likelihood
            self.kind, self.parameters = "on_policy", list(self.policy.parameters())
        elif isinstance(model, DQN):  # the Q-values as the logits of a softmax policy
            self.kind, self.parameters = "dqn", list(self.policy.q_net.parameters())
        elif isinstance(model, SAC):  # the squashed mean (the deterministic action)
            self.kind, self.parameters = "sac", list(self.policy.actor.parameters())
        else:
            raise ValueError(f"model: behaviour cloning supports PPO, A2C, DQN and SAC, got {type(model).__name__}")
        if not self.discrete and not isinstance(model.action_space, spaces.Box):
            raise ValueError(f"model: behaviour cloning needs a Discrete or Box action space, got {model.action_space}")
        if q_temperature is not None and self.kind != "dqn":
            raise ValueError(f"q_temperature: cloning Q-values is for DQN, not {type(model).__name__}")
        self.q_temperature = q_temperature

    def loss(self, obs, target, q_return=None):
        import torch as th
        import torch.nn.functional as F

        if self.kind == "on_policy":
            _, log_prob, _ = self.policy.evaluate_actions(obs, target)
            return -log_prob.mean()
        if self.kind == "dqn" and self.q_temperature is None:
            return F.cross_entropy(self.policy.q_net(obs), target)
        if self.kind == "dqn":
            q = self.policy.q_net(obs)  # [B, 81]
            q_demo = q.gather(1, target[:, None])[:, 0]
            loss = F.cross_entropy(q / float(self.q_temperature), target)
            known = th.isfinite(q_return)
            if known.any():  # Q at the demonstrated move is that move's return
                loss = loss + F.mse_loss(q_demo[known], q_return[known])
            return loss
        return F.mse_loss(self.policy.actor(obs, deterministic=True), target)

    def act(self, obs):
        """The greedy action, in the units of the loss's target."""
        if self.kind == "on_policy":
            return self.policy.get_distribution(obs).mode()
        if self.kind == "dqn":
            return self.policy.q_net(obs).argmax(dim=1)
        return self.policy.actor(obs, deterministic=True)

    def target(self, demos: "Demonstrations") -> np.ndarray:
        """What the policy is fitted to: the demonstrated discrete action, or velocity (for SAC
        rescaled to [-1, 1], the range of its tanh-squashed actions: SB3 maps [-1, 1] to the Box's
        bounds, ``policy.unscale_action``)."""
        if self.discrete:
            return np.asarray(demos.actions, dtype=np.int64)
        space = self.policy.action_space
        vel = np.asarray(demos.velocities, dtype=np.float32)
        if vel.shape[1:] != space.shape:
            raise ValueError(f"demos: velocities of shape {vel.shape[1:]}, the model's actions have {space.shape}")
        if self.kind == "sac":
            return np.clip(self.policy.scale_action(vel), -1.0, 1.0).astype(np.float32)
        return np.clip(vel, space.low, space.high).astype(np.float32)

    def to_env_units(self, actions: np.ndarray) -> np.ndarray:
        if self.kind == "sac":
            return self.policy.unscale_action(actions)
        if not self.discrete:
            space = self.policy.action_space
            return np.clip(actions, space.low, space.high)
        return actions


def behaviour_clone(
    model: Any,
    demos: Demonstrations,
    *,
    epochs: int,
    batch_size: int,
    learning_rate: float,
    held_out: float = 0.1,
    seed: int = 0,
    q_temperature: Optional[float] = None,
    q_returns: Optional[np.ndarray] = None,
) -> Dict[str, Any]:
    """Fit ``model``'s policy to the actions of ``demos`` (:func:`collect_demonstrations`), in place.

    ``model``: an SB3 PPO, A2C, DQN or SAC with the crowd envs' Dict observation. With discrete
    actions (``Discrete(81)``) the target is ``demos.actions`` (the discrete action nearest to the
    ORCA velocity): PPO and A2C maximise the log-probability of it (``policy.evaluate_actions``),
    DQN minimises the cross-entropy of its Q-values read as logits (its target network is then
    set to the cloned Q-network). With ``q_temperature`` a DQN learns Q-values instead of logits:
    the cross-entropy of ``Q / q_temperature`` (the demonstrated move on top, the others a few
    temperatures below it: the gaps are on the scale of one step's reward, not unbounded logits),
    and Q(s, a_E) regressed to ``q_returns``, the demonstration's own discounted return in DQN's γ
    per step (:func:`discounted_returns`; ``NaN`` where the move's return is unknown, as on
    DAgger's states, whose rollouts did not take it). Its TD updates then start from values on the
    returns' scale. With velocity actions (``action_type="velocity"``) the target is
    ``demos.velocities``: PPO and A2C maximise its log-probability under their Gaussian; SAC fits
    its deterministic action, the tanh-squashed mean, to the velocity rescaled to [-1, 1] (mean
    squared error). Adam with ``learning_rate``, ``epochs`` passes over the training transitions
    in shuffled mini-batches of ``batch_size``. A fraction ``held_out`` of the demonstration
    *episodes* (whole episodes, whose states are correlated) is kept out of training.

    Returns ``kind`` (``"discrete"`` or ``"velocity"``), ``train_transitions``,
    ``held_out_transitions``, ``losses`` (the mean loss of each epoch), ``seconds`` and, for
    discrete actions, ``train_accuracy``/``held_out_accuracy`` (the share of states whose greedy
    action is the demonstrated one; chance is 1/81), for velocity actions ``train_mse``/
    ``held_out_mse`` (squared error of the greedy velocity in (m/s)², summed over its two
    components); the held-out values are ``None`` when ``held_out`` is 0.
    """
    import numbers

    import torch as th

    for name, value, low in (("epochs", epochs, 1), ("batch_size", batch_size, 1)):
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    if isinstance(learning_rate, bool) or not isinstance(learning_rate, numbers.Real) or not learning_rate > 0:
        raise ValueError(f"learning_rate must be a number > 0, got {learning_rate!r}")
    if isinstance(held_out, bool) or not isinstance(held_out, numbers.Real) or not 0 <= held_out < 1:
        raise ValueError(f"held_out must be in [0, 1), got {held_out!r}")
    if len(demos) == 0:
        raise ValueError("demos: no transitions")
    if q_temperature is not None and (
        isinstance(q_temperature, bool) or not isinstance(q_temperature, numbers.Real) or not q_temperature > 0
    ):
        raise ValueError(f"q_temperature must be a number > 0, got {q_temperature!r}")
    if q_returns is not None and np.shape(q_returns) != (len(demos),):
        raise ValueError(f"q_returns: one return per transition ({len(demos)}), got shape {np.shape(q_returns)}")
    cloner = _Cloner(model, q_temperature)
    space = model.observation_space
    keys = list(getattr(space, "spaces", {}))
    for key in keys:
        if key not in demos.obs or demos.obs[key].shape[1:] != space[key].shape:
            got = demos.obs[key].shape[1:] if key in demos.obs else "missing"
            raise ValueError(
                f"demos: observation {key!r} is {got}, the model's is {space[key].shape} "
                "(collect the demonstrations on the model's env config)"
            )
    started = time.perf_counter()
    target = cloner.target(demos)
    episode = _episode_ids(demos.dones)
    rng = np.random.default_rng(seed)
    n_episodes = int(episode[-1]) + 1
    n_held = int(round(held_out * n_episodes)) if n_episodes > 1 else 0
    if held_out > 0 and n_episodes > 1:
        n_held = min(max(n_held, 1), n_episodes - 1)
    held_mask = np.isin(episode, rng.permutation(n_episodes)[:n_held])
    train_idx, held_idx = np.flatnonzero(~held_mask), np.flatnonzero(held_mask)
    policy = cloner.policy
    device = policy.device

    returns = np.full(len(demos), np.nan, np.float32) if q_returns is None else np.asarray(q_returns, np.float32)

    def batch(idx):
        obs = {k: th.as_tensor(demos.obs[k][idx], device=device) for k in keys}
        return obs, th.as_tensor(target[idx], device=device)

    th.manual_seed(seed)
    optimizer = th.optim.Adam(cloner.parameters, lr=float(learning_rate))
    losses = []
    policy.set_training_mode(True)
    for _ in range(int(epochs)):
        order = rng.permutation(train_idx)
        total = 0.0
        for start in range(0, len(order), int(batch_size)):
            idx = order[start : start + int(batch_size)]
            obs, tgt = batch(idx)
            loss = cloner.loss(obs, tgt, th.as_tensor(returns[idx], device=device))
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += float(loss.detach()) * len(idx)
        losses.append(total / max(len(order), 1))
    policy.set_training_mode(False)
    if cloner.kind == "dqn":
        policy.q_net_target.load_state_dict(policy.q_net.state_dict())

    def score(idx) -> Optional[float]:
        if len(idx) == 0:
            return None
        hits = 0.0
        with th.no_grad():
            for start in range(0, len(idx), 4096):
                part = idx[start : start + 4096]
                obs, _ = batch(part)
                act = cloner.act(obs).cpu().numpy()
                if cloner.discrete:
                    hits += float(np.sum(act.reshape(-1) == demos.actions[part]))
                else:
                    err = cloner.to_env_units(act) - demos.velocities[part]
                    hits += float(np.sum(err**2))
        return hits / len(idx)

    which = "accuracy" if cloner.discrete else "mse"
    return {
        "kind": "discrete" if cloner.discrete else "velocity",
        "epochs": int(epochs),
        "episodes": n_episodes,
        "train_transitions": int(len(train_idx)),
        "held_out_transitions": int(len(held_idx)),
        "losses": losses,
        f"train_{which}": score(train_idx),
        f"held_out_{which}": score(held_idx),
        "seconds": time.perf_counter() - started,
    }
