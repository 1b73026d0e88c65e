"""SARL with the fast default recipe: time to quality, imitation-only vs imitation + RL, linear lookahead.

For each seed, train with ``sb3_crowd.training.train`` (the default ``sb3-crowd train`` recipe,
validation on the val split for model selection), keeping a snapshot of every validated model.
Then, outside the timed run, evaluate on the paper's 500 test cases:

- the imitation-only model (the first validation point: after pretraining, before RL);
- the model selected by validation at each validation time, in order, until one meets the
  setting's target line: its wall-clock since ``learn()`` started (pretraining and validation
  included) is the seed's time to quality;
- the final selected model (``model.zip``), also with ``lookahead="linear"``.

Writes ``results/sarl_<setting>.json``, ``results/sarl_<setting>.md`` and the learning-curve plot
``results/sarl_<setting>_curve.png``. Resumable: finished runs and evaluations are reused, and a
seed whose run directory is gone (an earlier session's) keeps its row of the report's JSON, so a
study larger than one session is run a few seeds at a time.

    python benchmarks/sarl_study.py --setting invisible --seeds 0 1 2
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

from sb3_crowd.callbacks import TARGET_SELECTIONS
from sb3_crowd.paper import SARL_LINE, line_misses
from sb3_crowd.reproduce import SETTINGS

#: Targets on the 500 test cases: the paper's SARL lines (sb3_crowd.paper.SARL_LINE).
TARGETS = SARL_LINE


def meets(metrics: dict, setting: str) -> bool:
    return not line_misses(metrics, TARGETS[setting])


def cached_eval(cache: dict, cache_path: str, model_path: str, env_id: str, planning=None, **overrides) -> dict:
    """The model's metrics on the 500 test cases (kept in ``cache``); ``planning``: evaluated
    planning with that discomfort factor, as the run's ``model.zip`` does with the recipe's
    ``final_planning_discomfort_factor``."""
    from sb3_crowd.evaluation import RESULT_KEYS, evaluate
    from sb3_crowd.models import load_model

    key = json.dumps([model_path, overrides] + ([] if planning is None else [planning]), sort_keys=True)
    if key not in cache:
        start = time.perf_counter()
        model = load_model(model_path)
        if planning is not None:
            model.policy.set_planning_discomfort_factor(planning)
        m = evaluate(model, env_id, 500, progress=False, **overrides)
        cache[key] = {k: m[k] for k in RESULT_KEYS} | {"eval_seconds": time.perf_counter() - start}
        with open(cache_path, "w") as f:
            json.dump(cache, f, indent=1)
    return cache[key]


def study_seed(
    setting: str, seed: int, root: str, overrides: dict, threads: int = 1, patience=None, train_only: bool = False
) -> dict:
    """One seed's run (``patience``: stop as ``sb3-crowd train --patience`` does; ``None``: to the
    end) and its evaluations on the test cases (``train_only``: the run only, ``None`` returned)."""
    from sb3_crowd.training import train

    env_id = SETTINGS[setting]
    out = os.path.join(root, f"{setting}_s{seed}")
    summary_path = os.path.join(out, "summary.json")
    threads_path = os.path.join(out, "study_threads.json")  # the torch threads each span of the run had
    if not os.path.exists(summary_path):  # written when a run ends; a killed run resumes
        spans = json.load(open(threads_path)) if os.path.exists(threads_path) else []
        os.makedirs(out, exist_ok=True)
        with open(threads_path, "w") as f:
            json.dump(spans + [threads], f)
        train(
            "dvl",
            "sarl",
            env_id,
            out,
            seed=seed,
            threads=threads,
            progress_bar=False,
            snapshots=True,
            overrides=overrides,
            verbose=1,
            patience=patience,
        )
    if train_only:
        return None
    summary = json.load(open(summary_path))
    history = summary["history"]
    cache_path = os.path.join(out, "test_evals.json")
    cache = json.load(open(cache_path)) if os.path.exists(cache_path) else {}
    # every model is judged as the run would ship it: with the recipe's final planning factor
    settings = json.load(open(os.path.join(out, "hyperparameters.json")))
    planning = settings.get("final_planning_discomfort_factor")
    il_only = cached_eval(cache, cache_path, history[0]["snapshot"], env_id, planning)
    # Selection is recomputed from the curve with the current code of the run's rule (every
    # validated model is a snapshot), so a run made before a change of the rule is judged by the
    # rule of this code.
    from sb3_crowd.callbacks import best_point
    from sb3_crowd.training import selection_rule, validation_env_kwargs

    world = None if settings.get("val_crowds") else validation_env_kwargs(settings.get("env_kwargs") or {})
    rule = selection_rule(settings.get("selection", "score"), "sarl", env_id, world)
    time_to_quality, cpu_to_quality, checked = None, None, []
    for i, point in enumerate(history):
        selected = best_point(history[: i + 1], *rule)
        metrics = cached_eval(cache, cache_path, selected["snapshot"], env_id, planning)
        checked.append(
            dict(
                wall_clock=point["wall_clock"],
                timesteps=point["timesteps"],
                model_step=selected["timesteps"],
                **metrics,
            )
        )
        if meets(metrics, setting):
            time_to_quality, cpu_to_quality = point["wall_clock"], point.get("cpu_time")
            break
    best = best_point(history, *rule)["snapshot"]  # model.zip, for runs made with this rule
    final = cached_eval(cache, cache_path, best, env_id, planning)
    final_linear = cached_eval(cache, cache_path, best, env_id, planning, lookahead="linear")
    return dict(
        seed=seed,
        val_cases=settings["val_cases"],
        threads=json.load(open(threads_path)) if os.path.exists(threads_path) else None,
        il_only=il_only,
        il_seconds=summary["pretrain_s"],
        il_wall_clock=history[0]["wall_clock"],
        final=final,
        final_linear=final_linear,
        wall_clock=summary["wall_clock_s"],
        timesteps=summary["timesteps"],
        episodes=summary["episodes"],
        time_to_quality=time_to_quality,
        cpu_to_quality=cpu_to_quality,
        cpu_time=history[-1].get("cpu_time"),
        checked=checked,
        history=history,
        final_meets=meets(final, setting),
        final_model=best,
        final_planning_discomfort_factor=planning,
        final_planning_s=summary.get("final_planning_s"),
        selection=settings.get("selection", "score"),
        validation_planning=settings.get("validation_planning", "training"),
    )


def fmt(m: dict) -> str:
    t = f"{m['nav_time']:.2f}" if m["nav_time"] is not None else "n/a"
    return f"{m['success_rate']:.3f} | {m['collision_rate']:.3f} | {t} | {m['discomfort_freq']:.3f} | {m['reward']:.4f}"


def machine_sentence(threads: int) -> str:
    if threads == 1:
        return (
            "Machine: 2 shared CPU cores, torch single-threaded (one training process per core). "
            "CPU time is the training process's CPU seconds over the same span: the process is single-threaded, "
            "so it is the wall-clock the run takes on a core of its own, whatever else shares the machine."
        )
    return (
        f"Machine: 2 CPU cores, torch with {threads} threads, one training run at a time (the seeds one after "
        "another, each with the machine to itself; its test evaluations run after its timed run). "
        "CPU time is the training process's CPU seconds over the same span (summed over threads)."
    )


def time_split(row: dict) -> dict:
    """Where a run's wall-clock went, up to its time to quality and over the whole run: imitation
    (demonstrations and value regression), validations (each history point's ``validation_s``)
    and RL (collection, updates, checkpoints: the rest). A point's ``wall_clock`` is taken after
    its validation, so the parts add up to it."""
    history, il = row["history"], row["il_seconds"]

    def upto(end: float) -> dict:
        val = sum(p["validation_s"] for p in history if p["wall_clock"] <= end + 1e-9)
        return dict(total=end, imitation=il, validation=val, rl=end - il - val)

    out = dict(run=upto(history[-1]["wall_clock"]), validations=len(history))
    if row["time_to_quality"] is not None:
        out["to_quality"] = upto(row["time_to_quality"])
    return out


def val_cases_text(rows: list) -> str:
    """ "the 500 val cases" (or each count the rows' runs validated on; rows of runs made before the
    count was recorded validated on 500)."""
    counts = sorted({r.get("val_cases", 500) for r in rows})
    return f"the {' or '.join(map(str, counts))} val cases"


def time_split_lines(rows: list) -> list:
    lines = [
        "Wall-clock (s) up to the time to quality, and over the whole run (to its last validation), split into "
        f"imitation (ORCA demonstrations and the value regression), validations on {val_cases_text(rows)}, and RL "
        "(env steps, gradient updates, checkpoints).",
        "",
        "| seed | to quality: total | imitation | validation | RL | whole run: total | imitation | validation (count) | RL |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        t = time_split(r)
        q = t.get("to_quality")
        to_q = (
            " | ".join(f"{q[k]:.0f}" for k in ("total", "imitation", "validation", "rl"))
            if q
            else "not reached | – | – | –"
        )
        w = t["run"]
        lines.append(
            f"| {r['seed']} | {to_q} | {w['total']:.0f} | {w['imitation']:.0f} | "
            f"{w['validation']:.0f} ({t['validations']}) | {w['rl']:.0f} |"
        )
    reached = [time_split(r)["to_quality"] for r in rows if r["time_to_quality"] is not None]
    if reached:
        total = sum(q["total"] for q in reached)
        parts = (("imitation", "imitation"), ("validation", "validation"), ("rl", "RL"))
        shares = ", ".join(f"{label} {sum(q[k] for q in reached) / total:.0%}" for k, label in parts)
        lines += ["", f"Shares of the time to quality, summed over the seeds that reached it: {shares}."]
    return lines


def summary_lines(rows: list) -> list:
    """How many seeds' final models meet the line, and the time to quality's median and worst (a
    seed that never reached the line counts as the worst)."""
    import statistics

    n = len(rows)
    met = [r["seed"] for r in rows if r["final_meets"]]
    missed = [r["seed"] for r in rows if not r["final_meets"]]
    ttq = [r["time_to_quality"] if r["time_to_quality"] is not None else float("inf") for r in rows]
    worst = max(ttq)
    lines = [
        f"- Final models (`model.zip`, selected on val) meeting the line on the 500 test cases: **{len(met)} of {n}**"
        + (f" (missed: seed{'s' if len(missed) > 1 else ''} {', '.join(map(str, missed))})." if missed else "."),
        f"- Time to quality over the {n} seed{'s' if n > 1 else ''}: median {statistics.median(ttq):.0f} s, worst "
        + (f"{worst:.0f} s." if worst != float("inf") else "not reached by every seed."),
    ]
    for key, label in (
        ("success_rate", "success"),
        ("collision_rate", "collision"),
        ("nav_time", "time (s)"),
        ("discomfort_freq", "discomfort"),
        ("reward", "reward"),
    ):
        values = [r["final"][key] for r in rows if r["final"][key] is not None]
        if values:
            lines.append(
                f"- Final models' {label}: mean {statistics.fmean(values):.3f}, range {min(values):.3f} to {max(values):.3f}."
            )
    return lines


def planning_lines(rows: list) -> list:
    factors = sorted({r["final_planning_discomfort_factor"] for r in rows} - {None})
    if not factors:
        return []
    return [
        f"The recipe's `final_planning_discomfort_factor` is {', '.join(f'{f:g}' for f in factors)}: the selected "
        "model (`model.zip`) plans with that discomfort penalty factor. Every model below is evaluated so "
        "(the imitation-only one and those of the time to quality too), as the run would ship it.",
        "",
    ] + planning_time_lines(rows)


def planning_time_lines(rows: list) -> list:
    import statistics

    lines = []
    selection = next((r.get("selection") for r in rows if r.get("selection") in TARGET_SELECTIONS), None)
    if selection is not None:
        score = "the score" if selection == "line_first" else "the score charged for discomfort (`comfort_score`)"
        lines += [
            f"The recipe's `selection` is `{selection}`: `model.zip` is the best validated model by {score} among "
            "those whose val metrics clear the line, else the best of all; the time to quality below follows that rule.",
            "",
        ]
    if all(r.get("validation_planning") == "final" for r in rows):
        return lines + [
            "Its validations plan with the factor already (`validation_planning: final`), as the model it ships: "
            "at the end the run only sets the factor on `model.zip`, with no validation after the last.",
            "",
        ]
    seconds = [r["final_planning_s"] for r in rows if r.get("final_planning_s") is not None]
    if not seconds:
        return lines
    return lines + [
        "After its last validation each run sets the factor on `model.zip` and validates it once more on the "
        f"val cases (median {statistics.median(seconds):.0f} s, worst {max(seconds):.0f} s): not counted in the "
        "wall-clock or the time to quality below.",
        "",
    ]


def write_report(
    setting: str, rows: list, command: str, results_dir: str, note: str = "", threads: int = 1, tag: str = ""
) -> None:
    name = f"sarl_{setting}{tag}"
    path = os.path.join(results_dir, name)
    os.makedirs(results_dir, exist_ok=True)
    with open(path + ".json", "w") as f:
        json.dump(
            dict(setting=setting, env=SETTINGS[setting], targets=TARGETS[setting], command=command, seeds=rows),
            f,
            indent=1,
        )
    head = "| seed | model | success | collision | time (s) | discomfort | reward | wall-clock (s) |\n|---|---|---|---|---|---|---|---|"
    lines = [
        f"# SARL, {setting} setting ({SETTINGS[setting]}), 500 reference test cases",
        "",
        f"Command: `{command}`",
        "",
        machine_sentence(threads) + " Wall-clock counts from the start of `learn()`: imitation pretraining "
        "and validation included." + (f" {note}" if note else ""),
        "",
        "Target (the paper's line): " + ", ".join(f"{k} {op} {v}" for k, (op, v) in TARGETS[setting].items()),
        "",
        *planning_lines(rows),
        "## Summary",
        "",
        *summary_lines(rows),
        "",
        "## Imitation only vs imitation + RL (same seeds)",
        "",
        head,
    ]
    for r in rows:
        lines.append(f"| {r['seed']} | imitation only | {fmt(r['il_only'])} | {r['il_wall_clock']:.0f} |")
        lines.append(f"| {r['seed']} | imitation + RL (selected on val) | {fmt(r['final'])} | {r['wall_clock']:.0f} |")
        lines.append(f'| {r["seed"]} | same, `lookahead="linear"` | {fmt(r["final_linear"])} | – |')
    lines += [
        "",
        "## Time to quality",
        "",
        "| seed | first selected model meeting the target: wall-clock (s) | same, CPU time (s) | env steps then | final meets target | run wall-clock (s) | run CPU time (s) | episodes |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ttq = f"{r['time_to_quality']:.0f}" if r["time_to_quality"] is not None else "not reached"
        steps = r["checked"][-1]["timesteps"] if r["time_to_quality"] is not None else "–"
        cpu = f"{r['cpu_to_quality']:.0f}" if r.get("cpu_to_quality") is not None else "–"
        run_cpu = f"{r['cpu_time']:.0f}" if r.get("cpu_time") is not None else "–"
        lines.append(
            f"| {r['seed']} | {ttq} | {cpu} | {steps} | {r['final_meets']} | {r['wall_clock']:.0f} | {run_cpu} | {r['episodes']} |"
        )
    lines += ["", "## Where the time goes", "", *time_split_lines(rows)]
    lines += [
        "",
        f"Learning curves (validation success and reward on {val_cases_text(rows)} used for selection): "
        f"`{name}_curve.png`.",
        "",
    ]
    with open(path + ".md", "w") as f:
        f.write("\n".join(lines))
    plot_curves(rows, setting, path + "_curve.png")


def plot_curves(rows: list, setting: str, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharey="row")
    for r in rows:
        h = r["history"]
        for col, x_key, x_label in ((0, "wall_clock", "wall-clock (s)"), (1, "timesteps", "env steps")):
            x = [p[x_key] for p in h]
            axes[0, col].plot(x, [p["success_rate"] for p in h], marker="o", label=f"seed {r['seed']}")
            axes[1, col].plot(x, [p["reward"] for p in h], marker="o", label=f"seed {r['seed']}")
            axes[1, col].set_xlabel(x_label)
    axes[0, 0].set_ylabel("validation success rate")
    axes[1, 0].set_ylabel("validation discounted reward")
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    axes[0, 0].legend()
    fig.suptitle(f"SARL ({setting}): validation curve (first point: after imitation)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--setting", choices=sorted(SETTINGS), default="invisible")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--root", default="runs/study")
    parser.add_argument("--results", default="results")
    parser.add_argument("--hyperparams", nargs="*", default=[], metavar="KEY=VALUE")
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads per training run (1: run seeds side by side, one per core; 2: one run "
        "with the whole 2-core machine)",
    )
    parser.add_argument(
        "--patience",
        type=int,
        default=None,
        help="stop each run as sb3-crowd train --patience N does (its default: "
        "sb3_crowd.training.DEFAULT_PATIENCE; 0 or omitted: to the end, as this study ran before)",
    )
    parser.add_argument("--tag", default="", help="suffix of the report's file names (sarl_<setting><tag>.md)")
    parser.add_argument("--note", default="", help="a sentence on the machine's load, for the report")
    parser.add_argument(
        "--train-only",
        action="store_true",
        help="train the seeds one after another and stop (no test evaluations, no report): the timed "
        "runs then have the machine to themselves; a later run without it evaluates them",
    )
    args = parser.parse_args(argv)
    from sb3_crowd.cli import _parse_kv

    overrides = dict(_parse_kv(kv) for kv in args.hyperparams)
    command = f"python benchmarks/sarl_study.py --setting {args.setting} --seeds {' '.join(map(str, args.seeds))}"
    if args.hyperparams:
        command += " --hyperparams " + " ".join(args.hyperparams)
    command += f" --root {args.root}"
    if args.threads != 1:
        command += f" --threads {args.threads}"
    patience = args.patience or None
    if patience is not None:
        command += f" --patience {patience}"
    if args.tag:
        command += f" --tag {args.tag}"
    if args.train_only:
        for seed in args.seeds:
            study_seed(args.setting, seed, args.root, overrides, args.threads, patience, train_only=True)
        return 0
    # a seed studied in an earlier session, whose run directory is gone, keeps its row of the report
    report_path = os.path.join(args.results, f"sarl_{args.setting}{args.tag}.json")
    earlier = {}
    if os.path.exists(report_path):
        earlier = {row["seed"]: row for row in json.load(open(report_path))["seeds"]}
    rows = []
    for seed in args.seeds:
        if seed in earlier and not os.path.isdir(os.path.join(args.root, f"{args.setting}_s{seed}")):
            rows.append(earlier[seed])
            print(f"seed {seed}: kept from {report_path} (its run directory is gone)", flush=True)
            continue
        rows.append(study_seed(args.setting, seed, args.root, overrides, args.threads, patience))
        write_report(args.setting, rows, command, args.results, args.note, args.threads, args.tag)
        print(f"seed {seed}: time to quality {rows[-1]['time_to_quality']}, final {rows[-1]['final']}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
