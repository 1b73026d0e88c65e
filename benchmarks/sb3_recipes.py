"""How the recipes of SB3's own algorithms with SARL (zoo_configs/ppo.yml, a2c.yml, dqn.yml,
sac.yml) are chosen: candidate runs compared on the val split.

Each candidate is one `sb3-crowd train --algo ALGO` command (seed 0, 200 val cases, one torch
thread); the choice is made on their validation curves (val cases 0-199) only. The test cases
then report the chosen recipe's run, once (``--report``).

    python benchmarks/sb3_recipes.py --algo ppo --train     # run (or resume) every PPO candidate
    python benchmarks/sb3_recipes.py --algo ppo --report    # + the chosen run on the 500 test cases

Without ``--train`` the script reads the run directories it finds and says which candidates were
stopped early (a killed run shows its curve up to where it was stopped). Writes
``results/<algo>_recipe.{md,json}``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shlex
import subprocess
import sys

ROOT = "runs/ppo15"
ALGOS = ("ppo", "a2c", "dqn", "sac")
LABELS = {"ppo": "PPO", "a2c": "A2C", "dqn": "DQN", "sac": "SAC"}
BASE = (
    "sb3-crowd train --algo {algo} --policy sarl --env CrowdNav/CircleCrossing-v0 --threads 1 --val-cases 200 "
    "--no-progress"
)
#: what PPO's recipe learned (zoo_configs/ppo.yml), for the other algorithms' first candidates:
#: ORCA cloning with three rounds of DAgger, and the progress term with gamma 1
CLONING = "bc_episodes=1000 bc_epochs=10 bc_dagger_rounds=3"
PROGRESS = "progress_reward_factor: 1.0, progress_discount: 1.0"
#: algo -> candidate name -> (what changes, extra arguments, run directory)
PPO_CANDIDATES = {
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
    "progress γ 1, DAgger × 3, critic warm-up, no entropy bonus, lr 1e-4": (
        "the chosen recipe with the learning rate 1e-4 (was 3e-4), decaying linearly: smaller steps away "
        "from the cloned policy",
        "--timesteps 400000 --hyperparams bc_episodes=1000 bc_epochs=10 bc_dagger_rounds=3 "
        "bc_critic_steps=50000 ent_coef=0.0 learning_rate=lin_1e-4 "
        "'env_kwargs={progress_reward_factor: 1.0, progress_discount: 1.0}'",
        "runs/ppo20/lr1e4",
    ),
    "progress γ 1, DAgger × 3, critic warm-up, no entropy bonus, 16 envs": (
        "the chosen recipe with 16 envs (was 8): 4,096 steps per update, a less noisy gradient",
        "--timesteps 400000 --hyperparams bc_episodes=1000 bc_epochs=10 bc_dagger_rounds=3 "
        "bc_critic_steps=50000 ent_coef=0.0 n_envs=16 "
        "'env_kwargs={progress_reward_factor: 1.0, progress_discount: 1.0}'",
        "runs/ppo20/envs16",
    ),
    "progress γ 1, DAgger × 3, critic warm-up, no entropy bonus, policy average": (
        "the chosen recipe, validated and shipped as a Polyak average of the policy, τ = 0.1 per update "
        "(`averaging_tau`: about the last 10 updates, 20k env steps), as DVL averages its V",
        "--timesteps 400000 --hyperparams bc_episodes=1000 bc_epochs=10 bc_dagger_rounds=3 "
        "bc_critic_steps=50000 ent_coef=0.0 averaging_tau=0.1 "
        "'env_kwargs={progress_reward_factor: 1.0, progress_discount: 1.0}'",
        "runs/ppo20/avg01",
    ),
    "progress γ 1, DAgger × 3, critic warm-up, no entropy bonus, policy average, next states": (
        "the chosen recipe with each human's next state in its entity (`SARLExtractor(with_next=True)`: "
        "what DVL's lookahead sees), cloned and trained as the chosen one: its collisions are the misses",
        "--timesteps 400000 --hyperparams 'policy_kwargs=dict(features_extractor_class=SARLExtractor, "
        "features_extractor_kwargs=dict(with_next=True), net_arch=dict(pi=[150, 100], vf=[150, 100]))'",
        "runs/ppo26/avg01_next",
    ),
    "progress γ 1, DAgger × 3, critic warm-up, no entropy bonus, policy average, terminal × 4": (
        "the chosen recipe with the success and collision rewards × 4 (+4 and -1): the progress term pays up "
        "to ~8 over an episode, so a collision cost the robot little against the progress it earns rushing",
        "--timesteps 400000 --hyperparams "
        "'env_kwargs={progress_reward_factor: 1.0, progress_discount: 1.0, terminal_reward_scale: 4.0}'",
        "runs/ppo26/avg01_terminal4",
    ),
    "progress γ 1, DAgger × 3, critic warm-up, no entropy bonus, policy average, 1.2M steps": (
        "the chosen recipe over 1.2M env steps (the learning rate decays over 1.2M): in the equal-budget "
        "benchmark's 1200 s PPO run (1.37M steps) the val success kept rising past 400k",
        "--timesteps 1200000",
        "runs/ppo26/avg01_1200k",
    ),
    "progress γ 1, DAgger × 3, critic warm-up, no entropy bonus, policy average, 1.2M steps, terminal × 4": (
        "the 1.2M-step recipe with the success and collision rewards × 4: over 400k steps × 4 cut the val "
        "collisions to 0.010 but left the robot slow (10.85 s); over 1.2M the robot kept getting faster "
        "(10.3 s to 9.6 s on val) while its collisions stayed at about 0.025",
        "--timesteps 1200000 --hyperparams "
        "'env_kwargs={progress_reward_factor: 1.0, progress_discount: 1.0, terminal_reward_scale: 4.0}'",
        "runs/ppo27/avg01_1200k_terminal4",
    ),
}

A2C_CANDIDATES = {
    "a2c.yml": (
        "zoo_configs/a2c.yml as it was: no cloning, the paper's reward, 200k env steps",
        "--timesteps 200000 --hyperparams bc_episodes=0 bc_critic_steps=0 ent_coef=0.01 'env_kwargs={progress_reward_factor: 0.0}'",
        "runs/a2c20/plain",
    ),
    "PPO's cloning and reward": (
        "PPO's recipe around A2C's own update: ORCA cloning with 3 DAgger rounds, 50k env steps of "
        "critic warm-up, no entropy bonus, the progress term (γ 1), 400k env steps",
        f"--timesteps 400000 --hyperparams {CLONING} bc_critic_steps=50000 ent_coef=0.0 'env_kwargs={{{PROGRESS}}}'",
        "runs/a2c20/ppo_like",
    ),
}

DQN_CANDIDATES = {
    "dqn.yml": (
        "zoo_configs/dqn.yml as it was: no cloning, the paper's reward, ε from 1.0, 200k env steps",
        "--timesteps 200000 --hyperparams bc_episodes=0 exploration_initial_eps=1.0 'env_kwargs={progress_reward_factor: 0.0}'",
        "runs/dqn20/plain",
    ),
    "cloning, progress, ε 0.05": (
        "ORCA cloning with 3 DAgger rounds into the Q network (the demonstrated move the argmax), "
        "the progress term (γ 1), ε fixed at 0.05 (a cloned policy needs no random start), 400k env steps",
        f"--timesteps 400000 --hyperparams {CLONING} exploration_initial_eps=0.05 exploration_final_eps=0.05 "
        f"'env_kwargs={{{PROGRESS}}}'",
        "runs/dqn20/cloned",
    ),
    "Q-value cloning, progress, ε 0.05": (
        "the same with Q-values cloned, not logits: the cross-entropy of Q / 0.05 and Q at ORCA's move "
        "regressed to its return (bc_q_temperature; the logits' run lost its cloned policy by 50k steps)",
        f"--timesteps 400000 --hyperparams {CLONING} bc_q_temperature=0.05 exploration_initial_eps=0.05 "
        f"exploration_final_eps=0.05 'env_kwargs={{{PROGRESS}}}'",
        "runs/dqn20/q_values",
    ),
    "Q-value cloning, progress, ε 0.05, 1M steps, no early stop": (
        "the same over 1M env steps without early stopping: the equal-budget benchmark's 20-minute DQN run "
        "(936k env steps, no patience) climbed on val from 0.69 at 131k to 0.97-0.98, through swings "
        "(0.87-0.98) at which patience 4 stops",
        f"--patience 0 --timesteps 1000000 --hyperparams {CLONING} bc_q_temperature=0.05 "
        f"exploration_initial_eps=0.05 exploration_final_eps=0.05 'env_kwargs={{{PROGRESS}}}'",
        "runs/dqn27/q_values_1m",
    ),
}

SAC_CANDIDATES = {
    "sac.yml": (
        "zoo_configs/sac.yml as it is: velocity actions, no cloning, the paper's reward",
        "--timesteps 200000",
        "runs/sac20/plain",
    ),
    "cloning, progress": (
        "ORCA's velocities cloned into the actor with 3 DAgger rounds, the progress term (γ 1), 400k env steps",
        f"--timesteps 400000 --hyperparams {CLONING} 'env_kwargs={{action_type: velocity, {PROGRESS}}}'",
        "runs/sac20/cloned",
    ),
    "cloning, critic warm-up, progress": (
        "the same with the critic warm-up: only the Q-networks learn for the first 50k env steps",
        f"--timesteps 400000 --hyperparams {CLONING} bc_critic_steps=50000 "
        f"'env_kwargs={{action_type: velocity, {PROGRESS}}}'",
        "runs/sac20/warm_up",
    ),
    "cloning, critic warm-up, progress, entropy 0.01": (
        "the same with SAC's entropy coefficient starting at 0.01, not 1.0 (still learned): the warm-up's run "
        "lost its cloned actor in the first 25k env steps after the warm-up (0.960 to 0.000 val success)",
        f"--timesteps 400000 --hyperparams {CLONING} bc_critic_steps=50000 ent_coef=auto_0.01 "
        f"'env_kwargs={{action_type: velocity, {PROGRESS}}}'",
        "runs/sac20/entropy001",
    ),
}

#: the candidate each zoo_configs/<algo>.yml holds today (what the report compares its choice with)
IN_ZOO_CONFIG = {
    "ppo": "progress γ 1, DAgger × 3, critic warm-up, no entropy bonus, policy average, 1.2M steps",
    "a2c": "PPO's cloning and reward",
    "dqn": "Q-value cloning, progress, ε 0.05, 1M steps, no early stop",
    "sac": "cloning, critic warm-up, progress, entropy 0.01",
}

CANDIDATES = {"ppo": PPO_CANDIDATES, "a2c": A2C_CANDIDATES, "dqn": DQN_CANDIDATES, "sac": SAC_CANDIDATES}


def command(algo: str, name: str) -> str:
    _, extra, out = CANDIDATES[algo][name]
    return f"{BASE.format(algo=algo)} --out {out} {extra}"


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
    parser.add_argument("--algo", choices=ALGOS, default="ppo", help="whose recipe (default: ppo)")
    parser.add_argument("--train", action="store_true", help="run (or resume) every candidate first")
    parser.add_argument("--report", action="store_true", help="evaluate the chosen run on the 500 test cases")
    parser.add_argument(
        "--chosen",
        metavar="NAME",
        help="the recipe to report (default: the candidate whose best val point scores highest)",
    )
    parser.add_argument("--results", default="results")
    parser.add_argument("--only", nargs="+", metavar="NAME", help="with --train: run these candidates only")
    args = parser.parse_args(argv)
    candidates = CANDIDATES[args.algo]
    for name in (args.only or []) + ([args.chosen] if args.chosen else []):
        if name not in candidates:
            parser.error(f"no {args.algo} candidate {name!r}; the candidates: {', '.join(map(repr, candidates))}")
    from sb3_crowd.callbacks import selection_score

    if args.train:
        for name in args.only or candidates:
            subprocess.run(shlex.split(command(args.algo, name)), check=True)
    # a candidate whose run directory is gone keeps its row of the report it was run for
    stem = f"{args.algo}_recipe"
    earlier_path = os.path.join(args.results, f"{stem}.json")
    earlier = json.load(open(earlier_path)) if os.path.exists(earlier_path) else {}
    rows = {}
    for name, (what, _, out) in candidates.items():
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
            command=command(args.algo, name),
            started=os.path.isdir(out),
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
        if not scored:
            print(f"no {args.algo} candidate has a validation point yet (run them with --train)", file=sys.stderr)
            return 1
        args.chosen = max(scored, key=scored.get)
    # the test results of recipes chosen before this one stay in the report, with their names
    earlier_tests = list(earlier.get("earlier_tests", []))
    model_path = os.path.join(candidates[args.chosen][2], "model.zip")
    rerun = earlier.get("chosen") == args.chosen and not _tested_model_is(earlier.get("test"), model_path)
    if earlier.get("test") and (earlier.get("chosen") != args.chosen or rerun):
        earlier_tests.append(dict(earlier["test"], chosen=earlier["chosen"], **({"rerun": True} if rerun else {})))
    report = dict(algo=args.algo, chosen=args.chosen, candidates=rows, test=None, earlier_tests=earlier_tests)
    if not args.report and earlier.get("chosen") == args.chosen and not rerun:
        report["test"] = earlier.get("test")  # the same choice: its test result stands
    elif args.report and rows[args.chosen].get("kept_from_earlier_report"):
        # its model is gone with its run directory: only a test result of that same choice stands
        report["test"] = earlier.get("test") if earlier.get("chosen") == args.chosen else None
    elif args.report:
        from sb3_crowd.evaluation import RESULT_KEYS, evaluate
        from sb3_crowd.models import load_model, model_env_kwargs

        out = candidates[args.chosen][2]
        model = load_model(os.path.join(out, "model.zip"))
        metrics = evaluate(model, "CrowdNav/CircleCrossing-v0", 500, progress=False, **model_env_kwargs(model))
        report["test"] = dict(
            model=os.path.join(out, "model.zip"),
            model_sha256=file_sha256(os.path.join(out, "model.zip")),
            command=f"sb3-crowd eval --model {out}/model.zip --env CrowdNav/CircleCrossing-v0",
            **{k: metrics[k] for k in RESULT_KEYS},
        )
    os.makedirs(args.results, exist_ok=True)
    with open(os.path.join(args.results, f"{stem}.json"), "w") as f:
        json.dump(report, f, indent=1)
    with open(os.path.join(args.results, f"{stem}.md"), "w") as f:
        f.write(markdown(report))
    print(markdown(report))
    return 0


def file_sha256(path: str) -> str:
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def _tested_model_is(test: dict, model_path: str) -> bool:
    """Whether the test result ``test`` is of the model file at ``model_path`` as it is now: a
    candidate run again into its directory replaces the model an earlier report tested. A result
    recorded without the file's hash is taken to be of it."""
    if not test or "model_sha256" not in test:
        return True
    return os.path.exists(model_path) and file_sha256(model_path) == test["model_sha256"]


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


def _test_result(test: dict) -> str:
    t = "n/a" if test["nav_time"] is None else f"{test['nav_time']:.2f}"
    return (
        f"`{test['command']}`): success {test['success_rate']:.3f}, collision {test['collision_rate']:.3f}, "
        f"time {t} s, paper reward {test['reward']:.3f}."
    )


def markdown(report: dict) -> str:
    rows = report["candidates"]
    algo = report.get("algo", "ppo")
    lines = [
        f"# The {LABELS[algo]}+SARL recipe, chosen on the val split",
        "",
        f"Command: `python benchmarks/sb3_recipes.py --algo {algo} --report` (reads the candidates' run directories; "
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
        if not r["curve"] and not r["finished"]:
            state = "not run yet" if not r.get("started", True) else "started, no validation yet"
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
    lines += ["", "Val success at each validation (env steps):", ""]
    lines += [
        f"- {name}: " + ", ".join(f"{p['success_rate']:.3f} ({p['timesteps']:,})" for p in r["curve"])
        for name, r in rows.items()
        if r["curve"]
    ]
    lines += ["", "Commands:", ""]
    lines += [f"- {name}: `{r['command']}`" for name, r in rows.items()]
    lines += [
        "",
        f"Chosen: **{report['chosen']}**, the highest score of a best val point. "
        + _stopped_behind(rows, report["chosen"]),
    ]
    held = IN_ZOO_CONFIG[algo]
    if held == report["chosen"]:
        lines += ["", f"zoo_configs/{algo}.yml is this recipe."]
    else:
        lines += ["", f"zoo_configs/{algo}.yml still holds **{held}**, not the chosen candidate."]
    test = report.get("test")
    if test:
        lines += ["", f"Its selected model on the 500 test cases (reporting only; {_test_result(test)}"]
    for old in report.get("earlier_tests", []):
        when = (
            "an earlier run of the same candidate, whose model file this run replaced"
            if old.get("rerun")
            else "an earlier round of candidates"
        )
        lines += [
            "",
            f"Chosen before ({when}): **{old['chosen']}**; its model on the 500 test cases ({_test_result(old)}",
        ]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
