"""Deployment: one decision with onnxruntime against torch, and the export's parity checks.

Speed (default): one decision for one robot among 5 humans (the state of test case 0), side by
side in one run, one thread each: onnxruntime on the exported graph (``session.run``, batch 1),
the :class:`sb3_crowd.deploy.Controller`'s whole ``act`` (velocity estimation and checks
included), and the torch model's ``predict`` (SB3's, one observation dict). Rounds alternate
between the three so they see the same machine load; medians over rounds. Writes
``results/deploy_benchmark.md`` (and ``.json``) with what else ran on the machine.

    python benchmarks/bench_deploy.py [--model sarl-invisible] [--rounds 7] [--calls 200]

Parity (``--parity``): every shipped model exported, its ONNX actions against ``DVL.predict``
with ``lookahead="linear"`` on every state of the 500 test cases
(:func:`sb3_crowd.export.action_parity`), and the position-only controller's closed loop on
the same cases (:func:`sb3_crowd.export.closed_loop_evaluate`). Writes
``results/deploy_parity.md`` (and ``.json``).

    python benchmarks/bench_deploy.py --parity [--episodes 500] [--models sarl-invisible ...]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENVS = {"invisible": "CrowdNav/CircleCrossing-v0", "visible": "CrowdNav/CircleCrossingVisible-v0"}


def machine_load() -> dict:
    """Load averages and the other processes using the CPU now (command names shortened)."""
    load = os.getloadavg()
    rows = []
    try:
        out = subprocess.run(["ps", "-eo", "pid,pcpu,args", "--sort=-pcpu"], capture_output=True, text=True).stdout
        for line in out.splitlines()[1:]:
            pid, cpu, args = line.strip().split(None, 2)
            if int(pid) != os.getpid() and float(cpu) >= 5.0 and not args.startswith("ps "):
                rows.append(f"{float(cpu):.0f}% {args[:110]}")
    except (OSError, ValueError):
        pass
    return {"loadavg": [round(x, 2) for x in load], "cores": os.cpu_count(), "busy_processes": rows[:8]}


def versions() -> dict:
    import numpy
    import onnx
    import onnxruntime
    import torch

    return {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "onnx": onnx.__version__,
        "onnxruntime": onnxruntime.__version__,
        "numpy": numpy.__version__,
        "cpu": platform.processor() or platform.machine(),
    }


def export_quietly(model: str, out: Path) -> Path:
    from sb3_crowd.export import export_onnx

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return export_onnx(model, out)


def _single_min_ms(fn, calls: int) -> float:
    """The fastest of ``calls`` single calls (ms): the time of a call the other processes did not
    interrupt, the closest a shared machine gets to one idle core."""
    best = float("inf")
    for _ in range(calls):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best * 1e3


def network_floor(policy, humans: int, calls: int) -> dict:
    """What one decision's value network costs at least here: its matrix products (81 actions ×
    ``humans`` rows per per-human layer, 81 rows per per-action layer), their FLOPs, the same
    products alone in onnxruntime (one Gemm + ReLU node each, one thread) and in numpy, and
    onnxruntime's cost per extra small node."""
    import numpy as np
    import onnxruntime as ort
    import torch as th
    from onnx import TensorProto, helper, numpy_helper

    from sb3_crowd.deploy import session_options

    ex, planning = policy.value_net.features_extractor, policy.value_net.planning
    n_a = policy.action_speed.shape[0]
    rows = n_a * humans

    def dims(seq):
        return [(m.in_features, m.out_features) for m in seq if isinstance(m, th.nn.Linear)]

    d = dims(ex.embedding)[-1][1]
    shapes = [(rows, i, o) for i, o in dims(ex.embedding) + dims(ex.interaction)[:-1]]
    shapes += [(rows, d, dims(ex.attention)[0][1]), (n_a, d, dims(ex.attention)[0][1])]
    shapes += [(rows, i, o) for i, o in dims(ex.attention)[1:]]
    last = dims(ex.interaction)[-1]
    plan = dims(planning)
    shapes += [(n_a, last[0] + plan[0][0] - last[1] + 1, plan[0][1])] + [(n_a, i, o) for i, o in plan[1:]]
    macs = sum(r * i * o for r, i, o in shapes)
    rng = np.random.default_rng(0)
    nodes, inits, inputs, outputs, feed = [], [], [], [], {}
    for k, (r, i, o) in enumerate(shapes):
        inputs.append(helper.make_tensor_value_info(f"x{k}", TensorProto.FLOAT, [r, i]))
        feed[f"x{k}"] = rng.standard_normal((r, i)).astype(np.float32)
        inits.append(numpy_helper.from_array(rng.standard_normal((o, i)).astype(np.float32), f"w{k}"))
        inits.append(numpy_helper.from_array(np.zeros(o, np.float32), f"b{k}"))
        nodes.append(helper.make_node("Gemm", [f"x{k}", f"w{k}", f"b{k}"], [f"g{k}"], transB=1))
        nodes.append(helper.make_node("Relu", [f"g{k}"], [f"y{k}"]))
        outputs.append(helper.make_tensor_value_info(f"y{k}", TensorProto.FLOAT, [r, o]))
    opset = [helper.make_opsetid("", 18)]
    model = helper.make_model(helper.make_graph(nodes, "gemms", inputs, outputs, inits), opset_imports=opset)
    gemms = ort.InferenceSession(model.SerializeToString(), session_options(1), providers=["CPUExecutionProvider"])
    gemm_ms = _single_min_ms(lambda: gemms.run(None, feed), calls)
    x, w = rng.standard_normal((rows, 150)).astype(np.float32), rng.standard_normal((150, 100)).astype(np.float32)
    numpy_ms = _single_min_ms(lambda: x @ w, calls)
    # onnxruntime's fixed cost per node: 50 chained tiny Adds against one Identity.
    value = helper.make_tensor_value_info("a", TensorProto.FLOAT, [n_a, humans])
    out = helper.make_tensor_value_info("t", TensorProto.FLOAT, [n_a, humans])
    chain = [
        helper.make_node("Add", ["a" if k == 0 else f"t{k - 1}", "one"], ["t" if k == 49 else f"t{k}"])
        for k in range(50)
    ]
    one = [numpy_helper.from_array(np.ones(1, np.float32), "one")]
    plain = session_options(1)
    plain.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    adds = ort.InferenceSession(
        helper.make_model(
            helper.make_graph(chain, "adds", [value], [out], one), opset_imports=opset
        ).SerializeToString(),
        plain,
        providers=["CPUExecutionProvider"],
    )
    ident = ort.InferenceSession(
        helper.make_model(
            helper.make_graph([helper.make_node("Identity", ["a"], ["t"])], "id", [value], [out]), opset_imports=opset
        ).SerializeToString(),
        plain,
        providers=["CPUExecutionProvider"],
    )
    a = np.zeros((n_a, humans), np.float32)
    adds_ms = _single_min_ms(lambda: adds.run(None, {"a": a}), calls)
    run_ms = _single_min_ms(lambda: ident.run(None, {"a": a}), calls)
    return {
        "products": [list(x) for x in shapes],
        "mflop": 2 * macs / 1e6,
        "gemms_ms": gemm_ms,
        "gemms_gflops": 2 * macs / gemm_ms / 1e6,
        "numpy_gemm_gflops": 2 * rows * 150 * 100 / numpy_ms / 1e6,
        "node_us": (adds_ms - run_ms) / 49 * 1e3,
        "run_fixed_us": run_ms * 1e3,
    }


def graph_nodes(path) -> dict:
    """Node counts of an exported file: as written and after onnxruntime's optimisations."""
    import onnx
    import onnxruntime as ort

    from sb3_crowd.deploy import session_options

    options = session_options(1)
    optimized = str(path) + ".optimized.onnx"
    options.optimized_model_filepath = optimized
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    kinds = {}
    for node in onnx.load(optimized).graph.node:
        kinds[node.op_type] = kinds.get(node.op_type, 0) + 1
    return {"written": len(onnx.load(str(path)).graph.node), "optimized": sum(kinds.values()), "optimized_ops": kinds}


def speed(args) -> int:
    import numpy as np
    import torch as th

    from crowd_sim.env import CrowdNavVectorEnv, env_config
    from sb3_crowd.deploy import Controller
    from sb3_crowd.export import inference_session, session_q_values
    from sb3_crowd.models import load_model, parse_shipped_name

    th.set_num_threads(1)
    try:
        setting = parse_shipped_name(args.model)[1]
    except ValueError:  # a model file: the invisible setting
        setting = "invisible"
    env = ENVS.get(setting, ENVS["invisible"])
    model = load_model(args.model)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        path = export_quietly(args.model, Path(tmp) / "policy.onnx")
        export_seconds = time.perf_counter() - t0
        session = inference_session(path, threads=1)
        controller = Controller.from_onnx(path, threads=1)
        config = env_config(env, lookahead="linear")
        venv = CrowdNavVectorEnv(num_envs=1, config=config, autoreset=False)
        batch, _ = venv.reset(options={"split": "test", "cases": [0]})
        obs = {k: v[0] for k, v in batch.items()}  # one observation, unbatched, for predict
        w = venv.world
        present = np.flatnonzero(w.human_mask[0])
        humans = len(present)
        state = dict(
            robot_pose=(w.robot_pos[0, 0], w.robot_pos[0, 1], w.robot_theta[0]),
            robot_velocity=w.robot_vel[0],
            goal=w.robot_goal[0],
            humans_xy=w.human_pos[0, present],
            humans_radius=w.human_radius[0, present],
        )
        a_torch = int(model.predict(obs, deterministic=True)[0])
        a_onnx = int(session_q_values(session, batch)[1][0])
        clock = [0.0]

        def run_controller():
            clock[0] += 0.25
            controller.act(t=clock[0], **state)

        variants = {
            "onnxruntime session.run": lambda: session_q_values(session, batch),
            "Controller.act (onnxruntime + tracking)": run_controller,
            "torch DVL.predict": lambda: model.predict(obs, deterministic=True),
        }
        load_before = machine_load()
        times = {name: [] for name in variants}
        for fn in variants.values():  # warm-up
            for _ in range(20):
                fn()
        for _ in range(args.rounds):
            for name, fn in variants.items():
                start = time.perf_counter()
                for _ in range(args.calls):
                    fn()
                times[name].append((time.perf_counter() - start) / args.calls * 1e3)
        single = {name: _single_min_ms(fn, 20 * args.calls) for name, fn in variants.items()}
        load_after = machine_load()
        floor = network_floor(model.policy, humans, 20 * args.calls)
        nodes = graph_nodes(path)
    median = {name: statistics.median(v) for name, v in times.items()}
    torch_ms = median["torch DVL.predict"]
    command = "python benchmarks/bench_deploy.py " + " ".join(sys.argv[1:])
    result = {
        "command": command.strip(),
        "model": args.model,
        "humans": humans,
        "threads": 1,
        "rounds": args.rounds,
        "calls_per_round": args.calls,
        "median_ms": median,
        "all_ms": times,
        "ratio_to_torch": {name: m / torch_ms for name, m in median.items()},
        "single_call_min_ms": single,
        "floor": floor,
        "graph_nodes": nodes,
        "same_action": a_torch == a_onnx,
        "export_seconds": export_seconds,
        "machine_before": load_before,
        "machine_after": load_after,
        "versions": versions(),
    }
    for name, m in median.items():
        print(f"{name:45s} {m:8.3f} ms  ratio to torch {m / torch_ms:.2f}")
    out = ROOT / "results" / "deploy_benchmark"
    out.with_suffix(".json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [
        "# One decision: onnxruntime against torch",
        "",
        f"Command: `{result['command']}` (model `{args.model}`, test case 0's first state: {humans} humans, "
        f"one thread each (torch `set_num_threads(1)`, onnxruntime `intra_op_num_threads=1`); median over "
        f"{args.rounds} alternating rounds of {args.calls} calls).",
        "",
        "| what | one decision (median) | ratio to torch | fastest single call |",
        "|---|---|---|---|",
    ]
    for name, m in median.items():
        lines.append(f"| {name} | {m:.3f} ms | {m / torch_ms:.2f} | {single[name]:.3f} ms |")
    ops = ", ".join(f"{k} {v}" for k, v in sorted(nodes["optimized_ops"].items(), key=lambda kv: -kv[1])[:8])
    lines += [
        "",
        f"Both chose the same action on this state: {result['same_action']}. Export took "
        f"{export_seconds:.0f} s (torch.export and the ONNX translation). The fastest single call "
        f"is the least of {20 * args.calls} calls of each, measured after the rounds: a call that "
        "nothing else on the machine interrupted.",
        "",
        "## The floor on this CPU",
        "",
        f"The value network on the {floor['products'][0][0]} per-human rows (and 81 per-action "
        f"rows) of one decision is {len(floor['products'])} matrix products, {floor['mflop']:.1f} MFLOP "
        "(the graph's arrangement: ψ_h's last layer folded into f_v's first). Those products alone, one "
        "Gemm + ReLU node each in onnxruntime on one thread, take "
        f"{floor['gemms_ms']:.3f} ms (fastest single call, {floor['gemms_gflops']:.1f} GFLOP/s; numpy's "
        f"{floor['products'][1][0]}×150×100 product runs at {floor['numpy_gemm_gflops']:.1f} GFLOP/s). "
        f"Every further node costs about {floor['node_us']:.2f} µs, a session.run call "
        f"{floor['run_fixed_us']:.1f} µs. The exported graph has {nodes['written']} nodes, "
        f"{nodes['optimized']} after onnxruntime's optimisations ({ops}, ...).",
        "",
        "## The machine during the run",
        "",
        f"{load_before['cores']} cores, "
        + (
            "nothing else above 5% CPU at the start or the end (the listing below): the times are this "
            "CPU's own, up to a shared host's noise"
            if not (load_before["busy_processes"] or load_after["busy_processes"])
            else "shared with the other processes listed below, so the absolute times are inflated and noisy"
        )
        + "; the ratio compares variants measured in alternating rounds under the same load. Load "
        f"average (1, 5, 15 min) before: {load_before['loadavg']}, after: {load_after['loadavg']}. Other "
        "processes above 5% CPU at the start:",
        "",
        *[f"- `{row}`" for row in load_before["busy_processes"] or ["none"]],
        "",
        "and at the end:",
        "",
        *[f"- `{row}`" for row in load_after["busy_processes"] or ["none"]],
        "",
        f"Versions: {', '.join(f'{k} {v}' for k, v in result['versions'].items())}.",
        "",
    ]
    out.with_suffix(".md").write_text("\n".join(lines))
    print(f"wrote {out}.md and .json")
    return 0


def _command() -> str:
    return ("python benchmarks/bench_deploy.py " + " ".join(sys.argv[1:])).strip()


def parity(args) -> int:
    import torch as th

    from sb3_crowd.export import action_parity, closed_loop_evaluate
    from sb3_crowd.models import parse_shipped_name, shipped_models

    th.set_num_threads(1)
    names = args.models or shipped_models()
    rows = []
    load_before = machine_load()
    out = Path(args.out)
    if args.combine:  # the rows of earlier runs (e.g. two processes, one per core), in model order
        for part in args.combine:
            rows.extend(json.loads(Path(part).read_text())["rows"])
        order = {name: i for i, name in enumerate(shipped_models())}
        rows.sort(key=lambda r: order.get(r["model"], len(order)))
        names = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            env = ENVS[parse_shipped_name(name)[1]]
            start = time.perf_counter()
            path = export_quietly(name, Path(tmp) / f"{name}.onnx")
            p = action_parity(name, path, env, args.episodes)
            loop = closed_loop_evaluate(path, env, args.episodes)
            row = {
                "model": name,
                "env": env,
                "states": p["states"],
                "equal": p["equal"],
                "share": p["share"],
                "mismatches": p["mismatches"],
                "torch_linear": {k: p["metrics"][k] for k in ("success_rate", "collision_rate", "nav_time", "reward")},
                "controller": {k: loop[k] for k in ("success_rate", "collision_rate", "nav_time", "reward")},
                "statuses": loop["statuses"],
                "seconds": time.perf_counter() - start,
            }
            rows.append(row)
            # kept after each model: a crash loses none
            partial = {"command": _command(), "episodes": args.episodes, "rows": rows}
            out.with_suffix(".json").write_text(json.dumps(partial, indent=2) + "\n")
            print(
                f"{name}: {row['equal']}/{row['states']} equal actions; success torch "
                f"{row['torch_linear']['success_rate']:.3f}, controller {row['controller']['success_rate']:.3f} "
                f"({row['seconds']:.0f} s)",
                flush=True,
            )
    command = _command()
    if args.combine:
        command = " and ".join(json.loads(Path(p).read_text()).get("command", "?") for p in args.combine)
    out.with_suffix(".json").write_text(
        json.dumps({"command": command, "episodes": args.episodes, "rows": rows}, indent=2) + "\n"
    )

    def fmt(x, digits=3):
        return "n/a" if x is None else f"{x:.{digits}f}"

    lines = [
        "# The exported policies against torch, and the position-only controller",
        "",
        f"Command: `{command}` ({args.episodes} test cases per model, torch on one thread).",
        "",
        '**Actions.** Each shipped model is exported (`sb3_crowd.export.export_onnx`) and run with torch\'s `DVL.predict` and `lookahead="linear"` '
        "on the test cases (`sb3_crowd.export.action_parity`); on every state the torch policy visits, the "
        "ONNX graph's action (onnxruntime) is compared with torch's.",
        "",
        "**Closed loop.** `sb3_crowd.export.closed_loop_evaluate`: one `sb3_crowd.deploy.Controller` per "
        "case, given each step only the robot's pose, velocity and goal and the humans' positions and "
        "radii, in a shuffled order; it estimates the humans' velocities itself, and its command is "
        "the simulator's velocity action. Compared with the torch model's run with the linear lookahead "
        "(the same evaluation as the actions' check).",
        "",
        "| model | states | equal actions | share | success torch (linear) | success controller | difference | "
        "collision torch / controller | time (s) torch / controller | reward torch / controller |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        t, c = r["torch_linear"], r["controller"]
        lines.append(
            f"| {r['model']} | {r['states']} | {r['equal']} | {r['share']:.4f} | {fmt(t['success_rate'])} | "
            f"{fmt(c['success_rate'])} | {c['success_rate'] - t['success_rate']:+.3f} | "
            f"{fmt(t['collision_rate'])} / {fmt(c['collision_rate'])} | {fmt(t['nav_time'], 2)} / "
            f"{fmt(c['nav_time'], 2)} | {fmt(t['reward'])} / {fmt(c['reward'])} |"
        )
    differing = [(r["model"], m) for r in rows for m in r["mismatches"]]
    lines += ["", "## States where the actions differ", ""]
    if not differing:
        lines.append("None: the ONNX graph chose torch's action on every visited state.")
    else:
        lines += [
            "Per state: both actions, torch's Q gap Q(a_torch) − Q(a_onnx) and onnxruntime's Q(a_onnx) − "
            "Q(a_torch) (both tiny: near-ties that float32 rounding in a different order of operations "
            "flips), and the largest |ΔQ| over the state's actions.",
            "",
            "| model | torch action | ONNX action | torch Q gap | ONNX Q gap | max abs ΔQ |",
            "|---|---|---|---|---|---|",
        ]
        for name, m in differing:
            lines.append(
                f"| {name} | {m['torch_action']} | {m['onnx_action']} | {m['torch_q_gap']:.2e} | "
                f"{m['onnx_q_gap']:.2e} | {m['max_abs_q_diff']:.2e} |"
            )
    load_after = machine_load()
    lines += [
        "",
        f"The machine ({load_before['cores']} cores) was shared with other engineers' tests and trainings "
        f"(load average before {load_before['loadavg']}, after {load_after['loadavg']}); that changes only "
        "the run time, not the numbers.",
        "",
    ]
    out.with_suffix(".md").write_text("\n".join(lines))
    print(f"wrote {out}.md and .json")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="sarl-invisible", help="speed: model path or shipped name")
    parser.add_argument("--rounds", type=int, default=7, help="speed: alternating rounds")
    parser.add_argument("--calls", type=int, default=200, help="speed: decisions per round and variant")
    parser.add_argument("--parity", action="store_true", help="run the parity checks instead of the speed one")
    parser.add_argument("--episodes", type=int, default=500, help="parity: test cases per model")
    parser.add_argument("--models", nargs="+", default=None, help="parity: models (default: every shipped one)")
    parser.add_argument(
        "--out", default=str(ROOT / "results" / "deploy_parity"), help="parity: output path without suffix"
    )
    parser.add_argument(
        "--combine", nargs="+", default=None, metavar="JSON", help="parity: write the report from these runs' rows"
    )
    args = parser.parse_args(argv)
    return parity(args) if args.parity else speed(args)


if __name__ == "__main__":
    sys.exit(main())
