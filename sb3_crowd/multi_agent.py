"""Train one shared SB3 policy on the multi-robot env (:mod:`crowd_sim.multi_agent`) via SuperSuit.

SuperSuit turns a PettingZoo ``ParallelEnv`` into a vector env with one slot per agent
(``pettingzoo_env_to_vec_env_v1``) and stacks copies of it (``concat_vec_envs_v1``), so every
robot of every copy is one "env" of an SB3 ``VecEnv`` and one policy learns from all of them.
Two things need care on the way, and this module handles both:

1. **Agents that finish early.** SuperSuit's vector env needs every agent in every step until
   the whole episode ends ("black death"). ``supersuit.black_death_v3`` only takes ``Box``
   observation spaces (crowd observations are a ``Dict``) and reports an agent's end only when
   every agent has ended. :func:`black_death` is the crowd version: an agent that has
   finished gets a zero observation (every ``Dict`` entry zero, so no human in its mask),
   reward 0, ``terminated=True`` and ``info["black_death"] = True`` until the episode ends,
   and its real end (terminated or truncated) is reported at the step it happens.
2. **Timeouts.** SuperSuit's SB3 wrapper (``base_class="stable_baselines3"``) turns every
   truncation into a plain ``done``, so SB3 would treat a timeout as a terminal state.
   :class:`SB3MultiAgentVecEnv` reads the gymnasium-style vector env instead (or unwraps
   SuperSuit's SB3 wrapper) and speaks SB3's convention: ``done=True`` with
   ``info["TimeLimit.truncated"] = True`` and ``info["terminal_observation"]`` on a timeout,
   ``TimeLimit.truncated=False`` on a collision or success. An agent that ends mid-episode gets
   its last observation as ``terminal_observation`` and its slot then shows the padding
   observation; each padding step is its own one-step terminal transition (zero observation,
   reward 0, no timeout), so nothing is bootstrapped across an agent's end. ``info["episode"]``
   (return, length, seconds) and ``info["is_success"]`` are given at every agent's real end,
   never for padding, so SB3's ``rollout/ep_rew_mean`` and ``success_rate`` count robots'
   episodes.

Example (runnable)::

    from stable_baselines3 import PPO
    from sb3_crowd import DVL, SARLExtractor
    from sb3_crowd.multi_agent import make_multi_robot_vec_env

    venv = make_multi_robot_vec_env(n_envs=2, seed=0, n_robots=3, human_num=5)  # 6 SB3 envs
    dvl = DVL("SARLPolicy", venv, il_episodes=0, learning_starts=60).learn(300)
    ppo = PPO("MultiInputPolicy", venv, n_steps=32, batch_size=96,
              policy_kwargs=dict(features_extractor_class=SARLExtractor)).learn(300)

Every agent has the single-robot env's spaces, so a model trained here runs on
``CrowdNavEnv(config=venv.config)`` as it is.
"""

from __future__ import annotations

import time
from collections import Counter
from typing import Any, Dict, List, Optional, Sequence

import gymnasium
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils.wrappers import BaseParallelWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from crowd_sim.config import CrowdNavConfig

__all__ = [
    "CrowdBlackDeath",
    "SB3MultiAgentVecEnv",
    "black_death",
    "evaluate_shared_policy",
    "make_multi_robot_vec_env",
    "padding_observation",
]


def _supersuit():
    try:
        import supersuit
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError(
            "sb3_crowd.multi_agent needs SuperSuit: pip install 'sb3-crowd[marl]' (or pip install supersuit)"
        ) from exc
    return supersuit


def padding_observation(space: spaces.Space) -> Any:
    """The observation of an agent that has finished: zeros of ``space`` (``Box`` or ``Dict``)."""
    if isinstance(space, spaces.Dict):
        return {k: padding_observation(s) for k, s in space.spaces.items()}
    if isinstance(space, spaces.Box):
        return np.zeros(space.shape, dtype=space.dtype)
    raise TypeError(f"black death padding needs Box or Dict observation spaces, got {space}")


class CrowdBlackDeath(BaseParallelWrapper):
    """Keeps every agent of an episode in the dicts until the whole episode ends.

    At the step an agent finishes, its real observation, reward and flags pass through; after
    that it gets :func:`padding_observation`, reward 0, ``terminated=True``, ``truncated=False``
    and ``info == {"black_death": True}``. ``agents`` stays the episode's agents until every
    agent has finished (then it is empty, and the vector env resets). Actions for the padded
    agents are dropped. This is a vector-env adapter (what SuperSuit's black death is), not a
    standalone PettingZoo env: padded agents keep reporting ``terminated``.
    """

    def __init__(self, env: ParallelEnv):
        if not isinstance(env, ParallelEnv):
            raise TypeError(f"black_death needs a PettingZoo ParallelEnv, got {type(env).__name__}")
        super().__init__(env)
        self._padding = {a: padding_observation(env.observation_space(a)) for a in env.possible_agents}
        self.agents: List[Any] = []

    def reset(self, seed: Optional[int] = None, options: Optional[dict] = None):
        obs, infos = self.env.reset(seed=seed, options=options)
        self.agents = self.env.agents[:]
        return (
            {a: obs[a] if a in obs else self._pad(a) for a in self.agents},
            {a: infos.get(a, {}) for a in self.agents},
        )

    def _pad(self, agent) -> Any:
        pad = self._padding[agent]
        return {k: v.copy() for k, v in pad.items()} if isinstance(pad, dict) else pad.copy()

    def step(self, actions: Dict[Any, Any]):
        if not self.agents:
            raise RuntimeError("call reset() before step() (every agent has finished)")
        missing = [a for a in self.env.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for live agent(s) {missing}")
        obs, rewards, terms, truncs, infos = self.env.step({a: actions[a] for a in self.env.agents})
        out = ({}, {}, {}, {}, {})
        for a in self.agents:
            if a in obs:
                values = (obs[a], rewards[a], terms[a], truncs[a], infos.get(a, {}))
            else:
                values = (self._pad(a), 0.0, True, False, {"black_death": True})
            for d, v in zip(out, values):
                d[a] = v
        if not self.env.agents:
            self.agents = []
        return out


def black_death(env: ParallelEnv) -> CrowdBlackDeath:
    """``supersuit.black_death_v3`` for ``Dict`` observations, reporting each agent's own end."""
    return CrowdBlackDeath(env)


class SB3MultiAgentVecEnv(VecEnv):
    """SB3 ``VecEnv`` over a SuperSuit vector env of crowd agents, keeping timeouts as truncations.

    :param venv: the gymnasium-style vector env of ``supersuit.concat_vec_envs_v1(...,
        base_class="gymnasium")`` or ``pettingzoo_env_to_vec_env_v1`` (SuperSuit's SB3 wrapper,
        ``base_class="stable_baselines3"``, is unwrapped), over :func:`black_death`-wrapped envs.
    :param config: the agents' :class:`~crowd_sim.config.CrowdNavConfig` (``get_attr("config")``,
        which DVL reads); found on the wrapped env when it can be reached.

    ``step_wait`` returns ``(obs, rewards [n] float32, dones [n] bool, infos)``; see the module
    docstring for the ``infos`` keys.
    """

    def __init__(self, venv: Any, config: Optional[CrowdNavConfig] = None):
        _supersuit()
        from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper

        if isinstance(venv, SB3VecEnvWrapper):
            venv = venv.venv  # its dones merge truncations into terminations: read what is under it
        if isinstance(venv, VecEnv) or not isinstance(venv, gymnasium.vector.VectorEnv):
            raise TypeError(
                "SB3MultiAgentVecEnv needs SuperSuit's gymnasium-style vector env "
                "(concat_vec_envs_v1(..., base_class='gymnasium')), got " + type(venv).__name__
            )
        self.venv = venv
        self.config = config if config is not None else _find_config(venv)
        self.render_mode = getattr(venv, "render_mode", None)
        super().__init__(venv.num_envs, venv.observation_space, venv.action_space)
        self._padding = padding_observation(self.observation_space)
        self._actions: Optional[np.ndarray] = None
        self._returns = np.zeros(self.num_envs)
        self._lengths = np.zeros(self.num_envs, dtype=np.int64)
        self._start = time.time()

    def reset(self):
        seed = self._seeds[0]  # SuperSuit seeds copy k with seed + k
        options = self._options[0] or None
        obs, infos = self.venv.reset(seed=seed, options=options)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [dict(i) for i in infos]
        self._returns[:] = 0.0
        self._lengths[:] = 0
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_async() must come before step_wait()")
        obs, rewards, terms, truncs, raw_infos = self.venv.step(self._actions)
        self._actions = None
        rewards = np.asarray(rewards, dtype=np.float32)
        terms, truncs = np.asarray(terms, dtype=bool), np.asarray(truncs, dtype=bool)
        dones = terms | truncs
        infos: List[dict] = []
        for i in range(self.num_envs):
            info = dict(raw_infos[i])
            padding = bool(info.pop("black_death", False))
            if not padding:
                self._returns[i] += rewards[i]
                self._lengths[i] += 1
            if dones[i]:
                if "terminal_observation" not in info:
                    # The agent ended while others go on: obs[i] is its last observation, and from
                    # now on its slot shows the padding observation.
                    info["terminal_observation"] = _row(obs, i, copy=True)
                    _set_row(obs, i, self._padding)
                info["TimeLimit.truncated"] = bool(truncs[i] and not terms[i] and not padding)
                if not padding:
                    info["episode"] = {
                        "r": float(self._returns[i]),
                        "l": int(self._lengths[i]),
                        "t": round(time.time() - self._start, 6),
                    }
                    info["is_success"] = info.get("event") == "success"
                    self._returns[i] = 0.0
                    self._lengths[i] = 0
            infos.append(info)
        return obs, rewards, dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_images(self) -> Sequence[Optional[np.ndarray]]:
        return [None] * self.num_envs

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> List[Any]:
        if attr_name in ("config", "render_mode"):
            value = getattr(self, attr_name, None)
        else:
            value = getattr(self.venv, attr_name)  # AttributeError when absent, as SB3 expects
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise NotImplementedError(
            "the agents of a SuperSuit vector env share their env: set attributes "
            "on the PettingZoo env before building the vector env"
        )

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> List[Any]:
        raise NotImplementedError(
            "env_method is not available through SuperSuit's vector env; call the method on the PettingZoo env"
        )

    def env_is_wrapped(self, wrapper_class, indices: VecEnvIndices = None) -> List[bool]:
        return [False for _ in self._get_indices(indices)]


def _row(obs: Any, i: int, copy: bool = False) -> Any:
    if isinstance(obs, dict):
        return {k: (v[i].copy() if copy else v[i]) for k, v in obs.items()}
    return obs[i].copy() if copy else obs[i]


def _set_row(obs: Any, i: int, value: Any) -> None:
    if isinstance(obs, dict):
        for k in obs:
            obs[k][i] = value[k]
    else:
        obs[i] = value


def _find_config(venv: Any) -> CrowdNavConfig:
    """The agents' config from SuperSuit's vector env (ConcatVecEnv of MarkovVectorEnvs)."""
    for env in [*getattr(venv, "vec_envs", []), venv]:
        par_env = getattr(env, "par_env", None)
        config = getattr(getattr(par_env, "unwrapped", None), "config", None)
        if isinstance(config, CrowdNavConfig):
            return config
    raise ValueError(
        "could not find the crowd env's config on this vector env (e.g. SuperSuit with "
        "num_cpus > 0): pass config=<the ParallelEnv's .config>"
    )


def make_multi_robot_vec_env(n_envs: int = 1, seed: Optional[int] = None, **env_kwargs: Any) -> SB3MultiAgentVecEnv:
    """An SB3 VecEnv of ``n_envs`` copies of :func:`crowd_sim.multi_agent.parallel_env` (``**env_kwargs``).

    Built as ``SB3MultiAgentVecEnv(concat_vec_envs_v1(pettingzoo_env_to_vec_env_v1(
    black_death(parallel_env(...))), n_envs, base_class="gymnasium"))``: ``n_envs × n_agents``
    SB3 envs (slot ``k · n_agents + i`` is agent i of copy k), stepped in this process.
    ``seed`` seeds copy k with ``seed + k`` at the next ``reset()``.
    """
    from crowd_sim.multi_agent import parallel_env

    if isinstance(n_envs, bool) or not isinstance(n_envs, (int, np.integer)) or n_envs < 1:
        raise ValueError(f"n_envs must be an int >= 1, got {n_envs!r}")
    ss = _supersuit()
    par_env = black_death(parallel_env(**env_kwargs))
    venv = ss.concat_vec_envs_v1(
        ss.pettingzoo_env_to_vec_env_v1(par_env), int(n_envs), num_cpus=0, base_class="gymnasium"
    )
    sb3_env = SB3MultiAgentVecEnv(venv, config=par_env.unwrapped.config)
    if seed is not None:
        sb3_env.seed(seed)
    return sb3_env


def evaluate_shared_policy(
    model: Any, env: ParallelEnv, n_episodes: int = 5, seed: Optional[int] = None, deterministic: bool = True
) -> Dict[str, Any]:
    """Run one policy (anything with SB3's ``predict``) for every agent of a crowd ``ParallelEnv``.

    All live agents' observations go through ``model.predict`` as one batch each step. Episode
    ``k`` is reset with ``seed + k`` (when ``seed`` is given). Returns, over the agents'
    episodes (``n_episodes × n_agents`` of them): ``agent_episodes``, ``success_rate``,
    ``collision_rate``, ``timeout_rate``, ``success_time`` (mean s of the successful ones, NaN
    if none) and ``return`` (mean undiscounted return).
    """
    if isinstance(n_episodes, bool) or not isinstance(n_episodes, (int, np.integer)) or n_episodes < 1:
        raise ValueError(f"n_episodes must be an int >= 1, got {n_episodes!r}")
    if isinstance(env, CrowdBlackDeath):
        raise TypeError("evaluate_shared_policy takes the crowd ParallelEnv itself, not its black_death wrapper")
    events: Counter = Counter()
    times: List[float] = []
    returns: List[float] = []
    for k in range(int(n_episodes)):
        obs, _ = env.reset(seed=None if seed is None else seed + k)
        total = dict.fromkeys(env.agents, 0.0)
        while env.agents:
            agents = list(env.agents)
            batch = {key: np.stack([obs[a][key] for a in agents]) for key in obs[agents[0]]}
            actions, _ = model.predict(batch, deterministic=deterministic)
            obs, rewards, terms, truncs, infos = env.step(dict(zip(agents, np.asarray(actions))))
            for a in agents:
                total[a] += rewards[a]
                if terms[a] or truncs[a]:
                    events[infos[a]["event"]] += 1
                    returns.append(total[a])
                    if infos[a]["event"] == "success":
                        times.append(infos[a]["time"])
    n = sum(events.values())
    return {
        "agent_episodes": n,
        "success_rate": events["success"] / n,
        "collision_rate": events["collision"] / n,
        "timeout_rate": events["timeout"] / n,
        "success_time": float(np.mean(times)) if times else float("nan"),
        "return": float(np.mean(returns)),
    }
