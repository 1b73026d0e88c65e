"""The gymnasium environments: API checkers, vector env, seeding, bad input, rendering, episodes."""

from __future__ import annotations

import os
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import crowd_sim
from crowd_sim.env import CrowdNavEnv, CrowdNavVectorEnv
from crowd_sim.fields import ROBOT

ENV_IDS = sorted(crowd_sim.ENV_IDS)
GO = 25  # heading pi/2 (toward the goal) at full speed
STOP = 0


def _run_single(env, actions, **reset_kw):
    obs, info = env.reset(**reset_kw)
    out = [(obs, None, None, None, info)]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append((obs, r, term, trunc, info))
        if term or trunc:
            break
    return out


def _assert_obs_equal(a, b):
    assert set(a) == set(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


# -- API checkers ---------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"action_type": "velocity"},
        {"kinematics": "unicycle"},
        {"kinematics": "unicycle", "action_type": "velocity"},
    ],
    ids=["discrete", "velocity", "unicycle", "unicycle-velocity"],
)
def test_gymnasium_env_checker(env_id, kwargs):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id, **kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any checker warning is a failure
        check_env(env.unwrapped, skip_render_check=True)


@pytest.mark.filterwarnings("ignore:Your observation humans")  # (H, 5) per-human rows, by design
@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("kwargs", [{}, {"action_type": "velocity"}], ids=["discrete", "velocity"])
def test_sb3_env_checker(env_id, kwargs):
    from stable_baselines3.common.env_checker import check_env

    check_env(gym.make(env_id, **kwargs), warn=True)
    check_env(CrowdNavEnv(**crowd_sim.ENV_IDS[env_id], **kwargs), warn=True)


def test_human_render_mode_returns_none():
    import matplotlib

    matplotlib.use("Agg", force=True)  # no window, even where a display exists
    env = CrowdNavEnv(render_mode="human")
    env.reset(options={"split": "test", "case": 0})
    try:
        assert env.render() is None
    finally:
        env.close()


def test_spaces():
    env = gym.make("CrowdNav/CircleCrossing-v0")
    assert env.action_space == spaces.Discrete(81)
    obs_space = env.observation_space
    assert obs_space["robot"].shape == (9,)
    assert obs_space["humans"].shape == (5, 5)
    assert obs_space["humans_mask"].shape == (5,)
    assert obs_space["humans_next"].shape == (5, 5)
    assert all(s.dtype == np.float32 for s in obs_space.values())
    vel = gym.make("CrowdNav/CircleCrossing-v0", action_type="velocity").action_space
    assert isinstance(vel, spaces.Box) and vel.shape == (2,)
    np.testing.assert_array_equal(vel.low, [-1, -1])
    np.testing.assert_array_equal(vel.high, [1, 1])
    uni = gym.make("CrowdNav/CircleCrossing-v0", action_type="velocity", kinematics="unicycle").action_space
    np.testing.assert_allclose(uni.low, [0, -np.pi / 4], rtol=1e-6)
    np.testing.assert_allclose(uni.high, [1, np.pi / 4], rtol=1e-6)


def test_observation_stays_in_space_and_has_robot_layout():
    env = CrowdNavEnv()
    out = _run_single(env, [GO] * 200, options={"split": "val", "case": 0})
    for obs, *_ in out:
        assert env.observation_space.contains(obs)
    obs0 = out[0][0]
    # px, py, vx, vy, radius, gx, gy, v_pref, theta
    np.testing.assert_allclose(obs0["robot"], [0, -4, 0, 0, 0.3, 0, 4, 1, np.pi / 2], rtol=1e-6)
    obs1 = out[1][0]
    np.testing.assert_allclose(obs1["robot"][:4], [0, -3.75, 0, 1], atol=1e-6)


# -- vector env -----------------------------------------------------------------------------
def _make_vec(env_id="CrowdNav/CircleCrossing-v0", n=4, **kw):
    return gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kw)


@pytest.mark.parametrize("kwargs", [{}, {"action_type": "velocity"}])
def test_make_vec_returns_the_batched_env_with_batched_spaces(kwargs):
    venv = _make_vec(**kwargs)
    assert isinstance(venv.unwrapped, CrowdNavVectorEnv)
    assert venv.num_envs == 4
    single = CrowdNavEnv(**crowd_sim.ENV_IDS["CrowdNav/CircleCrossing-v0"], **kwargs)
    assert venv.single_observation_space == single.observation_space
    assert venv.single_action_space == single.action_space
    assert venv.observation_space["robot"].shape == (4, 9)
    assert venv.observation_space["humans"].shape == (4, 5, 5)
    assert venv.observation_space["humans_mask"].shape == (4, 5)
    assert venv.observation_space["humans_next"].shape == (4, 5, 5)
    if kwargs:
        assert venv.action_space.shape == (4, 2)
    else:
        assert venv.action_space == spaces.MultiDiscrete([81] * 4)
    obs, info = venv.reset(options={"split": "test", "cases": [0, 1, 2, 3]})
    assert venv.observation_space.contains(obs)
    obs, r, term, trunc, info = venv.step(venv.action_space.sample())
    assert venv.observation_space.contains(obs)
    assert r.shape == term.shape == trunc.shape == (4,)
    assert term.dtype == bool and trunc.dtype == bool
    venv.close()


def test_vector_autoreset_mode_is_same_step():
    from gymnasium.vector import AutoresetMode

    assert _make_vec().metadata["autoreset_mode"] == AutoresetMode.SAME_STEP


@pytest.mark.parametrize("env_id", ["CrowdNav/CircleCrossing-v0", "CrowdNav/CircleCrossingVisible-v0"])
def test_vector_env_matches_single_envs_including_autoreset(env_id):
    n = 4
    venv = _make_vec(env_id, n)
    vobs, vinfo = venv.reset(options={"split": "test", "cases": list(range(n))})
    np.testing.assert_array_equal(vinfo["case"], range(n))
    singles = [gym.make(env_id) for _ in range(n)]
    cases = list(range(n))
    sobs = [e.reset(options={"split": "test", "case": k})[0] for e, k in zip(singles, cases)]
    for i in range(n):
        _assert_obs_equal({k: v[i] for k, v in vobs.items()}, sobs[i])
    rng = np.random.default_rng(0)
    events, resets = set(), 0
    for _ in range(160):
        u = rng.random(n)
        actions = np.where(u < 0.5, GO, np.where(u < 0.8, STOP, rng.integers(0, 81, size=n)))
        vobs, vr, vterm, vtrunc, vinfo = venv.step(actions)
        done = vterm | vtrunc
        if done.any():
            np.testing.assert_array_equal(vinfo["_final_obs"], done)
            np.testing.assert_array_equal(vinfo["final_info"]["_event"], done)
        else:
            assert "final_obs" not in vinfo or not np.any(vinfo["_final_obs"])
        for i, env in enumerate(singles):
            o, r, term, trunc, info = env.step(int(actions[i]))
            assert vr[i] == r
            assert bool(vterm[i]) == term and bool(vtrunc[i]) == trunc
            assert vinfo["event"][i] == info["event"]
            assert vinfo["min_dist"][i] == info["min_dist"]
            assert vinfo["time"][i] == info["time"]
            if term or trunc:
                events.add(info["event"])
                resets += 1
                _assert_obs_equal({k: v[i] for k, v in vinfo["final_obs"].items()}, o)
                assert vinfo["final_info"]["event"][i] == info["event"]
                assert vinfo["final_info"]["time"][i] == info["time"]
                # the world goes on with its next case of the split: k + num_envs
                cases[i] += n
                o, _ = env.reset(options={"split": "test", "case": cases[i]})
            _assert_obs_equal({k: v[i] for k, v in vobs.items()}, o)
    assert resets >= 8
    assert len(events) >= 2  # autoresets after different kinds of episode end


def _first_autoreset_info(venv):
    venv.reset(options={"split": "test", "cases": [0, 1]}) if isinstance(
        venv.unwrapped, CrowdNavVectorEnv
    ) else venv.reset(seed=0)
    for _ in range(200):
        *_, info = venv.step(np.array([GO, STOP]))
        if "_final_obs" in info and np.any(info["_final_obs"]):
            return info
    raise AssertionError("no episode ended")


def test_vector_autoreset_info_keys_match_gymnasium():
    from gymnasium.vector import AutoresetMode, SyncVectorEnv

    ours = _first_autoreset_info(_make_vec(n=2))
    sync = SyncVectorEnv(
        [lambda: gym.make("CrowdNav/CircleCrossing-v0") for _ in range(2)], autoreset_mode=AutoresetMode.SAME_STEP
    )
    theirs = _first_autoreset_info(sync)
    assert set(ours) == set(theirs)
    np.testing.assert_array_equal(ours["_final_info"], ours["_final_obs"])


def test_vector_reset_with_seed_matches_single_envs_seeded_per_world():
    n = 3
    venv = _make_vec(n=n)
    vobs, _ = venv.reset(seed=10)
    for i in range(n):
        obs, _ = CrowdNavEnv(**crowd_sim.ENV_IDS["CrowdNav/CircleCrossing-v0"]).reset(seed=10 + i)
        _assert_obs_equal({k: v[i] for k, v in vobs.items()}, obs)


def _vector_episode(venv, seed, steps=60):
    rng = np.random.default_rng(99)
    obs, _ = venv.reset(seed=seed)
    out = [obs]
    for _ in range(steps):
        obs, r, term, trunc, info = venv.step(rng.integers(0, 81, size=venv.num_envs))
        out.append((obs, r, term, trunc, info["event"]))
    return out


def test_same_seed_same_vector_episodes():
    a = _vector_episode(_make_vec(), 5)
    b = _vector_episode(_make_vec(), 5)
    c = _vector_episode(_make_vec(), 6)
    _assert_obs_equal(a[0], b[0])
    for x, y in zip(a[1:], b[1:]):
        _assert_obs_equal(x[0], y[0])
        for u, v in zip(x[1:], y[1:]):
            np.testing.assert_array_equal(u, v)
    assert not np.array_equal(a[0]["humans"], c[0]["humans"])


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_same_seed_same_single_episode(env_id):
    rng = np.random.default_rng(3)
    actions = rng.integers(0, 81, size=100)
    a = _run_single(gym.make(env_id), actions, seed=11)
    b = _run_single(gym.make(env_id), actions, seed=11)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        _assert_obs_equal(x[0], y[0])
        assert x[1:4] == y[1:4]
        assert x[4] == y[4]
    c = _run_single(gym.make(env_id), actions, seed=12)
    assert not np.array_equal(a[0][0]["humans"], c[0][0]["humans"])


# -- bad input ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "make", [lambda: CrowdNavEnv(), lambda: gym.make("CrowdNav/CircleCrossing-v0")], ids=["raw", "made"]
)
def test_bad_discrete_actions_raise(make):
    env = make()
    env.reset(seed=0)
    for bad in (81, -1, 1000, np.int64(81)):
        with pytest.raises(ValueError):
            env.step(bad)
    for bad in (3.5, np.float32(0.1), float("nan"), "3", None):
        with pytest.raises((TypeError, ValueError)):
            env.step(bad)
    with pytest.raises(TypeError):
        env.step(2.5)
    # still usable after the rejected actions, and the robot has not moved
    obs, *_ = env.step(STOP)
    np.testing.assert_allclose(obs["robot"][ROBOT.pos], [0, -4])


def test_integer_valued_actions_of_any_integer_type_are_accepted():
    results = []
    for a in (GO, np.int64(GO), np.array(GO), np.uint8(GO), 25.0):
        env = CrowdNavEnv()
        env.reset(options={"split": "test", "case": 0})
        obs, r, *_ = env.step(a)
        results.append(obs["robot"][:4].tolist())
    assert all(x == results[0] for x in results)
    np.testing.assert_allclose(results[0], [0, -3.75, 0, 1], atol=1e-6)


@pytest.mark.parametrize("kinematics", ["holonomic", "unicycle"])
def test_bad_velocity_actions_raise(kinematics):
    env = CrowdNavEnv(action_type="velocity", kinematics=kinematics)
    env.reset(seed=0)
    bad = [[np.nan, 0.0], [0.0, np.inf], [1.5, 0.0], [0.5, 2.0], [0.1, 0.2, 0.3], [[0.1, 0.2]], 0.5]
    if kinematics == "unicycle":
        bad += [[-0.2, 0.0], [0.5, np.pi / 4 + 0.01]]
    else:
        bad += [[-1.01, 0.0], [0.0, -2.0]]
    for a in bad:
        with pytest.raises(ValueError):
            env.step(np.asarray(a, dtype=np.float64))
    obs, *_ = env.step(np.array([0.0, 0.0]))
    np.testing.assert_allclose(obs["robot"][ROBOT.pos], [0, -4])  # nothing was applied (no silent clip)
    obs, *_ = env.step([0.5, 0.0] if kinematics == "unicycle" else [0.0, 0.5])
    np.testing.assert_allclose(obs["robot"][ROBOT.pos], [0, -4 + 0.125], atol=1e-6)


def test_velocity_action_sets_robot_velocity_exactly():
    env = CrowdNavEnv(action_type="velocity")
    env.reset(options={"split": "test", "case": 0})
    obs, *_ = env.step(np.array([0.3, 0.8], dtype=np.float32))
    np.testing.assert_allclose(obs["robot"][ROBOT.vel], [0.3, 0.8], rtol=1e-6)
    np.testing.assert_allclose(obs["robot"][ROBOT.pos], [0.075, -3.8], rtol=1e-6)


def test_bad_vector_actions_raise():
    venv = _make_vec()
    venv.reset(seed=0)
    with pytest.raises(ValueError):
        venv.step(np.array([0, 1, 2, 81]))
    with pytest.raises(ValueError):
        venv.step(np.array([0, 1, 2]))  # one action missing
    with pytest.raises(TypeError):
        venv.step(np.array([0.0, 1.0, 2.5, 3.0]))
    vvel = _make_vec(action_type="velocity")
    vvel.reset(seed=0)
    with pytest.raises(ValueError):
        vvel.step(np.array([[0, 0], [0, 0], [np.nan, 0], [0, 0]]))
    with pytest.raises(ValueError):
        vvel.step(np.array([[0, 0], [0, 0], [3, 0], [0, 0]]))
    with pytest.raises(ValueError):
        vvel.step(np.zeros(8))


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError):
        CrowdNavEnv().step(STOP)
    with pytest.raises((RuntimeError, gym.error.ResetNeeded)):
        gym.make("CrowdNav/CircleCrossing-v0").step(STOP)
    with pytest.raises(RuntimeError):
        CrowdNavVectorEnv(num_envs=2).step(np.zeros(2, dtype=np.int64))


def test_step_after_episode_end_raises_until_reset():
    env = CrowdNavEnv()
    out = _run_single(env, [STOP] * 200, options={"split": "test", "case": 0})
    assert out[-1][3]  # truncated
    with pytest.raises(RuntimeError):
        env.step(STOP)
    env.reset(seed=0)
    env.step(STOP)


def test_bad_reset_options_raise():
    env = CrowdNavEnv()
    with pytest.raises(ValueError, match="bogus"):
        env.reset(options={"bogus": 1})
    with pytest.raises(ValueError, match="split"):
        env.reset(options={"split": "validation", "case": 0})
    with pytest.raises(ValueError, match="split"):
        env.reset(options={"case": 0})  # a case needs a split
    with pytest.raises(TypeError, match="case"):
        env.reset(options={"split": "test", "case": 1.0})
    with pytest.raises(ValueError, match="case"):
        env.reset(options={"split": "test", "case": -1})
    venv = _make_vec()
    with pytest.raises(ValueError, match="bogus"):
        venv.reset(options={"bogus": 1})
    with pytest.raises(ValueError):
        venv.reset(options={"split": "test", "cases": [0, 1]})  # 4 worlds
    with pytest.raises(ValueError):
        venv.reset(options={"cases": [0, 1, 2, 3]})  # no split
    with pytest.raises(ValueError):
        venv.reset(options={"split": "test", "case": 0})  # vector env takes "cases"


def test_bad_render_mode_raises():
    with pytest.raises(ValueError, match="render_mode"):
        CrowdNavEnv(render_mode="ansi")


# -- rendering ------------------------------------------------------------------------------
def test_rgb_array_frames_change_when_the_robot_moves():
    from crowd_sim.render import ROBOT_COLOR, FrameRenderer

    moved, stopped = CrowdNavEnv(render_mode="rgb_array"), CrowdNavEnv(render_mode="rgb_array")
    moved.reset(options={"split": "test", "case": 2})
    stopped.reset(options={"split": "test", "case": 2})
    first = moved.render()
    assert isinstance(first, np.ndarray) and first.dtype == np.uint8 and first.shape == (480, 480, 3)
    np.testing.assert_array_equal(first, stopped.render())
    for _ in range(4):
        moved.step(GO)
        stopped.step(STOP)
    a, b = moved.render(), stopped.render()
    assert a.shape == (480, 480, 3) and a.dtype == np.uint8
    # same humans (invisible robot), same time: only the robot differs
    assert not np.array_equal(a, b)
    renderer = FrameRenderer(moved.config)
    color = np.array([int(ROBOT_COLOR[i : i + 2], 16) for i in (1, 3, 5)])
    row, col = renderer.to_pixel(0.0, -3.0)  # the moved robot's centre
    np.testing.assert_array_equal(a[row, col], color)
    assert not np.array_equal(b[row, col], color)
    row, col = renderer.to_pixel(0.0, -4.0)  # the stopped robot's centre
    np.testing.assert_array_equal(b[row, col], color)
    assert not np.array_equal(a[row, col], color)
    # a rendered frame is a copy, not a view that later renders overwrite
    a_copy = a.copy()
    moved.step(GO)
    moved.render()
    np.testing.assert_array_equal(a, a_copy)
    moved.close()
    stopped.close()


def test_render_without_mode_returns_none():
    env = CrowdNavEnv()
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert env.render() is None


def test_vector_rgb_array_render():
    venv = CrowdNavVectorEnv(num_envs=2, render_mode="rgb_array")
    venv.reset(options={"split": "test", "cases": [0, 1]})
    frames = venv.render()
    assert frames.shape == (2, 480, 480, 3) and frames.dtype == np.uint8
    assert not np.array_equal(frames[0], frames[1])
    venv.close()


_HEADLESS_SCRIPT = """
import sys
import gymnasium as gym
env = gym.make("crowd_sim:CrowdNav/CircleCrossing-v0", render_mode="rgb_array")
obs, info = env.reset(options={"split": "test", "case": 0})
frame = env.render()
obs, r, term, trunc, info = env.step(25)
assert frame.shape == (480, 480, 3) and str(frame.dtype) == "uint8"
assert "crowd_sim" in type(env.unwrapped).__module__
print("OK", round(float(obs["humans"][0, 0]), 4))
"""


def test_module_prefixed_id_and_headless_rendering_in_a_fresh_process():
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MPLBACKEND")}
    proc = subprocess.run(
        [sys.executable, "-c", _HEADLESS_SCRIPT], capture_output=True, text=True, env=env, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    line = proc.stdout.strip().splitlines()[-1].split()
    assert line[0] == "OK"
    assert float(line[1]) != -2.6626  # the humans moved (test case 0 starts at x = -2.6626)


def test_module_prefixed_id_in_process():
    env = gym.make("crowd_sim:CrowdNav/CircleCrossing-v0")
    assert isinstance(env.unwrapped, CrowdNavEnv)
    assert env.unwrapped.config.discomfort_penalty_factor == 0.0


def test_registration_is_idempotent():
    before = {k: gym.registry[k] for k in ENV_IDS}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        crowd_sim.register_envs()
        crowd_sim.register_envs()
    for k in ENV_IDS:
        assert gym.registry[k] is before[k]
        assert gym.registry[k].entry_point == "crowd_sim.env:CrowdNavEnv"
        assert gym.registry[k].vector_entry_point == "crowd_sim.env:CrowdNavVectorEnv"
    gym.make("CrowdNav/CircleCrossing-v0").reset(seed=0)
    assert sorted(k for k in gym.registry if k.startswith("CrowdNav/")) == ENV_IDS


# -- episodes -------------------------------------------------------------------------------
@pytest.mark.parametrize("case", [0, 1])
def test_stop_action_times_out_at_24_25(case):
    env = gym.make("CrowdNav/CircleCrossing-v0")
    out = _run_single(env, [STOP] * 200, options={"split": "test", "case": case})
    steps = out[1:]
    assert len(steps) == 97  # the step taken at t = 24 s is the timeout
    obs, r, term, trunc, info = steps[-1]
    assert trunc is True and term is False
    assert info["event"] == "timeout" and info["time"] == 24.25 and r == 0.0
    assert all(not (s[2] or s[3]) for s in steps[:-1])
    assert steps[-2][4]["time"] == 24.0
    np.testing.assert_allclose(obs["robot"][ROBOT.pos], [0, -4])


def test_time_limit_is_configurable():
    env = CrowdNavEnv(time_limit=5.0)
    out = _run_single(env, [STOP] * 200, options={"split": "test", "case": 0})
    assert len(out) - 1 == 17 and out[-1][3] and out[-1][4]["time"] == 4.25


def test_episode_ends_with_success_or_collision():
    # circle crossing: every agent crosses the centre, so going straight at once collides with
    # the single human; waiting 3 s first lets it pass and the robot reaches its goal
    env = CrowdNavEnv(human_num=1)
    for case in range(4):
        out = _run_single(env, [GO] * 200, options={"split": "test", "case": case})
        obs, r, term, trunc, info = out[-1]
        assert term and not trunc
        assert info["event"] == "collision" and r == -0.25 and info["min_dist"] < 0
        out = _run_single(env, [STOP] * 12 + [GO] * 200, options={"split": "test", "case": case})
        obs, r, term, trunc, info = out[-1]
        assert term and not trunc
        assert info["event"] == "success" and r == 1.0
        # 12 stops + 31 moves of 0.25 m: at (0, 3.75), within 0.3 m of the goal
        assert len(out) - 1 == 43 and info["time"] == 10.75
        np.testing.assert_allclose(obs["robot"][ROBOT.pos], [0, 3.75], atol=1e-6)


def test_unicycle_straight_keeps_heading_and_rotations_turn():
    env = CrowdNavEnv(kinematics="unicycle", action_type="velocity")
    obs, _ = env.reset(options={"split": "test", "case": 0})
    assert obs["robot"][ROBOT.theta] == pytest.approx(np.pi / 2)
    for i in range(3):
        obs, *_ = env.step(np.array([1.0, 0.0]))
        assert obs["robot"][ROBOT.theta] == pytest.approx(np.pi / 2)
        np.testing.assert_allclose(obs["robot"][:4], [0, -4 + 0.25 * (i + 1), 0, 1], atol=1e-6)
    obs, *_ = env.step(np.array([0.5, np.pi / 4]))
    assert obs["robot"][ROBOT.theta] == pytest.approx(3 * np.pi / 4)
    np.testing.assert_allclose(
        obs["robot"][ROBOT.vel], [0.5 * np.cos(3 * np.pi / 4), 0.5 * np.sin(3 * np.pi / 4)], atol=1e-6
    )
    obs, *_ = env.step(np.array([0.0, -np.pi / 4]))  # turning in place
    assert obs["robot"][ROBOT.theta] == pytest.approx(np.pi / 2)
    np.testing.assert_allclose(obs["robot"][ROBOT.vel], [0, 0], atol=1e-7)


def test_unicycle_discrete_rotations():
    env = CrowdNavEnv(kinematics="unicycle")
    obs, _ = env.reset(options={"split": "test", "case": 0})
    rotations = np.linspace(-np.pi / 4, np.pi / 4, 16)
    theta = np.pi / 2
    for h, k in [(0, 4), (15, 4), (15, 0), (7, 2)]:
        obs, *_ = env.step(1 + 5 * h + k)
        theta += rotations[h]
        speed = (np.exp((k + 1) / 5) - 1) / (np.e - 1)
        assert obs["robot"][ROBOT.theta] == pytest.approx(theta, abs=1e-6)
        np.testing.assert_allclose(obs["robot"][ROBOT.vel], [speed * np.cos(theta), speed * np.sin(theta)], atol=1e-6)
    before = obs["robot"][ROBOT.theta]
    obs, *_ = env.step(STOP)
    assert obs["robot"][ROBOT.theta] == pytest.approx(before)  # stop keeps the heading
    np.testing.assert_array_equal(obs["robot"][ROBOT.vel], [0, 0])


def test_holonomic_discrete_headings_are_world_frame():
    env = CrowdNavEnv()
    env.reset(options={"split": "test", "case": 0})
    for h in (0, 4, 8, 12, 3):
        obs, *_ = env.step(1 + 5 * h + 4)
        a = 2 * np.pi * h / 16
        np.testing.assert_allclose(obs["robot"][ROBOT.vel], [np.cos(a), np.sin(a)], atol=1e-6)
        assert obs["robot"][ROBOT.theta] == pytest.approx(np.pi / 2)


def test_vector_env_without_autoreset_leaves_ended_worlds_alone():
    from gymnasium.vector import AutoresetMode

    from crowd_sim.env import CrowdNavVectorEnv

    venv = CrowdNavVectorEnv(num_envs=3, autoreset=False)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.DISABLED
    assert CrowdNavVectorEnv.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP  # class default kept
    venv.reset(options={"split": "test", "cases": [0, 1, 2]})
    ended = np.zeros(3, dtype=bool)
    for _ in range(200):
        obs, _, terminated, truncated, info = venv.step(np.zeros(3, dtype=np.int64))  # stand still
        assert "final_obs" not in info
        ended |= terminated | truncated
        if ended.all():
            break
    assert ended.all()  # the timeout ends them; no world was given a new scene
    assert (obs["robot"][:, ROBOT.pos] == venv.world.robot_pos).all()


# -- the fast paths of step (docs/environments.md "Performance") --------------------------------
def _mostly_go(rng):
    """Actions that often run into the crowd: toward the goal 60% of the time, else random."""
    return GO if rng.random() < 0.6 else int(rng.integers(81))


@pytest.mark.parametrize("env_id", ["CrowdNav/CircleCrossing-v0", "CrowdNav/CircleCrossingVisible-v0"])
def test_single_env_fast_step_equals_the_general_step(env_id):
    """An int action of a one-world compiled env takes the scalar step (``CrowdWorld._step_one``);
    it gives what the general path (``check_actions``, ``step_and_observe``, ``_info``) gives:
    observations, rewards, flags and infos, with the same types."""
    from crowd_sim.env import StepInfo

    fast, slow = gym.make(env_id).unwrapped, gym.make(env_id).unwrapped
    assert fast.world._fast_one and fast._action_rows is not None
    slow.world._fast_one, slow._action_rows = False, None
    rng = np.random.default_rng(7)
    events = set()
    for episode in range(8):
        start = {"seed": episode} if episode % 2 else {"options": {"split": "test", "case": episode}}
        _assert_obs_equal(fast.reset(**start)[0], slow.reset(**start)[0])
        for t in range(200):
            a = _mostly_go(rng)
            a = np.int64(a) if t % 3 == 0 else a
            (oa, ra, ta, ua, ia), (ob, rb, tb, ub, ib) = fast.step(a), slow.step(a)
            _assert_obs_equal(oa, ob)
            assert all(oa[k].dtype == ob[k].dtype and oa[k].shape == ob[k].shape for k in oa)
            assert (ra, ta, ua) == (rb, tb, ub)
            assert type(ra) is type(rb) is float and type(ta) is type(ua) is bool
            assert type(ia) is type(ib) is StepInfo and ia == ib
            assert [type(v) for v in ia.values()] == [type(v) for v in ib.values()]
            events.add(ia["event"])
            if ta or ua:
                break
    assert "collision" in events and "discomfort" in events  # collision_with and the penalty were compared


_STATE = ("time", "robot_pos", "robot_vel", "robot_theta", "human_pos", "human_vel")


def _rollout(env, seed, steps, hold):
    """Copies of every step's observation, reward, flags, info and world state; with ``hold`` the
    returned arrays and the world's state arrays are also kept (so that the env may not reuse them)."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    copies, held = [], []
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(_mostly_go(rng))
        state = {k: getattr(env.world, k) for k in _STATE}
        copies.append(({k: v.copy() for k, v in obs.items()}, r, term, trunc, dict(info)))
        copies[-1][0].update({k: v.copy() for k, v in state.items()})
        if hold:  # (reset_worlds writes the world's arrays in place: an ended episode's are not kept)
            held.append((obs, {} if term or trunc else state))
        if term or trunc:
            obs, _ = env.reset()
    return copies, held


def test_single_env_step_never_writes_arrays_someone_holds():
    """The single env's step writes its outputs into the arrays of the step before last only when
    no one can reach them: observations and world state arrays that are kept (by a name, a view,
    a weak reference) keep their values over a long rollout, and a rollout that keeps nothing
    gives the same observations, rewards and infos."""
    import weakref

    kept, held = _rollout(CrowdNavEnv(), 3, 600, hold=True)
    for (obs, state), (want, *_) in zip(held, kept):
        _assert_obs_equal({**obs, **state}, {k: want[k] for k in [*obs, *state]})  # none written later
    dropped, _ = _rollout(CrowdNavEnv(), 3, 600, hold=False)
    assert len(kept) == len(dropped)
    for (oa, *ra), (ob, *rb) in zip(kept, dropped):
        _assert_obs_equal(oa, ob)
        assert ra == rb and [type(v) for v in ra] == [type(v) for v in rb]
    env = CrowdNavEnv()
    env.reset(seed=0)
    first = env.step(STOP)[0]
    view, humans = first["humans"][1:], first["humans"].copy()  # a view of a returned array only
    del first
    second = env.step(STOP)[0]
    ref, robot = weakref.ref(second["robot"]), second["robot"].copy()  # only a weak reference
    del second
    for _ in range(4):
        later = env.step(GO)[0]
        assert later["humans"].base is not view.base and later["robot"] is not ref()
    np.testing.assert_array_equal(view, humans[1:])
    assert ref() is None or np.array_equal(ref(), robot)  # freed, or as it was


def test_single_env_copies_step_as_the_original():
    """A deep copy or pickle of an env in mid-episode steps as the original does (a copy makes
    its own output arrays)."""
    import copy
    import pickle

    env = CrowdNavEnv()
    env.reset(seed=5)
    for _ in range(3):
        env.step(GO)
    twins = [copy.deepcopy(env), pickle.loads(pickle.dumps(env))]
    for _ in range(30):
        out = env.step(GO)
        for twin in twins:
            got = twin.step(GO)
            _assert_obs_equal(got[0], out[0])
            assert got[1:] == out[1:]
            for k in _STATE:
                np.testing.assert_array_equal(getattr(twin.world, k), getattr(env.world, k))
        if out[2] or out[3]:
            break


def test_step_info_deep_copy_is_a_deep_copy():
    """SB3's DummyVecEnv deep-copies the infos of all envs at every step: the cheap copy of a
    StepInfo is what copy.deepcopy of the dict gives (values, independence, shared references)."""
    import copy
    import pickle

    from crowd_sim.env import StepInfo

    env = CrowdNavEnv()
    env.reset(seed=0)
    obs, *_, info = env.step(GO)
    assert type(info) is StepInfo and isinstance(info, dict)
    plain = copy.deepcopy(info)
    assert type(plain) is StepInfo and plain == info and plain is not info
    shared = [1.0, 2.0]
    info.update(
        {"TimeLimit.truncated": False, "terminal_observation": obs, "episode": {"r": 1.0}, "a": shared, "b": shared}
    )
    other = StepInfo(event="none", terminal_observation=obs)  # a second env's info holding the same arrays
    got = copy.deepcopy([info, other])
    want = copy.deepcopy([dict(info), dict(other)])  # the ordinary deep copy of the same content
    for g, w in zip(got, want):
        assert type(g) is StepInfo and list(g) == list(w)
        for k in w:
            if k == "terminal_observation":
                _assert_obs_equal(g[k], w[k])
            else:
                assert g[k] == w[k]
    copied = got[0]["terminal_observation"]
    assert all(copied[k] is not obs[k] for k in obs)  # arrays copied, not shared with the env's
    assert got[1]["terminal_observation"] is copied  # the memo keeps the sharing between infos
    assert got[0]["a"] is got[0]["b"] and got[0]["a"] is not shared
    got[0]["episode"]["r"] = 5.0
    copied["robot"][:] = 0.0
    assert info["episode"]["r"] == 1.0 and obs["robot"][ROBOT.radius] > 0  # the original is untouched
    back = pickle.loads(pickle.dumps(info))
    assert type(back) is StepInfo and back["event"] == info["event"] and back["a"] == shared


def test_vector_env_infos_equal_the_single_envs():
    """The vector env's infos (events, distances, collision_with and its mask, final_info with
    autoreset) are, world by world, the infos of single envs on the same scenes."""
    n, seed = 4, 11
    for autoreset in (False, True):
        venv = CrowdNavVectorEnv(n, autoreset=autoreset)
        venv.reset(seed=seed)
        envs = [CrowdNavEnv() for _ in range(n)]
        for i, env in enumerate(envs):
            env.reset(seed=seed + i)
        running = np.ones(n, bool)
        rng = np.random.default_rng(3)
        collided = 0
        for _ in range(150):
            actions = np.array([_mostly_go(rng) for _ in range(n)])
            _, rewards, terminated, truncated, infos = venv.step(actions)
            done = terminated | truncated
            for i, env in enumerate(envs):
                if not running[i]:
                    continue
                _, r, term, trunc, info = env.step(int(actions[i]))
                assert (rewards[i], terminated[i], truncated[i]) == (r, term, trunc)
                where = infos["final_info"] if autoreset and done[i] else infos
                assert where["event"][i] == info["event"] and where["min_dist"][i] == info["min_dist"]
                assert where["time"][i] == info["time"] and where["paper_reward"][i] == info["paper_reward"]
                if "collision_with" in info:
                    collided += 1
                    assert where["collision_with"][i] == info["collision_with"] and where["_collision_with"][i]
                elif "collision_with" in where:
                    assert where["collision_with"][i] == "" and not where["_collision_with"][i]
                if term or trunc:
                    running[i] = False  # its vector world goes on (a new scene, or an ended one)
            for k in ("event", "collision_with"):
                if k in infos:
                    assert infos[k].dtype == object
            if not running.any():
                break
        assert collided > 0


def test_envs_call_a_replaced_world_step(monkeypatch):
    """The compiled one-call paths stand in for CrowdWorld's own step, observation and
    compute_human_velocities only: a replaced one (a patch, a test double) is what runs."""
    from crowd_sim.world import CrowdWorld

    calls = []
    for name in ("step", "observation", "compute_human_velocities"):
        original = getattr(CrowdWorld, name)

        def counted(self, *args, _name=name, _original=original, **kwargs):
            calls.append((_name, self.n_worlds))
            return _original(self, *args, **kwargs)

        monkeypatch.setattr(CrowdWorld, name, counted)
    env = CrowdNavEnv()
    env.reset(seed=0)
    assert calls == [("compute_human_velocities", 1), ("observation", 1)]
    env.step(GO)
    assert calls[2:] == [("step", 1), ("observation", 1)]
    venv = CrowdNavVectorEnv(3)
    venv.reset(seed=0)
    del calls[:]
    venv.step(np.zeros(3, dtype=np.int64))
    assert calls == [("step", 3), ("observation", 3)]
