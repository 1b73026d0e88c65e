"""The lookahead in float32 and in bfloat16, side by side in one run (DVL's ``lookahead_precision``).

For each model (the shipped SARL models by default), with torch on 1 and on 2 threads and
repetitions alternating between the two precisions (so both see the same machine load):

- ``decision``: the lookahead of 32 val observations (32 x 81 next states x 5 humans, one chunk of
  a training step's action selection): ``policy.q_values``, ms per call;
- ``validation``: a whole validation, the val cases run to the end (``sb3_crowd.evaluation.evaluate``),
  in seconds, with its metrics in each precision;
- ``agreement``: the share of the validation's float32 states on which the bfloat16 lookahead picks
  the same action, and the largest difference of their values;
- ``rl``: a stretch of deep V-learning from the model's weights (the recipe's 32 worlds, batch 256,
  2 updates per step, ε 0.05, no imitation), split into the time of action selection and of the
  gradient updates: what a training run saves is the action selection's share, not the decision's.

    python benchmarks/bench_lookahead_precision.py [--models sarl-invisible sarl-visible] [--repeats 3]

Writes ``results/lookahead_precision.json`` and ``results/lookahead_precision.md``, with what else
ran on the machine.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_deploy import machine_load, versions  # noqa: E402

PRECISIONS = ("float32", "bfloat16")


def _env_of(name: str) -> str:
    """The env id a shipped model was trained on (its metadata)."""
    import json

    from sb3_crowd.models import resolve_model_path

    return json.loads(resolve_model_path(name).with_suffix(".json").read_text())["env"]


def states_of(model, env_id: str, cases: int):
    """The observations of ``cases`` val episodes run greedily in float32, in batches of 32."""
    import numpy as np
    import torch as th

    from crowd_sim.env import CrowdNavVectorEnv
    from sb3_crowd.evaluation import env_config

    venv = CrowdNavVectorEnv(num_envs=cases, config=env_config(env_id), autoreset=False)
    obs, _ = venv.reset(options={"split": "val", "cases": np.arange(cases)})
    done = np.zeros(cases, bool)
    batches = []
    while not done.all():
        live = {k: th.as_tensor(v[~done]) for k, v in obs.items()}
        batches.append(live)
        actions, _ = model.policy.predict({k: v[~done] for k, v in obs.items()}, deterministic=True)
        full = np.zeros(cases, np.int64)
        full[~done] = actions
        obs, _, term, trunc, _ = venv.step(full)
        done |= term | trunc
    return batches


def agreement(policy, batches) -> dict:
    """How often, and by how much, bfloat16's lookahead departs from float32's on ``batches``."""
    import torch as th

    same = total = 0
    worst = 0.0
    with th.no_grad():
        for obs in batches:
            q32 = policy.q_values(obs)
            with policy.value_net.lookahead_precision("bfloat16"):
                q16 = policy.q_values(obs)
            same += int((q32.argmax(1) == q16.argmax(1)).sum())
            total += q32.shape[0]
            worst = max(worst, float((q32 - q16).abs().max()))
    return {"states": total, "same_action": same / total, "max_abs_q_difference": worst}


def rl_stretch(name: str, env_id: str, precision: str, steps: int) -> dict:
    """Seconds of action selection and of gradient updates over ``steps`` batched env steps."""
    from sb3_crowd.dvl.dvl import DVL
    from sb3_crowd.models import load_model
    from sb3_crowd.vec_env import make_crowd_vec_env

    venv = make_crowd_vec_env(env_id, n_envs=32, seed=1)
    model = DVL(
        "SARLPolicy",
        venv,
        il_episodes=0,
        batch_size=256,
        gradient_steps=2,
        buffer_size=200_000,
        exploration_initial_eps=0.05,
        exploration_final_eps=0.05,
        averaging_tau=0.005,
        lookahead_precision=precision,
        seed=0,
    )
    model.policy.load_state_dict(load_model(name).policy.state_dict(), strict=False)
    clock = {"action selection": 0.0, "gradient updates": 0.0}
    predict, train = model.policy.predict, model.train

    def timed(fn, key):
        def wrapper(*args, **kwargs):
            start = time.perf_counter()
            out = fn(*args, **kwargs)
            clock[key] += time.perf_counter() - start
            return out

        return wrapper

    model.policy.predict = timed(predict, "action selection")
    model.train = timed(train, "gradient updates")
    start = time.perf_counter()
    model.learn(steps * 32)
    clock["whole stretch"] = time.perf_counter() - start
    return clock


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", nargs="+", default=["sarl-invisible", "sarl-visible"])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=500, help="val cases of a validation")
    parser.add_argument("--rl-steps", type=int, default=200, help="batched env steps of the RL stretch")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--results", default="results")
    args = parser.parse_args(argv)

    import torch as th

    from sb3_crowd.callbacks import write_json_atomic
    from sb3_crowd.evaluation import HEADLINE_KEYS, evaluate
    from sb3_crowd.models import load_model

    load_before = machine_load()
    rows, metrics, agree = [], {}, {}
    for name in args.models:
        env_id = _env_of(name)
        model = load_model(name)
        policy = model.policy
        policy.set_training_mode(False)
        th.set_num_threads(max(args.threads))
        batches = states_of(model, env_id, 32)
        chunk = batches[0]
        agree[name] = agreement(policy, states_of(model, env_id, args.episodes))
        times: dict = {}
        for threads in args.threads:
            th.set_num_threads(threads)
            for rep in range(args.repeats):
                for precision in PRECISIONS:
                    with policy.value_net.lookahead_precision(precision), th.no_grad():
                        policy.q_values(chunk)  # warm-up
                        start = time.perf_counter()
                        for _ in range(20):
                            policy.q_values(chunk)
                        times.setdefault(("decision", precision, threads), []).append(
                            (time.perf_counter() - start) / 20
                        )
                        start = time.perf_counter()
                        m = evaluate(model, env_id, args.episodes, split="val", progress=False)
                        times.setdefault(("validation", precision, threads), []).append(time.perf_counter() - start)
                    metrics.setdefault(name, {})[precision] = {k: m[k] for k in HEADLINE_KEYS}
                    rl = rl_stretch(name, env_id, precision, args.rl_steps)
                    for part, seconds in rl.items():
                        times.setdefault((f"rl: {part}", precision, threads), []).append(seconds)
                    print(
                        f"{name} threads {threads} rep {rep} {precision}: decision "
                        f"{times[('decision', precision, threads)][-1] * 1e3:.1f} ms, validation "
                        f"{times[('validation', precision, threads)][-1]:.1f} s, RL stretch {rl['whole stretch']:.1f} s",
                        flush=True,
                    )
        for (what, precision, threads), values in sorted(times.items()):
            if precision != "float32":
                continue
            t32, t16 = statistics.median(values), statistics.median(times[(what, "bfloat16", threads)])
            scale, unit = (1e3, "ms") if what == "decision" else (1.0, "s")
            rows.append(
                dict(
                    model=name,
                    what=what,
                    threads=threads,
                    float32=t32 * scale,
                    bfloat16=t16 * scale,
                    unit=unit,
                    speedup=t32 / t16,
                )
            )
    result = dict(
        command="python benchmarks/bench_lookahead_precision.py " + " ".join(argv or sys.argv[1:]),
        versions=versions(),
        repeats=args.repeats,
        episodes=args.episodes,
        rl_steps=args.rl_steps,
        rows=rows,
        validation_metrics=metrics,
        agreement=agree,
        machine_before=load_before,
        machine_after=machine_load(),
    )
    os.makedirs(args.results, exist_ok=True)
    write_json_atomic(os.path.join(args.results, "lookahead_precision.json"), result)
    lines = [
        "# The lookahead in float32 and in bfloat16",
        "",
        f"Command: `{result['command']}` (medians of {args.repeats} repetitions alternating between the precisions; "
        f"torch {result['versions']['torch']}, {result['versions']['cpu']}). bfloat16 runs the hidden layers of the "
        "value network under `torch.autocast`; the attention scores and V stay in float32 "
        "(`ValueNetwork.lookahead_precision`, DVL's `lookahead_precision`).",
        "",
        f"Machine load before: {load_before['loadavg']} ({'; '.join(load_before['busy_processes']) or 'nothing else busy'}); "
        f"after: {result['machine_after']['loadavg']}.",
        "",
        "| model | what | torch threads | float32 | bfloat16 | speed-up |",
        "|---|---|---|---|---|---|",
    ]
    labels = {
        "decision": "one lookahead chunk (32 obs x 81 actions)",
        "validation": f"one validation ({args.episodes} val cases)",
    }
    for r in rows:
        what = labels.get(r["what"], f"{r['what']} ({args.rl_steps} steps x 32 worlds)")
        lines.append(
            f"| {r['model']} | {what} | {r['threads']} | {r['float32']:.1f} {r['unit']} | "
            f"{r['bfloat16']:.1f} {r['unit']} | {r['speedup']:.2f}x |"
        )
    lines += [
        "",
        "Validation metrics on the val cases (success / collision / time / reward), and how often the two agree:",
        "",
    ]
    lines += ["| model | float32 | bfloat16 | same action (states) | largest Q difference |", "|---|---|---|---|---|"]
    for name in args.models:
        cells = []
        for precision in PRECISIONS:
            m = metrics[name][precision]
            cells.append(
                f"{m['success_rate']:.3f} / {m['collision_rate']:.3f} / {m['nav_time']:.2f} s / {m['reward']:.4f}"
            )
        a = agree[name]
        lines.append(
            f"| {name} | {cells[0]} | {cells[1]} | {a['same_action']:.3f} ({a['states']}) | {a['max_abs_q_difference']:.4f} |"
        )
    lines.append("")
    with open(os.path.join(args.results, "lookahead_precision.md"), "w") as f:
        f.write("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
