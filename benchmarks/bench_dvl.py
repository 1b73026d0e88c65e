"""DVL speed, side by side in one run: decision latency, evaluation, and batched-env throughput.

1. Decision latency: one observation → one action (``model.predict``: tensor conversion, the 81
   next states, their rewards, one forward pass, argmax) against a bare forward pass of the same
   value network on the same 81-state batch. Goal: at most 2×.
2. Evaluation: 500 reference test episodes of a SARL model, all worlds batched. Goal: < 60 s.
3. Collection throughput: DVL ``learn()`` env steps per second in SB3's warm-up phase (random
   actions: no policy forward, no updates, so this is env stepping + SB3's collection loop) with
   the batched SB3 VecEnv adapter against SB3's ``DummyVecEnv`` of ``gym.make`` envs, same
   number of worlds.

    python benchmarks/bench_dvl.py [--model sarl-invisible] [--quick]

Writes ``results/dvl_benchmark.json`` and ``results/dvl_benchmark.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time


def best_of(fn, repeats: int, number: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(number):
            fn()
        times.append((time.perf_counter() - start) / number)
    return min(times), statistics.median(times)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=None, help="model path or shipped name (default: a fresh SARL)")
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--results", default="results")
    args = parser.parse_args(argv)

    import gymnasium as gym
    import torch as th
    from stable_baselines3.common.vec_env import DummyVecEnv

    import crowd_sim  # noqa: F401
    from sb3_crowd import DVL
    from sb3_crowd.evaluation import evaluate
    from sb3_crowd.models import load_model
    from sb3_crowd.vec_env import make_crowd_vec_env

    th.set_num_threads(args.threads)
    env_id = "CrowdNav/CircleCrossing-v0"
    model = (
        load_model(args.model) if args.model else DVL("SARLPolicy", make_crowd_vec_env(env_id), il_episodes=0, seed=0)
    )
    repeats, number = (5, 50) if args.quick else (9, 200)
    out = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores (shared, noisy)",
        "torch_threads": args.threads,
        "model": args.model or "untrained SARL",
    }

    # 1. decision latency
    venv = make_crowd_vec_env(env_id, n_envs=1, seed=0)
    obs = {k: v[0] for k, v in venv.reset().items()}
    with th.no_grad():
        next_obs = model.policy.lookahead(model.policy.obs_to_tensor(obs)[0])["next_obs"]
    bare = lambda: model.policy.value_net(next_obs)  # noqa: E731
    decide = lambda: model.predict(obs, deterministic=True)  # noqa: E731
    with th.no_grad():
        ratios, t_bare, t_decide = [], [], []
        for _ in range(repeats):  # interleaved, so both see the same machine load
            b, _ = best_of(bare, 1, number)
            d, _ = best_of(decide, 1, number)
            t_bare.append(b)
            t_decide.append(d)
            ratios.append(d / b)
    out["latency"] = {
        "bare_forward_us": min(t_bare) * 1e6,
        "predict_us": min(t_decide) * 1e6,
        "ratio_median": statistics.median(ratios),
        "goal": "<= 2",
    }
    print(
        f"decision latency: predict {min(t_decide) * 1e6:.0f} us, bare forward {min(t_bare) * 1e6:.0f} us, "
        f"ratio {statistics.median(ratios):.2f} (goal <= 2)"
    )

    # 2. evaluation
    start = time.perf_counter()
    metrics = evaluate(model, env_id, args.episodes, progress=False)
    seconds = time.perf_counter() - start
    out["evaluation"] = {
        "episodes": args.episodes,
        "seconds": seconds,
        "goal_seconds": 60,
        "success_rate": metrics["success_rate"],
        "reward": metrics["reward"],
    }
    print(f"evaluation: {args.episodes} test episodes in {seconds:.1f} s (goal < 60 s)")

    # 3. rollout throughput: batched adapter vs DummyVecEnv, same worlds, same model settings
    n_envs, steps = (16, 800) if args.quick else (32, 3200)
    rates = {}
    for name, make in (
        ("batched", lambda: make_crowd_vec_env(env_id, n_envs=n_envs, seed=0)),
        ("dummy", lambda: DummyVecEnv([lambda: gym.make(env_id) for _ in range(n_envs)])),
    ):
        m = DVL("SARLPolicy", make(), il_episodes=0, seed=0, learning_starts=10**9)  # collection only
        m.learn(n_envs * 4)
        start = time.perf_counter()
        m.learn(steps, reset_num_timesteps=False)
        rates[name] = steps / (time.perf_counter() - start)
    out["rollout"] = {
        "n_envs": n_envs,
        "steps_per_s": rates,
        "ratio_batched_over_dummy": rates["batched"] / rates["dummy"],
    }
    print(
        f"collection with random actions (no policy, no updates), {n_envs} worlds: batched {rates['batched']:.0f} steps/s, "
        f"DummyVecEnv {rates['dummy']:.0f} steps/s, ratio {rates['batched'] / rates['dummy']:.2f}"
    )

    os.makedirs(args.results, exist_ok=True)
    with open(os.path.join(args.results, "dvl_benchmark.json"), "w") as f:
        json.dump(out, f, indent=2)
    command = "python benchmarks/bench_dvl.py " + " ".join(sys.argv[1:] if argv is None else argv)
    lat, ev, ro = out["latency"], out["evaluation"], out["rollout"]
    md = [
        "# DVL speed (side by side in one run)",
        "",
        f"Command: `{command}`",
        "",
        f"Machine: {out['machine']}; torch threads: {args.threads}; model: {out['model']}.",
        "",
        "| measure | value | goal |",
        "|---|---|---|",
        f"| decision latency: predict / bare forward of the same 81 states (median ratio) | {lat['ratio_median']:.2f}× "
        f"({lat['predict_us']:.0f} µs vs {lat['bare_forward_us']:.0f} µs, best of {repeats}) | ≤ 2× |",
        f"| evaluation of {ev['episodes']} test episodes (batched) | {ev['seconds']:.1f} s | < 60 s |",
        f"| collection steps/s with random actions (env + SB3 loop), batched adapter / DummyVecEnv ({ro['n_envs']} worlds) | {ro['ratio_batched_over_dummy']:.2f}× "
        f"({ro['steps_per_s']['batched']:.0f} vs {ro['steps_per_s']['dummy']:.0f}) | – |",
        "",
    ]
    with open(os.path.join(args.results, "dvl_benchmark.md"), "w") as f:
        f.write("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
