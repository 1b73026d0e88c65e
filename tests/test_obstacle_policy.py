"""SARL+obstacles (method ``sarl_obstacles``): the extractor, the obstacle-aware lookahead, training,
evaluation and safe loading; plain SARL on the obstacle envs; the batched robot-obstacle check."""

from __future__ import annotations

import copy
import json

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import crowd_sim  # noqa: F401  (registers the CrowdNav/ ids)
from crowd_sim.obstacles import (
    obstacle_segments,
    point_segment_distance,
    swept_disc_hits,
    swept_disc_overlaps,
)
from crowd_sim.world import action_table
from sb3_crowd import cli
from sb3_crowd.dvl import DVL
from sb3_crowd.dvl.policies import ObstacleValueNetwork, SARLObstaclesPolicy, empty_crowd_value
from sb3_crowd.extractors import SARLExtractor, SARLObstaclesExtractor
from sb3_crowd.methods import get_method
from sb3_crowd.models import load_model
from sb3_crowd.reproduce import learned_methods
from sb3_crowd.state import OBSTACLE_STATE, obstacle_state

ENV = "CrowdNav/CircleCrossingObstacles-v0"


def _obs(env_id: str = ENV, n: int = 3, seed: int = 0, **kwargs) -> dict:
    """A batch of ``n`` reset observations as float32 tensors."""
    venv = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kwargs)
    obs, _ = venv.reset(seed=seed)
    venv.close()
    return {k: th.as_tensor(v) for k, v in obs.items()}


def _extractor(env_id: str = ENV, **kwargs) -> SARLObstaclesExtractor:
    th.manual_seed(0)
    return SARLObstaclesExtractor(gym.make(env_id).observation_space, **kwargs).eval()


# -- the obstacle state and the extractor ------------------------------------------------------------
def test_obstacle_state_is_robot_centric():
    robot = th.tensor([[1.0, 2.0, 0.0, 0.0, 0.3, 1.0, 5.0, 1.0, 0.0]])  # at (1, 2), goal straight up (+y)
    segment = th.tensor([[[0.0, 3.0, 3.0, 3.0]]])  # y = 3 from x = 0 to x = 3 (world frame)
    state = obstacle_state(robot, segment, th.ones(1, 1))[0, 0]
    # Robot frame: x toward the goal (world +y), y to its left (world -x).
    assert state[OBSTACLE_STATE.ax_j].item() == pytest.approx(1.0) and state[
        OBSTACLE_STATE.ay_j
    ].item() == pytest.approx(1.0)
    assert state[OBSTACLE_STATE.bx_j].item() == pytest.approx(1.0) and state[
        OBSTACLE_STATE.by_j
    ].item() == pytest.approx(-2.0)
    assert state[OBSTACLE_STATE.closest_j].tolist() == pytest.approx([1.0, 0.0], abs=1e-6)
    assert state[OBSTACLE_STATE.clearance_j].item() == pytest.approx(1.0 - 0.3)
    assert state[OBSTACLE_STATE.d_g].item() == pytest.approx(3.0)
    padded = obstacle_state(robot, th.full((1, 1, 4), float("nan")), th.zeros(1, 1))
    assert th.equal(padded, th.zeros_like(padded))  # a padded slot is zeros, whatever it holds


def test_extractor_shapes_weights_and_masks():
    obs = _obs()
    ex = _extractor()
    n_seg = obs["obstacles"].shape[1]
    with th.no_grad():
        out = ex(obs)
    assert out.shape == (3, ex.features_dim) and ex.features_dim == 6 + 50
    assert ex.attention_weights.shape == (3, 5) and ex.obstacle_attention_weights.shape == (3, n_seg)
    total = ex.attention_weights.sum(1) + ex.obstacle_attention_weights.sum(1)
    assert th.allclose(total, th.ones(3), atol=1e-5)
    assert (ex.obstacle_attention_weights > 0).all()  # every edge is seen and attended to

    # A masked edge changes nothing, whatever its slot holds: the same as the edge not being there.
    masked = dict(obs)
    masked["obstacles"] = obs["obstacles"].clone()
    masked["obstacles"][:, 2] = th.tensor([1e6, -1e6, float("nan"), float("inf")])
    masked["obstacles_mask"] = obs["obstacles_mask"].clone()
    masked["obstacles_mask"][:, 2] = 0.0
    keep = [i for i in range(n_seg) if i != 2]
    dropped = dict(obs, obstacles=obs["obstacles"][:, keep], obstacles_mask=obs["obstacles_mask"][:, keep])
    with th.no_grad():
        a, b = ex(masked), ex(dropped)
    assert th.isfinite(a).all() and th.allclose(a, b, atol=1e-6)
    assert not th.allclose(a, out, atol=1e-4)  # ... while removing a real edge does change c
    assert (ex.obstacle_attention_weights >= 0).all()
    with th.no_grad():
        ex(masked)
    assert (ex.obstacle_attention_weights[:, 2] == 0).all()

    # A masked human is as absent as for SARL.
    humans = dict(obs, humans=obs["humans"].clone(), humans_mask=obs["humans_mask"].clone())
    humans["humans"][:, 0] = 1e6
    humans["humans_mask"][:, 0] = 0.0
    fewer = dict(obs, humans=obs["humans"][:, 1:], humans_mask=obs["humans_mask"][:, 1:])
    with th.no_grad():
        assert th.allclose(ex(humans), ex(fewer), atol=1e-6)

    # Nobody and no edge: c = 0, the features are the self state.
    empty = dict(
        obs, humans_mask=th.zeros_like(obs["humans_mask"]), obstacles_mask=th.zeros_like(obs["obstacles_mask"])
    )
    with th.no_grad():
        assert th.equal(ex(empty)[:, 6:], th.zeros(3, 50))


def test_extractor_is_invariant_to_the_order_of_the_edges():
    obs = _obs(n=4, seed=3)
    ex = _extractor()
    perm = th.randperm(obs["obstacles"].shape[1], generator=th.Generator().manual_seed(1))
    permuted = dict(obs, obstacles=obs["obstacles"][:, perm], obstacles_mask=obs["obstacles_mask"][:, perm])
    with th.no_grad():
        out = ex(obs)
        w = ex.obstacle_attention_weights.clone()
        out_p = ex(permuted)
    assert th.allclose(out, out_p, atol=1e-6)
    assert th.allclose(ex.obstacle_attention_weights, w[:, perm], atol=1e-6)
    # ... but not to where the edges are (it reads them)
    moved = dict(obs, obstacles=obs["obstacles"] + 0.5)
    with th.no_grad():
        assert not th.allclose(ex(moved), out, atol=1e-4)


def test_nearest_segments_attends_to_the_nearest_edges_only():
    obs = _obs(n=3, seed=2)
    k = 4
    few = _extractor(nearest_segments=k)
    every = _extractor()  # the same weights (same seed)
    nearest = dict(obs, obstacles=obs["obstacles"][:, :k], obstacles_mask=obs["obstacles_mask"][:, :k])
    with th.no_grad():
        out = few(obs)
        assert few.obstacle_attention_weights.shape == (3, k)
        assert th.allclose(out, every(nearest), atol=1e-6)  # the first k slots, the k nearest edges
        assert not th.allclose(out, every(obs), atol=1e-4)  # the farther edges are not read
    # the env lists the edges nearest first: the first k are the k nearest of all
    d = obs["obstacles"].shape[1]
    assert d > k
    with pytest.raises(ValueError, match="nearest_segments must be >= 1"):
        _extractor(nearest_segments=0)


def test_an_env_without_obstacles_is_a_clear_error():
    with pytest.raises(ValueError, match="needs an env with static obstacles.*'obstacles'"):
        SARLObstaclesExtractor(gym.make("CrowdNav/CircleCrossing-v0").observation_space)
    with pytest.raises(ValueError, match="needs an env with static obstacles"):
        DVL("SARLObstaclesPolicy", gym.make("CrowdNav/CircleCrossing-v0"), il_episodes=0, buffer_size=10, device="cpu")
    ex = _extractor()
    obs = _obs()
    with pytest.raises(ValueError, match="needs an env with static obstacles"):
        ex({k: v for k, v in obs.items() if not k.startswith("obstacles")})
    with pytest.raises(ValueError, match="obstacle_embedding_dims must end with"):
        _extractor(obstacle_embedding_dims=(64, 32))


# -- the robot-obstacle check, batched -------------------------------------------------------------
def test_the_batched_check_is_the_simulators_check():
    """swept_disc_hits with per-move edges and masks gives, move by move, what the simulator's
    swept_disc_overlaps gives for those edges (two-sided segments), and agrees with a densely
    sampled disc along the move."""
    rng = np.random.default_rng(0)
    polygons = crowd_sim.ENV_IDS[ENV]["obstacles"]
    segments = obstacle_segments(polygons)  # [17, 4]
    n, s = 400, len(segments)
    start = rng.uniform(-3.5, 3.5, (n, 2))
    end = start + rng.uniform(-0.4, 0.4, (n, 2))
    radius = rng.uniform(0.1, 0.5, n)
    mask = rng.random((n, s)) < 0.7
    batched = swept_disc_hits(start, end, radius, np.broadcast_to(segments, (n, s, 4)), mask)
    one_by_one = np.array(
        [
            swept_disc_overlaps(start[i], end[i], radius[i], [seg.reshape(2, 2) for seg in segments[mask[i]]])
            for i in range(n)
        ]
    )
    assert np.array_equal(batched, one_by_one) and 0 < batched.sum() < n
    # every edge observed and the robot outside the polygons: the simulator's decision itself
    outside = ~crowd_sim.obstacles.points_inside(start, polygons)
    full = swept_disc_hits(start[:, None], end[:, None], radius[:, None], segments[None], np.ones((n, 1, s)))[:, 0]
    assert np.array_equal(full[outside], swept_disc_overlaps(start, end, radius, polygons)[outside])
    # a shared [S, 4] and the same edges per point are the same distances
    assert np.array_equal(
        point_segment_distance(start, segments), point_segment_distance(start, np.broadcast_to(segments, (n, s, 4)))
    )
    # an independent check: the disc sampled at 401 points of its move
    t = np.linspace(0.0, 1.0, 401)[:, None, None]
    path = start[None] + t * (end - start)[None]  # [401, n, 2]
    gap = point_segment_distance(path, segments).min(axis=(0, 2)) - radius  # [n]
    step = np.linalg.norm(end - start, axis=1) / 400
    assert (full[gap < 0]).all()  # a sampled overlap is a hit
    assert (gap[full] < step[full] + 1e-12).all()  # a hit is within one sample of an overlap


# -- the lookahead -------------------------------------------------------------------------------------
def _wall_env():
    """A robot 0.1 m (clearance) below a wall between it and its goal, the humans far away."""
    wall = ((-2.0, 1.0), (2.0, 1.0))
    env = gym.make("CrowdNav/SquareCrossingVisible-v0", obstacles=[wall])
    env.reset(seed=0)
    w = env.unwrapped.world
    w.robot_pos[0] = (0.0, 0.6)
    w.robot_vel[0] = (0.0, 0.0)
    h = w.human_pos.shape[1]
    w.human_pos[0] = np.stack([np.full(h, 8.0), np.linspace(-6.0, -4.0, h)], axis=1)
    w.human_goal[0] = w.human_pos[0]
    w.human_vel[0] = w.human_next_vel[0] = 0.0
    return env


def test_the_lookahead_refuses_an_action_into_a_wall():
    env = _wall_env()
    world = env.unwrapped.world
    obs = {k: th.as_tensor(v) for k, v in world.observation().items()}
    config = env.unwrapped.config
    aware = DVL("SARLObstaclesPolicy", env, il_episodes=0, buffer_size=10, device="cpu").policy
    blind = DVL("SARLPolicy", env, il_episodes=0, buffer_size=10, device="cpu").policy
    look = aware.lookahead(obs)
    assert set(look["next_obs"]) >= {"obstacles", "obstacles_mask"}
    assert look["next_obs"]["obstacles"].shape == (81,) + obs["obstacles"].shape[1:]
    assert "obstacles" not in blind.lookahead(obs)["next_obs"]  # SARL's next states stay as they were

    # Every action's R(s, a) and end of episode are what the simulator makes of the step.
    sim_reward, sim_terminal = np.zeros(81), np.zeros(81, dtype=bool)
    for a in range(81):
        e = copy.deepcopy(env)
        _, sim_reward[a], sim_terminal[a], _, info = e.step(a)
        assert info["event"] in ("none", "collision") and info.get("collision_with") in (None, "obstacle")
    assert sim_terminal.sum() >= 3 and not sim_terminal.all()  # the setup has both kinds
    assert np.allclose(look["reward"][0].numpy(), sim_reward) and np.array_equal(
        look["terminal"][0].numpy(), sim_terminal
    )
    assert set(np.unique(sim_reward[sim_terminal])) == {config.collision_penalty}

    # With V the straight-to-goal value, SARL's lookahead walks into the wall; SARL+obstacles' does not.
    for policy in (aware, blind):
        policy.value_net.forward = lambda o, p=policy: empty_crowd_value(o["robot"], config, p.gamma)
        policy.value_net.lookahead_values = lambda *args: None  # SARL's broadcast path: through forward
    table = action_table(config)
    blind_action = int(blind.q_values(obs).argmax(1))
    aware_action = int(aware.q_values(obs).argmax(1))
    assert table[blind_action, 0] == config.robot_v_pref and np.isclose(table[blind_action, 1], np.pi / 2)
    assert sim_terminal[blind_action] and not sim_terminal[aware_action]
    assert aware.q_values(obs)[0, blind_action].item() == pytest.approx(config.collision_penalty)


def test_the_value_of_a_robot_alone_among_obstacles_is_learned():
    obs = _obs()
    policy = DVL("SARLObstaclesPolicy", gym.make(ENV), il_episodes=0, buffer_size=10, device="cpu").policy
    assert isinstance(policy.value_net, ObstacleValueNetwork)
    alone = dict(obs, humans_mask=th.zeros_like(obs["humans_mask"]))
    with th.no_grad():
        learned = policy.value_net.planning(policy.value_net.features_extractor(alone)).squeeze(-1)
        assert th.equal(policy.value(alone), learned)  # edges in view: f_v, not the empty-crowd value
        nothing = dict(alone, obstacles_mask=th.zeros_like(obs["obstacles_mask"]))
        exact = empty_crowd_value(obs["robot"], policy.crowd_config, policy.gamma)
        assert th.allclose(policy.value(nothing), exact)


# -- SARL on the obstacle envs ----------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", [ENV, "CrowdNav/Corridor-v0"])
def test_sarl_without_obstacle_input_ignores_the_extra_keys(env_id):
    env = gym.make(env_id)
    model = DVL("SARLPolicy", env, il_episodes=0, buffer_size=100, batch_size=8, device="cpu")
    ex = model.policy.value_net.features_extractor
    assert type(ex) is SARLExtractor
    obs = _obs(env_id)
    plain = {k: v for k, v in obs.items() if not k.startswith("obstacles")}
    with th.no_grad():
        assert th.equal(ex(obs), ex(plain))
        assert th.equal(model.policy.q_values(obs), model.policy.q_values(plain))
    single, _ = env.reset(seed=1)
    action, _ = model.predict(single, deterministic=True)
    assert 0 <= int(action) < 81
    model.learn(16)  # the replay buffer holds (and ignores) the obstacle keys


# -- training and the method ---------------------------------------------------------------------------------
def test_ppo_learns_with_the_extractor():
    from stable_baselines3 import PPO

    env = gym.make(ENV)
    model = PPO(
        "MultiInputPolicy",
        env,
        n_steps=128,
        batch_size=64,
        n_epochs=1,
        seed=0,
        device="cpu",
        policy_kwargs=dict(features_extractor_class=SARLObstaclesExtractor),
    )
    ex = model.policy.features_extractor
    assert type(ex) is SARLObstaclesExtractor
    before = [p.detach().clone() for p in ex.obstacle_embedding.parameters()]
    model.learn(256)
    assert model.num_timesteps >= 256
    assert any(not th.equal(b, p) for b, p in zip(before, ex.obstacle_embedding.parameters()))


def test_the_method_is_registered():
    method = get_method("sarl_obstacles")
    assert (method.label, method.policy, method.extractor) == (
        "SARL+obstacles",
        SARLObstaclesPolicy,
        SARLObstaclesExtractor,
    )
    assert method.needs_obstacles and method.config_file == "dvl_sarl_obstacles.yml"
    assert DVL.policy_aliases["SARLObstaclesPolicy"] is SARLObstaclesPolicy
    assert "sarl_obstacles" not in learned_methods()  # the paper's tables have no obstacles


def test_train_eval_and_safe_load_through_the_cli(tmp_path, capsys):
    out = tmp_path / "run"
    code = cli.main(
        [
            "train",
            "--algo",
            "dvl",
            "--policy",
            "sarl_obstacles",
            "--env",
            ENV,
            "--out",
            str(out),
            "--timesteps",
            "256",
            "--n-envs",
            "8",
            "--val-freq",
            "0",
            "--val-cases",
            "4",
            "--threads",
            "1",
            "--no-progress",
            "--verbose",
            "0",
            "--hyperparams",
            "il_episodes=4",
            "il_epochs=1",
            "batch_size=16",
            "buffer_size=2000",
        ]
    )
    assert code == 0, capsys.readouterr().err
    assert json.loads((out / "hyperparameters.json").read_text())["policy"] == "SARLObstaclesPolicy"
    capsys.readouterr()
    json_path = tmp_path / "row.json"
    code = cli.main(
        [
            "eval",
            "--model",
            str(out / "model.zip"),
            "--env",
            ENV,
            "--episodes",
            "5",
            "--no-progress",
            "--json",
            str(json_path),
        ]
    )
    assert code == 0, capsys.readouterr().err
    row = json.loads(json_path.read_text())
    assert row["episodes"] == 5 and 0.0 <= row["success_rate"] <= 1.0

    # The restricted loader: no unpickling; the same network as the trusted load.
    safe = load_model(out / "model.zip", trusted=False)
    trusted = load_model(out / "model.zip", trusted=True)
    assert type(safe.policy) is SARLObstaclesPolicy and safe.crowd_config.obstacles
    assert isinstance(safe.policy.value_net, ObstacleValueNetwork)
    obs = _obs(n=2, seed=5)
    with th.no_grad():
        assert th.equal(safe.policy.q_values(obs), trusted.policy.q_values(obs))


def test_a_model_of_the_empty_circle_runs_among_obstacles():
    """The ablation: a SARL trained without obstacle keys (the shipped one) is evaluated on an
    obstacle env, which it cannot see, instead of failing on the extra observation keys."""
    from sb3_crowd.evaluation import evaluate
    from sb3_crowd.models import load_model

    model = load_model("sarl-invisible")
    assert "obstacles" not in model.observation_space.spaces
    m = evaluate(model, "CrowdNav/CircleCrossingObstacles-v0", 4, progress=False)
    assert m["episodes"] == 4
    env = gym.make("CrowdNav/CircleCrossingObstacles-v0")
    obs, _ = env.reset(options={"split": "test", "case": 0})
    plain = {k: v for k, v in obs.items() if not k.startswith("obstacles")}
    assert model.predict(obs, deterministic=True)[0] == model.predict(plain, deterministic=True)[0]
