"""How the PPO+SARL recipe (zoo_configs/ppo.yml) was chosen: candidate runs compared on the val split.

Each candidate is one `sb3-crowd train --algo ppo` command (seed 0, 200 val cases, one torch
thread); the choice is made on their validation curves (val cases 0-199) only. The test cases
then report the chosen recipe's run, once (``--report``).

    python benchmarks/ppo_recipe.py --train            # run (or resume) every candidate
    python benchmarks/ppo_recipe.py --report           # + the chosen run on the 500 test cases

Without ``--train`` the script reads the run directories it finds and says which candidates were
stopped early (a killed run shows its curve up to where it was stopped).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys

ROOT = "runs/ppo15"
BASE = (
    "sb3-crowd train --algo ppo --policy sarl --env CrowdNav/CircleCrossing-v0 --threads 1 --val-cases 200 "
    "--no-progress"
)
#: name -> (what changes, extra arguments, run directory)
CANDIDATES = {
    "progress γ 0.98": (
        "1,000 cloned ORCA episodes; progress term w = 1 with γ = 0.98 (the learner's own γ)",
        "--timesteps 400000 --hyperparams bc_episodes=1000 bc_epochs=10 bc_dagger_rounds=0 bc_critic_steps=0 "
        "'env_kwargs={progress_reward_factor: 1.0, progress_discount: 0.98}'",
        "runs/ppo_shaped_bc",
    ),
    "progress γ 1": (
        "the same with γ = 1 (pure progress, d − d')",
        "--timesteps 400000 --hyperparams bc_episodes=1000 bc_epochs=10 bc_dagger_rounds=0 bc_critic_steps=0 "
        "'env_kwargs={progress_reward_factor: 1.0, progress_discount: 1.0}'",
        f"{ROOT}/a_g1",
    ),
    "progress γ 1, terminal × 4": (
        "γ = 1 and the success and collision rewards × 4",
        "--timesteps 400000 --hyperparams bc_episodes=1000 bc_epochs=10 bc_dagger_rounds=0 bc_critic_steps=0 "
        "'env_kwargs={progress_reward_factor: 1.0, progress_discount: 1.0, terminal_reward_scale: 4.0}'",
        f"{ROOT}/b_t4",
    ),
    "progress γ 1, 800k steps": (
        "γ = 1 over 800k env steps (the learning rate decays over 800k)",
        "--timesteps 800000 --hyperparams bc_episodes=1000 bc_epochs=10 bc_dagger_rounds=0 bc_critic_steps=0 "
        "'env_kwargs={progress_reward_factor: 1.0, progress_discount: 1.0}'",
        f"{ROOT}/c_800k",
    ),
    "progress γ 1, next states": (
        "γ = 1 (today's zoo_configs/ppo.yml) with each human's next state in its entity "
        "(`SARLExtractor(with_next=True)`: what DVL's lookahead sees)",
        "--patience 0 --timesteps 400000 --hyperparams bc_dagger_rounds=0 bc_critic_steps=0 'policy_kwargs=dict(features_extractor_class=SARLExtractor, "
        "features_extractor_kwargs=dict(with_next=True), net_arch=dict(pi=[150, 100], vf=[150, 100]))'",
        "runs/ppo17/next",
    ),
    "progress γ 1, DAgger × 3": (
        "progress γ 1, and after the cloning 3 rounds of DAgger: the cloned policy drives 500 train "
        "cases, ORCA labels the states it visits, cloning again on everything so far",
        "--timesteps 400000 --hyperparams bc_episodes=1000 bc_epochs=10 bc_dagger_rounds=3 bc_critic_steps=0 "
        "'env_kwargs={progress_reward_factor: 1.0, progress_discount: 1.0}'",
        "runs/ppo18/dagger3",
    ),
    "progress γ 1, DAgger × 3, critic warm-up": (
        "the same, and for the first 50k env steps only the critic learns (the cloned actor stays as cloned)",
        "--timesteps 400000 --hyperparams bc_episodes=1000 bc_epochs=10 bc_dagger_rounds=3 "
        "bc_critic_steps=50000 'env_kwargs={progress_reward_factor: 1.0, progress_discount: 1.0}'",
        "runs/ppo18/dagger3_critic",
    ),
    "progress γ 1, DAgger × 3, critic warm-up, expert safety 0.3": (
        "the same with the ORCA expert's safety space 0.3 m for the demonstrations and the DAgger labels "
        "(0.15 m above; results/bc_teacher.md)",
        "--timesteps 400000 --hyperparams bc_episodes=1000 bc_epochs=10 bc_dagger_rounds=3 "
        "bc_critic_steps=50000 bc_safety_space=0.3 'env_kwargs={progress_reward_factor: 1.0, progress_discount: 1.0}'",
        "runs/ppo18/dagger3_critic_s03",
    ),
    "progress γ 1, DAgger × 3, critic warm-up, progress w 0.25": (
        "the chosen recipe with the progress term a quarter as large (w = 0.25: a collision forfeits "
        "more, relative to the progress a faster robot earns)",
        "--timesteps 400000 --hyperparams bc_episodes=1000 bc_epochs=10 bc_dagger_rounds=3 "
        "bc_critic_steps=50000 'env_kwargs={progress_reward_factor: 0.25, progress_discount: 1.0}'",
        "runs/ppo19/progress025",
    ),
    "progress γ 1, DAgger × 3, critic warm-up, terminal × 4": (
        "the chosen recipe with the success and collision rewards × 4",
        "--timesteps 400000 --hyperparams bc_episodes=1000 bc_epochs=10 bc_dagger_rounds=3 "
        "bc_critic_steps=50000 'env_kwargs={progress_reward_factor: 1.0, progress_discount: 1.0, "
        "terminal_reward_scale: 4.0}'",
        "runs/ppo19/terminal4",
    ),
    "progress γ 1, DAgger × 3, critic warm-up, no entropy bonus": (
        "the chosen recipe with ent_coef 0 (the cloned policy is not pushed towards uniform moves)",
        "--timesteps 400000 --hyperparams bc_episodes=1000 bc_epochs=10 bc_dagger_rounds=3 "
        "bc_critic_steps=50000 ent_coef=0.0 'env_kwargs={progress_reward_factor: 1.0, progress_discount: 1.0}'",
        "runs/ppo19/ent0",
    ),
}


def command(name: str) -> str:
    _, extra, out = CANDIDATES[name]
    return f"{BASE} --out {out} {extra}"


def _planned_steps(out: str) -> int:
    """The run's ``n_timesteps`` (a run stopped by its patience at its last step just finished)."""
    path = os.path.join(out, "hyperparameters.json")
    return json.load(open(path)).get("n_timesteps", 0) if os.path.exists(path) else 0


def curve(out: str) -> list:
    path = os.path.join(out, "validation.jsonl")
    if not os.path.exists(path):
        return []
    return [json.loads(line) for line in open(path) if line.strip()]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--train", action="store_true", help="run (or resume) every candidate first")
    parser.add_argument("--report", action="store_true", help="evaluate the chosen run on the 500 test cases")
    parser.add_argument(
        "--chosen",
        choices=sorted(CANDIDATES),
        help="the recipe to report (default: the candidate whose best val point scores highest)",
    )
    parser.add_argument("--results", default="results")
    parser.add_argument(
        "--only", nargs="+", choices=sorted(CANDIDATES), metavar="NAME", help="with --train: run these candidates only"
    )
    args = parser.parse_args(argv)
    from sb3_crowd.callbacks import selection_score

    if args.train:
        for name in args.only or CANDIDATES:
            subprocess.run(shlex.split(command(name)), check=True)
    # a candidate whose run directory is gone keeps its row of the report it was run for
    earlier_path = os.path.join(args.results, "ppo_recipe.json")
    earlier = json.load(open(earlier_path)) if os.path.exists(earlier_path) else {}
    rows = {}
    for name, (what, _, out) in CANDIDATES.items():
        if not os.path.isdir(out) and name in earlier.get("candidates", {}):
            rows[name] = dict(earlier["candidates"][name], kept_from_earlier_report=True)
            continue
        points = curve(out)
        summary_path = os.path.join(out, "summary.json")
        finished = os.path.exists(summary_path)
        summary = json.load(open(summary_path)) if finished else {}
        best = max(points, key=selection_score) if points else None
        rows[name] = dict(
            what=what,
            command=command(name),
            finished=finished,
            stopped_early=bool(summary.get("stopped_early")) and summary.get("timesteps", 0) < _planned_steps(out),
            last_step=points[-1]["timesteps"] if points else 0,
            wall_clock_s=summary.get("wall_clock_s"),
            best=best,
            curve=[
                {k: p[k] for k in ("timesteps", "wall_clock", "success_rate", "collision_rate", "nav_time", "reward")}
                for p in points
            ],
        )
    if args.chosen is None:
        scored = {name: selection_score(r["best"]) for name, r in rows.items() if r["best"]}
        args.chosen = max(scored, key=scored.get)
    report = dict(chosen=args.chosen, candidates=rows, test=None)
    if args.report and rows[args.chosen].get("kept_from_earlier_report"):
        report["test"] = earlier.get("test")  # its model is gone with its run directory
    elif args.report:
        from sb3_crowd.evaluation import RESULT_KEYS, evaluate
        from sb3_crowd.models import load_model

        out = CANDIDATES[args.chosen][2]
        metrics = evaluate(
            load_model(os.path.join(out, "model.zip")), "CrowdNav/CircleCrossing-v0", 500, progress=False
        )
        report["test"] = dict(
            model=os.path.join(out, "model.zip"),
            command=f"sb3-crowd eval --model {out}/model.zip --env CrowdNav/CircleCrossing-v0",
            **{k: metrics[k] for k in RESULT_KEYS},
        )
    os.makedirs(args.results, exist_ok=True)
    with open(os.path.join(args.results, "ppo_recipe.json"), "w") as f:
        json.dump(report, f, indent=1)
    with open(os.path.join(args.results, "ppo_recipe.md"), "w") as f:
        f.write(markdown(report))
    print(markdown(report))
    return 0


def _stopped_behind(rows: dict, chosen: str) -> str:
    """Whether each candidate stopped early was behind the chosen one on val (selection score) at
    its last validation, compared with the chosen run's validation at the same env steps."""
    from sb3_crowd.callbacks import selection_score

    ref = rows[chosen]["curve"]
    parts = []
    for name, r in rows.items():
        if r["finished"] or not r["curve"] or name == chosen:
            continue
        last = r["curve"][-1]
        same = next((p for p in ref if p["timesteps"] >= last["timesteps"]), ref[-1] if ref else None)
        behind = same is not None and selection_score(last) < selection_score(same)
        parts.append(f"{name} ({'behind' if behind else 'not behind'} at {last['timesteps']:,} steps)")
    if not parts:
        return ""
    return (
        "Stopped early, each by its score at its last validation against the chosen run's at the same env "
        "steps (its last, for a run longer than it): " + "; ".join(parts) + "."
    )


def fmt(point) -> str:
    if point is None:
        return "–"
    t = "n/a" if point["nav_time"] is None else f"{point['nav_time']:.2f}"
    return f"{point['success_rate']:.3f} / {point['collision_rate']:.3f} / {t} / {point['reward']:.3f}"


def markdown(report: dict) -> str:
    rows = report["candidates"]
    lines = [
        "# The PPO+SARL recipe, chosen on the val split",
        "",
        "Command: `python benchmarks/ppo_recipe.py --report` (reads the candidates' run directories; "
        "`--train` runs them first). Every candidate is one run, seed 0, of the command in its row; "
        "all were run beside other training jobs on the 2 cores, so their seconds are long. The choice "
        "reads the validation curves only (200 val cases; success / collision / time (s) / paper "
        "reward, the best point by the selection score, success + reward). Runs made since early stopping "
        "became `sb3-crowd train`'s default stop after 4 validations without a better model (their row says so).",
        "",
        "| candidate | what changes | val after cloning (0 steps) | best val point (env steps) | its val metrics "
        "| its score | val at 200k steps | run |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, r in rows.items():
        at_200k = next((p for p in r["curve"] if p["timesteps"] >= 200_000), None)
        cloned = r["curve"][0] if r["curve"] and r["curve"][0]["timesteps"] == 0 else None
        state = "finished" if r["finished"] else f"stopped at {r['last_step']:,} steps"
        if r.get("stopped_early"):
            state = f"stopped by its patience at {r['last_step']:,} steps"
        if r.get("kept_from_earlier_report"):
            state += " (an earlier session's run)"
        best_step = f"{r['best']['timesteps']:,}" if r["best"] else "–"
        score = f"{r['best']['success_rate'] + r['best']['reward']:.3f}" if r["best"] else "–"
        lines.append(
            f"| {name} | {r['what']} | {fmt(cloned)} | {best_step} | {fmt(r['best'])} | {score} | {fmt(at_200k)} "
            f"| {state} |"
        )
    lines += ["", "Commands:", ""]
    lines += [f"- {name}: `{r['command']}`" for name, r in rows.items()]
    lines += [
        "",
        f"Chosen: **{report['chosen']}** (zoo_configs/ppo.yml), the highest score of a best val point. "
        + _stopped_behind(rows, report["chosen"]),
    ]
    test = report.get("test")
    if test:
        t = "n/a" if test["nav_time"] is None else f"{test['nav_time']:.2f}"
        lines += [
            "",
            f"Its selected model on the 500 test cases (reporting only; `{test['command']}`): success "
            f"{test['success_rate']:.3f}, collision {test['collision_rate']:.3f}, time {t} s, paper reward "
            f"{test['reward']:.3f}.",
        ]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
