"""Evaluation speed with the paper's metrics only against all metrics, side by side in one run.

"paper metrics": the metric registry without the trajectory metrics (no trajectory is recorded,
no interval computed: the evaluation as it was before them). "all metrics": the full registry
(trajectories recorded every step, every trajectory metric) plus every 95% interval of
``sb3-crowd eval --json`` (:func:`sb3_crowd.evaluation.json_row`). The two alternate, ``--repeats``
times each in the order ABBA..., so both see the same machine load; the ratio is of the medians. Goal: all metrics on
the 500 test cases under 60 s for SARL.

    python benchmarks/bench_eval.py [--model sarl-invisible] [--episodes 500] [--repeats 4]

Writes ``results/eval_benchmark.md``.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import time


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"{one:.1f} / {five:.1f}"


def busiest(n: int = 5) -> str:
    """The processes using most CPU now (their command names), to say what else ran."""
    try:
        out = subprocess.run(["ps", "-eo", "pcpu,comm", "--sort=-pcpu"], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "n/a"
    rows = [line.split(None, 1) for line in out.stdout.splitlines()[1 : n + 1]]
    return ", ".join(f"{r[1].strip()} {r[0]}%" for r in rows if len(r) == 2)


def components(metrics, keys, episodes: int = 500, steps: int = 100, humans: int = 5, repeats: int = 5) -> dict:
    """What the trajectory metrics add, timed alone (best of ``repeats``, so less sensitive to the
    machine's load): the per-step copies of the world's arrays for ``steps`` steps, and every
    trajectory metric on one ``[episodes, steps + 1, humans]`` batch (every episode as long as the
    time limit: an upper bound)."""
    import numpy as np

    from sb3_crowd.evaluation import Trajectories

    rng = np.random.default_rng(0)
    world = {
        "robot_pos": rng.normal(size=(episodes, 2)),
        "robot_vel": rng.normal(size=(episodes, 2)),
        "human_pos": rng.normal(size=(episodes, humans, 2)),
        "human_vel": rng.normal(size=(episodes, humans, 2)),
    }
    record, measure = [], []
    for _ in range(repeats):
        start = time.perf_counter()
        states = {k: [] for k in world}
        for _ in range(steps + 1):
            for k, v in world.items():
                states[k].append(v.copy())
        stacked = {k: np.stack(v, axis=1) for k, v in states.items()}
        record.append(time.perf_counter() - start)
        tr = Trajectories(
            dt=0.25,
            steps=rng.integers(1, steps + 1, size=episodes),
            event=np.array(["success"] * episodes),
            robot_goal=np.zeros((episodes, 2)),
            robot_radius=np.full(episodes, 0.3),
            human_radius=np.full((episodes, humans), 0.3),
            human_mask=np.ones((episodes, humans), dtype=bool),
            **stacked,
        )
        start = time.perf_counter()
        for k in keys:
            metrics[k].measure(tr)
        measure.append(time.perf_counter() - start)
    return dict(steps=steps, record=min(record), measure=min(measure))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="sarl-invisible", help="model path, shipped name or 'orca'")
    parser.add_argument("--env", default="CrowdNav/CircleCrossing-v0")
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--repeats", type=int, default=4)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (bench_dvl.py's 36 s used 1)")
    parser.add_argument("--results", default="results")
    args = parser.parse_args(argv)

    import torch as th

    from sb3_crowd import evaluation
    from sb3_crowd.evaluation import METRICS, evaluate, json_row, register_metric, unregister_metric
    from sb3_crowd.visualize import resolve_policy

    th.set_num_threads(args.threads)
    spec = resolve_policy(args.model)
    trajectory = [k for k, m in METRICS.items() if m.measure is not None]

    def paper_only() -> dict:
        saved = [unregister_metric(k) for k in trajectory]
        try:
            start, cpu = time.perf_counter(), time.process_time()
            m = evaluate(spec.policy, args.env, args.episodes, progress=False, **spec.overrides)
            return dict(evaluate=time.perf_counter() - start, intervals=0.0, cpu=time.process_time() - cpu, metrics=m)
        finally:
            for metric in saved:  # they were the last entries: the registry order is unchanged
                register_metric(metric)

    def all_metrics() -> dict:
        start, cpu = time.perf_counter(), time.process_time()
        m = evaluate(spec.policy, args.env, args.episodes, progress=False, **spec.overrides)
        mid = time.perf_counter()
        row = json_row(m)
        end = time.perf_counter()
        return dict(evaluate=mid - start, intervals=end - mid, cpu=time.process_time() - cpu, metrics=m, row=row)

    parts = components(METRICS, trajectory)
    print(
        f"components on a [500, {parts['steps']}, 5] batch: recording {parts['record']:.3f} s, "
        f"trajectory metrics {parts['measure']:.3f} s",
        flush=True,
    )
    runs = {"paper metrics": [], "all metrics": []}
    loads = [load()]
    others = [busiest()]
    for i in range(args.repeats):
        order = [("paper metrics", paper_only), ("all metrics", all_metrics)]
        for name, fn in order if i % 2 == 0 else order[::-1]:  # ABBA: a load trend hits both alike
            r = fn()
            r["total"] = r["evaluate"] + r["intervals"]
            runs[name].append(r)
            loads.append(load())
            print(
                f"repeat {i + 1} {name}: evaluate {r['evaluate']:.1f} s + intervals {r['intervals']:.1f} s "
                f"= {r['total']:.1f} s, CPU {r['cpu']:.1f} s (load {loads[-1]})",
                flush=True,
            )
        others.append(busiest())
    paper, full = runs["paper metrics"], runs["all metrics"]
    same = all(
        {k: r["metrics"][k] for k in evaluation.ROW_KEYS} == {k: paper[0]["metrics"][k] for k in evaluation.ROW_KEYS}
        for r in paper + full
    )
    med = {name: statistics.median(r["total"] for r in rs) for name, rs in runs.items()}
    ratio = med["all metrics"] / med["paper metrics"]
    cpu = {name: statistics.median(r["cpu"] for r in rs) for name, rs in runs.items()}
    cpu_ratio = cpu["all metrics"] / cpu["paper metrics"]
    print(
        f"median: paper metrics {med['paper metrics']:.1f} s, all metrics {med['all metrics']:.1f} s, "
        f"ratio {ratio:.2f}; CPU {cpu['paper metrics']:.1f} s vs {cpu['all metrics']:.1f} s, ratio {cpu_ratio:.2f}; "
        f"paper row identical: {same}"
    )

    command = "python benchmarks/bench_eval.py " + " ".join(sys.argv[1:] if argv is None else argv)
    md = [
        "# Evaluation speed: the paper's metrics only vs all metrics (side by side in one run)",
        "",
        f"Command: `{command.strip()}`",
        "",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, shared: other engineers' "
        "tests and trainings ran on it at the same time, so the seconds are noisy and the ratio (the two "
        f"variants alternate) is the number to read. Load average (1 / 5 min) before and after each run: "
        f"{', '.join(loads)}. Busiest processes at the start and after each repeat: " + "; ".join(others) + ".",
        "",
        f"Model: {args.model} on {args.env}, {args.episodes} test cases, all worlds batched, torch threads "
        f'{args.threads}. "paper metrics": the registry without its trajectory metrics (nothing recorded, no '
        'intervals); "all metrics": every metric, trajectories recorded, and the 95% intervals of '
        "`sb3-crowd eval --json`. The paper's row is identical in every run: " + ("yes" if same else "**no**") + ".",
        "",
        "| variant | run | evaluate (s) | intervals (s) | total (s) | CPU time of this process (s) |",
        "|---|---|---|---|---|---|",
    ]
    for name, rs in runs.items():
        for i, r in enumerate(rs):
            md.append(
                f"| {name} | {i + 1} | {r['evaluate']:.1f} | {r['intervals']:.1f} | {r['total']:.1f} | {r['cpu']:.1f} |"
            )
    md += [
        "",
        f"The parts alone (best of 5, less sensitive to the load): copying the world's arrays every step for "
        f"{parts['steps']} steps {parts['record']:.3f} s; every trajectory metric on a [500 episodes, "
        f"{parts['steps'] + 1} states, 5 humans] batch (every episode as long as the time limit) "
        f"{parts['measure']:.3f} s; the intervals: the column above.",
        "",
        f"Median wall-clock: paper metrics {med['paper metrics']:.1f} s, all metrics {med['all metrics']:.1f} s: "
        f"**{ratio:.2f}×**. Median CPU time (less sensitive to the other processes): "
        f"{cpu['paper metrics']:.1f} s vs {cpu['all metrics']:.1f} s: **{cpu_ratio:.2f}×**. "
        f"Goal, all metrics under 60 s: {'met' if med['all metrics'] < 60 else 'not met'} in wall-clock on this "
        f"loaded machine, {'met' if cpu['all metrics'] < 60 else 'not met'} in CPU time.",
        "",
    ]
    reference = os.path.join(args.results, "dvl_benchmark.json")
    if os.path.isfile(reference) and args.model == "sarl-invisible" and args.episodes == 500:
        import json

        with open(reference) as f:
            before = json.load(f)["evaluation"]["seconds"]
        md += [
            f"For scale: `dvl_benchmark.md` timed the same evaluation with the paper's metrics at {before:.1f} s "
            f"(an earlier commit, a less loaded machine); at this run's ratio, all metrics would take "
            f"{before * ratio:.1f} s there (an extrapolation, not a measurement).",
            "",
        ]
    os.makedirs(args.results, exist_ok=True)
    with open(os.path.join(args.results, "eval_benchmark.md"), "w") as f:
        f.write("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
