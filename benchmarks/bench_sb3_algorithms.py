"""PPO+SARL and DQN+SARL against DVL+SARL at an equal training budget, invisible setting.

The paper trains SARL with deep V-learning (DVL: learn V, act by one-step lookahead with the
known dynamics). This benchmark asks what standard model-free SB3 algorithms make of the same
SARL features extractor, given the same wall-clock: each algorithm trains for ``--budget``
seconds on ``CrowdNav/CircleCrossing-v0`` (robot invisible), then its final model and its model
selected on the validation split are evaluated on the paper's 500 reference test cases.

- **DVL+SARL**: ``sb3_crowd.training.train(..., budget=...)`` with the fast default recipe
  (``zoo_configs/dvl.yml``, ORCA imitation pretraining included in the budget), selected model =
  its ``model.zip``.
- **PPO+SARL** / **DQN+SARL**: ``sb3_crowd.budget.train_sb3``: ``stable_baselines3.PPO`` / ``DQN``
  with the hyperparameters of ``zoo_configs/ppo.yml`` / ``dqn.yml`` (``SARLExtractor``), on batched
  worlds (``make_crowd_vec_env``, the recipe's ``n_envs``).

How the budget is made the same for all three (one callback, ``sb3_crowd.budget.BudgetCallback``,
drives every run, with the same ``Budget``):

- the clock (``--clock wall``, default; or ``cpu``, the process's CPU seconds) starts when
  ``learn()`` sets up (before DVL's imitation pretraining) and ``learn()`` is stopped at the first
  env step after ``--budget`` training seconds (PPO may finish the update it is in: the overshoot
  is reported);
- model selection is the same for all: validation on the first ``--val-cases`` (500) cases of the
  val split at the start and ``--validations`` (16) times over the budget (equally spaced on the
  training clock, the last when ``learn()`` stops), keeping the best by
  ``sb3_crowd.callbacks.selection_score``, as ``train()`` does for DVL over its steps. Validation
  is model selection, not training: the clock is paused while it runs (DVL's 81-action lookahead
  makes its validation ~10x dearer than a PPO/DQN forward pass); its seconds are reported;
- ``--schedule time`` (default): every schedule of each recipe (learning-rate decay, DQN's and
  DVL's exploration decay) runs over the budget instead of over the recipe's ``n_timesteps``: SB3's
  progress_remaining falls linearly from 1 when the env steps start (after DVL's imitation) to 0
  when the budget is spent, so each recipe runs to completion in the time it has, however many
  steps that is. ``--schedule steps`` keeps each recipe's ``n_timesteps`` and step-based schedules
  and only cuts it at the budget (or ends earlier if the recipe finishes first);
- one process, one algorithm at a time (never in parallel), torch single-threaded, same machine.

Resumable: each (algorithm, seed) trains in ``<root>/<settings>/<algo>_s<seed>/``; a finished
training writes ``trained.json`` and test evaluations are cached in ``test_evals.json``, so a
rerun redoes neither. A directory without ``trained.json`` (a run that was killed) is deleted and
trained again from scratch: a wall-clock budget cannot be resumed fairly.

    OMP_NUM_THREADS=1 python benchmarks/bench_sb3_algorithms.py                     # 480 s each
    OMP_NUM_THREADS=1 python benchmarks/bench_sb3_algorithms.py --budget 900 --algos ppo dqn
    python benchmarks/bench_sb3_algorithms.py --quick                               # smoke run

Writes ``<results>/sb3_algorithms.md`` and ``.json`` (``--results``, default ``results/``;
``--quick`` writes under ``runs/sb3_algorithms_quick/`` unless told otherwise).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import shutil
import sys
import time
from typing import Any, Dict, List, Optional

ENV_ID = "CrowdNav/CircleCrossing-v0"
ALGOS = ("dvl", "ppo", "dqn")
LABELS = {"dvl": "DVL+SARL", "ppo": "PPO+SARL", "dqn": "DQN+SARL"}
#: Steps cap of ``--schedule time`` runs: the budget, not this, ends them.
STEP_CAP = 10**9
#: ``--quick``: tiny recipes so that a whole run takes seconds (a smoke test, not a result).
QUICK = dict(budget=2.0, validations=2, val_cases=4, episodes=6, step_cap=20_000)
QUICK_OVERRIDES = {
    "dvl": dict(il_episodes=10, il_epochs=1, n_envs=4, batch_size=32),
    "ppo": dict(n_envs=2, n_steps=32, batch_size=32, n_epochs=1),
    "dqn": dict(n_envs=2, learning_starts=50, batch_size=16),
}


# -- one run ---------------------------------------------------------------------------------------------
def budget_of(settings: Dict[str, Any]):
    from sb3_crowd.budget import Budget

    return Budget(
        settings["budget"],
        validations=settings["validations"],
        clock=settings["clock"],
        follow_schedule=settings["schedule"] == "time",
    )


def train_dvl(out: str, seed: int, settings: Dict[str, Any], overrides: Dict[str, Any]) -> Dict[str, Any]:
    from sb3_crowd.budget import BUDGET_FILE
    from sb3_crowd.hyperparams import load_entry
    from sb3_crowd.training import train

    overrides = dict(overrides)
    if settings["schedule"] == "time":
        overrides["n_timesteps"] = settings["step_cap"]
    # val_freq: no step-based checkpoints during the run (they would be charged to the budget)
    summary = train(
        "dvl",
        "sarl",
        ENV_ID,
        out,
        seed=seed,
        overrides=overrides,
        val_freq=10**12,
        val_cases=settings["val_cases"],
        threads=1,
        progress_bar=False,
        verbose=1,
        budget=budget_of(settings),
    )
    buffer = os.path.join(out, "replay_buffer.pkl")
    if os.path.exists(buffer):  # only needed to resume, which a budgeted run never does
        os.remove(buffer)
    with open(os.path.join(out, BUDGET_FILE)) as f:
        report = json.load(f)
    recipe = load_entry("dvl", ENV_ID, overrides=overrides, method="sarl")
    return dict(
        report,
        timesteps=summary["timesteps"],
        episodes=summary["episodes"],
        pretrain_seconds=summary["pretrain_s"],
        history=summary["history"],
        final_model=os.path.join(out, "checkpoint.zip"),
        selected_model=os.path.join(out, "model.zip"),
        hyperparameters={k: str(v) for k, v in recipe.items()},
    )


def train_sb3(algo: str, out: str, seed: int, settings: Dict[str, Any], overrides: Dict[str, Any]) -> Dict[str, Any]:
    from sb3_crowd.budget import train_sb3 as train_with_budget

    record = train_with_budget(
        algo,
        ENV_ID,
        out,
        budget_of(settings),
        seed=seed,
        overrides=overrides,
        n_timesteps=settings["step_cap"] if settings["schedule"] == "time" else None,
        val_cases=settings["val_cases"],
        threads=1,
        verbose=1,
    )
    return dict(record, pretrain_seconds=0.0)


def run_settings(args, quick: bool) -> Dict[str, Any]:
    return dict(
        env=ENV_ID,
        budget=float(args.budget),
        clock=args.clock,
        schedule=args.schedule,
        validations=int(args.validations),
        val_cases=int(args.val_cases),
        quick=quick,
        step_cap=QUICK["step_cap"] if quick else STEP_CAP,
    )


def settings_dir(root: str, settings: Dict[str, Any]) -> str:
    name = f"b{settings['budget']:g}_{settings['clock']}_{settings['schedule']}"
    return os.path.join(root, ("quick_" if settings["quick"] else "") + name)


def trained(algo: str, seed: int, root: str, settings: Dict[str, Any]) -> Dict[str, Any]:
    """Train ``algo`` under the budget (or read its finished run); returns ``trained.json``."""
    out = os.path.join(settings_dir(root, settings), f"{algo}_s{seed}")
    done = os.path.join(out, "trained.json")
    if os.path.exists(done):
        with open(done) as f:
            record = json.load(f)
        if record["settings"] != settings:
            raise ValueError(f"{out} was trained with other settings ({record['settings']}); use another --root")
        print(f"{LABELS[algo]} seed {seed}: trained already ({out})", flush=True)
        return record
    if os.path.exists(out):
        print(f"{LABELS[algo]} seed {seed}: removing the unfinished run in {out}", flush=True)
        shutil.rmtree(out)
    os.makedirs(out)
    overrides = QUICK_OVERRIDES[algo] if settings["quick"] else {}
    print(
        f"{LABELS[algo]} seed {seed}: training for {settings['budget']:g} s ({settings['clock']} clock, "
        f"{settings['schedule']} schedules) in {out}",
        flush=True,
    )
    start = time.perf_counter()
    if algo == "dvl":
        record = train_dvl(out, seed, settings, overrides)
    else:
        record = train_sb3(algo, out, seed, settings, overrides)
    record.update(
        algo=algo, seed=seed, settings=settings, overrides=overrides, total_wall_clock=time.perf_counter() - start
    )
    from sb3_crowd.callbacks import write_json_atomic

    write_json_atomic(done, record, indent=1, default=str)
    return record


def test_metrics(record: Dict[str, Any], episodes: int) -> Dict[str, Dict[str, Any]]:
    """Test-case metrics of the final and the validation-selected model (cached in test_evals.json)."""
    from sb3_crowd.callbacks import write_json_atomic
    from sb3_crowd.evaluation import RESULT_KEYS, evaluate
    from sb3_crowd.hyperparams import algorithm_class

    out = os.path.dirname(record["final_model"])
    cache_path = os.path.join(out, "test_evals.json")
    cache = {}
    if os.path.exists(cache_path):
        with open(cache_path) as f:
            cache = json.load(f)
    cls = algorithm_class(record["algo"])
    results = {}
    for kind in ("final", "selected"):
        key = f"{kind}:{episodes}"
        if key not in cache:
            model = cls.load(record[f"{kind}_model"], device="cpu")
            start = time.perf_counter()
            m = evaluate(model, ENV_ID, episodes, progress=False)
            cache[key] = {k: m[k] for k in RESULT_KEYS} | {
                "episodes": m["episodes"],
                "eval_seconds": time.perf_counter() - start,
            }
            write_json_atomic(cache_path, cache, indent=1)
        results[kind] = cache[key]
    return results


def selected_point(history: List[Dict[str, Any]]) -> Optional[Dict[str, Any]]:
    from sb3_crowd.callbacks import selection_score

    return max(history, key=selection_score) if history else None


# -- report ----------------------------------------------------------------------------------------------
def _f(value, fmt: str = "{:.3f}") -> str:
    return "n/a" if value is None else fmt.format(value)


def write_report(
    rows: List[Dict[str, Any]], settings: Dict[str, Any], episodes: int, command: str, results_dir: str, note: str = ""
) -> None:
    import stable_baselines3
    import torch

    os.makedirs(results_dir, exist_ok=True)
    machine = dict(
        platform=platform.platform(),
        machine=platform.machine(),
        cpu_count=os.cpu_count(),
        torch=torch.__version__,
        torch_threads=torch.get_num_threads(),
        stable_baselines3=stable_baselines3.__version__,
        python=platform.python_version(),
    )
    path = os.path.join(results_dir, "sb3_algorithms")
    with open(path + ".json", "w") as f:
        json.dump(
            dict(command=command, settings=settings, test_episodes=episodes, machine=machine, note=note, runs=rows),
            f,
            indent=1,
            default=str,
        )
    b = settings["budget"]
    lines = [
        f"# SB3 algorithms with the SARL extractor vs DVL+SARL, {b:g} s of training each ({ENV_ID}, robot invisible)",
        "",
        f"Command: `{command}`",
        "",
        ("**Smoke run (`--quick`): tiny recipes and budget, not a result.**\n" if settings["quick"] else "")
        + f"Test: the paper's first {episodes} reference test cases, deterministic actions. "
        f"Machine: {machine['machine']}, {machine['cpu_count']} cores, torch {machine['torch']} with "
        f"{machine['torch_threads']} thread(s), SB3 {machine['stable_baselines3']}; one algorithm at a time."
        + (f" {note}" if note else ""),
        "",
        "Budget: "
        + (
            f"{b:g} s of training on the {settings['clock']} clock per algorithm, counted from `learn()`'s "
            "set-up (DVL's ORCA imitation pretraining included); `learn()` stops at the first env step past it. "
            f"Validation (model selection: the first {settings['val_cases']} val cases at the start and "
            f"{settings['validations']} times over the budget, equally spaced, the last at the end; best by "
            "`sb3_crowd.callbacks.selection_score`, for every algorithm) pauses the clock; its seconds are "
            "listed apart. "
            + (
                "Schedules (learning-rate and exploration decay) run over the budget, not over the recipe's "
                "n_timesteps (`--schedule time`)."
                if settings["schedule"] == "time"
                else "Each recipe keeps its n_timesteps and step-based schedules and is cut at the budget "
                "(`--schedule steps`)."
            )
        ),
        "",
        "Recipes: DVL+SARL `sb3_crowd.training.train` with `zoo_configs/dvl.yml` (fast recipe); "
        "PPO+SARL `zoo_configs/ppo.yml`, DQN+SARL `zoo_configs/dqn.yml` (SARLExtractor, Discrete(81) actions, "
        "batched worlds through `make_crowd_vec_env`).",
        "",
        "| method | seed | model | success | collision | timeout | time (s) | discomfort | reward | "
        "env steps | training (s) | training CPU (s) | validation (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        sel = selected_point(r["history"])
        for kind in ("final", "selected"):
            m = r["test"][kind]
            if kind == "final":
                steps = str(r["timesteps"])
                label = "final"
            else:
                steps = f"{sel['timesteps']}" if sel else "n/a"
                when = f" at {sel['train_seconds']:.0f} s" if sel and sel.get("train_seconds") is not None else ""
                label = f"selected on val{when}"
            lines.append(
                f"| {LABELS[r['algo']]} | {r['seed']} | {label} | {m['success_rate']:.3f} | {m['collision_rate']:.3f} | "
                f"{m['timeout_rate']:.3f} | {_f(m['nav_time'], '{:.2f}')} | {m['discomfort_freq']:.3f} | "
                f"{m['reward']:.4f} | {steps} | {_f(r['train_seconds'], '{:.1f}')} | "
                f"{_f(r['train_cpu_seconds'], '{:.1f}')} | {r['validation_seconds']:.0f} |"
            )
    lines += [
        "",
        "Time (s): mean navigation time of the successful episodes. Env steps: transitions collected "
        "(one per world per step; DVL's imitation demonstrations not counted). Training (s): seconds "
        "on the budget's clock when `learn()` stopped (the overshoot past the budget is PPO's last update "
        "or an env step).",
        "",
        "| method | seed | episodes | env steps/s | imitation (s) | validations | progress remaining at stop | "
        "total wall-clock (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        rate = r["timesteps"] / r["train_seconds"] if r.get("train_seconds") else None
        lines.append(
            f"| {LABELS[r['algo']]} | {r['seed']} | {r['episodes']} | {_f(rate, '{:.0f}')} | "
            f"{r['pretrain_seconds']:.1f} | {len(r['history'])} | {_f(r['progress_remaining_at_end'], '{:.2f}')} | "
            f"{r['total_wall_clock']:.0f} |"
        )
    lines.append("")
    with open(path + ".md", "w") as f:
        f.write("\n".join(lines))


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=float, default=None, help="training seconds per algorithm (480)")
    parser.add_argument("--algos", nargs="+", choices=ALGOS, default=list(ALGOS))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument(
        "--clock",
        choices=("wall", "cpu"),
        default="wall",
        help="the budget's clock: wall-clock (default) or the process's CPU seconds",
    )
    parser.add_argument(
        "--schedule",
        choices=("time", "steps"),
        default="time",
        help="schedules over the budget (default) or over each recipe's n_timesteps",
    )
    parser.add_argument("--validations", type=int, default=None, help="validation marks over the budget (16)")
    parser.add_argument("--val-cases", type=int, default=None, help="val-split cases per validation (500)")
    parser.add_argument("--episodes", type=int, default=None, help="test cases per evaluation (500)")
    parser.add_argument("--root", default=None, help="run directories (runs/sb3_algorithms)")
    parser.add_argument("--results", default=None, help="where sb3_algorithms.md/.json go (results)")
    parser.add_argument("--quick", action="store_true", help="smoke run: tiny budget, recipes and evaluations")
    parser.add_argument("--note", default="", help="a sentence on the machine's load, for the report")
    args = parser.parse_args(argv)
    quick = args.quick
    defaults = QUICK if quick else dict(budget=480.0, validations=16, val_cases=500, episodes=500)
    for key in ("budget", "validations", "val_cases", "episodes"):
        if getattr(args, key) is None:
            setattr(args, key, defaults[key])
    base = "runs/sb3_algorithms_quick" if quick else None
    root = args.root or (os.path.join(base, "runs") if quick else "runs/sb3_algorithms")
    results = args.results or (base if quick else "results")
    command = " ".join(
        ["python", "benchmarks/bench_sb3_algorithms.py", *map(shlex.quote, sys.argv[1:] if argv is None else argv)]
    )
    import torch as th

    th.set_num_threads(1)
    settings = run_settings(args, quick)
    rows = []
    for seed in args.seeds:
        for algo in args.algos:  # one after the other, never in parallel
            record = trained(algo, seed, root, settings)
            row = {k: v for k, v in record.items() if k != "settings"}
            row["test"] = test_metrics(record, args.episodes)
            rows.append(row)
            write_report(rows, settings, args.episodes, command, results, args.note)
            f, s = row["test"]["final"], row["test"]["selected"]
            print(
                f"{LABELS[algo]} seed {seed}: {row['timesteps']} steps in {row['train_seconds']:.0f} s; test "
                f"success final {f['success_rate']:.3f} / selected {s['success_rate']:.3f}, reward "
                f"{f['reward']:.4f} / {s['reward']:.4f}",
                flush=True,
            )
    print(f"wrote {os.path.join(results, 'sb3_algorithms.md')} and .json", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
