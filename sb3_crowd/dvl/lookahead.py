"""Compiled pieces of the value policies' one-step lookahead, for CPU float32 observations.

A decision evaluates 81 actions among a handful of humans: a few thousand numbers, spread over
dozens of small torch or numpy operations whose fixed cost per call, not their arithmetic, makes
up most of the lookahead's time next to the value network. The numba kernels here compute the
same numbers in one call each, with the same floating-point operations in the same order as the
functions they stand for, so their results are those functions' bit for bit
(tests/test_decision.py checks it on random states):

- :func:`holonomic_next_robot`: :meth:`~sb3_crowd.dvl.policies.ValuePolicy.next_robot` of a
  holonomic robot (the action's velocity, the position moved by velocity · dt);
- :func:`frame_parts` and :func:`joint_states`: :func:`sb3_crowd.state.self_state` and
  :func:`sb3_crowd.state.joint_state` of the ``[b·A]`` next states. The frame's angle, its cosine
  and sine and the square roots stay torch's (``atan2``, ``cos``, ``sin``, ``sqrt`` on arrays of
  the same layout as there), whose vectorised implementations round differently from numba's
  (the square root's too, by an ulp now and then);
- :func:`lookahead_rewards`: :func:`crowd_sim.world.step_reward` (float64) of every action, as
  :meth:`~sb3_crowd.dvl.policies.ValuePolicy._rewards` calls it, with the terminal flags.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from crowd_sim.fields import HUMAN, ROBOT
from crowd_sim.world import EVENT_COLLISION, EVENT_SUCCESS, _step_settings, step_event, swept_gap

_PX, _PY, _VX, _VY, _RADIUS = ROBOT.px, ROBOT.py, ROBOT.vx, ROBOT.vy, ROBOT.radius
_GX, _GY, _VPREF, _THETA = ROBOT.gx, ROBOT.gy, ROBOT.v_pref, ROBOT.theta
_HPX, _HPY, _HVX, _HVY, _HRADIUS = HUMAN.px, HUMAN.py, HUMAN.vx, HUMAN.vy, HUMAN.radius


@njit(cache=True, error_model="numpy")
def holonomic_next_robot(robot, vel, step, robot_next):
    """``robot_next[i, a]`` ``[b, A, 9]`` = robot i moved by action a: position + ``step[a]``
    (the velocity · dt, float32), velocity ``vel[a]``, every other field carried over."""
    n_a = vel.shape[0]
    for i in range(robot.shape[0]):
        for a in range(n_a):
            for k in range(robot.shape[1]):
                robot_next[i, a, k] = robot[i, k]
            robot_next[i, a, _PX] = robot[i, _PX] + step[a, 0]
            robot_next[i, a, _PY] = robot[i, _PY] + step[a, 1]
            robot_next[i, a, _VX] = vel[a, 0]
            robot_next[i, a, _VY] = vel[a, 1]


@njit(cache=True, error_model="numpy")
def frame_parts(robot, humans, dx, dy, goal_sq, dist_sq):
    """What the robot-centric frames of next robots ``robot`` ``[b·A, 9]`` among the humans
    ``[b, H, 5]`` need from torch: ``dx``, ``dy`` ``[b·A, 1]`` (goal minus position: the angle's
    arguments) and the squared distances to the goal ``goal_sq`` ``[b·A, 1]`` and to each human
    ``dist_sq`` ``[b·A, H]`` (the square roots' arguments)."""
    b, h = humans.shape[0], humans.shape[1]
    n_a = robot.shape[0] // b
    for i in range(b):
        for a in range(n_a):
            n = i * n_a + a
            ex = robot[n, _GX] - robot[n, _PX]
            ey = robot[n, _GY] - robot[n, _PY]
            dx[n, 0], dy[n, 0] = ex, ey
            goal_sq[n, 0] = ex * ex + ey * ey
            for j in range(h):
                rel_x = humans[i, j, _HPX] - robot[n, _PX]
                rel_y = humans[i, j, _HPY] - robot[n, _PY]
                dist_sq[n, j] = rel_x * rel_x + rel_y * rel_y


@njit(cache=True, error_model="numpy")
def joint_states(robot, rot, cos, sin, d_g, dist, humans, mask, holonomic, state, s):
    """Self states ``s`` ``[b·A, 6]`` and joint states ``state`` ``[b·A, H, 13]`` (masked) of the
    next robots ``robot`` ``[b·A, 9]`` among the humans ``[b, H, 5]`` (``mask`` ``[b, H]``), from
    the frame's angle ``rot``, its ``cos``, ``sin`` and the goal distance ``d_g`` ``[b·A, 1]``
    and the distances to the humans ``dist`` ``[b·A, H]``."""
    b, h = humans.shape[0], humans.shape[1]
    n_a = robot.shape[0] // b
    zero = np.float32(0.0)
    for i in range(b):
        for a in range(n_a):
            n = i * n_a + a
            c, sn = cos[n, 0], sin[n, 0]
            vx, vy = robot[n, _VX], robot[n, _VY]
            radius = robot[n, _RADIUS]
            s[n, 0] = d_g[n, 0]
            s[n, 1] = robot[n, _VPREF]
            s[n, 2] = zero if holonomic else robot[n, _THETA] - rot[n, 0]
            s[n, 3] = radius
            s[n, 4] = vx * c + vy * sn
            s[n, 5] = vy * c - vx * sn
            px, py = robot[n, _PX], robot[n, _PY]
            for j in range(h):
                m = mask[i, j]
                for k in range(6):
                    state[n, j, k] = s[n, k] * m
                rel_x = humans[i, j, _HPX] - px
                rel_y = humans[i, j, _HPY] - py
                hvx, hvy = humans[i, j, _HVX], humans[i, j, _HVY]
                hr = humans[i, j, _HRADIUS]
                state[n, j, 6] = (rel_x * c + rel_y * sn) * m
                state[n, j, 7] = (rel_y * c - rel_x * sn) * m
                state[n, j, 8] = (hvx * c + hvy * sn) * m
                state[n, j, 9] = (hvy * c - hvx * sn) * m
                state[n, j, 10] = hr * m
                state[n, j, 11] = dist[n, j] * m
                state[n, j, 12] = (hr + radius) * m


@njit(cache=True, error_model="numpy")
def lookahead_rewards(prm, robot, robot_next, humans, check, mask, reward, terminal):
    """R(s, a) ``reward`` ``[b, A]`` (float64) and ``terminal`` (collision or success) of robots
    ``robot`` ``[b, 9]`` taking each action (``robot_next`` ``[b, A, 9]`` holds its velocity)
    among the humans ``[b, H, 5]`` (present where ``mask`` > 0.5), whose collision-check velocities
    are ``check``'s ``[b, H, 5]``, with the simulator's rule (``crowd_sim.world.swept_gap`` and
    ``step_event``) and settings (:func:`reward_settings`); the lookahead's time is 0."""
    dt, timeout = prm[0], prm[1]  # crowd_sim.world's _P_DT, _P_TIMEOUT
    n_a = robot_next.shape[1]
    for i in range(robot.shape[0]):
        rx, ry = np.float64(robot[i, _PX]), np.float64(robot[i, _PY])
        gx, gy = np.float64(robot[i, _GX]), np.float64(robot[i, _GY])
        rr = np.float64(robot[i, _RADIUS])
        for a in range(n_a):
            vx, vy = np.float64(robot_next[i, a, _VX]), np.float64(robot_next[i, a, _VY])
            dmin = np.inf
            for j in range(humans.shape[1]):
                if not mask[i, j] > 0.5:
                    continue
                gap = swept_gap(
                    np.float64(humans[i, j, _HPX]) - rx,
                    np.float64(humans[i, j, _HPY]) - ry,
                    (np.float64(check[i, j, _HVX]) - vx) * dt,
                    (np.float64(check[i, j, _HVY]) - vy) * dt,
                )
                d = gap - np.float64(humans[i, j, _HRADIUS]) - rr
                if d < dmin or d != d:
                    dmin = d
            ex = rx + vx * dt - gx
            ey = ry + vy * dt - gy
            goal_dist = np.sqrt(ex * ex + ey * ey)
            event, r = step_event(0.0 >= timeout, dmin, goal_dist, rr, prm)
            reward[i, a] = r
            terminal[i, a] = event == EVENT_COLLISION or event == EVENT_SUCCESS


def reward_settings(config) -> np.ndarray:
    """:func:`lookahead_rewards`'s ``prm`` of a :class:`~crowd_sim.config.CrowdNavConfig`: the
    world's own step settings, so the lookahead's reward has the simulator's settings and rule."""
    return _step_settings(config)
