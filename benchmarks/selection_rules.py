"""Model-selection rules compared on finished SARL study runs: which validated model to keep.

A training run validates a snapshot every ``val_freq`` env steps (500 val cases) and keeps the
best one by a rule on the validation metrics. This script evaluates *every* snapshot of the given
runs on the 500 test cases (cached in each run's ``test_evals.json``, the cache
``sarl_study.py`` uses), then replays each rule on the validation curve, causally (at each
validation time, the best model so far by the rule), and reports per rule and seed:

- time to quality: the wall-clock at which the model the rule holds first meets the target on
  the test cases;
- the final model's test metrics and whether it meets the target.

Rules only ever read validation metrics; the test cases judge them. Choosing a rule from this
table is a choice made with test-case outcomes, so the table says how many runs it is based on.

    python benchmarks/selection_rules.py --runs runs/study16/invisible_s0 runs/study16/invisible_s1 ...
"""

from __future__ import annotations

import argparse
import json
import os
import sys

# sarl_study.py sits next to this script, so it is importable when the script runs
from sarl_study import SETTINGS, cached_eval, meets

from sb3_crowd.callbacks import selection_score

SUCCESS_LINE = 0.99


def _weighted(weight: float):
    return lambda p: (weight * p["success_rate"] + p["reward"], p["reward"])


def _line(p):
    """Reward among val success >= the line; below it, 5 x success + reward."""
    if p["success_rate"] >= SUCCESS_LINE:
        return (1, p["reward"], p["success_rate"])
    return (0, 5.0 * p["success_rate"] + p["reward"], p["reward"])


RULES = {
    "1 x success + reward (current)": selection_score,
    f"reward among val success >= {SUCCESS_LINE}, else 5 x success + reward": _line,
    "5 x success + reward": _weighted(5.0),
    "reward only": lambda p: (p["reward"],),
    "success, then reward (lexicographic)": lambda p: (p["success_rate"], p["reward"]),
}


def replay(history: list, rule) -> list:
    """The model held after each validation point (causal: best so far by ``rule``)."""
    held, out = None, []
    for point in history:
        if held is None or rule(point) > rule(held):
            held = point
        out.append((point, held))
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", nargs="+", required=True, help="run directories (with validation.jsonl, snapshots)")
    parser.add_argument("--setting", choices=sorted(SETTINGS), default="invisible")
    parser.add_argument("--results", default="results")
    args = parser.parse_args(argv)
    env_id = SETTINGS[args.setting]

    runs = {}
    for run in args.runs:
        history = [json.loads(line) for line in open(os.path.join(run, "validation.jsonl"))]
        cache_path = os.path.join(run, "test_evals.json")
        cache = json.load(open(cache_path)) if os.path.exists(cache_path) else {}
        for point in history:  # every snapshot on the test cases
            point["test"] = cached_eval(cache, cache_path, point["snapshot"], env_id)
        runs[run] = history
        print(f"{run}: {len(history)} snapshots evaluated", flush=True)

    table = {}
    for name, rule in RULES.items():
        per_run = {}
        for run, history in runs.items():
            held = replay(history, rule)
            ttq = next((p["wall_clock"] for p, h in held if meets(h["test"], args.setting)), None)
            final = held[-1][1]
            per_run[run] = dict(
                time_to_quality=ttq,
                final_step=final["timesteps"],
                final_meets=meets(final["test"], args.setting),
                final_test={k: final["test"][k] for k in ("success_rate", "nav_time", "reward")},
            )
        table[name] = per_run
    oracle = {
        run: next((p["wall_clock"] for p in h if meets(p["test"], args.setting)), None) for run, h in runs.items()
    }

    command = "python benchmarks/selection_rules.py --runs " + " ".join(args.runs)
    from sb3_crowd.callbacks import write_json_atomic

    os.makedirs(args.results, exist_ok=True)
    write_json_atomic(
        os.path.join(args.results, "selection_rules.json"),
        dict(command=command, setting=args.setting, rules=table, first_snapshot_meeting=oracle),
    )
    lines = [
        f"# Model selection rules on {len(runs)} SARL runs ({args.setting}), judged on the 500 test cases",
        "",
        f"Command: `{command}`",
        "",
        "Each rule reads validation metrics only (500 val cases per snapshot) and is replayed causally over "
        "each run's curve. `time to quality`: wall-clock when the held model first meets the target on the test "
        "cases. `final`: the model held at the end (what `model.zip` is). Picking a rule from this table uses test "
        f"outcomes of these {len(runs)} runs.",
        "",
        "| rule | " + " | ".join(os.path.relpath(r) for r in runs) + " | runs whose final model meets the target |",
        "|---|" + "---|" * len(runs) + "---|",
    ]
    for name, per_run in table.items():
        cells = []
        for run in runs:
            r = per_run[run]
            ttq = f"{r['time_to_quality']:.0f} s" if r["time_to_quality"] is not None else "never"
            t = r["final_test"]
            cells.append(
                f"{ttq}; final {t['success_rate']:.3f}/{t['nav_time']:.2f}/{t['reward']:.3f}"
                f" {'meets' if r['final_meets'] else 'misses'}"
            )
        n_ok = sum(r["final_meets"] for r in per_run.values())
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {n_ok}/{len(runs)} |")
    lines.append(
        "| (first snapshot meeting the target, any rule) | "
        + " | ".join(f"{oracle[r]:.0f} s" if oracle[r] is not None else "never" for r in runs)
        + " | – |"
    )
    lines += ["", "Cells: time to quality; final model's test success / time (s) / reward.", ""]
    with open(os.path.join(args.results, "selection_rules.md"), "w") as f:
        f.write("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
