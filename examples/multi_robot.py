"""Several robots, one shared policy: DVL (SARL) and PPO (SARL extractor) on the multi-robot crowd env.

Every robot of every env copy is one SB3 env (SuperSuit's PettingZoo-to-vector conversion, with
timeouts kept as truncations by :class:`sb3_crowd.multi_agent.SB3MultiAgentVecEnv`); both models
train for a few hundred steps, then run as a shared policy on fresh episodes::

    python examples/multi_robot.py                    # 3 robots, 5 visible humans, 300 steps each
    python examples/multi_robot.py --steps 2000 --n-robots 4 --all-learning

A few hundred steps only show that the pipeline runs end to end; learning to navigate takes
~10^5 steps and, for DVL, imitation pretraining first (``--il-episodes 200``).
"""

from __future__ import annotations

import argparse
import time

import torch as th
from stable_baselines3 import PPO

from crowd_sim.multi_agent import parallel_env
from sb3_crowd import DVL, SARLExtractor
from sb3_crowd.multi_agent import evaluate_shared_policy, make_multi_robot_vec_env


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300, help="SB3 timesteps per model (agent transitions)")
    parser.add_argument("--n-robots", type=int, default=3)
    parser.add_argument("--human-num", type=int, default=5)
    parser.add_argument("--all-learning", action="store_true", help="the humans learn too (no ORCA humans)")
    parser.add_argument("--invisible", action="store_true", help="humans ignore the robots (paper Table I)")
    parser.add_argument("--n-envs", type=int, default=1, help="env copies (SB3 envs = copies x agents)")
    parser.add_argument("--il-episodes", type=int, default=0, help="DVL's ORCA imitation episodes first")
    parser.add_argument("--eval-episodes", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    th.set_num_threads(1)

    env_kwargs = dict(
        n_robots=args.n_robots,
        human_num=args.human_num,
        all_learning=args.all_learning,
        robot_visible=not args.invisible,
        discomfort_penalty_factor=0.0 if args.invisible else 0.5,
    )
    venv = make_multi_robot_vec_env(n_envs=args.n_envs, seed=args.seed, **env_kwargs)
    n_agents = venv.num_envs // args.n_envs
    print(
        f"{args.n_envs} env copies x {n_agents} agents = {venv.num_envs} SB3 envs; "
        f"each agent sees {venv.config.max_humans} slots (humans + other robots)"
    )

    models = {
        "DVL (SARLPolicy)": lambda: DVL(
            "SARLPolicy",
            venv,
            il_episodes=args.il_episodes,
            learning_starts=2 * venv.num_envs,
            batch_size=32,
            seed=args.seed,
        ),
        "PPO (SARLExtractor)": lambda: PPO(
            "MultiInputPolicy",
            venv,
            n_steps=32,
            batch_size=32,
            n_epochs=2,
            seed=args.seed,
            policy_kwargs=dict(features_extractor_class=SARLExtractor),
        ),
    }
    eval_env = parallel_env(**env_kwargs)
    print(
        f"{'model':22s} {'train s':>8s} {'steps':>6s} {'success':>8s} {'collision':>9s} {'timeout':>8s} {'return':>7s}"
    )
    for name, make in models.items():
        start = time.perf_counter()
        model = make().learn(args.steps)
        seconds = time.perf_counter() - start
        stats = evaluate_shared_policy(model, eval_env, n_episodes=args.eval_episodes, seed=10_000 + args.seed)
        print(
            f"{name:22s} {seconds:8.1f} {model.num_timesteps:6d} {stats['success_rate']:8.2f} "
            f"{stats['collision_rate']:9.2f} {stats['timeout_rate']:8.2f} {stats['return']:7.3f}"
        )
    venv.close()


if __name__ == "__main__":
    main()
