"""An SB3 ``VecEnv`` over crowd_sim's batched ``CrowdNavVectorEnv`` (all worlds in one numpy call).

SB3's own ``DummyVecEnv`` steps one Python env per world; this adapter steps every world of a
:class:`crowd_sim.env.CrowdNavVectorEnv` at once and speaks SB3's protocol: automatic reset,
``infos[i]["terminal_observation"]`` and ``infos[i]["TimeLimit.truncated"]`` on timeouts.

    from sb3_crowd.vec_env import make_crowd_vec_env
    venv = make_crowd_vec_env("CrowdNav/CircleCrossing-v0", n_envs=16, seed=0)
"""

from __future__ import annotations

from typing import Any, List, Optional, Sequence

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from crowd_sim.config import CrowdNavConfig
from crowd_sim.env import CrowdNavVectorEnv

#: Methods of the batched env that return one row per world (``env_method`` splits them).
PER_WORLD_METHODS = frozenset({"action_masks"})


class CrowdNavSB3VecEnv(VecEnv):
    """SB3 view of a :class:`CrowdNavVectorEnv`; ``config`` is readable with ``get_attr``."""

    def __init__(self, venv: CrowdNavVectorEnv):
        self.venv = venv
        self.config = venv.config
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self._actions: Optional[np.ndarray] = None

    def reset(self):
        seeds = self._seeds if any(s is not None for s in self._seeds) else None
        options = self._options[0] or None  # the batched env takes one options dict for all worlds
        obs, _ = self.venv.reset(seed=seeds, options=options)
        self._reset_seeds()  # seeds and options apply to one reset, as in SB3's DummyVecEnv
        self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        obs, rewards, terminated, truncated, info = self.venv.step(self._actions)
        dones = terminated | truncated
        infos: List[dict] = []
        for i in range(self.num_envs):
            d = {"event": info["event"][i], "min_dist": float(info["min_dist"][i]), "time": float(info["time"][i])}
            if dones[i]:
                d["terminal_observation"] = {k: v[i] for k, v in info["final_obs"].items()}
                d["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                d["is_success"] = info["event"][i] == "success"
            infos.append(d)
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_images(self) -> Sequence[Optional[np.ndarray]]:
        frames = self.venv.render()
        return list(frames) if frames is not None else [None] * self.num_envs

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> List[Any]:
        value = getattr(self, attr_name) if hasattr(self, attr_name) else getattr(self.venv, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> List[Any]:
        method = getattr(self.venv, method_name)
        if method_name in PER_WORLD_METHODS:  # one call answers for every world: row i is world i's
            rows = method(*method_args, **method_kwargs)
            return [rows[i] for i in self._get_indices(indices)]
        return [method(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def action_masks(self) -> np.ndarray:
        """``[n_envs, n_actions]``: each world's collision-free actions (sb3-contrib's
        ``get_action_masks`` asks ``env_method("action_masks")``, which answers with these rows)."""
        return self.venv.action_masks()

    def env_is_wrapped(self, wrapper_class, indices: VecEnvIndices = None) -> List[bool]:
        return [False for _ in self._get_indices(indices)]


def make_crowd_vec_env(
    env: str | CrowdNavConfig = "CrowdNav/CircleCrossing-v0",
    n_envs: int = 1,
    seed: Optional[int] = None,
    **overrides: Any,
) -> CrowdNavSB3VecEnv:
    """A batched SB3 VecEnv of ``n_envs`` worlds of a registered id (or a config)."""
    from crowd_sim.env import check_num_envs, env_config

    n_envs = check_num_envs(n_envs, "n_envs")
    venv = CrowdNavSB3VecEnv(CrowdNavVectorEnv(num_envs=n_envs, config=env_config(env, **overrides)))
    if seed is not None:
        venv.seed(seed)
    return venv
