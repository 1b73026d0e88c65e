"""Benchmark: the crowd simulator's step, against the authors' 2019 environment re-created on pyrvo.

Run from the repo root::

    python benchmarks/bench_env.py                # ~1 minute; writes results/env_benchmark.{json,md}
    python benchmarks/bench_env.py --quick        # shorter rounds, prints only (add --write to save)
    python benchmarks/bench_env.py --note "a training job ran on one core"   # recorded in the md

Every goal is a ratio of two contenders measured side by side in this run: the contenders run in
alternating rounds (``--rounds`` of ``--seconds`` each) and each rate is the best round, so a
neighbouring job slows both alike and the ratios stay comparable on a shared machine.

Contenders:

* ``reference env``: the authors' ``CrowdSim.step`` (CrowdNav, ICRA 2019) re-created in Python on
  pyrvo (:class:`ReferenceCrowdSim`): every human asks its own ORCA policy, which keeps one
  RVO2 simulator per human holding all the agents it observes (set positions and velocities,
  preferred velocity toward its goal for itself and zero for the others, ``do_step``, read its
  own velocity), then the Python loops for the robot-human closest distance, the human-human
  check, goal reaching, the reward cases, the state history and the observation list. The
  episodes are the same scenes (:func:`crowd_sim.scenarios.sample_humans` draws them as the
  authors' code does).
* ``ours``: ``gym.make("CrowdNav/CircleCrossing-v0")`` (with gymnasium's default wrappers).
* ``DummyVecEnv x16``: SB3's ``DummyVecEnv`` of 16 ``gym.make`` envs, against the batched SB3
  adapter ``sb3_crowd.vec_env.make_crowd_vec_env(n_envs=16)``, per world.
* ``pyrvo ORCA loop``: ``bench_orca.PyrvoBatch``, one centralised RVO2 simulator per world,
  ORCA only (no rewards, collisions or observations), against ``CrowdNavVectorEnv(64)``'s
  full step (rewards, collisions, observations, infos, autoreset).
* Crowd scaling: ``CrowdNav/LargeCrowd-v0`` (a 30 m square, the robot crossing 24 m of it) with
  50, 100 and 200 humans: the full world step and the ORCA update alone (8 worlds), and RVO2's
  own C++ ``do_step`` on the same scenes; the exponent is the least-squares slope of log time
  against log n.

Random discrete actions (the same sequence for every contender); an ended episode is reset.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shlex
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import crowd_sim  # noqa: E402,F401  (registers the ids)
from crowd_sim.config import CrowdNavConfig  # noqa: E402
from crowd_sim.env import CrowdNavVectorEnv, env_config  # noqa: E402
from crowd_sim.humans.orca import human_orca_velocities  # noqa: E402
from crowd_sim.scenarios import sample_humans  # noqa: E402
from crowd_sim.world import CrowdWorld, action_table, action_velocities  # noqa: E402

ENV_ID = "CrowdNav/CircleCrossing-v0"
LARGE_ID = "CrowdNav/LargeCrowd-v0"


# --------------------------------------------------------------------------
# the reference environment (CrowdNav 2019: crowd_sim/envs/crowd_sim.py, policy/orca.py)
# --------------------------------------------------------------------------
class ObservableState:
    __slots__ = ("px", "py", "vx", "vy", "radius", "position", "velocity")

    def __init__(self, px, py, vx, vy, radius):
        self.px, self.py, self.vx, self.vy, self.radius = px, py, vx, vy, radius
        self.position = (px, py)
        self.velocity = (vx, vy)


class FullState:
    __slots__ = ("px", "py", "vx", "vy", "radius", "gx", "gy", "v_pref", "theta", "position", "velocity")

    def __init__(self, px, py, vx, vy, radius, gx, gy, v_pref, theta):
        self.px, self.py, self.vx, self.vy, self.radius = px, py, vx, vy, radius
        self.gx, self.gy, self.v_pref, self.theta = gx, gy, v_pref, theta
        self.position = (px, py)
        self.velocity = (vx, vy)


class JointState:
    __slots__ = ("self_state", "human_states")

    def __init__(self, self_state, human_states):
        self.self_state, self.human_states = self_state, human_states


class ActionXY:
    __slots__ = ("vx", "vy")

    def __init__(self, vx, vy):
        self.vx, self.vy = vx, vy


class ReferenceORCA:
    """CrowdNav's ``ORCA.predict``: one RVO2 simulator per agent, updated every step."""

    def __init__(self, time_step, neighbor_dist=10.0, max_neighbors=10, time_horizon=5.0, radius=0.3, max_speed=1.0):
        self.time_step = time_step
        self.params = (neighbor_dist, max_neighbors, time_horizon, time_horizon)
        self.radius, self.max_speed, self.safety_space = radius, max_speed, 0.0
        self.sim = None

    def predict(self, state):
        import pyrvo

        s = state.self_state
        nd, mn, th, tho = self.params
        if self.sim is not None and self.sim.get_num_agents() != len(state.human_states) + 1:
            self.sim = None
        if self.sim is None:
            self.sim = pyrvo.RVOSimulator(self.time_step, nd, mn, th, tho, self.radius, self.max_speed)
            self.sim.add_agent(s.position, nd, mn, th, tho, s.radius + 0.01 + self.safety_space, s.v_pref, s.velocity)
            for h in state.human_states:
                self.sim.add_agent(
                    h.position, nd, mn, th, tho, h.radius + 0.01 + self.safety_space, self.max_speed, h.velocity
                )
        else:
            self.sim.set_agent_position(0, s.position)
            self.sim.set_agent_velocity(0, s.velocity)
            for i, h in enumerate(state.human_states):
                self.sim.set_agent_position(i + 1, h.position)
                self.sim.set_agent_velocity(i + 1, h.velocity)
        velocity = np.array((s.gx - s.px, s.gy - s.py))
        speed = np.linalg.norm(velocity)
        pref_vel = velocity / speed if speed > 1 else velocity
        self.sim.set_agent_pref_velocity(0, tuple(pref_vel))
        for i in range(len(state.human_states)):
            self.sim.set_agent_pref_velocity(i + 1, (0.0, 0.0))
        self.sim.do_step()
        v = self.sim.get_agent_velocity(0)
        return ActionXY(v.x, v.y)


class ReferenceAgent:
    def __init__(self, px, py, gx, gy, radius, v_pref, time_step, policy=None):
        self.px, self.py, self.gx, self.gy = px, py, gx, gy
        self.vx = self.vy = 0.0
        self.theta = np.pi / 2
        self.radius, self.v_pref, self.time_step, self.policy = radius, v_pref, time_step, policy

    def get_observable_state(self):
        return ObservableState(self.px, self.py, self.vx, self.vy, self.radius)

    def get_full_state(self):
        return FullState(self.px, self.py, self.vx, self.vy, self.radius, self.gx, self.gy, self.v_pref, self.theta)

    def act(self, ob):
        return self.policy.predict(JointState(self.get_full_state(), ob))

    def compute_position(self, action, delta_t):
        return self.px + action.vx * delta_t, self.py + action.vy * delta_t

    def step(self, action):
        self.px, self.py = self.compute_position(action, self.time_step)
        self.vx, self.vy = action.vx, action.vy

    def reached_destination(self):
        return np.linalg.norm(np.array((self.px, self.py)) - np.array((self.gx, self.gy))) < self.radius


def point_to_segment_dist(x1, y1, x2, y2, x3, y3):
    """CrowdNav's utils.point_to_segment_dist: distance of (x3, y3) to the segment (x1, y1)-(x2, y2)."""
    px, py = x2 - x1, y2 - y1
    if px == 0 and py == 0:
        return np.linalg.norm((x3 - x1, y3 - y1))
    u = ((x3 - x1) * px + (y3 - y1) * py) / (px * px + py * py)
    u = min(max(u, 0), 1)
    x, y = x1 + u * px, y1 + u * py
    return np.linalg.norm((x - x3, y - y3))


class ReferenceCrowdSim:
    """CrowdNav's ``CrowdSim`` (holonomic robot, invisible to the humans, as CircleCrossing-v0)."""

    def __init__(self, config: CrowdNavConfig):
        self.config = config
        self.time_step, self.time_limit = config.time_step, config.time_limit
        self.success_reward, self.collision_penalty = config.success_reward, config.collision_penalty
        self.discomfort_dist, self.factor = config.discomfort_dist, config.discomfort_penalty_factor

    def reset(self, rng):
        c = self.config
        spec = sample_humans(rng, c)
        self.robot = ReferenceAgent(
            0.0, -c.circle_radius, 0.0, c.circle_radius, c.robot_radius, c.robot_v_pref, c.time_step
        )
        self.humans = [
            ReferenceAgent(
                *spec.position[i],
                *spec.goal[i],
                spec.radius[i],
                spec.v_pref[i],
                c.time_step,
                ReferenceORCA(c.time_step),
            )
            for i in range(spec.n)
        ]
        self.global_time = 0.0
        self.human_times = [0] * len(self.humans)
        self.states = []
        return [h.get_observable_state() for h in self.humans]

    def step(self, action):
        human_actions = []
        for human in self.humans:
            ob = [other.get_observable_state() for other in self.humans if other != human]
            human_actions.append(human.act(ob))
        dmin = float("inf")
        collision = False
        for human in self.humans:
            px, py = human.px - self.robot.px, human.py - self.robot.py
            vx, vy = human.vx - action.vx, human.vy - action.vy
            ex, ey = px + vx * self.time_step, py + vy * self.time_step
            closest_dist = point_to_segment_dist(px, py, ex, ey, 0, 0) - human.radius - self.robot.radius
            if closest_dist < 0:
                collision = True
                break
            elif closest_dist < dmin:
                dmin = closest_dist
        n = len(self.humans)
        for i in range(n):
            for j in range(i + 1, n):
                dx = self.humans[i].px - self.humans[j].px
                dy = self.humans[i].py - self.humans[j].py
                dist = (dx**2 + dy**2) ** (1 / 2) - self.humans[i].radius - self.humans[j].radius
                if dist < 0:
                    pass  # the reference code only logs it
        end_position = np.array(self.robot.compute_position(action, self.time_step))
        reaching_goal = np.linalg.norm(end_position - np.array((self.robot.gx, self.robot.gy))) < self.robot.radius
        if self.global_time >= self.time_limit - 1:
            reward, done, info = 0, True, "timeout"
        elif collision:
            reward, done, info = self.collision_penalty, True, "collision"
        elif reaching_goal:
            reward, done, info = self.success_reward, True, "success"
        elif dmin < self.discomfort_dist:
            reward = (dmin - self.discomfort_dist) * self.factor * self.time_step
            done, info = False, "discomfort"
        else:
            reward, done, info = 0, False, "nothing"
        self.states.append([self.robot.get_full_state(), [h.get_full_state() for h in self.humans]])
        self.robot.step(action)
        for i, human_action in enumerate(human_actions):
            self.humans[i].step(human_action)
        self.global_time += self.time_step
        for i, human in enumerate(self.humans):
            if self.human_times[i] == 0 and human.reached_destination():
                self.human_times[i] = self.global_time
        ob = [h.get_observable_state() for h in self.humans]
        return ob, reward, done, info


# --------------------------------------------------------------------------
# timing
# --------------------------------------------------------------------------
def rounds(contenders, seconds, n_rounds):
    """Steps per second of each contender: best of ``n_rounds`` alternating rounds.

    ``contenders``: name -> ``run(k)`` that performs k steps; returns name -> (best, all rates)."""
    for run in contenders.values():
        run(20)  # warm-up (numba caches are loaded, pyrvo simulators created)
    rates = {name: [] for name in contenders}
    for _ in range(n_rounds):
        for name, run in contenders.items():
            k, t0, steps = 16, time.perf_counter(), 0
            while time.perf_counter() - t0 < seconds:
                run(k)
                steps += k
                k = min(2 * k, 4096)
            rates[name].append(steps / (time.perf_counter() - t0))
    return {name: (max(r), r) for name, r in rates.items()}


def single_env_runners(actions):
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    config = env_config(ENV_ID)
    ref = ReferenceCrowdSim(config)
    rng = np.random.default_rng(0)
    ref.reset(rng)
    table = action_table(config)
    vel, _ = action_velocities(config, table, np.zeros(len(table)))
    ref_actions = [ActionXY(float(vx), float(vy)) for vx, vy in vel]
    state = {"i": 0, "j": 0}

    def ours(k):
        i = state["i"]
        for t in range(i, i + k):
            _, _, terminated, truncated, _ = env.step(int(actions[t % len(actions)]))
            if terminated or truncated:
                env.reset()
        state["i"] = i + k

    def reference(k):
        j = state["j"]
        for t in range(j, j + k):
            _, _, done, _ = ref.step(ref_actions[int(actions[t % len(actions)])])
            if done:
                ref.reset(rng)
        state["j"] = j + k

    return {"reference env": reference, "ours (gym.make)": ours}


def vec16_runners(actions, n=16):
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_crowd.vec_env import make_crowd_vec_env

    dummy = DummyVecEnv([lambda: gym.make(ENV_ID) for _ in range(n)])
    dummy.seed(0)
    dummy.reset()
    batched = make_crowd_vec_env(ENV_ID, n_envs=n, seed=0)
    batched.reset()
    acts = actions[: (len(actions) // n) * n].reshape(-1, n)
    state = {"d": 0, "b": 0}

    def run(venv, key):
        def go(k):
            i = state[key]
            for t in range(i, i + k):
                venv.step(acts[t % len(acts)])
            state[key] = i + k

        return go

    return {"DummyVecEnv x16": run(dummy, "d"), "batched adapter x16": run(batched, "b")}


def batch64_runners(actions, n=64):
    from bench_orca import PyrvoBatch, circle_crossing

    venv = CrowdNavVectorEnv(n, config=env_config(ENV_ID))
    venv.reset(seed=0)
    world = CrowdWorld(env_config(ENV_ID), n)
    c = world.config
    world.reset_worlds(np.arange(n), [sample_humans(np.random.default_rng(s), c) for s in range(n)])
    pos, vel, pref, rad, ms = circle_crossing(n, 5, seed=64005)
    batch = PyrvoBatch(pos, vel, rad, ms)
    acts = actions[: (len(actions) // n) * n].reshape(-1, n)
    state = {"v": 0, "w": 0}

    def vec(k):
        i = state["v"]
        for t in range(i, i + k):
            venv.step(acts[t % len(acts)])
        state["v"] = i + k

    def world_step(k):
        # The world alone, without episode ends: the robots stand still (a world that ended
        # keeps stepping; nothing is reset), rewards, collisions and the observation included.
        stop = np.zeros((n, 2))
        for _ in range(k):
            world.step(stop, world.robot_theta)
            world.observation()

    def pyrvo(k):
        for _ in range(k):
            batch.step(pos, vel, pref)

    return {"pyrvo ORCA loop": pyrvo, "CrowdNavVectorEnv x64 step": vec, "CrowdWorld x64 step+observation": world_step}


def scaling(sizes, n_worlds, seconds, have_pyrvo):
    """Seconds per world-step of the full step, of the ORCA update alone and of RVO2's do_step."""
    return [_scaling_row(n, n_worlds, seconds, have_pyrvo) for n in sizes]


def _scaling_row(n, n_worlds, seconds, have_pyrvo):
    config = env_config(LARGE_ID, human_num=n)
    world = CrowdWorld(config, n_worlds)
    world.reset_worlds(
        np.arange(n_worlds), [sample_humans(np.random.default_rng(1000 * n + s), config) for s in range(n_worlds)]
    )
    stop = np.zeros((n_worlds, 2))
    for _ in range(40):  # let the crowd start walking
        world.step(stop, world.robot_theta)
    snap = {k: getattr(world, k).copy() for k in ("human_pos", "human_vel", "human_goal", "human_radius")}

    def timed(fn, seconds=seconds):
        fn()
        k, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds or k < 3:
            fn()
            k += 1
        return (time.perf_counter() - t0) / k

    def full():
        world.step(stop, world.robot_theta)
        world.observation()

    def orca():
        human_orca_velocities(
            config,
            world.robot_pos[:, None],
            world.robot_vel[:, None],
            world.robot_radius[:, None],
            np.ones((n_worlds, 1), bool),
            snap["human_pos"],
            snap["human_vel"],
            snap["human_goal"],
            snap["human_radius"],
            world.human_v_pref,
            world.human_mask,
        )

    row = {"humans": n, "worlds": n_worlds, "full_s": timed(full) / n_worlds, "orca_s": timed(orca) / n_worlds}
    if have_pyrvo:
        import pyrvo

        p, v = snap["human_pos"][0], snap["human_vel"][0]
        sim = pyrvo.RVOSimulator(config.time_step, 10.0, 10, 5.0, 5.0, 0.31, 1.0)
        for i in range(n):
            sim.add_agent(tuple(p[i]), 10.0, 10, 5.0, 5.0, 0.31, 1.0, tuple(v[i]))
            d = snap["human_goal"][0, i] - p[i]
            sim.set_agent_pref_velocity(i, tuple(d / max(np.linalg.norm(d), 1.0)))

        def rvo():
            for i in range(n):  # keep the scene fixed: RVO2 moves its agents
                sim.set_agent_position(i, tuple(p[i]))
            sim.do_step()

        row["rvo2_do_step_s"] = timed(rvo)
    return row


def slope(x, y):
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def _cpu_name():
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="short rounds; prints only (add --write to save)")
    ap.add_argument("--write", action="store_true", help="write results even with --quick")
    ap.add_argument("--seconds", type=float, default=None, help="length of one timing round (default 1.5, quick 0.4)")
    ap.add_argument("--rounds", type=int, default=None, help="alternating rounds per comparison (default 3, quick 2)")
    ap.add_argument("--note", default="", help="what else ran on the machine (recorded in the md)")
    ap.add_argument("--out-dir", default=str(Path(__file__).resolve().parents[1] / "results"))
    args = ap.parse_args(argv)
    seconds = args.seconds or (0.4 if args.quick else 1.5)
    n_rounds = args.rounds or (2 if args.quick else 3)
    try:
        import pyrvo  # noqa: F401

        have_pyrvo = True
    except ImportError:
        have_pyrvo = False
    if not have_pyrvo:
        raise SystemExit("bench_env.py needs pyrvo (the reference env and the ORCA loop run on RVO2)")
    actions = np.random.default_rng(0).integers(0, 81, 64 * 512)
    load_before = os.getloadavg()
    res = {"command": shlex.join(["python", "benchmarks/bench_env.py", *(argv if argv is not None else sys.argv[1:])])}

    single = rounds(single_env_runners(actions), seconds, n_rounds)
    print({k: round(v[0]) for k, v in single.items()})
    vec16 = rounds(vec16_runners(actions), seconds, n_rounds)
    vec16 = {k: (v[0] * 16, [r * 16 for r in v[1]]) for k, v in vec16.items()}  # world-steps/s
    print({k: round(v[0]) for k, v in vec16.items()})
    b64 = rounds(batch64_runners(actions), seconds, n_rounds)
    b64 = {k: (v[0] * 64, [r * 64 for r in v[1]]) for k, v in b64.items()}
    print({k: round(v[0]) for k, v in b64.items()})
    sizes = [50, 100, 200]
    scale = scaling(sizes, 8, seconds / 2, have_pyrvo)
    for r in scale:
        print(r)
    load_after = os.getloadavg()

    ratio = {
        "single_vs_reference": single["ours (gym.make)"][0] / single["reference env"][0],
        "batched_vs_dummyvecenv_per_world": vec16["batched adapter x16"][0] / vec16["DummyVecEnv x16"][0],
        "vector_env64_vs_pyrvo_loop": b64["CrowdNavVectorEnv x64 step"][0] / b64["pyrvo ORCA loop"][0],
        "world64_vs_pyrvo_loop": b64["CrowdWorld x64 step+observation"][0] / b64["pyrvo ORCA loop"][0],
    }
    exps = {
        "full_step": slope(sizes, [r["full_s"] for r in scale]),
        "orca": slope(sizes, [r["orca_s"] for r in scale]),
        "rvo2_do_step": slope(sizes, [r["rvo2_do_step_s"] for r in scale]),
    }
    goals = {
        "single >= 2.5x reference": ratio["single_vs_reference"] >= 2.5,
        "single >= 15,000 steps/s": single["ours (gym.make)"][0] >= 15000,
        "DummyVecEnv x16 within 2x of the batched adapter per world": ratio["batched_vs_dummyvecenv_per_world"] <= 2.0,
        "64 worlds, full world step (rewards, collisions, observations) >= 10x pyrvo ORCA loop": ratio[
            "world64_vs_pyrvo_loop"
        ]
        >= 10,
        "vector env x64 (plus infos and autoreset) >= 10x pyrvo ORCA loop": ratio["vector_env64_vs_pyrvo_loop"] >= 10,
        "ORCA sub-quadratic in n (exponent < 2)": exps["orca"] < 2.0,
    }
    res.update(
        machine={
            "cpu": _cpu_name(),
            "cores": os.cpu_count(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "numba": __import__("numba").__version__,
            "load_before": load_before,
            "load_after": load_after,
            "note": args.note,
        },
        seconds_per_round=seconds,
        rounds=n_rounds,
        rates_steps_per_s={k: v[0] for d in (single, vec16, b64) for k, v in d.items()},
        all_rounds={k: v[1] for d in (single, vec16, b64) for k, v in d.items()},
        ratios=ratio,
        scaling=scale,
        exponents=exps,
        goals=goals,
    )
    for k, v in ratio.items():
        print(f"{k}: {v:.2f}x")
    print("exponents:", {k: round(v, 2) for k, v in exps.items()})
    print("goals:", goals)
    if args.quick and not args.write:
        return res
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "env_benchmark.json").write_text(json.dumps(res, indent=2) + "\n")
    (out / "env_benchmark.md").write_text(render_md(res))
    print("wrote", out / "env_benchmark.json", "and", out / "env_benchmark.md")
    return res


def render_md(res):
    m, r, ratio, g = res["machine"], res["rates_steps_per_s"], res["ratios"], res["goals"]

    def f(x):
        return f"{x:,.0f}"

    def mark(ok):
        return "met" if ok else "**not met**"

    lines = [
        "# Environment step benchmark: ours vs the authors' 2019 env (on pyrvo) vs a pyrvo ORCA loop",
        "",
        f"Command: `{res['command']}`",
        "",
        f"Machine: {m['cpu']}, {m['cores']} cores; Python {m['python']}, numpy {m['numpy']}, numba {m['numba']}. "
        f"Load average before / after: {m['load_before'][0]:.2f} / {m['load_after'][0]:.2f}."
        + (f" Beside it: {m['note']}." if m["note"] else ""),
        f"Each rate is the best of {res['rounds']} alternating rounds of {res['seconds_per_round']} s per contender, "
        "so the ratios compare contenders under the same load; the absolute rates drop with the load.",
        "",
        "## Single env and vector envs",
        "",
        "| contender | steps/s (world-steps/s for vector envs) |",
        "|---|---|",
    ]
    lines += [f"| {k} | {f(v)} |" for k, v in r.items()]
    lines += [
        "",
        "| goal | measured | |",
        "|---|---|---|",
        f"| single env (gym.make) ≥ 2.5× the reference env | {ratio['single_vs_reference']:.2f}× | {mark(g['single >= 2.5x reference'])} |",
        f"| single env ≥ 15,000 steps/s | {f(r['ours (gym.make)'])} | {mark(g['single >= 15,000 steps/s'])} |",
        f"| DummyVecEnv x16 within 2× of the batched adapter, per world | batched / DummyVecEnv = {ratio['batched_vs_dummyvecenv_per_world']:.2f}× | "
        f"{mark(g['DummyVecEnv x16 within 2x of the batched adapter per world'])} |",
        "| 64 worlds, full world step (CrowdWorld step + observation: rewards, collisions, observations) "
        f"≥ 10× the pyrvo ORCA loop | {ratio['world64_vs_pyrvo_loop']:.2f}× | "
        f"{mark(g['64 worlds, full world step (rewards, collisions, observations) >= 10x pyrvo ORCA loop'])} |",
        "| the same through `CrowdNavVectorEnv(64).step` (plus action checks, info dicts and the autoreset's "
        f"scene sampling) | {ratio['vector_env64_vs_pyrvo_loop']:.2f}× | "
        f"{mark(g['vector env x64 (plus infos and autoreset) >= 10x pyrvo ORCA loop'])} |",
        "",
        "## Crowd size (`CrowdNav/LargeCrowd-v0`, 8 worlds)",
        "",
        "| humans | full world step µs/world | ORCA update µs/world | RVO2 C++ do_step µs |",
        "|---|---|---|---|",
    ]
    for s in res["scaling"]:
        lines.append(
            f"| {s['humans']} | {s['full_s'] * 1e6:,.1f} | {s['orca_s'] * 1e6:,.1f} | {s.get('rvo2_do_step_s', math.nan) * 1e6:,.1f} |"
        )
    e = res["exponents"]
    lines += [
        "",
        f"Exponent (time ∝ n^k, least squares over 50/100/200): full step k = {e['full_step']:.2f}, "
        f"ORCA update k = {e['orca']:.2f}, RVO2's do_step k = {e['rvo2_do_step']:.2f} "
        f"({mark(g['ORCA sub-quadratic in n (exponent < 2)'])}: sub-quadratic). The ORCA neighbour search uses a uniform "
        "grid above 32 agents per world (crowd_sim.humans.orca.GRID_MIN_AGENTS), with RVO2's semantics (the max_neighbors nearest within neighbor_dist, "
        "ties by index); the human-human observation and reward terms are O(n) per robot.",
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
