"""Env steps per second of PPO+SARL training end to end: collection and updates, on this machine.

Trains ``sb3-crowd train --algo ppo --policy sarl`` with the recipe of zoo_configs/ppo.yml for
``--timesteps`` env steps, without behaviour cloning and with one validation only at the end (of
``--val-cases`` cases; neither is part of the rate), and times SB3's two phases with a callback:
collection (``collect_rollouts``: the env steps and the policy's forward passes on them) and
updates (``train``: the PPO epochs over each rollout). The rate is env steps over the seconds of
``learn()``.

    python benchmarks/bench_ppo_speed.py [--timesteps 40960] [--note 'what ran beside it']

Writes ``results/ppo_speed.md`` (and ``.json``), with the peers' published rates for comparison.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_deploy import machine_load, versions  # noqa: E402

ENV = "CrowdNav/CircleCrossing-v0"

#: Published figures of other crowd-navigation codebases, quoted (not measured here).
PEERS = [
    ("CrowdNav++ (PPO, its default configuration)", "about 60-115", "their published settings and training time"),
    ("HEIGHT (PPO)", "about 1,100", "an Intel i9 with an RTX 4090"),
]


def phase_timer():
    """An SB3 callback that adds up the seconds of rollout collection and of the updates between."""
    from stable_baselines3.common.callbacks import BaseCallback

    class PhaseTimer(BaseCallback):
        def __init__(self):
            super().__init__()
            self.collect = 0.0
            self.update = 0.0
            self._mark = None
            self._phase = None

        def _lap(self, next_phase):
            now = time.perf_counter()
            if self._phase == "collect":
                self.collect += now - self._mark
            elif self._phase == "update":
                self.update += now - self._mark
            self._mark, self._phase = now, next_phase

        def _on_rollout_start(self) -> None:
            self._lap("collect")

        def _on_rollout_end(self) -> None:
            self._lap("update")

        def _on_step(self) -> bool:
            return True

        def _on_training_end(self) -> None:
            self._lap(None)

    return PhaseTimer()


def measure(timesteps: int, val_cases: int, threads: int, seed: int) -> dict:
    from sb3_crowd.model_free import train

    timer = phase_timer()
    with tempfile.TemporaryDirectory() as out:
        started = time.perf_counter()
        summary = train(
            "ppo",
            "sarl",
            ENV,
            os.path.join(out, "run"),
            seed=seed,
            overrides={"n_timesteps": timesteps, "bc_episodes": 0},
            val_freq=timesteps,  # one validation, after the last rollout
            val_cases=val_cases,
            threads=threads,
            progress_bar=False,
            verbose=0,
            callbacks=[timer],
        )
        total = time.perf_counter() - started
        validation = sum(p.get("validation_s", 0.0) for p in summary["history"])
    steps = int(summary["timesteps"])
    learn = timer.collect + timer.update
    return dict(
        timesteps=steps,
        collect_s=timer.collect,
        update_s=timer.update,
        validation_s=validation,
        total_s=total,
        steps_per_s=steps / learn,
        collect_steps_per_s=steps / timer.collect,
        update_share=timer.update / learn,
    )


def recipe_steps() -> int:
    """The ``n_timesteps`` of zoo_configs/ppo.yml's entry for :data:`ENV`: what a default run trains."""
    from sb3_crowd.hyperparams import config_path, read_entry

    return int(read_entry(config_path("ppo"), ENV)["n_timesteps"])


def write(result: dict, args, load_before, load_after) -> None:
    hp = json.dumps(args.timesteps)
    lines = [
        "# PPO+SARL training speed: env steps per second, end to end",
        "",
        f"Command: `python benchmarks/bench_ppo_speed.py --timesteps {hp} --threads {args.threads}"
        + (f" --note '{args.note}'" if args.note else "")
        + "`",
        "",
        "The recipe of zoo_configs/ppo.yml (8 batched worlds, rollouts of 256 steps per world, 10 epochs "
        "of minibatches of 256 per rollout, the SARL features extractor), without behaviour cloning; "
        f"torch on {args.threads} thread(s). Collection is SB3's `collect_rollouts` (env steps and the "
        "policy's forward passes), updates are its `train` (the PPO epochs); the end-of-run validation "
        "is not counted.",
        "",
        "| what | value |",
        "|---|---|",
        f"| env steps | {result['timesteps']:,} |",
        f"| collection (s) | {result['collect_s']:.1f} |",
        f"| updates (s) | {result['update_s']:.1f} |",
        f"| **env steps/s, end to end (collection + updates)** | **{result['steps_per_s']:,.0f}** |",
        f"| env steps/s, collection alone | {result['collect_steps_per_s']:,.0f} |",
        f"| share of the time in updates | {result['update_share']:.2f} |",
        "",
        "The peers' published rates (quoted, not measured here):",
        "",
        "| codebase | env steps/s | hardware or source |",
        "|---|---|---|",
        *[f"| {name} | {rate} | {where} |" for name, rate, where in PEERS],
        "",
        f"At {result['steps_per_s']:,.0f} env steps/s, the recipe's {recipe_steps():,} env steps take "
        f"{recipe_steps() / result['steps_per_s'] / 60:.1f} minutes of learning on this machine (plus the "
        "cloning and the validations; validation's patience may stop the run earlier).",
        "",
        "## The machine during the run",
        "",
        f"{load_before['cores']} cores. Load average (1, 5, 15 min) before: {load_before['loadavg']}, after: "
        f"{load_after['loadavg']}. What ran beside it: {args.note or 'not stated'}. Other processes above 5% CPU "
        "at the start:",
        "",
        *[f"- `{row}`" for row in load_before["busy_processes"] or ["none"]],
        "",
        "Versions: " + ", ".join(f"{k} {v}" for k, v in versions().items()) + ".",
    ]
    (ROOT / "results" / "ppo_speed.md").write_text("\n".join(lines) + "\n")
    record = dict(result, command=f"python benchmarks/bench_ppo_speed.py --timesteps {hp}", note=args.note)
    (ROOT / "results" / "ppo_speed.json").write_text(json.dumps(record, indent=2) + "\n")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=40960, help="env steps to train (a multiple of 2048)")
    parser.add_argument("--val-cases", type=int, default=10, help="cases of the one validation at the end")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--note", default="", help="what ran beside the benchmark")
    args = parser.parse_args(argv)
    if args.timesteps < 2048:
        parser.error(f"--timesteps must be >= 2048 (one rollout of 8 worlds x 256 steps), got {args.timesteps}")
    before = machine_load()
    result = measure(args.timesteps, args.val_cases, args.threads, args.seed)
    after = machine_load()
    write(result, args, before, after)
    print(
        f"{result['timesteps']} env steps: {result['steps_per_s']:,.0f} env steps/s end to end "
        f"(collection {result['collect_steps_per_s']:,.0f}/s, updates {result['update_share']:.0%} of the time)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
