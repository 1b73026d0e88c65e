"""How good a teacher the ORCA robot is for behaviour cloning: ORCA on the val cases, as it drives
(velocity actions) and snapped to the nearest of the 81 discrete moves a cloned PPO policy has.

The cloned policy can at best copy the snapped teacher; results/ppo_recipe.md's "val after cloning"
column is what it does. Val cases only (the same 200 the PPO candidates are validated on).

    python benchmarks/bc_teacher.py
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

ENV_ID = "CrowdNav/CircleCrossing-v0"
KEYS = ("success_rate", "collision_rate", "timeout_rate", "nav_time", "reward")


class Snapped:
    """The ORCA robot whose velocity is replaced by the nearest discrete move (what cloning fits)."""

    def __init__(self, safety_space: float, config):
        from sb3_crowd.baselines import ORCAPolicy

        self.config = config
        self.orca = ORCAPolicy(safety_space=safety_space, config=config.replace(action_type="velocity"))

    def predict(self, obs, deterministic=True):
        from crowd_sim.fields import ROBOT
        from sb3_crowd.imitation import nearest_actions

        vel, _ = self.orca.predict(obs)
        return nearest_actions(self.config, vel, obs["robot"][:, ROBOT.theta].astype(np.float64)), None


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=200, help="val cases 0..N-1")
    parser.add_argument("--safety", type=float, nargs="+", default=[0.0, 0.15, 0.3, 0.5])
    parser.add_argument("--results", default="results")
    args = parser.parse_args(argv)
    from crowd_sim.env import env_config
    from sb3_crowd.baselines import ORCAPolicy
    from sb3_crowd.evaluation import evaluate

    discrete = env_config(ENV_ID)
    rows = []
    for safety in args.safety:
        for kind in ("velocity", "81 moves"):
            if kind == "velocity":
                cfg = discrete.replace(action_type="velocity")
                policy = ORCAPolicy(safety_space=safety, config=cfg)
            else:
                cfg, policy = discrete, Snapped(safety, discrete)
            m = evaluate(policy, cfg, args.cases, split="val", progress=False)
            rows.append(dict(safety_space=safety, actions=kind, **{k: m[k] for k in KEYS}))
            print(rows[-1], flush=True)
    command = "python benchmarks/bc_teacher.py" + (f" --cases {args.cases}" if args.cases != 200 else "")
    os.makedirs(args.results, exist_ok=True)
    with open(os.path.join(args.results, "bc_teacher.json"), "w") as f:
        json.dump(dict(command=command, env=ENV_ID, split="val", cases=args.cases, rows=rows), f, indent=1)
    lines = [
        "# The ORCA robot as a teacher for behaviour cloning (invisible setting, val cases)",
        "",
        f"Command: `{command}`. The ORCA robot on val cases 0-{args.cases - 1} of `{ENV_ID}`, driving with its "
        "own velocities and snapped to the nearest of the 81 discrete moves (what a cloned PPO, A2C or DQN policy "
        "is fitted to). The demonstrations use safety space 0.15 m (invisible robot); 0 is the paper's ORCA row. "
        "Val cases only; nothing here is chosen on the test cases.",
        "",
        "| safety space (m) | actions | success | collision | timeout | time (s) | paper reward |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        t = "n/a" if r["nav_time"] is None else f"{r['nav_time']:.2f}"
        lines.append(
            f"| {r['safety_space']:g} | {r['actions']} | {r['success_rate']:.3f} | {r['collision_rate']:.3f} | "
            f"{r['timeout_rate']:.3f} | {t} | {r['reward']:.3f} |"
        )
    with open(os.path.join(args.results, "bc_teacher.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
