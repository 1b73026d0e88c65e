"""Gymnasium environments over :class:`crowd_sim.world.CrowdWorld`.

``CrowdNavEnv`` is a thin single-world view; ``CrowdNavVectorEnv`` steps ``num_envs`` worlds in one
call (numpy, no subprocesses) and is every registered id's ``vector_entry_point``, so
``gymnasium.make_vec(id, num_envs=64, vectorization_mode="vector_entry_point")`` uses it.
"""

from __future__ import annotations

import copy
from typing import Any, Dict, Optional, Sequence, Tuple, Union

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from crowd_sim.config import OBSERVATION_BOUND, SPLIT_SIZE, SPLITS, CrowdNavConfig
from crowd_sim.fields import HUMAN, ROBOT
from crowd_sim.scenarios import HumanSpec, reference_rng, sample_humans
from crowd_sim.world import COLLIDED_NONE, COLLISION_WITH_NAMES, EVENT_COLLISION, EVENT_NAMES, CrowdWorld, safe_actions

_BIG = np.float32(OBSERVATION_BOUND)
#: Scalar action types that need no array checks (bool, also an int, is refused by the full check).
_INT_TYPES = frozenset({int, np.int64, np.int32})
#: EVENT_NAMES and COLLISION_WITH_NAMES as object arrays: the vector env's ``infos["event"]`` and
#: ``infos["collision_with"]`` are takes from them.
_EVENT_NAME_ARRAY = np.array(EVENT_NAMES, dtype=object)
_COLLISION_WITH_NAME_ARRAY = np.array(COLLISION_WITH_NAMES, dtype=object)
#: Immutable value types a deep copy may share (what ``copy.deepcopy`` returns as they are).
_ATOMIC = frozenset({str, float, int, bool, type(None)})


class StepInfo(dict):
    """The single env's step ``info``: a plain ``dict`` (same keys and values) whose deep copy is cheap.

    SB3's ``DummyVecEnv`` deep-copies every env's info at every step, and ``copy.deepcopy`` of a
    dict walks it item by item (several µs per env and step, a large share of a step). This
    copy shares the immutable values (str, float, int, bool, None), which ``deepcopy`` would return
    unchanged anyway, and deep-copies anything else added later (``terminal_observation``,
    Monitor's ``episode``) with the same ``memo``, so the copy is what ``deepcopy`` would give.
    """

    __slots__ = ()

    def __deepcopy__(self, memo: dict) -> "StepInfo":
        if _ATOMIC.issuperset(map(type, self.values())) and _ATOMIC.issuperset(map(type, self)):
            return StepInfo(self)
        out = StepInfo()
        memo[id(self)] = out
        for key, value in self.items():
            out[key if type(key) in _ATOMIC else copy.deepcopy(key, memo)] = (
                value if type(value) in _ATOMIC else copy.deepcopy(value, memo)
            )
        return out


def make_spaces(config: CrowdNavConfig) -> Tuple[spaces.Dict, spaces.Space]:
    """Observation and action spaces of one world under ``config``."""
    H = config.max_humans
    obs = spaces.Dict(
        {
            "robot": spaces.Box(-_BIG, _BIG, (len(ROBOT),), np.float32),
            "humans": spaces.Box(-_BIG, _BIG, (H, len(HUMAN)), np.float32),
            "humans_mask": spaces.Box(0.0, 1.0, (H,), np.float32),
            "humans_next": spaces.Box(-_BIG, _BIG, (H, len(HUMAN)), np.float32),
        }
    )
    if config.obstacles:  # only then: the spaces of worlds without obstacles stay as they were
        M = config.max_obstacle_segments
        obs["obstacles"] = spaces.Box(-_BIG, _BIG, (M, 4), np.float32)
        obs["obstacles_mask"] = spaces.Box(0.0, 1.0, (M,), np.float32)
    if config.action_type == "discrete":
        act: spaces.Space = spaces.Discrete(config.n_actions)
    elif config.kinematics == "holonomic":
        v = config.robot_v_pref
        act = spaces.Box(-v, v, (2,), np.float32)
    else:
        act = spaces.Box(
            np.array([0.0, -np.pi / 4], np.float32),
            np.array([config.robot_v_pref, np.pi / 4], np.float32),
            dtype=np.float32,
        )
    return obs, act


class CaseSource:
    """Draws the humans of new episodes: reference cases by split, or a generator's episodes.

    Split mode walks the cases ``start, start + stride, start + 2 stride, ...`` of each split
    (a vector env's world i uses start i and stride num_envs, so its worlds never repeat a case).
    """

    def __init__(self, config: CrowdNavConfig, start: int = 0, stride: int = 1):
        self.config = config
        self.stride = stride
        self.counter = {s: start for s in SPLITS}

    def draw(self, np_random: np.random.Generator, options: Optional[dict]) -> Tuple[HumanSpec, Dict[str, Any]]:
        """The humans of the next episode and its case info (``{"split", "case"}``, or ``{}``).

        ``options``: the reset options ``split`` and ``case``; without a split (here or in the
        config's ``case_split``) the episode comes from ``np_random``.
        """
        if not options and self.config.case_split is None:  # the common case: a generator's episode
            return sample_humans(np_random, self.config), {}
        options = dict(options or {})
        unknown = set(options) - {"split", "case"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; valid: 'split', 'case'")
        split = options.get("split", self.config.case_split)
        if split is None:
            if "case" in options:
                raise ValueError("reset option 'case' needs a 'split' ('train', 'val' or 'test')")
            return sample_humans(np_random, self.config), {}
        if split not in SPLITS:
            raise ValueError(f"reset option 'split' must be one of {list(SPLITS)}, got {split!r}")
        case = options.get("case")
        if case is None:
            case = self.counter[split]
        if isinstance(case, bool) or not isinstance(case, (int, np.integer)):
            raise TypeError(f"reset option 'case' must be an int, got {case!r}")
        self.counter[split] = (int(case) + self.stride) % SPLIT_SIZE[split]
        spec = sample_humans(reference_rng(split, int(case)), self.config)
        return spec, {"split": split, "case": int(case)}


def resolve_config(
    config: Optional[CrowdNavConfig], kwargs: Dict[str, Any], render_mode: Optional[str], render_modes: Sequence[str]
) -> CrowdNavConfig:
    """The env's config from ``config=`` and/or field kwargs; validates ``render_mode`` too."""
    if render_mode is not None and render_mode not in render_modes:
        raise ValueError(f"render_mode must be one of {list(render_modes)}, got {render_mode!r}")
    if config is None:
        return CrowdNavConfig.from_kwargs(**kwargs)
    if not isinstance(config, CrowdNavConfig):
        raise TypeError(
            f"config must be a crowd_sim.config.CrowdNavConfig (or None), got {config!r}; "
            "pass the config's fields as keyword arguments instead"
        )
    return config.replace(**kwargs) if kwargs else config


def check_num_envs(num_envs: Any, name: str = "num_envs") -> int:
    """``num_envs`` as an int >= 1; a ``TypeError``/``ValueError`` naming it otherwise (2.5 is not 2)."""
    if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)):
        raise TypeError(f"{name} must be an int, got {num_envs!r}")
    if num_envs < 1:
        raise ValueError(f"{name} must be >= 1, got {num_envs}")
    return int(num_envs)


def check_actions(config: CrowdNavConfig, action_space: spaces.Space, actions: np.ndarray, batched: bool) -> np.ndarray:
    """Validate a (batch of) action(s): a clear error, never a silent clip.

    Returns discrete actions as int indices ``[N]`` (``[1]`` unbatched), velocity actions as
    float64 ``[N, 2]`` (``[1, 2]`` unbatched).
    """
    if config.action_type == "discrete":
        if not batched and type(actions) in _INT_TYPES and 0 <= actions < action_space.n:
            return np.array([actions], dtype=np.int64)  # the common case, without array checks
        a = np.asarray(actions)
        if a.dtype.kind not in "iu":
            if a.dtype.kind == "f" and np.all(np.isfinite(a)) and np.all(a == np.round(a)):
                a = a.astype(np.int64)
            else:
                raise TypeError(f"discrete actions must be integers in [0, {action_space.n}), got {actions!r}")
        if a.size and (a.min() < 0 or a.max() >= action_space.n):
            raise ValueError(f"action out of range: must be in [0, {action_space.n}), got {actions!r}")
        return a.reshape(-1) if batched else a.reshape(1)
    a = np.asarray(actions, dtype=np.float64)
    expected = (2,) if not batched else (a.shape[0] if a.ndim == 2 else -1, 2)
    if a.ndim != (2 if batched else 1) or a.shape[-1] != 2:
        raise ValueError(f"velocity actions must have shape {expected}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action contains NaN or inf: {actions!r}")
    low, high = action_space.low.astype(np.float64), action_space.high.astype(np.float64)
    tol = 1e-5
    if (a < low - tol).any() or (a > high + tol).any():
        raise ValueError(f"action {actions!r} outside the action space [{low}, {high}]")
    return a.reshape(-1, 2)


def _info(result: Dict[str, np.ndarray], i: int) -> StepInfo:
    event = int(result["event"].item(i))
    info = StepInfo(
        event=EVENT_NAMES[event],
        min_dist=float(result["min_dist"].item(i)),
        time=float(result["time"].item(i)),
        paper_reward=float(result["paper_reward"].item(i)),
    )
    if event == EVENT_COLLISION and "collision_with" in result:
        info["collision_with"] = COLLISION_WITH_NAMES[int(result["collision_with"].item(i))]
    return info


def _collision_infos(result: Dict[str, np.ndarray], collided: np.ndarray) -> Dict[str, np.ndarray]:
    """The vector env's ``collision_with`` info (and its ``_collision_with`` mask) of the rows
    ``collided`` (bool, rows whose step was a collision); ``{}`` when there are none."""
    if not np.count_nonzero(collided):
        return {}
    names = _COLLISION_WITH_NAME_ARRAY[np.where(collided, result["collision_with"], COLLIDED_NONE)]
    return {"collision_with": names, "_collision_with": collided}


class CrowdNavEnv(gym.Env):
    """A robot crossing a crowd of humans to its goal (Chen et al., ICRA 2019).

    ## Description
    The robot starts at (0, -4) at rest and must reach (0, 4) among ``human_num`` humans that
    walk toward their own goals (circle crossing: the point opposite their start; square
    crossing: the other side of a square), driven by the human model (``human_model``, ORCA by
    default; see :mod:`crowd_sim.humans`). With ``robot_visible=False`` (paper Table I) the ORCA
    humans ignore the robot; with ``True`` (Table II) they avoid it. All settings are the
    fields of :class:`crowd_sim.config.CrowdNavConfig`, passed as keyword arguments
    (docs/settings.md).

    ## Action Space
    ``Discrete(81)`` by default: index 0 is stop, index ``1 + 5 h + k`` moves at speed
    ``(e^{(k+1)/5} - 1)/(e - 1) v_pref`` along heading ``2π h / 16`` (world frame, holonomic) or
    rotates by the h-th of 16 angles in [-π/4, π/4] first (unicycle).
    ``action_type="velocity"``: ``Box`` (vx, vy) in [-v_pref, v_pref] (holonomic) or
    (v, rotation) (unicycle). Out-of-space or NaN actions raise ``ValueError``.

    ## Observation Space
    A ``Dict`` of float32 Boxes in the world frame (``H = max_humans``):
    ``robot`` (9,): px, py, vx, vy, radius, gx, gy, v_pref, theta (:data:`crowd_sim.fields.ROBOT`);
    ``humans`` (H, 5): px, py, vx, vy, radius per human slot (zeros where absent;
    :data:`crowd_sim.fields.HUMAN`);
    ``humans_mask`` (H,): 1 for a present human, 0 for padding;
    ``humans_next`` (H, 5): the humans after this step: their true next states (from the human
    model, computed before the robot acts) or, with ``lookahead="linear"``, constant-velocity predictions.
    With static obstacles (``obstacles``) also ``obstacles`` (M, 4): the M =
    ``max_obstacle_segments`` obstacle edges nearest the robot, nearest first, as endpoints
    (ax, ay, bx, by), and ``obstacles_mask`` (M,).

    ## Rewards
    Per step, first case that holds: timeout (t ≥ time_limit - 1) 0; collision (d_min < 0)
    -0.25; success (robot within its radius of the goal) +1; discomfort (d_min < 0.2 m)
    (d_min - 0.2) · discomfort_penalty_factor · dt; else 0. d_min is the closest distance
    between the boundaries of the robot and any human during the step, from their relative
    straight-line motion; as in the authors' code, the humans' velocities from before the step
    are used there (``collision_check="exact"`` uses the velocities they then move with).

    ## Starting State
    The robot at rest at (0, -circle_radius) heading +y, the humans at rest at sampled starts.
    ``reset(seed=s)`` draws an episode from the env's generator; ``reset(options={"split":
    "test", "case": k})`` gives reference case k (the paper's test scene k; splits ``"val"``,
    ``"test"``, ``"train"``); ``reset(options={"split": "test"})`` the split's next case.

    ## Episode End
    Terminated on collision or success, truncated on timeout (after 24 s with the default
    ``time_limit=25``, the reference code's rule). ``info`` holds ``event`` (``"success"``,
    ``"collision"``, ``"timeout"``, ``"discomfort"`` or ``"none"``), ``min_dist`` (d_min in m)
    and ``time`` (simulated s after the step); on a collision also ``collision_with``
    (``"human"``, or ``"obstacle"`` when the robot's disc touched an obstacle during the step).

    ## Arguments
    Any field of :class:`~crowd_sim.config.CrowdNavConfig` (``scenario``, ``human_num``,
    ``max_humans``, ``robot_visible``, ``randomize_attributes``, ``kinematics``,
    ``action_type``, ``lookahead``, ``human_model``, ``time_step``, ``time_limit``, ...), plus ``render_mode``
    (``"rgb_array"`` or ``"human"``) or ``config=CrowdNavConfig(...)``.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 4}

    def __init__(self, render_mode: Optional[str] = None, config: Optional[CrowdNavConfig] = None, **kwargs: Any):
        config = resolve_config(config, kwargs, render_mode, self.metadata["render_modes"])
        self.config = config
        self.render_mode = render_mode
        self.observation_space, self.action_space = make_spaces(config)
        self.metadata = dict(self.metadata, render_fps=int(round(1.0 / config.time_step)))
        self.world = CrowdWorld(config, 1)
        # A holonomic robot's discrete actions: each one's velocity row [1, 2] (the step reads it,
        # never writes it), so that an int action needs no array checks or lookups.
        self._action_rows = (
            [self.world._action_vel[i : i + 1] for i in range(self.action_space.n)]
            if config.action_type == "discrete" and self.world._action_vel is not None
            else None
        )
        self._n_actions = len(self._action_rows) if self._action_rows is not None else 0
        self._cases = CaseSource(config)
        self._needs_reset = True
        self._renderer = None

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        spec, case_info = self._cases.draw(self.np_random, options)
        self.world.reset_worlds([0], [spec])
        self._needs_reset = False
        info = {"event": "none", "min_dist": float("inf"), "time": 0.0, **case_info}
        if self.render_mode == "human":
            self.render()
        return self._obs(), info

    def step(self, action):
        if self._needs_reset:
            raise RuntimeError("call reset() before step() (the episode has ended or never started)")
        world = self.world
        rows = self._action_rows
        if rows is not None and type(action) in _INT_TYPES and 0 <= action < self._n_actions:
            vel, theta = rows[action], world.robot_theta  # the step copies both
        else:
            a = check_actions(self.config, self.action_space, action, batched=False)
            vel, theta = world.robot_action_velocity(
                a if self.config.action_type == "discrete" else a.reshape(1, 2), self.config.action_type
            )
        if world._fast_one and world._own_step():
            (reward, d_min, sim_time, event, hit, terminated, truncated), obs = world._step_one(vel, theta)
            info = StepInfo(event=EVENT_NAMES[event], min_dist=d_min, time=sim_time, paper_reward=reward)
            if event == EVENT_COLLISION:
                info["collision_with"] = COLLISION_WITH_NAMES[hit]
        else:
            result, obs = world.step_and_observe(vel, theta)
            reward = float(result["reward"].item(0))
            terminated, truncated = bool(result["terminated"].item(0)), bool(result["truncated"].item(0))
            obs = {k: v[0] for k, v in obs.items()}
            info = _info(result, 0)
        self._needs_reset = terminated or truncated
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, info

    def _obs(self) -> Dict[str, np.ndarray]:
        return {k: v[0] for k, v in self.world.observation().items()}

    def action_masks(self) -> np.ndarray:
        """``[n_actions]`` bool: the actions whose next step does not collide, by what the robot
        now observes (:func:`crowd_sim.world.safe_actions`; all True if every action does).
        sb3-contrib's ``MaskablePPO`` reads it; discrete actions only."""
        return safe_actions(self.config, self.world.observation())[0]

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' to make()")
            return None
        from crowd_sim.render import FrameRenderer

        if self._renderer is None:
            self._renderer = FrameRenderer(self.config, human=self.render_mode == "human")
        frame = self._renderer.draw(self.world, 0)
        return None if self.render_mode == "human" else frame

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class CrowdNavVectorEnv(VectorEnv):
    """``num_envs`` crowd worlds stepped in one numpy call (same-step autoreset).

    Same spaces, rewards and episode rules as :class:`CrowdNavEnv`, batched. When a world's
    episode ends, it is reset in the same ``step`` call (``metadata["autoreset_mode"]`` is
    ``SAME_STEP``): the returned observation is the new episode's, the last observation of the
    ended one is in ``infos["final_obs"]`` and its info in ``infos["final_info"]`` (rows where
    ``infos["_final_obs"]`` is True). ``reset(seed=s)`` seeds world i with ``s + i``;
    ``reset(options={"split": "test", "cases": [k0, k1, ...]})`` starts world i on reference
    case ``k_i`` (then each world draws the split's next cases, ``k_i + num_envs``, ...).

    ``autoreset=False`` (``metadata["autoreset_mode"]`` ``DISABLED``) leaves ended worlds as they
    are: they keep stepping until the next ``reset()`` (their rewards and events then mean
    nothing), and no next scene is drawn. Evaluation uses it: it runs each world once, and
    drawing unused next scenes costs time (seconds for 500 dense 20-human scenes).
    """

    metadata = {"render_modes": ["rgb_array"], "autoreset_mode": AutoresetMode.SAME_STEP, "render_fps": 4}

    def __init__(
        self,
        num_envs: int = 1,
        render_mode: Optional[str] = None,
        config: Optional[CrowdNavConfig] = None,
        autoreset: bool = True,
        **kwargs: Any,
    ):
        config = resolve_config(config, kwargs, render_mode, self.metadata["render_modes"])
        self.config = config
        self.autoreset = bool(autoreset)
        if not self.autoreset:
            self.metadata = dict(self.metadata, autoreset_mode=AutoresetMode.DISABLED)
        self.num_envs = check_num_envs(num_envs)
        self._every = np.ones(self.num_envs, bool)  # copied for the info masks of every world
        self.world = CrowdWorld(config, self.num_envs)
        self.render_mode = render_mode
        self.single_observation_space, self.single_action_space = make_spaces(config)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._generators = [np.random.default_rng() for _ in range(self.num_envs)]
        self._cases = [CaseSource(config, start=i, stride=self.num_envs) for i in range(self.num_envs)]
        self._split: Optional[str] = config.case_split
        self._needs_reset = True
        self._renderer = None

    def reset(self, *, seed: Optional[int | Sequence[int]] = None, options: Optional[dict] = None):
        super().reset(seed=seed if isinstance(seed, (int, np.integer)) or seed is None else None)
        if seed is not None:
            seeds = [int(seed) + i for i in range(self.num_envs)] if isinstance(seed, (int, np.integer)) else list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"got {len(seeds)} seeds for {self.num_envs} worlds")
            self._generators = [np.random.default_rng(s) for s in seeds]
        options = dict(options or {})
        cases = options.pop("cases", None)
        if "case" in options:
            raise ValueError("the vector env takes 'cases' (one per world), not 'case'")
        self._split = options.get("split", self.config.case_split)
        if cases is not None:
            array = np.asarray(cases)
            if array.dtype.kind not in "iu":  # as the single env's 'case': 1.7 or "3" is not a case number
                raise TypeError(f"reset option 'cases' must be ints (one per world), got {cases!r}")
            cases = [int(c) for c in array.reshape(-1)]
            if len(cases) != self.num_envs:
                raise ValueError(f"got {len(cases)} cases for {self.num_envs} worlds")
            if self._split is None:
                raise ValueError("reset option 'cases' needs a 'split' ('train', 'val' or 'test')")
        specs, infos = [], []
        for i in range(self.num_envs):
            opts = dict(options)
            if cases is not None:
                opts["case"] = cases[i]
            spec, case_info = self._cases[i].draw(self._generators[i], opts)
            specs.append(spec)
            infos.append(case_info)
        self.world.reset_worlds(np.arange(self.num_envs), specs)
        self._needs_reset = False
        return self.world.observation(), self._batch_reset_info(infos)

    def _batch_reset_info(self, infos: Sequence[dict]) -> Dict[str, Any]:
        n = self.num_envs
        out: Dict[str, Any] = {
            "event": np.array(["none"] * n, dtype=object),
            "_event": np.ones(n, bool),
            "min_dist": np.full(n, np.inf),
            "_min_dist": np.ones(n, bool),
            "time": np.zeros(n),
            "_time": np.ones(n, bool),
        }
        if infos and "case" in infos[0]:
            out["case"] = np.array([d["case"] for d in infos])
            out["_case"] = np.ones(n, bool)
        return out

    def step(self, actions):
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        a = check_actions(self.config, self.single_action_space, actions, batched=True)
        if len(a) != self.num_envs:
            raise ValueError(f"expected {self.num_envs} actions, got {len(a)}")
        vel, theta = self.world.robot_action_velocity(a, self.config.action_type)
        result, obs = self.world.step_and_observe(vel, theta)
        done = result["terminated"] | result["truncated"]
        collided = result["event"] == EVENT_COLLISION
        any_collided = bool(np.count_nonzero(collided))
        every = self._every
        infos: Dict[str, Any] = {
            "event": _EVENT_NAME_ARRAY[result["event"]],
            "_event": every.copy(),
            "min_dist": result["min_dist"],
            "_min_dist": every.copy(),
            "time": result["time"],
            "_time": every.copy(),
            "paper_reward": result["paper_reward"],
            "_paper_reward": every.copy(),
        }
        if any_collided:
            # A collision ends the episode: with autoreset its info is in final_info only, as
            # gymnasium's same-step autoreset reports an ended episode's info.
            infos.update(_collision_infos(result, collided & ~done if self.autoreset else collided))
        if self.autoreset and np.count_nonzero(done):
            ended = np.flatnonzero(done)
            infos["final_obs"] = obs  # its own arrays: the returned observation is a new one
            infos["_final_obs"] = done.copy()
            infos["final_info"] = {
                "event": infos["event"].copy(),
                "_event": done.copy(),
                "min_dist": result["min_dist"].copy(),
                "_min_dist": done.copy(),
                "time": result["time"].copy(),
                "_time": done.copy(),
                "paper_reward": result["paper_reward"].copy(),
                "_paper_reward": done.copy(),
                **(_collision_infos(result, collided & done) if any_collided else {}),
            }
            infos["_final_info"] = done.copy()
            opts = {"split": self._split} if self._split else None
            specs = [self._cases[i].draw(self._generators[i], opts)[0] for i in ended]
            self.world.reset_worlds(ended, specs)
            obs = self.world.observation()
        return obs, result["reward"].astype(np.float64), result["terminated"], result["truncated"], infos

    def render(self):
        if self.render_mode is None:
            return None
        from crowd_sim.render import FrameRenderer

        if self._renderer is None:
            self._renderer = FrameRenderer(self.config)
        return np.stack([self._renderer.draw(self.world, i) for i in range(self.num_envs)])

    def action_masks(self) -> np.ndarray:
        """``[num_envs, n_actions]`` bool: each world's actions whose next step does not collide
        (:meth:`CrowdNavEnv.action_masks`)."""
        return safe_actions(self.config, self.world.observation())

    def close_extras(self, **kwargs: Any) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def env_config(env: Union[str, CrowdNavConfig, None] = None, **overrides: Any) -> CrowdNavConfig:
    """The config of a registered id (its kwargs applied to the defaults, then ``overrides``) or of
    a given config; a ``ValueError`` lists the registered ids for an unknown one."""
    if isinstance(env, CrowdNavConfig):
        return env.replace(**overrides) if overrides else env
    import gymnasium

    import crowd_sim  # noqa: F401  (registers the ids)

    env_id = env or "CrowdNav/CircleCrossing-v0"
    if env_id.startswith("crowd_sim:"):
        env_id = env_id.split(":", 1)[1]
    spec = gymnasium.registry.get(env_id)
    if spec is None or spec.entry_point != "crowd_sim.env:CrowdNavEnv":
        known = sorted(k for k in gymnasium.registry if k.startswith("CrowdNav/"))
        what = "unknown env id" if spec is None else "not a crowd_sim env id"
        raise ValueError(f"{what} {env_id!r}; registered CrowdNav ids: {known}")
    kwargs = dict(gymnasium.registry[env_id].kwargs)
    kwargs.update(overrides)
    return CrowdNavConfig.from_kwargs(**kwargs)
