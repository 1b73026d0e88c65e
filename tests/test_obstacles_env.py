"""Static obstacles in the environments: config, scenarios, collisions, observation, humans,
the ORCA robot, rendering, and the envs without obstacles unchanged bit for bit."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import crowd_sim
from crowd_sim import scenarios
from crowd_sim.config import CrowdNavConfig
from crowd_sim.env import CrowdNavEnv, env_config
from crowd_sim.humans import HumanModel, register_human_model
from crowd_sim.obstacles import (
    disc_overlaps,
    obstacle_segments,
    signed_distance,
    swept_disc_overlaps,
    visible_segments,
)
from crowd_sim.scenarios import corridor_walls, random_convex_obstacles, reference_rng, sample_humans
from sb3_crowd.baselines import ORCAPolicy

OBSTACLE_IDS = ["CrowdNav/CircleCrossingObstacles-v0", "CrowdNav/Corridor-v0"]
GO = 25  # heading pi/2 (toward the goal) at full speed
SQUARE = ((-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5))
REFERENCE = Path(__file__).parent / "data" / "env_no_obstacles_reference.npz"


# -- the envs without obstacles are what they were ---------------------------------------------
#: (name, id, kwargs) of the rollouts stored in REFERENCE, recorded before obstacles existed.
REFERENCE_SETTINGS = [
    ("inv", "CrowdNav/CircleCrossing-v0", {}),
    ("vis", "CrowdNav/CircleCrossingVisible-v0", {}),
    ("sf", "CrowdNav/CircleCrossing-v0", {"human_model": "social_force"}),
    ("orca", "CrowdNav/CircleCrossing-v0", {"action_type": "velocity"}),
]
KEYS = ("robot", "humans", "humans_mask", "humans_next")


def reference_rollouts(steps: int = 15) -> dict:
    """The arrays of REFERENCE, recomputed: spaces, two episodes per setting (random discrete
    actions, or the ORCA robot), and three worlds of the vector env."""
    out = {}
    for name, env_id, kw in REFERENCE_SETTINGS:
        env = gym.make(env_id, **kw)
        space = env.observation_space
        out[f"{name}_space"] = np.array(repr(space))
        for k in KEYS:
            out[f"{name}_space_{k}_low"] = space[k].low
            out[f"{name}_space_{k}_high"] = space[k].high
        rng = np.random.default_rng(0)
        policy = ORCAPolicy() if kw.get("action_type") == "velocity" else None
        rec = {k: [] for k in KEYS}
        rewards, events, dists = [], [], []
        for start in ({"seed": 0}, {"options": {"split": "test", "case": 3}}):
            obs, _ = env.reset(**start)
            for _ in range(steps):
                for k in KEYS:
                    rec[k].append(obs[k])
                a = policy.predict(obs)[0] if policy else int(rng.integers(81))
                obs, r, term, trunc, info = env.step(a)
                rewards.append(r)
                events.append(info["event"])
                dists.append(info["min_dist"])
                if term or trunc:
                    obs, _ = env.reset(seed=int(rng.integers(1000)))
        for k in KEYS:
            out[f"{name}_{k}"] = np.stack(rec[k])
        out[f"{name}_reward"] = np.array(rewards)
        out[f"{name}_event"] = np.array(events)
        out[f"{name}_min_dist"] = np.array(dists)
    venv = gym.make_vec("CrowdNav/CircleCrossing-v0", num_envs=3, vectorization_mode="vector_entry_point")
    obs, _ = venv.reset(seed=0)
    rng = np.random.default_rng(1)
    vec_obs, vec_reward = [], []
    for _ in range(steps):
        vec_obs.append(np.concatenate([obs[k].reshape(3, -1) for k in KEYS], axis=1))
        obs, r, term, trunc, info = venv.step(rng.integers(81, size=3))
        vec_reward.append(r)
    out["vec_obs"] = np.stack(vec_obs)
    out["vec_reward"] = np.stack(vec_reward)
    return out


def test_envs_without_obstacles_are_bit_identical_to_before():
    expected = np.load(REFERENCE)
    got = reference_rollouts()
    assert sorted(got) == sorted(expected.files)
    for k in expected.files:
        np.testing.assert_array_equal(got[k], expected[k], err_msg=k)
    env = gym.make("CrowdNav/CircleCrossing-v0")
    assert sorted(env.observation_space.spaces) == sorted(KEYS)
    assert env_config("CrowdNav/CircleCrossing-v0").obstacles == ()


# -- config ------------------------------------------------------------------------------------
def test_config_obstacles_normalised_and_counted():
    c = CrowdNavConfig(obstacles=[np.array(SQUARE), [[2.0, 2.0], [3.0, 2.0]]])
    assert c.obstacles == (SQUARE, ((2.0, 2.0), (3.0, 2.0)))
    assert c.max_obstacle_segments == 5  # 4 edges + 1 segment
    assert hash(c) == hash(CrowdNavConfig(obstacles=[SQUARE, ((2.0, 2.0), (3.0, 2.0))]))
    assert c.replace(obstacles=[SQUARE]).max_obstacle_segments == 4  # follows the obstacles
    assert c.replace(max_obstacle_segments=2).replace(obstacles=[SQUARE]).max_obstacle_segments == 2
    assert CrowdNavConfig().time_horizon_obst == 5.0 and CrowdNavConfig().max_obstacle_segments == 0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(obstacles=[SQUARE[::-1]]), r"obstacles\[0\] is in clockwise order"),
        (dict(obstacles=[SQUARE, ((0, 0), (1, 1), (1, 0), (0, 1))]), r"obstacles\[1\] is self-intersecting"),
        (dict(obstacles=[((0, 0), (1, 0), (2, 0))]), r"obstacles\[0\] has zero area"),
        (dict(obstacles=[((0, 0), (0, 0))]), r"obstacles\[0\] repeats a vertex"),
        (dict(obstacles=[((0, 0), (1, float("nan")))]), r"obstacles\[0\] has non-finite"),
        (dict(obstacles=[(1.0, 2.0, 3.0)]), r"obstacles\[0\] must have shape"),
        (dict(obstacles=np.array(SQUARE)), r"wrap a single polygon in a list"),
        (dict(obstacles=[((-1, -4.5), (1, -4.5), (0, -3.9))]), r"obstacles cover the robot's start"),
        (dict(obstacles=[((-1, 4.2), (1, 4.2), (0, 5.0))]), r"obstacles cover the robot's goal"),
        (dict(obstacles=[((2000.0, 0), (2001.0, 0))]), r"obstacles\[0\] has a vertex beyond"),
        (dict(obstacles=[SQUARE], max_obstacle_segments=0), r"max_obstacle_segments must be >= 1"),
        (dict(time_horizon_obst=0.0), r"time_horizon_obst must be > 0"),
    ],
)
def test_bad_obstacle_config_is_one_clear_line(kwargs, match):
    with pytest.raises(ValueError, match=match) as err:
        CrowdNavConfig(**kwargs)
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match=match):
        gym.make("CrowdNav/CircleCrossing-v0", **kwargs)


def test_obstacles_of_the_wrong_type():
    with pytest.raises(TypeError, match="obstacles must be a sequence of polygons"):
        CrowdNavConfig(obstacles=3)


def test_impossible_human_placement_raises(monkeypatch):
    # Walls on both sides of the robot's path leave only a 0.7 m strip, where no human fits
    # clear of the robot's start and goal: the sampler must give up, not hang.
    walls = (
        ((-6.0, -6.0), (-0.35, -6.0), (-0.35, 6.0), (-6.0, 6.0)),
        ((0.35, -6.0), (6.0, -6.0), (6.0, 6.0), (0.35, 6.0)),
    )
    config = CrowdNavConfig(human_num=1, obstacles=walls)
    monkeypatch.setattr(scenarios, "MAX_SAMPLING_ATTEMPTS", 3000)
    with pytest.raises(ValueError, match=r"no free start for human 0 .*and 2 obstacles"):
        sample_humans(np.random.default_rng(0), config)
    sample_humans(np.random.default_rng(0), config.replace(obstacles=()))  # the obstacles were the reason


def test_a_human_model_that_ignores_obstacles_is_refused(monkeypatch):
    class Still(HumanModel):
        def velocities(self, config, robot_pos, robot_vel, robot_radius, robot_mask, human_pos, *rest):
            return np.zeros(human_pos.shape)

    from crowd_sim.humans import HUMAN_MODELS

    monkeypatch.setitem(HUMAN_MODELS, "still_test_obstacles", Still)  # undone after the test: no leak
    register_human_model("still_test_obstacles", Still)
    gym.make("CrowdNav/CircleCrossing-v0", human_model="still_test_obstacles").reset(seed=0)  # fine without
    with pytest.raises(ValueError, match="human_model 'still_test_obstacles' does not avoid obstacles"):
        gym.make(OBSTACLE_IDS[0], human_model="still_test_obstacles")


def test_multi_robot_env_refuses_obstacles():
    from crowd_sim.multi_agent import parallel_env

    with pytest.raises(ValueError, match="obstacles"):
        parallel_env(n_robots=2, obstacles=[SQUARE]).reset(seed=0)


# -- scenarios ---------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", OBSTACLE_IDS)
def test_reference_cases_are_fixed_and_clear_of_obstacles(env_id):
    config = env_config(env_id)
    assert config.obstacles
    polygons = [np.array(p) for p in config.obstacles]
    for split in ("val", "test", "train"):
        for case in range(15):
            spec = sample_humans(reference_rng(split, case), config)
            again = sample_humans(reference_rng(split, case), config)
            np.testing.assert_array_equal(spec.position, again.position)
            np.testing.assert_array_equal(spec.goal, again.goal)
            assert spec.n == config.human_num
            assert not disc_overlaps(spec.position, spec.radius, polygons).any()
            assert not disc_overlaps(spec.goal, spec.radius, polygons).any()
    env = gym.make(env_id)
    a, info = env.reset(options={"split": "test", "case": 7})
    b, _ = env.reset(options={"split": "test", "case": 7})
    assert info["case"] == 7
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])


def test_random_convex_obstacles_are_valid_and_seeded():
    for seed in range(20):
        obstacles = random_convex_obstacles(seed)
        assert obstacles == random_convex_obstacles(seed)
        config = CrowdNavConfig(obstacles=obstacles)  # CCW, simple, start and goal free
        for p in map(np.array, config.obstacles):
            e = np.roll(p, -1, axis=0) - p
            turn = e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1)
            assert (turn > 0).all()  # convex, counter-clockwise
            assert np.linalg.norm(p.mean(0)) < 2.5 + 1e-9
    assert random_convex_obstacles(0) != random_convex_obstacles(1)
    assert env_config(OBSTACLE_IDS[0]).obstacles == random_convex_obstacles(scenarios.CIRCLE_OBSTACLES_SEED)
    with pytest.raises(ValueError, match="no room for obstacle"):
        random_convex_obstacles(0, n=40)


def test_the_circle_obstacles_block_the_robots_straight_path():
    obstacles = env_config(OBSTACLE_IDS[0]).obstacles
    assert swept_disc_overlaps(np.array([0.0, -4.0]), np.array([0.0, 4.0]), 0.3, obstacles)


# -- geometry ----------------------------------------------------------------------------------
def test_geometry():
    square = [np.array(SQUARE)]
    np.testing.assert_allclose(
        signed_distance(np.array([[0.0, 0.0], [1.5, 0.0], [1.0, 1.0]]), square), [-0.5, 1.0, np.hypot(0.5, 0.5)]
    )
    assert disc_overlaps(np.array([0.0, 0.75]), 0.3, square) and not disc_overlaps(np.array([0.0, 0.85]), 0.3, square)
    wall = [np.array([[-1.0, 0.0], [1.0, 0.0]])]
    # A disc that jumps across a thin wall in one step, clear of it at both ends, hits it.
    assert swept_disc_overlaps(np.array([0.0, -0.5]), np.array([0.0, 0.5]), 0.1, wall)
    assert not swept_disc_overlaps(np.array([1.5, -0.5]), np.array([1.5, 0.5]), 0.1, wall)
    assert swept_disc_overlaps(np.array([1.15, -0.5]), np.array([1.0, 0.5]), 0.1, wall)  # passes the end
    segments = obstacle_segments(square + wall)
    assert segments.shape == (5, 4)
    edges, mask = visible_segments(segments, np.array([[0.0, 3.0], [5.0, 0.0]]), 3)
    np.testing.assert_array_equal(edges[0, 0], [0.5, 0.5, -0.5, 0.5])  # the top edge is nearest (0, 3)
    np.testing.assert_array_equal(mask, np.ones((2, 3)))
    edges, mask = visible_segments(segments, np.zeros((1, 2)), 7)
    assert mask.sum() == 5 and not edges[0, 5:].any()


# -- the envs ----------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", OBSTACLE_IDS)
def test_gymnasium_env_checker(env_id):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    config = env.unwrapped.config
    assert obs["obstacles"].shape == (config.max_obstacle_segments, 4)
    assert obs["obstacles_mask"].sum() == len(obstacle_segments(config.obstacles))
    assert obs in env.observation_space
    venv = gym.make_vec(env_id, num_envs=3, vectorization_mode="vector_entry_point")
    vobs, _ = venv.reset(seed=0)
    assert vobs["obstacles"].shape == (3, config.max_obstacle_segments, 4)
    assert vobs in venv.observation_space


@pytest.mark.parametrize("env_id", OBSTACLE_IDS)
def test_seeded_episodes_are_deterministic(env_id):
    def run():
        env = gym.make(env_id)
        obs, _ = env.reset(seed=3)
        rng = np.random.default_rng(3)
        out = [obs]
        for _ in range(40):
            obs, r, term, trunc, info = env.step(int(rng.integers(81)))
            out.append(dict(obs, r=np.array(r), event=np.array(info["event"])))
            if term or trunc:
                obs, _ = env.reset()
        return out

    a, b = run(), run()
    for x, y in zip(a, b):
        for k in x:
            np.testing.assert_array_equal(x[k], y[k])


def test_fewer_observation_slots_show_the_nearest_edges():
    env = gym.make(OBSTACLE_IDS[0], max_obstacle_segments=3)
    obs, _ = env.reset(seed=0)
    assert obs["obstacles"].shape == (3, 4) and obs["obstacles_mask"].tolist() == [1, 1, 1]
    world = env.unwrapped.world
    d = [signed_distance(world.robot_pos[0], [e.reshape(2, 2)]) for e in obs["obstacles"].astype(np.float64)]
    all_d = np.sort([signed_distance(world.robot_pos[0], [e.reshape(2, 2)]) for e in world.obstacle_segments])
    np.testing.assert_allclose(d, all_d[:3], atol=1e-5)


def _pillar_env(**kwargs):
    # A square pillar on the robot's straight path, no humans.
    pillar = ((-0.5, -1.0), (0.5, -1.0), (0.5, 0.0), (-0.5, 0.0))
    return CrowdNavEnv(human_num=0, obstacles=[pillar], **kwargs)


def test_robot_hitting_an_obstacle_is_a_collision():
    env = _pillar_env()
    env.reset(seed=0)
    steps, term, trunc = 0, False, False
    while not (term or trunc):
        obs, reward, term, trunc, info = env.step(GO)
        steps += 1
    assert info["event"] == "collision" and info["collision_with"] == "obstacle"
    assert term and not trunc and reward == env.config.collision_penalty
    # The episode ends at the first step whose move brings the disc within its radius of the
    # pillar's lower edge (y = -1): the robot moves 0.25 m a step from y = -4.
    robot_y = env.unwrapped.world.robot_pos[0, 1]
    assert robot_y > -1.3 >= robot_y - 0.25

    venv = crowd_sim.env.CrowdNavVectorEnv(num_envs=2, human_num=0, obstacles=_pillar_env().config.obstacles)
    venv.reset(seed=0)
    for _ in range(steps):
        _, _, term, _, infos = venv.step(np.array([GO, 0]))
    assert term.tolist() == [True, False]
    assert infos["final_info"]["collision_with"][0] == "obstacle" and infos["final_info"][
        "_collision_with"
    ].tolist() == [True, False]
    assert "collision_with" not in infos  # the world was reset: its collision is in final_info
    venv = crowd_sim.env.CrowdNavVectorEnv(
        num_envs=2, human_num=0, obstacles=_pillar_env().config.obstacles, autoreset=False
    )
    venv.reset(seed=0)
    for _ in range(steps):
        _, _, term, _, infos = venv.step(np.array([GO, 0]))
    assert infos["collision_with"][0] == "obstacle" and infos["_collision_with"].tolist() == [True, False]


def test_collision_with_a_human_says_human():
    env = gym.make("CrowdNav/CircleCrossing-v0")
    for case in range(20):
        env.reset(options={"split": "test", "case": case})
        while True:
            _, _, term, trunc, info = env.step(GO)
            if term or trunc:
                break
        if info["event"] == "collision":
            assert info["collision_with"] == "human"
            return
        assert "collision_with" not in info
    pytest.fail("no collision in 20 straight runs")


@pytest.mark.parametrize("human_model", ["orca", "social_force"])
@pytest.mark.parametrize("env_id", OBSTACLE_IDS)
def test_humans_never_enter_obstacles(env_id, human_model):
    venv = gym.make_vec(env_id, num_envs=6, vectorization_mode="vector_entry_point", human_model=human_model)
    world = venv.unwrapped.world if hasattr(venv, "unwrapped") else venv.world
    venv.reset(seed=1)
    rng = np.random.default_rng(1)
    worst = np.inf
    moved = 0.0
    for _ in range(120):
        before = world.human_pos.copy()
        venv.step(rng.integers(81, size=6))
        clearance = signed_distance(world.human_pos, world.obstacles) - world.human_radius
        worst = min(worst, np.where(world.human_mask, clearance, np.inf).min())
        moved += np.abs(world.human_pos - before).sum()
    assert moved > 10.0  # they walked
    if human_model == "orca":
        assert worst > -0.01  # ORCA keeps the whole disc out (RVO2's radius plus the 0.01 m margin)
    else:
        assert worst > -0.5 * world.human_radius.max()  # a soft force: the centres stay well outside


def test_orca_humans_avoid_the_obstacles():
    # Without the obstacles in their model the same humans would walk through the pillar (a
    # diamond: ORCA plans no path, so a face square across the way would stop them instead).
    pillar = ((0.0, -0.6), (0.6, 0.0), (0.0, 0.6), (-0.6, 0.0))
    config = CrowdNavConfig(human_num=1, obstacles=[pillar])
    world = crowd_sim.world.CrowdWorld(config)
    spec = scenarios.HumanSpec(np.array([[-3.0, 0.05]]), np.array([[3.0, 0.05]]), np.array([0.3]), np.array([1.0]))
    world.reset_worlds([0], [spec])
    for _ in range(40):
        world.step(np.zeros((1, 2)), np.full(1, np.pi / 2))
        assert signed_distance(world.human_pos[0], world.obstacles)[0] > 0.3
    assert world.human_pos[0, 0, 0] > 2.0  # and got past it


@pytest.mark.parametrize("env_id", OBSTACLE_IDS)
def test_orca_robot_runs_and_avoids_obstacles(env_id):
    env = gym.make(env_id, action_type="velocity")
    policy = ORCAPolicy()
    events = []
    for case in range(6):
        obs, _ = env.reset(options={"split": "test", "case": case})
        while True:
            obs, _, term, trunc, info = env.step(policy.predict(obs)[0])
            if term or trunc:
                break
        events.append((info["event"], info.get("collision_with")))
    assert ("collision", "obstacle") not in events
    assert sum(e == "success" for e, _ in events) >= 3
    # A batch of observations gives each row's own action.
    venv = gym.make_vec(env_id, num_envs=3, vectorization_mode="vector_entry_point", action_type="velocity")
    vobs, _ = venv.reset(options={"split": "test", "cases": [0, 1, 2]})
    batch = policy.predict(vobs)[0]
    env.reset(options={"split": "test", "case": 1})
    single = policy.predict({k: v[1] for k, v in vobs.items()})[0]
    np.testing.assert_array_equal(batch[1], single)


def test_orca_robot_ignores_the_order_of_the_observed_edges():
    """The observation lists edges nearest first; the ORCA robot sorts them, so its decision and
    the kernel's processed-obstacle cache do not depend on that order."""
    from crowd_sim.humans import orca as orca_kernel

    env = gym.make(OBSTACLE_IDS[0], action_type="velocity")
    obs, _ = env.reset(options={"split": "test", "case": 3})
    policy = ORCAPolicy()
    want = policy.predict(obs)[0]
    orca_kernel._OBSTACLE_CACHE.clear()
    for seed in range(4):
        order = np.random.default_rng(seed).permutation(len(obs["obstacles"]))
        shuffled = dict(obs, obstacles=obs["obstacles"][order], obstacles_mask=obs["obstacles_mask"][order])
        np.testing.assert_array_equal(policy.predict(shuffled)[0], want)
    assert len(orca_kernel._OBSTACLE_CACHE) == 1  # one obstacle set, built once


def test_orca_robot_without_obstacles_in_its_observation_hits_the_pillar():
    env = _pillar_env(action_type="velocity")
    policy = ORCAPolicy()
    for blind in (False, True):
        obs, _ = env.reset(seed=0)
        term = trunc = False
        while not (term or trunc):
            if blind:
                obs = {k: v for k, v in obs.items() if not k.startswith("obstacles")}
            obs, _, term, trunc, info = env.step(policy.predict(obs)[0])
        # Seeing the pillar, it stops in front of its flat face (ORCA plans no way around).
        assert info["event"] == ("collision" if blind else "timeout"), blind
        if blind:
            assert info["collision_with"] == "obstacle"


def test_render_draws_the_obstacles():
    from crowd_sim.render import OBSTACLE_COLOR, hex_to_rgb

    for env_id in OBSTACLE_IDS:
        env = gym.make(env_id, render_mode="rgb_array")
        env.reset(options={"split": "test", "case": 0})
        env.step(GO)
        frame = env.render()
        base = env.unwrapped
        for poly in base.config.obstacles:
            row, col = base._renderer.to_pixel(*np.mean(poly, axis=0))
            np.testing.assert_allclose(frame[row, col], hex_to_rgb(OBSTACLE_COLOR), atol=2)
        assert _grey_pixels(frame) > 2000  # filled, not outlines
        env.close()
    plain = gym.make("CrowdNav/CircleCrossing-v0", render_mode="rgb_array")
    plain.reset(options={"split": "test", "case": 0})
    assert _grey_pixels(plain.render()) < 50  # a few anti-aliased edge pixels at most


def _grey_pixels(frame):
    from crowd_sim.render import OBSTACLE_COLOR, hex_to_rgb

    return int((np.abs(frame.astype(int) - hex_to_rgb(OBSTACLE_COLOR)) <= 2).all(-1).sum())


def test_corridor_walls():
    walls = corridor_walls(2.0, 3.0, 0.1)
    config = CrowdNavConfig(scenario="corridor", obstacles=walls, circle_radius=2.0)
    assert signed_distance(np.array([0.0, 0.0]), config.obstacles) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="width, half_length and thickness must be > 0"):
        corridor_walls(0.0)


def test_trajectory_figure_draws_the_obstacles():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    from crowd_sim.render import plot_trajectory
    from sb3_crowd.baselines import ORCAPolicy
    from sb3_crowd.visualize import run_episode

    for env_id in (*OBSTACLE_IDS, "CrowdNav/CircleCrossing-v0"):
        trace = run_episode(ORCAPolicy(), env_id, case=0, action_type="velocity")
        fig, ax = plt.subplots()
        plot_trajectory(ax, trace)
        drawn = [np.asarray(p.get_xy()) for p in ax.patches if isinstance(p, Polygon)]
        assert len(drawn) == len(trace.config.obstacles)
        for poly, path in zip(trace.config.obstacles, drawn):
            np.testing.assert_allclose(path[: len(poly)], np.asarray(poly))
        plt.close(fig)
