"""The ``sb3-crowd`` command line.

    sb3-crowd train --algo dvl --policy sarl --env CrowdNav/CircleCrossing-v0 --out runs/sarl
    sb3-crowd eval --model runs/sarl/model.zip --env CrowdNav/CircleCrossing-v0 --episodes 500
    sb3-crowd eval --model orca [--safety-space 0.1] --env CrowdNav/CircleCrossing-v0 \\
        --episodes 500 --json out.json
    sb3-crowd reproduce --setting both --use-shipped --out results
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import List, Optional

from sb3_crowd.paper import TEST_EPISODES

#: Model names that mean a built-in baseline rather than a model file.
BASELINES = ("orca",)
MODEL_HELP = (
    "a saved model: a path (it contains a separator or ends in .zip), the name of a shipped "
    "model (e.g. sarl-invisible), or 'orca' for the ORCA baseline"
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
    p.add_argument("--json", dest="json_path", help="write the result row as JSON here")
    p.add_argument("--records", help="write every metric and per-episode records as JSON here")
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
    """Env config changes asked for on the command line (``--human-num``, ``--lookahead``)."""
    overrides = {}
    if args.human_num is not None:
        overrides["human_num"] = args.human_num
    if args.lookahead is not None:
        overrides["lookahead"] = args.lookahead
    return overrides


def _cmd_eval(args: argparse.Namespace) -> int:
    from sb3_crowd.evaluation import TABLE_HEADER, evaluate, format_row, write_json

    overrides = _env_overrides(args)
    if _baseline(args) == "orca":
        from sb3_crowd.baselines import ORCAPolicy

        policy = ORCAPolicy(safety_space=args.safety_space)
        overrides["action_type"] = "velocity"
        name = "ORCA" + (f" (safety {args.safety_space:g} m)" if args.safety_space else "")
    else:
        from sb3_crowd.models import load_model

        policy = load_model(args.model)
        name = args.model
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
    if args.json_path:
        write_json(metrics, args.json_path)
    if args.records:
        write_json(metrics, args.records, full=True)
    return 0


def _add_train(sub) -> None:
    p = sub.add_parser("train", help="train a policy (imitation + deep V-learning), resumable")
    p.add_argument("--algo", default="dvl", choices=["dvl"])
    p.add_argument(
        "--policy", default="sarl", help=f"the method (a DVL value policy of sb3_crowd.methods): {_method_names()}"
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
    p.add_argument(
        "--hyperparams",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="override hyperparameters, e.g. il_episodes=500 batch_size=128",
    )
    p.add_argument(
        "--val-freq", type=float, default=None, help="validate every N env steps (default: n_timesteps / 16)"
    )
    p.add_argument("--val-cases", type=int, default=500, help="validation cases for model selection")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--verbose", type=int, default=1)
    p.set_defaults(func=_cmd_train)


def _cmd_train(args: argparse.Namespace) -> int:
    from sb3_crowd.training import train

    overrides = dict(_parse_kv(kv) for kv in args.hyperparams)
    if args.timesteps is not None:
        overrides["n_timesteps"] = int(args.timesteps)
    if args.n_envs is not None:
        overrides["n_envs"] = args.n_envs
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
    )
    print(json.dumps({k: v for k, v in summary.items() if k != "history"}, indent=2))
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
        "--lookahead",
        choices=["true", "linear"],
        default=None,
        help="what humans_next holds (learned policies): true next states or linear",
    )
    p.add_argument("--human-num", type=int, default=None, help="number of humans (default: the env's)")
    p.add_argument("--every", type=float, default=1.0, help="trajectory: a disc every N seconds")
    p.add_argument(
        "--label-every",
        type=float,
        default=None,
        help="trajectory: time labels every N seconds (default 1, 2 with --compare; 0: none)",
    )
    p.add_argument("--fps", type=float, default=None, help="animation frames per second (default: real time)")
    p.add_argument("--size", type=int, default=None, help="animation frame size in px (gif 400, mp4 480)")
    p.set_defaults(func=_cmd_render)


def _cmd_render(args: argparse.Namespace) -> int:
    from sb3_crowd.visualize import VideoDependencyError, render_to_file

    overrides = _env_overrides(args)
    try:
        baseline = _baseline(args)
        model = None if baseline else args.model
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
    p.add_argument("--val-cases", type=int, default=500, help="validation cases for model selection (with --train)")
    p.add_argument(
        "--ship",
        action="store_true",
        help="with --train: copy the first seed's models into the package's shipped models",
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
    )
    print(f"wrote {args.out}/table_*.md, results.json, results.csv, figures/reproduce_*.png")
    if args.ship:
        from sb3_crowd.reproduce import learned_methods, run_dir, settings_of, ship

        for setting in settings_of(args.setting):
            for method in [m for m in (args.methods or learned_methods()) if m in learned_methods()]:
                print("shipped", ship(run_dir(args.runs, setting, method, args.seeds[0]), method, setting))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sb3-crowd", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    _add_train(sub)
    _add_eval(sub)
    _add_render(sub)
    _add_plot_training(sub)
    _add_zoo(sub)
    _add_reproduce(sub)
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, TypeError, FileNotFoundError) as exc:
        print(f"sb3-crowd {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
