"""The cost of one SARL decision against the bare forward pass of its network, side by side.

One decision = the one-step lookahead over the 81 actions: propagate the robot by each action,
the reward of each, V on the 81 next joint states, argmax of R + γ^{dt·v_pref} V. Measured on the
first state of test case 0 (5 humans), one thread everywhere, rounds alternating between the
variants (so they share the machine's load), medians and minima over rounds:

- ``torch bare forward``: the network's layers alone (φ_e, ψ_h, ψ_α and the softmax pooling,
  f_v) on the 81 lookahead states' joint states, built beforehand: what any implementation of
  the decision must at least compute;
- ``torch value_net on the 81 next observations``: the same plus the robot-centric transform;
- ``torch DVL.predict``: one whole decision (observation dict in, action out);
- ``torch DVL.predict, generic path``: the same decision through SB3's observation conversion,
  the humans copied for every action and the value network's ordinary forward (what every
  value network without a lookahead path of its own gets);
- ``onnx bare forward``: the network's layers alone exported to ONNX, in onnxruntime;
- ``onnxruntime session.run`` and ``Controller.act`` on the exported policy
  (:mod:`sb3_crowd.export`, :class:`sb3_crowd.deploy.Controller`).

    python benchmarks/bench_decision.py [--model sarl-invisible] [--rounds 9] [--calls 100]

Writes ``results/decision_benchmark.md`` (and ``.json``): the times, the ratios to the bare
forward pass of the same runtime, and what else ran on the machine.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_deploy import export_quietly, machine_load, versions  # noqa: E402

ENV = "CrowdNav/CircleCrossing-v0"


@contextlib.contextmanager
def generic_path(policy):
    """``policy`` without its decision fast paths: SB3's ``obs_to_tensor`` and the value network's
    forward on the per-action copies of the observation."""
    net = policy.value_net
    net.lookahead_values = lambda *args: None
    policy._crowd_obs_to_tensor = lambda observation: None
    try:
        yield
    finally:
        del net.lookahead_values, policy._crowd_obs_to_tensor


def bare_network(policy):
    """A module ``(joint_state [N, H, 13], self_state [N, 6], mask [N, H]) -> V [N]``: the
    network's layers only, as SARLExtractor and the planning module compute them."""
    import torch as th

    ex, planning = policy.value_net.features_extractor, policy.value_net.planning

    class Bare(th.nn.Module):
        def __init__(self):
            super().__init__()
            self.ex, self.planning = ex, planning

        def forward(self, state, s, mask):
            present = mask > 0.5
            e = self.ex.embedding(state)
            h = self.ex.interaction(e)
            m = mask[..., None]
            mean_e = (e * m).sum(dim=1, keepdim=True) / m.sum(dim=1, keepdim=True).clamp(min=1.0)
            scores = self.ex.attention_scores(e, mean_e).masked_fill(~present, float("-inf"))
            weights = th.where(present, th.softmax(scores, dim=1), th.zeros_like(scores))
            crowd = (weights[..., None] * h).sum(dim=1)
            return self.planning(th.cat([s, crowd], dim=1)).squeeze(-1)

    return Bare().eval()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="sarl-invisible", help="a SARL model path or shipped name")
    parser.add_argument("--rounds", type=int, default=9, help="alternating rounds")
    parser.add_argument("--calls", type=int, default=100, help="calls per round and variant")
    parser.add_argument("--out", default=str(ROOT / "results" / "decision_benchmark"), help="output path, no suffix")
    args = parser.parse_args(argv)

    import numpy as np
    import onnxruntime as ort
    import torch as th

    from crowd_sim.env import CrowdNavVectorEnv, env_config
    from sb3_crowd.deploy import Controller, session_options
    from sb3_crowd.dvl.policies import lookahead_joint_state
    from sb3_crowd.models import load_model

    th.set_num_threads(1)
    model = load_model(args.model)
    policy = model.policy
    policy.set_training_mode(False)
    venv = CrowdNavVectorEnv(num_envs=1, config=env_config(ENV, lookahead="linear"), autoreset=False)
    batch, _ = venv.reset(options={"split": "test", "cases": [0]})
    obs = {k: v[0] for k, v in batch.items()}
    tensors = {k: th.as_tensor(v) for k, v in batch.items()}
    with th.no_grad():
        _, robot_next = policy.next_robot(tensors["robot"])
        state, s = lookahead_joint_state(robot_next, tensors["humans_next"], tensors["humans_mask"])
        n_a, h = robot_next.shape[1], state.shape[1]
        mask = tensors["humans_mask"].expand(n_a, h).contiguous()
        next_obs = policy.lookahead(tensors)["next_obs"]
    bare = bare_network(policy)
    w = venv.world
    present = np.flatnonzero(w.human_mask[0])
    perception = dict(
        robot_pose=(w.robot_pos[0, 0], w.robot_pos[0, 1], w.robot_theta[0]),
        robot_velocity=w.robot_vel[0],
        goal=w.robot_goal[0],
        humans_xy=w.human_pos[0, present],
        humans_radius=w.human_radius[0, present],
    )

    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        path = export_quietly(args.model, Path(tmp) / "policy.onnx")
        bare_path = Path(tmp) / "bare.onnx"
        with th.no_grad():
            th.onnx.export(bare, (state, s, mask), dynamo=True, input_names=["state", "s", "mask"], verbose=False).save(
                str(bare_path)
            )
        session = ort.InferenceSession(str(path), session_options(1), providers=["CPUExecutionProvider"])
        bare_session = ort.InferenceSession(str(bare_path), session_options(1), providers=["CPUExecutionProvider"])
        controller = Controller.from_onnx(path, threads=1)
    feed = {k: batch[k].astype(np.float32) for k in ("robot", "humans", "humans_mask")}
    bare_feed = {"state": state.numpy(), "s": s.numpy(), "mask": mask.numpy()}
    clock = [0.0]

    def act():
        clock[0] += 0.25
        controller.act(t=clock[0], **perception)

    def generic_predict():
        with generic_path(policy):
            return model.predict(obs, deterministic=True)

    def no_grad(fn):
        def call():
            with th.no_grad():
                return fn()

        return call

    variants = {
        "torch bare forward": no_grad(lambda: bare(state, s, mask)),
        "torch value_net on the 81 next observations": no_grad(lambda: policy.value_net(next_obs)),
        "torch DVL.predict": lambda: model.predict(obs, deterministic=True),
        "torch DVL.predict, generic path": generic_predict,
        "onnx bare forward": lambda: bare_session.run(None, bare_feed),
        "onnxruntime session.run": lambda: session.run(None, feed),
        "Controller.act": act,
    }
    actions = {
        "torch": int(model.predict(obs, deterministic=True)[0]),
        "torch generic": int(generic_predict()[0]),
        "onnx": int(session.run(None, feed)[1][0]),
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
    load_after = machine_load()
    median = {k: statistics.median(v) for k, v in times.items()}
    best = {k: min(v) for k, v in times.items()}

    def base(name):
        return "onnx bare forward" if name.startswith(("onnx", "Controller")) else "torch bare forward"

    ratio = {k: median[k] / median[base(k)] for k in variants}
    ratio_min = {k: best[k] / best[base(k)] for k in variants}
    result = {
        "command": (
            "python benchmarks/bench_decision.py " + " ".join(argv if argv is not None else sys.argv[1:])
        ).strip(),
        "model": args.model,
        "humans": int(h),
        "actions": int(n_a),
        "threads": 1,
        "rounds": args.rounds,
        "calls_per_round": args.calls,
        "median_ms": median,
        "min_ms": best,
        "ratio_to_bare_median": ratio,
        "ratio_to_bare_min": ratio_min,
        "all_ms": times,
        "chosen_actions": actions,
        "machine_before": load_before,
        "machine_after": load_after,
        "versions": versions(),
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [
        "# One SARL decision against the bare forward pass of its network",
        "",
        f"Command: `{result['command']}` (model `{args.model}`, test case 0's first state: {h} humans, "
        f"{n_a} actions; one thread everywhere; {args.rounds} alternating rounds of {args.calls} calls, "
        "median and minimum over rounds). The ratio divides by the bare forward pass of the same runtime "
        "(torch or onnxruntime) measured in the same rounds.",
        "",
        "| what | median | min | ratio to bare (median) | ratio to bare (min) |",
        "|---|---|---|---|---|",
    ]
    for k in variants:
        lines.append(f"| {k} | {median[k]:.3f} ms | {best[k]:.3f} ms | {ratio[k]:.2f} | {ratio_min[k]:.2f} |")
    lines += [
        "",
        f"Chosen actions on this state: {actions} (all equal: {len(set(actions.values())) == 1}).",
        "",
        "## The machine during the run",
        "",
        f"{load_before['cores']} cores, shared: the absolute times are inflated by whatever else ran; the "
        "ratios compare variants measured in alternating rounds under the same load (small operations "
        "suffer more from a busy machine than large matrix products, so a loaded machine overstates the "
        f"ratios). Load average (1, 5, 15 min) before: {load_before['loadavg']}, after: "
        f"{load_after['loadavg']}. Other processes above 5% CPU at the start:",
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
    for k in variants:
        print(
            f"{k:45s} median {median[k]:7.3f} ms  min {best[k]:7.3f} ms  ratio {ratio[k]:.2f} (min {ratio_min[k]:.2f})"
        )
    print(f"wrote {out}.md and .json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
