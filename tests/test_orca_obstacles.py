"""Static obstacles in the ORCA kernel (``orca_velocities(obstacles=...)``), against RVO2 (pyrvo).

The oracle is RVO2 2.0.3 through ``pyrvo`` (``add_obstacle`` for each polygon, then
``process_obstacles``, one ``do_step``).  Scenes: 1-3 random polygons per scene, convex (hulls of
random points), non-convex (star-shaped, 5-11 vertices) and two-sided segments, which may
overlap each other (so RVO2's obstacle k-d tree splits edges); 2-12 agents whose centres lie
outside every polygon, often within their radius of an edge (the collision lines).  Inputs are
rounded to float32 so that both sides start from the same values.

What is compared, and what the disagreements are
------------------------------------------------
* The processed obstacles (vertices after the tree's splits, their ids and ``next`` links)
  equal pyrvo's in every scene (split points within 1e-5 m: RVO2 computes them in float32).
* The obstacle neighbours of each agent (ids and order) equal pyrvo's, except in two float32
  cases (together <= 0.5 % of agents; about 0.015 % in the slow sweeps):

  - *near ties*: two edges at the same distance in exact arithmetic (e.g. both nearest at a
    shared vertex, one computed through the projection parameter rounding to just below 1, the
    other at the vertex) whose float32 and float64 distances order differently; the sets are
    equal and the distances agree to 1e-5 m.
  - *edges seen edge-on*: the agent lies (almost) on the line through an edge, so RVO2's
    back-face test (insert an edge only when the agent is strictly on its outer side) depends on
    rounding; typically a tiny piece (< 1 mm) that the tree split off, whose direction float32
    changes noticeably.  The edges that only one side has all have ``|leftOf| <= 1e-5``.

* Velocities: >= 99.5 % of agents within 1e-3 m/s (99.96-99.98 % in the slow sweeps of 420,000
  agents).  Every disagreement must
  fall into one of these categories (the test fails on any other):

  (a) **float32 rounding in RVO2's linearProgram3** (as without obstacles, see
      tests/test_orca.py): replaying pyrvo's own ORCA lines (obstacle lines first, never
      relaxed) through a bit-exact float32 emulation of RVO2's linear programs reproduces
      pyrvo, and replaying them through our float64 linear programs reproduces our result.
  (b) **ill-conditioned obstacle constraints**: the lines agree to float32 precision but the
      answer does not follow from them at that precision: linearProgram2 fails on an obstacle
      line (the obstacle half-planes leave no room in the max-speed disc, an agent wedged
      between obstacles or in a concave corner), or moving our lines by 1e-6 moves our answer
      by more than half the tolerance (e.g. two almost opposite obstacle lines leaving a strip a
      few 1e-5 m/s wide).
  (c) **near-threshold decisions in float32**: a branch of the obstacle-line construction
      (RVO_EPSILON in the "already covered" test, the segment parameter against 0 and 1, a
      distance against the radius, a leg against a neighbouring edge, a near tie or an edge seen
      edge-on above) goes the other way, so at least one ORCA line differs by more than 1e-4
      (allowed, but not seen in the sweeps: such flips have so far not moved a velocity by 1e-3).

  (b) and (c) together must stay <= 0.1 % of agents (about 0.02 % seen, all (b)); (a) about
  0.01 %.
"""

from __future__ import annotations

import numpy as np
import pytest

# The float32 emulation of RVO2's linear programs lives with the agent-only differential tests.
from test_orca import _EPS32, F, _add, _det, _dot, _lp2_32, _mul, _normalize, _sub

from crowd_sim.humans.orca import (
    _lp2,
    _lp3_obst,
    _orca_kernel,
    _orca_velocities_info,
    orca_velocities,
)

TOL = 1e-3  # m/s
REF = __import__("pathlib").Path(__file__).parent / "data" / "orca_no_obstacles_reference.npz"


# --------------------------------------------------------------------------
# scenes
# --------------------------------------------------------------------------
def f32(a):
    return np.asarray(a, dtype=np.float32).astype(np.float64)


def convex_hull(pts):
    """Andrew's monotone chain: the hull, counter-clockwise, without collinear points."""
    pts = sorted(map(tuple, pts))

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lo, up = [], []
    for p in pts:
        while len(lo) >= 2 and cross(lo[-2], lo[-1], p) <= 0:
            lo.pop()
        lo.append(p)
    for p in reversed(pts):
        while len(up) >= 2 and cross(up[-2], up[-1], p) <= 0:
            up.pop()
        up.append(p)
    return np.array(lo[:-1] + up[:-1])


def star_polygon(rng, centre, radius, k):
    """A non-convex simple polygon, counter-clockwise: one vertex per angular sector."""
    ang = (np.arange(k) + rng.uniform(0.0, 0.9, k)) * 2 * np.pi / k
    r = radius * rng.uniform(0.3, 1.0, k)
    return centre + np.stack([r * np.cos(ang), r * np.sin(ang)], 1)


def inside(p, poly):
    """Even-odd point in polygon."""
    x, y = p
    c = False
    for i in range(len(poly)):
        x1, y1 = poly[i]
        x2, y2 = poly[(i + 1) % len(poly)]
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            c = not c
    return c


def random_obstacle_scene(rng, n=None):
    half = rng.uniform(3.0, 6.0)
    polys = []
    for _ in range(int(rng.integers(1, 4))):
        c = rng.uniform(-half, half, 2)
        kind = int(rng.integers(0, 3))
        if kind == 0:
            p = convex_hull(c + rng.uniform(-1.5, 1.5, (int(rng.integers(3, 9)), 2)))
        elif kind == 1:
            p = star_polygon(rng, c, rng.uniform(0.8, 2.0), int(rng.integers(5, 12)))
        else:
            p = c + rng.uniform(-2.0, 2.0, (2, 2))
        polys.append(f32(p))
    n = int(rng.integers(2, 13)) if n is None else n
    pos = []
    while len(pos) < n:
        q = f32(rng.uniform(-half - 1.0, half + 1.0, 2))
        if not any(len(p) > 2 and inside(q, p) for p in polys):
            pos.append(q)
    pos = np.array(pos)
    vel = f32(rng.uniform(-1.0, 1.0, (n, 2)))
    pref = f32(rng.uniform(-1.5, 1.5, (n, 2)))
    rad = f32(rng.uniform(0.2, 0.6, n))
    ms = f32(rng.uniform(0.5, 1.5, n))
    return polys, pos, vel, pref, rad, ms


def rvo_step(polys, pos, vel, pref, rad, ms, th=5.0, tho=5.0, dt=0.25, nd=10.0, mn=10):
    pyrvo = pytest.importorskip("pyrvo")
    sim = pyrvo.RVOSimulator(dt, nd, mn, th, tho, 0.3, 1.0)
    for p in polys:
        sim.add_obstacle([(float(x), float(y)) for x, y in p])
    sim.process_obstacles()
    for i in range(len(pos)):
        sim.add_agent(
            (float(pos[i, 0]), float(pos[i, 1])),
            nd,
            mn,
            th,
            tho,
            float(rad[i]),
            float(ms[i]),
            (float(vel[i, 0]), float(vel[i, 1])),
        )
        sim.set_agent_pref_velocity(i, (float(pref[i, 0]), float(pref[i, 1])))
    sim.do_step()
    return np.array([sim.get_agent_velocity(i).to_tuple() for i in range(len(pos))]), sim


# ---- replay of ORCA lines with obstacle lines first ------------------------
def _lp3_32_obst(lines, nobst, begin, radius, res):
    """RVO2's linearProgram3 in float32 (the obstacle lines are copied, never relaxed)."""
    distance = F(0.0)
    for i in range(begin, len(lines)):
        di, pi = lines[i]
        if _det(di, _sub(pi, res)) > distance:
            proj = list(lines[:nobst])
            for j in range(nobst, i):
                dj, pj = lines[j]
                determinant = _det(di, dj)
                if abs(determinant) <= _EPS32:
                    if _dot(di, dj) > 0:
                        continue
                    pt = _mul(F(0.5), _add(pi, pj))
                else:
                    pt = _add(pi, _mul(F(_det(dj, _sub(pi, pj)) / determinant), di))
                proj.append((_normalize(_sub(dj, di)), pt))
            fail, new = _lp2_32(proj, radius, (F(-di[1]), di[0]), True)
            if fail >= len(proj):
                res = new
            distance = _det(di, _sub(pi, res))
    return res


def rvo_agent_lines(sim, i):
    lines = [sim.get_agent_orca_line(i, k) for k in range(sim.get_agent_num_orca_lines(i))]
    return [((F(d[0]), F(d[1])), (F(p[0]), F(p[1]))) for d, p in lines]


def replay_f32(lines, nobst, pref, ms):
    fail, res = _lp2_32(lines, F(ms), (F(pref[0]), F(pref[1])), False)
    if fail < len(lines):
        res = _lp3_32_obst(lines, nobst, fail, F(ms), res)
    return np.array(res, dtype=np.float64)


def replay_f64(lines, nobst, pref, ms):
    nl = len(lines)
    cap = max(nl, 1)
    ld = np.zeros((cap, 2))
    lp = np.zeros((cap, 2))
    for k, (d, p) in enumerate(lines):
        ld[k] = d
        lp[k] = p
    fail, rx, ry = _lp2(ld, lp, nl, float(ms), float(pref[0]), float(pref[1]), False)
    if fail < nl:
        rx, ry = _lp3_obst(ld, lp, nl, nobst, fail, float(ms), rx, ry, np.empty((cap, 2)), np.empty((cap, 2)))
    return np.array([rx, ry])


def lp2_fail(lines, pref, ms):
    """The line on which linearProgram2 (float64) fails; ``len(lines)`` if it succeeds."""
    a = np.array(lines, dtype=np.float64).reshape(-1, 4)
    cap = max(len(a), 1)
    ld = np.zeros((cap, 2))
    lp = np.zeros((cap, 2))
    ld[: len(a)] = a[:, :2]
    lp[: len(a)] = a[:, 2:]
    return _lp2(ld, lp, len(a), float(ms), float(pref[0]), float(pref[1]), False)[0]


def sensitive(lines, nobst, pref, ms, result, trials=16):
    """Whether moving the lines by float32-sized amounts (1e-6) moves the answer of our linear
    programs by more than half the tolerance: the answer is then not determined by the lines at
    RVO2's precision."""
    rng = np.random.default_rng(0)
    for _ in range(trials):
        pert = lines + rng.uniform(-1e-6, 1e-6, lines.shape)
        pert[:, :2] /= np.linalg.norm(pert[:, :2], axis=1, keepdims=True)
        v = replay_f64([((a, b), (c, d)) for a, b, c, d in pert], nobst, pref, ms)
        if np.abs(v - result).max() > 0.5 * TOL:
            return True
    return False


def _left_of(st, o, p):
    """RVO2's leftOf(edge start, edge end, p)."""
    a = st.point[o]
    b = st.point[st.next[o]]
    return (a[0] - p[0]) * (b[1] - a[1]) - (a[1] - p[1]) * (b[0] - a[0])


def _segment_dist(st, o, p):
    a = st.point[o]
    e = st.point[st.next[o]] - a
    r = min(max(np.dot(p - a, e) / np.dot(e, e), 0.0), 1.0)
    return float(np.linalg.norm(p - (a + r * e)))


# --------------------------------------------------------------------------
# the differential sweep
# --------------------------------------------------------------------------
def run_sweep(seed, scenes, vary=False):
    """Compare with pyrvo on ``scenes`` random scenes; returns the statistics and the
    disagreements, each classified."""
    rng = np.random.default_rng(seed)
    st = dict(agents=0, agree=0, with_lines=0, obst_coll=0, lp3_with_obst=0, nonconvex=0, splits=0)
    st.update(
        struct_equal=0,
        nbr_equal=0,
        nbr_near_tie=0,
        lp_rounding=0,
        threshold=0,
        ill_conditioned=0,
        unexplained=[],
        nbr_edge_on=0,
        nbr_other=[],
    )
    for s in range(scenes):
        polys, pos, vel, pref, rad, ms = random_obstacle_scene(rng)
        kw = dict(th=5.0, tho=5.0, dt=0.25, nd=10.0, mn=10)
        if vary:
            kw.update(
                th=float(rng.choice([2.0, 5.0])),
                tho=float(rng.choice([0.5, 2.0, 5.0, 10.0])),
                dt=float(rng.choice([0.1, 0.25])),
                mn=int(rng.choice([0, 3, 10])),
            )
        ref, sim = rvo_step(polys, pos, vel, pref, rad, ms, **kw)
        out, info, ob = _orca_velocities_info(
            pos,
            vel,
            pref,
            rad,
            ms,
            obstacles=polys,
            time_horizon=kw["th"],
            time_horizon_obst=kw["tho"],
            dt=kw["dt"],
            neighbor_dist=kw["nd"],
            max_neighbors=kw["mn"],
            return_obstacles=True,
        )
        struct = ob["structure"]
        nv = sim.get_num_obstacle_vertices()
        st["struct_equal"] += int(
            nv == struct.n
            and all(sim.get_next_obstacle_vertex(v) == struct.next[v] for v in range(nv))
            and all(
                np.abs(np.array(sim.get_obstacle_vertex(v).to_tuple()) - struct.point[v]).max() <= 1e-5
                for v in range(nv)
            )
        )
        st["nonconvex"] += int((struct.convex == 0).sum())
        st["splits"] += struct.n - sum(len(p) for p in polys)
        err = np.abs(out - ref).max(-1)
        for i in range(len(pos)):
            st["agents"] += 1
            nobst = int(info[i, 4])
            lines = ob["lines"][i, : nobst + info[i, 0]]
            st["with_lines"] += nobst > 0
            st["obst_coll"] += int((lines[:nobst, 2:] == 0).all(-1).sum())
            st["lp3_with_obst"] += bool(info[i, 2] and nobst)
            ids = [sim.get_agent_obstacle_neighbor(i, k) for k in range(sim.get_agent_num_obstacle_neighbors(i))]
            ours = [int(j) for j in ob["neighbors"][i] if j >= 0]
            if ids == ours:
                st["nbr_equal"] += 1
            elif sorted(ids) == sorted(ours) and np.allclose(
                [_segment_dist(struct, o, pos[i]) for o in ids],
                [_segment_dist(struct, o, pos[i]) for o in ours],
                rtol=0,
                atol=1e-5,
            ):
                st["nbr_near_tie"] += 1
            elif all(abs(_left_of(struct, o, pos[i])) <= 1e-5 for o in set(ids) ^ set(ours)):
                st["nbr_edge_on"] += 1
            else:
                st["nbr_other"].append((s, i))
            if err[i] <= TOL:
                st["agree"] += 1
                continue
            rl = rvo_agent_lines(sim, i)
            same_lines = (
                len(rl) == len(lines) and np.abs(np.array(rl, dtype=np.float64).reshape(-1, 4) - lines).max() <= 1e-4
            )
            v = np.array(sim.get_agent_velocity(i).to_tuple())
            n_rvo_obst = len(rl) - sim.get_agent_num_agent_neighbors(i)
            if (
                np.abs(replay_f32(rl, n_rvo_obst, pref[i], ms[i]) - v).max() <= 1e-6
                and np.abs(replay_f64(rl, n_rvo_obst, pref[i], ms[i]) - out[i]).max() <= 1e-4
            ):
                st["lp_rounding"] += 1
            elif not same_lines:
                st["threshold"] += 1
            elif min(lp2_fail(rl, pref[i], ms[i]), lp2_fail(lines, pref[i], ms[i])) < nobst or sensitive(
                lines, nobst, pref[i], ms[i], out[i]
            ):
                st["ill_conditioned"] += 1
            else:
                st["unexplained"].append((s, i, float(err[i])))
    return st


def check_sweep(st):
    n = st["agents"]
    print(
        f"\nobstacles vs RVO2: {st['agree'] / n:.4%} of {n} agents within {TOL} m/s; "
        f"with obstacle lines {st['with_lines'] / n:.1%}; obstacle collision lines {st['obst_coll']}; "
        f"LP3 with obstacle lines {st['lp3_with_obst']}; non-convex vertices {st['nonconvex']}; "
        f"split edges {st['splits']}; neighbour lists equal {st['nbr_equal']}, near ties {st['nbr_near_tie']}, "
        f"edge-on {st['nbr_edge_on']}; "
        f"disagreements: LP rounding {st['lp_rounding']}, float32 thresholds {st['threshold']}, "
        f"ill-conditioned {st['ill_conditioned']}, "
        f"unexplained {len(st['unexplained'])}"
    )
    assert st["agree"] / n >= 0.995
    # Every part of the obstacle code is exercised.
    assert st["with_lines"] / n > 0.5
    assert st["obst_coll"] > 0.02 * n
    assert st["lp3_with_obst"] > 0.05 * n
    assert st["nonconvex"] > 0 and st["splits"] > 0
    # Processed obstacles and neighbour lists are RVO2's (up to near ties).
    assert st["struct_equal"] >= 0.999 * st["scenes"]
    assert not st["nbr_other"], st["nbr_other"][:10]
    assert st["nbr_near_tie"] + st["nbr_edge_on"] <= 0.005 * n
    # Every disagreement is explained (see the module docstring).
    assert not st["unexplained"], st["unexplained"][:10]
    assert st["threshold"] + st["ill_conditioned"] <= 0.001 * n


def test_matches_rvo2_with_obstacles():
    pytest.importorskip("pyrvo")
    st = run_sweep(seed=2024, scenes=2000)
    st["scenes"] = 2000
    assert st["agents"] > 10000
    check_sweep(st)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_matches_rvo2_with_obstacles_large(seed):
    """20,000 scenes per seed, with varied time horizons, time steps and neighbour counts."""
    pytest.importorskip("pyrvo")
    st = run_sweep(seed=seed, scenes=20000, vary=True)
    st["scenes"] = 20000
    check_sweep(st)


def test_segments_and_concave_corner_match_rvo2():
    """Hand-made cases: both sides of a two-sided segment, agents in the concave corners of a
    U-shaped polygon heading into them (non-convex vertices, "foreign" legs), and an edge split by
    the tree.  The coordinates avoid exact ties with the radius, where float32 and float64 could
    take different branches."""
    pytest.importorskip("pyrvo")
    seg = f32([[-2.0, 0.0], [2.0, 0.0]])
    u_shape = f32([[0, 0], [4, 0], [4, 3], [3, 3], [3, 1], [1, 1], [1, 3], [0, 3]])
    cases = [
        ([seg], [[0.03, 0.97], [0.51, -1.13]], [[0.0, -1.0], [0.1, 1.0]]),
        ([u_shape], [[2.03, 1.97], [2.07, 2.61], [1.37, 1.53]], [[0.0, -1.0], [1.0, -1.0], [-1.0, -0.3]]),
        (
            [seg, u_shape + [3.0, 0.5]],
            [[0.01, 0.53], [5.03, 2.47], [2.47, 0.23]],
            [[1.0, -1.0], [0.0, -1.0], [1.0, 0.0]],
        ),
    ]
    for polys, pos, pref in cases:
        pos, pref = f32(pos), f32(pref)
        n = len(pos)
        vel = pref * 0.5
        rad, ms = f32(np.full(n, 0.3)), f32(np.full(n, 1.0))
        ref, sim = rvo_step(polys, pos, vel, pref, rad, ms)
        out, info = _orca_velocities_info(pos, vel, pref, rad, ms, obstacles=polys)
        np.testing.assert_allclose(out, ref, rtol=0, atol=1e-5)
        assert (info[:, 4] > 0).all()  # every agent has obstacle lines
        assert not np.allclose(out, orca_velocities(pos, vel, pref, rad, ms))


# --------------------------------------------------------------------------
# no obstacles: exactly the previous results
# --------------------------------------------------------------------------
def _reference_cases():
    d = np.load(REF)
    for name, kw in [
        ("crowd", {}),
        ("limits", dict(max_neighbors=3, neighbor_dist=2.0)),
        ("dense", dict(time_horizon=2.0, dt=0.1)),
    ]:
        args = [d[f"{name}_{k}"].astype(np.float64) for k in ("pos", "vel", "pref", "rad", "ms")]
        kw = dict(kw)
        if f"{name}_sees" in d:
            kw["sees"] = d[f"{name}_sees"]
        yield name, args, kw, d[f"{name}_out"]


def test_no_obstacles_bit_identical():
    """``tests/data/orca_no_obstacles_reference.npz`` holds 120 worlds of 12 agents (three
    settings) and the velocities the kernel gave for them before obstacles existed.  Without
    obstacles (no keyword, ``None``, ``[]``, or obstacles beyond every agent's range) the kernel
    gives exactly those bits."""
    far = [np.array([[100.0, 100.0], [101.0, 100.0], [100.0, 101.0]]), np.array([[-100.0, 0.0], [-100.0, 5.0]])]
    for name, args, kw, expected in _reference_cases():
        plain = orca_velocities(*args, **kw)
        np.testing.assert_array_equal(plain, expected, err_msg=name)
        for obstacles in (None, [], far):
            np.testing.assert_array_equal(orca_velocities(*args, **kw, obstacles=obstacles), plain, err_msg=name)
        # The obstacle horizon only matters with obstacles.
        np.testing.assert_array_equal(orca_velocities(*args, **kw, time_horizon_obst=0.5), plain, err_msg=name)
    assert len(_orca_kernel.signatures) == 1


# --------------------------------------------------------------------------
# batching and behaviour
# --------------------------------------------------------------------------
def test_batched_worlds_share_obstacles():
    rng = np.random.default_rng(5)
    polys, pos, vel, pref, rad, ms = random_obstacle_scene(rng, n=6)
    W = 5
    vel_w = f32(rng.uniform(-1, 1, (W, 6, 2)))
    pref_w = f32(rng.uniform(-1.5, 1.5, (W, 6, 2)))
    out = orca_velocities(pos, vel_w, pref_w, rad, ms, obstacles=polys)
    assert out.shape == (W, 6, 2)
    for w in range(W):
        np.testing.assert_array_equal(out[w], orca_velocities(pos, vel_w[w], pref_w[w], rad, ms, obstacles=polys))
    # obstacles change the answer (the scene has agents near them)
    assert not np.array_equal(out, orca_velocities(pos, vel_w, pref_w, rad, ms))
    assert len(_orca_kernel.signatures) == 1


def test_changed_polygon_is_not_served_from_cache():
    pos, vel, pref = np.array([[0.0, 1.0]]), np.zeros((1, 2)), np.array([[0.0, -1.0]])
    wall = np.array([[-2.0, 0.0], [2.0, 0.0]])
    before = orca_velocities(pos, vel, pref, [0.3], [1.0], obstacles=[wall])
    wall[:, 1] = 50.0  # in place: the same array object, now out of range
    after = orca_velocities(pos, vel, pref, [0.3], [1.0], obstacles=[wall])
    assert before[0, 1] > -0.5  # the wall in front slows the agent down
    np.testing.assert_array_equal(after, pref)


@pytest.mark.parametrize("tho", [2.0, 5.0])
def test_walking_around_obstacles_never_enters_them(tho):
    """Agents crossing a field with a box, a U-shape and a wall keep out of them (ORCA's
    guarantee for static obstacles, here within 1e-6 m of their radius)."""
    box = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    u_shape = np.array([[3, -2], [6, -2], [6, 2], [5, 2], [5, -1], [4, -1], [4, 2], [3, 2]], dtype=float)
    wall = np.array([[-6.0, 3.0], [-2.0, 4.0]])
    polys = [box, u_shape, wall]
    starts = np.array([[-5.0, 0.2], [5.0, 4.0], [-4.0, 5.0], [0.3, -4.0], [8.0, 0.0], [4.5, 3.0]])
    goals = np.array([[5.0, -0.3], [-5.0, -3.0], [-4.0, 1.0], [-0.2, 4.0], [4.5, 0.0], [0.0, -3.0]])
    rad = np.full(len(starts), 0.3)
    ms = np.full(len(starts), 1.0)
    pos, vel = starts.copy(), np.zeros_like(starts)
    struct = _orca_velocities_info(pos, vel, vel, rad, ms, obstacles=polys, return_obstacles=True)[2]["structure"]
    edges = [(struct.point[o], struct.point[struct.next[o]]) for o in range(struct.n)]

    def min_clearance(p):
        best = np.inf
        for a, b in edges:
            e = b - a
            r = np.clip(np.dot(p - a, e) / np.dot(e, e), 0.0, 1.0)
            best = min(best, np.linalg.norm(p - (a + r * e)))
        return best

    closest = np.full(len(pos), np.inf)
    for _ in range(160):
        d = goals - pos
        dist = np.linalg.norm(d, axis=1, keepdims=True)
        pref = np.where(dist > 1.0, d / np.maximum(dist, 1e-12), d)
        vel = orca_velocities(pos, vel, pref, rad, ms, obstacles=polys, time_horizon_obst=tho, dt=0.25)
        pos = pos + 0.25 * vel
        for i in range(len(pos)):
            assert min_clearance(pos[i]) >= rad[i] - 1e-6
            assert not any(inside(pos[i], p) for p in polys[:2])
        closest = np.minimum(closest, [min_clearance(p) for p in pos])
    # The agents did come close to the obstacles (ORCA may leave some stuck behind one).
    assert (closest < rad + 0.05).sum() >= 3


def test_agent_inside_a_polygon_ignores_it():
    """RVO2 only sees an edge from outside: inside a convex polygon the agent sees none."""
    box = np.array([[-2.0, -2.0], [2.0, -2.0], [2.0, 2.0], [-2.0, 2.0]])
    pos, vel, pref = np.array([[0.0, 0.0]]), np.array([[0.5, 0.0]]), np.array([[1.0, 0.0]])
    out, info = _orca_velocities_info(pos, vel, pref, [0.3], [1.0], obstacles=[box])
    assert info[0, 3] == 0
    np.testing.assert_array_equal(out, pref)


# --------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------
@pytest.mark.parametrize(
    "obstacles, match",
    [
        ([np.zeros((1, 2))], r"obstacles\[0\] must have shape \[k, 2\] with k >= 2"),
        ([np.zeros((3, 3))], r"obstacles\[0\] must have shape"),
        ([[[0, 0], [1, 0], [0, np.nan]]], r"obstacles\[0\] has non-finite"),
        ([[[0, 0], [1, 0], [np.inf, 1]]], r"obstacles\[0\] has non-finite"),
        ([[[0, 0], [1, 0], [1, 1]], [[2, 2], [2, 2]]], r"obstacles\[1\] repeats a vertex"),
        ([[[0, 0], [1, 0], [1, 1], [1, 0]]], r"repeats a vertex \(vertices 1 and 3"),
        ([[[0, 0], [1, 0], [2, 0]]], r"obstacles\[0\] has zero area"),
        ([[[0, 0], [2, 0], [0, 2], [2, 2]]], r"obstacles\[0\] is self-intersecting"),  # bow tie
        ([[[0, 0], [2, 0], [2, 2], [1, 0], [0, 2]]], r"self-intersecting"),  # touches an edge
        ([[[0, 0], [4, 0], [4, 1], [2, 1], [2, 0.0], [2, -1], [0, -1]][::-1]], r"self-intersecting"),
        ([[[0, 0], [0, 1], [1, 1], [1, 0]]], r"obstacles\[0\] is in clockwise order; reverse its vertices"),
        ([[["a", "b"], ["c", "d"]]], r"obstacles\[0\] must be a numeric array"),
        (np.zeros((3, 2)), r"wrap a single polygon in a list"),
        (5, r"obstacles must be a list of polygons"),
    ],
)
def test_bad_obstacles(obstacles, match):
    z = np.zeros((2, 2))
    with pytest.raises(ValueError, match=match) as exc:
        orca_velocities(z + [[0, 5], [0, 6]], z, z, [0.3, 0.3], [1.0, 1.0], obstacles=obstacles)
    assert "\n" not in str(exc.value)


def test_good_obstacles_accepted():
    z = np.zeros((1, 2))
    ok = [
        [[0, 0], [1, 0]],  # a segment (either direction)
        [[1, 0], [0, 0]],
        [[0, 0], [1, 0], [0.5, 1]],
        [[0, 0], [2, 0], [2, 2], [1, 1], [0, 2]],  # non-convex
        [[0, 0], [1, 0], [2, 0], [2, 1], [0, 1]],  # collinear vertex
    ]
    for p in ok:
        assert np.isfinite(orca_velocities(z, z, z, [0.3], [1.0], obstacles=[np.array(p, float) + 5])).all()


def test_time_horizon_obst_must_be_positive():
    z = np.zeros((1, 2))
    with pytest.raises(ValueError, match="time_horizon_obst must be > 0"):
        orca_velocities(z, z, z, [0.3], [1.0], time_horizon_obst=0.0)
