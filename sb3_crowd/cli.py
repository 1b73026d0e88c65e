"""The ``sb3-crowd`` command line.

    sb3-crowd train --algo dvl --policy sarl --env CrowdNav/CircleCrossing-v0 --out runs/sarl
    sb3-crowd eval --model runs/sarl/model.zip --env CrowdNav/CircleCrossing-v0 --episodes 500
    sb3-crowd eval --model orca [--safety-space 0.1] --env CrowdNav/CircleCrossing-v0 \\
        --episodes 500 --json out.json
    sb3-crowd report --model sarl-invisible --model orca --env CrowdNav/CircleCrossing-v0 --out report
    sb3-crowd reproduce --setting both --use-shipped --out results
    sb3-crowd export --model sarl-invisible --out policy.onnx
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any, List, Optional

from sb3_crowd.paper import TEST_EPISODES

#: Model names that mean a built-in baseline rather than a model file.
BASELINES = ("orca",)
MODEL_HELP = (
    "a saved model: a path (it contains a separator or ends in .zip: ./sarl.zip, runs/sarl/model.zip), "
    "the name of a shipped model (e.g. sarl-invisible: a bare name only ever means a shipped model, "
    "never a file in the working directory), or 'orca' for the ORCA baseline"
)
TRUST_HELP = (
    "unpickle the model file(s) in full, as Stable-Baselines3 does (a file can run code that way: only "
    "for files you trust); by default a file may only name the classes of sb3_crowd.models.safe_globals()"
)

HUMAN_MODEL_HELP = (
    "the model that moves the humans (default: the env's, ORCA): orca, social_force, or one registered "
    "with crowd_sim.humans.register_human_model"
)


def _method_names() -> str:
    from sb3_crowd.methods import methods

    return ", ".join(methods())


def _add_eval(sub) -> None:
    p = sub.add_parser("eval", help="evaluate a policy on the reference test cases (paper protocol)")
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--model", help=MODEL_HELP)
    who.add_argument("--policy", choices=["orca"], help=argparse.SUPPRESS)  # deprecated: --model orca
    p.add_argument("--env", default="CrowdNav/CircleCrossing-v0", help="registered env id")
    p.add_argument("--episodes", type=int, default=TEST_EPISODES, help="number of reference cases")
    p.add_argument("--split", default="test", choices=["test", "val", "train"])
    p.add_argument("--first-case", type=int, default=0)
    p.add_argument(
        "--safety-space",
        type=float,
        default=0.0,
        help="ORCA robot: extra virtual radius in m (the paper's visible row uses 0.1)",
    )
    p.add_argument(
        "--lookahead",
        choices=["true", "linear"],
        default=None,
        help="what humans_next holds (learned policies): true next states or linear",
    )
    p.add_argument("--human-num", type=int, default=None, help="number of humans (default: the env's)")
    p.add_argument("--human-model", default=None, help=HUMAN_MODEL_HELP)
    p.add_argument(
        "--planning-discomfort",
        type=float,
        default=None,
        metavar="FACTOR",
        help="value policies: plan with this discomfort penalty factor instead of the model's own "
        "(docs/training.md 'Planning with a discomfort penalty'); the reported reward stays the env's",
    )
    p.add_argument(
        "--shield",
        action="store_true",
        help="PPO, A2C, DQN models: never take an action whose next step collides, by what the robot "
        "observes (sb3_crowd.shield; docs/training.md 'A collision shield for model-free policies')",
    )
    p.add_argument("--json", dest="json_path", help="write the result row as JSON here")
    p.add_argument("--records", help="write every metric and per-episode records as JSON here")
    p.add_argument(
        "--episodes-out",
        metavar="FILE",
        help="write one row per episode (case, event, every metric) as .csv or .parquet (needs pyarrow)",
    )
    p.add_argument("--trust-model-file", action="store_true", help=TRUST_HELP)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd_eval)


def _baseline(args: argparse.Namespace) -> Optional[str]:
    """The baseline asked for: ``--model orca`` (or the deprecated ``--policy orca``), else ``None``."""
    if getattr(args, "policy", None) is not None:
        if args.policy not in BASELINES:
            return args.policy  # refused later with the list of baselines
        print(
            f"sb3-crowd {args.command}: warning: --policy {args.policy} is deprecated here, use --model {args.policy}",
            file=sys.stderr,
        )
        return args.policy
    return args.model if args.model in BASELINES else None


def _env_overrides(args: argparse.Namespace) -> dict:
    """Env config changes asked for on the command line (``--human-num``, ``--human-model``,
    ``--lookahead``)."""
    overrides = {}
    if args.human_num is not None:
        overrides["human_num"] = args.human_num
    if args.human_model is not None:
        overrides["human_model"] = args.human_model
    if args.lookahead is not None:
        overrides["lookahead"] = args.lookahead
    return overrides


def _cmd_eval(args: argparse.Namespace) -> int:
    from sb3_crowd.evaluation import TABLE_HEADER, evaluate, format_row, write_json

    if args.episodes_out:
        from sb3_crowd.evaluation import EpisodesDependencyError, check_episodes_path

        try:
            check_episodes_path(args.episodes_out)  # before the evaluation runs
        except EpisodesDependencyError as exc:
            print(f"sb3-crowd eval: error: {exc}", file=sys.stderr)
            return 2
    overrides = _env_overrides(args)
    if _baseline(args) == "orca":
        from sb3_crowd.baselines import ORCAPolicy

        if args.planning_discomfort is not None:
            print("sb3-crowd eval: error: --planning-discomfort needs a value policy (DVL), not ORCA", file=sys.stderr)
            return 2
        if args.shield:
            print(
                "sb3-crowd eval: error: --shield needs a discrete-action PPO, A2C or DQN model, not ORCA",
                file=sys.stderr,
            )
            return 2
        policy = ORCAPolicy(safety_space=args.safety_space)
        overrides["action_type"] = "velocity"
        name = "ORCA" + (f" (safety {args.safety_space:g} m)" if args.safety_space else "")
    else:
        from sb3_crowd.evaluation import env_config
        from sb3_crowd.models import check_model_env, load_model, model_env_kwargs

        policy = load_model(args.model, trusted=args.trust_model_file)
        name = args.model
        if args.planning_discomfort is not None:
            setter = getattr(getattr(policy, "policy", None), "set_planning_discomfort_factor", None)
            if setter is None:
                print(
                    f"sb3-crowd eval: error: --planning-discomfort needs a value policy (DVL), "
                    f"got {type(policy).__name__}",
                    file=sys.stderr,
                )
                return 2
            try:
                setter(args.planning_discomfort)
            except ValueError as exc:
                print(f"sb3-crowd eval: error: --planning-discomfort: {exc}", file=sys.stderr)
                return 2
            name += f" (planning discomfort {args.planning_discomfort:g})"
        overrides = {**model_env_kwargs(policy), **overrides}  # SAC: velocity actions
        config = env_config(args.env, **overrides)
        check_model_env(policy, config, name=name)
        if args.shield:
            from sb3_crowd.shield import Shielded

            try:
                policy = Shielded(policy, config)
            except (TypeError, ValueError) as exc:
                print(f"sb3-crowd eval: error: --shield: {exc}", file=sys.stderr)
                return 2
            name += " (shielded)"
    metrics = evaluate(
        policy,
        args.env,
        args.episodes,
        split=args.split,
        first_case=args.first_case,
        progress=not args.no_progress,
        **overrides,
    )
    print(f"{args.env}: {args.episodes} {args.split} cases")
    print(TABLE_HEADER)
    print(format_row(name, metrics))
    from sb3_crowd.evaluation import format_intervals

    print(format_intervals(metrics))
    if args.json_path:
        write_json(metrics, args.json_path)
    if args.records:
        write_json(metrics, args.records, full=True)
    if args.episodes_out:
        from sb3_crowd.evaluation import write_episodes

        write_episodes(metrics, args.episodes_out)
        print(f"wrote {args.episodes_out} ({metrics['episodes']} episodes)")
    return 0


def _add_report(sub) -> None:
    p = sub.add_parser(
        "report",
        help="an HTML report comparing policies: metrics with intervals, distributions, outcomes, worst cases",
        description="Evaluate each --model on the same reference cases and write DIR/index.html (one "
        "self-contained page) with its PNGs: every metric with its 95% interval, each metric's "
        "distribution per model, the outcome of every case, the worst cases' trajectories and one "
        "animation. --model orca is the ORCA baseline; LABEL=SPEC names a model.",
    )
    p.add_argument("--model", action="append", required=True, metavar="SPEC", help=MODEL_HELP + "; repeat it")
    p.add_argument("--env", default="CrowdNav/CircleCrossing-v0", help="registered env id")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (index.html and its images)")
    p.add_argument("--episodes", type=int, default=TEST_EPISODES, help="number of reference cases")
    p.add_argument("--split", default="test", choices=["test", "val", "train"])
    p.add_argument("--first-case", type=int, default=0)
    p.add_argument("--worst", type=int, default=3, help="worst cases drawn per model (default 3)")
    p.add_argument("--no-animation", action="store_true", help="skip the animation of the worst case")
    p.add_argument("--safety-space", type=float, default=0.0, help="ORCA robot: extra virtual radius in m")
    p.add_argument(
        "--lookahead",
        choices=["true", "linear"],
        default=None,
        help="what humans_next holds (learned policies): true next states or linear",
    )
    p.add_argument("--human-num", type=int, default=None, help="number of humans (default: the env's)")
    p.add_argument("--human-model", default=None, help=HUMAN_MODEL_HELP)
    p.add_argument("--trust-model-file", action="store_true", help=TRUST_HELP)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd_report)


def _cmd_report(args: argparse.Namespace) -> int:
    from sb3_crowd.models import trusting

    with trusting(args.trust_model_file):
        return _report(args)


def _report(args: argparse.Namespace) -> int:
    from sb3_crowd.report import make_report

    argv = ["report"]
    for m in args.model:
        argv += ["--model", m]
    argv += ["--env", args.env, "--out", args.out]
    if args.episodes != TEST_EPISODES:
        argv += ["--episodes", str(args.episodes)]
    result = make_report(
        args.model,
        args.env,
        args.out,
        args.episodes,
        split=args.split,
        first_case=args.first_case,
        worst=args.worst,
        animation=not args.no_animation,
        safety_space=args.safety_space,
        progress=not args.no_progress,
        command="sb3-crowd " + " ".join(argv),
        **_env_overrides(args),
    )
    from sb3_crowd.evaluation import TABLE_HEADER, format_intervals, format_row

    print(TABLE_HEADER)
    for run in result["runs"]:
        print(format_row(run.label, run.metrics))
    for run in result["runs"]:
        print(f"{run.label}: {format_intervals({**run.metrics, **run.intervals})}")
    print(f"wrote {result['page']} ({len(result['images'])} images)")
    return 0


def _add_train(sub) -> None:
    p = sub.add_parser(
        "train", help="train a policy (imitation + deep V-learning, or SB3's PPO, A2C, DQN, SAC), resumable"
    )
    p.add_argument(
        "--algo",
        default="dvl",
        choices=["dvl", "ppo", "a2c", "dqn", "sac"],
        help="dvl (the paper's deep V-learning), or an SB3 algorithm with the method's features extractor "
        "(zoo_configs/<algo>.yml; behaviour cloning of ORCA first with --hyperparams bc_episodes=N)",
    )
    p.add_argument(
        "--policy",
        default=None,
        help=f"the method (sb3_crowd.methods: a DVL value policy, or the features extractor of --algo ppo, "
        f"...): {_method_names()}; default: the one whose policy (or extractor) the config's entry names, "
        "sarl if it names none",
    )
    p.add_argument("--env", default="CrowdNav/CircleCrossing-v0", help="registered env id")
    p.add_argument("--out", required=True, help="run directory: model.zip, logs, checkpoints")
    p.add_argument(
        "--config",
        default=None,
        help="hyperparameter YAML (rl-zoo3 format); default zoo_configs/<algo>.yml; "
        "'paper' means zoo_configs/<algo>_paper.yml",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--timesteps", type=float, default=None, help="override n_timesteps (env steps)")
    p.add_argument("--n-envs", type=int, default=None, help="override n_envs (batched worlds)")
    p.add_argument("--human-model", default=None, help=HUMAN_MODEL_HELP + "; the run trains on it")
    p.add_argument(
        "--hyperparams",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="override hyperparameters, e.g. il_episodes=500 batch_size=128",
    )
    p.add_argument(
        "--val-freq",
        type=float,
        default=None,
        help="validate every N env steps (default: n_timesteps / the recipe entry's validations, else 16); "
        "0 or negative: no periodic "
        "validation, one at the end of training (model.zip is then the final model)",
    )
    p.add_argument(
        "--val-cases",
        type=int,
        default=None,
        help="validation cases for model selection (default: the recipe entry's val_cases, else 500)",
    )
    p.add_argument(
        "--patience",
        type=int,
        default=None,
        help="stop after N validations in a row without a better model (default: the recipe entry's "
        "patience, else sb3_crowd.training.DEFAULT_PATIENCE, 4); 0: train all n_timesteps",
    )
    p.add_argument(
        "--confirm",
        type=int,
        default=None,
        help="when the run ends, re-validate its best K models on --val-cases more val cases and keep the "
        "best on all of them (default: sb3_crowd.training.DEFAULT_CONFIRM); 0: off",
    )
    p.add_argument(
        "--init-from",
        default=None,
        metavar="MODEL",
        help="dvl: start from MODEL's value network (a shipped model's name or a model.zip) instead of ORCA "
        "imitation, e.g. to fine-tune a shipped model on another crowd; the method must be MODEL's",
    )
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="start afresh in an --out that holds a run (deletes the run's files); without it, an --out "
        "holding a run resumes it, and only with the same settings",
    )
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--verbose", type=int, default=1)
    p.set_defaults(func=_cmd_train)


def _cmd_train(args: argparse.Namespace) -> int:
    from sb3_crowd.training import DEFAULT_CONFIRM, recipe_patience, train

    overrides = dict(_parse_kv(kv) for kv in args.hyperparams)
    if args.timesteps is not None:
        overrides["n_timesteps"] = int(args.timesteps)
    if args.n_envs is not None:
        overrides["n_envs"] = args.n_envs
    if args.human_model is not None:
        overrides["env_kwargs"] = {**(overrides.get("env_kwargs") or {}), "human_model": args.human_model}
    summary = train(
        args.algo,
        args.policy,
        args.env,
        args.out,
        config=args.config,
        seed=args.seed,
        overrides=overrides,
        val_freq=args.val_freq,
        val_cases=args.val_cases,
        threads=args.threads,
        progress_bar=not args.no_progress,
        verbose=args.verbose,
        overwrite=args.overwrite,
        patience=(
            recipe_patience(args.algo, args.policy, args.env, args.config, overrides)
            if args.patience is None
            else (args.patience or None)
        ),
        confirm=DEFAULT_CONFIRM if args.confirm is None else args.confirm,
        init_from=args.init_from,
    )
    print(json.dumps({k: v for k, v in summary.items() if k != "history"}, indent=2))
    from sb3_crowd.training import selection_report

    print("\n".join(selection_report(summary)))
    return 0


def _parse_kv(text: str):
    import yaml

    if "=" not in text:
        raise ValueError(f"hyperparameter override must be KEY=VALUE, got {text!r}")
    key, value = text.split("=", 1)
    return key.strip(), yaml.safe_load(value)


def _add_render(sub) -> None:
    p = sub.add_parser(
        "render",
        help="draw an episode: trajectory .png, .gif/.mp4 with attention, value map, side by side",
        description="Run one reference case and draw it. --out FILE.png: the paper's trajectory figure; "
        ".gif/.mp4: an animation (time, attention of each human as shade and number); "
        "--value-map STEP: Q of every move at STEP next to the attention scene (PNG); "
        "--compare SPEC ...: one panel per policy on the same case (PNG). A SPEC is 'orca', "
        "a model path or shipped name, optionally as LABEL=SPEC.",
    )
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--model", help=MODEL_HELP)
    who.add_argument("--policy", help=argparse.SUPPRESS)  # deprecated: --model orca
    who.add_argument("--compare", nargs="+", metavar="SPEC", help="several policies side by side (.png)")
    p.add_argument("--env", default="CrowdNav/CircleCrossing-v0", help="registered env id")
    p.add_argument("--case", type=int, default=0, help="reference case number")
    p.add_argument("--split", default="test", choices=["test", "val", "train"])
    p.add_argument("--out", required=True, help="output file: .png, .gif or .mp4")
    p.add_argument(
        "--value-map",
        type=int,
        default=None,
        metavar="STEP",
        help="write the value map (paper Fig. 7) of step STEP to --out (.png)",
    )
    p.add_argument(
        "--attention",
        choices=["current", "chosen", "none"],
        default="current",
        help="attention shown: of the current state (default), of the chosen move's lookahead state, or none",
    )
    p.add_argument("--safety-space", type=float, default=0.0, help="ORCA robot: extra virtual radius in m")
    p.add_argument(
        "--shield",
        action="store_true",
        help="PPO, A2C, DQN models act under the one-step collision shield (as sb3-crowd eval --shield)",
    )
    p.add_argument(
        "--lookahead",
        choices=["true", "linear"],
        default=None,
        help="what humans_next holds (learned policies): true next states or linear",
    )
    p.add_argument("--human-num", type=int, default=None, help="number of humans (default: the env's)")
    p.add_argument("--human-model", default=None, help=HUMAN_MODEL_HELP)
    p.add_argument("--every", type=float, default=1.0, help="trajectory: a disc every N seconds")
    p.add_argument(
        "--label-every",
        type=float,
        default=None,
        help="trajectory: time labels every N seconds (default 1, 2 with --compare; 0: none)",
    )
    p.add_argument("--fps", type=float, default=None, help="animation frames per second (default: real time)")
    p.add_argument("--size", type=int, default=None, help="animation frame size in px (gif 400, mp4 480)")
    p.add_argument("--trust-model-file", action="store_true", help=TRUST_HELP)
    p.set_defaults(func=_cmd_render)


def _check_render_models(args: argparse.Namespace, overrides: dict, baseline: Optional[str]) -> None:
    """Every model of ``--model``/``--compare`` against the env (``check_model_env``), before drawing."""
    from sb3_crowd.evaluation import env_config
    from sb3_crowd.models import check_model_env
    from sb3_crowd.visualize import resolve_policy

    specs = args.compare or ([] if baseline else [args.model])
    for text in specs:
        spec = resolve_policy(text)
        if spec.kind == "model":
            check_model_env(spec.policy, env_config(args.env, **{**overrides, **spec.overrides}), name=text)


def _cmd_render(args: argparse.Namespace) -> int:
    from sb3_crowd.models import trusting
    from sb3_crowd.visualize import VideoDependencyError, render_to_file

    overrides = _env_overrides(args)
    try:
        baseline = _baseline(args)
        model = None if baseline else args.model
        with trusting(args.trust_model_file):
            _check_render_models(args, overrides, baseline)
            result = render_to_file(
                args.out,
                model=model,
                policy=baseline,
                compare=args.compare,
                env=args.env,
                case=args.case,
                split=args.split,
                value_map=args.value_map,
                attention=args.attention,
                safety_space=args.safety_space,
                every=args.every,
                label_every=args.label_every,
                fps=args.fps,
                size=args.size,
                shield=args.shield,
                **overrides,
            )
    except VideoDependencyError as exc:
        print(f"sb3-crowd render: error: {exc}", file=sys.stderr)
        return 2
    for tr in result["traces"]:
        print(f"{args.env} {args.split} case {args.case}: {tr.title()}")
    print(f"wrote {result['out']}")
    return 0


def _add_plot_training(sub) -> None:
    p = sub.add_parser(
        "plot-training",
        help="plot validation curves of run directories",
        description="Validation success, collision, time and reward against env steps and "
        "wall-clock, from LOGDIR/validation.jsonl (or logs/progress.csv, or "
        "tensorboard events).",
    )
    p.add_argument("logdir", nargs="+", help="run directory (as written by sb3-crowd train)")
    p.add_argument("--out", required=True, help="output figure (.png, .pdf or .svg)")
    p.add_argument("--labels", nargs="+", default=None, help="legend names, one per LOGDIR")
    p.set_defaults(func=_cmd_plot_training)


def _cmd_plot_training(args: argparse.Namespace) -> int:
    from sb3_crowd.visualize import plot_training

    curves = plot_training(args.logdir, args.out, labels=args.labels)
    for d, c in zip(args.logdir, curves):
        print(f"{d}: {len(c['timesteps'])} validation points from {c['source']}")
    print(f"wrote {args.out}")
    return 0


def _add_zoo(sub) -> None:
    p = sub.add_parser(
        "zoo",
        help="run rl-zoo3 (train/enjoy) with the crowd envs and DVL",
        description="rl-zoo3's own train/enjoy with DVL registered, --gym-packages crowd_sim "
        "and -conf defaulting to zoo_configs/<algo>.yml; see sb3_crowd.zoo. "
        "All further arguments go to rl-zoo3.",
    )
    p.add_argument("zoo_command", choices=["train", "enjoy"])
    p.add_argument("zoo_args", nargs=argparse.REMAINDER, help="rl-zoo3 arguments")
    p.set_defaults(func=_cmd_zoo)


def _cmd_zoo(args: argparse.Namespace) -> int:
    from sb3_crowd.zoo import run

    return run(args.zoo_command, args.zoo_args)


def _add_reproduce(sub) -> None:
    p = sub.add_parser(
        "reproduce",
        help="the paper's two tables: every method on the 500 test cases",
        description="Train (or load the shipped models of) ORCA, CADRL, LSTM-RL, SARL and LM-SARL, "
        "evaluate them on the same reference test cases and write the tables "
        "(table_<setting>.md), results.json, results.csv and bar plots to --out.",
    )
    p.add_argument("--setting", default="both", choices=["invisible", "visible", "both"])
    p.add_argument("--episodes", type=int, default=TEST_EPISODES)
    source = p.add_mutually_exclusive_group()
    source.add_argument(
        "--use-shipped",
        dest="source",
        action="store_const",
        const="shipped",
        help="evaluate the models shipped in the package (default)",
    )
    source.add_argument(
        "--train",
        dest="source",
        action="store_const",
        const="train",
        help="train every learned method first (fast recipe, resumable runs in --runs)",
    )
    p.set_defaults(source="shipped")
    p.add_argument("--seeds", type=int, nargs="+", default=[0], help="training seeds (with --train)")
    p.add_argument("--methods", nargs="+", default=None, help=f"a subset of orca, {_method_names()}")
    p.add_argument("--variants", nargs="*", default=[], help="also evaluate: linear humans10 humans20")
    p.add_argument("--out", default="results", help="output directory (default: results/)")
    p.add_argument("--runs", default="runs/reproduce", help="training run directories (with --train)")
    p.add_argument(
        "--hyperparams",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="override training hyperparameters (with --train)",
    )
    p.add_argument(
        "--val-cases",
        type=int,
        default=None,
        help="validation cases for model selection (with --train; default: the recipe entry's, else 500)",
    )
    p.add_argument(
        "--ship",
        action="store_true",
        help="with --train: after each seed, copy each method's model of the seed that scored best "
        "on the val split so far (of those in --out's seed_rows.json) into the package's shipped models",
    )
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd_reproduce)


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from sb3_crowd.reproduce import reproduce

    if args.ship and args.source != "train":
        raise ValueError("--ship needs --train")
    reproduce(
        args.setting,
        args.episodes,
        args.source,
        args.out,
        args.runs,
        args.seeds,
        args.methods,
        args.variants,
        dict(_parse_kv(kv) for kv in args.hyperparams) or None,
        train_kwargs=dict(val_cases=args.val_cases),
        progress=not args.no_progress,
        ship=args.ship,
    )
    print(f"wrote {args.out}/table_*.md, results.json, results.csv, figures/reproduce_*.png")
    return 0


# -- argument checks, before any work -------------------------------------------------------------
#: Output files of each subcommand (argument dest -> its flag); their directories are created.
OUTPUT_FILES = {
    "eval": {"json_path": "--json", "records": "--records", "episodes_out": "--episodes-out"},
    "render": {"out": "--out"},
    "plot-training": {"out": "--out"},
    "export": {"out": "--out"},
}
#: Output directories of each subcommand (argument dest -> its flag).
OUTPUT_DIRS = {"train": {"out": "--out"}, "reproduce": {"out": "--out", "runs": "--runs"}, "report": {"out": "--out"}}


def _number(flag: str, value: Any, low: Optional[float] = None, *, integer: bool = False, above: bool = False):
    """``value`` as a finite number (an integer with ``integer``) >= ``low`` (> with ``above``)."""
    import math

    if not math.isfinite(value):
        raise ValueError(f"{flag} must be a finite number, got {value!r}")
    if integer and value != int(value):
        raise ValueError(f"{flag} must be a whole number, got {value!r}")
    if low is not None and (value <= low if above else value < low):
        raise ValueError(f"{flag} must be {'>' if above else '>='} {low:g}, got {value!r}")
    return value


def check_output_file(path: str, flag: str) -> None:
    """An output file the command can write: not a directory, its directory creatable (created
    now) and writable. A ``ValueError`` naming the flag otherwise."""
    import os

    if os.path.isdir(path):
        raise ValueError(f"{flag} {path}: is a directory; give a file name")
    parent = os.path.dirname(os.path.abspath(path))
    _check_creatable(parent, flag, path)
    os.makedirs(parent, exist_ok=True)
    existed = os.path.exists(path)
    try:
        open(path, "a").close()  # touches nothing of an existing file; proves it can be written
    except OSError as exc:
        raise ValueError(f"{flag} {path}: cannot be written ({exc.strerror or exc})") from None
    if not existed:
        os.remove(path)


def check_output_dir(path: str, flag: str) -> None:
    """An output directory the command can create (or write into): a ``ValueError`` naming the
    flag for a file in its place, a file among its parents or an unwritable place."""
    import os

    if os.path.exists(path) and not os.path.isdir(path):
        raise ValueError(f"{flag} {path}: is a file, not a directory")
    _check_creatable(os.path.abspath(path), flag, path)


def _check_creatable(directory: str, flag: str, path: str) -> None:
    """``directory`` exists and is writable, or its nearest existing parent is a writable directory."""
    import os
    import tempfile

    existing = directory
    while not os.path.exists(existing):
        existing = os.path.dirname(existing)
    if not os.path.isdir(existing):
        raise ValueError(f"{flag} {path}: {existing} is a file, not a directory")
    try:
        tempfile.TemporaryFile(dir=existing).close()
    except OSError as exc:
        raise ValueError(f"{flag} {path}: cannot write in {existing} ({exc.strerror or exc})") from None


def check_args(args: argparse.Namespace) -> None:
    """Check the parsed arguments of any subcommand before it starts work: numbers in range, case
    numbers within their split, output files and directories writable. One ``ValueError`` (the
    CLI's one-line error, exit code 2) for the first problem."""
    from crowd_sim.config import SPLIT_SIZE

    def get(name: str) -> Any:
        return getattr(args, name, None)

    split = get("split") or "test"
    size = SPLIT_SIZE.get(split, SPLIT_SIZE["test"])
    if get("episodes") is not None:
        _number("--episodes", args.episodes, 1, integer=True)
        first = get("first_case") or 0
        _number("--first-case", first, 0, integer=True)
        if first + args.episodes > size:
            raise ValueError(
                f"--episodes {args.episodes} from --first-case {first} needs cases up to {first + args.episodes - 1}, "
                f"but the {split} split has {size} (0 to {size - 1})"
            )
    if get("human_model") is not None:
        from crowd_sim.humans import available_human_models

        if args.human_model not in available_human_models():
            raise ValueError(
                f"--human-model: unknown human model {args.human_model!r} "
                f"(available: {', '.join(available_human_models())})"
            )
    if get("case") is not None and not 0 <= args.case < size:
        raise ValueError(f"--case: unknown case {args.case}: split {split!r} has cases 0..{size - 1}")
    for name, flag, low, integer, above in (
        ("human_num", "--human-num", 0, True, False),
        ("safety_space", "--safety-space", 0, False, False),
        ("timesteps", "--timesteps", 1, True, False),
        ("n_envs", "--n-envs", 1, True, False),
        ("val_freq", "--val-freq", None, False, False),
        ("threads", "--threads", 1, True, False),
        ("seed", "--seed", 0, True, False),
        ("every", "--every", 0, False, True),
        ("label_every", "--label-every", 0, False, False),
        ("fps", "--fps", 0, False, True),
        ("size", "--size", 1, True, False),
        ("value_map", "--value-map", 0, True, False),
        ("worst", "--worst", 0, True, False),
    ):
        if get(name) is not None:
            _number(flag, get(name), low, integer=integer, above=above)
    if get("val_cases") is not None and not 1 <= args.val_cases <= SPLIT_SIZE["val"]:
        raise ValueError(
            f"--val-cases must be in [1, {SPLIT_SIZE['val']}] (the val split's cases), got {args.val_cases}"
        )
    for seed in get("seeds") or []:
        _number("--seeds", seed, 0, integer=True)
    if get("seed") is not None and args.seed >= 2**32:
        raise ValueError(f"--seed must be < 2**32, got {args.seed}")
    if args.command == "reproduce" and args.source != "train":
        outputs = {"out": "--out"}  # --runs is only written with --train
    else:
        outputs = OUTPUT_DIRS.get(args.command, {})
    for name, flag in outputs.items():
        if get(name):
            check_output_dir(get(name), flag)
    for name, flag in OUTPUT_FILES.get(args.command, {}).items():
        if get(name):
            check_output_file(get(name), flag)


def _add_export(sub) -> None:
    p = sub.add_parser(
        "export",
        help="write a trained policy as an ONNX file for sb3_crowd.deploy.Controller (docs/deploy.md)",
        description="Export a DVL value policy (SARL, LM-SARL, LSTM-RL, CADRL) with its one-step lookahead "
        '(constant-velocity humans, lookahead="linear") and reward inside the graph (outputs q_values, action), '
        "or a PPO, A2C, DQN or SAC model as its greedy action (outputs q_values/action_logits and action, or a "
        "velocity action); inputs robot, humans, humans_mask; metadata: action table, time step, config.",
    )
    p.add_argument("--model", required=True, help="a saved model: a path or the name of a shipped model")
    p.add_argument("--out", required=True, help="the ONNX file to write (e.g. policy.onnx)")
    p.add_argument(
        "--env",
        default=None,
        help="PPO, A2C, DQN, SAC: the env the model acts in (default: the run's, from hyperparameters.json "
        "beside the model file, else CrowdNav/CircleCrossing-v0); DVL models carry their own",
    )
    p.add_argument("--opset", type=int, default=None, help="ONNX opset (default: sb3_crowd.export.EXPORT_OPSET)")
    p.add_argument(
        "--shield",
        action="store_true",
        help="PPO, A2C, DQN models: the graph's action is the best one whose next step does not collide "
        "(the collision shield of sb3-crowd eval --shield, inside the graph)",
    )
    p.add_argument("--trust-model-file", action="store_true", help=TRUST_HELP)
    p.set_defaults(func=_cmd_export)


def _cmd_export(args: argparse.Namespace) -> int:
    import onnx

    from sb3_crowd.export import EXPORT_OPSET, export_onnx

    opset = EXPORT_OPSET if args.opset is None else args.opset
    path = export_onnx(
        args.model, args.out, opset=opset, trusted=args.trust_model_file or None, env=args.env, shield=args.shield
    )
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    outputs = ", ".join(json.loads(meta["outputs"]))
    print(
        f"wrote {path} ({meta['algorithm']} {meta['method']}, {meta['policy_kind']}, {meta['action_type']} actions; "
        f"opset {opset}; inputs robot, humans, humans_mask; outputs {outputs}"
        + ("; shielded" if meta.get("shield") == "true" else "")
        + ")"
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sb3-crowd", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    _add_train(sub)
    _add_eval(sub)
    _add_report(sub)
    _add_render(sub)
    _add_plot_training(sub)
    _add_zoo(sub)
    _add_reproduce(sub)
    _add_export(sub)
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        check_args(args)  # every argument and output path, before any work
        return int(args.func(args) or 0)
    except (ValueError, TypeError, OSError) as exc:  # OSError: unwritable, missing, not a directory ...
        message = " ".join(str(exc).splitlines())
        print(f"sb3-crowd {args.command}: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
