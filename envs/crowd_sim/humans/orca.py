"""The ORCA human model and the batched ORCA kernel that reproduces RVO2.

:class:`ORCAHumans` (``human_model="orca"``, the default) drives the humans as the paper does:
:func:`human_orca_velocities` builds each world's ORCA agents (the robots first, then the human
slots) and calls :func:`orca_velocities`. The robot's ORCA baseline
(:class:`sb3_crowd.baselines.ORCAPolicy`) uses the same :func:`orca_velocities` and
:func:`preferred_velocities`.

The kernel
----------
ORCA (Optimal Reciprocal Collision Avoidance): :func:`orca_velocities` computes,
for every agent of every world in a batch, the new velocity that RVO2 2.0.3's
``Agent::computeNewVelocity`` computes (agents only, no static obstacles).  It
is a line-by-line float64 port of the C++ code (``pyrvo/src/Agent.cc`` and the
neighbour query of ``KdTree.cc``), compiled with numba so that one call handles
a whole batch of worlds.

Algorithm (per agent ``i``, exactly as RVO2)
--------------------------------------------
1. **Neighbours** (``Agent::computeNeighbors`` / ``insertAgentNeighbor``):
   every agent ``j != i`` with ``sees[i, j]`` and squared distance strictly
   below ``neighbor_dist**2`` is a candidate; the ``max_neighbors`` nearest are
   kept, sorted by increasing squared distance.  Candidates are offered in index
   order and inserted with a *strict* ``<`` comparison, so equal distances keep
   index order and, once the list is full, a candidate at exactly the current
   k-th distance is rejected (RVO2 shrinks its search range to that distance).
   For up to 10 agents per world RVO2's k-d tree is a single leaf visited in
   index order, so this tie-breaking is identical; beyond that only exact
   distance ties could be ordered differently.
2. **ORCA half-planes**, one per neighbour and in neighbour order, each a line
   ``(point, direction)`` whose left side is permitted.  With relative position
   ``p = x_j - x_i``, relative velocity ``v = v_i - v_j``, combined radius ``r``:

   * no collision (``|p|^2 > r^2``): ``w = v - p / time_horizon``; if ``v``
     projects on the cut-off circle, the line is tangent to that circle,
     otherwise it is the left or right leg of the velocity-obstacle cone;
   * already colliding: the cut-off circle of time ``dt`` (``1/dt`` instead of
     ``1/time_horizon``) pushes the pair apart within one step.

   ``u`` is the smallest change of relative velocity that leaves the velocity
   obstacle and each agent takes half of it: ``point = v_i + u / 2``.
3. **linearProgram2**: the velocity closest to the preferred velocity inside
   the max-speed disc satisfying all half-planes, built incrementally (each
   violated line solved by the 1-D program ``linearProgram1``).
4. **linearProgram3** if (3) is infeasible: minimise the maximum penetration
   into the half-planes from the failing line on (``RVO_EPSILON = 1e-5``
   decides when two lines count as parallel).

Shapes and units
----------------
``positions``, ``velocities``, ``pref_velocities`` are ``[..., n, 2]`` (m, m/s,
m/s), ``radii`` and ``max_speeds`` are ``[..., n]`` (m, m/s), ``sees`` is
``[..., n, n]`` bool; ``time_horizon`` and ``dt`` are in s, ``neighbor_dist``
in m.  Leading batch dimensions are arbitrary (also none) and broadcast
against each other.  The result is float64 ``[..., n, 2]`` in m/s.

Differences from RVO2
---------------------
* float64 throughout (RVO2 uses float32): results typically agree to ~1e-7 m/s.
  The exception is linearProgram3 when two ORCA lines are almost, but not
  within RVO_EPSILON, parallel: the projected line's point then lies far away
  and, in float32, LP1's discriminant ``dot^2 + r^2 - |p|^2`` cancels
  catastrophically, so RVO2's answer can be off by up to ~1 m/s (it can even
  exceed the max speed).  In random differential tests ~0.2 % of agents (all
  in the LP3 branch) differ by more than 1e-3 m/s for this reason; replaying
  RVO2's own lines through a float32 emulation reproduces RVO2 bit for bit.
* Degenerate cases where RVO2 divides by zero and yields NaN are given a
  deterministic finite answer (see ``_collision_direction``).
* ``max_speed <= 0`` returns exactly zero velocity (RVO2 returns zero up to
  rounding, or NaN in the degenerate cases).
* In float64 the same linearProgram3 cancellation can still put the result up
  to ~3e-5 (relative) outside the max-speed disc (found by fuzzing dense and
  coincident crowds); such a result is projected back onto the disc, so
  ``|v| <= max_speed * (1 + 1e-9)`` always holds.

Implementation notes
--------------------
The numba kernel works on C-contiguous ``float64`` arrays of fixed rank
(``[W, n, 2]`` / ``[W, n]`` / ``uint8 [W, n, n]``), where an input whose batch
part is all ones is passed with ``W = 1`` and indexed with a world stride of 0.
This keeps the compiled signature identical for every batch shape (one cached
compilation) and avoids materialising broadcast copies, e.g. of a shared
``sees`` mask.  The only per-call allocations are the output and a few
``max_neighbors``-sized scratch buffers inside the kernel.  The kernel is
serial (one core) and uses numba's numpy error model: divisions never see a
zero denominator because every degenerate case is guarded explicitly.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from crowd_sim.humans import HumanModel, register_human_model

if TYPE_CHECKING:
    from crowd_sim.config import CrowdNavConfig

__all__ = ["ORCAHumans", "human_orca_velocities", "orca_velocities", "preferred_velocities"]

#: RVO2's RVO_EPSILON (Vector2.cc): threshold on |det| for "(almost) parallel".
RVO_EPSILON = 1e-5
#: Squared relative slack above the max speed that linearProgram3's result may show before it is
#: projected back onto the max-speed disc (rounding of ~1e-16 is left alone).
SPEED_SLACK_SQ = (1.0 + 1e-9) ** 2


# --------------------------------------------------------------------------
# Linear programs (Agent.cc, anonymous namespace).  Lines are stored as rows
# of ``ld`` (direction, unit length) and ``lp`` (point); ``nlines`` are used.
# --------------------------------------------------------------------------
@njit(cache=True, inline="always", error_model="numpy")
def _lp1(ld, lp, line_no, radius, optx, opty, direction_opt):
    """linearProgram1: optimum on line ``line_no`` subject to lines < line_no.

    Returns ``(ok, x, y)``; ``(x, y)`` is only meaningful when ``ok``.
    """
    dx = ld[line_no, 0]
    dy = ld[line_no, 1]
    px = lp[line_no, 0]
    py = lp[line_no, 1]
    dot = px * dx + py * dy
    disc = dot * dot + radius * radius - (px * px + py * py)
    if disc < 0.0:
        # Max speed circle fully invalidates line line_no.
        return False, 0.0, 0.0
    sq = np.sqrt(disc)
    t_left = -dot - sq
    t_right = -dot + sq
    for i in range(line_no):
        denom = dx * ld[i, 1] - dy * ld[i, 0]  # det(dir_lineNo, dir_i)
        num = ld[i, 0] * (py - lp[i, 1]) - ld[i, 1] * (px - lp[i, 0])
        if abs(denom) <= RVO_EPSILON:
            # Lines line_no and i are (almost) parallel.
            if num < 0.0:
                return False, 0.0, 0.0
            continue
        t = num / denom
        if denom >= 0.0:
            # Line i bounds line line_no on the right.
            t_right = min(t_right, t)
        else:
            # Line i bounds line line_no on the left.
            t_left = max(t_left, t)
        if t_left > t_right:
            return False, 0.0, 0.0
    if direction_opt:
        if optx * dx + opty * dy > 0.0:
            return True, px + t_right * dx, py + t_right * dy
        return True, px + t_left * dx, py + t_left * dy
    t = dx * (optx - px) + dy * (opty - py)
    if t < t_left:
        return True, px + t_left * dx, py + t_left * dy
    if t > t_right:
        return True, px + t_right * dx, py + t_right * dy
    return True, px + t * dx, py + t * dy


@njit(cache=True, error_model="numpy")
def _lp2(ld, lp, nlines, radius, optx, opty, direction_opt):
    """linearProgram2.  Returns ``(fail_line, x, y)``; ``fail_line == nlines``
    on success, otherwise ``(x, y)`` is the result before line ``fail_line``."""
    if direction_opt:
        # optVelocity has unit length in this case.
        rx = optx * radius
        ry = opty * radius
    elif optx * optx + opty * opty > radius * radius:
        # Closest point, preferred velocity outside the disc: normalize.  The
        # norm is > radius >= 0 here, so this never divides by zero.
        nrm = np.sqrt(optx * optx + opty * opty)
        rx = optx / nrm * radius
        ry = opty / nrm * radius
    else:
        rx = optx
        ry = opty
    for i in range(nlines):
        # det(direction_i, point_i - result) > 0: result violates line i.
        if ld[i, 0] * (lp[i, 1] - ry) - ld[i, 1] * (lp[i, 0] - rx) > 0.0:
            ok, nx, ny = _lp1(ld, lp, i, radius, optx, opty, direction_opt)
            if not ok:
                return i, rx, ry
            rx = nx
            ry = ny
    return nlines, rx, ry


@njit(cache=True, error_model="numpy")
def _lp3(ld, lp, nlines, begin_line, radius, rx, ry, pd, pp):
    """linearProgram3 (no obstacle lines): minimise the maximum violation.

    ``pd``/``pp`` are scratch buffers for the projected lines."""
    distance = 0.0
    for i in range(begin_line, nlines):
        dix = ld[i, 0]
        diy = ld[i, 1]
        pix = lp[i, 0]
        piy = lp[i, 1]
        if dix * (piy - ry) - diy * (pix - rx) > distance:
            # Result does not satisfy the constraint of line i.
            nproj = 0
            for j in range(i):
                djx = ld[j, 0]
                djy = ld[j, 1]
                determinant = dix * djy - diy * djx
                if abs(determinant) <= RVO_EPSILON:
                    # Lines i and j are parallel.
                    if dix * djx + diy * djy > 0.0:
                        # Same direction.
                        continue
                    # Opposite direction.
                    qx = 0.5 * (pix + lp[j, 0])
                    qy = 0.5 * (piy + lp[j, 1])
                else:
                    s = (djx * (piy - lp[j, 1]) - djy * (pix - lp[j, 0])) / determinant
                    qx = pix + s * dix
                    qy = piy + s * diy
                ex = djx - dix
                ey = djy - diy
                # normalize(): |e| > 0 because the directions are unit vectors
                # that are not equal (|det| > eps or pointing opposite ways).
                en = np.sqrt(ex * ex + ey * ey)
                pd[nproj, 0] = ex / en
                pd[nproj, 1] = ey / en
                pp[nproj, 0] = qx
                pp[nproj, 1] = qy
                nproj += 1
            fail, nx, ny = _lp2(pd, pp, nproj, radius, -diy, dix, True)
            if fail >= nproj:
                rx = nx
                ry = ny
            # else: "should in principle not happen" (floating point error);
            # RVO2 keeps the current result.
            distance = dix * (piy - ry) - diy * (pix - rx)
    return rx, ry


@njit(cache=True, inline="always", error_model="numpy")
def _collision_direction(wx, wy, relx, rely, i, j):
    """Unit vector ``w / |w|`` of the colliding case, guarded for ``|w| = 0``.

    RVO2 computes ``w / abs(w)`` and produces NaN when ``w = 0`` (relative
    velocity exactly ``relative position / dt``, or coincident agents with equal
    velocities).  Here the fallback is: push away from the other agent
    (``-p/|p|``, which is the direction the ``-p/dt`` part of ``w`` has), and for
    coincident positions ``+x`` for the lower index and ``-x`` for the higher
    one, so that the two agents separate symmetrically and deterministically.
    """
    wl = np.sqrt(wx * wx + wy * wy)
    if wl > 0.0:
        return wl, wx / wl, wy / wl
    pl = np.sqrt(relx * relx + rely * rely)
    if pl > 0.0:
        return 0.0, -relx / pl, -rely / pl
    if i < j:
        return 0.0, 1.0, 0.0
    return 0.0, -1.0, 0.0


@njit(cache=True, error_model="numpy")
def _orca_kernel(
    pos,
    vel,
    pref,
    radii,
    speeds,
    sees,
    use_sees,
    time_horizon,
    dt,
    neighbor_dist,
    max_neighbors,
    out,
    info,
    nbr,
    record,
):
    """ORCA for all agents of all worlds.

    pos/vel/pref: float64 [Wx, n, 2], radii/speeds: float64 [Wx, n],
    sees: uint8 [Wx, n, n] (ignored unless use_sees), out: float64 [W, n, 2].
    Each input's Wx is either W or 1 (broadcast with world stride 0).
    info: int64 [W*n, 3] (only written when record): number of neighbours,
    number of colliding neighbours, 1 if linearProgram3 ran; nbr: int64
    [W*n, >= k] neighbour indices, nearest first (only when record).
    """
    nworlds = out.shape[0]
    n = out.shape[1]
    kmax = min(max_neighbors, n - 1)
    if kmax < 0:
        kmax = 0
    cap = max(kmax, 1)
    nb_d = np.empty(cap)
    nb_j = np.empty(cap, dtype=np.int64)
    ld = np.empty((cap, 2))
    lp = np.empty((cap, 2))
    pd = np.empty((cap, 2))
    pp = np.empty((cap, 2))

    inv_th = 1.0 / time_horizon
    inv_dt = 1.0 / dt
    range_sq0 = neighbor_dist * neighbor_dist
    s_pos = 1 if pos.shape[0] > 1 else 0
    s_vel = 1 if vel.shape[0] > 1 else 0
    s_pref = 1 if pref.shape[0] > 1 else 0
    s_rad = 1 if radii.shape[0] > 1 else 0
    s_spd = 1 if speeds.shape[0] > 1 else 0
    s_see = 1 if sees.shape[0] > 1 else 0

    for w in range(nworlds):
        wp = w * s_pos
        wv = w * s_vel
        wf = w * s_pref
        wr = w * s_rad
        ws = w * s_spd
        wm = w * s_see
        for i in range(n):
            max_speed = speeds[ws, i]
            if max_speed <= 0.0:
                # RVO2 returns 0 up to rounding (or NaN if degenerate).
                out[w, i, 0] = 0.0
                out[w, i, 1] = 0.0
                if record:
                    info[w * n + i, 0] = 0
                    info[w * n + i, 1] = 0
                    info[w * n + i, 2] = 0
                continue
            xi = pos[wp, i, 0]
            yi = pos[wp, i, 1]
            vxi = vel[wv, i, 0]
            vyi = vel[wv, i, 1]
            ri = radii[wr, i]

            # ---- computeNeighbors / insertAgentNeighbor -------------------
            cnt = 0
            range_sq = range_sq0
            if kmax > 0:
                for j in range(n):
                    if j == i:
                        continue
                    if use_sees and sees[wm, i, j] == 0:
                        continue
                    ddx = xi - pos[wp, j, 0]
                    ddy = yi - pos[wp, j, 1]
                    dist_sq = ddx * ddx + ddy * ddy
                    if dist_sq < range_sq:
                        if cnt < kmax:
                            cnt += 1
                        k = cnt - 1
                        while k != 0 and dist_sq < nb_d[k - 1]:
                            nb_d[k] = nb_d[k - 1]
                            nb_j[k] = nb_j[k - 1]
                            k -= 1
                        nb_d[k] = dist_sq
                        nb_j[k] = j
                        if cnt == kmax:
                            range_sq = nb_d[cnt - 1]
                if record:
                    for k in range(cnt):
                        nbr[w * n + i, k] = nb_j[k]

            # ---- agent ORCA lines ------------------------------------------
            ncoll = 0
            for k in range(cnt):
                j = nb_j[k]
                relx = pos[wp, j, 0] - xi
                rely = pos[wp, j, 1] - yi
                rvx = vxi - vel[wv, j, 0]
                rvy = vyi - vel[wv, j, 1]
                dist_sq = relx * relx + rely * rely
                comb_r = ri + radii[wr, j]
                comb_r_sq = comb_r * comb_r
                if dist_sq > comb_r_sq:
                    # No collision.  Vector from cutoff center to rel. velocity.
                    wx = rvx - inv_th * relx
                    wy = rvy - inv_th * rely
                    w_len_sq = wx * wx + wy * wy
                    dot = wx * relx + wy * rely
                    if dot < 0.0 and dot * dot > comb_r_sq * w_len_sq:
                        # Project on cut-off circle (w_len_sq > 0 here since
                        # dot < 0 implies w != 0).
                        w_len = np.sqrt(w_len_sq)
                        uwx = wx / w_len
                        uwy = wy / w_len
                        dirx = uwy
                        diry = -uwx
                        ux = (comb_r * inv_th - w_len) * uwx
                        uy = (comb_r * inv_th - w_len) * uwy
                    else:
                        # Project on legs (dist_sq > comb_r_sq >= 0).
                        leg = np.sqrt(dist_sq - comb_r_sq)
                        if relx * wy - rely * wx > 0.0:
                            # Left leg.
                            dirx = (relx * leg - rely * comb_r) / dist_sq
                            diry = (relx * comb_r + rely * leg) / dist_sq
                        else:
                            # Right leg.
                            dirx = -(relx * leg + rely * comb_r) / dist_sq
                            diry = -(-relx * comb_r + rely * leg) / dist_sq
                        dv = rvx * dirx + rvy * diry
                        ux = dv * dirx - rvx
                        uy = dv * diry - rvy
                else:
                    # Collision: project on cut-off circle of time dt.
                    ncoll += 1
                    wx = rvx - inv_dt * relx
                    wy = rvy - inv_dt * rely
                    w_len, uwx, uwy = _collision_direction(wx, wy, relx, rely, i, j)
                    dirx = uwy
                    diry = -uwx
                    ux = (comb_r * inv_dt - w_len) * uwx
                    uy = (comb_r * inv_dt - w_len) * uwy
                ld[k, 0] = dirx
                ld[k, 1] = diry
                lp[k, 0] = vxi + 0.5 * ux
                lp[k, 1] = vyi + 0.5 * uy

            # ---- linear programs -------------------------------------------
            fail, rx, ry = _lp2(ld, lp, cnt, max_speed, pref[wf, i, 0], pref[wf, i, 1], False)
            lp3 = 0
            if fail < cnt:
                lp3 = 1
                rx, ry = _lp3(ld, lp, cnt, fail, max_speed, rx, ry, pd, pp)
                # linearProgram3 on almost parallel lines loses precision (see "Differences from
                # RVO2"): its result can leave the max-speed disc by up to ~3e-5 relative. Project
                # it back when it is beyond rounding (1e-9), so |v| <= max_speed always holds.
                sp2 = rx * rx + ry * ry
                if sp2 > max_speed * max_speed * SPEED_SLACK_SQ:
                    scale = max_speed / np.sqrt(sp2)
                    rx *= scale
                    ry *= scale
            out[w, i, 0] = rx
            out[w, i, 1] = ry
            if record:
                info[w * n + i, 0] = cnt
                info[w * n + i, 1] = ncoll
                info[w * n + i, 2] = lp3


# --------------------------------------------------------------------------
# numpy-level wrapper
# --------------------------------------------------------------------------
_F64 = np.dtype(np.float64)
_DUMMY_SEES = np.ones((1, 1, 1), dtype=np.uint8)
_DUMMY_INFO = np.zeros((1, 3), dtype=np.int64)
_DUMMY_NBR = np.zeros((1, 1), dtype=np.int64)


def _as_f64(x, name):
    """``x`` as a float64 ndarray (no copy if it already is one)."""
    if type(x) is np.ndarray and x.dtype is _F64:
        return x
    try:
        return np.asarray(x, dtype=_F64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array: {exc}") from None


def _check_trailing(a, name, trailing):
    nt = len(trailing)
    if a.ndim < nt or a.shape[a.ndim - nt :] != trailing:
        want = "[..., " + ", ".join(str(t) for t in trailing) + "]"
        raise ValueError(f"{name} must have shape {want}, got {a.shape}")


def _to_kernel(a, nt, batch_shape, nworlds):
    """View ``a`` (batch part broadcastable to ``batch_shape``, ``nt`` trailing
    dims) as C-contiguous ``[Wx, *trailing]`` with ``Wx`` in {1, nworlds}.
    Copies only if ``a`` is not contiguous or needs a real broadcast."""
    nd = a.ndim
    lead = a.shape[: nd - nt]
    if lead == batch_shape:
        w = nworlds
    elif lead.count(1) == len(lead):
        w = 1  # shared by all worlds: world stride 0 in the kernel
    else:
        a = np.broadcast_to(a, batch_shape + a.shape[nd - nt :])
        w = nworlds
    if not a.flags.c_contiguous:
        a = np.ascontiguousarray(a)
    if a.ndim != nt + 1 or a.shape[0] != w:
        a = a.reshape((w,) + a.shape[a.ndim - nt :])
    return a


_ARG_NAMES = ("positions", "velocities", "pref_velocities", "radii", "max_speeds", "sees")


def _prepare(
    positions, velocities, pref_velocities, radii, max_speeds, sees, time_horizon, dt, neighbor_dist, max_neighbors
):
    """Validate/broadcast the inputs into the kernel's fixed-rank layout."""
    pos = _as_f64(positions, "positions")
    if pos.ndim < 2 or pos.shape[-1] != 2:
        raise ValueError(f"positions must have shape [..., n, 2], got {pos.shape}")
    n = pos.shape[-2]
    vel = _as_f64(velocities, "velocities")
    pref = _as_f64(pref_velocities, "pref_velocities")
    rad = _as_f64(radii, "radii")
    spd = _as_f64(max_speeds, "max_speeds")
    t2 = (n, 2)
    t1 = (n,)
    if vel.shape[-2:] != t2 or vel.ndim < 2:
        _check_trailing(vel, "velocities", t2)
    if pref.shape[-2:] != t2 or pref.ndim < 2:
        _check_trailing(pref, "pref_velocities", t2)
    if rad.shape[-1:] != t1:
        _check_trailing(rad, "radii", t1)
    if spd.shape[-1:] != t1:
        _check_trailing(spd, "max_speeds", t1)
    if sees is not None:
        if type(sees) is np.ndarray:
            sm = sees
        else:
            try:
                sm = np.asarray(sees)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"sees must be a bool array: {exc}") from None
        if sm.ndim < 2 or sm.shape[-2:] != (n, n):
            raise ValueError(f"sees must have shape [..., {n}, {n}], got {sm.shape}")
        if sm.dtype != np.bool_:
            sm = sm.astype(np.bool_)
    else:
        sm = None

    if not (
        time_horizon > 0.0
        and dt > 0.0
        and neighbor_dist >= 0.0
        and max_neighbors >= 0
        and int(max_neighbors) == max_neighbors
    ):
        for name, val, ok in (
            ("time_horizon", time_horizon, time_horizon > 0.0),
            ("dt", dt, dt > 0.0),
            ("neighbor_dist", neighbor_dist, neighbor_dist >= 0.0),
        ):
            if not ok:
                raise ValueError(f"{name} must be {'>= 0' if name == 'neighbor_dist' else '> 0'}, got {val}")
        raise ValueError(f"max_neighbors must be a non-negative integer, got {max_neighbors}")

    # Batch shape: fast path when every input has the same leading shape.
    bp = pos.shape[:-2]
    leads = [vel.shape[:-2], pref.shape[:-2], rad.shape[:-1], spd.shape[:-1]]
    if sm is not None:
        leads.append(sm.shape[:-2])
    if leads.count(bp) == len(leads):
        batch_shape = bp
    else:
        try:
            batch_shape = np.broadcast_shapes(bp, *leads)
        except ValueError:
            desc = ", ".join(f"{nm}{s}" for nm, s in zip(_ARG_NAMES, [bp] + leads))
            raise ValueError(f"leading (batch) dimensions do not broadcast: {desc}") from None
    nworlds = 1
    for s in batch_shape:
        nworlds *= s

    pos = _to_kernel(pos, 2, batch_shape, nworlds)
    vel = _to_kernel(vel, 2, batch_shape, nworlds)
    pref = _to_kernel(pref, 2, batch_shape, nworlds)
    rad = _to_kernel(rad, 1, batch_shape, nworlds)
    spd = _to_kernel(spd, 1, batch_shape, nworlds)
    if sm is not None:
        sk = _to_kernel(sm, 2, batch_shape, nworlds).view(np.uint8)
        use_sees = True
    else:
        sk = _DUMMY_SEES
        use_sees = False
    return (
        pos,
        vel,
        pref,
        rad,
        spd,
        sk,
        use_sees,
        float(time_horizon),
        float(dt),
        float(neighbor_dist),
        min(int(max_neighbors), max(n - 1, 0)),
        batch_shape,
        nworlds,
        n,
    )


def orca_velocities(
    positions,
    velocities,
    pref_velocities,
    radii,
    max_speeds,
    *,
    time_horizon=5.0,
    dt=0.25,
    neighbor_dist=10.0,
    max_neighbors=10,
    sees=None,
) -> np.ndarray:
    """New ORCA velocities of all agents, as RVO2 2.0.3 computes them.

    Parameters
    ----------
    positions, velocities, pref_velocities : array_like, ``[..., n, 2]``
        Current positions (m), current velocities (m/s) and preferred
        velocities (m/s) of the ``n`` agents of each world.
    radii, max_speeds : array_like, ``[..., n]``
        Agent radii (m) and maximum speeds (m/s).  ``max_speed <= 0`` gives a
        zero velocity.
    time_horizon : float
        RVO2 ``timeHorizon`` (s) for agent-agent avoidance.
    dt : float
        Simulation time step (s); used for the already-colliding case.
    neighbor_dist : float
        Only agents at distance strictly below this (m) are considered.
    max_neighbors : int
        At most this many nearest agents are considered per agent.
    sees : array_like of bool, ``[..., n, n]``, optional
        ``sees[..., i, j]``: agent ``i`` takes agent ``j`` into account
        (default: everyone sees everyone).  The diagonal is ignored.  Use it to
        exclude padded/absent agents; their own outputs are finite but
        meaningless.

    All leading batch dimensions broadcast against each other (one world is a
    plain ``[n, 2]``).  Returns a new float64 array ``[*batch, n, 2]``.

    Raises
    ------
    ValueError
        If an argument has the wrong shape, the batch dimensions do not
        broadcast, or a scalar parameter is out of range.
    """
    (pos, vel, pref, rad, spd, sk, use_sees, th, dt_, nd, mn, batch_shape, nworlds, n) = _prepare(
        positions, velocities, pref_velocities, radii, max_speeds, sees, time_horizon, dt, neighbor_dist, max_neighbors
    )
    out = np.empty((nworlds, n, 2), dtype=_F64)
    _orca_kernel(pos, vel, pref, rad, spd, sk, use_sees, th, dt_, nd, mn, out, _DUMMY_INFO, _DUMMY_NBR, False)
    return out.reshape(batch_shape + (n, 2))


def _orca_velocities_info(
    positions,
    velocities,
    pref_velocities,
    radii,
    max_speeds,
    *,
    time_horizon=5.0,
    dt=0.25,
    neighbor_dist=10.0,
    max_neighbors=10,
    sees=None,
    return_neighbors=False,
):
    """Debug helper: like :func:`orca_velocities` but also returns per-agent
    branch information ``int64 [*batch, n, 3]``: number of neighbours used,
    number of those already colliding, and 1 if linearProgram3 ran.  With
    ``return_neighbors`` also the neighbour indices ``int64 [*batch, n, k]``
    (nearest first, -1 padded), where k = min(max_neighbors, n - 1)."""
    (pos, vel, pref, rad, spd, sk, use_sees, th, dt_, nd, mn, batch_shape, nworlds, n) = _prepare(
        positions, velocities, pref_velocities, radii, max_speeds, sees, time_horizon, dt, neighbor_dist, max_neighbors
    )
    out = np.empty((nworlds, n, 2), dtype=_F64)
    info = np.zeros((max(nworlds * n, 1), 3), dtype=np.int64)
    nbr = np.full((max(nworlds * n, 1), max(mn, 1)), -1, dtype=np.int64)
    _orca_kernel(pos, vel, pref, rad, spd, sk, use_sees, th, dt_, nd, mn, out, info, nbr, True)
    out = out.reshape(batch_shape + (n, 2))
    info = info[: nworlds * n].reshape(batch_shape + (n, 3))
    if return_neighbors:
        return out, info, nbr[: nworlds * n, :mn].reshape(batch_shape + (n, mn))
    return out, info


# --------------------------------------------------------------------------
# The ORCA human model
# --------------------------------------------------------------------------
def orca_settings(config: "CrowdNavConfig") -> dict:
    """The ORCA settings of a config as keyword arguments of :func:`orca_velocities` (time horizon,
    time step, neighbour distance and count): the humans and the ORCA robot use the same ones."""
    return dict(
        time_horizon=config.orca_time_horizon,
        dt=config.time_step,
        neighbor_dist=config.orca_neighbor_dist,
        max_neighbors=config.orca_max_neighbors,
    )


def preferred_velocities(position: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """ORCA preferred velocity ``[..., 2]`` (m/s): toward the goal, scaled to length 1 when longer.

    ``position``, ``goal``: ``[..., 2]`` in m (the reference code's ORCA policy: the preferred
    speed is the distance to the goal, at most 1 m/s).
    """
    d = goal - position
    norm = np.sqrt(np.sum(d * d, axis=-1, keepdims=True))
    return np.where(norm > 1.0, d / np.where(norm > 0, norm, 1.0), d)


def human_orca_velocities(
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
) -> np.ndarray:
    """The humans' next ORCA velocities ``[B, H, 2]`` among ``R`` robots (docs/settings.md, ORCA).

    Shapes: ``robot_pos``, ``robot_vel`` ``[B, R, 2]``; ``robot_radius``, ``robot_mask`` (robot
    present) ``[B, R]``; ``human_pos``, ``human_vel``, ``human_goal`` ``[B, H, 2]``;
    ``human_radius``, ``human_v_pref``, ``human_mask`` ``[B, H]``.

    Each present human sees the other present humans and, when ``config.robot_visible``, every
    present robot (with its current velocity); every radius is enlarged by
    ``orca_radius_margin`` + ``human_safety_space`` (as in the reference ORCA policy, a human
    enlarges every agent it sees, robots too); the max speed is the human's v_pref. Padded
    human slots get zero velocity. ORCA's agent order is the robots first, then the human slots.
    """
    c = config
    n, R = robot_pos.shape[:2]
    H = human_pos.shape[1]
    if H == 0:
        return np.zeros((n, 0, 2))
    pos = np.concatenate([robot_pos, human_pos], axis=1)
    vel = np.concatenate([robot_vel, human_vel], axis=1)
    pref = np.zeros_like(pos)
    pref[:, R:] = preferred_velocities(human_pos, human_goal)
    margin = c.orca_radius_margin + c.human_safety_space
    radii = np.concatenate([robot_radius + margin, human_radius + margin], axis=1)
    speeds = np.concatenate([np.zeros((n, R)), np.where(human_mask, human_v_pref, 0.0)], axis=1)
    sees = np.zeros((n, R + H, R + H), dtype=bool)
    sees[:, R:, R:] = human_mask[:, None, :] & human_mask[:, :, None]
    sees[:, R:, R:] &= ~np.eye(H, dtype=bool)
    if c.robot_visible:
        sees[:, R:, :R] = human_mask[:, :, None] & robot_mask[:, None, :]
    new = orca_velocities(pos, vel, pref, radii, speeds, sees=sees, **orca_settings(c))
    return np.where(human_mask[..., None], new[:, R:], 0.0)


class ORCAHumans(HumanModel):
    """``human_model="orca"``: every human is an RVO2 ORCA agent heading for its goal.

    The settings are the config's ``orca_*`` fields and ``human_safety_space``; see
    :func:`human_orca_velocities` for what each human sees.
    """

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
        return human_orca_velocities(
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
        )


register_human_model("orca", ORCAHumans)
