"""ONNX export (sb3_crowd.export) and the torch-free controller (sb3_crowd.deploy).

Fast tests: the torch reward against the simulator's numpy one on random states; the exported
graph's torch module against every method's ``q_values`` (shipped models, unicycle policies);
one ONNX export of ``sarl-invisible`` through the CLI, its metadata, its parity with the torch
policy on the first test cases, the controller's behaviour and its closed loop on those cases;
short-trained PPO, A2C, DQN and SAC models (every extractor, discrete and velocity actions)
exported, against ``model.predict`` and in the controller's closed loop.
Slow tests: every shipped model on the 500 test cases (parity and closed loop), a unicycle
export.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch as th

from crowd_sim.config import CrowdNavConfig
from crowd_sim.env import CrowdNavVectorEnv, env_config, make_spaces
from crowd_sim.world import step_reward
from sb3_crowd import deploy, export
from sb3_crowd.cli import main
from sb3_crowd.deploy import Controller
from sb3_crowd.export import (
    LookaheadGraph,
    action_parity,
    closed_loop_evaluate,
    export_onnx,
    inference_session,
    session_q_values,
    step_reward_torch,
)
from sb3_crowd.models import load_model, parse_shipped_name, shipped_models

pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")

ENV = {"invisible": "CrowdNav/CircleCrossing-v0", "visible": "CrowdNav/CircleCrossingVisible-v0"}
FAST_CASES = 8
#: Shares the full checks require (the deployment's promise).
MIN_ACTION_PARITY = 0.999
MAX_SUCCESS_GAP = 0.02


@pytest.fixture(scope="module")
def sarl_onnx(tmp_path_factory):
    """``sarl-invisible`` exported once through ``sb3-crowd export`` (the slowest part: about half
    a minute of torch.export)."""
    out = tmp_path_factory.mktemp("onnx") / "sarl-invisible.onnx"
    assert main(["export", "--model", "sarl-invisible", "--out", str(out)]) == 0
    return out


def visited_states(model, env: str, cases: int = 6, steps: int = 12):
    """Observations (``lookahead="linear"``) along the model's own episodes, concatenated."""
    config = env_config(env, lookahead="linear")
    venv = CrowdNavVectorEnv(num_envs=cases, config=config, autoreset=False)
    obs, _ = venv.reset(options={"split": "test", "cases": np.arange(cases)})
    seen = []
    for _ in range(steps):
        seen.append(obs)
        actions, _ = model.predict(obs, deterministic=True)
        obs, *_ = venv.step(actions)
    return {k: np.concatenate([o[k] for o in seen]) for k in seen[0]}


def crowd_variants(obs):
    """The observations plus ones with fewer present humans, one slot, and no human at all."""
    out = [obs]
    fewer = {k: v.copy() for k, v in obs.items()}
    for key in ("humans", "humans_next"):
        fewer[key][:, 2:] = 0.0
    fewer["humans_mask"][:, 2:] = 0.0
    out.append(fewer)
    out.append({k: (v[:, :1].copy() if k != "robot" else v.copy()) for k, v in obs.items()})
    nobody = {k: v.copy() for k, v in obs.items()}
    for key in ("humans", "humans_next", "humans_mask"):
        nobody[key][:] = 0.0
    out.append(nobody)
    return out


def graph_outputs(graph, obs):
    with th.no_grad():
        q, a = graph(*(th.as_tensor(obs[k]) for k in export.INPUT_NAMES))
    return q.numpy(), a.numpy()


# -- the reward -------------------------------------------------------------------------------
@pytest.mark.parametrize("factor", [0.0, 0.5])
def test_torch_reward_equals_the_simulators(factor):
    """step_reward_torch = crowd_sim.world.step_reward (float64) on random states: events and
    d_min exactly, rewards to rounding; near-collisions, the goal's edge, masks, timeouts."""
    rng = np.random.default_rng(0)
    config = CrowdNavConfig(discomfort_penalty_factor=factor)
    b, a, h = 400, 9, 5
    robot_pos = rng.uniform(-2, 2, (b, 1, 2))
    robot_vel = rng.uniform(-1, 1, (b, a, 2))
    robot_vel[:, 0] = 0.0  # stop
    goal = robot_pos + rng.uniform(-0.6, 0.6, (b, 1, 2))  # some within reach
    robot_radius = np.full((b, 1), 0.3)
    human_pos = robot_pos[:, :, None] + rng.uniform(-1.5, 1.5, (b, 1, h, 2))
    human_vel = rng.uniform(-1, 1, (b, 1, h, 2))
    human_vel[::7] = 0.0
    human_radius = rng.uniform(0.2, 0.5, (b, 1, h))
    mask = rng.random((b, 1, h)) < 0.8
    mask[::11] = False  # nobody there
    time = np.where(rng.random((b, a)) < 0.1, config.timeout_time, 0.0)
    args = [time, robot_pos, robot_vel, goal, robot_radius, human_pos, human_vel, human_radius, mask]
    want = step_reward(config, *args)
    got = step_reward_torch(config, *(th.as_tensor(x) for x in args))
    events = want[1]
    assert {0, 1, 2, 3, 4} <= set(np.unique(events)), "the random states should reach every event"
    np.testing.assert_array_equal(got[1].numpy(), events)
    np.testing.assert_allclose(got[2].numpy(), want[2], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got[0].numpy(), want[0], rtol=1e-12, atol=1e-12)


def test_torch_reward_without_human_slots():
    config = CrowdNavConfig()
    z = np.zeros
    args = [z(3), z((3, 2)), np.ones((3, 2)) * 0.1, np.ones((3, 2)) * 4, np.full(3, 0.3), z((3, 0, 2)), z((3, 0, 2))]
    args += [z((3, 0)), z((3, 0), dtype=bool)]
    want = step_reward(config, *args)
    got = step_reward_torch(config, *(th.as_tensor(x) for x in args))
    for w, g in zip(want, got):
        np.testing.assert_array_equal(g.numpy(), w)


@pytest.mark.parametrize("factor", [0.0, 0.5])
def test_lookahead_reward_equals_step_reward_torch(factor):
    """The attention graph's reward (fewer operations, no event codes) = step_reward_torch at
    time 0 with the humans' current velocities: rewards and terminal flags."""
    rng = np.random.default_rng(1)
    config = CrowdNavConfig(discomfort_penalty_factor=factor)
    b, a, h = 300, 9, 5
    robot = np.zeros((b, 9), np.float32)
    robot[:, 0:2] = rng.uniform(-2, 2, (b, 2))
    robot[:, 4], robot[:, 7] = 0.3, 1.0
    robot[:, 5:7] = robot[:, 0:2] + rng.uniform(-0.6, 0.6, (b, 2))
    vel = rng.uniform(-1, 1, (a, 2)).astype(np.float32)
    vel[0] = 0.0
    humans = np.zeros((b, h, 5), np.float32)
    humans[..., 0:2] = robot[:, None, 0:2] + rng.uniform(-1.5, 1.5, (b, h, 2))
    humans[..., 2:4] = rng.uniform(-1, 1, (b, h, 2))
    humans[::7, :, 2:4] = 0.0
    humans[..., 4] = rng.uniform(0.2, 0.5, (b, h))
    present = rng.random((b, h)) < 0.8
    present[::11] = False
    t = {k: th.as_tensor(v) for k, v in dict(robot=robot, humans=humans, vel=vel, present=present).items()}
    reward, terminal = export._lookahead_reward(config, t["robot"], t["humans"], t["present"], t["vel"])
    r64, h64 = t["robot"].double(), t["humans"].double()
    want, event, _ = step_reward_torch(
        config,
        th.zeros((b, a), dtype=th.float64),
        r64[:, None, 0:2],
        t["vel"].double().expand(b, a, 2),
        r64[:, None, 5:7],
        r64[:, None, 4],
        h64[:, None, :, 0:2],
        h64[:, None, :, 2:4],
        h64[:, None, :, 4],
        t["present"][:, None],
    )
    assert {0, 1, 2, 3} <= set(np.unique(event.numpy()))
    np.testing.assert_array_equal(reward.numpy(), want.float().numpy())
    np.testing.assert_array_equal(terminal.numpy(), ((event == 3) | (event == 2)).numpy())


# -- the graph as a torch module --------------------------------------------------------------
@pytest.mark.parametrize("name", ["sarl-invisible", "lm_sarl-visible", "lstm_rl-invisible", "cadrl-visible"])
def test_lookahead_graph_equals_the_policy(name, one_thread):
    """The module that is exported gives the policy's Q values (linear lookahead) and actions, for
    the shipped crowd and for fewer, one or no humans."""
    model = load_model(name)
    graph = LookaheadGraph(model.policy).eval()
    for obs in crowd_variants(visited_states(model, ENV[parse_shipped_name(name)[1]])):
        q_graph, a_graph = graph_outputs(graph, obs)
        q_policy = export.policy_q_values(model.policy, obs)
        np.testing.assert_allclose(q_graph, q_policy, rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(a_graph, model.predict(obs, deterministic=True)[0])


@pytest.mark.parametrize("policy", ["SARLPolicy", "LMSARLPolicy", "LSTMRLPolicy", "CADRLPolicy"])
def test_lookahead_graph_unicycle(policy):
    """Unicycle kinematics (turn, then move; headings wrapped) match the policy too (untrained nets)."""
    import sb3_crowd

    config = CrowdNavConfig(kinematics="unicycle", lookahead="linear")
    obs_space, act_space = make_spaces(config)
    th.manual_seed(0)
    pol = getattr(sb3_crowd, policy)(obs_space, act_space, lambda _: 1e-3, crowd_config=config).eval()
    venv = CrowdNavVectorEnv(num_envs=6, config=config, autoreset=False)
    obs, _ = venv.reset(options={"split": "test", "cases": np.arange(6)})
    rng = np.random.default_rng(1)
    for _ in range(5):
        obs["robot"][:, 8] = rng.uniform(-7, 7, 6)  # any heading, also outside [0, 2π)
        q_graph, a_graph = graph_outputs(LookaheadGraph(pol).eval(), obs)
        q_policy = export.policy_q_values(pol, obs)
        np.testing.assert_allclose(q_graph, q_policy, rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(a_graph, q_policy.argmax(1))
        obs, *_ = venv.step(rng.integers(0, 81, 6))


# -- the ONNX file ----------------------------------------------------------------------------
def test_export_writes_inputs_outputs_and_metadata(sarl_onnx):
    import onnx

    proto = onnx.load(str(sarl_onnx))
    assert [i.name for i in proto.graph.input] == list(export.INPUT_NAMES)
    assert [o.name for o in proto.graph.output] == list(export.OUTPUT_NAMES)
    dims = {i.name: [d.dim_param or d.dim_value for d in i.type.tensor_type.shape.dim] for i in proto.graph.input}
    assert dims == {"robot": ["batch", 9], "humans": ["batch", "humans", 5], "humans_mask": ["batch", "humans"]}
    assert {o.domain: o.version for o in proto.opset_import}[""] == export.EXPORT_OPSET
    meta = {p.key: p.value for p in proto.metadata_props}
    assert tuple(meta) == export.METADATA_KEYS
    assert meta["format"] == deploy.FORMAT == export.FORMAT
    assert int(meta["format_version"]) in deploy.FORMAT_VERSIONS
    assert meta["method"] == "sarl" and meta["kinematics"] == "holonomic" and meta["lookahead"] == "linear"
    config = json.loads(meta["config"])
    assert config["lookahead"] == "linear" and config["time_step"] == float(meta["time_step"]) == 0.25
    table = np.array(json.loads(meta["action_table"]))
    from crowd_sim.world import action_table

    np.testing.assert_array_equal(table, action_table(CrowdNavConfig(**config)))


def test_onnx_any_batch_and_crowd_size(sarl_onnx, one_thread):
    """Batch 1 and 5, 1 to 9 human slots, padded slots, nobody: onnxruntime = the torch graph."""
    model = load_model("sarl-invisible")
    graph = LookaheadGraph(model.policy).eval()
    session = inference_session(sarl_onnx)
    rng = np.random.default_rng(2)
    for b, h in ((1, 1), (1, 5), (5, 9), (5, 2)):
        robot = np.zeros((b, 9), np.float32)
        robot[:, 0:2] = rng.uniform(-1, 1, (b, 2))
        robot[:, 2:4] = rng.uniform(-0.5, 0.5, (b, 2))
        robot[:, 4], robot[:, 5:7], robot[:, 7], robot[:, 8] = 0.3, (0.0, 4.0), 1.0, np.pi / 2
        humans = np.zeros((b, h, 5), np.float32)
        humans[..., 0:2] = rng.uniform(-3, 3, (b, h, 2))
        humans[..., 2:4] = rng.uniform(-1, 1, (b, h, 2))
        humans[..., 4] = 0.3
        mask = (rng.random((b, h)) < 0.7).astype(np.float32)
        mask[0] = 0.0  # the first state has nobody
        humans *= mask[..., None]
        obs = {"robot": robot, "humans": humans, "humans_mask": mask}
        q_onnx, a_onnx = session_q_values(session, obs)
        q_torch, a_torch = graph_outputs(graph, obs)
        np.testing.assert_allclose(q_onnx, q_torch, rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(a_onnx, a_torch)


def test_onnx_actions_equal_predict_on_first_cases(sarl_onnx, one_thread):
    result = action_parity("sarl-invisible", sarl_onnx, ENV["invisible"], FAST_CASES)
    assert result["states"] > 20 * FAST_CASES
    assert result["share"] >= MIN_ACTION_PARITY, result["mismatches"]


def test_controller_closed_loop_on_first_cases(sarl_onnx, one_thread):
    """Positions only, shuffled every step: the same outcomes as the torch policy (linear lookahead)."""
    from sb3_crowd.evaluation import evaluate

    torch_run = evaluate(load_model("sarl-invisible"), ENV["invisible"], FAST_CASES, lookahead="linear", progress=False)
    loop = closed_loop_evaluate(sarl_onnx, ENV["invisible"], FAST_CASES)
    assert [r["event"] for r in loop["records"]] == [r["event"] for r in torch_run["records"]]
    assert [r["steps"] for r in loop["records"]] == [r["steps"] for r in torch_run["records"]]
    assert loop["statuses"] == {"move": sum(r["steps"] for r in loop["records"])}


def test_export_refuses_a_graph_with_a_fixed_crowd_size(sarl_onnx):
    """A graph whose human axis came out fixed (what torch did on a second LSTM export in one
    process before the dispatch cache was cleared) is refused, not written."""
    import onnx

    proto = onnx.load(str(sarl_onnx))
    export._check_dynamic_axes(proto)
    dim = proto.graph.input[1].type.tensor_type.shape.dim[1]
    dim.dim_value = 3  # setting the value clears dim_param
    with pytest.raises(RuntimeError, match="fixed the size of input 'humans'"):
        export._check_dynamic_axes(proto)


def test_export_refuses_models_it_cannot_run(tmp_path, capsys):
    """A model of another env or algorithm, a DVL model given an env, a wrong opset: one clear
    error each, and no file."""
    import gymnasium as gym
    from stable_baselines3 import PPO

    other = PPO("MlpPolicy", gym.make("CartPole-v1"), n_steps=8)
    other.save(tmp_path / "cartpole.zip")
    assert main(["export", "--model", str(tmp_path / "cartpole.zip"), "--out", str(tmp_path / "p.onnx")]) == 2
    err = capsys.readouterr().err
    assert "cannot export it" in err and "PPO, A2C, DQN and SAC" in err and len(err.strip().splitlines()) == 1
    with pytest.raises(ValueError, match="cannot export a object model: the exporter takes DVL"):
        export_onnx(object(), tmp_path / "p.onnx")
    with pytest.raises(ValueError, match="carries its own world"):
        export_onnx("sarl-invisible", tmp_path / "p.onnx", env="CrowdNav/CircleCrossingVisible-v0")
    assert not (tmp_path / "p.onnx").exists()
    assert main(["export", "--model", "no-such-model", "--out", str(tmp_path / "p.onnx")]) == 2
    with pytest.raises(ValueError, match="opset"):
        export_onnx("sarl-invisible", tmp_path / "p.onnx", opset=11)


# -- SB3's own algorithms ---------------------------------------------------------------------
#: One short-trained model per export path: (algorithm, env kwargs, extractor, extractor kwargs).
MODEL_FREE = {
    "ppo-sarl-with_next": ("PPO", {}, "SARLExtractor", {"with_next": True}),
    "dqn-sarl": ("DQN", {}, "SARLExtractor", {}),
    "sac-sarl": ("SAC", {"action_type": "velocity"}, "SARLExtractor", {}),
    "a2c-lstm_rl": ("A2C", {}, "LSTMRLExtractor", {}),
    "ppo-cadrl-velocity": ("PPO", {"action_type": "velocity"}, "CADRLExtractor", {}),
}


def model_free_model(name: str):
    """A model of ``MODEL_FREE[name]`` after 64 steps of ``learn()`` (trained weights, not the
    initial ones), on the invisible env."""
    import stable_baselines3

    from sb3_crowd import extractors
    from sb3_crowd.vec_env import make_crowd_vec_env

    algo, env_kwargs, extractor, extractor_kwargs = MODEL_FREE[name]
    cls = getattr(stable_baselines3, algo)
    on_policy = algo in ("PPO", "A2C")
    settings = dict(n_steps=16, batch_size=32) if algo == "PPO" else dict(n_steps=16) if on_policy else {}
    if not on_policy:
        settings = dict(learning_starts=16, buffer_size=1000, batch_size=32)
    policy_kwargs = dict(
        features_extractor_class=getattr(extractors, extractor), features_extractor_kwargs=extractor_kwargs
    )
    env = make_crowd_vec_env(ENV["invisible"], n_envs=2, **env_kwargs)
    model = cls("MultiInputPolicy", env, policy_kwargs=policy_kwargs, seed=0, device="cpu", **settings)
    return model.learn(64)


@pytest.mark.parametrize("name", sorted(MODEL_FREE))
def test_model_free_export_equals_predict(name, tmp_path, one_thread):
    """The export of a PPO, A2C, DQN or SAC model: its kind and outputs in the metadata; any batch
    and crowd size equal to the torch graph; its actions equal to ``model.predict`` on the states
    of the first test cases; the position-only controller driving them as the torch model does."""
    import onnx

    from sb3_crowd.evaluation import evaluate
    from sb3_crowd.export import PolicyGraph, policy_env_config
    from sb3_crowd.models import model_env_kwargs

    model = model_free_model(name)
    path = export_onnx(model, tmp_path / f"{name}.onnx")
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert tuple(meta) == export.METADATA_KEYS
    algo, env_kwargs, *_ = MODEL_FREE[name]
    kind = ("q_network" if algo == "DQN" else "actor", env_kwargs.get("action_type", "discrete"))
    assert (meta["algorithm"], meta["policy_kind"], meta["action_type"]) == (algo.lower(), *kind)
    assert tuple(json.loads(meta["outputs"])) == export.OUTPUTS[kind] == deploy.OUTPUTS[kind]
    session = inference_session(path)
    assert tuple(o.name for o in session.get_outputs()) == export.OUTPUTS[kind]
    graph = PolicyGraph(model, policy_env_config(model)).eval()
    rng = np.random.default_rng(3)
    for b, h in ((1, 1), (4, 9)):
        robot = np.zeros((b, 9), np.float32)
        robot[:, 0:2] = rng.uniform(-1, 1, (b, 2))
        robot[:, 4], robot[:, 5:7], robot[:, 7] = 0.3, (0.0, 4.0), 1.0
        humans = np.zeros((b, h, 5), np.float32)
        humans[..., 0:4] = rng.uniform(-2, 2, (b, h, 4))
        humans[..., 4] = 0.3
        mask = (rng.random((b, h)) < 0.7).astype(np.float32)
        mask[0] = 0.0  # nobody
        humans *= mask[..., None]
        obs = {"robot": robot, "humans": humans, "humans_mask": mask}
        with th.no_grad():
            want = graph(*(th.as_tensor(obs[k]) for k in export.INPUT_NAMES))
        want = want if isinstance(want, tuple) else (want,)
        for got, expected in zip(export.session_outputs(session, obs), want):
            np.testing.assert_allclose(got, expected.numpy(), rtol=1e-5, atol=1e-5)
    parity = action_parity(model, path, ENV["invisible"], 4)
    assert parity["states"] >= 4 and parity["share"] >= MIN_ACTION_PARITY, parity["mismatches"]
    torch_run = evaluate(model, ENV["invisible"], 4, lookahead="linear", progress=False, **model_env_kwargs(model))
    loop = closed_loop_evaluate(path, ENV["invisible"], 4)
    assert [(r["event"], r["steps"]) for r in loop["records"]] == [
        (r["event"], r["steps"]) for r in torch_run["records"]
    ]
    c = Controller.from_onnx(path)
    command = c.act((0.0, -4.0, np.pi / 2), (0.0, 0.0), (0.0, 4.0), [[1.0, 0.0], [-1.0, 1.0]], 0.3, 0.0)
    assert c.last.status == "move" and command.shape == (2,)
    if kind[1] == "velocity":
        assert c.last.action == -1 and c.last.q_values is None and c.last.action_logits is None
        low, high = np.asarray(json.loads(meta["action_bounds"]))
        assert np.all(command >= low) and np.all(command <= high)
    elif kind[0] == "actor":
        assert c.last.q_values is None and c.last.action_logits.shape == (81,)
        assert c.last.action == int(np.argmax(c.last.action_logits))
    else:
        assert c.last.action_logits is None and c.last.action == int(np.argmax(c.last.q_values))


def test_model_free_export_takes_the_runs_env(tmp_path, capsys):
    """``sb3-crowd export`` of a PPO run's model.zip acts in the run's env (hyperparameters.json);
    ``--env`` chooses another; a unicycle-built extractor on a holonomic env is refused."""
    from stable_baselines3 import PPO

    from sb3_crowd.extractors import SARLExtractor
    from sb3_crowd.vec_env import make_crowd_vec_env

    env = make_crowd_vec_env(ENV["visible"], n_envs=1)
    run = tmp_path / "run"
    PPO("MultiInputPolicy", env, n_steps=8, policy_kwargs=dict(features_extractor_class=SARLExtractor)).save(
        run / "model.zip"
    )
    (run / "hyperparameters.json").write_text(json.dumps({"env": ENV["visible"], "env_kwargs": {"human_num": 3}}))
    out = tmp_path / "ppo.onnx"
    assert main(["export", "--model", str(run / "model.zip"), "--out", str(out)]) == 0
    assert "ppo sarl, actor, discrete actions" in capsys.readouterr().out
    config = Controller.from_onnx(out).config
    assert config["robot_visible"] is True and config["human_num"] == 3 and config["lookahead"] == "linear"
    assert main(["export", "--model", str(run / "model.zip"), "--out", str(out), "--env", ENV["invisible"]]) == 0
    config = Controller.from_onnx(out).config
    assert config["robot_visible"] is False and config["human_num"] == 5
    unicycle = PPO(
        "MultiInputPolicy",
        env,
        n_steps=8,
        policy_kwargs=dict(features_extractor_class=SARLExtractor, features_extractor_kwargs={"holonomic": False}),
    )
    with pytest.raises(ValueError, match="built for a unicycle robot"):
        export_onnx(unicycle, tmp_path / "u.onnx")
    assert export_onnx(unicycle, tmp_path / "u.onnx", env_kwargs={"kinematics": "unicycle"}).is_file()
    assert Controller.from_onnx(tmp_path / "u.onnx").kinematics == "unicycle"


def test_model_free_export_refuses_an_extractor_it_does_not_know(tmp_path):
    """SARL with obstacle edges reads inputs the exported graph does not have: refused by name."""
    from stable_baselines3 import DQN

    from sb3_crowd.extractors import SARLObstaclesExtractor
    from sb3_crowd.vec_env import make_crowd_vec_env

    env = make_crowd_vec_env("CrowdNav/CircleCrossingObstacles-v0", n_envs=1)
    model = DQN(
        "MultiInputPolicy", env, buffer_size=100, policy_kwargs=dict(features_extractor_class=SARLObstaclesExtractor)
    )
    with pytest.raises(ValueError, match="features extractor SARLObstaclesExtractor"):
        export_onnx(model, tmp_path / "o.onnx", env="CrowdNav/CircleCrossingObstacles-v0")
    assert not (tmp_path / "o.onnx").exists()


# -- the controller ---------------------------------------------------------------------------
@pytest.fixture
def controller(sarl_onnx):
    return Controller.from_onnx(sarl_onnx)


def crowd_at(t):
    """Three humans walking at constant velocities: positions ``[3, 2]`` at time t."""
    start = np.array([[2.0, 0.0], [-2.0, 1.0], [0.0, 3.0]])
    vel = np.array([[-0.5, 0.0], [0.4, 0.3], [0.0, -1.0]])
    return start + vel * t, vel


def test_controller_estimates_velocities_from_positions(controller):
    pose, goal = (0.0, -4.0, np.pi / 2), (0.0, 4.0)
    xy, vel = crowd_at(0.0)
    command = controller.act(pose, (0.0, 0.0), goal, xy, 0.3, 0.0)
    assert command.shape == (2,) and controller.last.status == "move"
    np.testing.assert_array_equal(controller.last.humans_velocity, 0.0)  # first sight: at rest
    assert np.linalg.norm(command) <= controller.v_pref + 1e-9
    first_ids = controller.last.track_ids.copy()
    xy, vel = crowd_at(0.25)
    order = [2, 0, 1]
    controller.act(pose, (0.0, 0.0), goal, xy[order], [0.3, 0.3, 0.3], 0.25)
    np.testing.assert_allclose(controller.last.humans_velocity, vel[order], atol=1e-9)
    np.testing.assert_array_equal(controller.last.track_ids, first_ids[order])
    # A human disappears, a new one appears far away; the others keep their tracks.
    xy, vel = crowd_at(0.5)
    seen = np.vstack([xy[[0, 2]], [[3.5, 3.5]]])
    controller.act(pose, (0.0, 0.0), goal, seen, 0.3, 0.5)
    np.testing.assert_allclose(controller.last.humans_velocity[:2], vel[[0, 2]], atol=1e-9)
    np.testing.assert_array_equal(controller.last.humans_velocity[2], 0.0)
    assert controller.last.track_ids[2] not in first_ids
    # The hidden human comes back within the track timeout: its track and velocity resume.
    xy, vel = crowd_at(0.75)
    controller.act(pose, (0.0, 0.0), goal, xy, 0.3, 0.75)
    np.testing.assert_array_equal(controller.last.track_ids, first_ids)
    np.testing.assert_allclose(controller.last.humans_velocity, vel, atol=1e-9)


def test_controller_matches_by_id_when_given(sarl_onnx):
    c = Controller.from_onnx(sarl_onnx, smoothing=0.5)
    xy, vel = crowd_at(0.0)
    c.act((0, -4, 0), (0, 0), (0, 4), xy, 0.3, 0.0, humans_ids=["a", "b", "c"])
    xy, vel = crowd_at(0.5)
    c.act((0, -4, 0), (0, 0), (0, 4), xy[::-1], 0.3, 0.5, humans_ids=["c", "b", "a"])
    np.testing.assert_allclose(c.last.humans_velocity, 0.5 * vel[::-1], atol=1e-9)  # α = 0.5 from rest
    c.reset()
    c.act((0, -4, 0), (0, 0), (0, 4), xy[:2], 0.3, 0.0, humans_ids=[("cam", 1), ("cam", 2)])
    c.act((0, -4, 0), (0, 0), (0, 4), xy[1::-1] + 0.1, 0.3, 0.25, humans_ids=[("cam", 2), ("cam", 1)])
    np.testing.assert_allclose(c.last.humans_velocity, [[0.2, 0.2], [0.2, 0.2]], atol=1e-9)
    with pytest.raises(ValueError, match="distinct"):
        c.act((0, -4, 0), (0, 0), (0, 4), xy[:2], 0.3, 0.5, humans_ids=["x", "x"])


def test_controller_stops_at_the_goal_and_on_contact(controller):
    c = controller
    np.testing.assert_array_equal(c.act((1.0, 3.9, 0.0), (0.5, 0.5), (1.0, 4.0), [[3.0, 3.0]], 0.3, 0.0), 0.0)
    assert c.last.status == "goal_reached" and c.last.action == -1
    np.testing.assert_array_equal(c.act((0.0, 0.0, 0.0), (0.5, 0.5), (1.0, 4.0), [[0.5, 0.1]], 0.3, 0.25), 0.0)
    assert c.last.status == "collision"
    c.act((0.0, 0.0, 0.0), (0.5, 0.5), (1.0, 4.0), [[0.7, 0.1]], 0.3, 0.5)
    assert c.last.status == "move"


def test_controller_empty_crowd_moves_toward_the_goal(controller):
    command = controller.act((0.0, -4.0, 0.0), (0.0, 0.0), (0.0, 4.0), np.zeros((0, 2)), 0.3, 0.0)
    assert controller.last.status == "move" and command[1] > 0
    command = controller.act((0.0, -3.0, 0.0), (0.0, 0.5), (0.0, 4.0), [], [], 0.25)
    assert command[1] > 0


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(humans_xy=[[np.nan, 1.0]]), "humans_xy contains NaN or inf"),
        (dict(robot_pose=(0.0, np.inf, 0.0)), "robot_pose contains NaN or inf"),
        (dict(goal=(np.nan, 4.0)), "goal contains NaN or inf"),
        (dict(robot_velocity=(0.0,)), r"robot_velocity must have shape \(2,\)"),
        (dict(humans_xy=[1.0, 2.0, 3.0]), r"humans_xy must have shape \[n, 2\]"),
        (dict(humans_radius=[0.3, 0.3]), r"humans_radius must have shape \(1,\)"),
        (dict(humans_radius=-0.3), "humans_radius must be > 0"),
        (dict(t=np.nan), "t must be finite"),
    ],
)
def test_controller_rejects_bad_input(controller, change, message):
    args = dict(
        robot_pose=(0, -4, 0), robot_velocity=(0, 0), goal=(0, 4), humans_xy=[[1.0, 1.0]], humans_radius=0.3, t=0
    )
    args.update(change)
    with pytest.raises(ValueError, match=message):
        controller.act(**args)


def test_controller_time_must_increase(controller):
    controller.act((0, -4, 0), (0, 0), (0, 4), [[1.0, 1.0]], 0.3, 1.0)
    with pytest.raises(ValueError, match="t must increase"):
        controller.act((0, -4, 0), (0, 0), (0, 4), [[1.0, 1.0]], 0.3, 1.0)
    controller.reset()
    controller.act((0, -4, 0), (0, 0), (0, 4), [[1.0, 1.0]], 0.3, 0.0)


def test_controller_refuses_files_it_cannot_run(tmp_path, sarl_onnx):
    import onnx
    from onnx import TensorProto, helper

    with pytest.raises(FileNotFoundError):
        Controller.from_onnx(tmp_path / "missing.onnx")
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(ValueError, match="not a readable ONNX file"):
        Controller.from_onnx(tmp_path / "junk.onnx")
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [1])
    # opset and IR version pinned: a newer onnx's defaults can be ahead of what onnxruntime loads
    other = helper.make_model(
        helper.make_graph([helper.make_node("Identity", ["x"], ["y"])], "g", [x], [x]),
        opset_imports=[helper.make_opsetid("", export.EXPORT_OPSET)],
        ir_version=8,
    )
    other.graph.output[0].name = "y"
    onnx.save_model(other, str(tmp_path / "other.onnx"))
    with pytest.raises(ValueError, match="not an sb3-crowd policy export"):
        Controller.from_onnx(tmp_path / "other.onnx")
    proto = onnx.load(str(sarl_onnx))
    for p in proto.metadata_props:
        if p.key == "format_version":
            p.value = "99"
    onnx.save_model(proto, str(tmp_path / "future.onnx"))
    with pytest.raises(ValueError, match="unsupported export format version"):
        Controller.from_onnx(tmp_path / "future.onnx")
    with pytest.raises(ValueError, match="smoothing"):
        Controller.from_onnx(sarl_onnx, smoothing=0.0)


def test_deploy_imports_without_torch_sb3_or_the_simulator(sarl_onnx):
    """In a fresh interpreter where importing torch, stable_baselines3 or crowd_sim fails, the
    controller loads the file and acts."""
    code = textwrap.dedent(
        f"""
        import sys

        class Block:
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in ("torch", "stable_baselines3", "crowd_sim", "gymnasium", "numba"):
                    raise ImportError("blocked: " + name)
                return None

        sys.meta_path.insert(0, Block())
        from sb3_crowd.deploy import Controller

        c = Controller.from_onnx({str(sarl_onnx)!r})
        print(c.act((0.0, -4.0, 1.57), (0.0, 0.0), (0.0, 4.0), [[1.0, 0.0], [-1.0, 1.0]], 0.3, 0.0).tolist())
        loaded = sorted(m for m in sys.modules if m.split(".")[0] in ("torch", "stable_baselines3", "crowd_sim"))
        assert not loaded, loaded
        """
    )
    env = dict(os.environ, PYTHONPATH=str(Path(export.__file__).resolve().parents[1]))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    assert len(json.loads(out.stdout.strip().splitlines()[-1])) == 2


# -- every shipped model on the 500 test cases (slow) -----------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("name", shipped_models())
def test_every_shipped_model_on_the_500_test_cases(name, tmp_path, one_thread):
    """ONNX actions = DVL.predict (linear lookahead) on ≥ 99.9% of the visited states, and the
    position-only controller's success within 0.02 of the torch model's."""
    env = ENV[parse_shipped_name(name)[1]]
    path = export_onnx(name, tmp_path / f"{name}.onnx")
    parity = action_parity(name, path, env, 500)
    assert parity["share"] >= MIN_ACTION_PARITY, parity["mismatches"]
    loop = closed_loop_evaluate(path, env, 500)
    assert abs(loop["success_rate"] - parity["metrics"]["success_rate"]) <= MAX_SUCCESS_GAP


@pytest.mark.slow
def test_unicycle_export_runs_in_onnxruntime(tmp_path):
    from sb3_crowd import DVL
    from sb3_crowd.vec_env import make_crowd_vec_env

    th.manual_seed(0)
    model = DVL("SARLPolicy", make_crowd_vec_env("CrowdNav/CircleCrossing-v0", kinematics="unicycle"), il_episodes=0)
    path = export_onnx(model, tmp_path / "unicycle.onnx")
    c = Controller.from_onnx(path)
    assert c.kinematics == "unicycle"
    command = c.act((0.0, -4.0, 0.0), (0.0, 0.0), (0.0, 4.0), [[1.0, 0.0]], 0.3, 0.0)
    assert 0 <= command[0] <= 1.0 and abs(command[1]) <= np.pi / 4 + 1e-9
    config = env_config("CrowdNav/CircleCrossing-v0", kinematics="unicycle", lookahead="linear")
    venv = CrowdNavVectorEnv(num_envs=3, config=config, autoreset=False)
    obs, _ = venv.reset(options={"split": "test", "cases": np.arange(3)})
    q_onnx, a_onnx = session_q_values(inference_session(path), obs)
    np.testing.assert_allclose(q_onnx, export.policy_q_values(model.policy, obs), rtol=1e-5, atol=1e-5)
