"""DVL, PPO, A2C, DQN and SAC with the SARL extractor (and PPO with LSTM-RL's) at equal training budgets.

The paper trains SARL with deep V-learning (DVL: learn V, act by one-step lookahead with the
known dynamics). This benchmark asks what standard model-free SB3 algorithms make of the same
features extractor, given the same wall-clock: each (algorithm, seed) trains for each of
``--budgets`` seconds (default 300 and 1200: 5 and 20 minutes) on ``CrowdNav/CircleCrossing-v0``
(robot invisible), then its final model and its model selected on the validation split are
evaluated on the paper's 500 reference test cases. Default seeds: 0, 1, 2 for DVL and PPO, 0 for
the others (``--seeds`` sets them for all).

- **DVL+SARL**: ``sb3_crowd.training.train(..., budget=...)`` with ``zoo_configs/dvl.yml`` (ORCA
  imitation pretraining included in the budget), selected model = its ``model.zip``.
- **PPO, A2C, DQN, SAC (+SARL)** and **PPO+LSTM-RL**: ``sb3_crowd.budget.train_sb3`` with the
  recipe of ``zoo_configs/<algo>.yml`` (SAC: velocity actions; PPO+LSTM-RL: PPO's recipe with
  ``LSTMRLExtractor``) on batched worlds (``make_crowd_vec_env``, the recipe's ``n_envs``). A
  recipe's ORCA cloning (``bc_*`` keys) is charged to the budget, as DVL's imitation is.

How the budget is made the same for all (one callback, ``sb3_crowd.budget.BudgetCallback``,
drives every run, with the same ``Budget``):

- the clock (``--clock wall``, default; or ``cpu``, the process's CPU seconds) starts before any
  pretraining and ``learn()`` is stopped at the first env step after the budget's training
  seconds (PPO may finish the update it is in: the overshoot is reported);
- model selection is the same for all: validation on the first ``--val-cases`` (500) cases of the
  val split at the start of the env steps and ``--validations`` (16) times over the budget
  (equally spaced on the training clock, the last when ``learn()`` stops), keeping the best by
  ``sb3_crowd.callbacks.selection_score``, as ``sb3-crowd train`` does. Validation is model
  selection, not training: the clock is paused while it runs (DVL's 81-action lookahead makes its
  validation ~10x dearer than a PPO/DQN forward pass); its seconds are reported;
- ``--schedule time`` (default): every schedule of each recipe (learning-rate decay, DQN's and
  DVL's exploration decay) runs over the budget left after pretraining instead of over the
  recipe's ``n_timesteps``, so each recipe runs to completion in the time it has, however many
  steps that is. ``--schedule steps`` keeps each recipe's ``n_timesteps`` and step-based schedules
  and only cuts it at the budget (or ends earlier if the recipe finishes first);
- one process, one run at a time (never in parallel), torch single-threaded, same machine.

Resumable: each (budget, algorithm, seed) trains in ``<root>/<settings>/<algo>_s<seed>/``; a
finished training writes ``trained.json`` and test evaluations are cached in ``test_evals.json``,
so a rerun redoes neither; a run whose directory is gone (an earlier session's) keeps its row of
the report's JSON when the settings are the same, so a long study can be spread over sessions. A directory without
``trained.json`` (a run that was killed) is deleted and trained again from scratch: a wall-clock
budget cannot be resumed fairly.

    OMP_NUM_THREADS=1 python benchmarks/bench_sb3_algorithms.py                     # the whole table
    OMP_NUM_THREADS=1 python benchmarks/bench_sb3_algorithms.py --budgets 300 --algos ppo a2c --seeds 0
    python benchmarks/bench_sb3_algorithms.py --quick                               # smoke run

Writes ``<results>/sb3_algorithms.md``, ``.json`` and ``_curves.png`` (validation success
against training seconds; ``--results``, default ``results/``; ``--quick`` writes under
``runs/sb3_algorithms_quick/`` unless told otherwise). The report holds every finished run
under ``--root`` for the settings asked (and the rows kept from its JSON), not only those of this
invocation.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import shutil
import statistics
import sys
import time
from typing import Any, Dict, List, Optional

ENV_ID = "CrowdNav/CircleCrossing-v0"
ALGOS = ("dvl", "ppo", "a2c", "dqn", "sac", "ppo_lstm")
LABELS = {
    "dvl": "DVL+SARL",
    "ppo": "PPO+SARL",
    "a2c": "A2C+SARL",
    "dqn": "DQN+SARL",
    "sac": "SAC+SARL (velocity)",
    "ppo_lstm": "PPO+LSTM-RL",
}
#: The SB3 algorithm of each row and what its recipe changes from zoo_configs/<algorithm>.yml.
SB3_ALGO = {"ppo": "ppo", "a2c": "a2c", "dqn": "dqn", "sac": "sac", "ppo_lstm": "ppo"}
RECIPE_OVERRIDES = {
    "ppo_lstm": dict(
        policy_kwargs="dict(features_extractor_class=LSTMRLExtractor, net_arch=dict(pi=[150, 100], vf=[150, 100]))"
    ),
}
#: Seeds per row when --seeds is not given: the issue's three for DVL and PPO, one for the others.
DEFAULT_SEEDS = {"dvl": (0, 1, 2), "ppo": (0, 1, 2)}
DEFAULT_BUDGETS = (300.0, 1200.0)
#: Steps cap of ``--schedule time`` runs: the budget, not this, ends them.
STEP_CAP = 10**9
#: ``--quick``: tiny recipes so that a whole run takes seconds (a smoke test, not a result).
QUICK = dict(budgets=[2.0], validations=2, val_cases=4, episodes=6, step_cap=20_000)
_QUICK_PPO = dict(n_envs=2, n_steps=32, batch_size=32, n_epochs=1, bc_episodes=4, bc_epochs=1, bc_dagger_rounds=0)
QUICK_OVERRIDES = {
    "dvl": dict(il_episodes=10, il_epochs=1, n_envs=4, batch_size=32),
    "ppo": _QUICK_PPO,
    "ppo_lstm": _QUICK_PPO,
    "a2c": dict(n_envs=2, n_steps=8, bc_episodes=4, bc_epochs=1, bc_dagger_rounds=0, bc_critic_steps=16),
    "dqn": dict(n_envs=2, learning_starts=50, batch_size=16, bc_episodes=4, bc_epochs=1, bc_dagger_rounds=0),
    "sac": dict(n_envs=2, learning_starts=50, batch_size=16),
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
        SB3_ALGO[algo],
        ENV_ID,
        out,
        budget_of(settings),
        seed=seed,
        overrides={**RECIPE_OVERRIDES.get(algo, {}), **overrides},
        n_timesteps=settings["step_cap"] if settings["schedule"] == "time" else None,
        val_cases=settings["val_cases"],
        threads=1,
        verbose=1,
    )
    cloned = record.get("behaviour_cloning")
    return dict(record, pretrain_seconds=cloned["seconds"] if cloned else 0.0)


def run_settings(args, budget: float, quick: bool) -> Dict[str, Any]:
    return dict(
        env=ENV_ID,
        budget=float(budget),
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


def run_dir(algo: str, seed: int, root: str, settings: Dict[str, Any]) -> str:
    return os.path.join(settings_dir(root, settings), f"{algo}_s{seed}")


def finished(algo: str, seed: int, root: str, settings: Dict[str, Any]) -> Optional[Dict[str, Any]]:
    """The ``trained.json`` of a finished run with these settings (``None``: not trained yet)."""
    out = run_dir(algo, seed, root, settings)
    done = os.path.join(out, "trained.json")
    if not os.path.exists(done):
        return None
    with open(done) as f:
        record = json.load(f)
    if record["settings"] != settings:
        raise ValueError(f"{out} was trained with other settings ({record['settings']}); use another --root")
    return record


def finished_runs(root: str, settings: Dict[str, Any]) -> List[Dict[str, Any]]:
    """Every finished run under ``root`` with ``settings``, in :data:`ALGOS` order, then by seed."""
    where = settings_dir(root, settings)
    found = []
    for name in os.listdir(where) if os.path.isdir(where) else []:
        algo, _, seed = name.rpartition("_s")
        if algo in ALGOS and seed.isdigit() and (record := finished(algo, int(seed), root, settings)):
            found.append(record)
    return sorted(found, key=lambda r: (ALGOS.index(r["algo"]), r["seed"]))


def trained(algo: str, seed: int, root: str, settings: Dict[str, Any]) -> Dict[str, Any]:
    """Train ``algo`` under the budget (or read its finished run); returns ``trained.json``."""
    record = finished(algo, seed, root, settings)
    out = run_dir(algo, seed, root, settings)
    if record is not None:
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

    write_json_atomic(os.path.join(out, "trained.json"), record, indent=1, default=str)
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
    algo = record["algo"]
    cls = algorithm_class(SB3_ALGO.get(algo, algo))
    env_kwargs = {}  # the recipe's env (SAC: velocity actions), on the env id's own crowd
    if algo != "dvl":
        from sb3_crowd.budget import sb3_recipe
        from sb3_crowd.training import validation_env_kwargs

        recipe = sb3_recipe(SB3_ALGO[algo], ENV_ID, {**RECIPE_OVERRIDES.get(algo, {}), **record["overrides"]})
        env_kwargs = validation_env_kwargs(recipe.get("env_kwargs") or {})
    results = {}
    for kind in ("final", "selected"):
        key = f"{kind}:{episodes}"
        if key not in cache:
            model = cls.load(record[f"{kind}_model"], device="cpu")
            start = time.perf_counter()
            m = evaluate(model, ENV_ID, episodes, progress=False, **env_kwargs)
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
def clock_seconds(run: Dict[str, Any], point: Optional[Dict[str, Any]] = None) -> Optional[float]:
    """Training seconds on the run's budget clock (wall-clock or the process's CPU seconds) when
    ``learn()`` stopped, or at a validation ``point``: on a shared machine the two differ, and
    the budget was counted on the clock's."""
    key = "train_cpu_seconds" if run.get("clock") == "cpu" else "train_seconds"
    return (point if point is not None else run).get(key)


def pretrain_clock_seconds(run: Dict[str, Any]) -> float:
    """The pretraining's seconds on the run's budget clock: the clock when the env steps started
    (``env_steps_start_seconds``; the record's wall-clock ``pretrain_seconds`` in older rows)."""
    return run.get("env_steps_start_seconds", run["pretrain_seconds"])


def _f(value, fmt: str = "{:.3f}") -> str:
    return "n/a" if value is None else fmt.format(value)


def spread(values: List[Optional[float]], fmt: str = "{:.3f}") -> str:
    """Mean ± sample standard deviation over seeds (the value alone for one seed; n/a when missing)."""
    values = [v for v in values if v is not None]
    if not values:
        return "n/a"
    if len(values) == 1:
        return fmt.format(values[0])
    return f"{fmt.format(statistics.mean(values))} ± {fmt.format(statistics.stdev(values))}"


def summary_rows(rows: List[Dict[str, Any]]) -> List[Dict[str, Any]]:
    """One row per (budget, method): the selected models' test metrics over its seeds."""
    groups: Dict[tuple, List[Dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["budget"], r["algo"]), []).append(r)
    out = []
    for (budget, algo), runs in sorted(groups.items(), key=lambda kv: (kv[0][0], ALGOS.index(kv[0][1]))):
        sel = [r["test"]["selected"] for r in runs]
        out.append(
            dict(
                budget=budget,
                algo=algo,
                seeds=[r["seed"] for r in runs],
                **{
                    key: [m[key] for m in sel]
                    for key in ("success_rate", "collision_rate", "timeout_rate", "nav_time", "reward")
                },
                timesteps=[r["timesteps"] for r in runs],
                steps_per_s=[
                    r["timesteps"] / (clock_seconds(r) - pretrain_clock_seconds(r))
                    if clock_seconds(r) and clock_seconds(r) > pretrain_clock_seconds(r)
                    else None
                    for r in runs
                ],
            )
        )
    return out


def plot_curves(rows: List[Dict[str, Any]], path: str) -> None:
    """Validation success against training seconds, one panel per budget, one colour per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    budgets = sorted({r["budget"] for r in rows})
    fig, axes = plt.subplots(1, len(budgets), figsize=(6 * len(budgets), 4.2), squeeze=False, sharey=True)
    colours = dict(zip(ALGOS, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    for ax, budget in zip(axes[0], budgets):
        seen = set()
        for r in (r for r in rows if r["budget"] == budget):
            points = [p for p in r["history"] if clock_seconds(r, p) is not None]
            label = None if r["algo"] in seen else LABELS[r["algo"]]
            seen.add(r["algo"])
            ax.plot(
                [clock_seconds(r, p) for p in points],
                [p["success_rate"] for p in points],
                marker=".",
                color=colours[r["algo"]],
                alpha=0.8,
                label=label,
            )
        ax.set_title(f"budget {budget:g} s")
        ax.set_xlabel("training seconds on the budget's clock (validation excluded)")
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("validation success rate")
    axes[0, -1].legend(fontsize=8)
    fig.suptitle(f"{ENV_ID}: validation during training, every method and seed")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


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
    summary = summary_rows(rows)
    with open(path + ".json", "w") as f:
        json.dump(
            dict(
                command=command,
                settings=settings,
                test_episodes=episodes,
                machine=machine,
                note=note,
                summary=summary,
                runs=rows,
            ),
            f,
            indent=1,
            default=str,
        )
    plot_curves(rows, path + "_curves.png")
    budgets = ", ".join(f"{b:g} s" for b in sorted({r["budget"] for r in rows}))
    lines = [
        f"# DVL and SB3's algorithms with the crowd extractors at equal budgets ({budgets}; {ENV_ID}, robot invisible)",
        "",
        f"Command: `{command}`",
        "",
        ("**Smoke run (`--quick`): tiny recipes and budget, not a result.**\n" if settings["quick"] else "")
        + f"Test: the paper's first {episodes} reference test cases, deterministic actions. "
        f"Machine: {machine['machine']}, {machine['cpu_count']} cores, torch {machine['torch']} with "
        f"{machine['torch_threads']} thread(s), SB3 {machine['stable_baselines3']}; one run at a time."
        + (f" {note}" if note else ""),
        "",
        "Budget: "
        + (
            f"each budget's seconds of training on the {settings['clock']} clock per run, counted from before any "
            "pretraining (DVL's ORCA imitation and a recipe's ORCA cloning included); `learn()` stops at the "
            f"first env step past it. Validation (model selection: the first {settings['val_cases']} val cases "
            f"when the env steps start and {settings['validations']} times over the budget, equally spaced, the "
            "last at the end; best by `sb3_crowd.callbacks.selection_score`, success rate + reward, for every "
            "method) pauses the clock; its seconds are listed apart. "
            + (
                "Schedules (learning-rate and exploration decay) run over the budget left after pretraining, "
                "not over the recipe's n_timesteps (`--schedule time`)."
                if settings["schedule"] == "time"
                else "Each recipe keeps its n_timesteps and step-based schedules and is cut at the budget "
                "(`--schedule steps`)."
            )
        ),
        "",
        "Recipes: DVL+SARL `zoo_configs/dvl.yml`; PPO, A2C, DQN and SAC `zoo_configs/<algo>.yml` with "
        "`SARLExtractor` (Discrete(81) actions; SAC velocity actions); PPO+LSTM-RL PPO's recipe with "
        "`LSTMRLExtractor`; SB3's algorithms on batched worlds (`make_crowd_vec_env`).",
        "",
        "The selected models (mean ± standard deviation over the seeds):",
        "",
        "| budget (s) | method | seeds | success | collision | timeout | time (s) | reward | env steps | env steps/s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for g in summary:
        lines.append(
            f"| {g['budget']:g} | {LABELS[g['algo']]} | {', '.join(map(str, g['seeds']))} | "
            f"{spread(g['success_rate'])} | {spread(g['collision_rate'])} | {spread(g['timeout_rate'])} | "
            f"{spread(g['nav_time'], '{:.2f}')} | {spread(g['reward'], '{:.4f}')} | "
            f"{spread(g['timesteps'], '{:.0f}')} | {spread(g['steps_per_s'], '{:.0f}')} |"
        )
    lines += [
        "",
        "Every run, its final model and its model selected on val:",
        "",
        "| budget (s) | method | seed | model | success | collision | timeout | time (s) | discomfort | reward | "
        "env steps | training (s) | pretraining (s) | validation (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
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
                when = f" at {clock_seconds(r, sel):.0f} s" if sel and clock_seconds(r, sel) is not None else ""
                label = f"selected on val{when}"
            lines.append(
                f"| {r['budget']:g} | {LABELS[r['algo']]} | {r['seed']} | {label} | {m['success_rate']:.3f} | "
                f"{m['collision_rate']:.3f} | {m['timeout_rate']:.3f} | {_f(m['nav_time'], '{:.2f}')} | "
                f"{m['discomfort_freq']:.3f} | {m['reward']:.4f} | {steps} | {_f(clock_seconds(r), '{:.1f}')} | "
                f"{pretrain_clock_seconds(r):.1f} | {r['validation_seconds']:.0f} |"
            )
    lines += [
        "",
        "Time (s): mean navigation time of the successful episodes. Env steps: transitions collected "
        "(one per world per step; demonstrations not counted); env steps/s: over the training seconds "
        "after pretraining. Training (s) and pretraining (s): seconds on the budget's clock (training: when "
        "`learn()` stopped, pretraining included; the overshoot past the budget is PPO's last update or "
        "an env step); validation (s): wall-clock, outside the budget.",
        "",
        "![validation curves](sb3_algorithms_curves.png)",
        "",
    ]
    with open(path + ".md", "w") as f:
        f.write("\n".join(lines))


def kept_rows(
    report_path: str, common: Dict[str, Any], root: str, every: Dict[float, Dict[str, Any]]
) -> Dict[tuple, Dict]:
    """The rows of an earlier report (``{(budget, algo, seed): row}``) whose run directory is gone:
    same settings, a budget of this invocation's. They stay in the report, so a study larger than one
    session is run a few runs at a time (runs/ need not survive between sessions)."""
    if not os.path.exists(report_path):
        return {}
    with open(report_path) as f:
        report = json.load(f)
    if report.get("settings") != common:
        return {}
    return {
        (row["budget"], row["algo"], row["seed"]): row
        for row in report["runs"]
        if row["budget"] in every and not os.path.exists(run_dir(row["algo"], row["seed"], root, every[row["budget"]]))
    }


def seeds_of(algo: str, seeds: Optional[List[int]]) -> List[int]:
    return list(seeds) if seeds is not None else list(DEFAULT_SEEDS.get(algo, (0,)))


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budgets", type=float, nargs="+", default=None, help="training seconds per run (300 1200)")
    parser.add_argument("--budget", type=float, default=None, help="one budget: the same as --budgets SECONDS")
    parser.add_argument("--algos", nargs="+", choices=ALGOS, default=list(ALGOS))
    parser.add_argument(
        "--seeds", type=int, nargs="+", default=None, help="seeds of every row (default: 0 1 2 for dvl and ppo, 0)"
    )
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
    parser.add_argument("--results", default=None, help="where sb3_algorithms.md/.json/_curves.png go (results)")
    parser.add_argument("--quick", action="store_true", help="smoke run: tiny budget, recipes and evaluations")
    parser.add_argument("--note", default="", help="a sentence on the machine's load, for the report")
    args = parser.parse_args(argv)
    quick = args.quick
    if args.budget is not None:
        if args.budgets is not None:
            parser.error("give --budgets or --budget, not both")
        args.budgets = [args.budget]
    defaults = QUICK if quick else dict(budgets=list(DEFAULT_BUDGETS), validations=16, val_cases=500, episodes=500)
    for key in ("budgets", "validations", "val_cases", "episodes"):
        if getattr(args, key) is None:
            setattr(args, key, defaults[key])
    if any(not b > 0 for b in args.budgets):
        parser.error(f"--budgets must be positive seconds, got {args.budgets}")
    base = "runs/sb3_algorithms_quick" if quick else None
    root = args.root or (os.path.join(base, "runs") if quick else "runs/sb3_algorithms")
    results = args.results or (base if quick else "results")
    command = " ".join(
        ["python", "benchmarks/bench_sb3_algorithms.py", *map(shlex.quote, sys.argv[1:] if argv is None else argv)]
    )
    import torch as th

    th.set_num_threads(1)
    plan = [
        (budget, algo, seed) for budget in args.budgets for algo in args.algos for seed in seeds_of(algo, args.seeds)
    ]
    every = {run_settings(args, b, quick)["budget"]: run_settings(args, b, quick) for b in args.budgets}

    def row_of(record: Dict[str, Any]) -> Dict[str, Any]:
        row = {k: v for k, v in record.items() if k != "settings"}
        row["budget"] = record["settings"]["budget"]
        row["test"] = test_metrics(record, args.episodes)
        return row

    common = {key: v for key, v in next(iter(every.values())).items() if key != "budget"}
    kept = kept_rows(os.path.join(results, "sb3_algorithms.json"), common, root, every)
    for k, (budget, algo, seed) in enumerate(plan, 1):  # one after the other, never in parallel
        print(f"[{k}/{len(plan)}] budget {budget:g} s, {LABELS[algo]}, seed {seed}", flush=True)
        if (budget, algo, seed) in kept:
            print(f"{LABELS[algo]} seed {seed}: kept from the report's JSON (its run directory is gone)", flush=True)
            continue
        row = row_of(trained(algo, seed, root, every[budget]))
        f, s = row["test"]["final"], row["test"]["selected"]
        print(
            f"{LABELS[algo]} seed {seed}: {row['timesteps']} steps in {clock_seconds(row):.0f} s; test "
            f"success final {f['success_rate']:.3f} / selected {s['success_rate']:.3f}, reward "
            f"{f['reward']:.4f} / {s['reward']:.4f}",
            flush=True,
        )
        # the report holds every finished run of these settings, this invocation's and earlier ones
        report = [row_of(done) for b in sorted(every) for done in finished_runs(root, every[b])]
        report = sorted(report + list(kept.values()), key=lambda r: (r["budget"], ALGOS.index(r["algo"]), r["seed"]))
        write_report(report, common, args.episodes, command, results, args.note)
    print(f"wrote {os.path.join(results, 'sb3_algorithms.md')}, .json and _curves.png", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
