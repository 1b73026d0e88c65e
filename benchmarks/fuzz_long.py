"""The long fuzz run: a million world steps over random settings and scenes, plus ORCA-only crowds.

Part 1 (``total_steps`` world steps): batches of worlds under random settings (every scenario,
kinematics, action type, visibility, collision check, randomised attributes, 0-50 humans), with
scenes from the samplers (through ``CrowdNavVectorEnv``, autoresets included) or generated ones
(overlapping and coincident starts, humans at their goals, zero and maximal speeds, the robot on a
human or at its goal); random, stopping and extreme actions. Every step is checked with the
invariants of ``crowd_sim.checks`` (no NaN/inf, speeds within limits, the reward cases), by its
``fuzz_steps``; a failed check is counted as a violation and the run goes on.

Part 2 (``crowd_steps`` agent steps): ORCA-only crowds (what the humans do when the robot is
invisible) from separated starts, by setting: how often two humans overlap, how deep, and why
(linearProgram3 involved; not each other's neighbours; or both solved and saw each other).

    python benchmarks/fuzz_long.py                      # 1,000,000 steps -> results/fuzz_long.json
    python benchmarks/fuzz_long.py --steps 200000 --crowd-steps 2000000 --out /tmp/f.json

Single-threaded (numba's ORCA kernel is serial); prints a summary and writes JSON.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path
from typing import Any, Dict, Optional

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


#: ORCA-only crowd settings of part 2: (name, scenario, humans, randomised attributes, circle radius).
CROWDS = (
    ("paper: circle 5", "circle_crossing", 5, False, 4.0),
    ("circle 10", "circle_crossing", 10, False, 4.0),
    ("circle 15", "circle_crossing", 15, False, 4.0),
    ("circle 5, randomised", "circle_crossing", 5, True, 4.0),
    ("square 5", "square_crossing", 5, False, 4.0),
    ("square 20", "square_crossing", 20, False, 4.0),
    ("square 50", "square_crossing", 50, False, 4.0),
    ("square 20, randomised", "square_crossing", 20, True, 4.0),
)


def crowd_collisions(agent_steps_per_setting: int, seed: int, worlds: int = 50, horizon: int = 100) -> list:
    """Part 2: overlap statistics of ORCA-only crowds from sampled (separated) starts, per setting."""
    from crowd_sim.checks import pair_min_gaps
    from crowd_sim.config import CrowdNavConfig
    from crowd_sim.orca import _orca_velocities_info
    from crowd_sim.scenarios import sample_humans
    from crowd_sim.world import preferred_velocities

    rows = []
    for name, scenario, n, randomize, radius in CROWDS:
        config = CrowdNavConfig(scenario=scenario, human_num=n, randomize_attributes=randomize, circle_radius=radius)
        rng = np.random.default_rng(seed)
        margin, dt = config.orca_radius_margin, config.time_step
        row = dict(
            setting=name,
            humans=n,
            pair_steps=0,
            agent_steps=0,
            lp3_agent_steps=0,
            overlapping_pair_steps=0,
            overlapping_pair_steps_at_step_end=0,
            new_overlaps=0,
            worst_overlap_m=0.0,
            new_overlaps_by_cause={
                "linearProgram3": 0,
                "not each other's neighbours": 0,
                "both solved, started within the ORCA margin": 0,
                "both solved, started apart": 0,
            },
            worst_overlap_by_cause_m={},
            step_end_overlaps_both_solved=0,
        )
        iu = np.triu_indices(n, 1)
        while row["agent_steps"] < agent_steps_per_setting:
            specs = [sample_humans(rng, config) for _ in range(worlds)]
            pos = np.stack([s.position for s in specs])
            goal = np.stack([s.goal for s in specs])
            rad = np.stack([s.radius for s in specs])
            vp = np.stack([s.v_pref for s in specs])
            vel = np.zeros_like(pos)
            prev = np.zeros((worlds, len(iu[0])), bool)
            for _ in range(horizon):
                new, info, nbr = _orca_velocities_info(
                    pos,
                    vel,
                    preferred_velocities(pos, goal),
                    rad + margin,
                    vp,
                    dt=dt,
                    neighbor_dist=config.orca_neighbor_dist,
                    max_neighbors=config.orca_max_neighbors,
                    return_neighbors=True,
                )
                during = pair_min_gaps(pos, new, rad, dt)[:, iu[0], iu[1]]
                start = pair_min_gaps(pos, np.zeros_like(pos), rad, dt)[:, iu[0], iu[1]]
                end = pair_min_gaps(pos + new * dt, np.zeros_like(pos), rad, dt)[:, iu[0], iu[1]]
                over = during < 0
                row["pair_steps"] += over.size
                row["agent_steps"] += worlds * n
                row["lp3_agent_steps"] += int(info[..., 2].sum())
                row["overlapping_pair_steps"] += int(over.sum())
                row["overlapping_pair_steps_at_step_end"] += int((end < 0).sum())
                if over.any():
                    row["worst_overlap_m"] = min(row["worst_overlap_m"], float(during.min()))
                solved = info[..., 2] == 0
                mutual = np.zeros((worlds, n, n), bool)
                for b in range(worlds):
                    for i in range(n):
                        mutual[b, i, nbr[b, i][nbr[b, i] >= 0]] = True
                mutual &= np.swapaxes(mutual, 1, 2) & solved[:, :, None] & solved[:, None, :]
                row["step_end_overlaps_both_solved"] += int(((end < 0) & mutual[:, iu[0], iu[1]]).sum())
                for b, k in zip(*np.nonzero(over & ~prev)):
                    i, j = iu[0][k], iu[1][k]
                    row["new_overlaps"] += 1
                    if info[b, i, 2] or info[b, j, 2]:
                        cause = "linearProgram3"
                    elif j not in nbr[b, i] or i not in nbr[b, j]:
                        cause = "not each other's neighbours"
                    elif start[b, k] < 2 * margin:
                        cause = "both solved, started within the ORCA margin"
                    else:
                        cause = "both solved, started apart"
                    row["new_overlaps_by_cause"][cause] += 1
                    worst = row["worst_overlap_by_cause_m"]
                    worst[cause] = min(worst.get(cause, 0.0), float(during[b, k]))
                prev = over
                pos, vel = pos + new * dt, new
        row["overlap_rate_per_pair_step"] = row["overlapping_pair_steps"] / max(row["pair_steps"], 1)
        row["lp3_rate"] = row["lp3_agent_steps"] / max(row["agent_steps"], 1)
        rows.append(row)
    return rows


def run(
    total_steps: int = 1_000_000, seed: int = 0, out: Optional[str] = None, crowd_steps: Optional[int] = None
) -> Dict[str, Any]:
    """Both parts; ``crowd_steps`` agent steps per crowd setting (default: ``total_steps``)."""
    from crowd_sim.checks import fuzz_steps

    crowd_steps = total_steps if crowd_steps is None else crowd_steps
    start = time.perf_counter()
    summary = fuzz_steps(total_steps, seed)
    summary["fuzz_seconds"] = time.perf_counter() - start
    t = time.perf_counter()
    summary["crowds"] = crowd_collisions(crowd_steps, seed)
    summary["crowd_seconds"] = time.perf_counter() - t
    summary.update(
        seed=seed,
        total_steps=total_steps,
        crowd_agent_steps_per_setting=crowd_steps,
        seconds=time.perf_counter() - start,
        python=sys.version.split()[0],
        machine=platform.machine(),
        command=" ".join(["python", "benchmarks/fuzz_long.py"] + sys.argv[1:]) if __name__ == "__main__" else None,
    )
    if out:
        from sb3_crowd.callbacks import write_json_atomic

        write_json_atomic(out, summary, indent=2)
    return summary


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=1_000_000, help="checked world steps of part 1")
    p.add_argument("--crowd-steps", type=int, default=None, help="agent steps per crowd setting (part 2)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=str(ROOT / "results" / "fuzz_long.json"))
    args = p.parse_args(argv)
    s = run(args.steps, args.seed, args.out, args.crowd_steps)
    print(
        f"part 1: {s['world_steps']} world steps in {s['batches']} batches, {s['fuzz_seconds']:.0f} s: "
        f"{s['violations']} violations; events {s['events']}; max human speed excess "
        f"{s['max_human_speed_excess_rel']:.2e} (relative)"
    )
    print(
        f"part 2: ORCA-only crowds, {s['crowd_agent_steps_per_setting']} agent steps per setting, "
        f"{s['crowd_seconds']:.0f} s"
    )
    for r in s["crowds"]:
        print(
            f"  {r['setting']:<24} overlap rate {r['overlap_rate_per_pair_step']:.2e} per pair-step "
            f"(at step ends {r['overlapping_pair_steps_at_step_end']}), new overlaps {r['new_overlaps']}, "
            f"worst {r['worst_overlap_m']:.3f} m, LP3 {r['lp3_rate']:.3%}; causes {r['new_overlaps_by_cause']}, "
            f"worst by cause {r['worst_overlap_by_cause_m']}, step-end overlaps of pairs both solved "
            f"{r['step_end_overlaps_both_solved']}"
        )
    print(f"wrote {args.out}")
    return 0 if s["violations"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
