"""Robot-centric joint states and local maps, checked against hand computations."""

import math

import numpy as np
import pytest
import torch as th

from sb3_crowd.state import (
    JOINT_STATE,
    JOINT_STATE_DIM,
    LOCAL_MAP_DIM,
    SELF_STATE,
    SELF_STATE_DIM,
    joint_state,
    local_maps,
    self_state,
)


def robot_row(px=0.0, py=0.0, vx=0.0, vy=0.0, r=0.3, gx=0.0, gy=4.0, v_pref=1.0, theta=math.pi / 2):
    return [px, py, vx, vy, r, gx, gy, v_pref, theta]


def test_joint_state_goal_along_x_axis():
    # Robot at (1, 1) with its goal at (1, 5): the robot-centric x axis is world +y.
    robot = th.tensor([robot_row(px=1.0, py=1.0, vx=0.5, vy=0.2, gx=1.0, gy=5.0)])
    humans = th.tensor([[[0.0, 3.0, 1.0, 0.0, 0.4]]])  # human at (0, 3) moving +x
    mask = th.ones(1, 1)
    s = joint_state(robot, humans, mask)[0, 0].numpy()
    assert s.shape == (JOINT_STATE_DIM,)
    d_g, v_pref, theta, r, vx, vy = s[:6]
    assert d_g == pytest.approx(4.0)
    assert v_pref == pytest.approx(1.0) and theta == 0.0 and r == pytest.approx(0.3)
    # robot velocity (0.5, 0.2) world -> (0.2, -0.5) in the frame whose x is world +y
    assert (vx, vy) == (pytest.approx(0.2), pytest.approx(-0.5))
    px, py, hvx, hvy, hr, dist, rsum = s[6:]
    # human offset (-1, 2) world -> (2, 1) robot-centric; velocity (1, 0) -> (0, -1)
    assert (px, py) == (pytest.approx(2.0), pytest.approx(1.0))
    assert (hvx, hvy) == (pytest.approx(0.0, abs=1e-6), pytest.approx(-1.0))
    assert hr == pytest.approx(0.4) and dist == pytest.approx(math.sqrt(5)) and rsum == pytest.approx(0.7)


def test_self_state_unicycle_heading_relative_to_goal():
    robot = th.tensor([robot_row(theta=math.pi / 2 + 0.3)])  # goal straight up (+y)
    assert self_state(robot, holonomic=False)[0, 2].item() == pytest.approx(0.3)
    assert self_state(robot, holonomic=True)[0, 2].item() == 0.0


def test_padded_humans_are_zero_rows():
    robot = th.tensor([robot_row()])
    humans = th.tensor([[[1.0, 1.0, 0.0, 0.0, 0.3], [9.0, 9.0, 1.0, 1.0, 0.3]]])
    mask = th.tensor([[1.0, 0.0]])
    s = joint_state(robot, humans, mask)
    assert th.all(s[0, 1] == 0) and th.any(s[0, 0] != 0)


def test_local_map_cells_and_velocities():
    # Human 0 at the origin moving +y: its frame's x axis is world +y.
    # Human 1 at world (0.3, 1.5) -> (1.5, -0.3) in that frame -> cell ix = floor(1.5 + 2) = 3, iy = 1.
    # Human 2 at world (-0.5, 0.5) -> (0.5, 0.5) -> ix = 2, iy = 2. Human 3 far away: no cell.
    humans = th.tensor(
        [
            [
                [0.0, 0.0, 0.0, 1.0, 0.3],
                [0.3, 1.5, 1.0, 0.0, 0.3],  # velocity world +x -> (0, -1) in human 0's frame
                [-0.5, 0.5, 0.0, 2.0, 0.3],  # velocity world +y -> (2, 0)
                [10.0, 10.0, 0.0, 0.0, 0.3],
            ]
        ]
    )
    mask = th.ones(1, 4)
    maps = local_maps(humans, mask)
    assert maps.shape == (1, 4, LOCAL_MAP_DIM)
    grid = maps[0, 0].reshape(16, 3).numpy()
    cell_1 = 4 * 1 + 3
    cell_2 = 4 * 2 + 2
    np.testing.assert_allclose(grid[cell_1], [1.0, 0.0, -1.0], atol=1e-6)
    np.testing.assert_allclose(grid[cell_2], [1.0, 2.0, 0.0], atol=1e-6)
    others = np.delete(grid, [cell_1, cell_2], axis=0)
    assert np.all(others == 0)


def test_local_map_mean_velocity_and_padding():
    # Two humans in the same cell of human 0 (standing still: frame = world axes).
    humans = th.tensor(
        [
            [
                [0.0, 0.0, 0.0, 0.0, 0.3],
                [0.5, 0.5, 1.0, 0.0, 0.3],
                [0.6, 0.6, 0.0, 1.0, 0.3],
                [0.4, 0.4, 5.0, 5.0, 0.3],  # padding: must not count
            ]
        ]
    )
    mask = th.tensor([[1.0, 1.0, 1.0, 0.0]])
    grid = local_maps(humans, mask)[0, 0].reshape(16, 3).numpy()
    cell = 4 * 2 + 2
    np.testing.assert_allclose(grid[cell], [1.0, 0.5, 0.5], atol=1e-6)
    assert th.all(local_maps(humans, mask)[0, 3] == 0)


def test_joint_state_layout_names_every_column():
    assert SELF_STATE.fields == ("d_g", "v_pref", "theta", "radius", "vx", "vy")
    assert JOINT_STATE.fields[JOINT_STATE.self] == SELF_STATE.fields
    assert (SELF_STATE_DIM, JOINT_STATE_DIM) == (len(SELF_STATE), len(JOINT_STATE)) == (6, 13)
    robot = th.tensor([robot_row(px=1.0, py=1.0, gx=1.0, gy=5.0)])
    humans = th.tensor([[[0.0, 3.0, 1.0, 0.0, 0.4]]])
    s = joint_state(robot, humans, th.ones(1, 1))[0, 0]
    named = {name: s[JOINT_STATE.index[name]].item() for name in JOINT_STATE}
    assert named["d_g"] == pytest.approx(4.0) and named["d_i"] == pytest.approx(math.sqrt(5))
    assert (named["px_i"], named["py_i"]) == (pytest.approx(2.0), pytest.approx(1.0))
    assert named["radius_i"] == pytest.approx(0.4) and named["radius_sum"] == pytest.approx(0.7)
    assert th.equal(s[JOINT_STATE.self], self_state(robot)[0])
