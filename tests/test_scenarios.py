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
