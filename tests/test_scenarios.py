"""Scenario sampling: reference cases (docs/settings.md "Reference cases"), separation rule, scenario geometry, seeding."""

from __future__ import annotations

import numpy as np
import pytest

import crowd_sim  # noqa: F401
from crowd_sim.config import CrowdNavConfig
from crowd_sim.env import CrowdNavEnv
from crowd_sim.scenarios import (
    MIXED_DUMMY_POSITION,
    reference_rng,
    robot_start,
    sample_humans,
)

# docs/settings.md "Check values" (human start positions, 4 decimals).
CHECK_VALUES = {
    ("test", 0): [(-2.6626, -2.838), (-3.6025, 0.159), (3.7671, 0.7452), (1.8872, -3.1112), (-3.434, 2.7513)],
    ("test", 1): [(-1.619, 3.449), (-4.1018, 1.387), (-2.6846, 3.3076), (-3.1461, -2.3959), (-3.5681, -0.094)],
    ("val", 0): [(-3.5981, -1.1049), (-3.3046, 1.9924), (-2.6827, 2.7034), (-3.2144, -2.0875), (1.074, -3.4589)],
}


@pytest.mark.parametrize("split, case", list(CHECK_VALUES))
def test_reference_case_starts_via_sample_humans(split, case):
    spec = sample_humans(reference_rng(split, case), CrowdNavConfig())
    np.testing.assert_allclose(spec.position, CHECK_VALUES[split, case], atol=5e-5, rtol=0)
    np.testing.assert_array_equal(spec.goal, -spec.position)
    np.testing.assert_array_equal(spec.radius, 0.3)
    np.testing.assert_array_equal(spec.v_pref, 1.0)


@pytest.mark.parametrize("split, case", list(CHECK_VALUES))
@pytest.mark.parametrize("env_id", ["CrowdNav/CircleCrossing-v0", "CrowdNav/CircleCrossingVisible-v0"])
def test_reference_case_starts_via_env_reset(split, case, env_id):
    import gymnasium as gym

    env = gym.make(env_id)
    obs, info = env.reset(options={"split": split, "case": case})
    assert info["split"] == split and info["case"] == case
    np.testing.assert_allclose(obs["humans"][:, 0:2], CHECK_VALUES[split, case], atol=5e-5, rtol=0)
    np.testing.assert_array_equal(obs["humans"][:, 2:4], 0.0)  # at rest
    np.testing.assert_allclose(obs["humans"][:, 4], 0.3, rtol=1e-6)
    np.testing.assert_array_equal(obs["humans_mask"], 1.0)
    # the robot: (0, -4) -> (0, 4), at rest
    np.testing.assert_allclose(obs["robot"][[0, 1, 5, 6]], [0.0, -4.0, 0.0, 4.0])
    np.testing.assert_array_equal(obs["robot"][2:4], 0.0)
    w = env.unwrapped.world
    np.testing.assert_allclose(w.human_goal[0], -np.asarray(CHECK_VALUES[split, case]), atol=5e-5)


def test_reference_case_does_not_depend_on_seed_or_history():
    env = CrowdNavEnv()
    env.reset(seed=3)
    a, _ = env.reset(options={"split": "test", "case": 1})
    env.reset(seed=99)
    env.reset(options={"split": "val", "case": 7})
    b, _ = env.reset(options={"split": "test", "case": 1})
    np.testing.assert_array_equal(a["humans"], b["humans"])


def test_split_without_case_walks_the_cases():
    env = CrowdNavEnv()
    _, i0 = env.reset(options={"split": "test", "case": 0})
    _, i1 = env.reset(options={"split": "test"})
    obs2, i2 = env.reset(options={"split": "test"})
    assert (i0["case"], i1["case"], i2["case"]) == (0, 1, 2)
    ref = sample_humans(reference_rng("test", 2), CrowdNavConfig())
    np.testing.assert_allclose(obs2["humans"][:, 0:2], ref.position, atol=1e-6)


def test_case_split_config_makes_plain_reset_walk_the_cases():
    env = CrowdNavEnv(case_split="val")
    obs, info = env.reset()
    assert info["case"] == 0
    np.testing.assert_allclose(obs["humans"][:, 0:2], CHECK_VALUES["val", 0], atol=5e-5)
    _, info = env.reset()
    assert info["case"] == 1


def test_reference_rng_seeds():
    assert reference_rng("val", 3).random_sample() == np.random.RandomState(3).random_sample()
    assert reference_rng("test", 3).random_sample() == np.random.RandomState(1003).random_sample()
    assert reference_rng("train", 3).random_sample() == np.random.RandomState(2003).random_sample()
    with pytest.raises(ValueError, match="split"):
        reference_rng("validation", 0)
    with pytest.raises(ValueError, match="case"):
        reference_rng("test", -1)
    with pytest.raises(ValueError, match="case"):
        reference_rng("test", 1000)  # test seeds 1000..1999, then the training seeds start


def _assert_separated(starts, goals, radii, config, check_goals=True):
    """docs/settings.md: every pair (robot included) at least r_i + r_j + discomfort_dist apart."""
    (rx, ry), (rgx, rgy) = robot_start(config)
    p = np.vstack([[rx, ry], starts])
    g = np.vstack([[rgx, rgy], goals])
    r = np.concatenate([[config.robot_radius], radii])
    need = r[:, None] + r[None, :] + config.discomfort_dist
    off = ~np.eye(len(r), dtype=bool)
    dp = np.linalg.norm(p[:, None] - p[None, :], axis=-1)
    assert np.all(dp[off] >= need[off] - 1e-12), "two starts too close"
    if check_goals:
        dg = np.linalg.norm(g[:, None] - g[None, :], axis=-1)
        assert np.all(dg[off] >= need[off] - 1e-12), "two goals too close"
    return p, g, r, need, off


@pytest.mark.parametrize("randomize", [False, True])
def test_circle_crossing_separation_and_geometry(randomize):
    config = CrowdNavConfig(randomize_attributes=randomize)
    for case in range(150):
        spec = sample_humans(reference_rng("test", case), config)
        assert spec.n == 5
        np.testing.assert_array_equal(spec.goal, -spec.position)
        p, g, r, need, off = _assert_separated(spec.position, spec.goal, spec.radius, config)
        # start vs every other agent's goal too (circle crossing checks both)
        dpg = np.linalg.norm(p[:, None] - g[None, :], axis=-1)
        assert np.all(dpg[off] >= need[off] - 1e-12)
        # on the circle of radius 4 up to the noise (|noise| <= 0.5 v_pref on each axis)
        dist = np.linalg.norm(spec.position, axis=1)
        assert np.all(np.abs(dist - 4.0) <= np.sqrt(2) * 0.5 * spec.v_pref + 1e-9)


@pytest.mark.parametrize("randomize", [False, True])
def test_square_crossing_geometry_and_separation(randomize):
    config = CrowdNavConfig(scenario="square_crossing", randomize_attributes=randomize)
    half = config.square_width / 2
    rng = np.random.default_rng(0)
    for case in range(150):
        src = reference_rng("test", case) if case % 2 else rng
        spec = sample_humans(src, config)
        assert spec.n == 5
        x, y = spec.position[:, 0], spec.position[:, 1]
        gx, gy = spec.goal[:, 0], spec.goal[:, 1]
        assert np.all(x * gx <= 0), "start and goal on the same side"
        assert np.all((np.sign(x) != np.sign(gx)) | (x == 0) | (gx == 0))
        for v in (x, y, gx, gy):
            assert np.all(np.abs(v) <= half)
        _assert_separated(spec.position, spec.goal, spec.radius, config)


@pytest.mark.parametrize("scenario", ["circle_crossing", "square_crossing"])
def test_randomised_attributes_ranges(scenario):
    config = CrowdNavConfig(scenario=scenario, randomize_attributes=True)
    v, r = [], []
    for case in range(100):
        spec = sample_humans(reference_rng("train", case), config)
        v.append(spec.v_pref)
        r.append(spec.radius)
    v, r = np.concatenate(v), np.concatenate(r)
    assert np.all((v >= 0.5) & (v < 1.5))
    assert np.all((r >= 0.3) & (r < 0.5))
    assert v.std() > 0.2 and r.std() > 0.04  # really spread over the ranges
    assert len(np.unique(r)) == len(r)


def test_randomised_attributes_draw_v_pref_then_radius():
    # docs/settings.md's order: v_pref = uniform(0.5, 1.5) then radius = uniform(0.3, 0.5), before the angle.
    config = CrowdNavConfig(randomize_attributes=True)
    spec = sample_humans(reference_rng("test", 0), config)
    rs = np.random.RandomState(1000)
    v = rs.uniform(0.5, 1.5)
    r = rs.uniform(0.3, 0.5)
    assert spec.v_pref[0] == pytest.approx(v)
    assert spec.radius[0] == pytest.approx(r)


def test_randomised_attributes_reach_the_observation():
    env = CrowdNavEnv(randomize_attributes=True)
    obs, _ = env.reset(options={"split": "test", "case": 4})
    spec = sample_humans(reference_rng("test", 4), env.config)
    np.testing.assert_allclose(obs["humans"][:, 4], spec.radius, rtol=1e-6)
    np.testing.assert_allclose(env.world.human_v_pref[0], spec.v_pref)


def test_mixed_scenario_counts_and_static_crowds():
    config = CrowdNavConfig(scenario="mixed")
    counts, n_static, saw_dummy = [], 0, False
    for case in range(600):
        spec = sample_humans(reference_rng("train", case), config)
        assert 1 <= spec.n <= 5
        static = np.array_equal(spec.goal, spec.position)
        if static:
            n_static += 1
            if np.array_equal(spec.position, [MIXED_DUMMY_POSITION]):
                saw_dummy = True
                assert spec.n == 1
            else:
                # a static crowd stands in a 4 m x 8 m area
                assert np.all(np.abs(spec.position[:, 0]) <= 2.0)
                assert np.all(np.abs(spec.position[:, 1]) <= 4.0)
                _assert_separated(spec.position, spec.goal, spec.radius, config, check_goals=False)
        else:
            assert not np.any(np.all(spec.goal == spec.position, axis=1))
        counts.append(spec.n)
    assert set(counts) == {1, 2, 3, 4, 5}
    assert 0.1 < n_static / 600 < 0.3  # P(static) = 0.2
    assert saw_dummy, "no 0-human static case (P = 0.01) in 600 draws"


def test_mixed_zero_human_case_is_a_dummy_at_0_minus_10():
    # find a 0-human static case by replaying the reference draw order
    config = CrowdNavConfig(scenario="mixed")
    for case in range(3000):
        rs = reference_rng("train", case)
        static = rs.random_sample() < 0.2
        if static and rs.random_sample() <= 0.05:
            break
    else:  # pragma: no cover
        pytest.fail("no 0-human static case found")
    spec = sample_humans(reference_rng("train", case), config)
    np.testing.assert_array_equal(spec.position, [[0.0, -10.0]])
    np.testing.assert_array_equal(spec.goal, [[0.0, -10.0]])
    env = CrowdNavEnv(scenario="mixed")
    obs, _ = env.reset(options={"split": "train", "case": case})
    np.testing.assert_array_equal(obs["humans_mask"], [1, 0, 0, 0, 0])
    np.testing.assert_allclose(obs["humans"][0, :2], [0.0, -10.0])
    np.testing.assert_array_equal(obs["humans"][1:], 0.0)


def test_mixed_padding_and_mask_are_consistent():
    env = CrowdNavEnv(scenario="mixed", max_humans=7)
    assert env.observation_space["humans"].shape == (7, 5)
    for case in range(40):
        obs, _ = env.reset(options={"split": "train", "case": case})
        spec = sample_humans(reference_rng("train", case), env.config)
        mask = obs["humans_mask"]
        assert mask.dtype == np.float32
        np.testing.assert_array_equal(mask, np.arange(7) < spec.n)
        np.testing.assert_allclose(obs["humans"][: spec.n, :2], spec.position, atol=1e-6)
        np.testing.assert_array_equal(obs["humans"][spec.n :], 0.0)
        np.testing.assert_array_equal(obs["humans_next"][spec.n :], 0.0)
        assert env.observation_space.contains(obs)
        # padded slots stay empty while stepping
        for _ in range(3):
            obs, *_ = env.step(0)
            np.testing.assert_array_equal(obs["humans"][spec.n :], 0.0)
            np.testing.assert_array_equal(obs["humans_mask"], np.arange(7) < spec.n)


@pytest.mark.parametrize("scenario", ["circle_crossing", "square_crossing", "mixed"])
def test_reset_seed_is_reproducible_and_seeds_differ(scenario):
    env = CrowdNavEnv(scenario=scenario)
    a, _ = env.reset(seed=42)
    a2, _ = env.reset()
    env2 = CrowdNavEnv(scenario=scenario)
    b, _ = env2.reset(seed=42)
    b2, _ = env2.reset()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
        np.testing.assert_array_equal(a2[k], b2[k])
    scenes = set()
    for s in range(8):
        o, _ = env.reset(seed=s)
        scenes.add(o["humans"].tobytes())
    assert len(scenes) == 8
    assert not np.array_equal(a["humans"], a2["humans"])  # next episode differs


def test_seeded_episodes_are_not_the_reference_cases():
    env = CrowdNavEnv()
    obs, info = env.reset(seed=1000)
    assert "case" not in info
    assert not np.allclose(obs["humans"][:, :2], CHECK_VALUES["test", 0], atol=1e-3)


def test_generator_scenes_satisfy_separation():
    config = CrowdNavConfig(randomize_attributes=True)
    rng = np.random.default_rng(123)
    for _ in range(100):
        spec = sample_humans(rng, config)
        _assert_separated(spec.position, spec.goal, spec.radius, config)


def test_human_num_changes_the_number_of_humans():
    for k in (1, 3, 10):
        spec = sample_humans(reference_rng("test", 0), CrowdNavConfig(human_num=k))
        assert spec.n == k and spec.position.shape == (k, 2)
        _assert_separated(spec.position, spec.goal, spec.radius, CrowdNavConfig(human_num=k))
    # the first humans of a case do not depend on how many follow
    s3 = sample_humans(reference_rng("test", 0), CrowdNavConfig(human_num=3))
    np.testing.assert_allclose(s3.position, CHECK_VALUES["test", 0][:3], atol=5e-5)


# -- the sampler's draws, against a plain transcription of the reference code's ---------------
def _reference_scene(rng, config):
    """The humans of one episode as the authors' ``CrowdSim.generate_*_human`` place them: a
    direct transcription (numpy scalars, an agent list scanned for every candidate), the
    oracle of the faster sampler."""
    from crowd_sim.obstacles import as_polygons, disc_overlaps
    from crowd_sim.scenarios import (
        CORRIDOR_WIDTH,
        MIXED_DYNAMIC_HUMAN_NUM,
        MIXED_STATIC_AREA,
        MIXED_STATIC_HUMAN_NUM,
        MIXED_STATIC_PROB,
    )

    polygons = as_polygons(config.obstacles) if config.obstacles else None

    def blocked(x, y, r):
        return polygons is not None and bool(disc_overlaps(np.array([x, y]), r, polygons))

    (rx, ry), (gx0, gy0) = robot_start(config)
    agents = [(rx, ry, gx0, gy0, config.robot_radius, config.robot_v_pref)]  # px, py, gx, gy, r, v

    def close(x, y, r, goal_side):
        return any(
            np.hypot(x - a[2 * goal_side], y - a[2 * goal_side + 1]) < r + a[4] + config.discomfort_dist for a in agents
        )

    def attributes():
        if config.randomize_attributes:
            v = rng.uniform(0.5, 1.5)
            return float(rng.uniform(0.3, 0.5)), float(v)
        return config.human_radius, config.human_v_pref

    def circle():
        r, v = attributes()
        while True:
            angle = rng.random() * np.pi * 2
            nx, ny = (rng.random() - 0.5) * v, (rng.random() - 0.5) * v
            px, py = config.circle_radius * np.cos(angle) + nx, config.circle_radius * np.sin(angle) + ny
            if not (close(px, py, r, 0) or close(px, py, r, 1) or blocked(px, py, r) or blocked(-px, -py, r)):
                return (float(px), float(py), float(-px), float(-py), r, v)

    def two_sided(start, goal):
        """A start (``start()``: x, y of a candidate) clear of the starts, then a goal clear of the goals."""
        r, v = attributes()
        sign = -1 if rng.random() > 0.5 else 1
        while True:
            px, py = start(sign, r)
            if not (close(px, py, r, 0) or blocked(px, py, r)):
                break
        while True:
            gx, gy = goal(sign, r)
            if not (close(gx, gy, r, 1) or blocked(gx, gy, r)):
                return (float(px), float(py), float(gx), float(gy), r, v)

    w = config.square_width
    far = config.circle_radius + 1.0

    def square():
        return two_sided(
            lambda s, r: (rng.random() * w * 0.5 * s, (rng.random() - 0.5) * w),
            lambda s, r: (rng.random() * w * 0.5 * -s, (rng.random() - 0.5) * w),
        )

    def corridor():
        half = lambda r: max(CORRIDOR_WIDTH / 2 - r, 0.0)  # noqa: E731
        return two_sided(
            lambda s, r: ((rng.random() * 2 - 1) * half(r), -s * (1.0 + rng.random() * (far - 1.0))),
            lambda s, r: ((rng.random() * 2 - 1) * half(r), s * (1.0 + rng.random() * (far - 1.0))),
        )

    if config.scenario == "mixed":
        static = rng.random() < MIXED_STATIC_PROB
        prob, count = rng.random(), None
        table = MIXED_STATIC_HUMAN_NUM if static else MIXED_DYNAMIC_HUMAN_NUM
        for key, value in sorted(table.items()):
            if prob - value <= 0:
                count = key
                break
            prob -= value
        count = max(table) if count is None else count
        if static and count == 0:
            agents.append((0.0, -10.0, 0.0, -10.0, config.human_radius, config.human_v_pref))
        for i in range(count):
            if static:
                sw, sh = MIXED_STATIC_AREA
                sign = -1 if rng.random() > 0.5 else 1
                while True:
                    px, py = rng.random() * sw * 0.5 * sign, (rng.random() - 0.5) * sh
                    if not (close(px, py, config.human_radius, 0) or blocked(px, py, config.human_radius)):
                        break
                agents.append((float(px), float(py), float(px), float(py), config.human_radius, config.human_v_pref))
            else:
                agents.append(circle() if i < 2 else square())
    else:
        make = {"circle_crossing": circle, "square_crossing": square, "corridor": corridor}[config.scenario]
        for _ in range(config.human_num):
            agents.append(make())
    return np.array(agents[1:], dtype=np.float64).reshape(-1, 6)


def _generator_state(rng):
    return rng.bit_generator.state if isinstance(rng, np.random.Generator) else rng.get_state(legacy=False)


def _same_state(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same_state(a[k], b[k]) for k in a)
    return np.array_equal(a, b)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(),
        dict(randomize_attributes=True),
        dict(scenario="square_crossing", randomize_attributes=True),
        dict(scenario="mixed", max_humans=7),
        dict(scenario="mixed", max_humans=7, randomize_attributes=True),
        dict(scenario="corridor", randomize_attributes=True),
        dict(human_num=12, max_humans=12),
        dict(scenario="circle_crossing", obstacles="circle"),
        dict(scenario="corridor", obstacles="corridor"),
    ],
)
def test_sampler_draws_what_the_reference_code_draws(kwargs):
    """Every scene equals the transcription's, float for float, and leaves the generator where
    the transcription leaves it (the same draws consumed): reference cases (legacy
    RandomState), seeded Generators, several scenes in a row from one generator."""
    from crowd_sim.scenarios import corridor_walls, random_convex_obstacles

    kwargs = dict(kwargs)
    obstacles = kwargs.pop("obstacles", None)
    if obstacles == "circle":
        kwargs["obstacles"] = random_convex_obstacles(2)
    elif obstacles == "corridor":
        kwargs["obstacles"] = corridor_walls()
    config = CrowdNavConfig(**kwargs)
    cases = 12 if obstacles else 40
    for k in range(cases):
        for make in (
            lambda k=k: reference_rng(("val", "test", "train")[k % 3], k),
            lambda k=k: np.random.default_rng(k),
            lambda k=k: np.random.RandomState(k + 5000),
        ):
            mine, theirs = make(), make()
            for _ in range(3):
                spec = sample_humans(mine, config)
                want = _reference_scene(theirs, config)
                got = np.column_stack([spec.position, spec.goal, spec.radius, spec.v_pref])
                np.testing.assert_array_equal(got, want)
                for a in (spec.position, spec.goal, spec.radius, spec.v_pref):
                    assert a.dtype == np.float64 and a.flags.c_contiguous
                assert _same_state(_generator_state(mine), _generator_state(theirs))


def test_reference_rng_is_the_seeded_legacy_generator():
    """reference_rng builds its RandomState cheaply; its state is RandomState(seed)'s exactly
    (the 624 words, the position and the Gaussian cache), so are its draws."""
    from crowd_sim.config import SPLIT_SEED_OFFSET
    from crowd_sim.scenarios import legacy_random_state

    for split, case in [("val", 0), ("val", 499), ("test", 0), ("test", 377), ("train", 0), ("train", 3999)]:
        got, want = reference_rng(split, case), np.random.RandomState(SPLIT_SEED_OFFSET[split] + case)
        assert type(got) is np.random.RandomState
        assert _same_state(got.get_state(legacy=False), want.get_state(legacy=False))
        np.testing.assert_array_equal(got.random_sample(50), want.random_sample(50))
        assert got.standard_normal() == want.standard_normal() and got.uniform(0.3, 0.5) == want.uniform(0.3, 0.5)
    for seed in [0, 1, 12345, 2**32 - 1, np.int64(77)]:
        assert _same_state(
            legacy_random_state(seed).get_state(legacy=False), np.random.RandomState(seed).get_state(legacy=False)
        )
    with pytest.raises(ValueError):
        legacy_random_state(-1)
