"""Which model a default SARL run should end with, and when it should stop: decided without the test cases.

The test cases are for reporting only, so this study judges every selection and stopping rule on
a **development split**: 500 cases of the train split's scene generator far beyond any case a
training run draws (``DEV_FIRST_CASE``), from seeds no run trains on. Validation (the val split,
cases 0-499, as in every run) and the confirmation pass (val cases 500-999) are what the rules
may look at; the development split only says how good the model each rule picked is.

    python benchmarks/selection_study.py train --setting invisible --seeds 100 101 102
    python benchmarks/selection_study.py rules --setting invisible --seeds 100 101 102

``train`` runs the default recipe (``sb3_crowd.training.train``, as ``sb3-crowd train --algo dvl
--policy sarl``) with a snapshot of every validated model, one seed at a time, resumable (a
finished seed is skipped, a killed one resumes from its checkpoint). Stopping early does not
change a run before it stops (the schedules are set by the full budget), so one full run per seed
shows every stopping rule: a rule that stops after validation *i* ends with the wall-clock of
that point. ``rules`` replays every rule on each seed's validation curve, evaluates the model it
picks on the development split (cached), and writes ``results/selection_study.{md,json}``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

from sb3_crowd.paper import SARL_LINE, line_misses
from sb3_crowd.reproduce import SETTINGS

#: The development split: train-split scenes this far on are never drawn by a training run (a run
#: of the default recipe draws a few thousand; the split has 2**32 - 2001).
DEV_FIRST_CASE = 2**31
DEV_CASES = 500
#: Val cases the confirmation pass adds: 500-999, after the 500 every validation runs.
CONFIRM_FIRST_CASE, CONFIRM_CASES = 500, 500


def run_dir(root: str, setting: str, seed: int) -> str:
    return os.path.join(root, f"{setting}_s{seed}")


def train_seeds(setting: str, seeds: list, root: str, threads: int, overrides: dict = None) -> None:
    """Train the default recipe (with ``overrides``, a candidate's changes) on each seed into ``root``."""
    from sb3_crowd.training import train

    for seed in seeds:
        out = run_dir(root, setting, seed)
        if os.path.exists(os.path.join(out, "summary.json")):
            print(f"{out}: done", flush=True)
            continue
        started = time.perf_counter()
        train(
            "dvl",
            "sarl",
            SETTINGS[setting],
            out,
            seed=seed,
            threads=threads,
            progress_bar=False,
            snapshots=True,
            verbose=1,
            overrides=overrides or None,
        )
        print(f"{out}: trained in {time.perf_counter() - started:.0f} s", flush=True)


class Cache:
    """Evaluations of snapshots, kept in ``<run>/evals.json`` (a key per model, split and cases)."""

    def __init__(self, path: str):
        self.path = path
        self.data = json.load(open(path)) if os.path.exists(path) else {}

    def evaluate(
        self, model_path: str, env_id: str, split: str, first_case: int, cases: int, planning: float = None
    ) -> dict:
        """The model's metrics on ``cases`` cases of ``split``; with ``planning``, planning with that
        discomfort penalty factor (``set_planning_discomfort_factor``) instead of its own."""
        from sb3_crowd.evaluation import RESULT_KEYS, evaluate
        from sb3_crowd.models import load_model

        key = [os.path.basename(model_path), split, first_case, cases]
        key = json.dumps(key if planning is None else [*key, f"planning={planning}"])
        if key not in self.data:
            started = time.perf_counter()
            model = load_model(model_path)
            if planning is not None:
                model.policy.set_planning_discomfort_factor(planning)
            m = evaluate(model, env_id, cases, split=split, first_case=first_case, progress=False)
            self.data[key] = {k: m[k] for k in RESULT_KEYS} | {"eval_seconds": time.perf_counter() - started}
            with open(self.path + ".tmp", "w") as f:
                json.dump(self.data, f, indent=1)
            os.replace(self.path + ".tmp", self.path)
        return self.data[key]


def replay(history: list, rule: dict, confirm) -> tuple:
    """The point a rule selects on ``history``, the index of the validation it stops after and the
    number of models its confirmation pass re-validated, with the code a run uses
    (:func:`sb3_crowd.callbacks.stop_index`, :func:`~sb3_crowd.callbacks.confirmed_choice`).

    ``rule``: ``patience`` (``None``: run to the end) and ``confirm`` (0: off); ``confirm(point)``
    returns a point's metrics on the confirmation cases.
    """
    from sb3_crowd.callbacks import confirmed_choice, selection_score, stop_index

    stop = stop_index(history, rule["patience"])
    stop = len(history) - 1 if stop is None else stop
    seen = history[: stop + 1]
    if rule.get("last") or rule.get("average"):  # the average is of the last models
        return seen[-1], stop, 0
    if not rule["confirm"]:
        return max(seen, key=selection_score), stop, 0
    chosen, pooled = confirmed_choice(seen, confirm, rule["confirm"])
    return chosen, stop, len(pooled)


RULES = {
    "best of the whole run (today)": dict(patience=None, confirm=0),
    "patience 3": dict(patience=3, confirm=0),
    "patience 4": dict(patience=4, confirm=0),
    "patience 6": dict(patience=6, confirm=0),
    "whole run, confirm top 3": dict(patience=None, confirm=3),
    "patience 4, confirm top 3": dict(patience=4, confirm=3),
    "patience 6, confirm top 3": dict(patience=6, confirm=3),
    "last model": dict(patience=None, confirm=0, last=True),
    "weight average of the last 4 models": dict(patience=None, confirm=0, average=4),
}


def averaged_snapshot(out: str, points: list, k: int) -> str:
    """A model whose value network is the mean of the value networks of the ``k`` validated models
    ``points[-k:]`` (their snapshots), saved once as ``<run>/averaged_last<k>.zip``."""
    path = os.path.join(out, f"averaged_last{k}.zip")
    if not os.path.exists(path):
        from sb3_crowd.dvl import DVL

        models = [DVL.load(p["snapshot"], device="cpu") for p in points[-k:]]
        state = models[-1].policy.value_net.state_dict()
        for key, value in state.items():
            if value.dtype.is_floating_point:
                state[key] = sum(m.policy.value_net.state_dict()[key] for m in models) / len(models)
        models[-1].policy.value_net.load_state_dict(state)
        models[-1].save(path)
    return path


def study(setting: str, seeds: list, root: str, results: str, note: str = "") -> dict:
    from sb3_crowd.callbacks import selection_score

    env_id = SETTINGS[setting]
    line = SARL_LINE[setting]
    per_seed = {}
    for seed in seeds:
        out = run_dir(root, setting, seed)
        summary_path = os.path.join(out, "summary.json")
        if not os.path.exists(summary_path):
            print(f"{out}: not trained yet, skipped", flush=True)
            continue
        summary = json.load(open(summary_path))
        history = summary["history"]
        cache = Cache(os.path.join(out, "evals.json"))

        def confirm(point, cache=cache):
            return cache.evaluate(point["snapshot"], env_id, "val", CONFIRM_FIRST_CASE, CONFIRM_CASES)

        rows = {}
        for name, rule in RULES.items():
            chosen, stop, confirmed = replay(history, rule, confirm)
            model = averaged_snapshot(out, history, rule["average"]) if rule.get("average") else chosen["snapshot"]
            dev = cache.evaluate(model, env_id, "train", DEV_FIRST_CASE, DEV_CASES)
            ranked = sorted(history[: stop + 1], key=selection_score, reverse=True)
            confirm_s = sum(confirm(p)["eval_seconds"] for p in ranked[:confirmed])
            rows[name] = dict(
                model_step=chosen["timesteps"],
                stopped_at_step=history[stop]["timesteps"],
                wall_clock=history[stop]["wall_clock"] + confirm_s,
                cpu_time=history[stop]["cpu_time"] + confirm_s,
                dev=dev,
                meets=not line_misses(dev, line),
                misses=line_misses(dev, line),
            )
            print(
                f"seed {seed} {name:32s} step {chosen['timesteps']:>6d} stop {rows[name]['stopped_at_step']:>6d} "
                f"{rows[name]['wall_clock']:5.0f} s  dev {dev['success_rate']:.3f}/{dev['collision_rate']:.3f}/"
                f"{dev['nav_time']:.2f}/{dev['reward']:.3f} {'meets' if rows[name]['meets'] else 'misses'}",
                flush=True,
            )
        # time to quality: the first validation whose best model so far meets the line on dev
        quality, best = None, None
        for point in history:
            if best is None or selection_score(point) > selection_score(best):
                best = point
            dev = cache.evaluate(best["snapshot"], env_id, "train", DEV_FIRST_CASE, DEV_CASES)
            if not line_misses(dev, line):
                quality = dict(wall_clock=point["wall_clock"], cpu_time=point["cpu_time"], step=point["timesteps"])
                break
        per_seed[seed] = dict(
            wall_clock=summary["wall_clock_s"],
            cpu_time=history[-1]["cpu_time"],
            il_seconds=summary["pretrain_s"],
            validation_s=sum(p["validation_s"] for p in history),
            time_to_quality=quality,
            rows=rows,
        )
    report = dict(
        setting=setting,
        env=env_id,
        line=line,
        dev_split=dict(split="train", first_case=DEV_FIRST_CASE, cases=DEV_CASES),
        confirm_split=dict(split="val", first_case=CONFIRM_FIRST_CASE, cases=CONFIRM_CASES),
        command=f"python benchmarks/selection_study.py rules --setting {setting} --seeds {' '.join(map(str, seeds))}",
        train_command=f"python benchmarks/selection_study.py train --setting {setting} --seeds {' '.join(map(str, seeds))}",
        rules=RULES,
        note=note,
        seeds=per_seed,
    )
    os.makedirs(results, exist_ok=True)
    with open(os.path.join(results, f"selection_study_{setting}.json"), "w") as f:
        json.dump(report, f, indent=1)
    with open(os.path.join(results, f"selection_study_{setting}.md"), "w") as f:
        f.write(markdown(report))
    return report


def compare(
    setting: str, seeds: list, roots: list, names: list, results: str, note: str = "", planning: list = None
) -> dict:
    """Candidate recipes side by side, paired by seed: each root's runs (one per seed, the same
    seeds), the model the default stopping rule picks (patience :data:`DEFAULT_PATIENCE`), judged
    on the development split. ``planning``: per candidate, ``None`` (the model as it was trained)
    or a discomfort penalty factor the picked model plans with at evaluation (the same runs can
    then be two candidates). Writes ``results/recipe_candidates_<setting>.{md,json}``."""
    from sb3_crowd.training import DEFAULT_PATIENCE

    env_id = SETTINGS[setting]
    line = SARL_LINE[setting]
    rule = dict(patience=DEFAULT_PATIENCE, confirm=0)
    table = {}
    planning = list(planning or [None] * len(names))
    for name, root, factor in zip(names, roots, planning):
        for seed in seeds:
            out = run_dir(root, setting, seed)
            path = os.path.join(out, "summary.json")
            if not os.path.exists(path):
                print(f"{out}: not trained yet, skipped", flush=True)
                continue
            summary = json.load(open(path))
            history = summary["history"]
            chosen, stop, _ = replay(history, rule, None)
            dev = Cache(os.path.join(out, "evals.json")).evaluate(
                chosen["snapshot"], env_id, "train", DEV_FIRST_CASE, DEV_CASES, planning=factor
            )
            table.setdefault(name, {})[seed] = dict(
                root=root,
                planning_discomfort_factor_at_evaluation=factor,
                hyperparams=json.load(open(os.path.join(out, "hyperparameters.json"))),
                model_step=chosen["timesteps"],
                stopped_at_step=history[stop]["timesteps"],
                cpu_time=history[stop]["cpu_time"],
                wall_clock=history[stop]["wall_clock"],
                dev=dev,
                misses=line_misses(dev, line),
            )
    report = dict(setting=setting, env=env_id, line=line, rule=rule, seeds=seeds, note=note, candidates=table)
    report["command"] = (
        f"python benchmarks/selection_study.py compare --setting {setting} --seeds {' '.join(map(str, seeds))} "
        f"--roots {' '.join(roots)} --names {' '.join(names)}"
        + (
            f" --planning {' '.join('-' if f is None else str(f) for f in planning)}"
            if any(f is not None for f in planning)
            else ""
        )
    )
    # the visible line bounds the discomfort frequency too: then the tables show it
    with_discomfort = "discomfort_freq" in line
    lines = [
        f"# Candidate recipes for SARL ({setting}), paired by seed, judged on the development split",
        "",
        f"Command: `{report['command']}` (each root's runs: `python benchmarks/selection_study.py train "
        "--root ROOT --hyperparams ...`, the candidate's changes to the default recipe).",
        "",
        f"Each run's model is the one the default stopping rule picks (patience {DEFAULT_PATIENCE}, on the val "
        f"split); it is judged on {DEV_CASES} train-split scenes from case {DEV_FIRST_CASE} on, which no run "
        "draws. No test case is used. The line: " + ", ".join(f"{k} {op} {v}" for k, (op, v) in line.items()) + ".",
        "",
        "| candidate | seeds meeting the line on dev | mean dev success | mean dev collision | mean dev time (s) "
        + ("| mean dev discomfort " if with_discomfort else "")
        + "| mean dev reward | median CPU time to the stop (s) |",
        "|---|---|---|---|---|---|---|" + ("---|" if with_discomfort else ""),
    ]
    for name, rows in table.items():
        r = list(rows.values())
        lines.append(
            f"| {name} | {sum(not x['misses'] for x in r)} / {len(r)} | "
            f"{statistics.mean(x['dev']['success_rate'] for x in r):.3f} | "
            f"{statistics.mean(x['dev']['collision_rate'] for x in r):.3f} | "
            f"{statistics.mean(x['dev']['nav_time'] for x in r):.2f} | "
            + (f"{statistics.mean(x['dev']['discomfort_freq'] for x in r):.3f} | " if with_discomfort else "")
            + f"{statistics.mean(x['dev']['reward'] for x in r):.3f} | "
            f"{statistics.median(x['cpu_time'] for x in r):.0f} |"
        )
    what = "success / collision / time" + (" / discomfort" if with_discomfort else "") + " / reward"
    lines += [
        "",
        f"| candidate | seed | model step | stopped at step | dev {what} | misses |",
        "|---|---|---|---|---|---|",
    ]
    for name, rows in table.items():
        for seed, x in rows.items():
            d = x["dev"]
            discomfort = f"{d['discomfort_freq']:.3f} / " if with_discomfort else ""
            lines.append(
                f"| {name} | {seed} | {x['model_step']} | {x['stopped_at_step']} | {d['success_rate']:.3f} / "
                f"{d['collision_rate']:.3f} / {d['nav_time']:.2f} / {discomfort}{d['reward']:.3f} | "
                f"{'; '.join(x['misses']) or '-'} |"
            )
    lines += ["", "Each candidate's changes (its runs' `hyperparameters.json` against the first candidate's):", ""]
    base = next(iter(table.values()), {})
    base_hp = next(iter(base.values()))["hyperparams"] if base else {}
    for name, rows in table.items():
        hp = next(iter(rows.values()))["hyperparams"]
        diff = {k: hp.get(k) for k in sorted(set(hp) | set(base_hp)) if hp.get(k) != base_hp.get(k) and k != "seed"}
        factor = next(iter(rows.values()))["planning_discomfort_factor_at_evaluation"]
        after = "" if factor is None else f"; the picked model evaluated planning with discomfort factor {factor}"
        lines.append(f"- {name}: {json.dumps(diff) if diff else 'the default recipe'}{after}")
    if note:
        lines += ["", f"Machine: {note}"]
    os.makedirs(results, exist_ok=True)
    with open(os.path.join(results, f"recipe_candidates_{setting}.json"), "w") as f:
        json.dump(report, f, indent=1)
    with open(os.path.join(results, f"recipe_candidates_{setting}.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    print("\n".join(lines))
    return report


def markdown(report: dict) -> str:
    seeds = report["seeds"]
    line = ", ".join(f"{k} {op} {v}" for k, (op, v) in report["line"].items())
    lines = [
        f"# Selection and stopping rules for SARL ({report['setting']}), judged on a development split",
        "",
        f"Commands: `{report['train_command']}` (the default recipe, one seed at a time, a snapshot of every "
        f"validated model), then `{report['command']}`.",
        "",
        "No test case is used here. The rules look at the validation curve (val cases 0-499, what every run "
        "validates on) and, for the confirmation pass, val cases 500-999. The model each rule picks is judged "
        f"on the development split: {report['dev_split']['cases']} train-split scenes from case "
        f"{report['dev_split']['first_case']} on, which no training run draws. The line: {line}.",
        "",
        "A rule with patience *p* stops after *p* validations in a row that did not improve the best (success "
        "rate + reward on val); its wall-clock is the run's at that validation, plus the confirmation pass. "
        "Stopping early does not change a run before it stops, so one full run per seed shows every rule.",
        "",
        "Wall-clock depends on what ran beside the runs (see the note below); CPU time is the "
        "process's CPU seconds, what a dedicated core would take for these single-threaded runs.",
        "",
        "| rule | seeds meeting the line on dev | median CPU time (s) | worst CPU time (s) | median wall-clock (s) | mean dev success | mean dev time (s) | mean dev reward |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name in report["rules"]:
        rows = [s["rows"][name] for s in seeds.values() if name in s["rows"]]
        if not rows:
            continue
        walls = [r["wall_clock"] for r in rows]
        cpus = [r["cpu_time"] for r in rows]
        lines.append(
            f"| {name} | {sum(r['meets'] for r in rows)} / {len(rows)} | {statistics.median(cpus):.0f} | "
            f"{max(cpus):.0f} | {statistics.median(walls):.0f} | "
            f"{statistics.mean(r['dev']['success_rate'] for r in rows):.3f} | "
            f"{statistics.mean(r['dev']['nav_time'] for r in rows):.2f} | "
            f"{statistics.mean(r['dev']['reward'] for r in rows):.3f} |"
        )
    lines += [
        "",
        "Time to quality: the first validation at which the best model so far meets the line on the "
        "development split (CPU s / wall-clock s / env steps); where the run's time went:",
        "",
        "| seed | time to quality | run CPU time (s) | run wall-clock (s) | imitation (s) | validations (s) |",
        "|---|---|---|---|---|---|",
    ]
    for seed, s in seeds.items():
        q = s["time_to_quality"]
        ttq = f"{q['cpu_time']:.0f} / {q['wall_clock']:.0f} / {q['step']}" if q else "never"
        lines.append(
            f"| {seed} | {ttq} | {s['cpu_time']:.0f} | {s['wall_clock']:.0f} | {s['il_seconds']:.0f} | "
            f"{s['validation_s']:.0f} |"
        )
    if report.get("note"):
        lines += ["", f"Machine: {report['note']}"]
    lines += ["", "Per seed (model's step; dev success / collision / time / reward; misses):", ""]
    lines += [
        "| seed | rule | model step | stopped at step | wall-clock (s) | dev metrics | misses |",
        "|---|---|---|---|---|---|---|",
    ]
    for seed, s in seeds.items():
        for name, r in s["rows"].items():
            d = r["dev"]
            lines.append(
                f"| {seed} | {name} | {r['model_step']} | {r['stopped_at_step']} | {r['wall_clock']:.0f} | "
                f"{d['success_rate']:.3f} / {d['collision_rate']:.3f} / {d['nav_time']:.2f} / {d['reward']:.3f} | "
                f"{'; '.join(r['misses']) or '-'} |"
            )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("phase", choices=["train", "rules", "compare"])
    parser.add_argument("--setting", choices=sorted(SETTINGS), default="invisible")
    parser.add_argument("--seeds", type=int, nargs="+", default=[100, 101, 102])
    parser.add_argument("--root", default="runs/selection")
    parser.add_argument("--roots", nargs="+", default=None, help="compare: each candidate's --root")
    parser.add_argument("--names", nargs="+", default=None, help="compare: each candidate's name")
    parser.add_argument(
        "--planning",
        nargs="+",
        default=None,
        help="compare: per candidate, '-' (as trained) or the discomfort penalty factor its model plans with",
    )
    parser.add_argument("--results", default="results")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--note", default="", help="what ran beside the training runs, for the report")
    parser.add_argument(
        "--hyperparams",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="train: a candidate recipe's changes, as for sb3-crowd train (use its own --root)",
    )
    args = parser.parse_args(argv)
    if args.phase == "train":
        from sb3_crowd.cli import _parse_kv

        train_seeds(args.setting, args.seeds, args.root, args.threads, dict(map(_parse_kv, args.hyperparams)))
    elif args.phase == "compare":
        if not args.roots or len(args.roots) != len(args.names or []):
            parser.error("compare needs --roots and as many --names")
        planning = None
        if args.planning is not None:
            if len(args.planning) != len(args.names):
                parser.error("--planning needs one entry per candidate ('-': as trained)")
            planning = [None if p == "-" else float(p) for p in args.planning]
        compare(args.setting, args.seeds, args.roots, args.names, args.results, args.note, planning)
    else:
        study(args.setting, args.seeds, args.root, args.results, args.note)
    return 0


if __name__ == "__main__":
    sys.exit(main())
