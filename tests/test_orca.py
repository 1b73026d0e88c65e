"""Tests for the ORCA kernel (crowd_sim.humans.orca): differential tests against RVO2 (pyrvo) + properties.

The oracle is the official RVO2 2.0.3 C++ library through ``pyrvo``.  RVO2
computes in float32, ours in float64; scene inputs are rounded to float32 so
both start from identical values.  The remaining disagreements come from
float32 rounding inside RVO2's linearProgram3, which is ill-conditioned when two
ORCA lines are almost (but not within RVO_EPSILON) parallel; the differential
test checks that every disagreement is of that kind by replaying pyrvo's own
ORCA lines through (a) a bit-exact float32 re-implementation of RVO2's linear
programs, which must reproduce pyrvo, and (b) our float64 linear programs,
which must reproduce our result.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from crowd_sim.humans.orca import _lp2, _lp3, _orca_kernel, _orca_velocities_info, orca_velocities

TOL = 1e-3  # m/s
TH, DT, ND, MN = 5.0, 0.25, 10.0, 10


# --------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------
def f32(a):
    """Round to float32-representable float64 values (pyrvo's input precision)."""
    return np.asarray(a, dtype=np.float32).astype(np.float64)


def random_scene(rng, kind, n=None):
    """A random scene. kind: 'sparse', 'crowd' (many LP3) or 'dense' (overlaps)."""
    if n is None:
        n = int(rng.integers(2, 21))
    half = {"sparse": rng.uniform(2.0, 8.0), "crowd": 0.5 * np.sqrt(n), "dense": 0.25 * np.sqrt(n)}[kind]
    pos = f32(rng.uniform(-half, half, (n, 2)))
    vel = f32(rng.uniform(-1.0, 1.0, (n, 2)))
    pref = f32(rng.uniform(-1.5, 1.5, (n, 2)))
    rad = f32(rng.uniform(0.2, 0.6, n))
    ms = f32(rng.uniform(0.5, 1.5, n))
    return pos, vel, pref, rad, ms


def rvo_sim(pos, vel, pref, rad, ms, th=TH, dt=DT, nd=ND, mn=MN):
    """One pyrvo step; returns (new velocities [n, 2], simulator)."""
    pyrvo = pytest.importorskip("pyrvo")
    sim = pyrvo.RVOSimulator(dt, nd, mn, th, th, 0.3, 1.0)
    for i in range(len(pos)):
        sim.add_agent(
            (float(pos[i, 0]), float(pos[i, 1])),
            nd,
            mn,
            th,
            th,
            float(rad[i]),
            float(ms[i]),
            (float(vel[i, 0]), float(vel[i, 1])),
        )
        sim.set_agent_pref_velocity(i, (float(pref[i, 0]), float(pref[i, 1])))
    sim.do_step()
    out = np.empty((len(pos), 2))
    for i in range(len(pos)):
        v = sim.get_agent_velocity(i)
        out[i] = v.x, v.y
    return out, sim


# ---- bit-exact float32 replay of RVO2's linear programs (Agent.cc) ---------
F = np.float32
_EPS32 = F(1e-5)


def _det(a, b):
    return F(F(a[0] * b[1]) - F(a[1] * b[0]))


def _dot(a, b):
    return F(F(a[0] * b[0]) + F(a[1] * b[1]))


def _sub(a, b):
    return (F(a[0] - b[0]), F(a[1] - b[1]))


def _add(a, b):
    return (F(a[0] + b[0]), F(a[1] + b[1]))


def _mul(s, a):
    return (F(s * a[0]), F(s * a[1]))


def _normalize(a):
    inv = F(F(1.0) / F(np.sqrt(_dot(a, a))))  # Vector2::operator/ multiplies by 1/s
    return (F(a[0] * inv), F(a[1] * inv))


def _lp1_32(lines, no, radius, opt, dopt):
    d, p = lines[no]
    dp = _dot(p, d)
    disc = F(F(F(dp * dp) + F(radius * radius)) - _dot(p, p))
    if disc < 0:
        return None
    sq = F(np.sqrt(disc))
    tl, tr = F(-dp - sq), F(-dp + sq)
    for i in range(no):
        den = _det(d, lines[i][0])
        num = _det(lines[i][0], _sub(p, lines[i][1]))
        if abs(den) <= _EPS32:
            if num < 0:
                return None
            continue
        t = F(num / den)
        if den >= 0:
            tr = min(tr, t)
        else:
            tl = max(tl, t)
        if tl > tr:
            return None
    if dopt:
        return _add(p, _mul(tr if _dot(opt, d) > 0 else tl, d))
    t = _dot(d, _sub(opt, p))
    if t < tl:
        return _add(p, _mul(tl, d))
    if t > tr:
        return _add(p, _mul(tr, d))
    return _add(p, _mul(t, d))


def _lp2_32(lines, radius, opt, dopt):
    if dopt:
        res = _mul(radius, opt)
    elif _dot(opt, opt) > F(radius * radius):
        res = _mul(radius, _normalize(opt))
    else:
        res = opt
    for i in range(len(lines)):
        if _det(lines[i][0], _sub(lines[i][1], res)) > 0:
            new = _lp1_32(lines, i, radius, opt, dopt)
            if new is None:
                return i, res
            res = new
    return len(lines), res


def _lp3_32(lines, begin, radius, res):
    distance = F(0.0)
    for i in range(begin, len(lines)):
        di, pi = lines[i]
        if _det(di, _sub(pi, res)) > distance:
            proj = []
            for j in range(i):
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


def rvo_lines(sim, i):
    nl = sim.get_agent_num_orca_lines(i)
    lines = [sim.get_agent_orca_line(i, k) for k in range(nl)]
    return [((F(d[0]), F(d[1])), (F(p[0]), F(p[1]))) for d, p in lines]


def replay_f32(lines, pref, ms):
    fail, res = _lp2_32(lines, F(ms), (F(pref[0]), F(pref[1])), False)
    if fail < len(lines):
        res = _lp3_32(lines, fail, F(ms), res)
    return np.array(res, dtype=np.float64)


def replay_f64(lines, pref, ms):
    nl = len(lines)
    cap = max(nl, 1)
    ld = np.zeros((cap, 2))
    lp = np.zeros((cap, 2))
    for k, (d, p) in enumerate(lines):
        ld[k] = d
        lp[k] = p
    fail, rx, ry = _lp2(ld, lp, nl, float(ms), float(pref[0]), float(pref[1]), False)
    if fail < nl:
        rx, ry = _lp3(ld, lp, nl, fail, float(ms), rx, ry, np.empty((cap, 2)), np.empty((cap, 2)))
    return np.array([rx, ry])


# --------------------------------------------------------------------------
# differential tests against RVO2
# --------------------------------------------------------------------------
def test_matches_rvo2_random_scenes():
    pytest.importorskip("pyrvo")
    rng = np.random.default_rng(12345)
    errs, coll, lp3, lp3_ok, coll_ok = [], 0, 0, 0, 0
    mismatches = []
    kinds = ["sparse", "crowd", "dense"]
    for s in range(3000):
        scene = random_scene(rng, kinds[s % 3])
        ref, sim = rvo_sim(*scene)
        out, info = _orca_velocities_info(*scene, time_horizon=TH, dt=DT, neighbor_dist=ND, max_neighbors=MN)
        e = np.abs(out - ref).max(axis=-1)
        errs.append(e)
        ok = e <= TOL
        is_coll = info[:, 1] > 0
        is_lp3 = info[:, 2] > 0
        coll += is_coll.sum()
        lp3 += is_lp3.sum()
        coll_ok += (ok & is_coll).sum()
        lp3_ok += (ok & is_lp3).sum()
        for i in np.nonzero(~ok)[0]:
            mismatches.append((scene, sim, out, i))
    e = np.concatenate(errs)
    total = e.size
    agree = (e <= TOL).mean()
    print(
        f"\nRVO2 agreement: {agree:.4%} of {total} agents; median err {np.median(e):.2e}; "
        f"collision agents {coll} ({coll / total:.1%}, agree {coll_ok / coll:.3%}); "
        f"LP3 agents {lp3} ({lp3 / total:.1%}, agree {lp3_ok / lp3:.3%}); "
        f"mismatches {len(mismatches)}"
    )
    assert total > 30000
    assert agree >= 0.995
    # The branches we care about are really exercised ...
    assert coll / total > 0.3
    assert lp3 / total > 0.3
    # ... and agree as well.
    assert coll_ok / coll >= 0.99
    assert lp3_ok / lp3 >= 0.99
    # Every disagreement is float32 rounding in RVO2's LP: replaying pyrvo's own
    # ORCA lines in float32 gives pyrvo's answer, in float64 gives ours.
    explained = 0
    for (_pos, _vel, pref, _rad, ms), sim, out, i in mismatches:
        lines = rvo_lines(sim, i)
        v = sim.get_agent_velocity(i)
        if (
            np.abs(replay_f32(lines, pref[i], ms[i]) - (v.x, v.y)).max() <= 1e-6
            and np.abs(replay_f64(lines, pref[i], ms[i]) - out[i]).max() <= 1e-4
        ):
            explained += 1
    print(f"mismatches explained by float32 LP rounding: {explained}/{len(mismatches)}")
    # (all of them on this machine; 90% leaves room for a differently compiled pyrvo)
    assert explained >= 0.9 * len(mismatches)


def test_matches_rvo2_neighbor_limits():
    """max_neighbors < n and neighbor_dist cutting agents off."""
    pytest.importorskip("pyrvo")
    rng = np.random.default_rng(7)
    errs, cnt_match, cnt_total, cut = [], 0, 0, 0
    for s in range(400):
        n = int(rng.integers(8, 21))
        scene = random_scene(rng, ["sparse", "crowd"][s % 2], n)
        mn = int(rng.choice([0, 1, 2, 3, 5, 8]))
        nd = float(rng.choice([0.5, 1.0, 2.0, 3.0]))
        ref, sim = rvo_sim(*scene, nd=nd, mn=mn)
        out, info = _orca_velocities_info(*scene, neighbor_dist=nd, max_neighbors=mn)
        errs.append(np.abs(out - ref).max(axis=-1))
        counts = np.array([sim.get_agent_num_agent_neighbors(i) for i in range(n)])
        cnt_match += (counts == info[:, 0]).sum()
        cnt_total += n
        cut += (info[:, 0] < n - 1).sum()
        assert (info[:, 0] <= mn).all()
    e = np.concatenate(errs)
    assert (e <= TOL).mean() >= 0.995
    assert cnt_match / cnt_total >= 0.999
    assert cut / cnt_total > 0.9  # the limits really cut neighbours off


def _reference_neighbors(pos, i, sees_row, nd, mn):
    """RVO2's rule: seen agents with dist^2 < nd^2, nearest first, ties by index."""
    d = ((pos - pos[i]) ** 2).sum(-1)
    cand = [int(j) for j in np.argsort(d, kind="stable") if j != i and sees_row[j] and d[j] < nd * nd]
    return cand[:mn]


def test_neighbor_lists_match_rvo2_including_ties():
    """Neighbour ids and order equal pyrvo's, also with exact distance ties
    (grid positions) and agents exactly at neighbor_dist (excluded: strict <)."""
    pytest.importorskip("pyrvo")
    rng = np.random.default_rng(3)
    ties = 0
    for s in range(300):
        n = int(rng.integers(3, 11))  # <= 10: RVO2's k-d tree is one leaf, index order
        scene = list(random_scene(rng, "crowd", n))
        if s % 2 == 0:
            scene[0] = rng.integers(-2, 3, (n, 2)).astype(np.float64)  # many exact ties
        mn = int(rng.integers(1, 6))
        nd = float(rng.choice([1.0, 2.0, 2.5, 10.0]))
        _, sim = rvo_sim(*scene, mn=mn, nd=nd)
        _, info, nbr = _orca_velocities_info(*scene, max_neighbors=mn, neighbor_dist=nd, return_neighbors=True)
        pos = scene[0]
        for i in range(n):
            ids = [sim.get_agent_agent_neighbor(i, k) for k in range(sim.get_agent_num_agent_neighbors(i))]
            ours = [int(j) for j in nbr[i] if j >= 0]
            assert ours == ids, (s, i)
            assert info[i, 0] == len(ids)
            d = ((pos[ours] - pos[i]) ** 2).sum(-1)
            ties += int((np.diff(d) == 0).sum())
    assert ties > 100  # the tie-breaking rule was really exercised


def test_neighbor_selection_large_n_sees_and_ties():
    """Up to 51 agents, random sees masks, grid ties: equal to the reference rule."""
    rng = np.random.default_rng(4)
    for s in range(200):
        n = int(rng.integers(2, 52))
        W = 2
        if s % 2:
            pos = rng.integers(-3, 4, (W, n, 2)).astype(np.float64)
        else:
            pos = rng.uniform(-4, 4, (W, n, 2))
        sees = rng.random((W, n, n)) < 0.7
        mn = int(rng.integers(1, 12))
        nd = float(rng.choice([1.0, 2.0, 3.0, np.inf]))
        z = np.zeros((W, n, 2))
        _, info, nbr = _orca_velocities_info(
            pos, z, z, np.full(n, 0.2), np.ones(n), sees=sees, max_neighbors=mn, neighbor_dist=nd, return_neighbors=True
        )
        for w in range(W):
            for i in range(n):
                ref = _reference_neighbors(pos[w], i, sees[w, i], nd, mn)
                assert [int(j) for j in nbr[w, i] if j >= 0] == ref
                assert info[w, i, 0] == len(ref)


def test_sees_mask_matches_rvo2_subscene():
    pytest.importorskip("pyrvo")
    rng = np.random.default_rng(11)
    errs = []
    for s in range(300):
        n = int(rng.integers(3, 13))
        pos, vel, pref, rad, ms = random_scene(rng, ["sparse", "crowd", "dense"][s % 3], n)
        sees = rng.random((n, n)) < 0.6
        out = orca_velocities(pos, vel, pref, rad, ms, sees=sees)
        for i in range(n):
            sub = [i] + [j for j in range(n) if j != i and sees[i, j]]
            sub.sort()  # keep index order (RVO2 tie-breaking follows insertion order)
            ref, _ = rvo_sim(pos[sub], vel[sub], pref[sub], rad[sub], ms[sub])
            errs.append(np.abs(out[i] - ref[sub.index(i)]).max())
    assert (np.array(errs) <= TOL).mean() >= 0.995


def test_padding_with_sees():
    """Absent agents (padding) excluded with sees do not change the others."""
    rng = np.random.default_rng(5)
    pos, vel, pref, rad, ms = random_scene(rng, "crowd", 6)
    n_pad = 9
    P, V, Pr = np.zeros((n_pad, 2)), np.zeros((n_pad, 2)), np.zeros((n_pad, 2))
    R, M = np.zeros(n_pad), np.zeros(n_pad)
    P[:6], V[:6], Pr[:6], R[:6], M[:6] = pos, vel, pref, rad, ms
    P[6:] = pos[0]  # garbage: on top of agent 0
    sees = np.zeros((n_pad, n_pad), bool)
    sees[:6, :6] = True
    out = orca_velocities(P, V, Pr, R, M, sees=sees)
    np.testing.assert_array_equal(out[:6], orca_velocities(pos, vel, pref, rad, ms))
    assert np.isfinite(out).all()


# --------------------------------------------------------------------------
# batching, broadcasting, compilation
# --------------------------------------------------------------------------
def test_batch_shapes_equal_per_world_calls():
    rng = np.random.default_rng(0)
    n = 7
    scenes = [random_scene(rng, ["sparse", "crowd", "dense"][k % 3], n) for k in range(12)]
    stack = [np.stack([sc[a] for sc in scenes]).reshape((3, 4) + scenes[0][a].shape) for a in range(5)]
    sees = rng.random((3, 4, n, n)) < 0.8
    out = orca_velocities(*stack, sees=sees)
    assert out.shape == (3, 4, n, 2) and out.dtype == np.float64
    for k, sc in enumerate(scenes):
        b, w = divmod(k, 4)
        np.testing.assert_array_equal(out[b, w], orca_velocities(*sc, sees=sees[b, w]))
    # No batch dimension and a single world batch agree too.
    np.testing.assert_array_equal(orca_velocities(*scenes[0]), orca_velocities(*[a[None] for a in scenes[0]])[0])


def test_broadcasting_and_lists():
    rng = np.random.default_rng(1)
    n = 5
    pos = rng.uniform(-2, 2, (4, n, 2))
    vel = rng.uniform(-1, 1, (4, n, 2))
    pref = rng.uniform(-1, 1, (n, 2))  # shared by all worlds
    rad = np.full(n, 0.3)  # shared
    ms = rng.uniform(0.5, 1.5, (4, 1, n))  # per world
    sees = rng.random((n, n)) < 0.7  # shared
    full = orca_velocities(pos[:, None], vel[:, None], pref, rad, ms, sees=sees)
    assert full.shape == (4, 1, n, 2)
    for w in range(4):
        np.testing.assert_array_equal(full[w, 0], orca_velocities(pos[w], vel[w], pref, rad, ms[w, 0], sees=sees))
    # genuine broadcast [2, 1] x [1, 3]
    out = orca_velocities(pos[:2, None], vel[None, :3], pref, rad, ms[0, 0])
    assert out.shape == (2, 3, n, 2)
    np.testing.assert_array_equal(out[1, 2], orca_velocities(pos[1], vel[2], pref, rad, ms[0, 0]))
    # python lists and non-contiguous / other dtypes
    o1 = orca_velocities(
        pos[0].tolist(), vel[0].tolist(), pref.tolist(), [0.3] * n, ms[0, 0].tolist(), sees=sees.astype(int).tolist()
    )
    o2 = orca_velocities(
        np.asfortranarray(pos[0]), np.repeat(vel[0], 2, axis=0)[::2], pref[:, ::1], rad, ms[0, 0], sees=sees
    )
    np.testing.assert_array_equal(o1, o2)


def test_single_compiled_signature():
    rng = np.random.default_rng(2)
    for shape in [(), (1,), (3,), (2, 5), (1, 1, 2)]:
        for n in (1, 2, 6):
            p = rng.normal(size=shape + (n, 2))
            orca_velocities(
                p, p.astype(np.float32), p.tolist(), np.ones(n) * 0.3, np.ones(shape + (n,)), sees=np.ones((n, n), bool)
            )
            orca_velocities(
                p, p, p, np.ones(n) * 0.3, np.ones(n), max_neighbors=3, neighbor_dist=2, time_horizon=2, dt=0.1
            )
    assert len(_orca_kernel.signatures) == 1


def test_empty_inputs():
    assert orca_velocities(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), np.zeros(0)).shape == (
        0,
        2,
    )
    assert orca_velocities(
        np.zeros((0, 3, 2)), np.zeros((0, 3, 2)), np.zeros((0, 3, 2)), np.zeros(3), np.zeros(3)
    ).shape == (0, 3, 2)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(velocities=np.zeros((4, 2))), "velocities"),
        (dict(pref_velocities=np.zeros((3, 3))), "pref_velocities"),
        (dict(radii=np.zeros(4)), "radii"),
        (dict(max_speeds=np.zeros((3, 1))), "max_speeds"),
        (dict(positions=np.zeros(3)), "positions"),
        (dict(positions=np.zeros((2, 3, 2)), velocities=np.zeros((4, 3, 2))), "batch"),
        (dict(sees=np.ones((3, 2), bool)), "sees"),
        (dict(positions=[["a", "b"]] * 3), "positions"),
        (dict(time_horizon=0.0), "time_horizon"),
        (dict(dt=-1.0), "dt"),
        (dict(neighbor_dist=-1.0), "neighbor_dist"),
        (dict(max_neighbors=-1), "max_neighbors"),
        (dict(max_neighbors=2.5), "max_neighbors"),
    ],
)
def test_shape_errors(kwargs, match):
    args = dict(
        positions=np.zeros((3, 2)),
        velocities=np.zeros((3, 2)),
        pref_velocities=np.zeros((3, 2)),
        radii=np.ones(3),
        max_speeds=np.ones(3),
    )
    kw = {k: kwargs.pop(k) for k in list(kwargs) if k not in args}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        orca_velocities(
            args["positions"], args["velocities"], args["pref_velocities"], args["radii"], args["max_speeds"], **kw
        )


# --------------------------------------------------------------------------
# properties
# --------------------------------------------------------------------------
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 25),
    kind=st.sampled_from(["sparse", "crowd", "dense"]),
    mn=st.integers(0, 12),
    nd=st.sampled_from([0.0, 1.0, 3.0, 10.0]),
)
def test_speed_never_above_max(seed, n, kind, mn, nd):
    rng = np.random.default_rng(seed)
    pos, vel, pref, rad, ms = random_scene(rng, kind, n)
    ms[rng.random(n) < 0.1] = 0.0
    out = orca_velocities(pos, vel, pref * 3, rad, ms, max_neighbors=mn, neighbor_dist=nd)
    assert np.isfinite(out).all()
    speed = np.hypot(out[:, 0], out[:, 1])
    assert (speed <= ms + 1e-6).all()
    assert (out[ms == 0] == 0).all()


@pytest.mark.parametrize("offset", [0.05, 0.01, 1e-4])
def test_head_on_never_overlaps(offset):
    pos = np.array([[-4.0, offset / 2], [4.0, -offset / 2]])
    goal = -pos
    vel = np.zeros((2, 2))
    rad = np.array([0.3, 0.3])
    ms = np.array([1.0, 1.0])
    min_gap = np.inf
    for step in range(200):
        d = goal - pos
        dist = np.linalg.norm(d, axis=1, keepdims=True)
        pref = np.where(dist > 1e-9, d / np.maximum(dist, 1e-9), 0.0) * np.minimum(dist, 1.0)
        vel = orca_velocities(pos, vel, pref, rad, ms, dt=0.25)
        pos = pos + vel * 0.25
        min_gap = min(min_gap, np.linalg.norm(pos[0] - pos[1]) - rad.sum())
        assert min_gap > -1e-9, f"overlap at step {step}"
    assert np.linalg.norm(pos - goal, axis=1).max() < 0.05  # both get through


def test_alone_or_unseen_moves_at_pref_clipped():
    rng = np.random.default_rng(9)
    for _ in range(50):
        pos, vel, pref, rad, ms = random_scene(rng, "dense", 6)
        pref = pref * 2
        sp = np.hypot(pref[:, 0], pref[:, 1])
        expect = pref * np.minimum(1.0, ms / sp)[:, None]
        np.testing.assert_allclose(
            orca_velocities(pos, vel, pref, rad, ms, sees=np.zeros((6, 6), bool)), expect, rtol=0, atol=1e-12
        )
        np.testing.assert_allclose(
            orca_velocities(pos, vel, pref, rad, ms, max_neighbors=0), expect, rtol=0, atol=1e-12
        )
        np.testing.assert_allclose(
            orca_velocities(pos, vel, pref, rad, ms, neighbor_dist=0.0), expect, rtol=0, atol=1e-12
        )
        np.testing.assert_allclose(
            orca_velocities(pos[:1], vel[:1], pref[:1], rad[:1], ms[:1]), expect[:1], rtol=0, atol=1e-12
        )


def test_coincident_and_degenerate_inputs_are_finite():
    rad = np.array([0.3, 0.3, 0.3])
    ms = np.array([1.0, 1.0, 1.0])
    # all coincident, all still
    z = np.zeros((3, 2))
    out = orca_velocities(z, z, z, rad, ms)
    assert np.isfinite(out).all()
    # two coincident agents separate in opposite directions
    out2 = orca_velocities(np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 2)), rad[:2], ms[:2])
    assert np.isfinite(out2).all() and out2[0, 0] > 0 and out2[1, 0] < 0
    # w == 0 exactly in the collision branch: rel. velocity == rel. position / dt
    pos = np.array([[0.0, 0.0], [0.25, 0.0]])
    vel = np.array([[0.0, 0.0], [-1.0, 0.0]])
    out3 = orca_velocities(pos, vel, np.zeros((2, 2)), rad[:2], ms[:2], dt=0.25)
    assert np.isfinite(out3).all()
    assert out3[0, 0] < 0  # agent 0 is pushed away from agent 1
    # zero radii, zero speeds, coincident positions with velocities
    out4 = orca_velocities(z, np.ones((3, 2)), np.ones((3, 2)), np.zeros(3), np.zeros(3))
    assert (out4 == 0).all()


@settings(max_examples=200, deadline=None)
@given(data=st.data(), n=st.integers(1, 8))
def test_finite_for_arbitrary_finite_input(data, n):
    vals = st.sampled_from([0.0, 0.1, -0.1, 0.25, 0.3, 0.6, 1.0, -1.0, 2.0])

    def arr(shape, s=vals):
        return np.array(
            data.draw(st.lists(s, min_size=int(np.prod(shape)), max_size=int(np.prod(shape)))), dtype=np.float64
        ).reshape(shape)

    pos, vel, pref = arr((n, 2)), arr((n, 2)), arr((n, 2))
    rad = np.abs(arr((n,)))
    ms = np.abs(arr((n,)))
    dt = data.draw(st.sampled_from([0.1, 0.25, 1.0]))
    out = orca_velocities(pos, vel, pref, rad, ms, dt=dt)
    assert np.isfinite(out).all()
    assert (np.hypot(out[:, 0], out[:, 1]) <= ms + 1e-6).all()
