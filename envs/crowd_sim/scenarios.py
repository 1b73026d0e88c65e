"""Scenario sampling: where the humans start and where they go.

Pure functions of a random generator, drawing numbers in exactly the order the authors' code
(``CrowdSim.generate_*_human``) draws them, so that seeding a ``numpy.random.RandomState`` with a
reference seed (``crowd_sim.config.SPLIT_SEED_OFFSET``) gives the paper's scene. The generator
may be a ``numpy.random.RandomState`` (reference cases) or a ``numpy.random.Generator`` (ordinary
``reset(seed=...)`` episodes): only ``random()`` and ``uniform(low, high)`` are used.

Every function returns a :class:`HumanSpec` of ``k`` humans (``k`` is ``human_num`` or, with
``min_humans`` set, drawn per episode from ``min_humans .. human_num``; except for the
``"mixed"`` scenario, which draws its own number).

With static obstacles (the config's ``obstacles``) every start and goal is also drawn again until
the human's disc is clear of them; without obstacles nothing is checked, so the draws (and the
paper's scenes) are unchanged. :func:`random_convex_obstacles` and :func:`corridor_walls` make the
obstacles of ``CrowdNav/CircleCrossingObstacles-v0`` and ``CrowdNav/Corridor-v0``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import List, Protocol, Sequence, Tuple

import numpy as np
from numpy.random.bit_generator import ISeedSequence

from crowd_sim.config import CrowdNavConfig
from crowd_sim.obstacles import as_polygons, disc_overlaps

#: The reference code's "mixed" training distribution: P(static crowd) and P(number of humans).
MIXED_STATIC_PROB = 0.2
MIXED_STATIC_HUMAN_NUM = {0: 0.05, 1: 0.2, 2: 0.2, 3: 0.3, 4: 0.1, 5: 0.15}
MIXED_DYNAMIC_HUMAN_NUM = {1: 0.3, 2: 0.3, 3: 0.2, 4: 0.1, 5: 0.1}
#: Size (width, height) in m of the area static humans stand in, in the "mixed" scenario.
MIXED_STATIC_AREA = (4.0, 8.0)
#: Where the reference code parks a dummy human when a static "mixed" crowd has none.
MIXED_DUMMY_POSITION = (0.0, -10.0)
#: Rejection-sampling attempts allowed for one human's start (or goal) before giving up: far more
#: than any feasible scene needs, so the draws of every scene that can be sampled are unchanged,
#: but an infeasible request (e.g. 30 humans on the default 4 m circle) raises instead of looping
#: forever as the reference code does. The 5,000 val/test/train reference cases of each scenario
#: need at most 36 attempts for a whole 5-human scene; 20 humans on the 4 m circle (the 500 test
#: cases: 18 s in all) need up to ~380,000 for a whole scene, which a limit of 100,000 broke.
MAX_SAMPLING_ATTEMPTS = 2_000_000
#: Scenes drawn again, from the same random stream, when a human cannot be placed among those
#: placed before it (a jam, not a crowd too large for the scene): 20 humans on the 4 m circle jam
#: in val cases 213 and 477, and a second draw places them. Only then does the sampler raise
#: "too crowded"; every scene that places on its first draw is unchanged.
SCENE_REDRAWS = 1
#: The corridor scenario: humans walk in a lane of this width (m) centred on the robot's path
#: (x = 0), from one half of the corridor to the other, starting and ending between 1 m and
#: ``circle_radius + 1`` m from its middle. ``corridor_walls()`` bounds it by default.
CORRIDOR_WIDTH = 3.0
#: ``CrowdNav/CircleCrossingObstacles-v0``'s obstacles are ``random_convex_obstacles(CIRCLE_OBSTACLES_SEED)``:
#: one blocks the robot's straight path, two stand beside it.
CIRCLE_OBSTACLES_SEED = 2


class RandomLike(Protocol):
    def random(self) -> float: ...

    def uniform(self, low: float, high: float) -> float: ...


@dataclass
class HumanSpec:
    """Initial state of k humans: positions and goals ``[k, 2]`` (m), radius and v_pref ``[k]``."""

    position: np.ndarray
    goal: np.ndarray
    radius: np.ndarray
    v_pref: np.ndarray

    @property
    def n(self) -> int:
        return len(self.radius)


class _Scene:
    """The agents placed so far (the robot first): their starts and goals as (x, y, radius)
    triples, which the separation rule scans, and the humans as (px, py, gx, gy, radius, v_pref).

    Python floats throughout: the same IEEE operations as numpy scalars give, at a fraction of
    the cost per operation (a scene is drawn at every reset)."""

    __slots__ = ("starts", "goals", "humans")

    def __init__(self, config: CrowdNavConfig):
        (rx, ry), (rgx, rgy) = robot_start(config)
        self.starts: List[Tuple[float, float, float]] = [(rx, ry, config.robot_radius)]
        self.goals: List[Tuple[float, float, float]] = [(rgx, rgy, config.robot_radius)]
        self.humans: List[Tuple[float, float, float, float, float, float]] = []

    def add(self, px: float, py: float, gx: float, gy: float, radius: float, v_pref: float) -> None:
        self.starts.append((px, py, radius))
        self.goals.append((gx, gy, radius))
        self.humans.append((px, py, gx, gy, radius, v_pref))


def robot_start(config: CrowdNavConfig) -> Tuple[Tuple[float, float], Tuple[float, float]]:
    """Robot start and goal: (0, -circle_radius) to (0, +circle_radius), as in the reference code."""
    return (0.0, -config.circle_radius), (0.0, config.circle_radius)


class _Jammed(ValueError):
    """A human found no free place among those placed before it (:func:`_give_up`)."""


def sample_humans(rng: RandomLike, config: CrowdNavConfig) -> HumanSpec:
    """Draw the humans of one episode of ``config.scenario`` (the robot is placed first).

    A scene whose humans jam (one finds no free place in :data:`MAX_SAMPLING_ATTEMPTS` draws) is
    drawn again, with the same number of humans, from where the stream is, up to
    :data:`SCENE_REDRAWS` times; then a ``ValueError`` says the scene is too crowded.
    """
    blocked = _obstacle_check(config)
    human_num = episode_human_num(rng, config)
    for redraw in range(SCENE_REDRAWS + 1):
        try:
            return _draw_scene(rng, config, human_num, blocked)
        except _Jammed as jam:
            if redraw == SCENE_REDRAWS:
                raise ValueError(f"{jam} (the scene was drawn {SCENE_REDRAWS + 1} times)") from None
    raise AssertionError("unreachable")  # pragma: no cover


def _draw_scene(rng: RandomLike, config: CrowdNavConfig, human_num: int, blocked) -> HumanSpec:
    scene = _Scene(config)
    if config.scenario == "circle_crossing":
        for _ in range(human_num):
            _circle_crossing_human(rng, config, scene, blocked)
    elif config.scenario == "square_crossing":
        for _ in range(human_num):
            _square_crossing_human(rng, config, scene, blocked)
    elif config.scenario == "mixed":
        _mixed_humans(rng, config, scene, blocked)
    elif config.scenario == "corridor":
        for _ in range(human_num):
            _corridor_human(rng, config, scene, blocked)
    else:  # pragma: no cover - the config validates the scenario
        raise ValueError(f"unknown scenario {config.scenario!r}")
    table = np.array(scene.humans, dtype=np.float64).reshape(-1, 6)
    return HumanSpec(
        position=table[:, 0:2].copy(),
        goal=table[:, 2:4].copy(),
        radius=table[:, 4].copy(),
        v_pref=table[:, 5].copy(),
    )


def episode_human_num(rng: RandomLike, config: CrowdNavConfig) -> int:
    """The number of humans of one episode: ``human_num``, or, with ``min_humans`` set, a uniform
    draw from ``min_humans .. human_num`` (one ``rng.random()`` before the humans; a fixed crowd
    draws nothing, so its episodes and reference cases are what they are without the option)."""
    if config.min_humans is None:
        return config.human_num
    span = config.human_num - config.min_humans + 1
    return config.min_humans + min(int(rng.random() * span), span - 1)


def _attributes(rng: RandomLike, config: CrowdNavConfig) -> Tuple[float, float]:
    """(radius, v_pref) of a new human; randomised draws v_pref first, then radius."""
    if config.randomize_attributes:
        v_pref = rng.uniform(0.5, 1.5)
        radius = rng.uniform(0.3, 0.5)
        return float(radius), float(v_pref)
    return config.human_radius, config.human_v_pref


def _too_close(x: float, y: float, radius: float, points: Sequence[Tuple[float, float, float]], margin: float) -> bool:
    """Whether a disc of ``radius`` at (x, y) is closer than ``margin`` to one of ``points``
    ((x, y, radius) discs)."""
    hypot = math.hypot
    for ax, ay, ar in points:
        if hypot(x - ax, y - ay) < radius + ar + margin:
            return True
    return False


def _obstacle_check(config: CrowdNavConfig):
    """``blocked(x, y, radius)``: whether a human's disc there overlaps an obstacle; ``None``
    (nothing to check, nothing drawn) when the config has none."""
    if not config.obstacles:
        return None
    polygons = as_polygons(config.obstacles)
    return lambda x, y, radius: bool(disc_overlaps(np.array([x, y]), radius, polygons))


def _give_up(config: CrowdNavConfig, scene: _Scene, what: str) -> ValueError:
    obstacles = f" and {len(config.obstacles)} obstacles" if config.obstacles else ""
    return _Jammed(
        f"scenario {config.scenario!r}: no free {what} for human {len(scene.humans)} (0-based) after "
        f"{MAX_SAMPLING_ATTEMPTS} attempts; the scene is too crowded for human_num={config.human_num}{obstacles} "
        f"(circle_radius={config.circle_radius}, square_width={config.square_width}, "
        f"human_radius={config.human_radius}): use fewer humans, fewer obstacles or a larger scene"
    )


def _circle_crossing_human(rng: RandomLike, config: CrowdNavConfig, scene: _Scene, blocked) -> None:
    radius, v_pref = _attributes(rng, config)
    margin = config.discomfort_dist
    circle = config.circle_radius
    starts, goals = scene.starts, scene.goals
    for _ in range(MAX_SAMPLING_ATTEMPTS):
        angle = rng.random() * np.pi * 2
        px_noise = (rng.random() - 0.5) * v_pref
        py_noise = (rng.random() - 0.5) * v_pref
        # numpy's cos and sin (not math's, which may round differently on some platforms)
        px = circle * float(np.cos(angle)) + px_noise
        py = circle * float(np.sin(angle)) + py_noise
        if not (
            _too_close(px, py, radius, starts, margin)
            or _too_close(px, py, radius, goals, margin)
            or (blocked is not None and (blocked(px, py, radius) or blocked(-px, -py, radius)))
        ):
            break
    else:
        raise _give_up(config, scene, "start")
    scene.add(px, py, -px, -py, radius, v_pref)


def _square_crossing_human(rng: RandomLike, config: CrowdNavConfig, scene: _Scene, blocked) -> None:
    radius, v_pref = _attributes(rng, config)
    margin = config.discomfort_dist
    width = config.square_width
    sign = -1 if rng.random() > 0.5 else 1
    for _ in range(MAX_SAMPLING_ATTEMPTS):
        px = rng.random() * width * 0.5 * sign
        py = (rng.random() - 0.5) * width
        if not (_too_close(px, py, radius, scene.starts, margin) or (blocked is not None and blocked(px, py, radius))):
            break
    else:
        raise _give_up(config, scene, "start")
    for _ in range(MAX_SAMPLING_ATTEMPTS):
        gx = rng.random() * width * 0.5 * -sign
        gy = (rng.random() - 0.5) * width
        if not (_too_close(gx, gy, radius, scene.goals, margin) or (blocked is not None and blocked(gx, gy, radius))):
            break
    else:
        raise _give_up(config, scene, "goal")
    scene.add(float(px), float(py), float(gx), float(gy), radius, v_pref)


def _draw_count(rng: RandomLike, table: dict) -> int:
    prob = rng.random()
    for key, value in sorted(table.items()):
        if prob - value <= 0:
            return key
        prob -= value
    return max(table)  # float round-off: the last bin


def _mixed_humans(rng: RandomLike, config: CrowdNavConfig, scene: _Scene, blocked) -> None:
    """The reference code's ``rule='mixed'``: a static crowd (20%) or circle + square crossers."""
    static = rng.random() < MIXED_STATIC_PROB
    human_num = _draw_count(rng, MIXED_STATIC_HUMAN_NUM if static else MIXED_DYNAMIC_HUMAN_NUM)
    if static:
        width, height = MIXED_STATIC_AREA
        if human_num == 0:
            x, y = MIXED_DUMMY_POSITION
            scene.add(x, y, x, y, config.human_radius, config.human_v_pref)
        for _ in range(human_num):
            # The reference code does not randomise the attributes of static humans.
            radius, v_pref = config.human_radius, config.human_v_pref
            sign = -1 if rng.random() > 0.5 else 1
            for _ in range(MAX_SAMPLING_ATTEMPTS):
                px = rng.random() * width * 0.5 * sign
                py = (rng.random() - 0.5) * height
                if not (
                    _too_close(px, py, radius, scene.starts, config.discomfort_dist)
                    or (blocked is not None and blocked(px, py, radius))
                ):
                    break
            else:
                raise _give_up(config, scene, "position")
            scene.add(float(px), float(py), float(px), float(py), radius, v_pref)
    else:
        for i in range(human_num):
            make = _circle_crossing_human if i < 2 else _square_crossing_human
            make(rng, config, scene, blocked)


def _corridor_human(rng: RandomLike, config: CrowdNavConfig, scene: _Scene, blocked) -> None:
    """A human walking along the corridor (x within ``CORRIDOR_WIDTH / 2 - radius`` of the robot's
    path): a direction (up or down), a start in one half, a goal in the other."""
    radius, v_pref = _attributes(rng, config)
    margin = config.discomfort_dist
    half = max(CORRIDOR_WIDTH / 2 - radius, 0.0)
    far = config.circle_radius + 1.0
    sign = -1 if rng.random() > 0.5 else 1  # +1: walks toward +y, as the robot does
    for _ in range(MAX_SAMPLING_ATTEMPTS):
        px = (rng.random() * 2 - 1) * half
        py = -sign * (1.0 + rng.random() * (far - 1.0))
        if not (_too_close(px, py, radius, scene.starts, margin) or (blocked is not None and blocked(px, py, radius))):
            break
    else:
        raise _give_up(config, scene, "start")
    for _ in range(MAX_SAMPLING_ATTEMPTS):
        gx = (rng.random() * 2 - 1) * half
        gy = sign * (1.0 + rng.random() * (far - 1.0))
        if not (_too_close(gx, gy, radius, scene.goals, margin) or (blocked is not None and blocked(gx, gy, radius))):
            break
    else:
        raise _give_up(config, scene, "goal")
    scene.add(float(px), float(py), float(gx), float(gy), radius, v_pref)


def random_convex_obstacles(
    seed: int = 0,
    n: int = 3,
    region_radius: float = 2.5,
    size: Tuple[float, float] = (0.35, 0.7),
    vertices: Tuple[int, int] = (4, 7),
    gap: float = 0.9,
) -> Tuple[Tuple[Tuple[float, float], ...], ...]:
    """``n`` random convex polygons (counter-clockwise) with centres within ``region_radius`` m of
    the origin, a config's ``obstacles``.

    Each is a polygon of ``vertices`` (inclusive range) corners on a circle of radius in ``size``
    (m), stretched along a random direction (x 0.7 to 1.3) and rotated; their bounding circles
    stay ``gap`` m apart, so humans can walk between them. Drawn from
    ``numpy.random.RandomState(seed)``: the same seed gives the same obstacles everywhere.
    ``CrowdNav/CircleCrossingObstacles-v0`` uses ``random_convex_obstacles(CIRCLE_OBSTACLES_SEED)``.
    """
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    rng = np.random.RandomState(seed)
    centres: List[Tuple[float, float, float]] = []
    out = []
    for i in range(n):
        for _ in range(10_000):
            rho = rng.uniform(*size)
            r = region_radius * math.sqrt(rng.random())
            phi = rng.random() * 2 * math.pi
            cx, cy = r * math.cos(phi), r * math.sin(phi)
            if all(math.hypot(cx - x, cy - y) >= 1.3 * (rho + p) + gap for x, y, p in centres):
                break
        else:
            raise ValueError(f"no room for obstacle {i} of n={n} within region_radius={region_radius} m: use fewer")
        centres.append((cx, cy, rho))
        k = int(rng.randint(vertices[0], vertices[1] + 1))
        jitter = (rng.random(k) - 0.5) * 0.6 * (2 * math.pi / k)  # keeps the angles increasing
        angles = 2 * math.pi * np.arange(k) / k + jitter
        pts = np.stack([np.cos(angles), np.sin(angles)], axis=1) * rho
        stretch, turn = rng.uniform(0.7, 1.3), rng.random() * 2 * math.pi
        c, s = math.cos(turn), math.sin(turn)
        rot = np.array([[c, -s], [s, c]])
        pts = (rot @ np.diag([stretch, 1.0 / stretch]) @ rot.T @ pts.T).T  # det 1: still CCW, convex
        out.append(tuple((round(float(x + cx), 6), round(float(y + cy), 6)) for x, y in pts))
    return tuple(out)


def corridor_walls(
    width: float = CORRIDOR_WIDTH, half_length: float = 5.5, thickness: float = 0.2
) -> Tuple[Tuple[Tuple[float, float], ...], ...]:
    """Two walls (counter-clockwise rectangles) along the y axis, ``width`` m apart (inner faces
    at x = ±width / 2), from y = -half_length to +half_length: ``CrowdNav/Corridor-v0``'s obstacles."""
    if not (width > 0 and half_length > 0 and thickness > 0):
        raise ValueError(f"width, half_length and thickness must be > 0, got {width}, {half_length}, {thickness}")
    w, h, t = width / 2, half_length, thickness
    left = ((-w - t, -h), (-w, -h), (-w, h), (-w - t, h))
    right = ((w, -h), (w + t, -h), (w + t, h), (w, h))
    return (left, right)


def reference_rng(split: str, case: int) -> np.random.RandomState:
    """The legacy generator of reference case ``case`` of ``split`` (seeds: docs/settings.md)."""
    from crowd_sim.config import SPLIT_SEED_OFFSET, SPLIT_SIZE

    if split not in SPLIT_SEED_OFFSET:
        raise ValueError(f"split must be one of {sorted(SPLIT_SEED_OFFSET)}, got {split!r}")
    if not (0 <= int(case) < SPLIT_SIZE[split]):
        raise ValueError(f"case must be in [0, {SPLIT_SIZE[split]}) for split {split!r}, got {case}")
    return legacy_random_state(SPLIT_SEED_OFFSET[split] + int(case))


class _Overwritten(ISeedSequence):
    """The seed sequence of a bit generator whose state is set right after it is made: its
    initial words are never used, so they are zeros, and cheap."""

    def generate_state(self, n_words, dtype=np.uint32):
        # A list: MT19937 copies the words one by one, and indexing a list is far cheaper than
        # indexing an array (and no entropy is drawn from the OS).
        return [0] * n_words


_OVERWRITTEN = _Overwritten()


def legacy_random_state(seed: int) -> np.random.RandomState:
    """``numpy.random.RandomState(seed)``, in the same state, made ~20x faster.

    ``RandomState(seed)`` first seeds its MT19937 from OS entropy through a SeedSequence (most of
    its ~0.2 ms), then overwrites that state with the legacy seeding of ``seed``. Here the first
    state comes from a seed sequence of zeros and ``RandomState.seed(seed)`` (the same legacy
    seeding) sets the state: the same 624 words, position and Gaussian cache
    (tests/test_scenarios.py compares the states).
    """
    try:
        rs = np.random.RandomState(np.random.MT19937(_OVERWRITTEN))
    except (TypeError, ValueError, AttributeError):  # a numpy that builds its state otherwise
        return np.random.RandomState(seed)
    rs.seed(seed)
    return rs
