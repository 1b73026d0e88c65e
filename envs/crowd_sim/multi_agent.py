"""Several robots in one crowd: a PettingZoo ``ParallelEnv`` over the same world as ``CrowdNavEnv``.

``parallel_env(n_robots=3, human_num=5)`` puts ``n_robots`` learning robots among ``human_num``
humans (ORCA by default). Every robot is an agent (``"robot_0"``, ``"robot_1"``, ...) with exactly the
single-robot env's spaces, so one shared policy (DVL, PPO, ...) drives them all:

- **observation**: the ``Dict`` of :class:`crowd_sim.env.CrowdNavEnv` (``robot``, ``humans``,
  ``humans_mask``, ``humans_next``; float32, world frame) with ``max_humans + n_robots - 1``
  human slots: slots ``0 .. max_humans - 1`` are the humans (padding masked out as usual), the
  last ``n_robots - 1`` slots are the *other* robots in index order, seen like humans
  (position, velocity, radius). A robot that has finished leaves the world: its slot is then
  masked out. ``humans_next`` holds the humans' true next states (their model's, or constant velocity
  with ``lookahead="linear"``); for the other robots, whose actions are chosen at the same time,
  it is always the constant-velocity prediction;
- **action**: ``Discrete(81)`` per robot (the same action set, :func:`crowd_sim.world.action_table`;
  ``action_type="velocity"`` gives the same ``Box`` as the single-robot env);
- **reward**: :func:`crowd_sim.world.step_reward` (the same function, called once for every robot
  with the humans and the other robots as the obstacles): timeout 0, collision -0.25, success
  +1, discomfort ``(d_min - 0.2) · factor · dt``. Robot–human pairs use ``collision_check`` as
  the single-robot env does; robot–robot pairs always use both robots' actual velocities during
  the step, so a robot–robot collision is a collision for both;
- **episode end, per agent** (PettingZoo parallel semantics): an agent that collides or reaches
  its goal is *terminated*; at the time limit (``t >= time_limit - 1``) every agent left is
  *truncated*; a finished agent is removed from ``agents`` (its last observation, reward and
  flags are in that step's dicts) and from the world: nobody sees it or collides with it again.
  ``info`` holds ``event``, ``min_dist`` and ``time`` as in the single-robot env, and on a
  collision ``collision_with``: ``"human"`` or ``"robot"``.

Humans are driven by the config's human model exactly as in the single-robot world (ORCA by
default, :mod:`crowd_sim.humans`; the model sees every robot still in the episode): with
``robot_visible=True`` (paper Table II) ORCA humans see and avoid every robot, otherwise they
ignore all robots (Table I). The world steps with the single-robot world's functions
(:mod:`crowd_sim.world`), on one world's arrays with ``R`` robots.

Placement: ``robot_0`` starts at (0, -circle_radius) with its goal at (0, +circle_radius), as in
the single-robot env; the other robots are drawn by the scenario's sampler
(:func:`crowd_sim.scenarios.sample_humans`) before the humans, as if they were the first humans
(circle crossing: on the circle, goal opposite), then given the robot's radius and v_pref. With
``n_robots=1`` an episode is therefore exactly the single-robot env's episode for the same
generator (and ``reset(options={"split": "test", "case": k})`` the paper's test scene k).

``all_learning=True`` is CADRL's multi-agent setting: there are no ORCA humans, the
``human_num`` humans are learning agents too (robots with the robot's radius, v_pref and action
set, placed where the humans would be), so there are ``n_robots + human_num`` agents.

Example (runnable)::

    from crowd_sim.multi_agent import parallel_env

    env = parallel_env(n_robots=3, human_num=5, robot_visible=True)
    observations, infos = env.reset(seed=0)
    while env.agents:
        actions = {agent: env.action_space(agent).sample() for agent in env.agents}
        observations, rewards, terminations, truncations, infos = env.step(actions)
    print({agent: info["event"] for agent, info in infos.items()})

``env(**kwargs)`` is the same environment as a PettingZoo AEC env (``parallel_to_aec``). For
Stable-Baselines3 through SuperSuit see :mod:`sb3_crowd.multi_agent`.
"""

from __future__ import annotations

import warnings
from typing import Any, Dict, List, Optional, Tuple

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from crowd_sim.config import CrowdNavConfig
from crowd_sim.env import CaseSource, check_actions, make_spaces, resolve_config
from crowd_sim.humans import make_human_model
from crowd_sim.scenarios import HumanSpec, robot_start
from crowd_sim.world import (
    EVENT_COLLISION,
    EVENT_NAMES,
    action_table,
    actions_to_velocities,
    collision_check_velocities,
    lookahead_velocities,
    move_humans,
    next_human_velocities,
    observation_dict,
    robot_vectors,
    step_outcome,
)

#: ``info["collision_with"]`` of a robot's collision: with a human, or with another robot.
ROBOT_COLLISION_WITH = ("", "human", "robot")

__all__ = ["CrowdNavParallelEnv", "MultiRobotWorld", "parallel_env", "env", "agent_config"]

#: Reset options the env understands (others are ignored with a warning: PettingZoo's API test
#: passes an arbitrary one).
RESET_OPTIONS = ("split", "case")


def agent_config(config: CrowdNavConfig, n_robots: int, all_learning: bool = False) -> CrowdNavConfig:
    """The single-robot config one agent sees: ``human_num`` = other agents, one slot for each.

    With ``H`` humans in ``max_humans`` slots and ``R`` robots, every agent observes
    ``max_humans + R - 1`` slots (``R - 1`` with ``all_learning``, where ``R = n_robots +
    human_num`` and there are no humans). Its observation space is that of
    ``CrowdNavEnv(config=agent_config(...))``, and it is the config a DVL policy's lookahead
    reads (action set, time step, reward).
    """
    if config.scenario == "mixed" and (n_robots > 1 or all_learning):
        raise ValueError(
            "scenario 'mixed' (a random number of humans) supports one robot only, "
            f"got n_robots={n_robots}, all_learning={all_learning}"
        )
    if all_learning:
        n_agents = n_robots + config.human_num
        if n_agents < 2:
            raise ValueError(f"all_learning needs at least 2 agents (n_robots + human_num), got {n_agents}")
        return config.replace(human_num=n_agents - 1, max_humans=n_agents - 1)
    return config.replace(human_num=config.human_num + n_robots - 1, max_humans=config.max_humans + n_robots - 1)


class MultiRobotWorld:
    """One crowd world with ``R`` robots and ``H`` human slots, as arrays.

    Attributes (float64 unless said): ``robot_pos``, ``robot_vel``, ``robot_goal`` ``[R, 2]``;
    ``robot_theta``, ``robot_radius``, ``robot_v_pref`` ``[R]``; ``robot_active`` ``[R]`` bool
    (still in the episode); ``time`` (s, a float); ``human_pos``, ``human_vel``, ``human_goal``,
    ``human_next_vel`` ``[H, 2]``; ``human_radius``, ``human_v_pref`` ``[H]``; ``human_mask``
    ``[H]`` bool; ``human_model`` (the :class:`~crowd_sim.humans.HumanModel` of
    ``config.human_model``). An agent's obstacles are ``K = H + R - 1`` slots: the human slots,
    then the other robots in index order (:meth:`others`).
    """

    def __init__(self, config: CrowdNavConfig, n_robots: int, human_slots: int):
        if config.obstacles:
            raise ValueError("obstacles: the multi-robot env has no static obstacles yet; use a single-robot env")
        if config.progress_reward_factor != 0.0 or config.terminal_reward_scale != 1.0:
            raise ValueError(
                "progress_reward_factor/terminal_reward_scale: the multi-robot env has the paper's reward only"
            )
        self.config = config
        self.n_robots = R = int(n_robots)
        self.human_slots = H = int(human_slots)
        self.robot_pos = np.zeros((R, 2))
        self.robot_vel = np.zeros((R, 2))
        self.robot_goal = np.zeros((R, 2))
        self.robot_theta = np.zeros(R)
        self.robot_radius = np.full(R, config.robot_radius)
        self.robot_v_pref = np.full(R, config.robot_v_pref)
        self.robot_active = np.zeros(R, dtype=bool)
        self.time = 0.0
        self.human_pos = np.zeros((H, 2))
        self.human_vel = np.zeros((H, 2))
        self.human_goal = np.zeros((H, 2))
        self.human_next_vel = np.zeros((H, 2))
        self.human_radius = np.full(H, config.human_radius)
        self.human_v_pref = np.full(H, config.human_v_pref)
        self.human_mask = np.zeros(H, dtype=bool)
        self.human_model = make_human_model(config.human_model)
        self.actions = action_table(config)
        #: ``[R, R - 1]``: for robot i, the indices of the other robots in index order.
        self.other_robots = np.array([[j for j in range(R) if j != i] for i in range(R)], dtype=np.int64).reshape(
            R, R - 1
        )

    def reset(self, spec: HumanSpec) -> None:
        """New episode: robot 0 as in the single-robot env, robots 1.. from the first ``R - 1``
        agents of ``spec`` (the scenario sampler's output), the humans from the rest."""
        R, H = self.n_robots, self.human_slots
        c = self.config
        k = spec.n - (R - 1)
        if k < 0 or k > H:
            raise ValueError(f"the scenario drew {spec.n} agents for {R - 1} extra robots and {H} human slots")
        (sx, sy), (gx, gy) = robot_start(c)
        self.robot_pos[0], self.robot_goal[0] = (sx, sy), (gx, gy)
        self.robot_pos[1:] = spec.position[: R - 1]
        self.robot_goal[1:] = spec.goal[: R - 1]
        self.robot_vel[:] = 0.0
        self.robot_radius[:] = c.robot_radius
        self.robot_v_pref[:] = c.robot_v_pref
        d = self.robot_goal - self.robot_pos
        self.robot_theta[:] = np.arctan2(d[:, 1], d[:, 0])  # facing the goal (pi/2 for robot 0)
        self.robot_active[:] = True
        self.time = 0.0
        self.human_mask[:] = False
        self.human_mask[:k] = True
        for name, value, pad in (
            ("pos", spec.position, 0.0),
            ("goal", spec.goal, 0.0),
            ("radius", spec.radius, c.human_radius),
            ("v_pref", spec.v_pref, c.human_v_pref),
        ):
            arr = getattr(self, "human_" + name)
            arr[...] = pad
            arr[:k] = value[R - 1 :]
        self.human_vel[:] = 0.0
        self.compute_human_velocities()

    def compute_human_velocities(self) -> None:
        """Set ``human_next_vel`` from the current state (the human model, as one world whose
        robots are the active ones: ORCA humans see them when ``robot_visible``)."""
        self.human_next_vel = next_human_velocities(
            self.human_model,
            self.config,
            self.robot_pos[None],
            self.robot_vel[None],
            self.robot_radius[None],
            self.robot_active[None],
            self.human_pos[None],
            self.human_vel[None],
            self.human_goal[None],
            self.human_radius[None],
            self.human_v_pref[None],
            self.human_mask[None],
        )[0]

    def others(
        self, robot_vel: Optional[np.ndarray] = None, human_vel: Optional[np.ndarray] = None
    ) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Every robot's obstacles: positions and velocities ``[R, K, 2]``, radii and mask ``[R, K]``.

        Slots ``0 .. H-1`` are the humans, the rest the other robots (masked when inactive).
        ``robot_vel`` ``[R, 2]`` / ``human_vel`` ``[H, 2]`` replace the current velocities.
        """
        R = self.n_robots
        rv = self.robot_vel if robot_vel is None else robot_vel
        hv = self.human_vel if human_vel is None else human_vel
        idx = self.other_robots
        pos = np.concatenate([np.broadcast_to(self.human_pos, (R, self.human_slots, 2)), self.robot_pos[idx]], axis=1)
        vel = np.concatenate([np.broadcast_to(hv, (R, self.human_slots, 2)), rv[idx]], axis=1)
        radius = np.concatenate(
            [np.broadcast_to(self.human_radius, (R, self.human_slots)), self.robot_radius[idx]], axis=1
        )
        mask = np.concatenate([np.broadcast_to(self.human_mask, (R, self.human_slots)), self.robot_active[idx]], axis=1)
        return pos, vel, radius, mask

    def action_velocity(self, actions: np.ndarray, kind: str) -> Tuple[np.ndarray, np.ndarray]:
        """World-frame velocities ``[R, 2]`` and headings ``[R]`` of every robot's action.

        ``kind="discrete"``: indices ``[R]`` into the action table; ``"velocity"``: ``[R, 2]``.
        """
        return actions_to_velocities(self.config, self.actions, actions, self.robot_theta, kind)

    def step(self, robot_vel: np.ndarray, robot_theta: np.ndarray) -> Dict[str, np.ndarray]:
        """Advance one time step; active robots move at ``robot_vel`` ``[R, 2]``.

        Returns ``[R]`` arrays ``reward``, ``event``, ``min_dist``, ``terminated``, ``truncated``
        (inactive robots: 0, none, inf, False, False) and the ``time`` after the step. Robots
        that finish become inactive.
        """
        c = self.config
        active = self.robot_active.copy()
        robot_vel = np.where(active[:, None], robot_vel, 0.0)
        # Robot-robot pairs use both robots' actual velocities, whatever collision_check says.
        check = collision_check_velocities(c, self.human_vel, self.human_next_vel)
        pos, vel, radius, mask = self.others(robot_vel=robot_vel, human_vel=check)
        result = step_outcome(
            c,
            np.full(self.n_robots, self.time),
            self.robot_pos,
            robot_vel,
            self.robot_goal,
            self.robot_radius,
            pos,
            vel,
            radius,
            mask,
            active=active,
        )
        collided = result["event"] == EVENT_COLLISION
        if collided.any():  # with a human or another robot: the same check with the humans only
            humans_only = mask.copy()
            humans_only[:, self.human_slots :] = False
            by_human = step_outcome(
                c,
                np.full(self.n_robots, self.time),
                self.robot_pos,
                robot_vel,
                self.robot_goal,
                self.robot_radius,
                pos,
                vel,
                radius,
                humans_only,
                active=active,
            )["event"]
            result["collision_with"] = np.where(collided, np.where(by_human == EVENT_COLLISION, 1, 2), 0)
        self.robot_pos = self.robot_pos + robot_vel * c.time_step
        self.robot_vel = np.where(active[:, None], robot_vel, self.robot_vel)
        self.robot_theta = np.where(active, robot_theta, self.robot_theta)
        self.human_pos, self.human_vel = move_humans(c, self.human_pos, self.human_next_vel)
        self.time += c.time_step
        self.robot_active &= ~(result["terminated"] | result["truncated"])
        self.compute_human_velocities()
        result["time"] = self.time
        return result

    def observation(self, dtype=np.float32) -> Dict[str, np.ndarray]:
        """Every robot's observation, batched ``[R, ...]`` (the single-robot layout, ``K`` slots)."""
        c = self.config
        pos, vel, radius, mask = self.others()
        next_vel = vel.copy()  # the other robots: constant velocity
        next_vel[:, : self.human_slots] = lookahead_velocities(c.lookahead, self.human_vel, self.human_next_vel)
        return observation_dict(c, robot_vectors(self), pos, vel, radius, mask, next_vel, dtype)


class CrowdNavParallelEnv(ParallelEnv):
    """Several robots navigating among ORCA humans (PettingZoo ``ParallelEnv``); see the module doc.

    :param n_robots: number of learning robots (>= 1).
    :param all_learning: the humans are learning agents too (no ORCA humans): CADRL's
        multi-agent setting, ``n_robots + human_num`` agents.
    :param render_mode: ``None`` or ``"rgb_array"`` (the scene drawn around ``robot_0``: it is
        the robot disc, every other agent a numbered disc).
    :param config: a :class:`~crowd_sim.config.CrowdNavConfig`; any of its fields may also be
        given as keyword arguments (``human_num``, ``robot_visible``, ``scenario``, ...).

    Attributes: ``config`` is the per-agent view (:func:`agent_config`: the single-robot config
    whose spaces and lookahead every agent has); ``world_config`` the given config; ``world``
    the :class:`MultiRobotWorld`.
    """

    metadata = {
        "render_modes": ["rgb_array"],
        "name": "crowd_nav_multi_robot_v0",
        "is_parallelizable": True,
        "render_fps": 4,
    }

    def __init__(
        self,
        n_robots: int = 2,
        all_learning: bool = False,
        render_mode: Optional[str] = None,
        config: Optional[CrowdNavConfig] = None,
        **kwargs: Any,
    ):
        if isinstance(n_robots, bool) or not isinstance(n_robots, (int, np.integer)):
            raise TypeError(f"n_robots must be an int, got {n_robots!r}")
        if n_robots < 1:
            raise ValueError(f"n_robots must be >= 1, got {n_robots}")
        if not isinstance(all_learning, (bool, np.bool_)):
            raise TypeError(f"all_learning must be a bool, got {all_learning!r}")
        world_config = resolve_config(config, kwargs, render_mode, self.metadata["render_modes"])
        self.world_config = world_config
        self.n_robots = int(n_robots)
        self.all_learning = bool(all_learning)
        self.config = agent_config(world_config, self.n_robots, self.all_learning)
        n_agents = self.config.human_num + 1 if self.all_learning else self.n_robots
        human_slots = 0 if self.all_learning else world_config.max_humans
        self.world = MultiRobotWorld(self.config, n_agents, human_slots)
        self.render_mode = render_mode
        self.metadata = dict(self.metadata, render_fps=int(round(1.0 / world_config.time_step)))
        self.possible_agents: List[str] = [f"robot_{i}" for i in range(n_agents)]
        self.agents: List[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._spaces = {a: make_spaces(self.config) for a in self.possible_agents}
        # The scenario sampler places the extra robots first, then the humans: that is
        # sample_humans under the agent view's human_num (R - 1 + human_num).
        self._cases = CaseSource(self.config)
        self._np_random: Optional[np.random.Generator] = None  # made at the first reset
        self._renderer = None

    # -- spaces -----------------------------------------------------------------------------
    def observation_space(self, agent: str) -> spaces.Dict:
        return self._spaces[self._agent(agent)][0]

    def action_space(self, agent: str) -> spaces.Space:
        return self._spaces[self._agent(agent)][1]

    def _agent(self, agent: str) -> str:
        if agent not in self._index:
            raise KeyError(f"unknown agent {agent!r}; agents are {self.possible_agents}")
        return agent

    # -- episodes ---------------------------------------------------------------------------
    def reset(self, seed: Optional[int] = None, options: Optional[dict] = None):
        """Start an episode: ``seed`` seeds the env's generator; ``options`` may hold ``split``
        and ``case`` (a reference case, as in :class:`~crowd_sim.env.CrowdNavEnv`).

        Returns ``(observations, infos)`` keyed by agent (infos: the case, if any).
        """
        if seed is not None or self._np_random is None:
            self._np_random, _ = seeding.np_random(seed)
        options = dict(options or {})
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            warnings.warn(f"ignoring unknown reset option(s) {unknown}; valid: {list(RESET_OPTIONS)}", stacklevel=2)
            options = {k: v for k, v in options.items() if k in RESET_OPTIONS}
        spec, case_info = self._cases.draw(self._np_random, options)
        self.world.reset(spec)
        self.agents = self.possible_agents[:]
        obs = self.world.observation()
        observations = {a: {k: v[i] for k, v in obs.items()} for i, a in enumerate(self.agents)}
        return observations, {a: dict(case_info) for a in self.agents}

    def step(self, actions: Dict[str, Any]):
        """One step of every live agent; ``actions`` maps each live agent to its action.

        Actions of agents that have already finished are ignored (padding wrappers send them);
        a missing live agent, an unknown name or an out-of-space action raise ``ValueError``.
        Returns ``(observations, rewards, terminations, truncations, infos)`` for the agents that
        were live at the start of the step; the finished ones are then removed from ``agents``.
        """
        if not self.agents:
            raise RuntimeError("call reset() before step() (every agent has finished, or the episode never started)")
        if not isinstance(actions, dict):
            raise TypeError(f"actions must be a dict {{agent: action}}, got {type(actions).__name__}")
        unknown = sorted(set(actions) - set(self.possible_agents), key=str)
        if unknown:
            raise ValueError(f"unknown agent(s) {unknown}; agents are {self.possible_agents}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for live agent(s) {missing}")
        c = self.config
        live = [self._index[a] for a in self.agents]
        space = self._spaces[self.agents[0]][1]
        if c.action_type == "discrete":
            a = np.zeros(self.world.n_robots, dtype=np.int64)
        else:
            a = np.zeros((self.world.n_robots, 2))
        for agent, i in zip(self.agents, live):
            a[i] = check_actions(c, space, actions[agent], batched=False)[0]
        vel, theta = self.world.action_velocity(a, c.action_type)
        result = self.world.step(vel, theta)
        obs = self.world.observation()
        observations, rewards, terminations, truncations, infos = {}, {}, {}, {}, {}
        for agent, i in zip(self.agents, live):
            observations[agent] = {k: v[i] for k, v in obs.items()}
            rewards[agent] = float(result["reward"][i])
            terminations[agent] = bool(result["terminated"][i])
            truncations[agent] = bool(result["truncated"][i])
            infos[agent] = {
                "event": EVENT_NAMES[int(result["event"][i])],
                "min_dist": float(result["min_dist"][i]),
                "time": float(result["time"]),
                "paper_reward": float(result["reward"][i]),  # the only reward here (no training options)
            }
            if result["event"][i] == EVENT_COLLISION:  # as the single env, or another robot
                infos[agent]["collision_with"] = ROBOT_COLLISION_WITH[int(result["collision_with"][i])]
        self.agents = [a for a in self.agents if not (terminations[a] or truncations[a])]
        return observations, rewards, terminations, truncations, infos

    # -- rendering --------------------------------------------------------------------------
    def render(self):
        """An RGB frame ``uint8 [size, size, 3]`` around ``robot_0`` (``render_mode="rgb_array"``)."""
        if self.render_mode is None:
            warnings.warn("render() called without a render_mode; pass render_mode='rgb_array'", stacklevel=2)
            return None
        from crowd_sim.render import FrameRenderer

        if self._renderer is None:
            self._renderer = FrameRenderer(self.config)
        w = self.world
        pos, vel, radius, mask = w.others()
        done = [a for a in self.possible_agents if a not in self.agents]
        return self._renderer.draw_scene(
            robot_pos=w.robot_pos[0],
            robot_vel=w.robot_vel[0],
            robot_radius=w.robot_radius[0],
            goal=w.robot_goal[0],
            human_pos=pos[0],
            human_vel=vel[0],
            human_radius=radius[0],
            human_mask=mask[0],
            time=w.time,
            status=f"{len(done)} finished" if done else "",
        )

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self):  # picklable (SuperSuit copies the env with cloudpickle)
        state = self.__dict__.copy()
        state["_renderer"] = None
        return state


def parallel_env(
    n_robots: int = 2, human_num: Optional[int] = None, all_learning: bool = False, **kwargs: Any
) -> CrowdNavParallelEnv:
    """The multi-robot crowd env as a PettingZoo ``ParallelEnv`` (see the module docstring).

    ``human_num``: ORCA humans (learning agents with ``all_learning``); ``None`` keeps the
    config's (5 by default). ``kwargs``: ``render_mode``, ``config`` or any
    :class:`~crowd_sim.config.CrowdNavConfig` field.
    """
    if human_num is not None:
        kwargs["human_num"] = human_num
    return CrowdNavParallelEnv(n_robots=n_robots, all_learning=all_learning, **kwargs)


def env(**kwargs: Any):
    """The same environment as a PettingZoo AEC env (``parallel_to_aec(parallel_env(**kwargs))``)."""
    return parallel_to_aec(parallel_env(**kwargs))
