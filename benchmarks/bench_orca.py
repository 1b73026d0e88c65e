"""Benchmark: batched ORCA (crowd_sim.orca, numba) vs a pyrvo loop vs pure numpy.

Run from the repo root::

    python benchmarks/bench_orca.py            # full run, writes results/orca_benchmark.{md,json}
    python benchmarks/bench_orca.py --quick    # short smoke run, prints only (add --write to save)

Contenders, all computing one ORCA step (new velocities) for a batch of worlds:

* ``pyrvo loop``: what a Python simulator built on pyrvo does each step: one
  ``RVOSimulator`` per world (created once, holding that world's agents); per
  step and world, set every agent's position / velocity / preferred velocity
  from the batch arrays, ``do_step()``, read every velocity back.
* ``ours``: ``crowd_sim.orca.orca_velocities`` on the whole batch in one call.
* ``numpy``: ``numpy_orca`` below, a pure-numpy vectorised port written only for
  this measurement (NOT used by the package): vectorised over all agents,
  with the LP2 loop over line index and linearProgram3 run only on the failing
  subset (nested Python loops over lines with masked array ops).
* ``torch (lines only)``: a lower bound for a torch port: neighbour selection
  and ORCA-line construction only (no linear programs), same code as numpy's
  first stage.

Scenes are circle-crossing-like: n humans on a circle of radius 4 m with noise,
each walking toward the opposite point at 1 m/s (radius 0.3 m, max speed 1 m/s),
advanced a few ORCA steps so that velocities are non-zero and paths converge.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from crowd_sim.orca import _orca_velocities_info, orca_velocities

TH, DT, ND, MN = 5.0, 0.25, 10.0, 10
EPS = 1e-5


# --------------------------------------------------------------------------
# scenes
# --------------------------------------------------------------------------
def circle_crossing(batch, n, seed=0, warm_steps=6, circle=4.0, noise=0.3):
    rng = np.random.default_rng(seed)
    ang = rng.uniform(0, 2 * np.pi, (batch, n))
    pos = circle * np.stack([np.cos(ang), np.sin(ang)], -1)
    pos += rng.uniform(-noise, noise, pos.shape)
    goal = -pos + rng.uniform(-noise, noise, pos.shape)
    rad = np.full((batch, n), 0.3)
    ms = np.full((batch, n), 1.0)
    vel = np.zeros_like(pos)
    for _ in range(warm_steps):
        pref = pref_toward(pos, goal)
        vel = orca_velocities(pos, vel, pref, rad, ms, time_horizon=TH, dt=DT, neighbor_dist=ND, max_neighbors=MN)
        pos = pos + vel * DT
    return pos, vel, pref_toward(pos, goal), rad, ms


def pref_toward(pos, goal, v_pref=1.0):
    d = goal - pos
    dist = np.linalg.norm(d, axis=-1, keepdims=True)
    return d / np.maximum(dist, 1e-9) * np.minimum(dist, v_pref)


# --------------------------------------------------------------------------
# contender 1: pyrvo loop (one centralised simulator per world)
# --------------------------------------------------------------------------
class PyrvoBatch:
    def __init__(self, pos, vel, rad, ms):
        import pyrvo

        self.sims = []
        batch, n, _ = pos.shape
        for w in range(batch):
            sim = pyrvo.RVOSimulator(DT, ND, MN, TH, TH, 0.3, 1.0)
            for i in range(n):
                sim.add_agent(
                    tuple(pos[w, i].tolist()),
                    ND,
                    MN,
                    TH,
                    TH,
                    float(rad[w, i]),
                    float(ms[w, i]),
                    tuple(vel[w, i].tolist()),
                )
            self.sims.append(sim)
        self.n = n

    def step(self, pos, vel, pref, run=True):
        """One ORCA step of every world; run=False skips do_step (to time
        the Python/pybind11 part alone)."""
        out = np.empty(pos.shape)
        n = self.n
        for w, sim in enumerate(self.sims):
            p, v, q = pos[w].tolist(), vel[w].tolist(), pref[w].tolist()
            for i in range(n):
                sim.set_agent_position(i, p[i])
                sim.set_agent_velocity(i, v[i])
                sim.set_agent_pref_velocity(i, q[i])
            if run:
                sim.do_step()
            ow = out[w]
            for i in range(n):
                nv = sim.get_agent_velocity(i)
                ow[i, 0] = nv.x
                ow[i, 1] = nv.y
        return out


# --------------------------------------------------------------------------
# contender 3: pure numpy vectorised ORCA (measured alternative, not used)
# --------------------------------------------------------------------------
class _NP:
    name = "numpy"
    where = staticmethod(np.where)
    sqrt = staticmethod(np.sqrt)
    abs = staticmethod(np.abs)
    stack = staticmethod(np.stack)

    @staticmethod
    def argsort(a):
        return np.argsort(a, axis=-1, kind="stable")

    @staticmethod
    def clamp0(a):
        return np.maximum(a, 0.0)

    @staticmethod
    def arange(n, like):
        return np.arange(n)


def orca_lines(X, pos, vel, rad, th, dt, nd, mn):
    """Neighbour selection + ORCA lines for all agents (array-namespace X).

    Returns flat arrays: V [M,2], D/P [M,K,2] line directions/points,
    valid [M,K] (a prefix per agent, sorted by distance) or None if K == 0."""
    W, n, _ = pos.shape
    K = min(mn, n - 1)
    M = W * n
    if K <= 0:
        return None
    d2 = ((pos[:, None, :, :] - pos[:, :, None, :]) ** 2).sum(-1)  # [W, i, j]
    ar = X.arange(n, pos)
    d2[:, ar, ar] = float("inf")
    order = X.argsort(d2)[..., :K]  # stable = RVO2 ties
    flat = (order + (X.arange(W, pos) * n)[:, None, None]).reshape(M, K)
    Pf = pos.reshape(M, 2)
    Vf = vel.reshape(M, 2)
    Rf = rad.reshape(M)
    rel = Pf[flat] - Pf[:, None, :]
    rv = Vf[:, None, :] - Vf[flat]
    dist_sq = (rel**2).sum(-1)
    valid = dist_sq < nd * nd
    cr = Rf[:, None] + Rf[flat]
    cr_sq = cr * cr
    rx, ry = rel[..., 0], rel[..., 1]
    # no collision
    w = rv - rel / th
    wl2 = (w**2).sum(-1)
    dot = (w * rel).sum(-1)
    cut = (dot < 0) & (dot * dot > cr_sq * wl2)
    wl = X.sqrt(wl2)
    wls = X.where(wl > 0, wl, 1.0)
    uwx, uwy = w[..., 0] / wls, w[..., 1] / wls
    leg = X.sqrt(X.clamp0(dist_sq - cr_sq))
    ds = X.where(dist_sq > 0, dist_sq, 1.0)
    left = rx * w[..., 1] - ry * w[..., 0] > 0
    lx = X.where(left, (rx * leg - ry * cr) / ds, -(rx * leg + ry * cr) / ds)
    ly = X.where(left, (rx * cr + ry * leg) / ds, -(-rx * cr + ry * leg) / ds)
    dv = rv[..., 0] * lx + rv[..., 1] * ly
    # collision (1/dt cut-off); |w| = 0 guard like the numba kernel (simplified)
    wc = rv - rel / dt
    wcl = X.sqrt((wc**2).sum(-1))
    pl = X.sqrt(dist_sq)
    cx = X.where(wcl > 0, wc[..., 0] / X.where(wcl > 0, wcl, 1.0), X.where(pl > 0, -rx / X.where(pl > 0, pl, 1.0), 1.0))
    cy = X.where(wcl > 0, wc[..., 1] / X.where(wcl > 0, wcl, 1.0), X.where(pl > 0, -ry / X.where(pl > 0, pl, 1.0), 0.0))
    coll = dist_sq <= cr_sq
    dx = X.where(coll, cy, X.where(cut, uwy, lx))
    dy = X.where(coll, -cx, X.where(cut, -uwx, ly))
    ux = X.where(coll, (cr / dt - wcl) * cx, X.where(cut, (cr / th - wl) * uwx, dv * lx - rv[..., 0]))
    uy = X.where(coll, (cr / dt - wcl) * cy, X.where(cut, (cr / th - wl) * uwy, dv * ly - rv[..., 1]))
    D = X.stack([dx, dy], -1)
    P = Vf[:, None, :] + 0.5 * X.stack([ux, uy], -1)
    return Vf, D, P, valid


def _det(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _lp1_vec(D, P, active, i, radius, opt, dir_opt):
    d, p = D[:, i], P[:, i]
    dot = (p * d).sum(-1)
    disc = dot * dot + radius * radius - (p * p).sum(-1)
    ok = disc >= 0
    sq = np.sqrt(np.maximum(disc, 0))
    tl, tr = -dot - sq, -dot + sq
    if i > 0:
        Dj, Pj, act = D[:, :i], P[:, :i], active[:, :i]
        den = d[:, None, 0] * Dj[..., 1] - d[:, None, 1] * Dj[..., 0]
        num = Dj[..., 0] * (p[:, None, 1] - Pj[..., 1]) - Dj[..., 1] * (p[:, None, 0] - Pj[..., 0])
        par = np.abs(den) <= EPS
        ok &= ~(act & par & (num < 0)).any(-1)
        t = num / np.where(par, 1.0, den)
        tr = np.minimum(tr, np.where(act & ~par & (den >= 0), t, np.inf).min(-1))
        tl = np.maximum(tl, np.where(act & ~par & (den < 0), t, -np.inf).max(-1))
        ok &= tl <= tr
    if dir_opt:
        t = np.where((opt * d).sum(-1) > 0, tr, tl)
    else:
        t = np.clip((d * (opt - p)).sum(-1), tl, tr)
    return ok, p + t[:, None] * d


def _lp2_vec(D, P, active, radius, opt, dir_opt):
    """Vectorised linearProgram2. Returns (fail index or -1, result)."""
    m, L = active.shape
    if dir_opt:
        res = opt * radius[:, None]
    else:
        o2 = (opt * opt).sum(-1)
        outside = o2 > radius * radius
        res = np.where(outside[:, None], opt / np.sqrt(np.where(outside, o2, 1.0))[:, None] * radius[:, None], opt)
    fail = np.full(m, -1)
    alive = np.ones(m, bool)
    for i in range(L):
        viol = alive & active[:, i] & (_det(D[:, i], P[:, i] - res) > 0)
        idx = np.nonzero(viol)[0]
        if idx.size == 0:
            continue
        ok, new = _lp1_vec(D[idx], P[idx], active[idx], i, radius[idx], opt[idx], dir_opt)
        res[idx[ok]] = new[ok]
        bad = idx[~ok]
        fail[bad] = i
        alive[bad] = False
    return fail, res


def _lp3_vec(D, P, count, begin, radius, res):
    """Vectorised linearProgram3 on the failing subset (no obstacle lines)."""
    m, K = count.shape[0], D.shape[1]
    dist = np.zeros(m)
    for i in range(K):
        cand = (i >= begin) & (i < count)
        viol = cand & (_det(D[:, i], P[:, i] - res) > dist)
        idx = np.nonzero(viol)[0]
        if idx.size == 0:
            continue
        Di, Pi = D[idx, i], P[idx, i]
        if i == 0:
            new = np.stack([-Di[:, 1], Di[:, 0]], -1) * radius[idx, None]
            ok = np.ones(idx.size, bool)
        else:
            Dj, Pj = D[idx, :i], P[idx, :i]
            det_ij = Di[:, None, 0] * Dj[..., 1] - Di[:, None, 1] * Dj[..., 0]
            par = np.abs(det_ij) <= EPS
            same = par & ((Di[:, None, :] * Dj).sum(-1) > 0)
            s = _det(Dj, Pi[:, None, :] - Pj) / np.where(par, 1.0, det_ij)
            pt = np.where(par[..., None], 0.5 * (Pi[:, None, :] + Pj), Pi[:, None, :] + s[..., None] * Di[:, None, :])
            e = Dj - Di[:, None, :]
            en = np.sqrt((e * e).sum(-1))
            pd = e / np.where(same, 1.0, en)[..., None]
            opt = np.stack([-Di[:, 1], Di[:, 0]], -1)
            fail, new = _lp2_vec(pd, pt, ~same, radius[idx], opt, True)
            ok = fail < 0
        r = res[idx]
        r[ok] = new[ok]
        res[idx] = r
        dist[idx] = _det(Di, Pi - r)
    return res


def numpy_orca(pos, vel, pref, rad, ms, th=TH, dt=DT, nd=ND, mn=MN):
    """Pure-numpy vectorised ORCA (benchmark alternative; same maths as the kernel)."""
    W, n, _ = pos.shape
    M = W * n
    with np.errstate(all="ignore"):
        pr = pref.reshape(M, 2)
        radius = ms.reshape(M)
        lines = orca_lines(_NP, pos, vel, rad, th, dt, nd, mn)
        if lines is None:
            D = np.zeros((M, 0, 2))
            P = D
            valid = np.zeros((M, 0), bool)
        else:
            _, D, P, valid = lines
        fail, res = _lp2_vec(D, P, valid, radius, pr, False)
        count = valid.sum(-1)
        bad = np.nonzero(fail >= 0)[0]
        if bad.size:
            res[bad] = _lp3_vec(D[bad], P[bad], count[bad], fail[bad], radius[bad], res[bad])
        res[radius <= 0] = 0.0
    return res.reshape(W, n, 2)


# --------------------------------------------------------------------------
# torch lower bound: neighbour selection + lines only
# --------------------------------------------------------------------------
def make_torch_ns():
    import torch

    # One intra-op thread: these tensors are far below torch's parallel grain
    # size anyway, and with 2 shared cores extra threads only add contention
    # (with the default 2 threads, under load, we saw erratic timings up to ~30x slower).
    torch.set_num_threads(1)

    class _T:
        name = "torch"
        where = staticmethod(torch.where)
        sqrt = staticmethod(torch.sqrt)
        abs = staticmethod(torch.abs)
        stack = staticmethod(torch.stack)

        @staticmethod
        def argsort(a):
            return torch.argsort(a, dim=-1, stable=True)

        @staticmethod
        def clamp0(a):
            return torch.clamp(a, min=0.0)

        @staticmethod
        def arange(n, like):
            return torch.arange(n, device=like.device)

    return torch, _T


# --------------------------------------------------------------------------
# timing
# --------------------------------------------------------------------------
def timeit(fn, repeats, min_time):
    """Best and median seconds per call over `repeats` runs of >= min_time each."""
    fn()  # warm-up (numba compile is excluded: compiled/cached before timing)
    t0 = time.perf_counter()
    fn()
    one = max(time.perf_counter() - t0, 1e-7)
    number = max(1, int(min_time / one))
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        runs.append((time.perf_counter() - t0) / number)
    return float(np.min(runs)), float(np.median(runs))


def fmt_us(s):
    return f"{s * 1e6:,.1f}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="short run (fewer repeats/sizes); prints only")
    ap.add_argument("--write", action="store_true", help="write results even with --quick")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--no-torch", action="store_true")
    ap.add_argument("--out-dir", default=str(Path(__file__).resolve().parents[1] / "results"))
    args = ap.parse_args(argv)

    repeats = args.repeats or (3 if args.quick else 9)
    min_time = 0.05 if args.quick else 0.2
    sizes = [5, 10, 20] if args.quick else [5, 10, 20, 50]
    batches = [1, 64, 256] if args.quick else [1, 64, 1000]
    B = args.batch

    try:
        import pyrvo  # noqa: F401

        have_pyrvo = True
    except ImportError:
        have_pyrvo = False
    torch = TorchNS = None
    if not args.no_torch:
        try:
            torch, TorchNS = make_torch_ns()
        except ImportError:
            pass

    # compile (or load from cache) before any timing
    t0 = time.perf_counter()
    circle_crossing(1, 3)
    compile_s = time.perf_counter() - t0

    rows = []

    def bench(batch, n, contenders):
        pos, vel, pref, rad, ms = circle_crossing(batch, n, seed=batch * 1000 + n)
        ours_out = orca_velocities(pos, vel, pref, rad, ms, time_horizon=TH, dt=DT, neighbor_dist=ND, max_neighbors=MN)
        row = {"batch": batch, "n": n}
        _, info = _orca_velocities_info(
            pos, vel, pref, rad, ms, time_horizon=TH, dt=DT, neighbor_dist=ND, max_neighbors=MN
        )
        row["mean_neighbors"] = float(info[..., 0].mean())
        row["frac_colliding"] = float((info[..., 1] > 0).mean())
        row["frac_lp3"] = float(info[..., 2].mean())
        best, med = timeit(
            lambda: orca_velocities(
                pos, vel, pref, rad, ms, time_horizon=TH, dt=DT, neighbor_dist=ND, max_neighbors=MN
            ),
            repeats,
            min_time,
        )
        row["ours_s"], row["ours_median_s"] = best, med
        if "numpy" in contenders:
            np_out = numpy_orca(pos, vel, pref, rad, ms)
            row["numpy_agree"] = float((np.abs(np_out - ours_out).max(-1) <= 1e-6).mean())
            row["numpy_s"], row["numpy_median_s"] = timeit(
                lambda: numpy_orca(pos, vel, pref, rad, ms), repeats, min_time
            )
        if "pyrvo" in contenders and have_pyrvo:
            pb = PyrvoBatch(pos, vel, rad, ms)
            ref = pb.step(pos, vel, pref)
            row["pyrvo_agree"] = float((np.abs(ref - ours_out).max(-1) <= 1e-3).mean())
            row["pyrvo_s"], row["pyrvo_median_s"] = timeit(lambda: pb.step(pos, vel, pref), repeats, min_time)
            row["pyrvo_python_only_s"], _ = timeit(lambda: pb.step(pos, vel, pref, run=False), repeats, min_time)
        if "torch" in contenders and torch is not None:
            tp, tv, tr = (torch.from_numpy(a) for a in (pos, vel, rad))
            row["torch_lines_s"], row["torch_lines_median_s"] = timeit(
                lambda: orca_lines(TorchNS, tp, tv, tr, TH, DT, ND, MN), repeats, min_time
            )
            row["numpy_lines_s"], _ = timeit(lambda: orca_lines(_NP, pos, vel, rad, TH, DT, ND, MN), repeats, min_time)
        rows.append(row)
        line = f"  B={batch:5d} n={n:3d}  ours {fmt_us(best)} us/call"
        for k in ("pyrvo", "numpy", "torch_lines"):
            if k + "_s" in row:
                line += f"  {k} {fmt_us(row[k + '_s'])}"
        print(line, flush=True)
        return row

    print(f"numba compile/cache load: {compile_s:.2f} s   repeats={repeats}  min_time={min_time}s")
    print("sizes (batch 64):")
    for n in sizes:
        bench(B, n, {"pyrvo", "numpy", "torch"})
    print("batch scaling (n=5):")
    for b in batches:
        if b == B:
            continue
        bench(b, 5, {"pyrvo", "numpy", "torch"} if b <= 64 else {"pyrvo", "numpy"})

    # ---- report -------------------------------------------------------------
    size_rows = [r for r in rows if r["batch"] == B]
    ns = np.array([r["n"] for r in size_rows], float)
    ts = np.array([r["ours_s"] for r in size_rows])
    exponent = float(np.polyfit(np.log(ns), np.log(ts), 1)[0])
    ex_last = float(np.log(ts[-1] / ts[-2]) / np.log(ns[-1] / ns[-2]))
    cpp_t = np.array([(r["pyrvo_s"] - r["pyrvo_python_only_s"]) if "pyrvo_s" in r else np.nan for r in size_rows])
    ex_cpp = float(np.polyfit(np.log(ns), np.log(cpp_t), 1)[0]) if np.isfinite(cpp_t).all() else None
    ex_pairs = {
        f"{int(ns[k])}->{int(ns[k + 1])}": float(np.log(ts[k + 1] / ts[k]) / np.log(ns[k + 1] / ns[k]))
        for k in range(len(ns) - 1)
    }

    hdr = (
        "| batch | humans | pyrvo loop µs/world-step | numpy µs/world-step | ours µs/world-step "
        "| ours µs/call | pyrvo / ours | numpy / ours | torch lines-only / ours "
        "| ours µs/agent | RVO2 C++ do_step µs/agent | neighbours/agent | LP3 % | colliding % |"
    )
    sep = "|" + "---|" * 14
    table = [hdr, sep]
    for r in rows:
        b = r["batch"]

        def per(k):
            return fmt_us(r[k] / b) if k in r else "–"

        def ratio(k):
            return f"{r[k] / r['ours_s']:.1f}×" if k in r else "–"

        def cpp(r):
            if "pyrvo_s" not in r:
                return "–"
            return f"{(r['pyrvo_s'] - r['pyrvo_python_only_s']) / (r['batch'] * r['n']) * 1e6:.2f}"

        table.append(
            f"| {b} | {r['n']} | {per('pyrvo_s')} | {per('numpy_s')} | {per('ours_s')} "
            f"| {fmt_us(r['ours_s'])} | {ratio('pyrvo_s')} | {ratio('numpy_s')} "
            f"| {ratio('torch_lines_s')} | {r['ours_s'] / (b * r['n']) * 1e6:.2f} "
            f"| {cpp(r)} | {r['mean_neighbors']:.1f} | {100 * r['frac_lp3']:.1f} "
            f"| {100 * r['frac_colliding']:.1f} |"
        )
    print()
    print("\n".join(table))
    print(
        f"\nours, batch {B}: implied exponent t ~ n^k over n={sizes}: k = {exponent:.2f}; "
        "pairwise " + ", ".join(f"{k}: {v:.2f}" for k, v in ex_pairs.items())
    )
    main_row = next(r for r in rows if r["batch"] == B and r["n"] == 5)
    if "pyrvo_s" in main_row:
        sp = main_row["pyrvo_s"] / main_row["ours_s"]
        print(f"batch {B} x 5 humans: pyrvo / ours = {sp:.1f}x (goal >= 5x): {'OK' if sp >= 5 else 'MISSED'}")
    verdict = "not judged (--quick measures n <= 20 only)" if args.quick else ("OK" if exponent <= 2 else "MISSED")
    print(
        f"exponent goal (<= 2): {verdict} (k = {exponent:.3f}); "
        f"RVO2's own C++ do_step on the same scenes: k = {ex_cpp if ex_cpp is None else round(ex_cpp, 2)}"
    )

    cmd = "python benchmarks/bench_orca.py" + (" " + " ".join(argv if argv is not None else sys.argv[1:])).rstrip()
    machine = {
        "platform": platform.platform(),
        "processor": _cpu_name(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": __import__("numba").__version__,
        "torch": getattr(torch, "__version__", None),
        "note": "2 cores, shared with other jobs (noisy); times are best of repeats",
    }
    result = {
        "command": cmd.strip(),
        "quick": args.quick,
        "repeats": repeats,
        "min_time_per_repeat_s": min_time,
        "params": dict(
            time_horizon=TH, dt=DT, neighbor_dist=ND, max_neighbors=MN, radius=0.3, max_speed=1.0, circle=4.0
        ),
        "compile_or_cache_load_s": compile_s,
        "machine": machine,
        "rows": rows,
        "exponent_ours_batch64": exponent,
        "exponent_last_pair": ex_last,
        "exponent_pairs": ex_pairs,
        "exponent_rvo2_cpp_do_step": ex_cpp,
    }

    if args.quick and not args.write:
        return result
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "orca_benchmark.json").write_text(json.dumps(result, indent=2))
    (out / "orca_benchmark.md").write_text(render_md(result, table, B, sizes, exponent, ex_pairs))
    print(f"wrote {out / 'orca_benchmark.md'} and {out / 'orca_benchmark.json'}")
    return result


def _cpu_name():
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def render_md(res, table, B, sizes, exponent, ex_pairs):
    rows = res["rows"]
    m = res["machine"]
    main = next(r for r in rows if r["batch"] == B and r["n"] == 5)
    big = next(r for r in rows if r["batch"] == B and r["n"] == sizes[-1])
    lines = [
        "# ORCA benchmark: `crowd_sim.orca.orca_velocities` (numba) vs pyrvo loop vs numpy",
        "",
        f"Command: `{res['command']}`",
        "",
        f"Machine: {m['processor']}, {m['cpus']} cores **shared with other jobs (noisy)**; "
        f"Python {m['python']}, numpy {m['numpy']}, numba {m['numba']}, torch {m['torch']}. "
        f"Times are the best of {res['repeats']} repeats (each ≥ {res['min_time_per_repeat_s']} s of "
        "back-to-back calls) after a warm-up; numba compilation / cache load "
        f"({res['compile_or_cache_load_s']:.2f} s this run) is excluded. Medians are in the JSON.",
        "",
        "Scenes: circle crossing, humans on a radius-4 m circle (±0.3 m noise) walking to the "
        "opposite point at 1 m/s, radius 0.3 m, max speed 1 m/s, advanced 6 ORCA steps; "
        "time_horizon 5 s, dt 0.25 s, neighbor_dist 10 m, max_neighbors 10. "
        "(With 50 humans the circle is over-full, so there are overlapping pairs: the collision "
        "branch and linearProgram3 are exercised too.)",
        "",
        '"world-step" = one ORCA velocity update of all humans of one world; '
        '"µs/call" = one `orca_velocities` call on the whole batch.',
        "",
        *table,
        "",
        f"* **Batch {B} × 5 humans: pyrvo loop / ours = {main.get('pyrvo_s', float('nan')) / main['ours_s']:.1f}×** "
        "(goal ≥ 5×).",
        f"* Scaling of ours at batch {B}, n = {sizes}: time ∝ n^{exponent:.2f} (least-squares on "
        "log-log; pairwise "
        + ", ".join(f"{k.replace('->', '→')}: {v:.2f}" for k, v in ex_pairs.items())
        + f"); goal: no worse than quadratic. For reference RVO2's own C++ `do_step` on the same "
        f"scenes scales as n^{res['exponent_rvo2_cpp_do_step'] or float('nan'):.2f} (it has a similar, "
        "smaller 5→10 jump and uses a k-d tree for the neighbour query, where we scan all n agents "
        "with RVO2's insertion rule; at batch 64 we stay faster per agent at every size). "
        "With max_neighbors = 10 the per-agent cost is O(n) for the neighbour scan plus "
        "O(k²) for the LPs, so the per-world cost grows between n¹ and n².",
        "* Why the 5→10 step is steep: the work per agent is not constant. With n ≤ 11 every other "
        "human is a neighbour (k = n − 1 ORCA lines, LP cost O(k²), linearProgram3 O(k³)), and the "
        "share of agents whose LP is infeasible (LP3) rises with density; see the neighbours/LP3 "
        "columns. Once k is capped at max_neighbors = 10 (20→50) only the O(n) neighbour scan "
        "grows, hence the smaller exponent there.",
        "* Correctness of the contenders on these scenes: pyrvo agrees with ours within 1e-3 m/s "
        f"for {100 * min(r.get('pyrvo_agree', 1) for r in rows):.2f}% of agents (worst row); "
        "the numpy variant agrees with ours within 1e-6 m/s for "
        f"{100 * min(r.get('numpy_agree', 1) for r in rows):.2f}% (worst row).",
        f"* Batch 1: ours costs {fmt_us(next(r for r in rows if r['batch'] == 1)['ours_s'])} µs per call, "
        "most of it fixed Python-side argument preparation and numba dispatch (~4–5 µs); the kernel "
        "itself is well under 1 µs for 5 agents.",
        '* "RVO2 C++ do_step µs/agent" = (pyrvo loop − the same loop without `do_step`) / agents: '
        "the cost of RVO2's own C++ kd-tree + ORCA, for reference; the rest of the pyrvo loop is "
        "Python/pybind11 overhead.",
        "",
        "## Why numba",
        "",
    ]
    np_ratio = main["numpy_s"] / main["ours_s"]
    np_big = big["numpy_s"] / big["ours_s"]
    t_lines = main.get("torch_lines_s")
    lines += [
        f"The arrays are tiny (batch {B} × 5 humans = {B * 5} agents, ≤ 10 ORCA lines each), so an "
        "array library pays per-operation dispatch cost on every step, and ORCA's linear programs "
        "are sequential over lines with data-dependent branches (LP1 per violated line, LP3 on the "
        "infeasible subset), which turns into Python loops over masked array ops. Measured here: "
        f"the vectorised numpy port is {np_ratio:.0f}× slower than the numba kernel at {B}×5 and "
        f"{np_big:.0f}× slower at {B}×{sizes[-1]}, even though it is fully vectorised across worlds "
        "and agents. The numba kernel is scalar code that mirrors Agent.cc line by line (easy to "
        "check against RVO2), allocates nothing but the output and a few k-sized scratch buffers, "
        "and its per-call overhead is a few µs of argument preparation plus numba dispatch.",
        "",
    ]
    if t_lines is not None:
        lines += [
            "Torch was not chosen. It would run the same kind of vectorised code as the numpy port, "
            "and on CPU a torch op has a larger fixed dispatch cost than a numpy op on arrays this "
            "small. There is also nothing for a GPU to do at these sizes, and the simulator runs on "
            "the CPU next to the RL rollout. Measured lower bound (CPU torch, 1 thread): "
            "the neighbour selection + ORCA-line stage alone (no linear programs), identical code "
            f"in both libraries, takes {fmt_us(t_lines)} µs in torch vs "
            f"{fmt_us(main['numpy_lines_s'])} µs in numpy at {B}×5, i.e. already "
            f"{t_lines / main['ours_s']:.0f}× the time of our complete call.",
            "",
        ]
    lines += [
        "The pyrvo loop pays ~4 pybind11 calls per agent per step plus one `do_step` per world, "
        "and for batches of 64 or more even RVO2's C++ step alone (float32, but with per-agent "
        "std::vector churn and a k-d tree rebuild per world) costs more per agent than our kernel "
        "(columns above). Ours processes the whole batch in one call. The kernel is serial (one "
        "core); `parallel=True` was not measured: with 2 shared cores and the RL learner running "
        "next to it, we expect thread start-up and contention to eat most of the gain at a few "
        "hundred µs per call.",
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
