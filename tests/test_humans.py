"""The human-model interface (crowd_sim.humans): registry, config field, custom models, ORCA."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import crowd_sim  # noqa: F401  (registers the CrowdNav/ ids)
from crowd_sim.config import CrowdNavConfig
from crowd_sim.env import CrowdNavVectorEnv
from crowd_sim.fields import HUMAN
from crowd_sim.humans import (
    DEFAULT_HUMAN_MODEL,
    HUMAN_MODELS,
    HumanModel,
    available_human_models,
    human_model_class,
    make_human_model,
    register_human_model,
)
from crowd_sim.humans.orca import ORCAHumans, human_orca_velocities, orca_velocities, preferred_velocities
from crowd_sim.multi_agent import parallel_env
from crowd_sim.scenarios import reference_rng, sample_humans
from crowd_sim.world import CrowdWorld

STOP = 0


class StandStill(HumanModel):
    """Every human stays where it is; records the shapes it was called with."""

    calls: list = []

    def velocities(
        self,
        config,
        robot_pos,
        robot_vel,
        robot_radius,
        robot_mask,
        human_pos,
        human_vel,
        human_goal,
        human_radius,
        human_v_pref,
        human_mask,
    ):
        StandStill.calls.append(
            dict(
                config=config,
                robot_pos=robot_pos.shape,
                robot_mask=robot_mask.copy(),
                human_pos=human_pos.shape,
                human_mask=human_mask.copy(),
            )
        )
        return np.zeros(human_pos.shape)


class WalkStraight(HumanModel):
    """Every human walks straight at its goal at its preferred speed, ignoring everyone."""

    def velocities(
        self,
        config,
        robot_pos,
        robot_vel,
        robot_radius,
        robot_mask,
        human_pos,
        human_vel,
        human_goal,
        human_radius,
        human_v_pref,
        human_mask,
    ):
        return straight_velocities(human_pos, human_goal, human_v_pref)


def straight_velocities(pos, goal, v_pref):
    d = goal - pos
    norm = np.linalg.norm(d, axis=-1, keepdims=True)
    return np.where(norm > 0, d / np.where(norm > 0, norm, 1.0), 0.0) * v_pref[..., None]


class WrongShape(HumanModel):
    def velocities(self, config, robot_pos, *args):
        return np.zeros((1, 1, 3))


@pytest.fixture
def models():
    """Registers the test models for one test, then removes them again."""
    StandStill.calls = []
    names = {"still": StandStill, "straight": WalkStraight, "wrong_shape": WrongShape}
    for name, cls in names.items():
        register_human_model(name, cls)
    yield names
    for name in names:
        HUMAN_MODELS.pop(name, None)


# -- registry and config --------------------------------------------------------------------
def test_the_default_human_model_is_orca():
    assert DEFAULT_HUMAN_MODEL == "orca" == CrowdNavConfig().human_model
    assert "orca" in available_human_models()
    assert human_model_class("orca") is ORCAHumans
    assert isinstance(make_human_model(), ORCAHumans)
    assert isinstance(CrowdWorld(CrowdNavConfig()).human_model, ORCAHumans)
    env = gym.make("CrowdNav/CircleCrossing-v0")
    assert env.unwrapped.config.human_model == "orca"
    assert isinstance(env.unwrapped.world.human_model, ORCAHumans)


def test_an_unknown_human_model_names_the_field_and_the_choices():
    with pytest.raises(ValueError, match=r"human_model must be one of \['orca', 'social_force'\], got 'social'"):
        CrowdNavConfig(human_model="social")
    with pytest.raises(ValueError, match=r"human_model.*\['orca', 'social_force'\]"):
        gym.make("CrowdNav/CircleCrossing-v0", human_model="social")
    with pytest.raises(ValueError, match=r"human_model.*\['orca', 'social_force'\]"):
        parallel_env(n_robots=2, human_model="social")
    with pytest.raises(ValueError, match=r"unknown human_model 'social'; available: \['orca', 'social_force'\]"):
        make_human_model("social")
    with pytest.raises(TypeError, match="human_model must be a str"):
        CrowdNavConfig(human_model=ORCAHumans)


def test_register_human_model_checks_its_arguments(models):
    with pytest.raises(TypeError, match="subclass of crowd_sim.humans.HumanModel"):
        register_human_model("bad", object)
    with pytest.raises(TypeError, match="non-empty str"):
        register_human_model("", StandStill)
    assert "bad" not in HUMAN_MODELS
    assert available_human_models() == ("orca", "social_force", "still", "straight", "wrong_shape")
    assert StandStill.name == "still"
    with pytest.raises(TypeError):
        HumanModel()  # abstract: velocities must be implemented


def test_human_model_round_trips_through_the_config(models):
    c = CrowdNavConfig(human_model="still", human_num=3)
    assert c.to_dict()["human_model"] == "still"
    assert CrowdNavConfig(**c.to_dict()) == c
    assert CrowdNavConfig.from_kwargs(**c.to_dict()) == c
    assert c.replace(human_num=4).human_model == "still"
    assert c.replace(human_model="orca").human_model == "orca"
    env = gym.make("CrowdNav/CircleCrossing-v0", human_model="still")
    assert env.unwrapped.config.human_model == "still"
    assert gym.make("CrowdNav/CircleCrossing-v0", config=env.unwrapped.config).unwrapped.config == env.unwrapped.config


# -- custom models drive the humans -------------------------------------------------------
def test_a_custom_model_drives_the_humans_of_the_gym_env(models):
    env = gym.make("CrowdNav/CircleCrossing-v0", human_model="still")
    obs, _ = env.reset(seed=0)
    start = obs["humans"][:, HUMAN.pos].copy()
    assert np.abs(start).max() > 1.0  # humans on the circle, not at the origin
    for _ in range(10):
        obs, *_ = env.step(STOP)
        np.testing.assert_array_equal(obs["humans"][:, HUMAN.pos], start)
        np.testing.assert_array_equal(obs["humans"][:, HUMAN.vel], 0.0)
        np.testing.assert_array_equal(obs["humans_next"], obs["humans"])
    call = StandStill.calls[-1]
    assert call["config"] is env.unwrapped.config
    assert call["robot_pos"] == (1, 1, 2) and call["human_pos"] == (1, 5, 2)
    # the same scene under ORCA: the humans walk
    orca = gym.make("CrowdNav/CircleCrossing-v0")
    orca_obs, _ = orca.reset(seed=0)
    np.testing.assert_array_equal(orca_obs["humans"][:, HUMAN.pos], start)
    orca_obs, *_ = orca.step(STOP)
    assert np.abs(orca_obs["humans"][:, HUMAN.pos] - start).max() > 0.1


def test_a_custom_model_gives_the_humans_velocities(models):
    env = gym.make("CrowdNav/CircleCrossing-v0", human_model="straight", randomize_attributes=True)
    env.reset(seed=1)
    w = env.unwrapped.world
    for _ in range(3):
        expected = straight_velocities(w.human_pos, w.human_goal, w.human_v_pref)
        np.testing.assert_allclose(w.human_next_vel, expected, atol=1e-12)
        pos = w.human_pos.copy()
        obs, *_ = env.step(STOP)
        np.testing.assert_allclose(w.human_pos, pos + expected * 0.25, atol=1e-12)
        np.testing.assert_allclose(obs["humans"][:, HUMAN.vel], expected[0], atol=1e-6)


def test_a_custom_model_drives_the_vector_env(models):
    venv = CrowdNavVectorEnv(num_envs=3, human_model="still", human_num=4)
    obs, _ = venv.reset(seed=0)
    start = obs["humans"][..., HUMAN.pos].copy()
    for _ in range(5):
        obs, *_ = venv.step(np.zeros(3, dtype=np.int64))
        np.testing.assert_array_equal(obs["humans"][..., HUMAN.pos], start)
    assert StandStill.calls[-1]["robot_pos"] == (3, 1, 2)


def test_a_custom_model_drives_the_humans_of_the_multi_robot_env(models):
    env = parallel_env(n_robots=2, human_num=3, robot_visible=True, human_model="still")
    env.reset(seed=0)
    start = env.world.human_pos.copy()
    call = StandStill.calls[-1]
    assert call["robot_pos"] == (1, 2, 2) and call["human_pos"] == (1, 3, 2)
    np.testing.assert_array_equal(call["robot_mask"], [[True, True]])
    for _ in range(6):
        if not env.agents:
            break
        env.step({a: STOP for a in env.agents})
        np.testing.assert_array_equal(env.world.human_pos, start)
    assert isinstance(env.world.human_model, StandStill)
    # a robot that has finished is no longer in the model's robot mask
    env.reset(seed=0)
    env.world.robot_pos[0] = env.world.robot_goal[0] - (0.0, 0.1)
    env.step({a: STOP for a in env.agents})
    assert env.agents == ["robot_1"]
    np.testing.assert_array_equal(StandStill.calls[-1]["robot_mask"], [[False, True]])


def test_the_world_checks_the_models_output(models):
    with pytest.raises(ValueError, match=r"human model 'wrong_shape' returned velocities of shape \(1, 1, 3\)"):
        gym.make("CrowdNav/CircleCrossing-v0", human_model="wrong_shape").reset(seed=0)


def test_padded_slots_get_zero_velocity_whatever_the_model_returns(models):
    class Ones(HumanModel):
        def velocities(self, config, robot_pos, robot_vel, robot_radius, robot_mask, human_pos, *args):
            return np.ones(human_pos.shape)

    register_human_model("ones", Ones)
    try:
        env = gym.make("CrowdNav/CircleCrossing-v0", human_model="ones", human_num=2, max_humans=4)
        env.reset(seed=0)
        v = env.unwrapped.world.human_next_vel[0]
        np.testing.assert_array_equal(v[:2], 1.0)
        np.testing.assert_array_equal(v[2:], 0.0)
    finally:
        HUMAN_MODELS.pop("ones")


# -- ORCA through the interface --------------------------------------------------------------
def _direct_orca(
    c, robot_pos, robot_vel, robot_radius, human_pos, human_vel, human_goal, human_radius, human_v_pref, human_mask
):
    """The humans' ORCA velocities from one kernel call (robot first, then the human slots)."""
    n, H = human_pos.shape[:2]
    pos = np.concatenate([robot_pos[:, None], human_pos], axis=1)
    vel = np.concatenate([robot_vel[:, None], human_vel], axis=1)
    pref = np.zeros_like(pos)
    pref[:, 1:] = preferred_velocities(human_pos, human_goal)
    margin = c.orca_radius_margin + c.human_safety_space
    radii = np.concatenate([robot_radius[:, None], human_radius], axis=1) + margin
    speeds = np.concatenate([np.zeros((n, 1)), np.where(human_mask, human_v_pref, 0.0)], axis=1)
    sees = np.zeros((n, H + 1, H + 1), dtype=bool)
    sees[:, 1:, 1:] = human_mask[:, None, :] & human_mask[:, :, None] & ~np.eye(H, dtype=bool)
    if c.robot_visible:
        sees[:, 1:, 0] = human_mask
    new = orca_velocities(
        pos,
        vel,
        pref,
        radii,
        speeds,
        time_horizon=c.orca_time_horizon,
        dt=c.time_step,
        neighbor_dist=c.orca_neighbor_dist,
        max_neighbors=c.orca_max_neighbors,
        sees=sees,
    )
    return np.where(human_mask[..., None], new[:, 1:], 0.0)


@pytest.mark.parametrize("visible", [False, True])
def test_orca_through_the_interface_is_the_kernel(visible):
    c = CrowdNavConfig(
        robot_visible=visible, randomize_attributes=True, human_num=6, max_humans=8, human_safety_space=0.05
    )
    B = 4
    world = CrowdWorld(c, B)
    world.reset_worlds(np.arange(B), [sample_humans(reference_rng("test", k), c) for k in range(B)])
    model = make_human_model("orca")
    rng = np.random.default_rng(0)
    for _ in range(15):
        w = world
        args = (
            w.robot_pos,
            w.robot_vel,
            w.robot_radius,
            w.human_pos,
            w.human_vel,
            w.human_goal,
            w.human_radius,
            w.human_v_pref,
            w.human_mask,
        )
        direct = _direct_orca(c, *args)
        through = model.velocities(
            c,
            w.robot_pos[:, None],
            w.robot_vel[:, None],
            w.robot_radius[:, None],
            np.ones((B, 1), dtype=bool),
            w.human_pos,
            w.human_vel,
            w.human_goal,
            w.human_radius,
            w.human_v_pref,
            w.human_mask,
        )
        np.testing.assert_array_equal(through, direct)
        np.testing.assert_array_equal(w.human_next_vel, direct)
        np.testing.assert_array_equal(
            human_orca_velocities(
                c,
                w.robot_pos[:, None],
                w.robot_vel[:, None],
                w.robot_radius[:, None],
                np.ones((B, 1), dtype=bool),
                w.human_pos,
                w.human_vel,
                w.human_goal,
                w.human_radius,
                w.human_v_pref,
                w.human_mask,
            ),
            direct,
        )
        world.step(rng.uniform(-0.7, 0.7, (B, 2)), world.robot_theta.copy())


def test_the_old_orca_import_path_is_the_same_kernel():
    import crowd_sim.orca

    assert crowd_sim.orca.orca_velocities is orca_velocities is crowd_sim.orca_velocities
