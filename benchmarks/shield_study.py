"""What the one-step collision shield (sb3_crowd.shield) does to trained model-free policies.

Each ``--model NAME=PATH`` (a discrete-action PPO, A2C or DQN ``model.zip``) is evaluated with and
without the shield, first on ``--val-cases`` val cases (where the shield is judged: it has no
setting to tune, the question is only whether it helps), then, with ``--test``, once on the 500
test cases. The shield only masks; the models are used as trained and selected.

    python benchmarks/shield_study.py --model "PPO+SARL=runs/ppo/model.zip" --val-cases 1000 --test

Writes ``results/<name>.{md,json}`` (default ``shield``) with every command.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time

ENV_ID = "CrowdNav/CircleCrossing-v0"
KEYS = ("success_rate", "collision_rate", "timeout_rate", "nav_time", "discomfort_freq", "reward")


def run(model_path: str, split: str, cases: int, shield: bool) -> dict:
    from sb3_crowd.evaluation import evaluate
    from sb3_crowd.models import load_model
    from sb3_crowd.shield import Shielded

    model = load_model(model_path)
    policy = Shielded(model, ENV_ID) if shield else model
    started = time.perf_counter()
    metrics = evaluate(policy, ENV_ID, cases, split=split, progress=False)
    row = {k: metrics[k] for k in KEYS} | {"eval_seconds": time.perf_counter() - started}
    if shield:
        row["changed_decisions"] = policy.masked_steps
        row["decisions"] = policy.steps
    return row


def markdown(report: dict) -> str:
    from sb3_crowd.paper import SARL_LINE, line_misses

    line = SARL_LINE["invisible"]
    out = [
        "# The one-step collision shield on trained model-free policies",
        "",
        f"Command: `{report['command']}`",
        "",
        f"Env {ENV_ID}. Each model as trained and selected on val by its run (`sb3-crowd train`), evaluated "
        "with and without `sb3_crowd.shield.Shielded` (`sb3-crowd eval --shield`): an action whose next "
        "step collides with a human, by the simulator's rule under the velocities the robot observes, is "
        "not taken unless every action collides. The shield has no setting; it was judged on "
        f"{report['val_cases']} val cases before the test cases were run"
        + (" (once)." if report["test"] else "; the test cases were not run."),
        "",
        "The SARL invisible line: " + ", ".join(f"{k} {op} {v:g}" for k, (op, v) in line.items()) + ".",
        "",
        "| model | split | shield | success | collision | timeout | time (s) | discomfort | reward "
        "| decisions changed | meets the line |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, entry in report["models"].items():
        for split in ("val", "test"):
            for shield in ("off", "on"):
                row = entry.get(split, {}).get(shield)
                if row is None:
                    continue
                changed = f"{row['changed_decisions']} of {row['decisions']}" if "decisions" in row else "–"
                misses = line_misses(row, line)
                time_text = "n/a" if row["nav_time"] is None else f"{row['nav_time']:.2f}"
                out.append(
                    f"| {name} | {split} ({entry[split + '_cases']}) | {shield} | {row['success_rate']:.3f} "
                    f"| {row['collision_rate']:.3f} | {row['timeout_rate']:.3f} | {time_text} "
                    f"| {row['discomfort_freq']:.3f} | {row['reward']:.4f} | {changed} "
                    f"| {'yes' if not misses else 'no: ' + '; '.join(misses)} |"
                )
    out += ["", "Models:", ""]
    for name, entry in report["models"].items():
        out.append(f"- {name}: `{entry['path']}`" + (f": {entry['made_by']}" if entry.get("made_by") else ""))
    if report.get("note"):
        out += ["", f"Machine: {report['note']}"]
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", action="append", required=True, metavar="NAME=PATH")
    parser.add_argument(
        "--made-by", action="append", default=[], metavar="NAME=TEXT", help="the command that trained a model"
    )
    parser.add_argument("--val-cases", type=int, default=1000)
    parser.add_argument("--test", action="store_true", help="also run the 500 test cases (after the val verdict)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--results", default="results")
    parser.add_argument("--name", default="shield")
    parser.add_argument("--note", default="", help="what ran beside, for the report")
    args = parser.parse_args(argv)
    import torch as th

    th.set_num_threads(args.threads)
    made_by = dict(m.split("=", 1) for m in args.made_by)
    report = {
        "command": "python benchmarks/shield_study.py " + shlex.join(sys.argv[1:] if argv is None else argv),
        "val_cases": args.val_cases,
        "test": args.test,
        "note": args.note,
        "models": {},
    }
    for spec in args.model:
        if "=" not in spec:
            parser.error(f"--model takes NAME=PATH, got {spec!r}")
        name, path = spec.split("=", 1)
        if not os.path.exists(path):
            parser.error(f"--model {name}: {path} does not exist")
        entry = {"path": path, "made_by": made_by.get(name, ""), "val_cases": args.val_cases, "test_cases": 500}
        splits = [("val", args.val_cases)] + ([("test", 500)] if args.test else [])
        for split, cases in splits:
            entry[split] = {}
            for shield in (False, True):
                row = run(path, split, cases, shield)
                entry[split]["on" if shield else "off"] = row
                print(name, split, "shield" if shield else "plain", {k: row[k] for k in KEYS}, flush=True)
        report["models"][name] = entry
    os.makedirs(args.results, exist_ok=True)
    with open(os.path.join(args.results, f"{args.name}.json"), "w") as f:
        json.dump(report, f, indent=1)
    text = markdown(report)
    with open(os.path.join(args.results, f"{args.name}.md"), "w") as f:
        f.write(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
