"""The social-force human model and a batched kernel that reproduces PySocialForce 1.1.2.

:class:`SocialForceHumans` (``human_model="social_force"``) drives the humans with the social
force model of Helbing & Molnár (1995) in the form of Moussaïd et al. (2009), as the library
PySocialForce 1.1.2 computes it: :func:`social_force_velocities` gives every agent of every world
of a batch the velocity that ``pysocialforce.Simulator(...).step()`` gives it (group forces off),
in one numba call. ``crowd_sim.social_force`` re-exports the kernel. How the config maps to the
library's parameters: docs/settings.md, "Social force".

The step (per agent ``a``, exactly as ``PedState.step`` with PySocialForce's forces)
-----------------------------------------------------------------------------------
With ``e_a`` the unit vector to the goal and ``d_a`` the distance to it, ``v0_a`` the max speed:

1. **Desired force** (``DesiredForce``): ``(v0_a e_a - v_a) / relaxation_time`` when
   ``d_a > goal_threshold``, else ``-v_a / relaxation_time``; times ``desired_factor``.
2. **Social force** (``SocialForce``), summed over every other agent ``b`` that ``a`` sees: with
   ``r = x_a - x_b``, ``u = r / |r|``, the interaction vector ``D = lambda_importance (v_b - v_a)
   + u``, ``t = D / |D|``, ``B = gamma |D|`` and ``theta = angle(t) - angle(u)`` (the difference
   of the two ``atan2`` angles, not wrapped), the pair adds
   ``exp(-|r|/B - (n_prime B theta)^2) t - sign(theta) exp(-|r|/B - (n B theta)^2) t_left``
   (``t_left = (-t_y, t_x)``); the sum times ``social_factor``. The field-of-view weighting
   (``FieldOfView``, the library config's ``[ped_repulsive_force] fov_phi``/``fov_factor``)
   belongs to its ``PedRepulsiveForce``, which ``Simulator`` leaves out: the social force has none.
3. **Obstacle force** (``ObstacleForce``): every obstacle edge is sampled as the library samples
   a line, ``int(length * resolution)`` evenly spaced points including both ends; each point
   ``q`` with ``s = |x_a - q| - radius_a < obstacle_threshold + radius_a`` adds
   ``exp(-s / obstacle_sigma) (x_a - q) / |x_a - q|``; the sum times ``obstacle_factor``.
4. ``v_a + dt F_a``, scaled down to length ``v0_a`` when longer, and zero when ``d_a <
   stop_distance`` (the library's fixed 0.5 m).

Differences from PySocialForce 1.1.2
------------------------------------
* The max speed ``v0`` is an input: the library sets it to ``max_speed_multiplier`` (1.3) times
  each agent's speed in the state it was built with (so an agent that starts at rest never
  moves), and uses it both as the desired speed and as the cap; here ``max_speeds`` is both.
* ``dt`` is an input: the library's ``step_width`` is read from the *top level* of its config
  (the ``[scene]`` value is never read), default 0.4 s.
* Two agents at the same position with the same velocity get NaN from the library (0/0 in
  ``|r|/B``); here such a pair exerts no force. An obstacle edge shorter than ``1/resolution``
  has no sample point: the library raises on it (``np.vstack`` of an empty line) unless all edges
  are that short, here it adds nothing.
* The library reads a config value of 0 as "missing" and uses its default instead
  (``Config.__call__`` is ``get(key) or default``): ``obstacle_factor=0`` there means 10, here 0.

Implementation notes
--------------------
Every vector norm that the library takes with ``stateutils.normalize`` (numba's
``np.linalg.norm``, i.e. BLAS ``dnrm2``) is taken the same way here, so results agree to the last
bits (~1e-15 m/s in tests/test_social_force.py). This is needed, not cosmetic: at zero relative
velocity (two agents at rest, as every human is after a reset) ``t`` equals ``u`` up to rounding,
``theta`` is 0 or about +-1e-16, and ``sign(theta)`` turns the angular term off or on, in one
direction or the other: the library's answer there is decided by the rounding of ``dnrm2``, and so
is this one.

Inputs of any leading batch shape broadcast against each other; the obstacles are shared by all
worlds. The kernel is serial, float64, and compiled once (``cache=True``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Optional, Sequence

import numpy as np
from numba import njit

from crowd_sim.humans import HumanModel, register_human_model

if TYPE_CHECKING:
    from crowd_sim.config import CrowdNavConfig

__all__ = [
    "SocialForceParams",
    "SocialForceHumans",
    "social_force_velocities",
    "obstacle_points",
    "human_social_force_velocities",
]


@dataclass(frozen=True)
class SocialForceParams:
    """The social force model's parameters; the defaults are PySocialForce 1.1.2's default config.

    Library names (``[section] key``): ``desired_factor`` ``[desired_force] factor``,
    ``relaxation_time``, ``goal_threshold`` (same section); ``social_factor`` ``[social_force]
    factor``, ``lambda_importance``, ``gamma``, ``n``, ``n_prime`` (same section);
    ``obstacle_factor``, ``obstacle_sigma``, ``obstacle_threshold`` ``[obstacle_force] factor``,
    ``sigma``, ``threshold``; ``agent_radius`` and ``resolution`` (top-level keys; ``agent_radius``
    is the default of :func:`social_force_velocities`' ``radii``); ``stop_distance`` is the 0.5 m
    that ``PedState.step`` fixes. Lengths in m, times in s.
    """

    desired_factor: float = 1.0
    relaxation_time: float = 0.5
    goal_threshold: float = 0.2
    social_factor: float = 5.1
    lambda_importance: float = 2.0
    gamma: float = 0.35
    n: float = 2.0
    n_prime: float = 3.0
    obstacle_factor: float = 10.0
    obstacle_sigma: float = 0.2
    obstacle_threshold: float = 3.0
    agent_radius: float = 0.35
    resolution: float = 10.0
    stop_distance: float = 0.5

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise TypeError(f"params.{f.name} must be a number, got {value!r}")
            if not math.isfinite(float(value)):
                raise ValueError(f"params.{f.name} must be finite, got {value!r}")
            object.__setattr__(self, f.name, float(value))
        for name in ("relaxation_time", "obstacle_sigma", "resolution"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"params.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("gamma", "goal_threshold", "agent_radius", "stop_distance"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"params.{name} must be >= 0, got {getattr(self, name)!r}")

    @classmethod
    def coerce(cls, params: Any) -> "SocialForceParams":
        """``params`` as a :class:`SocialForceParams`: ``None`` (defaults), an instance, or a dict of
        its field names."""
        if params is None:
            return _DEFAULT_PARAMS
        if isinstance(params, cls):
            return params
        if isinstance(params, dict):
            names = {f.name for f in dataclasses.fields(cls)}
            unknown = sorted(set(params) - names)
            if unknown:
                raise TypeError(f"params has unknown key(s) {unknown}; valid keys: {sorted(names)}")
            return cls(**params)
        raise TypeError(f"params must be None, a dict or a SocialForceParams, got {type(params).__name__}")

    def pysocialforce_config(self, dt: float) -> dict:
        """The PySocialForce 1.1.2 config (as a dict to write to its TOML file) that runs this model
        with time step ``dt`` and group forces off. ``stop_distance`` is fixed at 0.5 m there, and a
        value of 0 reads as the library's default (see the module docstring)."""
        return {
            "step_width": float(dt),
            "agent_radius": self.agent_radius,
            "resolution": self.resolution,
            "scene": {"enable_group": False},
            "desired_force": {
                "factor": self.desired_factor,
                "relaxation_time": self.relaxation_time,
                "goal_threshold": self.goal_threshold,
            },
            "social_force": {
                "factor": self.social_factor,
                "lambda_importance": self.lambda_importance,
                "gamma": self.gamma,
                "n": self.n,
                "n_prime": self.n_prime,
            },
            "obstacle_force": {
                "factor": self.obstacle_factor,
                "sigma": self.obstacle_sigma,
                "threshold": self.obstacle_threshold,
            },
        }


_DEFAULT_PARAMS = SocialForceParams()


# --------------------------------------------------------------------------
# The kernel
# --------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _norm(x, y, buf):
    """``|(x, y)|`` as the library's ``stateutils.normalize`` takes it: numba's ``np.linalg.norm`` of
    a 2-vector, i.e. BLAS ``dnrm2``, which can differ from ``sqrt(x*x + y*y)`` in the last bit.
    That bit matters: at zero relative velocity the social force's angle ``theta`` is 0 up to
    rounding and its sign, which rounding decides, flips the angular force."""
    buf[0] = x
    buf[1] = y
    return np.linalg.norm(buf)


@njit(cache=True, error_model="numpy")
def _social_force_kernel(
    pos,
    vel,
    goal,
    speeds,
    radii,
    sees,
    use_sees,
    obs,
    dt,
    desired_factor,
    relaxation_time,
    goal_threshold,
    social_factor,
    lam,
    gamma,
    n_exp,
    n_prime,
    obstacle_factor,
    obstacle_sigma,
    obstacle_threshold,
    stop_distance,
    out,
):
    """One PySocialForce step for all agents of all worlds.

    pos/vel/goal/out: float64 [W, n, 2]; speeds/radii: float64 [W, n]; sees: uint8 [W, n, n]
    (ignored unless use_sees); obs: float64 [m, 2] obstacle sample points (all worlds).
    The arithmetic follows the library's numpy expressions term by term.
    """
    nworlds = out.shape[0]
    n = out.shape[1]
    m = obs.shape[0]
    buf = np.empty(2)
    for w in range(nworlds):
        for a in range(n):
            px = pos[w, a, 0]
            py = pos[w, a, 1]
            vx = vel[w, a, 0]
            vy = vel[w, a, 1]
            max_speed = speeds[w, a]

            # -- desired force (DesiredForce) -------------------------------------------------
            gx = goal[w, a, 0] - px
            gy = goal[w, a, 1] - py
            gdist = _norm(gx, gy, buf)
            if gdist > 0.0:
                ex = gx / gdist
                ey = gy / gdist
            else:
                ex = 0.0
                ey = 0.0
            if gdist > goal_threshold:
                fdx = ex * max_speed - vx
                fdy = ey * max_speed - vy
            else:
                fdx = -1.0 * vx
                fdy = -1.0 * vy
            fdx = fdx / relaxation_time * desired_factor
            fdy = fdy / relaxation_time * desired_factor

            # -- social force (SocialForce) ---------------------------------------------------
            fsx = 0.0
            fsy = 0.0
            for b in range(n):
                if b == a:
                    continue
                if use_sees and sees[w, a, b] == 0:
                    continue
                rx = px - pos[w, b, 0]
                ry = py - pos[w, b, 1]
                d = _norm(rx, ry, buf)
                if d > 0.0:
                    ux = rx / d
                    uy = ry / d
                else:
                    ux = 0.0
                    uy = 0.0
                ix = lam * (-1.0 * (vx - vel[w, b, 0])) + ux
                iy = lam * (-1.0 * (vy - vel[w, b, 1])) + uy
                il = _norm(ix, iy, buf)
                if il > 0.0:
                    tx = ix / il
                    ty = iy / il
                else:
                    tx = 0.0
                    ty = 0.0
                big_b = gamma * il
                if big_b == 0.0:
                    # exp(-d/B) = 0 for d > 0 (as in the library); the library's 0/0 at d = 0 is
                    # NaN, here no force.
                    continue
                theta = np.arctan2(ty, tx) - np.arctan2(uy, ux)
                base = -1.0 * d / big_b
                q1 = n_prime * big_b * theta
                q2 = n_exp * big_b * theta
                amount_v = np.exp(base - q1 * q1)
                amount_a = -np.sign(theta) * np.exp(base - q2 * q2)
                fsx += amount_v * tx + amount_a * (-1.0 * ty)
                fsy += amount_v * ty + amount_a * tx
            fsx = fsx * social_factor
            fsy = fsy * social_factor

            # -- obstacle force (ObstacleForce) -----------------------------------------------
            fox = 0.0
            foy = 0.0
            if m > 0:
                ra = radii[w, a]
                threshold = obstacle_threshold + ra
                for k in range(m):
                    qx = px - obs[k, 0]
                    qy = py - obs[k, 1]
                    qd = _norm(qx, qy, buf)
                    s = qd - ra
                    if s < threshold:
                        if qd > 0.0:
                            e = np.exp(-s / obstacle_sigma)
                            fox += qx / qd * e
                            foy += qy / qd * e
                fox = fox * obstacle_factor
                foy = foy * obstacle_factor

            # -- PedState.step ---------------------------------------------------------------
            nvx = vx + dt * ((fdx + fsx) + fox)
            nvy = vy + dt * ((fdy + fsy) + foy)
            speed = np.sqrt(nvx * nvx + nvy * nvy)
            if speed == 0.0 or gdist < stop_distance:
                out[w, a, 0] = 0.0
                out[w, a, 1] = 0.0
                continue
            factor = max_speed / speed
            if factor > 1.0:
                factor = 1.0
            out[w, a, 0] = nvx * factor
            out[w, a, 1] = nvy * factor


# --------------------------------------------------------------------------
# numpy-level wrapper
# --------------------------------------------------------------------------
def _array(x, name, dtype=np.float64):
    try:
        a = np.asarray(x, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array: {exc}") from None
    if dtype is np.float64 and not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite")
    return a


def obstacle_points(obstacles: Optional[Sequence], resolution: float = 10.0) -> np.ndarray:
    """The points ``[m, 2]`` that PySocialForce samples on the edges of ``obstacles``.

    ``obstacles``: a list of polygons, each an array ``[k, 2]`` of vertices (m; counter-clockwise
    by convention, the force does not depend on it); a polygon of ``k >= 3`` vertices has the ``k``
    edges of its closed outline, one of 2 vertices is a single segment (a wall). Edge ``(p, q)`` is
    the library's line ``(p_x, q_x, p_y, q_y)``, sampled as ``int(|q - p| * resolution)`` points of
    ``numpy.linspace`` from ``p`` to ``q``; edges are concatenated in order.
    """
    if obstacles is None:
        return np.zeros((0, 2))
    if isinstance(obstacles, np.ndarray) and obstacles.ndim == 2:
        raise ValueError(
            "obstacles must be a list of polygons (arrays [k, 2]), got one array [k, 2]: wrap it in a list"
        )
    points = []
    for i, poly in enumerate(obstacles):
        v = _array(poly, f"obstacles[{i}]")
        if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 2:
            raise ValueError(f"obstacles[{i}] must be an array [k, 2] of k >= 2 vertices, got shape {v.shape}")
        k = v.shape[0]
        edges = [(v[0], v[1])] if k == 2 else [(v[j], v[(j + 1) % k]) for j in range(k)]
        for p, q in edges:
            startx, endx, starty, endy = p[0], q[0], p[1], q[1]
            samples = int(np.linalg.norm((startx - endx, starty - endy)) * resolution)
            if samples > 0:
                points.append(np.stack([np.linspace(startx, endx, samples), np.linspace(starty, endy, samples)], -1))
    if not points:
        return np.zeros((0, 2))
    return np.ascontiguousarray(np.concatenate(points, axis=0))


def social_force_velocities(
    positions,
    velocities,
    goals,
    max_speeds,
    *,
    dt,
    obstacles=None,
    sees=None,
    params=None,
    radii=None,
) -> np.ndarray:
    """New social-force velocities of all agents, as one PySocialForce 1.1.2 ``Simulator.step``.

    Parameters
    ----------
    positions, velocities, goals : array_like, ``[..., n, 2]``
        Positions (m), velocities (m/s) and goals (m) of the ``n`` agents of each world.
    max_speeds : array_like, ``[..., n]``
        Each agent's desired speed and speed cap (m/s), ``>= 0`` (the library's ``max_speeds``).
    dt : float
        Time step (s), ``> 0`` (the library's ``step_width``).
    obstacles : list of array_like ``[k, 2]``, optional
        Polygons shared by every world (see :func:`obstacle_points`).
    sees : array_like of bool, optional
        ``[..., n, n]``: ``sees[..., a, b]`` says agent ``a`` feels the social force of agent ``b``
        (the diagonal is ignored); or an agent mask ``[..., n]``: only the agents it marks exert
        force (the same as ``mask[..., None, :]``). A mask whose last two dimensions are
        ``(n, n)`` is always a pair mask. Hidden agents still get a velocity (from the agents they
        see); default: everyone sees everyone.
    params : SocialForceParams or dict, optional
        The model's parameters (default: PySocialForce's default config, group forces off).
    radii : array_like, ``[..., n]``, optional
        Agent radii (m) of the obstacle force (default ``params.agent_radius``).

    Returns a new float64 array ``[*batch, n, 2]`` (m/s); the batch shape is the broadcast of the
    inputs' leading dimensions. Raises ``ValueError``/``TypeError`` naming the bad argument.
    """
    p = SocialForceParams.coerce(params)
    pos = _array(positions, "positions")
    if pos.ndim < 2 or pos.shape[-1] != 2:
        raise ValueError(f"positions must have shape [..., n, 2], got {pos.shape}")
    n = pos.shape[-2]
    vel = _array(velocities, "velocities")
    gol = _array(goals, "goals")
    spd = _array(max_speeds, "max_speeds")
    for a, name in ((vel, "velocities"), (gol, "goals")):
        if a.ndim < 2 or a.shape[-2:] != (n, 2):
            raise ValueError(f"{name} must have shape [..., {n}, 2], got {a.shape}")
    if spd.ndim < 1 or spd.shape[-1] != n:
        raise ValueError(f"max_speeds must have shape [..., {n}], got {spd.shape}")
    if (spd < 0).any():
        raise ValueError("max_speeds must be >= 0")
    rad = np.full((n,), p.agent_radius) if radii is None else _array(radii, "radii")
    if rad.ndim < 1 or rad.shape[-1] != n:
        raise ValueError(f"radii must have shape [..., {n}], got {rad.shape}")
    if isinstance(dt, bool) or not isinstance(dt, (int, float, np.integer, np.floating)):
        raise TypeError(f"dt must be a number, got {dt!r}")
    if not (math.isfinite(float(dt)) and dt > 0):
        raise ValueError(f"dt must be a finite number > 0, got {dt!r}")
    sm = None
    if sees is not None:
        sm = np.asarray(sees)
        if sm.dtype != np.bool_:
            raise ValueError(f"sees must be a bool array, got dtype {sm.dtype}")
        if sm.ndim >= 2 and sm.shape[-2:] == (n, n):
            pass
        elif sm.ndim >= 1 and sm.shape[-1] == n:
            sm = sm[..., None, :]
        else:
            raise ValueError(f"sees must have shape [..., {n}, {n}] or [..., {n}], got {sm.shape}")
    pts = _read_only(obstacle_points(obstacles, p.resolution))

    leads = [pos.shape[:-2], vel.shape[:-2], gol.shape[:-2], spd.shape[:-1], rad.shape[:-1]]
    if sm is not None:
        leads.append(sm.shape[:-2])
    try:
        batch = np.broadcast_shapes(*leads)
    except ValueError:
        names = ["positions", "velocities", "goals", "max_speeds", "radii", "sees"]
        desc = ", ".join(f"{nm}{s}" for nm, s in zip(names, leads))
        raise ValueError(f"leading (batch) dimensions do not broadcast: {desc}") from None
    nworlds = int(np.prod(batch, dtype=np.int64))

    def full(a, trailing):
        return _read_only(np.ascontiguousarray(np.broadcast_to(a, batch + trailing)).reshape((nworlds,) + trailing))

    out = np.empty((nworlds, n, 2))
    sk = _NO_SEES if sm is None else full(sm, (n, n)).view(np.uint8)
    _social_force_kernel(
        full(pos, (n, 2)),
        full(vel, (n, 2)),
        full(gol, (n, 2)),
        full(spd, (n,)),
        full(rad, (n,)),
        sk,
        sm is not None,
        pts,
        float(dt),
        p.desired_factor,
        p.relaxation_time,
        p.goal_threshold,
        p.social_factor,
        p.lambda_importance,
        p.gamma,
        p.n,
        p.n_prime,
        p.obstacle_factor,
        p.obstacle_sigma,
        p.obstacle_threshold,
        p.stop_distance,
        out,
    )
    return out.reshape(batch + (n, 2))


def _read_only(a: np.ndarray) -> np.ndarray:
    """A read-only view of ``a``: numba compiles one version per writability of each argument, and
    ``np.broadcast_to`` gives read-only views, so every input is passed read-only (one compilation)."""
    v = a.view()
    v.flags.writeable = False
    return v


_NO_SEES = _read_only(np.ones((1, 1, 1), dtype=np.uint8))


# --------------------------------------------------------------------------
# The social-force human model
# --------------------------------------------------------------------------
def human_social_force_velocities(
    config: "CrowdNavConfig",
    robot_pos: np.ndarray,
    robot_vel: np.ndarray,
    robot_radius: np.ndarray,
    robot_mask: np.ndarray,
    human_pos: np.ndarray,
    human_vel: np.ndarray,
    human_goal: np.ndarray,
    human_radius: np.ndarray,
    human_v_pref: np.ndarray,
    human_mask: np.ndarray,
    params: Optional[SocialForceParams] = None,
) -> np.ndarray:
    """The humans' next social-force velocities ``[B, H, 2]`` among ``R`` robots.

    Shapes as :meth:`HumanModel.velocities`. The agents are the robots, then the human slots.
    A present human feels every other present human and, when ``config.robot_visible``, every
    present robot (with its current velocity); absent slots exert no force and get zero velocity.
    Each human's desired speed and speed cap is its v_pref, its radius is its own, the time step is
    ``config.time_step``; robots are given no goal and their own output is discarded. The config's
    ``obstacles`` exert the model's obstacle force.
    """
    B, R = robot_pos.shape[:2]
    H = human_pos.shape[1]
    if H == 0:
        return np.zeros((B, 0, 2))
    pos = np.concatenate([robot_pos, human_pos], axis=1)
    vel = np.concatenate([robot_vel, human_vel], axis=1)
    goal = np.concatenate([robot_pos, human_goal], axis=1)
    speeds = np.concatenate([np.zeros((B, R)), np.where(human_mask, human_v_pref, 0.0)], axis=1)
    radii = np.concatenate([robot_radius, human_radius], axis=1)
    seen = np.concatenate([robot_mask & bool(config.robot_visible), human_mask], axis=1)
    obstacles = list(config.obstacles) or None
    new = social_force_velocities(
        pos, vel, goal, speeds, dt=config.time_step, obstacles=obstacles, sees=seen, params=params, radii=radii
    )
    return np.where(human_mask[..., None], new[:, R:], 0.0)


class SocialForceHumans(HumanModel):
    """``human_model="social_force"``: every human is a PySocialForce pedestrian heading for its goal.

    ``params`` (class attribute) holds the model's parameters; a subclass with other values,
    registered under its own name, is a variant (docs/settings.md, "Social force")::

        class CalmHumans(SocialForceHumans):
            params = SocialForceParams(social_factor=2.0)

        register_human_model("calm", CalmHumans)
    """

    params: SocialForceParams = _DEFAULT_PARAMS
    handles_obstacles = True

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
    ) -> np.ndarray:
        return human_social_force_velocities(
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
            params=self.params,
        )


register_human_model("social_force", SocialForceHumans)
