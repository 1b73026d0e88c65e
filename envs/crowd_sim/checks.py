"""Property checks of the simulator: generated scenes, the invariants of one step, a fuzz loop.

What every world step must satisfy, whatever the scene, the robot settings or the human model:
no NaN or inf anywhere, speeds within their limits, and an event and reward that are the first
of the reward cases (docs/settings.md) that holds, recomputed here from the state before the step
with an independent formula. Scenes go beyond what the scenario samplers produce (overlapping and
coincident starts, humans at their goals, zero and maximal speeds), so a new human model or a
change to ``world.py`` can be fuzzed with them::

    from crowd_sim.checks import fuzz_steps
    summary = fuzz_steps(100_000, seed=0)
    assert summary["violations"] == 0, summary["first_violations"]

Also :func:`episode_digest`, a hash of a seeded episode, to compare runs across processes and
machines. The checks raise ``AssertionError`` (numpy.testing's, or a plain ``assert``'s) naming
what failed.
"""

from __future__ import annotations

import hashlib
from typing import Any, Dict, Mapping, Optional, Tuple

import numpy as np

from crowd_sim.config import CrowdNavConfig
from crowd_sim.world import (
    EVENT_COLLISION,
    EVENT_DISCOMFORT,
    EVENT_NAMES,
    EVENT_NONE,
    EVENT_SUCCESS,
    EVENT_TIMEOUT,
)

#: Human layouts of :func:`make_scene`.
LAYOUTS = ("separated", "overlapping", "coincident", "clustered", "line")
#: The world's state arrays a step's checks need from before the step (see :func:`state_before`).
STATE_FIELDS = (
    "time",
    "robot_pos",
    "robot_goal",
    "robot_radius",
    "human_pos",
    "human_vel",
    "human_next_vel",
    "human_radius",
    "human_mask",
)


# -- scenes and actions ------------------------------------------------------------------------------
def make_scene(
    rng: np.random.Generator, n: int, layout: str, speeds: str, at_goal: float, radii: str = "paper", vel: str = "rest"
):
    """A crowd of ``n`` humans: positions, goals ``[n, 2]``, radii, v_pref ``[n]`` and current
    velocities ``[n, 2]`` (m, m/s).

    ``layout``: one of :data:`LAYOUTS`; ``speeds``: v_pref ``"zero"``, ``"max"`` (1.5 m/s),
    ``"positive"`` or ``"mixed"`` (zeros included); ``at_goal``: the share of humans whose goal is
    their start; ``radii``: ``"paper"`` (0.3 m), ``"random"`` (0.3-0.5 m) or ``"with_zero"`` (some
    point agents); ``vel``: ``"rest"``, ``"bounded"`` (within v_pref) or ``"wild"`` (any, faster too).
    """
    if radii == "paper":
        radius = np.full(n, 0.3)
    elif radii == "random":
        radius = rng.uniform(0.3, 0.5, n)
    else:  # "with_zero": some point agents
        radius = np.where(rng.random(n) < 0.3, 0.0, rng.uniform(0.3, 0.5, n))
    if layout == "separated":  # a jittered grid: centres >= 1.1 m apart, radii <= 0.5 m
        side = max(int(np.ceil(np.sqrt(n))), 1)
        cells = rng.permutation(side * side)[:n]
        pos = np.stack([cells % side, cells // side], axis=1) * 1.3 + rng.uniform(-0.1, 0.1, (n, 2))
        pos -= pos.mean(axis=0) if n else 0.0
    elif layout == "overlapping":
        pos = rng.uniform(-1, 1, (n, 2)) * (0.15 * np.sqrt(n) + 0.05)
    elif layout == "coincident":
        pos = np.tile(rng.uniform(-2, 2, (1, 2)), (n, 1))
    elif layout == "clustered":
        centres = rng.uniform(-3, 3, (max(n // 4, 1), 2))
        pos = centres[rng.integers(0, len(centres), n)] + rng.choice([0.0, 1e-9, 1e-3], (n, 1)) * rng.normal(
            size=(n, 2)
        )
    else:  # "line": every agent on one line, so many ORCA lines are parallel
        pos = np.stack([rng.uniform(-5, 5, n), np.zeros(n)], axis=1)
    goal = np.where(rng.random((n, 1)) < 0.5, -pos, rng.uniform(-6, 6, (n, 2)))
    goal = np.where(rng.random((n, 1)) < at_goal, pos, goal)
    if speeds == "zero":
        v_pref = np.zeros(n)
    elif speeds == "max":
        v_pref = np.full(n, 1.5)
    elif speeds == "positive":
        v_pref = rng.choice([0.5, 1.0, 1.5], n)
    else:  # "mixed"
        v_pref = rng.choice([0.0, 0.5, 1.0, 1.5], n)
    if vel == "rest":
        v = np.zeros((n, 2))
    elif vel == "bounded":  # any velocity an ORCA human can have
        ang, mag = rng.uniform(0, 2 * np.pi, n), rng.random(n) * v_pref
        v = np.stack([mag * np.cos(ang), mag * np.sin(ang)], axis=1)
    else:  # "wild": arbitrary inputs, faster than the max speed
        v = rng.normal(0, 2, (n, 2))
    return pos.astype(np.float64), goal.astype(np.float64), radius, v_pref, v


def pair_min_gaps(pos: np.ndarray, vel: np.ndarray, radius: np.ndarray, dt: float) -> np.ndarray:
    """Smallest boundary gap (m) of every pair during a step of straight motion ``[..., n, n]``
    (inf on the diagonal), by the closed-form closest approach of the relative motion.

    ``pos``, ``vel``: ``[..., n, 2]``; ``radius``: ``[..., n]``; ``dt``: the step (s).
    """
    p = pos[..., None, :, :] - pos[..., :, None, :]
    v = (vel[..., None, :, :] - vel[..., :, None, :]) * dt
    vv = np.sum(v * v, axis=-1)
    t = np.clip(-np.sum(p * v, axis=-1) / np.where(vv > 0, vv, 1.0), 0.0, 1.0) * (vv > 0)
    closest = p + t[..., None] * v
    gap = np.linalg.norm(closest, axis=-1) - radius[..., None, :] - radius[..., :, None]
    n = pos.shape[-2]
    gap[..., np.arange(n), np.arange(n)] = np.inf
    return gap


def random_actions(rng: np.random.Generator, config: CrowdNavConfig, n_worlds: int) -> np.ndarray:
    """A batch of actions for ``config``'s action space: random, stop, or at its limits."""
    kind = rng.integers(0, 3)
    if config.action_type == "discrete":
        if kind == 0:
            return np.zeros(n_worlds, dtype=np.int64)
        if kind == 1:  # full speed: the last speed sample of a random heading
            return (
                1 + config.speed_samples * rng.integers(0, config.rotation_samples, n_worlds) + config.speed_samples - 1
            )
        return rng.integers(0, config.n_actions, n_worlds)
    v = config.robot_v_pref
    if config.kinematics == "holonomic":
        if kind == 0:
            return np.zeros((n_worlds, 2))
        if kind == 1:
            return rng.choice([-v, v], (n_worlds, 2))  # the box's corners
        return rng.uniform(-v, v, (n_worlds, 2))
    speed = np.full(n_worlds, v) if kind == 1 else rng.uniform(0, v, n_worlds)
    rot = rng.choice([-np.pi / 4, np.pi / 4], n_worlds) if kind == 1 else rng.uniform(-np.pi / 4, np.pi / 4, n_worlds)
    return np.stack([speed * (kind != 0), rot], axis=1)


def random_config(rng: np.random.Generator, sampled: bool) -> CrowdNavConfig:
    """Random settings: every scenario (``sampled``; else circle crossing, for generated scenes),
    kinematics, action type, visibility, collision check, 0-50 humans."""
    scenario = str(rng.choice(["circle_crossing", "square_crossing", "mixed"])) if sampled else "circle_crossing"
    randomize = bool(rng.random() < 0.5) if sampled else False
    n = int(rng.choice([0, 1, 2, 5, 10, 20, 35, 50]))
    if sampled and scenario == "circle_crossing":
        n = min(n, 6 if randomize else 12)  # the most the circle sampler always places
    return CrowdNavConfig(
        scenario=scenario,
        human_num=n,
        max_humans=max(n, 5 if scenario == "mixed" else 1) + int(rng.integers(0, 3)),
        robot_visible=bool(rng.random() < 0.5),
        randomize_attributes=randomize,
        kinematics=str(rng.choice(["holonomic", "unicycle"])),
        action_type=str(rng.choice(["discrete", "velocity"])),
        collision_check=str(rng.choice(["reference", "exact"])),
        discomfort_penalty_factor=float(rng.choice([0.0, 0.5])),
        time_limit=float(rng.choice([3.0, 25.0])),
        time_step=float(rng.choice([0.25, 0.25, 0.1])),
    )


# -- the invariants of a step --------------------------------------------------------------------------
def state_before(world) -> Dict[str, np.ndarray]:
    """Copies of the world's :data:`STATE_FIELDS`, to take before a step for the checks after it."""
    return {k: np.array(getattr(world, k), copy=True) for k in STATE_FIELDS}


def expected_outcome(
    config: CrowdNavConfig,
    time,
    robot_pos,
    robot_vel,
    robot_goal,
    robot_radius,
    human_pos,
    check_vel,
    human_radius,
    mask,
) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The reward cases recomputed from scratch: ``(event, reward, d_min)`` ``[B]`` each.

    d_min by the closest approach of each human's straight motion relative to the robot (own
    formula, not the simulator's ``segment_min_distance``); the cases in their order of precedence
    (timeout, collision, success, discomfort, none).
    """
    dt = config.time_step
    p = human_pos - robot_pos[:, None]
    s = (check_vel - robot_vel[:, None]) * dt
    ss = np.einsum("bhi,bhi->bh", s, s)
    u = np.where(ss > 0, np.clip(-np.einsum("bhi,bhi->bh", p, s) / np.where(ss > 0, ss, 1.0), 0.0, 1.0), 0.0)
    c = p + u[..., None] * s
    gap = np.where(mask, np.hypot(c[..., 0], c[..., 1]) - human_radius - robot_radius[:, None], np.inf)
    d_min = gap.min(axis=1) if gap.shape[1] else np.full(len(time), np.inf)
    end = robot_pos + robot_vel * dt
    reached = np.hypot(*(end - robot_goal).T) < robot_radius
    timeout = time >= config.time_limit - 1
    events = np.select(
        [timeout, d_min < 0, reached, d_min < config.discomfort_dist],
        [EVENT_TIMEOUT, EVENT_COLLISION, EVENT_SUCCESS, EVENT_DISCOMFORT],
        EVENT_NONE,
    )
    penalty = (
        (np.minimum(d_min, config.discomfort_dist) - config.discomfort_dist) * config.discomfort_penalty_factor * dt
    )
    rewards = np.select(
        [events == EVENT_COLLISION, events == EVENT_SUCCESS, events == EVENT_DISCOMFORT],
        [config.collision_penalty, config.success_reward, penalty],
        0.0,
    )
    return events, rewards, d_min


def assert_reward_cases(
    config: CrowdNavConfig,
    before: Mapping[str, np.ndarray],
    robot_vel: np.ndarray,
    event: np.ndarray,
    reward: np.ndarray,
    min_dist: Optional[np.ndarray] = None,
) -> None:
    """``event`` and ``reward`` ``[B]`` of a step are the first reward case that holds
    (recomputed from ``before``, see :func:`state_before`); ``min_dist`` matches d_min if given."""
    check_vel = before["human_vel"] if config.collision_check == "reference" else before["human_next_vel"]
    events, rewards, d_min = expected_outcome(
        config,
        before["time"],
        before["robot_pos"],
        robot_vel,
        before["robot_goal"],
        before["robot_radius"],
        before["human_pos"],
        check_vel,
        before["human_radius"],
        before["human_mask"],
    )
    finite = np.isfinite(d_min)
    if min_dist is not None:
        np.testing.assert_allclose(min_dist[finite], d_min[finite], rtol=0, atol=1e-9)
        assert (np.isinf(min_dist) == ~finite).all()
    # where d_min or the goal distance is within rounding of a threshold, either side is right
    near = (np.abs(d_min) < 1e-9) | (np.abs(d_min - config.discomfort_dist) < 1e-9)
    goal_dist = np.hypot(*(before["robot_pos"] + robot_vel * config.time_step - before["robot_goal"]).T)
    near |= np.abs(goal_dist - before["robot_radius"]) < 1e-9
    sure = ~near
    np.testing.assert_array_equal(event[sure], events[sure])
    np.testing.assert_allclose(reward[sure], rewards[sure], rtol=0, atol=1e-12)
    allowed = np.isin(reward, [0.0, config.collision_penalty, config.success_reward])
    penalty_floor = -config.discomfort_dist * config.discomfort_penalty_factor * config.time_step
    allowed |= (event == EVENT_DISCOMFORT) & (reward <= 0) & (reward >= penalty_floor)
    assert allowed.all(), reward[~allowed]


def check_step(
    config: CrowdNavConfig,
    world,
    before: Mapping[str, np.ndarray],
    robot_vel: np.ndarray,
    result: Mapping[str, np.ndarray],
) -> None:
    """Every invariant of one ``CrowdWorld.step`` (``before``: :func:`state_before`; ``robot_vel``:
    the robot's velocities ``[B, 2]`` of the step; ``result``: what ``step`` returned)."""
    for name in ("robot_pos", "robot_vel", "robot_theta", "human_pos", "human_vel", "human_next_vel", "time"):
        assert np.isfinite(getattr(world, name)).all(), name
    for k, v in world.observation().items():
        assert np.isfinite(v).all(), k
    assert np.isfinite(result["reward"]).all()
    assert not np.isnan(result["min_dist"]).any()
    assert (np.isfinite(result["min_dist"]) | ~world.human_mask.any(axis=1)).all()  # inf only without humans
    # speeds within their limits
    human_speed = np.hypot(world.human_next_vel[..., 0], world.human_next_vel[..., 1])
    assert (human_speed <= world.human_v_pref * (1 + 1e-9)).all()
    assert (world.human_next_vel[~world.human_mask] == 0).all()
    robot_speed = np.hypot(robot_vel[:, 0], robot_vel[:, 1])
    if config.action_type == "velocity" and config.kinematics == "holonomic":
        assert (np.abs(robot_vel) <= config.robot_v_pref * (1 + 1e-12)).all()
    else:
        assert (robot_speed <= config.robot_v_pref * (1 + 1e-12)).all()
    assert_reward_cases(config, before, robot_vel, result["event"], result["reward"], result["min_dist"])
    np.testing.assert_array_equal(result["terminated"], np.isin(result["event"], [EVENT_COLLISION, EVENT_SUCCESS]))
    np.testing.assert_array_equal(result["truncated"], result["event"] == EVENT_TIMEOUT)


def check_env_step(
    env,
    config: CrowdNavConfig,
    before: Mapping[str, np.ndarray],
    robot_vel: np.ndarray,
    obs,
    reward,
    terminated,
    truncated,
    info,
) -> np.ndarray:
    """Every invariant of one ``CrowdNavVectorEnv.step`` (its outputs as given); returns the events
    ``[B]`` (indices into ``EVENT_NAMES``)."""
    assert env.observation_space.contains(obs), "observation outside its space"
    for k, v in obs.items():
        assert np.isfinite(v).all(), f"non-finite {k}"
    event = np.array([EVENT_NAMES.index(e) for e in info["event"]])
    assert_reward_cases(config, before, robot_vel, event, reward, info["min_dist"])
    np.testing.assert_array_equal(terminated, np.isin(event, [EVENT_COLLISION, EVENT_SUCCESS]))
    np.testing.assert_array_equal(truncated, event == EVENT_TIMEOUT)
    assert np.isfinite(reward).all()
    return event


# -- the fuzz loop -----------------------------------------------------------------------------------------
def fuzz_steps(total_steps: int, seed: int, worlds: int = 32, horizon: int = 60) -> Dict[str, Any]:
    """``total_steps`` checked world steps over random settings and scenes; counts of violations.

    Batches of ``worlds`` worlds under :func:`random_config` for ``horizon`` steps each, half with
    scenes from the samplers (through ``CrowdNavVectorEnv``, autoresets included), half generated
    by :func:`make_scene` (with the robot on a human or at its goal at times); random, stopping and
    extreme actions. A failed check counts as a violation (the first ten are kept, with their
    settings and seeds) and the next batch starts.
    """
    from crowd_sim.env import CrowdNavVectorEnv
    from crowd_sim.scenarios import HumanSpec
    from crowd_sim.world import CrowdWorld

    rng = np.random.default_rng(seed)
    steps = batches = 0
    violations, first = 0, []
    events = {name: 0 for name in EVENT_NAMES}
    max_human_speed_excess = 0.0
    while steps < total_steps:
        sampled = bool(rng.random() < 0.5)
        config = random_config(rng, sampled)
        batch_seed = int(rng.integers(0, 2**32 - 1))
        brng = np.random.default_rng(batch_seed)
        if sampled:
            env = CrowdNavVectorEnv(num_envs=worlds, config=config)
            env.reset(seed=batch_seed)
            world = env.world
        else:
            env = None
            world = CrowdWorld(config, worlds)
            n = config.human_num
            layout = str(brng.choice(LAYOUTS))
            speeds = str(brng.choice(["zero", "max", "mixed", "positive"]))
            at_goal = float(brng.choice([0.0, 0.5, 1.0]))
            specs = [HumanSpec(*make_scene(brng, n, layout, speeds, at_goal, "random")[:4]) for _ in range(worlds)]
            world.reset_worlds(np.arange(worlds), specs)
            place = brng.integers(0, 3)
            if place == 1 and n:
                world.robot_pos = world.human_pos[:, 0].copy()
            elif place == 2:
                world.robot_pos = world.robot_goal.copy()
            world.compute_human_velocities()
        for _ in range(horizon):
            before = state_before(world)
            actions = random_actions(brng, config, worlds)
            vel, theta = world.robot_action_velocity(np.asarray(actions), config.action_type)
            try:
                if env is not None:
                    event = check_env_step(env, config, before, vel, *env.step(actions))
                else:
                    result = world.step(vel, theta)
                    event = result["event"]
                    check_step(config, world, before, vel, result)
                speed = np.hypot(world.human_next_vel[..., 0], world.human_next_vel[..., 1])
                with np.errstate(divide="ignore", invalid="ignore"):
                    excess = np.where(world.human_v_pref > 0, speed / world.human_v_pref - 1.0, 0.0)
                max_human_speed_excess = max(max_human_speed_excess, float(excess.max(initial=0.0)))
            except AssertionError as exc:
                violations += 1
                if len(first) < 10:
                    first.append(
                        {
                            "config": config.to_dict(),
                            "sampled": sampled,
                            "batch_seed": batch_seed,
                            "error": str(exc)[:500],
                        }
                    )
                break
            for e in event:
                events[EVENT_NAMES[int(e)]] += 1
            steps += worlds
        batches += 1
    return {
        "world_steps": steps,
        "batches": batches,
        "violations": violations,
        "first_violations": first,
        "events": events,
        "max_human_speed_excess_rel": max_human_speed_excess,
    }


# -- determinism ---------------------------------------------------------------------------------------------
def episode_digest(env_id: str, seed: int, steps: int = 120, **kwargs: Any) -> str:
    """SHA-256 of every observation, reward, flag and info of ``steps`` steps of ``gym.make(env_id,
    **kwargs)`` reset with ``seed``, under random actions seeded by ``seed`` (resets included).

    Equal digests mean bit-identical episodes: compare them across processes or machines.
    """
    import gymnasium as gym

    env = gym.make(env_id, **kwargs)
    rng = np.random.default_rng(seed + 1)
    h = hashlib.sha256()
    obs, _ = env.reset(seed=seed)
    for _ in range(steps):
        for k in sorted(obs):
            h.update(np.ascontiguousarray(obs[k]).tobytes())
        action = _random_action(env.action_space, rng)
        obs, reward, terminated, truncated, info = env.step(action)
        h.update(np.float64(reward).tobytes() + bytes([terminated, truncated]))
        h.update(f"{info['event']}|{info['min_dist']!r}|{info['time']!r}".encode())
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    return h.hexdigest()


def _random_action(space, rng: np.random.Generator):
    import gymnasium as gym

    if isinstance(space, gym.spaces.Discrete):
        return int(rng.integers(0, space.n))
    return rng.uniform(space.low, space.high).astype(np.float32)
