"""The social-force human model (crowd_sim.humans.social_force): differential tests against PySocialForce.

The oracle is PySocialForce 1.1.2 itself (``pysocialforce.Simulator``, the ``test`` extra): each
random scene is built as a Simulator from the same state (x, y, v_x, v_y, g_x, g_y), with a config
file written by :meth:`SocialForceParams.pysocialforce_config` (time step, parameters, group forces
off), the obstacle polygons' edges as its line obstacles and our max speeds in ``peds.max_speeds``
(the library otherwise derives them from the initial speeds), stepped once, and its new velocities
compared with :func:`social_force_velocities` of the same scene.

Agreement: at least 99.9 % of the agents must be within 1e-6 m/s. In these sweeps every agent
agrees, the worst by about 2e-15 m/s: both sides evaluate the same float64 expressions and take
vector norms with the same BLAS ``dnrm2`` (through numba), and only the order of numpy's sums
differs. The norms must be the same ones: with ``sqrt(x*x + y*y)`` instead, 0.2 % of the agents
disagreed by up to 0.6 m/s, all agents at rest next to other agents at rest, where the social
force's angle theta is 0 up to rounding and the sign of that rounding turns the angular force on
in one direction or the other. What could still disagree is an agent whose distance to its goal
or to an obstacle point lies within rounding of a threshold it is compared with (goal threshold,
stop distance, obstacle range); a disagreement that is not such a tie (:func:`at_a_threshold`)
fails the sweep. Inputs where the library returns NaN (two agents at one position with one
velocity) are left out of the sweeps and tested on their own.
"""

from __future__ import annotations

import logging
import os
import pickle
import tempfile
import warnings

import gymnasium as gym
import numpy as np
import pytest

import crowd_sim  # noqa: F401  (registers the CrowdNav/ ids)
from crowd_sim.config import CrowdNavConfig
from crowd_sim.env import CrowdNavVectorEnv
from crowd_sim.fields import HUMAN
from crowd_sim.humans import available_human_models, human_model_class, make_human_model
from crowd_sim.humans.orca import ORCAHumans, human_orca_velocities
from crowd_sim.humans.social_force import (
    SocialForceHumans,
    SocialForceParams,
    human_social_force_velocities,
    obstacle_points,
)
from crowd_sim.multi_agent import parallel_env
from crowd_sim.scenarios import reference_rng, sample_humans
from crowd_sim.social_force import social_force_velocities
from crowd_sim.world import CrowdWorld

TOL = 1e-6  # m/s
SHARE = 0.999  # of the agents, at least, within TOL
STOP = 0
DTS = (0.1, 0.25, 0.4, 1.0)


# --------------------------------------------------------------------------
# the oracle
# --------------------------------------------------------------------------
def _import_pysocialforce():
    """Import pysocialforce without its side effects: on import it opens ``file.log`` in the current
    directory and sets the root logger to DEBUG with a console handler."""
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    cwd = os.getcwd()
    import matplotlib  # noqa: F401  (imported here, it would log at DEBUG level during the import)

    with tempfile.TemporaryDirectory() as tmp:
        os.chdir(tmp)
        try:
            psf = pytest.importorskip("pysocialforce")
        finally:
            os.chdir(cwd)
            for h in list(root.handlers):
                if h not in handlers:
                    root.removeHandler(h)
                    h.close()
            root.setLevel(level)
    assert psf.__version__ == "1.1.2", f"the oracle is PySocialForce 1.1.2, found {psf.__version__}"
    return psf


class Oracle:
    """One PySocialForce step of a scene (config files cached per parameter set and time step)."""

    def __init__(self, folder):
        self.psf = _import_pysocialforce()
        import toml

        self.toml = toml
        self.folder = folder
        self.files = {}

    def config_file(self, params, dt):
        key = (params, dt)
        if key not in self.files:
            path = os.path.join(self.folder, f"config_{len(self.files)}.toml")
            with open(path, "w") as f:
                self.toml.dump(params.pysocialforce_config(dt), f)
            self.files[key] = path
        return self.files[key]

    def step(self, pos, vel, goal, max_speeds, dt, obstacles=None, params=None, max_speeds_from_library=False):
        params = SocialForceParams() if params is None else params
        state = np.concatenate([pos, vel, goal], axis=1)
        lines = None
        if obstacles:
            lines = [(p[0], q[0], p[1], q[1]) for p, q in edges(obstacles)]
        sim = self.psf.Simulator(state, obstacles=lines, config_file=self.config_file(params, dt))
        if not max_speeds_from_library:
            sim.peds.max_speeds = np.array(max_speeds, dtype=np.float64)
        with np.errstate(all="ignore"):  # the library divides by zero speeds, then masks them
            sim.step()
        return sim.peds.state[:, 2:4].copy()


def edges(obstacles):
    """The (start, end) edges of a list of polygons (two vertices: one segment)."""
    out = []
    for v in obstacles:
        k = len(v)
        out += [(v[0], v[1])] if k == 2 else [(v[j], v[(j + 1) % k]) for j in range(k)]
    return out


@pytest.fixture(scope="module")
def oracle(tmp_path_factory):
    return Oracle(str(tmp_path_factory.mktemp("pysocialforce")))


# --------------------------------------------------------------------------
# random scenes
# --------------------------------------------------------------------------
def random_scene(rng, n=None):
    """Positions, velocities, goals, max speeds of a random scene of ``n`` (1-12) agents: sparse to
    dense, some agents at rest, some near their goal (within the goal threshold or stop distance),
    some with max speed 0."""
    if n is None:
        n = int(rng.integers(1, 13))
    half = rng.uniform(0.3, 5.0)
    pos = rng.uniform(-half, half, (n, 2))
    vel = rng.uniform(-1.5, 1.5, (n, 2)) * (rng.random((n, 1)) > 0.15)
    goal = pos + rng.uniform(-8.0, 8.0, (n, 2))
    near = rng.random(n) < 0.15
    goal[near] = pos[near] + rng.uniform(-0.6, 0.6, (near.sum(), 2))
    max_speeds = rng.uniform(0.0, 2.0, n) * (rng.random(n) > 0.05)
    return pos, vel, goal, max_speeds


def random_polygon(rng, centre, size, min_edge):
    """A random polygon (3-7 vertices, counter-clockwise) around ``centre``, or a wall segment; every
    edge is at least ``min_edge`` long (PySocialForce cannot take an edge that has no sample point)."""
    while True:
        if rng.random() < 0.2:
            v = centre + rng.uniform(-size, size, (2, 2))
        else:
            k = int(rng.integers(3, 8))
            angles = np.sort(rng.uniform(0.0, 2 * np.pi, k))
            r = rng.uniform(0.5, 1.0, k) * size
            v = centre + np.stack([r * np.cos(angles), r * np.sin(angles)], -1)
        if all(np.linalg.norm(q - p) >= min_edge for p, q in edges([v])):
            return v


def random_obstacles(rng, pos, resolution):
    centre = pos.mean(0)
    spread = np.ptp(pos, axis=0).max() / 2 + 1.0
    min_edge = 1.5 / resolution  # at least one sample point
    return [
        random_polygon(rng, centre + rng.uniform(-spread, spread, 2), rng.uniform(2 * min_edge, 2.0), min_edge)
        for _ in range(int(rng.integers(1, 4)))
    ]


def random_params(rng):
    """Parameters around PySocialForce's defaults (never 0: the library reads 0 as its default)."""
    d = SocialForceParams()
    return SocialForceParams(
        desired_factor=d.desired_factor * rng.uniform(0.5, 2.0),
        relaxation_time=d.relaxation_time * rng.uniform(0.5, 2.0),
        goal_threshold=d.goal_threshold * rng.uniform(0.5, 2.0),
        social_factor=d.social_factor * rng.uniform(0.2, 2.0),
        lambda_importance=d.lambda_importance * rng.uniform(0.5, 2.0),
        gamma=d.gamma * rng.uniform(0.5, 2.0),
        n=float(rng.choice([1.0, 2.0, 2.5])),
        n_prime=float(rng.choice([2.0, 3.0, 3.5])),
        obstacle_factor=d.obstacle_factor * rng.uniform(0.2, 2.0),
        obstacle_sigma=d.obstacle_sigma * rng.uniform(0.5, 2.0),
        obstacle_threshold=d.obstacle_threshold * rng.uniform(0.3, 1.5),
        agent_radius=d.agent_radius * rng.uniform(0.5, 1.5),
        resolution=float(rng.choice([5.0, 10.0, 20.0])),
    )


def at_a_threshold(pos, goal, obstacles, params, eps=1e-9):
    """Agents whose distance to the goal, or to an obstacle sample point, is within ``eps`` of a
    threshold the step compares it with."""
    d = np.linalg.norm(goal - pos, axis=-1)
    tie = (np.abs(d - params.goal_threshold) < eps) | (np.abs(d - params.stop_distance) < eps)
    pts = obstacle_points(obstacles, params.resolution)
    if len(pts):
        s = np.linalg.norm(pos[:, None] - pts[None], axis=-1) - params.agent_radius
        tie |= (np.abs(s - (params.obstacle_threshold + params.agent_radius)) < eps).any(-1)
    return tie


def sweep(oracle, seed, scenes, with_obstacles, vary_params=False):
    """Worst error, share of agents within TOL and the unexplained disagreements over ``scenes``."""
    rng = np.random.default_rng(seed)
    errors, unexplained = [], []
    params = SocialForceParams()
    for s in range(scenes):
        if vary_params and s % 25 == 0:
            params = random_params(rng)
        pos, vel, goal, ms = random_scene(rng)
        obstacles = random_obstacles(rng, pos, params.resolution) if with_obstacles else None
        dt = float(rng.choice(DTS))
        theirs = oracle.step(pos, vel, goal, ms, dt, obstacles, params)
        ours = social_force_velocities(pos, vel, goal, ms, dt=dt, obstacles=obstacles, params=params)
        assert ours.shape == theirs.shape and np.isfinite(ours).all()
        err = np.abs(ours - theirs).max(-1)
        bad = err > TOL
        if bad.any() and not at_a_threshold(pos, goal, obstacles, params)[bad].all():
            unexplained.append((s, np.flatnonzero(bad), err[bad]))
        errors.append(err)
    errors = np.concatenate(errors)
    return errors.max(), float(np.mean(errors <= TOL)), errors.size, unexplained


# --------------------------------------------------------------------------
# differential tests against PySocialForce
# --------------------------------------------------------------------------
def test_matches_pysocialforce_random_crowds(oracle):
    worst, share, agents, unexplained = sweep(oracle, seed=0, scenes=1500, with_obstacles=False)
    assert agents > 8_000
    assert share >= SHARE, f"only {share:.5f} of {agents} agents within {TOL} m/s (worst {worst:.3g})"
    assert not unexplained, f"disagreements that are no threshold tie: {unexplained[:5]}"


def test_matches_pysocialforce_with_obstacles(oracle):
    worst, share, agents, unexplained = sweep(oracle, seed=1, scenes=800, with_obstacles=True)
    assert share >= SHARE, f"only {share:.5f} of {agents} agents within {TOL} m/s (worst {worst:.3g})"
    assert not unexplained, f"disagreements that are no threshold tie: {unexplained[:5]}"


def test_matches_pysocialforce_with_other_parameters(oracle):
    worst, share, agents, unexplained = sweep(oracle, seed=2, scenes=500, with_obstacles=True, vary_params=True)
    assert share >= SHARE, f"only {share:.5f} of {agents} agents within {TOL} m/s (worst {worst:.3g})"
    assert not unexplained, f"disagreements that are no threshold tie: {unexplained[:5]}"


def test_matches_pysocialforce_from_rest(oracle):
    """Crowds at rest, as every human is after a reset: the case where the norms' rounding decides."""
    rng = np.random.default_rng(9)
    for _ in range(300):
        pos, _, goal, ms = random_scene(rng, n=int(rng.integers(2, 11)))
        vel = np.zeros_like(pos)
        theirs = oracle.step(pos, vel, goal, ms, 0.25)
        np.testing.assert_allclose(social_force_velocities(pos, vel, goal, ms, dt=0.25), theirs, rtol=0, atol=TOL)


@pytest.mark.slow
@pytest.mark.parametrize("with_obstacles,vary_params", [(False, False), (True, False), (True, True)])
def test_matches_pysocialforce_large_sweep(oracle, with_obstacles, vary_params):
    worst, share, agents, unexplained = sweep(
        oracle,
        seed=10 + 2 * with_obstacles + vary_params,
        scenes=20_000,
        with_obstacles=with_obstacles,
        vary_params=vary_params,
    )
    assert share >= SHARE, f"only {share:.5f} of {agents} agents within {TOL} m/s (worst {worst:.3g})"
    assert not unexplained, f"disagreements that are no threshold tie: {unexplained[:5]}"


def test_the_obstacle_force_acts(oracle):
    """A pedestrian walking along a wall is pushed away from it, by the library and by us alike."""
    wall = [np.array([[-5.0, 0.0], [5.0, 0.0]])]
    pos, vel, goal = np.array([[0.0, 0.5]]), np.array([[1.0, 0.0]]), np.array([[8.0, 0.5]])
    free = social_force_velocities(pos, vel, goal, [1.3], dt=0.25)
    pushed = social_force_velocities(pos, vel, goal, [1.3], dt=0.25, obstacles=wall)
    assert pushed[0, 1] > free[0, 1] + 0.1
    np.testing.assert_allclose(pushed, oracle.step(pos, vel, goal, [1.3], 0.25, wall), atol=1e-12)


def test_the_library_own_max_speeds(oracle):
    """With ``max_speeds = 1.3 |v|`` (the library's rule, from the state it is built with) an
    unmodified Simulator agrees."""
    rng = np.random.default_rng(3)
    for _ in range(100):
        pos, vel, goal, _ = random_scene(rng)
        ms = 1.3 * np.linalg.norm(vel, axis=-1)
        theirs = oracle.step(pos, vel, goal, None, 0.4, max_speeds_from_library=True)
        np.testing.assert_allclose(social_force_velocities(pos, vel, goal, ms, dt=0.4), theirs, atol=TOL)


def test_sees_is_the_library_on_the_subscene(oracle):
    """Agent ``a`` with a pair mask moves as the library moves it among the agents it sees."""
    rng = np.random.default_rng(4)
    for _ in range(60):
        pos, vel, goal, ms = random_scene(rng, n=int(rng.integers(2, 9)))
        n = len(pos)
        sees = rng.random((n, n)) < 0.6
        ours = social_force_velocities(pos, vel, goal, ms, dt=0.25, sees=sees)
        for a in range(n):
            sub = [a] + [b for b in range(n) if b != a and sees[a, b]]
            theirs = oracle.step(pos[sub], vel[sub], goal[sub], ms[sub], 0.25)
            np.testing.assert_allclose(ours[a], theirs[0], atol=TOL)
        # an agent mask hides agents from everyone: the same as its pair mask
        mask = rng.random(n) < 0.5
        np.testing.assert_array_equal(
            social_force_velocities(pos, vel, goal, ms, dt=0.25, sees=mask),
            social_force_velocities(pos, vel, goal, ms, dt=0.25, sees=np.broadcast_to(mask, (n, n))),
        )


def test_degenerate_pairs_are_finite(oracle):
    """Two agents at one position with one velocity: NaN in the library, no mutual force here."""
    pos = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]])
    vel = np.array([[0.5, 0.0], [0.5, 0.0], [0.0, 0.0]])
    goal = np.array([[5.0, 0.0], [5.0, 1.0], [-5.0, 0.0]])
    ms = np.ones(3)
    theirs = oracle.step(pos, vel, goal, ms, 0.25)
    assert np.isnan(theirs[:2]).all()
    ours = social_force_velocities(pos, vel, goal, ms, dt=0.25)
    assert np.isfinite(ours).all()
    # each of the pair moves as if the other one were not there
    for a in (0, 1):
        alone = social_force_velocities(pos[[a, 2]], vel[[a, 2]], goal[[a, 2]], ms[[a, 2]], dt=0.25)
        np.testing.assert_allclose(ours[a], alone[0], atol=1e-12)
    np.testing.assert_allclose(ours[2], theirs[2], atol=TOL)


# --------------------------------------------------------------------------
# the kernel's properties
# --------------------------------------------------------------------------
def test_batches_equal_per_world_calls_and_broadcast():
    rng = np.random.default_rng(5)
    W, n = 6, 5
    scenes = [random_scene(rng, n) for _ in range(W)]
    pos, vel, goal, ms = (np.stack(x) for x in zip(*scenes))
    sees = rng.random((W, n, n)) < 0.7
    wall = [np.array([[-3.0, -3.0], [3.0, -3.0], [3.0, 3.0], [-3.0, 3.0]])]
    batched = social_force_velocities(pos, vel, goal, ms, dt=0.25, sees=sees, obstacles=wall)
    for w in range(W):
        single = social_force_velocities(pos[w], vel[w], goal[w], ms[w], dt=0.25, sees=sees[w], obstacles=wall)
        np.testing.assert_array_equal(batched[w], single)
    # two batch dimensions and a shared max speed / mask
    grid = social_force_velocities(
        pos.reshape(2, 3, n, 2), vel.reshape(2, 3, n, 2), goal.reshape(2, 3, n, 2), ms[0], dt=0.25
    )
    assert grid.shape == (2, 3, n, 2)
    np.testing.assert_array_equal(grid.reshape(W, n, 2), social_force_velocities(pos, vel, goal, ms[0], dt=0.25))


def test_single_compiled_signature():
    """Batch shapes, broadcasting, masks, obstacles and read-only inputs share one compilation."""
    from crowd_sim.humans.social_force import _social_force_kernel

    rng = np.random.default_rng(8)
    for batch in [(), (3,), (2, 2)]:
        pos = rng.random(batch + (4, 2))
        frozen = np.broadcast_to(pos, pos.shape)
        social_force_velocities(pos, pos, pos + 1, np.ones(4), dt=0.25)
        social_force_velocities(frozen, pos, pos + 1, np.ones(batch + (4,)), dt=0.25, sees=np.ones(4, bool))
        social_force_velocities(
            pos, frozen, [[1.0, 1.0]] * 4, [1] * 4, dt=1, sees=np.ones(batch + (4, 4), bool), obstacles=[np.eye(2)]
        )
    assert len(_social_force_kernel.signatures) == 1


def test_speed_cap_goal_stop_and_empty_inputs():
    rng = np.random.default_rng(6)
    pos, vel, goal, ms = random_scene(rng, n=12)
    v = social_force_velocities(pos, vel, goal, ms, dt=1.0)
    assert (np.linalg.norm(v, axis=-1) <= ms * (1 + 1e-12)).all()
    at_goal = np.linalg.norm(goal - pos, axis=-1) < 0.5
    np.testing.assert_array_equal(v[at_goal], 0.0)
    # a lone agent from rest: dt / relaxation_time of the way to its desired velocity
    one = social_force_velocities([[0.0, 0.0]], [[0.0, 0.0]], [[3.0, 4.0]], [1.0], dt=0.25)
    np.testing.assert_allclose(one, [[0.3, 0.4]], atol=1e-15)
    assert social_force_velocities(
        np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), dt=0.25
    ).shape == (0, 2)
    assert social_force_velocities(
        np.zeros((3, 0, 2)), np.zeros((3, 0, 2)), np.zeros((3, 0, 2)), np.zeros((3, 0)), dt=0.25
    ).shape == (3, 0, 2)


def test_obstacle_points_are_the_library_samples(oracle):
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    wall = np.array([[2.0, 0.0], [2.0, 0.55]])
    pts = obstacle_points([square, wall])
    env = oracle.psf.scene.EnvState([(p[0], q[0], p[1], q[1]) for p, q in edges([square, wall])], 10)
    np.testing.assert_array_equal(pts, np.vstack(env.obstacles))
    assert len(pts) == 4 * 10 + 5
    assert obstacle_points(None).shape == obstacle_points([]).shape == (0, 2)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(positions=np.zeros((3, 3))), r"positions must have shape \[\.\.\., n, 2\]"),
        (dict(velocities=np.zeros((2, 2))), r"velocities must have shape \[\.\.\., 3, 2\]"),
        (dict(goals=np.zeros((3,))), r"goals must have shape"),
        (dict(max_speeds=np.ones(2)), r"max_speeds must have shape \[\.\.\., 3\]"),
        (dict(max_speeds=-np.ones(3)), r"max_speeds must be >= 0"),
        (dict(velocities=np.full((3, 2), np.nan)), r"velocities must be finite"),
        (dict(dt=0.0), r"dt must be a finite number > 0"),
        (dict(dt="0.25"), r"dt must be a number"),
        (dict(sees=np.ones((3, 2), dtype=bool)), r"sees must have shape \[\.\.\., 3, 3\] or \[\.\.\., 3\]"),
        (dict(sees=np.ones(3)), r"sees must be a bool array"),
        (dict(radii=np.ones(4)), r"radii must have shape"),
        (dict(obstacles=[np.zeros((1, 2))]), r"obstacles\[0\] must be an array \[k, 2\] of k >= 2 vertices"),
        (dict(obstacles=np.zeros((4, 2))), r"obstacles must be a list of polygons"),
        (dict(params=dict(gamma=-1.0)), r"params.gamma must be >= 0"),
        (dict(params=dict(relaxation_time=0)), r"params.relaxation_time must be > 0"),
        (dict(params=dict(gama=1.0)), r"params has unknown key\(s\) \['gama'\]"),
        (dict(params=3), r"params must be None, a dict or a SocialForceParams"),
        (dict(positions=np.zeros((2, 3, 2)), velocities=np.zeros((4, 3, 2))), r"leading \(batch\) dimensions"),
    ],
)
def test_bad_input_is_one_clear_error(kwargs, match):
    args = dict(
        positions=np.zeros((3, 2)), velocities=np.zeros((3, 2)), goals=np.ones((3, 2)), max_speeds=np.ones(3), dt=0.25
    )
    args.update(kwargs)
    with pytest.raises((ValueError, TypeError), match=match) as info:
        social_force_velocities(
            args.pop("positions"), args.pop("velocities"), args.pop("goals"), args.pop("max_speeds"), **args
        )
    assert "\n" not in str(info.value)


# --------------------------------------------------------------------------
# the human model and the environments
# --------------------------------------------------------------------------
def _world(config, B=4, seed_offset=0):
    world = CrowdWorld(config, B)
    world.reset_worlds(np.arange(B), [sample_humans(reference_rng("test", seed_offset + k), config) for k in range(B)])
    return world


def test_registered_and_valid_in_the_config():
    assert "social_force" in available_human_models()
    assert human_model_class("social_force") is SocialForceHumans
    assert CrowdNavConfig(human_model="social_force").human_model == "social_force"
    model = make_human_model("social_force")
    assert pickle.loads(pickle.dumps(model)).params == model.params == SocialForceParams()


@pytest.mark.parametrize("visible", [False, True])
def test_the_model_is_the_kernel_on_robots_and_humans(visible):
    """The robot is agent 0, seen only when visible; absent slots neither move nor exert force."""
    c = CrowdNavConfig(
        robot_visible=visible, randomize_attributes=True, human_num=5, max_humans=7, human_model="social_force"
    )
    w = _world(c)
    rng = np.random.default_rng(7)
    model = make_human_model("social_force")
    for _ in range(10):
        B, H = w.human_mask.shape
        args = (w.robot_pos[:, None], w.robot_vel[:, None], w.robot_radius[:, None], np.ones((B, 1), dtype=bool))
        humans = (w.human_pos, w.human_vel, w.human_goal, w.human_radius, w.human_v_pref, w.human_mask)
        got = model.velocities(c, *args, *humans)
        np.testing.assert_array_equal(w.human_next_vel, got)
        for b in range(B):
            k = int(w.human_mask[b].sum())  # the present humans are the first k slots
            agents = ([w.robot_pos[b]] if visible else []) + list(w.human_pos[b, :k])
            agent_vel = ([w.robot_vel[b]] if visible else []) + list(w.human_vel[b, :k])
            goals = ([w.robot_pos[b]] if visible else []) + list(w.human_goal[b, :k])
            ms = ([0.0] if visible else []) + list(w.human_v_pref[b, :k])
            direct = social_force_velocities(
                np.array(agents), np.array(agent_vel), np.array(goals), np.array(ms), dt=c.time_step
            )
            np.testing.assert_allclose(got[b, :k], direct[int(visible) :], atol=1e-12)
            np.testing.assert_array_equal(got[b, k:], 0.0)
        # garbage in the absent slots changes nothing
        pos = w.human_pos.copy()
        pos[~w.human_mask] = rng.uniform(-1, 1, (int((~w.human_mask).sum()), 2))
        np.testing.assert_array_equal(
            human_social_force_velocities(c, *args, pos, *humans[1:]),
            got,
        )
        w.step(rng.uniform(-0.7, 0.7, (B, 2)), w.robot_theta.copy())


def test_humans_react_to_the_robot_only_when_it_is_visible():
    """A robot standing in a human's path: the invisible robot does not change the human's velocity."""
    kw = dict(human_num=1, human_model="social_force")
    vel = {}
    for visible in (False, True):
        c = CrowdNavConfig(robot_visible=visible, **kw)
        model = make_human_model("social_force")
        robot = (np.array([[[0.0, 0.0]]]), np.zeros((1, 1, 2)), np.full((1, 1), 0.3), np.ones((1, 1), dtype=bool))
        human = (
            np.array([[[0.0, -1.0]]]),
            np.array([[[0.0, 1.0]]]),
            np.array([[[0.0, 4.0]]]),
            np.full((1, 1), 0.3),
            np.ones((1, 1)),
            np.ones((1, 1), dtype=bool),
        )
        vel[visible] = model.velocities(c, *robot, *human)
        absent = model.velocities(c, robot[0], robot[1], robot[2], np.zeros((1, 1), dtype=bool), *human)
        np.testing.assert_array_equal(absent, vel[False])  # an absent robot is never seen
    assert np.abs(vel[True] - vel[False]).max() > 0.05


@pytest.mark.parametrize("env_id", ["CrowdNav/CircleCrossing-v0", "CrowdNav/SquareCrossingVisible-v0"])
def test_gymnasium_env_checker(env_id):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id, human_model="social_force")
    assert isinstance(env.unwrapped.world.human_model, SocialForceHumans)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=True)


def _rollout(env, seed, steps=30):
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [obs]
    for _ in range(steps):
        obs, _, term, trunc, _ = env.step(env.action_space.sample())
        out.append(obs)
        if term or trunc:
            break
    return out


def test_the_env_is_deterministic_for_a_seed():
    runs = [
        _rollout(gym.make("CrowdNav/CircleCrossingVisible-v0", human_model="social_force"), seed=3) for _ in range(2)
    ]
    assert len(runs[0]) == len(runs[1]) > 5
    for a, b in zip(*runs):
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    orca = _rollout(gym.make("CrowdNav/CircleCrossingVisible-v0"), seed=3)
    np.testing.assert_array_equal(orca[0]["humans"], runs[0][0]["humans"])  # the same scene...
    assert np.abs(orca[3]["humans"][:, HUMAN.vel] - runs[0][3]["humans"][:, HUMAN.vel]).max() > 1e-3  # ...other humans


@pytest.mark.parametrize("scenario", ["circle_crossing", "square_crossing"])
def test_the_humans_reach_their_goals(scenario):
    """Without obstacles (and an invisible robot), every human arrives within the stop distance of its
    goal and stands there."""
    c = CrowdNavConfig(scenario=scenario, human_model="social_force", human_num=5, randomize_attributes=True)
    B = 16
    w = _world(c, B, seed_offset=100)
    closest = np.full(w.human_mask.shape, np.inf)
    for _ in range(int(c.time_limit / c.time_step) * 2):
        w.step(np.zeros((B, 2)), w.robot_theta.copy())
        closest = np.minimum(closest, np.linalg.norm(w.human_goal - w.human_pos, axis=-1))
    m = w.human_mask
    dist = np.linalg.norm(w.human_goal - w.human_pos, axis=-1)
    assert (dist[m] < SocialForceParams().stop_distance).all(), dist[m].max()
    np.testing.assert_array_equal(w.human_next_vel[m], 0.0)
    pos = w.human_pos.copy()
    w.step(np.zeros((B, 2)), w.robot_theta.copy())
    np.testing.assert_array_equal(w.human_pos, pos)


def test_vector_env_and_multi_robot_env():
    venv = CrowdNavVectorEnv(num_envs=3, human_model="social_force", human_num=4)
    obs, _ = venv.reset(seed=0)
    start = obs["humans"][..., HUMAN.pos].copy()
    for _ in range(4):
        obs, *_ = venv.step(np.zeros(3, dtype=np.int64))
    assert np.abs(obs["humans"][..., HUMAN.pos] - start).max() > 0.5
    assert isinstance(venv.world.human_model, SocialForceHumans)

    env = parallel_env(n_robots=2, human_num=3, robot_visible=True, human_model="social_force")
    env.reset(seed=0)
    assert isinstance(env.world.human_model, SocialForceHumans)
    start = env.world.human_pos.copy()
    for _ in range(4):
        if not env.agents:
            break
        env.step({a: STOP for a in env.agents})
    assert np.abs(env.world.human_pos - start).max() > 0.5
    assert np.isfinite(env.world.human_next_vel).all()


def test_a_subclass_with_other_parameters_is_a_variant():
    from crowd_sim.humans import HUMAN_MODELS, register_human_model

    class Hasty(SocialForceHumans):
        params = SocialForceParams(relaxation_time=0.25)

    register_human_model("hasty", Hasty)
    try:
        c = CrowdNavConfig(human_model="hasty")
        w = _world(c, 1)
        # from rest: dt / relaxation_time of the way to v_pref (plus the small social force of the
        # distant others), all of it for Hasty, half of it for the default model
        v = np.linalg.norm(w.human_next_vel[0], axis=-1)
        np.testing.assert_allclose(v, c.human_v_pref, atol=0.01)
        base = _world(c.replace(human_model="social_force"), 1)
        np.testing.assert_allclose(np.linalg.norm(base.human_next_vel[0], axis=-1), 0.5 * c.human_v_pref, atol=0.01)
    finally:
        HUMAN_MODELS.pop("hasty")


def test_the_default_env_still_runs_orca():
    env = gym.make("CrowdNav/CircleCrossing-v0")
    assert env.unwrapped.config.human_model == "orca"
    assert isinstance(env.unwrapped.world.human_model, ORCAHumans)
    env.reset(seed=0)
    w = env.unwrapped.world
    for _ in range(5):
        expected = human_orca_velocities(
            w.config,
            w.robot_pos[:, None],
            w.robot_vel[:, None],
            w.robot_radius[:, None],
            np.ones((1, 1), dtype=bool),
            w.human_pos,
            w.human_vel,
            w.human_goal,
            w.human_radius,
            w.human_v_pref,
            w.human_mask,
        )
        np.testing.assert_array_equal(w.human_next_vel, expected)
        env.step(STOP)
