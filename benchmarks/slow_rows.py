"""Why two rows are slower than the paper: LM-SARL (invisible) and CADRL (visible) against SARL.

Evaluates each shipped model on the 500 test cases of its setting with per-episode records
(``sb3-crowd eval --episodes-out``), and splits the successful episodes' navigation time into the
path the robot drives and the speed it drives it at (time = path / mean speed, per episode), next
to what shapes either: the detour (SPL, the shortest path over the driven one), the heading
changes (path irregularity), the clearance kept from the humans (smallest distance) and the time
spent standing.

    python benchmarks/slow_rows.py [--runs runs/slow_rows]

Writes ``results/slow_rows.{md,json}``. Each evaluation is cached in ``--runs`` (rerunning reuses
it).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys

from sb3_crowd.reproduce import TOLERANCE_AMOUNTS, paper_row

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
#: (slow row, its SARL reference, env id): the rows whose time missed the paper's tolerance with the
#: earlier recipe's models.
PAIRS = [
    ("lm_sarl-invisible", "sarl-invisible", "CrowdNav/CircleCrossing-v0"),
    ("cadrl-visible", "sarl-visible", "CrowdNav/CircleCrossingVisible-v0"),
]
TIME_TOLERANCE = TOLERANCE_AMOUNTS["nav_time"]
COLUMNS = (
    ("nav_time", "time (s)", 2),
    ("path_length", "path (m)", 2),
    ("speed_mean", "mean speed (m/s)", 3),
    ("spl", "SPL", 3),
    ("path_irregularity", "path irregularity (rad/m)", 3),
    ("min_dist", "smallest distance (m)", 3),
    ("stalled_time", "standing (s)", 2),
)


def episodes(runs: str, model: str, env_id: str) -> list:
    """The model's successful test episodes (a dict per episode), evaluated once into ``runs``."""
    path = os.path.join(runs, f"{model}.csv")
    if not os.path.exists(path):
        os.makedirs(runs, exist_ok=True)
        cmd = [sys.executable, "-m", "sb3_crowd.cli", "eval", "--model", model, "--env", env_id]
        cmd += ["--episodes", "500", "--no-progress", "--episodes-out", path + ".tmp.csv"]
        env = dict(os.environ, OMP_NUM_THREADS="1", MPLBACKEND="Agg")
        subprocess.run(cmd, check=True, cwd=ROOT, env=env, stdout=subprocess.DEVNULL)
        os.replace(path + ".tmp.csv", path)
    import csv

    with open(path) as f:
        rows = list(csv.DictReader(f))
    return [{k: float(v) for k, v in r.items() if k not in ("case", "event")} for r in rows if r["event"] == "success"]


def summary(rows: list) -> dict:
    out = {key: sum(r[key] for r in rows) / len(rows) for key, _, _ in COLUMNS}
    out["episodes"] = len(rows)
    return out


def split_of_gap(slow: dict, ref: dict) -> dict:
    """The time ratio next to the path ratio and the speed ratio, and the path's log share of the
    gap, log(path ratio) / (log(path ratio) - log(speed ratio)) (above 1: the speed made up part)."""
    time = math.log(slow["nav_time"] / ref["nav_time"])
    path = math.log(slow["path_length"] / ref["path_length"])
    speed = math.log(ref["speed_mean"] / slow["speed_mean"])
    return dict(
        time_ratio=slow["nav_time"] / ref["nav_time"],
        path_ratio=slow["path_length"] / ref["path_length"],
        speed_ratio=slow["speed_mean"] / ref["speed_mean"],
        path_share=path / (path + speed) if path + speed else None,
        measured_log_time=time,
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", default="runs/slow_rows", help="cached per-episode evaluations")
    parser.add_argument("--results", default="results")
    args = parser.parse_args(argv)
    doc = {}
    lines = [
        "# LM-SARL (invisible) and CADRL (visible), the rows once slower than the paper's, against SARL",
        "",
        "Command: `python benchmarks/slow_rows.py` (the shipped models, the 500 test cases of each "
        "setting, per-episode records of `sb3-crowd eval --episodes-out`; means over the successful "
        "episodes). Reporting only: nothing here is chosen on these cases.",
        "",
        "Per episode, time = path / mean speed, so the time gap against SARL splits into a longer path "
        "and a lower speed: log(time ratio) ≈ log(path ratio) − log(speed ratio) (means over episodes, so "
        "not exactly).",
        "",
    ]
    for slow, ref, env_id in PAIRS:
        a, b = summary(episodes(args.runs, slow, env_id)), summary(episodes(args.runs, ref, env_id))
        gap = split_of_gap(a, b)
        method, setting = slow.split("-", 1)
        paper_time = paper_row(setting, method)["nav_time"]
        doc[slow] = dict(reference=ref, env=env_id, slow=a, sarl=b, gap=gap, paper_nav_time=paper_time)
        lines += [
            f"## {slow} against {ref} (`{env_id}`)",
            "",
            "| model | successes | " + " | ".join(label for _, label, _ in COLUMNS) + " |",
            "|---|---|" + "---|" * len(COLUMNS),
        ]
        for name, m in ((slow, a), (ref, b)):
            cells = " | ".join(f"{m[key]:.{digits}f}" for key, _, digits in COLUMNS)
            lines.append(f"| {name} | {m['episodes']} | {cells} |")
        lines += [
            "",
            f"Time × {gap['time_ratio']:.3f}: path × {gap['path_ratio']:.3f}, speed × {gap['speed_ratio']:.3f}; "
            f"in log points, {math.log(gap['path_ratio']):+.3f} from the path and "
            f"{-math.log(gap['speed_ratio']):+.3f} from the speed.",
            "",
        ]
    lines += ["## What it says", ""]
    for slow, d in doc.items():
        a, b, gap = d["slow"], d["sarl"], d["gap"]
        paper = d["paper_nav_time"]
        verdict = "within" if a["nav_time"] <= paper + TIME_TOLERANCE else "outside"
        shape = (
            f"{'faster' if a['speed_mean'] > b['speed_mean'] else 'slower'} than SARL ({a['speed_mean']:.3f} "
            f"against {b['speed_mean']:.3f} m/s) along a path {gap['path_ratio']:.2f}x as long (SPL {a['spl']:.3f} "
            f"against {b['spl']:.3f}), turning {a['path_irregularity'] / b['path_irregularity']:.2f}x as much per "
            f"metre, and keeps {a['min_dist'] / b['min_dist']:.2f}x SARL's smallest distance from the humans"
        )
        if gap["time_ratio"] <= 1:
            why = ": it is not slower than SARL, so there is no gap to split."
        else:
            why = f": the {'longer path' if gap['path_share'] > 0.5 else 'lower speed'} is most of its gap" + (
                " (its higher speed makes up part of it)."
                if a["speed_mean"] > b["speed_mean"] and gap["path_share"] > 0.5
                else "."
            )
        lines.append(
            f"- **{slow}** takes {a['nav_time']:.2f} s against the paper's {paper:.2f} s ({verdict} the "
            f"tolerance of +{TIME_TOLERANCE} s) and drives {shape}{why}"
        )
    lines += [
        "",
        "## Next experiments",
        "",
        "Each method's own part, on the dev split:",
        "",
        "- LM-SARL: with the local map zeroed (SARL's input in LM-SARL's network), which says what the "
        "map of the crowd around each human changes in its path.",
        "- CADRL: its value of a crowd is the minimum of the pairwise values over the humans (the paper's "
        "maximin), trained among one human. Trained among five (the value still pairwise), it was faster "
        "on the dev split (`recipe_candidates_cadrl_visible.md`); its own path against SARL's among five "
        "is the next look.",
        "",
    ]
    os.makedirs(args.results, exist_ok=True)
    with open(os.path.join(args.results, "slow_rows.json"), "w") as f:
        json.dump(doc, f, indent=1)
    with open(os.path.join(args.results, "slow_rows.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
