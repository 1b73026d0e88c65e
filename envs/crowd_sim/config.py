"""One validated configuration for the crowd world: every default (docs/settings.md) lives here.

`CrowdNavConfig`'s fields are the keyword arguments of every environment
(``gymnasium.make("CrowdNav/CircleCrossing-v0", human_num=10)``), so this dataclass is the single
source of truth for the paper's constants (time step, radii, speeds, rewards, ORCA parameters).
Construction validates every field and raises a ``ValueError`` (or ``TypeError``) naming it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields
from typing import Any, Optional, Tuple

from crowd_sim.humans import DEFAULT_HUMAN_MODEL, available_human_models

SCENARIOS = ("circle_crossing", "square_crossing", "mixed", "corridor")
KINEMATICS = ("holonomic", "unicycle")
ACTION_TYPES = ("discrete", "velocity")
LOOKAHEADS = ("true", "linear")
COLLISION_CHECKS = ("reference", "exact")
SPLITS = ("train", "val", "test")

#: Seed offset of each split of the reference cases (docs/settings.md): case k of split s uses
#: ``numpy.random.RandomState(SPLIT_SEED_OFFSET[s] + k)``.
SPLIT_SEED_OFFSET = {"val": 0, "test": 1000, "train": 2000}
#: Number of cases of each split that the reference code offers (val and test: 1000 seeds each
#: before the next split's seeds start; the paper evaluates on the first 500 test cases).
SPLIT_SIZE = {"val": 1000, "test": 1000, "train": 2**32 - 1 - 2000}

#: Bound of every observation entry (m, m/s, rad): the observation space is a float32 Box
#: [-OBSERVATION_BOUND, OBSERVATION_BOUND] (crowd_sim.env).
OBSERVATION_BOUND = 1e4
#: Largest accepted value of each kind of field, far beyond any crowd-navigation setting, so that
#: every state, observation and reward stays finite (``robot_v_pref=1e300`` would be inf in
#: float32): lengths in m, speeds in m/s, times in s, reward magnitudes.
MAX_LENGTH = 1000.0
MAX_SPEED = 100.0
MAX_TIME = 1e4
MAX_REWARD = 1e6
#: The fields each bound applies to.
LENGTH_FIELDS = (
    "circle_radius",
    "square_width",
    "human_radius",
    "robot_radius",
    "discomfort_dist",
    "orca_neighbor_dist",
    "orca_radius_margin",
    "human_safety_space",
)
SPEED_FIELDS = ("human_v_pref", "robot_v_pref")
TIME_FIELDS = ("time_step", "time_limit", "orca_time_horizon", "time_horizon_obst")
REWARD_FIELDS = (
    "success_reward",
    "collision_penalty",
    "discomfort_penalty_factor",
    "progress_reward_factor",
    "terminal_reward_scale",
)
#: Training reward options (crowd_sim.world.shape_reward): they change what a learner is paid,
#: never the world, the episodes or the reported (paper) reward.
TRAINING_REWARD_FIELDS = ("progress_reward_factor", "progress_discount", "terminal_reward_scale")
#: Randomised humans draw their v_pref from U(0.5, 1.5) m/s (``randomize_attributes``).
RANDOMIZED_MAX_V_PREF = 1.5


@dataclass(frozen=True)
class CrowdNavConfig:
    """Settings of a crowd-navigation world (defaults: docs/settings.md, i.e. the authors' code).

    World
        scenario: ``"circle_crossing"``, ``"square_crossing"``, ``"mixed"`` (the reference
            code's training mix of static and crossing crowds, 0–5 humans) or ``"corridor"``
            (humans walking up and down the robot's path, ``CrowdNav/Corridor-v0``).
        human_num: number of humans (5 in the paper; CADRL trains with 1).
        min_humans: when set, each episode draws its number of humans uniformly from
            ``min_humans .. human_num`` (before its humans, from the episode's generator): a crowd
            of varying size for training (``env_kwargs={human_num: 20, min_humans: 1}``); the
            unused slots are masked. Default ``None``: always ``human_num``.
        max_humans: observation slots for humans (padding + mask); default ``human_num``
            (``max(human_num, 5)`` for ``"mixed"``).
        robot_visible: humans see (and avoid) the robot (paper Table II) or not (Table I).
        randomize_attributes: human v_pref ~ U(0.5, 1.5) and radius ~ U(0.3, 0.5).
        time_step: dt in s. time_limit: in s; the episode times out once ``t >= time_limit - 1``
            (the reference code's rule: 24 s for the default 25 s).
        circle_radius, square_width: scenario sizes in m.
        human_radius, human_v_pref, robot_radius, robot_v_pref: in m and m/s.
        obstacles: static obstacles shared by every episode, a tuple of polygons, each a tuple of
            (x, y) vertices in m in counter-clockwise order (two vertices: a two-sided segment);
            default none. Humans avoid them (both human models), the robot colliding with one
            ends the episode, the observation shows their edges (:mod:`crowd_sim.obstacles`).
        max_obstacle_segments: observation slots for obstacle edges (``obs["obstacles"]``, the
            nearest first); default: every edge of ``obstacles``.
    Robot
        kinematics: ``"holonomic"`` (velocity = action) or ``"unicycle"`` (rotate, then move).
        action_type: ``"discrete"`` (``Discrete(81)``: stop + 5 speeds × 16 headings) or
            ``"velocity"`` (``Box``: (vx, vy) for holonomic, (v, rotation) for unicycle).
        speed_samples, rotation_samples: the discrete action grid (5 and 16).
        lookahead: what the observation's ``humans_next`` holds: ``"true"`` the simulator's
            true next human states (the paper's training and tests), ``"linear"`` a
            constant-velocity propagation (deployable).
    Reward
        success_reward (+1), collision_penalty (-0.25), discomfort_dist (0.2 m),
        discomfort_penalty_factor (0.5; the invisible-setting ids set it to 0 as Table I does).
        collision_check: ``"reference"`` (relative motion uses the humans' velocities from before
            the step, as the authors' code does) or ``"exact"`` (their applied velocities).
        Training reward options, off by default (the reward is then the paper's; ``info`` and
        ``result["paper_reward"]`` always carry the paper's, and every evaluation reports it):
        progress_reward_factor (w, 0): adds w · (γ Φ(s') − Φ(s)), Φ = −distance to the goal, a
        potential-based progress term; progress_discount (γ, 1.0): its per-step discount (the
        learner's for the optimal policy to be unchanged); terminal_reward_scale (1.0):
        multiplies the success and collision rewards (:func:`crowd_sim.world.shape_reward`).
    Humans
        human_model: the model that moves the humans, a name registered in
            :mod:`crowd_sim.humans` (``"orca"``, the default: RVO2's ORCA, as in the paper;
            ``"social_force"``: PySocialForce's social force model; add models with
            ``crowd_sim.humans.register_human_model``). See docs/settings.md.
        orca_neighbor_dist (10 m), orca_max_neighbors (10), orca_time_horizon (5 s),
        orca_radius_margin (0.01 m added to every radius), human_safety_space (0 m): the ORCA
            model's settings (the margin is also the ORCA robot baseline's).
        time_horizon_obst (5 s): RVO2's ``timeHorizonObst``, the ORCA horizon for obstacles.
    Episodes
        case_split: when set (``"train"``, ``"val"``, ``"test"``), a ``reset()`` without options
            draws the next reference case of that split (as the authors' code does) instead of
            an episode from the env's own generator.
    """

    scenario: str = "circle_crossing"
    human_num: int = 5
    max_humans: Optional[int] = None
    min_humans: Optional[int] = None
    robot_visible: bool = False
    randomize_attributes: bool = False
    kinematics: str = "holonomic"
    action_type: str = "discrete"
    lookahead: str = "true"
    time_step: float = 0.25
    time_limit: float = 25.0
    circle_radius: float = 4.0
    square_width: float = 10.0
    human_radius: float = 0.3
    human_v_pref: float = 1.0
    robot_radius: float = 0.3
    robot_v_pref: float = 1.0
    success_reward: float = 1.0
    collision_penalty: float = -0.25
    discomfort_dist: float = 0.2
    discomfort_penalty_factor: float = 0.5
    collision_check: str = "reference"
    speed_samples: int = 5
    rotation_samples: int = 16
    orca_neighbor_dist: float = 10.0
    orca_max_neighbors: int = 10
    orca_time_horizon: float = 5.0
    orca_radius_margin: float = 0.01
    human_safety_space: float = 0.0
    human_model: str = DEFAULT_HUMAN_MODEL
    case_split: Optional[str] = None
    obstacles: Tuple[Tuple[Tuple[float, float], ...], ...] = ()
    max_obstacle_segments: Optional[int] = None
    time_horizon_obst: float = 5.0
    progress_reward_factor: float = 0.0
    progress_discount: float = 1.0
    terminal_reward_scale: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "obstacles", _normalize_obstacles(self.obstacles))
        if self.max_obstacle_segments is None:
            object.__setattr__(self, "max_obstacle_segments", _edge_count(self.obstacles))
        if self.max_humans is None:
            if isinstance(self.human_num, bool) or not _is_integral(self.human_num):
                raise TypeError(f"human_num must be an int, got {self.human_num!r}")
            object.__setattr__(self, "max_humans", self._default_max_humans())
        self._validate()

    def _default_max_humans(self) -> int:
        return max(self.human_num, 5) if self.scenario == "mixed" else max(self.human_num, 1)

    # -- validation -------------------------------------------------------------------------
    def _validate(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            expected = _FIELD_TYPES[f.name]
            if value is None and f.name in ("case_split", "min_humans"):
                continue
            if expected is tuple:
                continue  # obstacles: normalised and checked below
            if expected is bool:
                if not isinstance(value, (bool,)) and not _is_np_bool(value):
                    raise TypeError(f"{f.name} must be a bool, got {value!r}")
                object.__setattr__(self, f.name, bool(value))
            elif expected is int:
                if isinstance(value, bool) or not _is_integral(value):
                    raise TypeError(f"{f.name} must be an int, got {value!r}")
                object.__setattr__(self, f.name, int(value))
            elif expected is float:
                if isinstance(value, bool) or not _is_real(value):
                    raise TypeError(f"{f.name} must be a number, got {value!r}")
                if not math.isfinite(float(value)):
                    raise ValueError(f"{f.name} must be finite, got {value!r}")
                object.__setattr__(self, f.name, float(value))
            elif expected is str:
                if not isinstance(value, str):
                    raise TypeError(f"{f.name} must be a str, got {value!r}")
        _choice("scenario", self.scenario, SCENARIOS)
        _choice("kinematics", self.kinematics, KINEMATICS)
        _choice("action_type", self.action_type, ACTION_TYPES)
        _choice("lookahead", self.lookahead, LOOKAHEADS)
        _choice("collision_check", self.collision_check, COLLISION_CHECKS)
        _choice("human_model", self.human_model, available_human_models())
        if self.case_split is not None:
            _choice("case_split", self.case_split, SPLITS)
        if self.human_num < 0:
            raise ValueError(f"human_num must be >= 0, got {self.human_num}")
        if self.max_humans < max(self.human_num, 1):
            raise ValueError(f"max_humans ({self.max_humans}) must be >= human_num ({self.human_num}) and >= 1")
        if self.min_humans is not None:
            if not 0 <= self.min_humans <= self.human_num:
                raise ValueError(f"min_humans must be in [0, human_num={self.human_num}], got {self.min_humans}")
            if self.scenario == "mixed":
                raise ValueError("scenario 'mixed' draws its own number of humans: min_humans must be None")
        if self.scenario == "mixed" and self.max_humans < 5:
            raise ValueError(f"scenario 'mixed' draws up to 5 humans: max_humans must be >= 5, got {self.max_humans}")
        for name in (
            "time_step",
            "time_limit",
            "circle_radius",
            "square_width",
            "human_radius",
            "human_v_pref",
            "robot_radius",
            "robot_v_pref",
            "orca_neighbor_dist",
            "orca_time_horizon",
            "time_horizon_obst",
        ):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in (
            "discomfort_dist",
            "discomfort_penalty_factor",
            "orca_radius_margin",
            "human_safety_space",
            "progress_reward_factor",
            "terminal_reward_scale",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0 < self.progress_discount <= 1:
            raise ValueError(f"progress_discount must be in (0, 1], got {self.progress_discount}")
        if self.time_limit <= self.time_step:
            raise ValueError(f"time_limit ({self.time_limit}) must exceed time_step ({self.time_step})")
        for name in ("speed_samples", "rotation_samples", "orca_max_neighbors"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        self._validate_obstacles()
        for names, bound, unit in (
            (LENGTH_FIELDS, MAX_LENGTH, " m"),
            (SPEED_FIELDS, MAX_SPEED, " m/s"),
            (TIME_FIELDS, MAX_TIME, " s"),
            (REWARD_FIELDS, MAX_REWARD, " in magnitude"),
        ):
            for name in names:
                if abs(getattr(self, name)) > bound:
                    raise ValueError(f"{name} must be at most {bound:g}{unit}, got {getattr(self, name)!r}")
        # Agents move at most at their preferred speed until the timeout: the farthest point any
        # of them can reach must stay inside the observation space.
        speed = max(self.robot_v_pref, RANDOMIZED_MAX_V_PREF if self.randomize_attributes else self.human_v_pref)
        reach = max(self.circle_radius, self.square_width) + speed * self.time_limit
        if reach > OBSERVATION_BOUND:
            raise ValueError(
                f"agents could move {reach:g} m from the centre (scene size {max(self.circle_radius, self.square_width):g} m "
                f"+ speed {speed:g} m/s x time_limit {self.time_limit:g} s), beyond the observation bound "
                f"{OBSERVATION_BOUND:g} m: use a lower speed or time_limit"
            )

    def _validate_obstacles(self) -> None:
        if self.obstacles and self.max_obstacle_segments < 1:
            raise ValueError(f"max_obstacle_segments must be >= 1 with obstacles, got {self.max_obstacle_segments}")
        if self.max_obstacle_segments < 0:
            raise ValueError(f"max_obstacle_segments must be >= 0, got {self.max_obstacle_segments}")
        if not self.obstacles:
            return
        import numpy as np

        # The ORCA kernel's checks: shape, finite, repeated vertex, zero area, self-intersection,
        # clockwise order, each a one-line error naming ``obstacles[i]``.
        from crowd_sim.humans.orca import _validate_polygon
        from crowd_sim.obstacles import disc_overlaps

        polygons = [_validate_polygon(p, q) for q, p in enumerate(self.obstacles)]
        for q, p in enumerate(polygons):
            if np.abs(p).max() > MAX_LENGTH:
                raise ValueError(f"obstacles[{q}] has a vertex beyond {MAX_LENGTH:g} m from the origin")
        # The robot's start and goal (crowd_sim.scenarios.robot_start) must be free.
        for what, y in (("start", -self.circle_radius), ("goal", self.circle_radius)):
            hit = disc_overlaps(np.array([[0.0, y]]), self.robot_radius, polygons)[0]
            if hit:
                raise ValueError(
                    f"obstacles cover the robot's {what} (0, {y:g}) (robot_radius {self.robot_radius:g} m): "
                    "move the obstacles or change circle_radius"
                )

    # -- derived quantities -----------------------------------------------------------------
    @property
    def timeout_time(self) -> float:
        """Simulated time at which a step is a timeout: ``time_limit - 1`` (reference code)."""
        return self.time_limit - 1.0

    @property
    def n_actions(self) -> int:
        """Size of the discrete action set: stop + speeds × headings (81 by default)."""
        return 1 + self.speed_samples * self.rotation_samples

    def replace(self, **changes: Any) -> "CrowdNavConfig":
        """A copy with some fields changed (validated again)."""
        _check_names(changes)
        if "human_num" in changes and "max_humans" not in changes and self.max_humans == self._default_max_humans():
            changes["max_humans"] = None  # it followed human_num: let it follow the new value
        if (
            "obstacles" in changes
            and "max_obstacle_segments" not in changes
            and self.max_obstacle_segments == _edge_count(self.obstacles)
        ):
            changes["max_obstacle_segments"] = None  # it followed the obstacles: let it follow the new ones
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_kwargs(cls, **kwargs: Any) -> "CrowdNavConfig":
        """Build from env kwargs, with a clear error for an unknown field."""
        _check_names(kwargs)
        return cls(**kwargs)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


_FIELD_TYPES = {
    "scenario": str,
    "human_num": int,
    "max_humans": int,
    "min_humans": int,
    "robot_visible": bool,
    "randomize_attributes": bool,
    "kinematics": str,
    "action_type": str,
    "lookahead": str,
    "time_step": float,
    "time_limit": float,
    "circle_radius": float,
    "square_width": float,
    "human_radius": float,
    "human_v_pref": float,
    "robot_radius": float,
    "robot_v_pref": float,
    "success_reward": float,
    "collision_penalty": float,
    "discomfort_dist": float,
    "discomfort_penalty_factor": float,
    "collision_check": str,
    "speed_samples": int,
    "rotation_samples": int,
    "orca_neighbor_dist": float,
    "orca_max_neighbors": int,
    "orca_time_horizon": float,
    "orca_radius_margin": float,
    "human_safety_space": float,
    "human_model": str,
    "case_split": str,
    "obstacles": tuple,
    "max_obstacle_segments": int,
    "time_horizon_obst": float,
    "progress_reward_factor": float,
    "progress_discount": float,
    "terminal_reward_scale": float,
}


def _normalize_obstacles(obstacles: Any) -> tuple:
    """``obstacles`` as a tuple of polygons, each a tuple of ``(x, y)`` float tuples (hashable,
    so the config stays a frozen value); the geometry is checked in ``_validate``."""
    import numpy as np

    if obstacles is None:
        return ()
    if isinstance(obstacles, np.ndarray) and obstacles.ndim == 2:
        raise ValueError("obstacles must be a list of polygons [k, 2]; wrap a single polygon in a list")
    if isinstance(obstacles, (str, bytes)) or not hasattr(obstacles, "__iter__"):
        raise TypeError(f"obstacles must be a sequence of polygons (arrays [k, 2]), got {obstacles!r}")
    out = []
    for q, poly in enumerate(obstacles):
        try:
            a = np.array(poly, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"obstacles[{q}] must be a numeric array [k, 2] of vertices: {exc}") from None
        if a.ndim != 2 or a.shape[1] != 2:
            raise ValueError(f"obstacles[{q}] must have shape [k, 2] with k >= 2 vertices, got {a.shape}")
        out.append(tuple((float(x), float(y)) for x, y in a))
    return tuple(out)


def _edge_count(obstacles: tuple) -> int:
    """Number of edges of the polygons (a segment has one, a k-gon k)."""
    return sum(1 if len(p) == 2 else len(p) for p in obstacles)


def _check_names(kwargs: dict) -> None:
    names = {f.name for f in fields(CrowdNavConfig)}
    unknown = sorted(set(kwargs) - names)
    if unknown:
        raise TypeError(f"unknown CrowdNav config field(s) {unknown}; valid fields: {sorted(names)}")


def _choice(name: str, value: str, options: tuple) -> None:
    if value not in options:
        raise ValueError(f"{name} must be one of {list(options)}, got {value!r}")


def _is_np_bool(value: Any) -> bool:
    import numpy as np

    return isinstance(value, np.bool_)


def _is_integral(value: Any) -> bool:
    import numbers

    return isinstance(value, numbers.Integral)


def _is_real(value: Any) -> bool:
    import numbers

    return isinstance(value, numbers.Real)
