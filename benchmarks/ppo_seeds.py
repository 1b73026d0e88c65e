"""An SB3 algorithm's default run with SARL on fresh seeds: the frozen recipe's final model and its time to 0.95 success.

Each seed runs what a user runs, ``sb3-crowd train --algo ALGO --policy sarl --env
CrowdNav/CircleCrossing-v0 --out DIR --seed S`` with its default settings (``zoo_configs/ALGO.yml``,
validation on 500 val cases, the early stopping ``sb3-crowd train`` applies: the recipe's
``patience``, else the default), through ``sb3_crowd.training.train`` with ``snapshots=True`` so
that every validated model is kept. Then, outside the timed run, on the paper's 500 test cases
(reporting only: nothing here chooses anything):

- the final ``model.zip``, against the paper's SARL invisible line and the issue's 0.95 success;
- the model validation had selected at each validation, in order, until one reaches 0.95 test
  success: its wall-clock since the run started (cloning and validation included) is the seed's
  time to 0.95 (the issue's goal for PPO: within 20 minutes on the 2-core machine).

Writes ``<results>/<algo>_seeds<tag>.md`` and ``.json``. Resumable: a killed run resumes from its
checkpoint, evaluations are cached in the run directory, and a seed whose run directory is gone
keeps its row of the report's JSON, so the study can be spread over sessions.

    python benchmarks/ppo_seeds.py --seeds 500 501 502 --threads 2
    python benchmarks/ppo_seeds.py --algo dqn --seeds 510 --root runs/dqn_seeds
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import sys

from sb3_crowd.paper import SARL_LINE, line_misses

ENV_ID = "CrowdNav/CircleCrossing-v0"
LINE = SARL_LINE["invisible"]
#: The issue's success goal for a 20-minute default run.
SUCCESS_GOAL = 0.95
#: Algorithms with discrete actions, whose final model is also evaluated under the collision shield.
SHIELDED_ALGOS = ("ppo", "a2c", "dqn")


def cached_eval(cache: dict, cache_path: str, model_path: str, episodes: int, shield: bool = False) -> dict:
    """The model's test metrics (with ``shield``: under :class:`sb3_crowd.shield.Shielded`)."""
    from sb3_crowd.callbacks import write_json_atomic
    from sb3_crowd.evaluation import RESULT_KEYS, evaluate
    from sb3_crowd.models import load_model
    from sb3_crowd.shield import Shielded

    key = f"{os.path.basename(model_path)}:{episodes}" + (":shield" if shield else "")
    if key not in cache:
        model = load_model(model_path)
        metrics = evaluate(Shielded(model, ENV_ID) if shield else model, ENV_ID, episodes, progress=False)
        cache[key] = {k: metrics[k] for k in RESULT_KEYS}
        write_json_atomic(cache_path, cache, indent=1)
    return cache[key]


def study_seed(
    seed: int, root: str, threads: int, overrides: dict, episodes: int, val_cases: int, algo: str = "ppo"
) -> dict:
    from sb3_crowd.callbacks import selection_score
    from sb3_crowd.training import recipe_patience, train

    out = os.path.join(root, f"s{seed}")
    summary_path = os.path.join(out, "summary.json")
    if not os.path.exists(summary_path):  # written when a run ends; a killed run resumes
        train(
            algo,
            "sarl",
            ENV_ID,
            out,
            seed=seed,
            threads=threads,
            val_cases=val_cases,
            progress_bar=False,
            snapshots=True,
            overrides=overrides,
            patience=recipe_patience(algo, "sarl", ENV_ID, overrides=overrides),  # as sb3-crowd train stops
            verbose=1,
        )
    summary = json.load(open(summary_path))
    history = summary["history"]
    cache_path = os.path.join(out, "test_evals.json")
    cache = json.load(open(cache_path)) if os.path.exists(cache_path) else {}
    selected, time_to_goal, checked = None, None, []
    for point in history:
        if selected is None or selection_score(point) > selection_score(selected):
            selected = point
        metrics = cached_eval(cache, cache_path, selected["snapshot"], episodes)
        checked.append(
            dict(
                wall_clock=point["wall_clock"],
                timesteps=point["timesteps"],
                model_step=selected["timesteps"],
                **metrics,
            )
        )
        if metrics["success_rate"] >= SUCCESS_GOAL:
            time_to_goal = point["wall_clock"]
            break
    final = cached_eval(cache, cache_path, os.path.join(out, "model.zip"), episodes)
    shielded = None
    if algo in SHIELDED_ALGOS:
        shielded = cached_eval(cache, cache_path, os.path.join(out, "model.zip"), episodes, shield=True)
    return dict(
        seed=seed,
        algo=algo,
        final_shielded=shielded,
        final_shielded_misses=None if shielded is None else line_misses(shielded, LINE),
        patience=json.load(open(os.path.join(out, "hyperparameters.json"))).get("patience"),
        threads=threads,
        final=final,
        final_misses=line_misses(final, LINE),
        wall_clock=summary["wall_clock_s"],
        pretrain_s=summary.get("pretrain_s"),
        timesteps=summary["timesteps"],
        stopped_early=bool(summary.get("stopped_early")),
        selected_at=summary.get("selected", {}).get("timesteps"),
        time_to_goal=time_to_goal,
        checked=checked,
        history=[
            {k: p.get(k) for k in ("timesteps", "wall_clock", "success_rate", "collision_rate", "nav_time", "reward")}
            for p in history
        ],
    )


def _patience_text(rows: list) -> str:
    given = sorted({r.get("patience", "unknown") for r in rows}, key=str)
    return ", ".join("none (the recipe's patience 0)" if p is None else f"patience {p}" for p in given)


def fmt(m: dict) -> str:
    t = "n/a" if m["nav_time"] is None else f"{m['nav_time']:.2f}"
    return f"{m['success_rate']:.3f} / {m['collision_rate']:.3f} / {t} / {m['reward']:.3f}"


def write_report(
    rows: list, command: str, results: str, tag: str, note: str, episodes: int = 500, algo: str = "ppo"
) -> None:
    os.makedirs(results, exist_ok=True)
    path = os.path.join(results, f"{algo}_seeds{tag}")
    with open(path + ".json", "w") as f:
        json.dump(dict(command=command, note=note, line=LINE, success_goal=SUCCESS_GOAL, seeds=rows), f, indent=1)
    met = sum(not r["final_misses"] for r in rows)
    goal = sum(r["final"]["success_rate"] >= SUCCESS_GOAL for r in rows)
    times = [r["time_to_goal"] for r in rows if r["time_to_goal"] is not None]
    bounds = ", ".join(f"{k} {op} {v:g}" for k, (op, v) in LINE.items())
    lines = [
        f"# {algo.upper()}+SARL's default run on fresh seeds",
        "",
        f"Command: `{command}`",
        "",
        f"Each seed: `sb3-crowd train --algo {algo} --policy sarl --env CrowdNav/CircleCrossing-v0 --out DIR --seed S` "
        f"with its defaults (`zoo_configs/{algo}.yml`, run once after the recipe was frozen on the val split, "
        f"`{algo}_recipe.md`; early stopping as `sb3-crowd train`'s: {_patience_text(rows)}). Test: the paper's first {episodes} reference test cases, reporting only. Success / collision / "
        f"time (s) / paper reward; the paper's SARL invisible line: {bounds}." + (f" {note}" if note else ""),
        "",
        "| seed | final model | meets the line | shielded (`sb3-crowd eval --shield`) | meets the line shielded "
        "| success ≥ 0.95 | time to 0.95 (s) | run wall-clock (s) | cloning (s) | env steps | torch threads |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]

    def verdict(misses):
        return "–" if misses is None else "yes" if not misses else "no (" + "; ".join(misses) + ")"

    for r in rows:
        ttg = "not reached" if r["time_to_goal"] is None else f"{r['time_to_goal']:.0f}"
        shielded = r.get("final_shielded")
        lines.append(
            f"| {r['seed']} | {fmt(r['final'])} | {verdict(r['final_misses'])} | "
            f"{'–' if shielded is None else fmt(shielded)} | {verdict(r.get('final_shielded_misses'))} | "
            f"{'yes' if r['final']['success_rate'] >= SUCCESS_GOAL else 'no'} | "
            f"{ttg} | {r['wall_clock']:.0f} | {r['pretrain_s'] or 0:.0f} | {r['timesteps']} | {r['threads']} |"
        )
    lines += [
        "",
        f"The final model met the line on {met} of {len(rows)} seeds and reached 0.95 success on {goal} of {len(rows)}.",
    ]
    judged = [r for r in rows if r.get("final_shielded_misses") is not None]
    if judged:
        lines.append(
            f"Under the one-step collision shield (`sb3_crowd.shield`, the same model) it met the line on "
            f"{sum(not r['final_shielded_misses'] for r in judged)} of {len(judged)}."
        )
    if times:
        lines.append(
            f"Time to 0.95 (the first validation whose selected model reaches it on the test cases): median "
            f"{statistics.median(times):.0f} s, worst {max(times):.0f} s"
            + ("" if len(times) == len(rows) else f" (reached by {len(times)} of {len(rows)} seeds)")
            + "."
        )
    lines.append("")
    with open(path + ".md", "w") as f:
        f.write("\n".join(lines))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", choices=("ppo", "a2c", "dqn", "sac"), default="ppo")
    parser.add_argument("--seeds", type=int, nargs="+", required=True)
    parser.add_argument("--root", default=None, help="run directories (runs/<algo>_seeds)")
    parser.add_argument("--results", default="results")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per run (2: the whole machine)")
    parser.add_argument("--hyperparams", nargs="*", default=[], metavar="KEY=VALUE", help="smoke runs only")
    parser.add_argument("--val-cases", type=int, default=500)
    parser.add_argument("--episodes", type=int, default=500, help="test cases per evaluation")
    parser.add_argument("--tag", default="")
    parser.add_argument("--note", default="", help="a sentence on what ran beside the runs")
    args = parser.parse_args(argv)
    from sb3_crowd.cli import _parse_kv

    overrides = dict(_parse_kv(kv) for kv in args.hyperparams)
    given = list(argv if argv is not None else sys.argv[1:])
    if "--results" in given:  # where the report goes is not part of what it measures
        del given[given.index("--results") : given.index("--results") + 2]
    command = "python benchmarks/ppo_seeds.py " + " ".join(shlex.quote(a) for a in given)
    args.root = args.root or f"runs/{args.algo}_seeds"
    report_path = os.path.join(args.results, f"{args.algo}_seeds{args.tag}.json")
    earlier = {r["seed"]: r for r in json.load(open(report_path))["seeds"]} if os.path.exists(report_path) else {}
    rows = []
    for seed in args.seeds:
        if seed in earlier and not os.path.isdir(os.path.join(args.root, f"s{seed}")):
            rows.append(earlier[seed])  # an earlier session's seed, its run directory gone
            continue
        rows.append(study_seed(seed, args.root, args.threads, overrides, args.episodes, args.val_cases, args.algo))
        write_report(rows, command, args.results, args.tag, args.note, args.episodes, args.algo)
        print(f"seed {seed}: final {fmt(rows[-1]['final'])}, time to 0.95 {rows[-1]['time_to_goal']}", flush=True)
    write_report(rows, command, args.results, args.tag, args.note, args.episodes, args.algo)
    return 0


if __name__ == "__main__":
    sys.exit(main())
