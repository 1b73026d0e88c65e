"""Soak benchmark: train and evaluate repeatedly for hours; record memory use over time.

Each round: ``learn()`` for ``--round-steps`` env steps (continuing the same run), evaluate on
``--eval-cases`` validation cases, save a checkpoint (model + replay buffer, as ``train()`` does)
and load the model back, then record the process's resident memory (RSS, from /proc), the
replay buffer's size and the number of live Python objects. The replay buffer's arrays are
allocated up front but their pages are only touched as it fills, so RSS is expected to grow until
the buffer is full and then stay flat: the run reports the growth after the buffer filled (and its
slope in MB/hour) next to the buffer's fixed size.

    python benchmarks/soak.py --hours 3                          # the hours-scale run
    python benchmarks/soak.py --minutes 4 --buffer-size 20000    # a short one (results/robustness.md)

Single-threaded (``torch.set_num_threads(1)``); writes JSON (``--out``). The loop is
``sb3_crowd.soak.soak``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    when = p.add_mutually_exclusive_group()
    when.add_argument("--hours", type=float, default=None)
    when.add_argument("--minutes", type=float, default=None)
    p.add_argument("--env", default="CrowdNav/CircleCrossing-v0")
    p.add_argument("--buffer-size", type=int, default=20_000, help="replay capacity in transitions")
    p.add_argument("--n-envs", type=int, default=8)
    p.add_argument("--round-steps", type=int, default=2_000, help="env steps of learn() per round")
    p.add_argument("--eval-cases", type=int, default=20)
    p.add_argument("--il-episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=str(ROOT / "results" / "soak.json"))
    args = p.parse_args(argv)
    seconds = 3600 * args.hours if args.hours is not None else 60 * (args.minutes if args.minutes is not None else 180)
    from sb3_crowd.callbacks import write_json_atomic
    from sb3_crowd.soak import soak

    s = soak(
        seconds,
        env_id=args.env,
        buffer_size=args.buffer_size,
        n_envs=args.n_envs,
        round_steps=args.round_steps,
        eval_cases=args.eval_cases,
        il_episodes=args.il_episodes,
        seed=args.seed,
    )
    s["command"] = " ".join(["python", "benchmarks/soak.py"] + (sys.argv[1:] if argv is None else list(argv)))
    if args.out:
        write_json_atomic(args.out, s, indent=2)
    print(
        f"{s['rounds']} rounds, {s['timesteps']} steps in {s['seconds']:.0f} s; RSS {s['rss_first_mb']:.0f} -> "
        f"{s['rss_last_mb']:.0f} MB (max {s['rss_max_mb']:.0f}); replay buffer {s['buffer_fixed_mb']:.1f} MB fixed"
    )
    if "rss_growth_after_full_mb" in s:
        print(
            f"after the buffer filled ({s['rounds_after_full']} rounds): RSS growth {s['rss_growth_after_full_mb']:+.1f} MB, "
            f"live objects {s['objects_growth_after_full']:+d}"
        )
    else:
        print("the buffer did not fill: run longer or use a smaller --buffer-size")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
