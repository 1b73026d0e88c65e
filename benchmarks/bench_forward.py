"""SARL value-network speed, side by side in one run: the forward pass as it was vs as it is.

Two implementations of the same function with the same parameters:

- ``concatenated`` (the earlier code): ψ_α reads the concatenation [e_i, mean e] ``[b, h, 200]``,
  ReLUs allocate new tensors;
- ``split`` (the current code): ψ_α's first layer as W_e e_i + (W_ē ē + b), in-place ReLUs.

Measured on (1) one lookahead batch (32 observations x 81 actions x 5 humans, what action
selection evaluates per chunk) and (2) one whole validation, 500 val cases run to the end
(``sb3_crowd.evaluation.evaluate``), with torch on 1 and on 2 threads. Repetitions alternate
between the variants, so both see the same machine load. Also checks that the two give the same
validation metrics.

    python benchmarks/bench_forward.py [--model sarl-invisible] [--repeats 3]

Writes ``results/forward_benchmark.json`` and ``results/forward_benchmark.md``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import platform
import statistics
import sys
import time


@contextlib.contextmanager
def concatenated(policy):
    """Run ``policy`` with the earlier forward: ψ_α on the concatenation, out-of-place ReLUs."""
    import torch as th
    from torch import nn

    relus = [m for m in policy.modules() if isinstance(m, nn.ReLU)]
    extractors = [policy.value_net.features_extractor, policy.value_net_target.features_extractor]

    def scores(self, e, mean_e):
        return self.attention(th.cat([e, mean_e.expand_as(e)], dim=2)).squeeze(2)

    for m in relus:
        m.inplace = False
    for ext in extractors:
        ext.attention_scores = scores.__get__(ext)
    try:
        yield
    finally:
        for m in relus:
            m.inplace = True
        for ext in extractors:
            del ext.attention_scores


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="sarl-invisible", help="model path or shipped name")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=500, help="validation cases")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch thread counts to measure")
    parser.add_argument("--results", default="results")
    args = parser.parse_args(argv)

    import numpy as np
    import torch as th

    from crowd_sim.env import CrowdNavVectorEnv
    from sb3_crowd.callbacks import write_json_atomic
    from sb3_crowd.evaluation import HEADLINE_KEYS, env_config, evaluate
    from sb3_crowd.models import load_model

    env_id = "CrowdNav/CircleCrossing-v0"
    model = load_model(args.model)
    policy = model.policy
    policy.set_training_mode(False)
    venv = CrowdNavVectorEnv(num_envs=32, config=env_config(env_id), autoreset=False)
    obs, _ = venv.reset(options={"split": "val", "cases": np.arange(32)})
    with th.no_grad():
        batch = policy.lookahead({k: th.as_tensor(v) for k, v in obs.items()})["next_obs"]

    variants = {"concatenated": concatenated, "split": lambda p: contextlib.nullcontext()}
    times = {}
    metrics = {}
    for threads in args.threads:
        th.set_num_threads(threads)
        for rep in range(args.repeats):
            for name, ctx in variants.items():
                with ctx(policy), th.no_grad():
                    policy.value_net(batch)  # warm-up
                    start = time.perf_counter()
                    for _ in range(20):
                        policy.value_net(batch)
                    times.setdefault(("batch", name, threads), []).append((time.perf_counter() - start) / 20)
                    start = time.perf_counter()
                    m = evaluate(model, env_id, args.episodes, split="val", progress=False)
                    times.setdefault(("validation", name, threads), []).append(time.perf_counter() - start)
                metrics[name] = {k: m[k] for k in HEADLINE_KEYS}
                print(
                    f"threads {threads} rep {rep} {name}: batch {times[('batch', name, threads)][-1] * 1e3:.1f} ms, "
                    f"validation {times[('validation', name, threads)][-1]:.1f} s",
                    flush=True,
                )

    def med(key):
        return statistics.median(times[key])

    rows = []
    for what, unit, scale in (("batch", "ms", 1e3), ("validation", "s", 1.0)):
        base = med((what, "concatenated", args.threads[0]))
        for threads in args.threads:
            for name in variants:
                t = med((what, name, threads))
                rows.append(
                    dict(
                        what=what,
                        variant=name,
                        threads=threads,
                        median=t * scale,
                        unit=unit,
                        speedup_vs_concatenated_first_threads=base / t,
                    )
                )
    same = all(abs(metrics["split"][k] - metrics["concatenated"][k]) < 1e-6 for k in metrics["split"])
    result = dict(
        command="python benchmarks/bench_forward.py " + " ".join(argv or sys.argv[1:]),
        model=args.model,
        torch=th.__version__,
        machine=platform.processor() or platform.machine(),
        cpus=os.cpu_count(),
        repeats=args.repeats,
        episodes=args.episodes,
        rows=rows,
        validation_metrics=metrics,
        same_validation_metrics=same,
        raw={"/".join(map(str, k)): v for k, v in times.items()},
    )
    os.makedirs(args.results, exist_ok=True)
    write_json_atomic(os.path.join(args.results, "forward_benchmark.json"), result)
    lines = [
        "# SARL value network: the forward pass as it was vs as it is",
        "",
        f"Command: `{result['command']}` (model `{args.model}`; medians of {args.repeats} alternating repetitions)",
        "",
        "`concatenated`: ψ_α on [e_i, mean e] (the earlier code). `split`: ψ_α's first layer as W_e e_i + (W_ē ē + b), "
        "in-place ReLUs (the current code). Same parameters, same function.",
        "",
        f"| what | variant | torch threads | median | speed-up vs concatenated, {args.threads[0]} thread(s) |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        what = (
            "one lookahead batch (32 obs x 81 actions x 5 humans)"
            if r["what"] == "batch"
            else f"one validation ({args.episodes} val cases)"
        )
        lines.append(
            f"| {what} | {r['variant']} | {r['threads']} | {r['median']:.1f} {r['unit']} | "
            f"{r['speedup_vs_concatenated_first_threads']:.2f}x |"
        )
    lines += ["", f"Validation metrics identical between the variants (to 1e-6): {same} ({metrics['split']}).", ""]
    with open(os.path.join(args.results, "forward_benchmark.md"), "w") as f:
        f.write("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
