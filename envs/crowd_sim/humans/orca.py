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
``Agent::computeNewVelocity`` computes, optionally with static polygon
obstacles shared by all worlds.  It is a line-by-line float64 port of the C++
code (``pyrvo/src/Agent.cc``, the neighbour queries of ``KdTree.cc`` and, for
obstacles, ``RVOSimulator::addObstacle`` and ``KdTree::buildObstacleTree``),
compiled with numba so that one call handles a whole batch of worlds.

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
   Worlds with more than ``GRID_MIN_AGENTS`` agents find the same lists through
   a uniform grid (rings of cells, nearest first, until the ring is farther than
   the search range, which shrinks to the k-th distance once k are found, as
   RVO2's k-d tree query does): the cost per agent no longer grows with n.
   Candidates then arrive in cell order, so they are compared by
   ``(distance, index)``, which keeps exactly the list of the index-order scan.
   **Obstacle neighbours** (``computeObstacleNeighbors``): the polygons are
   stored as RVO2 stores them (one vertex per edge, its convexity flag, and the
   extra vertices RVO2's obstacle k-d tree inserts where it splits an edge;
   the tree is built once per obstacle set, in Python, and cached).  The tree
   is walked in RVO2's order and every edge that the agent sees from outside
   (strictly right of the directed edge) within ``time_horizon_obst *
   max_speed + radius`` is kept, nearest first; equal distances (two edges
   meeting at the nearest vertex) keep the walk's order, as in RVO2.
2. **Obstacle half-planes**, one per obstacle neighbour unless the lines so
   far already cover it (RVO2's "already covered" test): vertex or segment
   collision lines through the origin, else the nearest of left/right cut-off
   circle, cut-off line and legs (with RVO2's handling of non-convex vertices
   and "foreign" legs).  Obstacles are not reciprocal: the agent takes the
   whole correction.
   **Agent ORCA half-planes**, one per neighbour and in neighbour order, each a line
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
   into the agent half-planes from the failing line on (``RVO_EPSILON = 1e-5``
   decides when two lines count as parallel); the obstacle lines come first
   and stay hard constraints.

Shapes and units
----------------
``positions``, ``velocities``, ``pref_velocities`` are ``[..., n, 2]`` (m, m/s,
m/s), ``radii`` and ``max_speeds`` are ``[..., n]`` (m, m/s), ``sees`` is
``[..., n, n]`` bool; ``time_horizon``, ``time_horizon_obst`` and ``dt`` are
in s, ``neighbor_dist`` in m; ``obstacles`` is a list of ``[k, 2]`` polygons
(m, counter-clockwise; ``k = 2`` is a two-sided segment).  Leading batch dimensions are arbitrary (also none) and broadcast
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
* Obstacles: RVO2 accepts any vertex list; here polygons must be simple,
  counter-clockwise and non-degenerate (``ValueError`` otherwise).  An agent
  centre exactly on a vertex (RVO2: NaN) gets the collision line of the edge
  itself.  With float64 instead of float32 a few decisions near a threshold
  (RVO_EPSILON in the "already covered" test, the segment parameter against 0
  and 1, a distance against the radius, the order of two edges at equal
  distance) can go the other way, and an agent wedged between obstacles can
  have obstacle lines that leave (almost) no room, where ~1e-7 changes the
  answer; in random differential tests ~0.04 % of agents differ by more than
  1e-3 m/s (tests/test_orca_obstacles.py lists the categories).

Implementation notes
--------------------
The numba kernel works on C-contiguous ``float64`` arrays of fixed rank
(``[W, n, 2]`` / ``[W, n]`` / ``uint8 [W, n, n]``), where an input whose batch
part is all ones is passed with ``W = 1`` and indexed with a world stride of 0.
This keeps the compiled signature identical for every batch shape (one cached
compilation) and avoids materialising broadcast copies, e.g. of a shared
``sees`` mask.  The only per-call allocations are the output and a few
``max_neighbors``- and obstacle-sized scratch buffers inside the kernel.  The
obstacle arrays are passed as dummies of the same types when there are none,
so obstacles add no second compilation either.  The kernel is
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
def _lp3_obst(ld, lp, nlines, nobst, begin_line, radius, rx, ry, pd, pp):
    """linearProgram3: minimise the maximum violation of the lines from ``nobst`` on.

    The first ``nobst`` lines are obstacle lines: they are copied unchanged into every projected
    program (hard constraints, never relaxed).  ``pd``/``pp`` are scratch buffers for the
    projected lines (at least ``nlines`` rows)."""
    distance = 0.0
    for i in range(begin_line, nlines):
        dix = ld[i, 0]
        diy = ld[i, 1]
        pix = lp[i, 0]
        piy = lp[i, 1]
        if dix * (piy - ry) - diy * (pix - rx) > distance:
            # Result does not satisfy the constraint of line i.
            for j in range(nobst):
                pd[j, 0] = ld[j, 0]
                pd[j, 1] = ld[j, 1]
                pp[j, 0] = lp[j, 0]
                pp[j, 1] = lp[j, 1]
            nproj = nobst
            for j in range(nobst, i):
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


@njit(cache=True, error_model="numpy")
def _lp3(ld, lp, nlines, begin_line, radius, rx, ry, pd, pp):
    """linearProgram3 without obstacle lines (see :func:`_lp3_obst`)."""
    return _lp3_obst(ld, lp, nlines, 0, begin_line, radius, rx, ry, pd, pp)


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


# --------------------------------------------------------------------------
# Static obstacles (KdTree.cc obstacle query, Agent.cc obstacle ORCA lines).
# An obstacle vertex ``o`` is the edge from ``ob_pt[o]`` to ``ob_pt[ob_next[o]]``;
# ``ob_dir[o]`` is that edge's unit direction, ``ob_cvx[o]`` RVO2's isConvex_.
# The tree is stored as ``tr_obst`` (vertex of the node), ``tr_left``,
# ``tr_right`` (child nodes, -1 = none); node 0 is the root.
# --------------------------------------------------------------------------
@njit(cache=True, error_model="numpy")
def _obstacle_neighbors(xi, yi, range_sq, ob_pt, ob_next, tr_obst, tr_left, tr_right, on_d, on_j, st_node, st_state):
    """computeObstacleNeighbors: the obstacle edges within ``sqrt(range_sq)`` that the agent at
    ``(xi, yi)`` sees from their outer (right) side, nearest first, in ``on_j``.

    The tree is walked in RVO2's order (``queryObstacleTreeRecursive`` with an explicit stack) and
    the edges are inserted with a strict ``<``, so equal distances (two edges meeting at the
    nearest vertex) keep RVO2's order.  Returns the number of neighbours."""
    cnt = 0
    sp = 0
    st_node[0] = 0
    st_state[0] = 0
    sp = 1
    while sp > 0:
        sp -= 1
        node = st_node[sp]
        state = st_state[sp]
        o1 = tr_obst[node]
        o2 = ob_next[o1]
        ax = ob_pt[o1, 0]
        ay = ob_pt[o1, 1]
        bx = ob_pt[o2, 0]
        by = ob_pt[o2, 1]
        # leftOf(a, b, agent) = det(a - agent, b - a)
        left_of = (ax - xi) * (by - ay) - (ay - yi) * (bx - ax)
        if state == 0:
            # Visit the agent's side first, then come back to this node.
            st_node[sp] = node
            st_state[sp] = 1
            sp += 1
            child = tr_left[node] if left_of >= 0.0 else tr_right[node]
            if child >= 0:
                st_node[sp] = child
                st_state[sp] = 0
                sp += 1
            continue
        ex = bx - ax
        ey = by - ay
        dist_sq_line = left_of * left_of / (ex * ex + ey * ey)
        if dist_sq_line < range_sq:
            if left_of < 0.0:
                # insertObstacleNeighbor: distance to the segment.
                r = ((xi - ax) * ex + (yi - ay) * ey) / (ex * ex + ey * ey)
                if r < 0.0:
                    dx = xi - ax
                    dy = yi - ay
                elif r > 1.0:
                    dx = xi - bx
                    dy = yi - by
                else:
                    dx = xi - (ax + r * ex)
                    dy = yi - (ay + r * ey)
                dist_sq = dx * dx + dy * dy
                if dist_sq < range_sq:
                    k = cnt
                    cnt += 1
                    while k != 0 and dist_sq < on_d[k - 1]:
                        on_d[k] = on_d[k - 1]
                        on_j[k] = on_j[k - 1]
                        k -= 1
                    on_d[k] = dist_sq
                    on_j[k] = o1
            # Try the other side of the line.
            child = tr_right[node] if left_of >= 0.0 else tr_left[node]
            if child >= 0:
                st_node[sp] = child
                st_state[sp] = 0
                sp += 1
    return cnt


@njit(cache=True, inline="always", error_model="numpy")
def _perp_unit(rx, ry, fx, fy):
    """``normalize(Vector2(-r.y, r.x))``; ``(fx, fy)`` when ``r = 0`` (RVO2: NaN)."""
    ln = np.sqrt(rx * rx + ry * ry)
    if ln > 0.0:
        return -ry / ln, rx / ln
    return fx, fy


@njit(cache=True, error_model="numpy")
def _obstacle_lines(xi, yi, vxi, vyi, ri, inv_tho, on_j, n_on, ob_pt, ob_dir, ob_next, ob_prev, ob_cvx, ld, lp):
    """The obstacle ORCA lines of one agent (Agent::computeNewVelocity, first part), written to
    rows ``0 ..`` of ``ld``/``lp`` in the order of the neighbours ``on_j[:n_on]``.

    Returns the number of lines.  A line's left side is permitted."""
    nl = 0
    rsq = ri * ri
    inv_r = inv_tho * ri
    for q in range(n_on):
        o1 = on_j[q]
        o2 = ob_next[o1]
        r1x = ob_pt[o1, 0] - xi
        r1y = ob_pt[o1, 1] - yi
        r2x = ob_pt[o2, 0] - xi
        r2y = ob_pt[o2, 1] - yi

        # Already taken care of by a previous obstacle line?
        covered = False
        for j in range(nl):
            a1 = inv_tho * r1x - lp[j, 0]
            b1 = inv_tho * r1y - lp[j, 1]
            if a1 * ld[j, 1] - b1 * ld[j, 0] - inv_r >= -RVO_EPSILON:
                a2 = inv_tho * r2x - lp[j, 0]
                b2 = inv_tho * r2y - lp[j, 1]
                if a2 * ld[j, 1] - b2 * ld[j, 0] - inv_r >= -RVO_EPSILON:
                    covered = True
                    break
        if covered:
            continue

        dist_sq1 = r1x * r1x + r1y * r1y
        dist_sq2 = r2x * r2x + r2y * r2y
        ovx = ob_pt[o2, 0] - ob_pt[o1, 0]
        ovy = ob_pt[o2, 1] - ob_pt[o1, 1]
        s = (-r1x * ovx - r1y * ovy) / (ovx * ovx + ovy * ovy)
        dlx = -r1x - s * ovx
        dly = -r1y - s * ovy
        dist_sq_line = dlx * dlx + dly * dly

        if s < 0.0 and dist_sq1 <= rsq:
            # Collision with left vertex; ignored if non-convex.
            if ob_cvx[o1]:
                ld[nl, 0], ld[nl, 1] = _perp_unit(r1x, r1y, -ob_dir[o1, 0], -ob_dir[o1, 1])
                lp[nl, 0] = 0.0
                lp[nl, 1] = 0.0
                nl += 1
            continue
        if s > 1.0 and dist_sq2 <= rsq:
            # Collision with right vertex; ignored if non-convex or if the next edge handles it.
            if ob_cvx[o2] and r2x * ob_dir[o2, 1] - r2y * ob_dir[o2, 0] >= 0.0:
                ld[nl, 0], ld[nl, 1] = _perp_unit(r2x, r2y, -ob_dir[o1, 0], -ob_dir[o1, 1])
                lp[nl, 0] = 0.0
                lp[nl, 1] = 0.0
                nl += 1
            continue
        if s >= 0.0 and s <= 1.0 and dist_sq_line <= rsq:
            # Collision with the segment.
            ld[nl, 0] = -ob_dir[o1, 0]
            ld[nl, 1] = -ob_dir[o1, 1]
            lp[nl, 0] = 0.0
            lp[nl, 1] = 0.0
            nl += 1
            continue

        # No collision: legs.  Seen obliquely, both legs come from one vertex; at a non-convex
        # vertex the leg extends the cut-off line.
        if s < 0.0 and dist_sq_line <= rsq:
            if not ob_cvx[o1]:
                continue
            o2 = o1
            leg1 = np.sqrt(max(dist_sq1 - rsq, 0.0))
            llx = (r1x * leg1 - r1y * ri) / dist_sq1
            lly = (r1x * ri + r1y * leg1) / dist_sq1
            rlx = (r1x * leg1 + r1y * ri) / dist_sq1
            rly = (-r1x * ri + r1y * leg1) / dist_sq1
        elif s > 1.0 and dist_sq_line <= rsq:
            if not ob_cvx[o2]:
                continue
            o1 = o2
            leg2 = np.sqrt(max(dist_sq2 - rsq, 0.0))
            llx = (r2x * leg2 - r2y * ri) / dist_sq2
            lly = (r2x * ri + r2y * leg2) / dist_sq2
            rlx = (r2x * leg2 + r2y * ri) / dist_sq2
            rly = (-r2x * ri + r2y * leg2) / dist_sq2
        else:
            if ob_cvx[o1]:
                leg1 = np.sqrt(max(dist_sq1 - rsq, 0.0))
                llx = (r1x * leg1 - r1y * ri) / dist_sq1
                lly = (r1x * ri + r1y * leg1) / dist_sq1
            else:
                llx = -ob_dir[o1, 0]
                lly = -ob_dir[o1, 1]
            if ob_cvx[o2]:
                leg2 = np.sqrt(max(dist_sq2 - rsq, 0.0))
                rlx = (r2x * leg2 + r2y * ri) / dist_sq2
                rly = (-r2x * ri + r2y * leg2) / dist_sq2
            else:
                rlx = ob_dir[o1, 0]
                rly = ob_dir[o1, 1]

        # A leg at a convex vertex never points into the neighbouring edge: take that edge's
        # cut-off line instead; a velocity projected on such a "foreign" leg adds no line.
        left_nb = ob_prev[o1]
        left_foreign = False
        right_foreign = False
        if ob_cvx[o1] and llx * (-ob_dir[left_nb, 1]) - lly * (-ob_dir[left_nb, 0]) >= 0.0:
            llx = -ob_dir[left_nb, 0]
            lly = -ob_dir[left_nb, 1]
            left_foreign = True
        if ob_cvx[o2] and rlx * ob_dir[o2, 1] - rly * ob_dir[o2, 0] <= 0.0:
            rlx = ob_dir[o2, 0]
            rly = ob_dir[o2, 1]
            right_foreign = True

        # Cut-off centres.
        lcx = inv_tho * (ob_pt[o1, 0] - xi)
        lcy = inv_tho * (ob_pt[o1, 1] - yi)
        rcx = inv_tho * (ob_pt[o2, 0] - xi)
        rcy = inv_tho * (ob_pt[o2, 1] - yi)
        cvx = rcx - lcx
        cvy = rcy - lcy
        same = o1 == o2
        if same:
            t = 0.5
        else:
            t = ((vxi - lcx) * cvx + (vyi - lcy) * cvy) / (cvx * cvx + cvy * cvy)
        t_left = (vxi - lcx) * llx + (vyi - lcy) * lly
        t_right = (vxi - rcx) * rlx + (vyi - rcy) * rly

        if (t < 0.0 and t_left < 0.0) or (same and t_left < 0.0 and t_right < 0.0):
            # Project on the left cut-off circle (t_left < 0 implies v != left cut-off).
            wx = vxi - lcx
            wy = vyi - lcy
            wl = np.sqrt(wx * wx + wy * wy)
            uwx = wx / wl
            uwy = wy / wl
            ld[nl, 0] = uwy
            ld[nl, 1] = -uwx
            lp[nl, 0] = lcx + inv_r * uwx
            lp[nl, 1] = lcy + inv_r * uwy
            nl += 1
            continue
        if t > 1.0 and t_right < 0.0:
            # Project on the right cut-off circle.
            wx = vxi - rcx
            wy = vyi - rcy
            wl = np.sqrt(wx * wx + wy * wy)
            uwx = wx / wl
            uwy = wy / wl
            ld[nl, 0] = uwy
            ld[nl, 1] = -uwx
            lp[nl, 0] = rcx + inv_r * uwx
            lp[nl, 1] = rcy + inv_r * uwy
            nl += 1
            continue

        # Project on the left leg, the right leg or the cut-off line, whichever is closest.
        if t < 0.0 or t > 1.0 or same:
            dsq_cut = np.inf
        else:
            ex = vxi - (lcx + t * cvx)
            ey = vyi - (lcy + t * cvy)
            dsq_cut = ex * ex + ey * ey
        if t_left < 0.0:
            dsq_left = np.inf
        else:
            ex = vxi - (lcx + t_left * llx)
            ey = vyi - (lcy + t_left * lly)
            dsq_left = ex * ex + ey * ey
        if t_right < 0.0:
            dsq_right = np.inf
        else:
            ex = vxi - (rcx + t_right * rlx)
            ey = vyi - (rcy + t_right * rly)
            dsq_right = ex * ex + ey * ey

        if dsq_cut <= dsq_left and dsq_cut <= dsq_right:
            # Cut-off line.
            dx = -ob_dir[o1, 0]
            dy = -ob_dir[o1, 1]
            ld[nl, 0] = dx
            ld[nl, 1] = dy
            lp[nl, 0] = lcx + inv_r * -dy
            lp[nl, 1] = lcy + inv_r * dx
            nl += 1
            continue
        if dsq_left <= dsq_right:
            # Left leg.
            if left_foreign:
                continue
            ld[nl, 0] = llx
            ld[nl, 1] = lly
            lp[nl, 0] = lcx + inv_r * -lly
            lp[nl, 1] = lcy + inv_r * llx
            nl += 1
            continue
        # Right leg.
        if right_foreign:
            continue
        dx = -rlx
        dy = -rly
        ld[nl, 0] = dx
        ld[nl, 1] = dy
        lp[nl, 0] = rcx + inv_r * -dy
        lp[nl, 1] = rcy + inv_r * dx
        nl += 1
    return nl


#: Worlds with more agents than this search neighbours through a grid (:func:`_build_grid`);
#: smaller ones scan every agent (faster in dense scenes up to ~50 agents, where the grid finds
#: almost everyone in range anyway).
GRID_MIN_AGENTS = 32
#: Agents per grid cell on average.
GRID_CELL_AGENTS = 2.0


@njit(cache=True, error_model="numpy")
def _build_grid(pos, wp, n, vis, wvis, use_vis, cell_start, items):
    """A uniform grid over the candidate agents of world ``wp`` (all, or those with ``vis``).

    Cells hold ~GRID_CELL_AGENTS agents (side ``sqrt(GRID_CELL_AGENTS * area / m)``, at most
    ``4 m + 1`` cells per axis) and are
    filled by a counting sort into ``items`` (``cell_start``: ``[gx * gy + 1]`` offsets, grown when
    too small).  Returns ``(ok, xmin, ymin, cs, gx, gy, cell_start)``; ``ok`` is False when a
    coordinate is not finite or too large for cell indices (the caller then scans)."""
    m = 0
    xmin = np.inf
    ymin = np.inf
    xmax = -np.inf
    ymax = -np.inf
    for j in range(n):
        if use_vis and vis[wvis, j] == 0:
            continue
        x = pos[wp, j, 0]
        y = pos[wp, j, 1]
        if not (abs(x) < 1e12 and abs(y) < 1e12):
            return False, 0.0, 0.0, 1.0, 0, 0, cell_start
        xmin = min(xmin, x)
        xmax = max(xmax, x)
        ymin = min(ymin, y)
        ymax = max(ymax, y)
        m += 1
    if m == 0:
        return False, 0.0, 0.0, 1.0, 0, 0, cell_start
    wx = xmax - xmin
    wy = ymax - ymin
    area = wx * wy
    cs = np.sqrt(GRID_CELL_AGENTS * area / m) if area > 0.0 else GRID_CELL_AGENTS * max(wx, wy) / m
    cs = max(cs, max(wx, wy) / (4.0 * m))
    scale = max(max(abs(xmin), abs(xmax)), max(abs(ymin), abs(ymax)))
    cs = max(cs, 1e-6 * max(scale, 1.0))  # far above rounding of the coordinates
    gx = int(wx / cs) + 1
    gy = int(wy / cs) + 1
    ncell = gx * gy
    if cell_start.shape[0] < ncell + 1:
        cell_start = np.empty(2 * ncell + 1, dtype=np.int64)
    for c in range(ncell + 1):
        cell_start[c] = 0
    inv = 1.0 / cs
    for j in range(n):
        if use_vis and vis[wvis, j] == 0:
            continue
        cx = min(int((pos[wp, j, 0] - xmin) * inv), gx - 1)
        cy = min(int((pos[wp, j, 1] - ymin) * inv), gy - 1)
        cell_start[cy * gx + cx + 1] += 1
    for c in range(ncell):
        cell_start[c + 1] += cell_start[c]
    # Fill each cell in index order; cell_start[c] ends as the start of cell c + 1, then shift.
    for j in range(n):
        if use_vis and vis[wvis, j] == 0:
            continue
        cx = min(int((pos[wp, j, 0] - xmin) * inv), gx - 1)
        cy = min(int((pos[wp, j, 1] - ymin) * inv), gy - 1)
        c = cy * gx + cx
        items[cell_start[c]] = j
        cell_start[c] += 1
    for c in range(ncell, 0, -1):
        cell_start[c] = cell_start[c - 1]
    cell_start[0] = 0
    return True, xmin, ymin, cs, gx, gy, cell_start


@njit(cache=True, error_model="numpy")
def _grid_neighbors(
    i, xi, yi, pos, wp, sees, wm, use_sees, kmax, range_sq0, xmin, ymin, cs, gx, gy, cell_start, items, nb_d, nb_j
):
    """computeNeighbors through the grid: rings of cells around agent ``i``'s, nearest ring first,
    until the distance from the agent to a ring exceeds the search range (``neighbor_dist``, or
    the k-th distance once ``kmax`` are found, as RVO2's k-d tree shrinks it).

    Candidates come in cell order, not index order, so a candidate is kept when its
    ``(dist_sq, j)`` is lexicographically among the ``kmax`` smallest with ``dist_sq`` below
    ``neighbor_dist**2``: exactly the list that RVO2's insertion rule builds from the index-order
    scan (strict ``<``, so equal distances keep index order and a full list refuses a candidate
    at exactly its k-th distance).  Returns the count, or -1 when agent ``i`` is too far from
    the grid for cell indices (the caller then scans)."""
    fx = (xi - xmin) / cs
    fy = (yi - ymin) / cs
    if not (abs(fx) < 1e9 and abs(fy) < 1e9):
        return -1
    ci = int(np.floor(fx))
    cj = int(np.floor(fy))
    r_lo = max(max(0, -ci), max(ci - (gx - 1), max(-cj, cj - (gy - 1))))
    r_hi = max(max(ci, gx - 1 - ci), max(cj, gy - 1 - cj))
    margin = 1e-6  # in cells: covers rounding in the cell indices
    cnt = 0
    range_sq = range_sq0
    for r in range(r_lo, r_hi + 1):
        if r >= 1:
            # Distance (in cells) from the agent to the outside of the (2r - 1)-cell box around
            # its cell, where ring r starts.
            gap = min(min(fx - (ci - r + 1), (ci + r) - fx), min(fy - (cj - r + 1), (cj + r) - fy)) - margin
            if gap > 0.0 and gap * gap * cs * cs > range_sq:
                break
        y0 = max(cj - r, 0)
        y1 = min(cj + r, gy - 1)
        x0 = max(ci - r, 0)
        x1 = min(ci + r, gx - 1)
        for cy in range(y0, y1 + 1):
            edge = cy == cj - r or cy == cj + r
            cx = x0 if edge else ci - r
            step = 1 if edge else 2 * r
            while cx <= x1:
                if cx >= x0:
                    c = cy * gx + cx
                    for t in range(cell_start[c], cell_start[c + 1]):
                        j = items[t]
                        if j == i:
                            continue
                        if use_sees and sees[wm, i, j] == 0:
                            continue
                        ddx = xi - pos[wp, j, 0]
                        ddy = yi - pos[wp, j, 1]
                        dist_sq = ddx * ddx + ddy * ddy
                        if cnt < kmax:
                            if not dist_sq < range_sq0:
                                continue
                            cnt += 1
                            k = cnt - 1
                        else:
                            if not (dist_sq < range_sq or (dist_sq == range_sq and j < nb_j[kmax - 1])):
                                continue
                            k = kmax - 1
                        while k != 0 and (dist_sq < nb_d[k - 1] or (dist_sq == nb_d[k - 1] and j < nb_j[k - 1])):
                            nb_d[k] = nb_d[k - 1]
                            nb_j[k] = nb_j[k - 1]
                            k -= 1
                        nb_d[k] = dist_sq
                        nb_j[k] = j
                        if cnt == kmax:
                            range_sq = nb_d[kmax - 1]
                cx += step
    return cnt


@njit(cache=True, error_model="numpy")
def _world_neighbors(
    pos, wp, n, sees, wm, use_sees, vis, wvis, use_vis, speeds, ws, kmax, range_sq0, nb_d, nb_j, nbt_j,
    nbt_cnt, cell_start, items,
):  # fmt: skip
    """computeNeighbors for every agent of one world that moves (max speed > 0): ``nbt_cnt[i]``
    neighbours in ``nbt_j[i]``, nearest first.  Agent ``j`` is a candidate of agent ``i`` when
    ``sees[wm, i, j]`` (if ``use_sees``) and ``vis[wvis, j]`` (if ``use_vis``).  Scans every agent
    in index order with RVO2's insertion rule, or, above ``GRID_MIN_AGENTS`` agents, searches a
    grid (:func:`_grid_neighbors`, the same lists).  Returns the (possibly grown) ``cell_start``."""
    use_grid = False
    xmin = 0.0
    ymin = 0.0
    cs = 1.0
    gx = 0
    gy = 0
    if kmax > 0 and n > GRID_MIN_AGENTS:
        use_grid, xmin, ymin, cs, gx, gy, cell_start = _build_grid(pos, wp, n, vis, wvis, use_vis, cell_start, items)
    for i in range(n):
        nbt_cnt[i] = 0
        if kmax == 0 or speeds[ws, i] <= 0.0:
            continue
        xi = pos[wp, i, 0]
        yi = pos[wp, i, 1]
        cnt = -1
        if use_grid:
            cnt = _grid_neighbors(
                i, xi, yi, pos, wp, sees, wm, use_sees, kmax, range_sq0, xmin, ymin, cs, gx, gy, cell_start, items,
                nb_d, nb_j,
            )  # fmt: skip
        if cnt < 0:
            cnt = 0
            range_sq = range_sq0
            for j in range(n):
                if j == i:
                    continue
                if use_sees and sees[wm, i, j] == 0:
                    continue
                if use_vis and vis[wvis, j] == 0:
                    continue
                ddx = xi - pos[wp, j, 0]
                ddy = yi - pos[wp, j, 1]
                # insertAgentNeighbor, written out (an inlined helper returning a tuple was slower)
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
        nbt_cnt[i] = cnt
        for k in range(cnt):
            nbt_j[i, k] = nb_j[k]
    return cell_start


@njit(cache=True, error_model="numpy")
def _orca_worlds(
    s_pos,
    s_vel,
    s_pref,
    s_rad,
    s_spd,
    s_see,
    pos,
    vel,
    pref,
    radii,
    speeds,
    sees,
    use_sees,
    vis,
    s_vis,
    use_vis,
    inv_th,
    inv_dt,
    range_sq0,
    kmax,
    n_obst,
    time_horizon_obst,
    ob_pt,
    ob_dir,
    ob_next,
    ob_prev,
    ob_cvx,
    tr_obst,
    tr_left,
    tr_right,
    out,
    info,
    nbr,
    onbr,
    lines,
    record,
):
    """ORCA for every agent of every world (see :func:`_orca_kernel`; ``s_*`` are 1 for an input
    with one row per world, 0 for one shared by all).  Agent ``j`` is a neighbour candidate of
    agent ``i`` when ``sees[., i, j]`` (if ``use_sees``) and ``vis[., j]`` (if ``use_vis``).
    The scratch buffers are allocated here, once per call: local arrays let the compiler keep
    the agents' values in registers (passed-in buffers may alias the inputs, and cost ~1.6x)."""
    n = out.shape[1]
    nb_cap = max(kmax, 1)
    nb_d = np.empty(nb_cap)
    nb_j = np.empty(nb_cap, dtype=np.int64)
    cap = max(kmax + n_obst, 1)
    ld = np.empty((cap, 2))
    lp = np.empty((cap, 2))
    pd = np.empty((cap, 2))
    pp = np.empty((cap, 2))
    ob_cap = max(n_obst, 1)
    on_d = np.empty(ob_cap)
    on_j = np.empty(ob_cap, dtype=np.int64)
    st_node = np.empty(2 * ob_cap + 2, dtype=np.int64)
    st_state = np.empty(2 * ob_cap + 2, dtype=np.int64)
    cell_start = np.empty(8 * n + 2, dtype=np.int64)
    items = np.empty(max(n, 1), dtype=np.int64)
    nbt_j = np.empty((max(n, 1), nb_cap), dtype=np.int64)
    nbt_cnt = np.zeros(max(n, 1), dtype=np.int64)
    inv_tho = 1.0 / time_horizon_obst
    for w in range(out.shape[0]):
        wp = w * s_pos
        wv = w * s_vel
        wf = w * s_pref
        wr = w * s_rad
        ws = w * s_spd
        wm = w * s_see
        wvis = w * s_vis
        wo = w
        # Large worlds: every agent's neighbours first, through a grid (_world_neighbors); small
        # ones scan in the agent loop below, as RVO2's insertion rule reads.
        use_table = kmax > 0 and n > GRID_MIN_AGENTS
        if use_table:
            cell_start = _world_neighbors(
                pos, wp, n, sees, wm, use_sees, vis, wvis, use_vis, speeds, ws, kmax, range_sq0,
                nb_d, nb_j, nbt_j, nbt_cnt, cell_start, items,
            )  # fmt: skip
        for i in range(n):
            max_speed = speeds[ws, i]
            if max_speed <= 0.0:
                # RVO2 returns 0 up to rounding (or NaN if degenerate).
                out[wo, i, 0] = 0.0
                out[wo, i, 1] = 0.0
                if record:
                    for c in range(5):
                        info[wo * n + i, c] = 0
                continue
            xi = pos[wp, i, 0]
            yi = pos[wp, i, 1]
            vxi = vel[wv, i, 0]
            vyi = vel[wv, i, 1]
            ri = radii[wr, i]
            # ---- computeNeighbors / insertAgentNeighbor -------------------
            cnt = 0
            if use_table:
                cnt = nbt_cnt[i]
                for k in range(cnt):
                    nb_j[k] = nbt_j[i, k]
            elif kmax > 0:
                range_sq = range_sq0
                for j in range(n):
                    if j == i:
                        continue
                    if use_sees and sees[wm, i, j] == 0:
                        continue
                    if use_vis and vis[wvis, j] == 0:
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
                    nbr[wo * n + i, k] = nb_j[k]

            # ---- obstacle neighbours and ORCA lines (placed first) ----------
            n_on = 0
            nobst = 0
            if n_obst > 0:
                obst_range = time_horizon_obst * max_speed + ri
                n_on = _obstacle_neighbors(
                    xi,
                    yi,
                    obst_range * obst_range,
                    ob_pt,
                    ob_next,
                    tr_obst,
                    tr_left,
                    tr_right,
                    on_d,
                    on_j,
                    st_node,
                    st_state,
                )
                nobst = _obstacle_lines(
                    xi, yi, vxi, vyi, ri, inv_tho, on_j, n_on, ob_pt, ob_dir, ob_next, ob_prev, ob_cvx, ld, lp
                )
                if record:
                    for k in range(n_on):
                        onbr[wo * n + i, k] = on_j[k]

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
                ld[nobst + k, 0] = dirx
                ld[nobst + k, 1] = diry
                lp[nobst + k, 0] = vxi + 0.5 * ux
                lp[nobst + k, 1] = vyi + 0.5 * uy

            # ---- linear programs -------------------------------------------
            nlines = nobst + cnt
            fail, rx, ry = _lp2(ld, lp, nlines, max_speed, pref[wf, i, 0], pref[wf, i, 1], False)
            lp3 = 0
            if fail < nlines:
                lp3 = 1
                # The obstacle lines stay hard constraints (RVO2's numObstLines).
                rx, ry = _lp3_obst(ld, lp, nlines, nobst, fail, max_speed, rx, ry, pd, pp)
                # linearProgram3 on almost parallel lines loses precision (see "Differences from
                # RVO2"): its result can leave the max-speed disc by up to ~3e-5 relative. Project
                # it back when it is beyond rounding (1e-9), so |v| <= max_speed always holds.
                sp2 = rx * rx + ry * ry
                if sp2 > max_speed * max_speed * SPEED_SLACK_SQ:
                    scale = max_speed / np.sqrt(sp2)
                    rx *= scale
                    ry *= scale
            out[wo, i, 0] = rx
            out[wo, i, 1] = ry
            if record:
                info[wo * n + i, 0] = cnt
                info[wo * n + i, 1] = ncoll
                info[wo * n + i, 2] = lp3
                info[wo * n + i, 3] = n_on
                info[wo * n + i, 4] = nobst
                for k in range(nlines):
                    lines[wo * n + i, k, 0] = ld[k, 0]
                    lines[wo * n + i, k, 1] = ld[k, 1]
                    lines[wo * n + i, k, 2] = lp[k, 0]
                    lines[wo * n + i, k, 3] = lp[k, 1]
    return cell_start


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
    n_obst,
    time_horizon_obst,
    ob_pt,
    ob_dir,
    ob_next,
    ob_prev,
    ob_cvx,
    tr_obst,
    tr_left,
    tr_right,
    out,
    info,
    nbr,
    onbr,
    lines,
    record,
):
    """ORCA for all agents of all worlds.

    pos/vel/pref: float64 [Wx, n, 2], radii/speeds: float64 [Wx, n],
    sees: uint8 [Wx, n, n] (ignored unless use_sees), out: float64 [W, n, 2].
    Each input's Wx is either W or 1 (broadcast with world stride 0).
    n_obst: number of obstacle edges (0: none; the ob_*/tr_* arrays are then
    dummies), shared by all worlds; ob_pt/ob_dir: float64 [V, 2], ob_next/
    ob_prev: int64 [V], ob_cvx: uint8 [V], tr_*: int64 [V] (see
    _obstacle_neighbors).
    Only written when record: info: int64 [W*n, 5]: number of neighbours,
    number of colliding neighbours, 1 if linearProgram3 ran, number of
    obstacle neighbours, number of obstacle lines; nbr: int64 [W*n, >= k]
    neighbour indices, nearest first; onbr: int64 [W*n, >= V] obstacle
    neighbours (vertex ids), nearest first; lines: float64 [W*n, >= V + k, 4]
    the ORCA lines (direction, point), obstacle lines first.
    """
    n = out.shape[1]
    kmax = min(max_neighbors, n - 1)
    if kmax < 0:
        kmax = 0
    vis = np.ones((1, 1), dtype=np.uint8)

    inv_th = 1.0 / time_horizon
    inv_dt = 1.0 / dt
    range_sq0 = neighbor_dist * neighbor_dist
    s_pos = 1 if pos.shape[0] > 1 else 0
    s_vel = 1 if vel.shape[0] > 1 else 0
    s_pref = 1 if pref.shape[0] > 1 else 0
    s_rad = 1 if radii.shape[0] > 1 else 0
    s_spd = 1 if speeds.shape[0] > 1 else 0
    s_see = 1 if sees.shape[0] > 1 else 0

    _orca_worlds(
        s_pos,
        s_vel,
        s_pref,
        s_rad,
        s_spd,
        s_see,
        pos,
        vel,
        pref,
        radii,
        speeds,
        sees,
        use_sees,
        vis,
        0,
        False,
        inv_th,
        inv_dt,
        range_sq0,
        kmax,
        n_obst,
        time_horizon_obst,
        ob_pt,
        ob_dir,
        ob_next,
        ob_prev,
        ob_cvx,
        tr_obst,
        tr_left,
        tr_right,
        out,
        info,
        nbr,
        onbr,
        lines,
        record,
    )


# --------------------------------------------------------------------------
# numpy-level wrapper
# --------------------------------------------------------------------------
_F64 = np.dtype(np.float64)
_DUMMY_SEES = np.ones((1, 1, 1), dtype=np.uint8)
_DUMMY_INFO = np.zeros((1, 5), dtype=np.int64)
_DUMMY_NBR = np.zeros((1, 1), dtype=np.int64)
_DUMMY_LINES = np.zeros((1, 1, 4), dtype=np.float64)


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


# --------------------------------------------------------------------------
# Static obstacles: validation, RVO2's addObstacle and buildObstacleTree
# --------------------------------------------------------------------------
class _Obstacles:
    """The processed obstacles of one ``obstacles`` argument, as RVO2 holds them after
    ``addObstacle`` for each polygon and ``processObstacles``: vertex (= edge) arrays, including
    the vertices the k-d tree inserts where it splits an edge, and the tree."""

    __slots__ = ("n", "point", "direction", "next", "prev", "convex", "tree_obst", "tree_left", "tree_right")


def _validate_polygon(poly, q):
    """``obstacles[q]`` as a float64 ``[k, 2]`` array, or a one-line ValueError."""
    name = f"obstacles[{q}]"
    try:
        a = np.array(poly, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array [k, 2] of vertices: {exc}") from None
    if a.ndim != 2 or a.shape[1] != 2 or a.shape[0] < 2:
        raise ValueError(f"{name} must have shape [k, 2] with k >= 2 vertices, got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} has non-finite vertex coordinates")
    k = a.shape[0]
    eq = (a[:, None, :] == a[None, :, :]).all(-1) & ~np.eye(k, dtype=bool)
    if eq.any():
        i, j = np.argwhere(eq)[0]
        raise ValueError(f"{name} repeats a vertex (vertices {i} and {j} are equal)")
    if k == 2:
        return a  # one two-sided segment
    # Orientation of every vertex against every edge: o[i, m] = det(b_i - a_i, p_m - a_i).
    b = np.roll(a, -1, axis=0)
    e = b - a
    rel = a[None, :, :] - a[:, None, :]
    o = e[:, None, 0] * rel[..., 1] - e[:, None, 1] * rel[..., 0]
    if not (o != 0.0).any():
        raise ValueError(f"{name} has zero area (all its vertices lie on one line)")
    # Self-intersection: edges i and j (i < j) must meet only at a shared vertex.
    nxt = (np.arange(k) + 1) % k
    o_a = o  # o_a[i, j]: vertex a_j against edge i
    o_b = o[:, nxt]  # vertex b_j = a_{j+1} against edge i

    def on_seg(i, pt):  # pt (collinear with edge i) within edge i's bounding box
        lo = np.minimum(a[i], b[i])
        hi = np.maximum(a[i], b[i])
        return ((pt >= lo) & (pt <= hi)).all(-1)

    ii, jj = np.triu_indices(k, 1)
    adjacent = (jj == ii + 1) | ((ii == 0) & (jj == k - 1))
    d1, d2 = o_a[ii, jj], o_b[ii, jj]  # edge j's ends against edge i
    d3, d4 = o_a[jj, ii], o_b[jj, ii]  # edge i's ends against edge j
    cross = (d1 * d2 < 0) & (d3 * d4 < 0)
    touch = (
        ((d1 == 0) & on_seg(ii, a[jj]))
        | ((d2 == 0) & on_seg(ii, b[jj]))
        | ((d3 == 0) & on_seg(jj, a[ii]))
        | ((d4 == 0) & on_seg(jj, b[ii]))
    )
    bad = ~adjacent & (cross | touch)
    # Adjacent edges share one vertex; they overlap when the polygon folds back along a line.
    ia = np.arange(k)
    ib = nxt
    fold = (o_b[ia, ib] == 0) & (np.einsum("ij,ij->i", a - b, b[ib] - b) > 0)
    if bad.any() or fold.any():
        if bad.any():
            i, j = ii[bad][0], jj[bad][0]
        else:
            i = ia[fold][0]
            i, j = i, ib[i]
        raise ValueError(f"{name} is self-intersecting (edges {i} and {j} meet); give a simple polygon")
    area2 = float(np.sum(a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1]))
    if area2 < 0.0:
        raise ValueError(
            f"{name} is in clockwise order; reverse its vertices (obstacles are counter-clockwise, as in RVO2)"
        )
    if area2 == 0.0:
        raise ValueError(f"{name} has zero area")
    return a


def _left_of(ax, ay, bx, by, px, py):
    """RVO2's leftOf(a, b, p) = det(a - p, b - a): > 0 when p is left of the line a -> b."""
    return (ax - px) * (by - ay) - (ay - py) * (bx - ax)


def _build_obstacles(polys):
    """RVO2's addObstacle for each polygon, then buildObstacleTree (which splits edges)."""
    point, nxt, prv, direction, convex = [], [], [], [], []
    for a in polys:
        k = a.shape[0]
        base = len(point)
        for i in range(k):
            p0, p1, pm = a[i], a[(i + 1) % k], a[i - 1]
            d = p1 - p0
            point.append((float(p0[0]), float(p0[1])))
            nxt.append(base + (i + 1) % k)
            prv.append(base + (i - 1) % k)
            direction.append(tuple(d / np.sqrt(d[0] * d[0] + d[1] * d[1])))
            # A segment's two vertices are convex; a polygon's vertex when its edges turn left.
            convex.append(k == 2 or _left_of(pm[0], pm[1], p0[0], p0[1], p1[0], p1[1]) >= 0.0)
    tree_obst, tree_left, tree_right = [], [], []
    eps = RVO_EPSILON

    def build(obs):
        if not obs:
            return -1
        node = len(tree_obst)
        tree_obst.append(-1)
        tree_left.append(-1)
        tree_right.append(-1)
        m = len(obs)
        pa = np.array([point[o] for o in obs])
        pb = np.array([point[nxt[o]] for o in obs])
        # j1[i, j], j2[i, j]: edge j's ends against edge i's line.
        ex = pb[:, 0] - pa[:, 0]
        ey = pb[:, 1] - pa[:, 1]
        j1 = (pa[:, None, 0] - pa[None, :, 0]) * ey[:, None] - (pa[:, None, 1] - pa[None, :, 1]) * ex[:, None]
        j2 = (pa[:, None, 0] - pb[None, :, 0]) * ey[:, None] - (pa[:, None, 1] - pb[None, :, 1]) * ex[:, None]
        left = (j1 >= -eps) & (j2 >= -eps)
        right = ~left & (j1 <= eps) & (j2 <= eps)
        split = ~left & ~right
        off = ~np.eye(m, dtype=bool)
        nl = ((left | split) & off).sum(1)
        nr = ((right | split) & off).sum(1)
        # The first edge with the smallest (larger side, smaller side); RVO2's early exit of this
        # search only skips candidates that cannot win.
        key = np.maximum(nl, nr) * (m + 1) + np.minimum(nl, nr)
        i = int(np.argmin(key))
        oi = obs[i]
        i1x, i1y = point[oi]
        i2x, i2y = point[nxt[oi]]
        lefts, rights = [], []
        for j in range(m):
            if j == i:
                continue
            oj = obs[j]
            if left[i, j]:
                lefts.append(oj)
            elif right[i, j]:
                rights.append(oj)
            else:
                # Split edge j where it crosses edge i's line.
                j1x, j1y = point[oj]
                oj2 = nxt[oj]
                j2x, j2y = point[oj2]
                t = ((i2x - i1x) * (j1y - i1y) - (i2y - i1y) * (j1x - i1x)) / (
                    (i2x - i1x) * (j1y - j2y) - (i2y - i1y) * (j1x - j2x)
                )
                new = len(point)
                point.append((j1x + t * (j2x - j1x), j1y + t * (j2y - j1y)))
                direction.append(direction[oj])
                nxt.append(oj2)
                prv.append(oj)
                convex.append(True)
                nxt[oj] = new
                prv[oj2] = new
                if j1[i, j] > 0.0:
                    lefts.append(oj)
                    rights.append(new)
                else:
                    rights.append(oj)
                    lefts.append(new)
        tree_obst[node] = oi
        tree_left[node] = build(lefts)
        tree_right[node] = build(rights)
        return node

    build(list(range(len(point))))
    ob = _Obstacles()
    ob.n = len(point)
    ob.point = np.array(point, dtype=np.float64).reshape(-1, 2)
    ob.direction = np.array(direction, dtype=np.float64).reshape(-1, 2)
    ob.next = np.array(nxt, dtype=np.int64)
    ob.prev = np.array(prv, dtype=np.int64)
    ob.convex = np.array(convex, dtype=np.uint8)
    ob.tree_obst = np.array(tree_obst, dtype=np.int64)
    ob.tree_left = np.array(tree_left, dtype=np.int64)
    ob.tree_right = np.array(tree_right, dtype=np.int64)
    return ob


_NO_OBSTACLES = _Obstacles()
_NO_OBSTACLES.n = 0
_NO_OBSTACLES.point = np.zeros((1, 2))
_NO_OBSTACLES.direction = np.zeros((1, 2))
_NO_OBSTACLES.next = np.zeros(1, dtype=np.int64)
_NO_OBSTACLES.prev = np.zeros(1, dtype=np.int64)
_NO_OBSTACLES.convex = np.zeros(1, dtype=np.uint8)
_NO_OBSTACLES.tree_obst = np.zeros(1, dtype=np.int64)
_NO_OBSTACLES.tree_left = np.full(1, -1, dtype=np.int64)
_NO_OBSTACLES.tree_right = np.full(1, -1, dtype=np.int64)

#: Processed obstacle sets by the bytes of their polygons (a simulation passes the same obstacles
#: at every step; building the tree is Python code, the query is in the kernel).
_OBSTACLE_CACHE: dict = {}
_OBSTACLE_CACHE_SIZE = 16


def _prepare_obstacles(obstacles):
    """Validate ``obstacles`` (a list of polygons) and return the processed :class:`_Obstacles`."""
    if obstacles is None:
        return _NO_OBSTACLES
    if isinstance(obstacles, np.ndarray) and obstacles.ndim == 2:
        raise ValueError("obstacles must be a list of polygons [k, 2]; wrap a single polygon in a list")
    try:
        items = list(obstacles)
    except TypeError:
        raise ValueError(
            f"obstacles must be a list of polygons [k, 2] or None, got {type(obstacles).__name__}"
        ) from None
    if not items:
        return _NO_OBSTACLES
    try:
        key = tuple((a.shape, a.tobytes()) for a in (np.asarray(p, dtype=np.float64) for p in items))
    except (TypeError, ValueError):
        key = None  # not numeric: _validate_polygon says why
    ob = _OBSTACLE_CACHE.get(key) if key is not None else None
    if ob is None:
        # Validated only when new: a cached set passed validation with these very bytes.
        polys = [_validate_polygon(poly, q) for q, poly in enumerate(items)]
        key = tuple((a.shape, a.tobytes()) for a in polys)
        ob = _build_obstacles(polys)
        if len(_OBSTACLE_CACHE) >= _OBSTACLE_CACHE_SIZE:
            _OBSTACLE_CACHE.pop(next(iter(_OBSTACLE_CACHE)))
        _OBSTACLE_CACHE[key] = ob
    return ob


_ARG_NAMES = ("positions", "velocities", "pref_velocities", "radii", "max_speeds", "sees")


def _prepare(
    positions,
    velocities,
    pref_velocities,
    radii,
    max_speeds,
    sees,
    time_horizon,
    dt,
    neighbor_dist,
    max_neighbors,
    time_horizon_obst=5.0,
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
    if not time_horizon_obst > 0.0:
        raise ValueError(f"time_horizon_obst must be > 0, got {time_horizon_obst}")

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
    obstacles=None,
    time_horizon_obst=5.0,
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
    obstacles : list of array_like ``[k, 2]``, optional
        Static obstacles shared by every world (RVO2's ``addObstacle``): each
        a simple polygon with its ``k >= 3`` vertices (m) in counter-clockwise
        order, or ``k = 2`` for one two-sided segment.  Agents avoid them
        without reciprocity; an agent sees an edge only from outside.
        ``None`` (default) or ``[]``: no obstacles, and exactly the results
        without this argument.
    time_horizon_obst : float
        RVO2 ``timeHorizonObst`` (s) for obstacle avoidance.  An agent
        considers the edges closer than ``time_horizon_obst * max_speed +
        radius``.

    All leading batch dimensions broadcast against each other (one world is a
    plain ``[n, 2]``).  Returns a new float64 array ``[*batch, n, 2]``.

    Raises
    ------
    ValueError
        If an argument has the wrong shape, the batch dimensions do not
        broadcast, a scalar parameter is out of range, or a polygon is
        degenerate, self-intersecting or clockwise.
    """
    (pos, vel, pref, rad, spd, sk, use_sees, th, dt_, nd, mn, batch_shape, nworlds, n) = _prepare(
        positions,
        velocities,
        pref_velocities,
        radii,
        max_speeds,
        sees,
        time_horizon,
        dt,
        neighbor_dist,
        max_neighbors,
        time_horizon_obst,
    )
    ob = _prepare_obstacles(obstacles)
    out = np.empty((nworlds, n, 2), dtype=_F64)
    _orca_kernel(
        pos,
        vel,
        pref,
        rad,
        spd,
        sk,
        use_sees,
        th,
        dt_,
        nd,
        mn,
        ob.n,
        float(time_horizon_obst),
        ob.point,
        ob.direction,
        ob.next,
        ob.prev,
        ob.convex,
        ob.tree_obst,
        ob.tree_left,
        ob.tree_right,
        out,
        _DUMMY_INFO,
        _DUMMY_NBR,
        _DUMMY_NBR,
        _DUMMY_LINES,
        False,
    )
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
    obstacles=None,
    time_horizon_obst=5.0,
    return_neighbors=False,
    return_obstacles=False,
):
    """Debug helper: like :func:`orca_velocities` but also returns per-agent
    branch information ``int64 [*batch, n, 5]``: number of neighbours used,
    number of those already colliding, 1 if linearProgram3 ran, number of
    obstacle neighbours, number of obstacle ORCA lines.  With
    ``return_neighbors`` also the neighbour indices ``int64 [*batch, n, k]``
    (nearest first, -1 padded), where k = min(max_neighbors, n - 1).  With
    ``return_obstacles`` also a dict: ``neighbors`` ``int64 [*batch, n, V]``
    (obstacle vertex ids, nearest first, -1 padded; V = number of obstacle
    vertices after the tree's splits, ids as RVO2 numbers them), ``lines``
    ``float64 [*batch, n, V + k, 4]`` (ORCA lines: direction, point; obstacle
    lines first, rows beyond the line count are zero) and the processed
    obstacles ``structure``."""
    (pos, vel, pref, rad, spd, sk, use_sees, th, dt_, nd, mn, batch_shape, nworlds, n) = _prepare(
        positions,
        velocities,
        pref_velocities,
        radii,
        max_speeds,
        sees,
        time_horizon,
        dt,
        neighbor_dist,
        max_neighbors,
        time_horizon_obst,
    )
    ob = _prepare_obstacles(obstacles)
    out = np.empty((nworlds, n, 2), dtype=_F64)
    rows = max(nworlds * n, 1)
    info = np.zeros((rows, 5), dtype=np.int64)
    nbr = np.full((rows, max(mn, 1)), -1, dtype=np.int64)
    onbr = np.full((rows, max(ob.n, 1)), -1, dtype=np.int64)
    lines = np.zeros((rows, max(ob.n + mn, 1), 4), dtype=np.float64)
    _orca_kernel(
        pos,
        vel,
        pref,
        rad,
        spd,
        sk,
        use_sees,
        th,
        dt_,
        nd,
        mn,
        ob.n,
        float(time_horizon_obst),
        ob.point,
        ob.direction,
        ob.next,
        ob.prev,
        ob.convex,
        ob.tree_obst,
        ob.tree_left,
        ob.tree_right,
        out,
        info,
        nbr,
        onbr,
        lines,
        True,
    )
    out = out.reshape(batch_shape + (n, 2))
    info = info[: nworlds * n].reshape(batch_shape + (n, 5))
    res = [out, info]
    if return_neighbors:
        res.append(nbr[: nworlds * n, :mn].reshape(batch_shape + (n, mn)))
    if return_obstacles:
        res.append(
            dict(
                neighbors=onbr[: nworlds * n, : ob.n].reshape(batch_shape + (n, ob.n)),
                lines=lines[: nworlds * n, : ob.n + mn].reshape(batch_shape + (n, ob.n + mn, 4)),
                structure=ob,
            )
        )
    return tuple(res)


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


def obstacle_settings(config: "CrowdNavConfig") -> dict:
    """The config's static obstacles as keyword arguments of :func:`orca_velocities` (``{}``
    without obstacles, so the call is exactly the agents-only one)."""
    if not config.obstacles:
        return {}
    return dict(obstacles=[np.asarray(p) for p in config.obstacles], time_horizon_obst=config.time_horizon_obst)


def preferred_velocities(position: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """ORCA preferred velocity ``[..., 2]`` (m/s): toward the goal, scaled to length 1 when longer.

    ``position``, ``goal``: ``[..., 2]`` in m (the reference code's ORCA policy: the preferred
    speed is the distance to the goal, at most 1 m/s).
    """
    d = goal - position
    norm = np.sqrt(np.sum(d * d, axis=-1, keepdims=True))
    return np.where(norm > 1.0, d / np.where(norm > 0, norm, 1.0), d)


@njit(cache=True, error_model="numpy")
def _human_orca_kernel(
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
    worlds,
    robot_visible,
    margin,
    time_horizon,
    dt,
    neighbor_dist,
    max_neighbors,
    n_obst,
    time_horizon_obst,
    ob_pt,
    ob_dir,
    ob_next,
    ob_prev,
    ob_cvx,
    tr_obst,
    tr_left,
    tr_right,
    out,
):
    """:func:`human_orca_velocities` for the worlds ``worlds`` (rows of the inputs), written to
    the same rows of ``out`` ``[B, H, 2]``; returns False if a result is not finite.

    Builds each world's ORCA agents (robots first, then the human slots) in scratch arrays and
    runs :func:`_orca_world` on them with a visibility vector instead of a ``sees`` matrix: a
    present human sees every present human and, with ``robot_visible``, every present robot;
    robots and absent humans have max speed 0, so they are never solved for."""
    R = robot_pos.shape[1]
    H = human_pos.shape[1]
    n = R + H
    kmax = min(max_neighbors, max(n - 1, 0))
    W = worlds.shape[0]
    pos = np.empty((W, n, 2))
    vel = np.empty((W, n, 2))
    pref = np.empty((W, n, 2))
    radii = np.empty((W, n))
    speeds = np.empty((W, n))
    vis = np.empty((W, n), dtype=np.uint8)
    res = np.empty((W, n, 2))
    dummy_sees = np.ones((1, 1, 1), dtype=np.uint8)
    dummy_info = np.zeros((1, 5), dtype=np.int64)
    dummy_nbr = np.zeros((1, 1), dtype=np.int64)
    dummy_lines = np.zeros((1, 1, 4), dtype=np.float64)
    for q in range(W):
        b = worlds[q]
        for r in range(R):
            pos[q, r, 0] = robot_pos[b, r, 0]
            pos[q, r, 1] = robot_pos[b, r, 1]
            vel[q, r, 0] = robot_vel[b, r, 0]
            vel[q, r, 1] = robot_vel[b, r, 1]
            pref[q, r, 0] = 0.0
            pref[q, r, 1] = 0.0
            radii[q, r] = robot_radius[b, r] + margin
            speeds[q, r] = 0.0
            vis[q, r] = 1 if (robot_visible and robot_mask[b, r]) else 0
        for hh in range(H):
            a = R + hh
            px = human_pos[b, hh, 0]
            py = human_pos[b, hh, 1]
            pos[q, a, 0] = px
            pos[q, a, 1] = py
            vel[q, a, 0] = human_vel[b, hh, 0]
            vel[q, a, 1] = human_vel[b, hh, 1]
            # preferred_velocities: toward the goal, at most 1 m/s.
            dx = human_goal[b, hh, 0] - px
            dy = human_goal[b, hh, 1] - py
            norm = np.sqrt(dx * dx + dy * dy)
            if norm > 1.0:
                pref[q, a, 0] = dx / norm
                pref[q, a, 1] = dy / norm
            else:
                pref[q, a, 0] = dx
                pref[q, a, 1] = dy
            radii[q, a] = human_radius[b, hh] + margin
            present = human_mask[b, hh]
            speeds[q, a] = human_v_pref[b, hh] if present else 0.0
            vis[q, a] = 1 if present else 0
    _orca_worlds(
        1,
        1,
        1,
        1,
        1,
        0,
        pos,
        vel,
        pref,
        radii,
        speeds,
        dummy_sees,
        False,
        vis,
        1,
        True,
        1.0 / time_horizon,
        1.0 / dt,
        neighbor_dist * neighbor_dist,
        kmax,
        n_obst,
        time_horizon_obst,
        ob_pt,
        ob_dir,
        ob_next,
        ob_prev,
        ob_cvx,
        tr_obst,
        tr_left,
        tr_right,
        res,
        dummy_info,
        dummy_nbr,
        dummy_nbr,
        dummy_lines,
        False,
    )
    finite = True
    for q in range(W):
        b = worlds[q]
        for hh in range(H):
            if human_mask[b, hh]:
                vx = res[q, R + hh, 0]
                vy = res[q, R + hh, 1]
                if not (np.isfinite(vx) and np.isfinite(vy)):
                    finite = False
                out[b, hh, 0] = vx
                out[b, hh, 1] = vy
            else:
                out[b, hh, 0] = 0.0
                out[b, hh, 1] = 0.0
    return finite


def human_orca_settings(config: "CrowdNavConfig") -> tuple:
    """The scalar and obstacle arguments of :func:`_human_orca_kernel` after its ``worlds``
    (robot_visible ... tr_right), validated like :func:`orca_velocities`'s (computed once per
    world; the obstacle structure is cached by :func:`_prepare_obstacles`)."""
    c = config
    s = orca_settings(c)
    o = obstacle_settings(c)
    if not (s["time_horizon"] > 0.0 and s["dt"] > 0.0 and s["neighbor_dist"] >= 0.0 and s["max_neighbors"] >= 0):
        raise ValueError(f"ORCA settings out of range: {s}")
    ob = _prepare_obstacles(o.get("obstacles"))
    tho = float(o.get("time_horizon_obst", 5.0))
    if not tho > 0.0:
        raise ValueError(f"time_horizon_obst must be > 0, got {tho}")
    return (
        bool(c.robot_visible),
        float(c.orca_radius_margin + c.human_safety_space),
        float(s["time_horizon"]),
        float(s["dt"]),
        float(s["neighbor_dist"]),
        int(s["max_neighbors"]),
        ob.n,
        tho,
        ob.point,
        ob.direction,
        ob.next,
        ob.prev,
        ob.convex,
        ob.tree_obst,
        ob.tree_left,
        ob.tree_right,
    )


def _c64(a):
    """``a`` as a C-contiguous float64 array (no copy when it is one)."""
    if type(a) is np.ndarray and a.dtype is _F64 and a.flags.c_contiguous:
        return a
    return np.ascontiguousarray(a, dtype=np.float64)


def _cbool(a):
    if type(a) is np.ndarray and a.dtype == np.bool_ and a.flags.c_contiguous:
        return a
    return np.ascontiguousarray(a, dtype=np.bool_)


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
    With ``config.obstacles`` every human also avoids them (:func:`obstacle_settings`).

    One compiled call (:func:`_human_orca_kernel`): the same velocities as building these agents
    and calling :func:`orca_velocities` with the corresponding ``sees`` mask.
    """
    n, R = robot_pos.shape[:2]
    H = human_pos.shape[1]
    if H == 0:
        return np.zeros((n, 0, 2))
    out = np.empty((n, H, 2))
    ok = _human_orca_kernel(
        _c64(robot_pos),
        _c64(robot_vel),
        _c64(robot_radius),
        _cbool(robot_mask),
        _c64(human_pos),
        _c64(human_vel),
        _c64(human_goal),
        _c64(human_radius),
        _c64(human_v_pref),
        _cbool(human_mask),
        np.arange(n, dtype=np.int64),
        *human_orca_settings(config),
        out,
    )
    if not ok:
        out = np.where(human_mask[..., None], out, 0.0)  # the caller's finiteness check says so
    return out


class ORCAHumans(HumanModel):
    """``human_model="orca"``: every human is an RVO2 ORCA agent heading for its goal.

    The settings are the config's ``orca_*`` fields and ``human_safety_space``; see
    :func:`human_orca_velocities` for what each human sees. The config's static obstacles are
    avoided as RVO2 agents avoid them (:func:`obstacle_settings`).
    """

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
