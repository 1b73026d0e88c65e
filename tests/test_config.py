"""CrowdNavConfig: the defaults of docs/settings.md and validation of every field (errors name the field)."""

from __future__ import annotations

import dataclasses
import math

import gymnasium as gym
import numpy as np
import pytest

import crowd_sim  # noqa: F401  (registers the CrowdNav ids)
from crowd_sim.config import CrowdNavConfig


# -- defaults -------------------------------------------------------------------------------
def test_world_defaults_match_spec():
    c = CrowdNavConfig()
    assert c.time_step == 0.25
    assert c.time_limit == 25.0
    assert c.timeout_time == 24.0  # the reference code's t >= time_limit - 1
    assert c.human_num == 5
    assert c.max_humans == 5
    assert c.human_radius == 0.3
    assert c.robot_radius == 0.3
    assert c.human_v_pref == 1.0
    assert c.robot_v_pref == 1.0
    assert c.circle_radius == 4.0
    assert c.square_width == 10.0
    assert c.scenario == "circle_crossing"
    assert c.kinematics == "holonomic"
    assert c.robot_visible is False
    assert c.randomize_attributes is False
    assert c.collision_check == "reference"
    assert c.lookahead == "true"


def test_reward_defaults_match_spec():
    c = CrowdNavConfig()
    assert c.success_reward == 1.0
    assert c.collision_penalty == -0.25
    assert c.discomfort_dist == 0.2
    assert c.discomfort_penalty_factor == 0.5


def test_orca_defaults_match_spec():
    c = CrowdNavConfig()
    assert c.orca_neighbor_dist == 10.0
    assert c.orca_max_neighbors == 10
    assert c.orca_time_horizon == 5.0
    assert c.orca_radius_margin == 0.01
    assert c.human_safety_space == 0.0


def test_action_grid_has_81_actions():
    c = CrowdNavConfig()
    assert c.speed_samples == 5
    assert c.rotation_samples == 16
    assert c.n_actions == 81
    assert CrowdNavConfig(kinematics="unicycle").n_actions == 81
    assert CrowdNavConfig(speed_samples=2, rotation_samples=3).n_actions == 7


def test_registered_ids_set_the_paper_discomfort_factor():
    # Table I (invisible): penalty off; Table II (visible): penalty on.
    inv = gym.make("CrowdNav/CircleCrossing-v0").unwrapped.config
    vis = gym.make("CrowdNav/CircleCrossingVisible-v0").unwrapped.config
    assert (inv.robot_visible, inv.discomfort_penalty_factor) == (False, 0.0)
    assert (vis.robot_visible, vis.discomfort_penalty_factor) == (True, 0.5)


def test_max_humans_defaults():
    assert CrowdNavConfig(human_num=3).max_humans == 3
    assert CrowdNavConfig(human_num=3, max_humans=7).max_humans == 7
    assert CrowdNavConfig(scenario="mixed").max_humans == 5
    assert CrowdNavConfig(scenario="mixed", human_num=2).max_humans == 5
    assert CrowdNavConfig(scenario="mixed", human_num=8).max_humans == 8


def test_config_is_frozen_and_replace_revalidates():
    c = CrowdNavConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.human_num = 3  # type: ignore[misc]
    c2 = c.replace(human_num=7)
    assert (c2.human_num, c2.max_humans) == (7, 7)
    assert c.human_num == 5
    with pytest.raises(ValueError, match="robot_radius"):
        c.replace(robot_radius=-0.1)


def test_numpy_scalars_are_accepted_and_normalised():
    c = CrowdNavConfig(human_num=np.int64(3), time_step=np.float32(0.5), robot_visible=np.bool_(True))
    assert type(c.human_num) is int and c.human_num == 3
    assert type(c.time_step) is float and c.time_step == 0.5
    assert c.robot_visible is True


# -- validation -----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "field",
    [
        "human_radius",
        "robot_radius",
        "human_v_pref",
        "robot_v_pref",
        "time_step",
        "time_limit",
        "circle_radius",
        "square_width",
        "orca_neighbor_dist",
        "orca_time_horizon",
    ],
)
@pytest.mark.parametrize("value", [-0.3, 0.0])
def test_non_positive_sizes_raise_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        CrowdNavConfig(**{field: value})


@pytest.mark.parametrize(
    "field", ["discomfort_dist", "discomfort_penalty_factor", "orca_radius_margin", "human_safety_space"]
)
def test_negative_margins_raise_naming_the_field(field):
    with pytest.raises(ValueError, match=field):
        CrowdNavConfig(**{field: -0.01})
    CrowdNavConfig(**{field: 0.0})  # zero is allowed


@pytest.mark.parametrize(
    "field",
    [
        "time_step",
        "time_limit",
        "human_radius",
        "robot_radius",
        "success_reward",
        "collision_penalty",
        "discomfort_dist",
        "discomfort_penalty_factor",
        "orca_time_horizon",
    ],
)
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_floats_raise_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        CrowdNavConfig(**{field: value})


def test_human_num_larger_than_max_humans_raises():
    with pytest.raises(ValueError, match="max_humans"):
        CrowdNavConfig(human_num=6, max_humans=5)
    with pytest.raises(ValueError, match="human_num"):
        CrowdNavConfig(human_num=-1)


def test_mixed_needs_five_slots():
    with pytest.raises(ValueError, match="max_humans"):
        CrowdNavConfig(scenario="mixed", max_humans=4)


@pytest.mark.parametrize(
    "field, value",
    [
        ("scenario", "doorway"),
        ("kinematics", "diff_drive"),
        ("action_type", "continuous"),
        ("lookahead", "perfect"),
        ("collision_check", "approx"),
        ("case_split", "validation"),
    ],
)
def test_unknown_choices_raise_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        CrowdNavConfig(**{field: value})


@pytest.mark.parametrize(
    "field, value",
    [
        ("human_num", 5.0),
        ("human_num", "5"),
        ("human_num", True),
        ("max_humans", 6.5),
        ("speed_samples", 5.0),
        ("orca_max_neighbors", None),
        ("time_step", "0.25"),
        ("human_radius", None),
        ("time_limit", True),
        ("robot_visible", 1),
        ("robot_visible", "yes"),
        ("randomize_attributes", 0),
        ("scenario", 3),
        ("kinematics", None),
        ("case_split", 1000),
    ],
)
def test_wrong_types_raise_type_error_naming_the_field(field, value):
    with pytest.raises(TypeError, match=field):
        CrowdNavConfig(**{field: value})


@pytest.mark.parametrize("field", ["speed_samples", "rotation_samples", "orca_max_neighbors"])
def test_counts_must_be_positive(field):
    with pytest.raises(ValueError, match=field):
        CrowdNavConfig(**{field: 0})


def test_time_limit_must_exceed_time_step():
    with pytest.raises(ValueError, match="time_limit"):
        CrowdNavConfig(time_limit=0.25, time_step=0.25)


def test_from_kwargs_rejects_unknown_field_by_name():
    with pytest.raises(TypeError, match="bogus"):
        CrowdNavConfig.from_kwargs(bogus=1)
    c = CrowdNavConfig.from_kwargs(human_num=2, robot_visible=True)
    assert (c.human_num, c.robot_visible) == (2, True)


def test_gym_make_rejects_unknown_kwarg_by_name():
    with pytest.raises(TypeError, match="bogus"):
        gym.make("CrowdNav/CircleCrossing-v0", bogus=1)


def test_gym_make_validates_values():
    with pytest.raises(ValueError, match="human_radius"):
        gym.make("CrowdNav/CircleCrossing-v0", human_radius=-0.3)
    with pytest.raises(ValueError, match="max_humans"):
        gym.make("CrowdNav/CircleCrossing-v0", human_num=8, max_humans=5)
    with pytest.raises(TypeError, match="human_num"):
        gym.make("CrowdNav/CircleCrossing-v0", human_num=2.5)


def test_gym_make_passes_config_fields():
    env = gym.make("CrowdNav/CircleCrossing-v0", human_num=3, max_humans=6, time_step=0.5)
    c = env.unwrapped.config
    assert (c.human_num, c.max_humans, c.time_step) == (3, 6, 0.5)
    assert env.observation_space["humans"].shape == (6, 5)
