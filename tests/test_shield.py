"""The one-step collision shield (sb3_crowd.shield): its mask is the simulator's own verdict,
a shielded policy collides only where every action does, and bad input is refused clearly."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import crowd_sim  # noqa: F401  (registers the envs)
from crowd_sim.env import env_config
from crowd_sim.fields import HUMAN, ROBOT
from crowd_sim.world import EVENT_COLLISION, action_table, action_velocities, observed_action_outcomes
from sb3_crowd.shield import Shielded, safe_actions

ENV_ID = "CrowdNav/CircleCrossing-v0"


def _batch(obs):
    return {k: np.asarray(v)[None] for k, v in obs.items()}


def _close_states(env_id, want=6, seed=0, **env_kwargs):
    """(env, obs) pairs in which some actions collide and some do not: the robot walks straight at
    its goal through the crowd until that happens."""
    config = env_config(env_id, **env_kwargs)
    found = []
    for episode in range(40):
        env = gym.make(env_id, **env_kwargs).unwrapped
        obs, _ = env.reset(seed=seed + episode)
        for _ in range(60):
            safe = safe_actions(config, _batch(obs))[0]
            if not safe.all():
                found.append((copy.deepcopy(env), obs))
                break
            goal = obs["robot"][ROBOT.goal] - obs["robot"][ROBOT.pos]
            heading = np.arctan2(goal[1], goal[0]) % (2 * np.pi)
            table = action_table(config)
            action = int(np.argmin(np.abs(table[:, 1] - heading) + 10 * (table[:, 0] < table[:, 0].max())))
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
        if len(found) >= want:
            return found
    raise AssertionError(f"{env_id}: only {len(found)} states with a colliding action in 40 episodes")


@pytest.mark.parametrize("env_id", [ENV_ID, "CrowdNav/CircleCrossingObstacles-v0"])
def test_the_mask_is_the_simulators_verdict_on_every_action(env_id):
    """Oracle: step a copy of the world with each of the 81 actions; an action is masked exactly
    when the simulator's step is a collision (the reference collision check uses the velocities
    the robot observed, so the two agree action for action)."""
    config = env_config(env_id)
    for env, obs in _close_states(env_id):
        safe = safe_actions(config, _batch(obs))[0]
        collides = np.array([copy.deepcopy(env).step(a)[4]["event"] == "collision" for a in range(config.n_actions)])
        assert collides.any() and not collides.all()
        np.testing.assert_array_equal(safe, ~collides)


def test_a_row_where_every_action_collides_is_left_alone():
    config = env_config(ENV_ID)
    env = gym.make(ENV_ID).unwrapped
    obs, _ = env.reset(seed=0)
    obs = _batch(obs)
    obs["humans"][0, 0, HUMAN.pos] = obs["robot"][0, ROBOT.pos]  # a human on top of the robot: every action collides
    vel, _ = action_velocities(config, action_table(config)[None], obs["robot"][:, ROBOT.theta, None])
    assert (observed_action_outcomes(config, obs, vel)[1] == EVENT_COLLISION).all()
    assert safe_actions(config, obs).all()


@pytest.fixture(scope="module")
def ppo_model():
    from stable_baselines3 import PPO

    from sb3_crowd.extractors import SARLExtractor
    from sb3_crowd.vec_env import make_crowd_vec_env

    th.manual_seed(0)
    env = make_crowd_vec_env(ENV_ID, n_envs=1, seed=0)
    kwargs = dict(policy_kwargs=dict(features_extractor_class=SARLExtractor))
    return PPO("MultiInputPolicy", env, n_steps=16, batch_size=16, seed=0, **kwargs)


@pytest.fixture(scope="module")
def straight_model(ppo_model):
    """A PPO model whose policy always takes the full-speed move straight up, from the start of
    every circle-crossing case (0, -4) to its goal (0, 4): through the crowd at the centre."""
    import copy as copying

    model = copying.deepcopy(ppo_model)
    table = action_table(env_config(ENV_ID))
    up = int(np.argmin(np.abs(table[:, 1] - np.pi / 2) - table[:, 0]))
    with th.no_grad():
        model.policy.action_net.weight.zero_()
        model.policy.action_net.bias.fill_(-10.0)
        model.policy.action_net.bias[up] = 10.0
    return model


def test_a_shielded_policy_collides_only_where_every_action_does(straight_model):
    config = env_config(ENV_ID)
    from sb3_crowd.evaluation import evaluate

    assert evaluate(straight_model, ENV_ID, 6, split="val", progress=False)["collision_rate"] > 0
    shielded = Shielded(straight_model, ENV_ID)
    unavoidable = collisions = 0
    for seed in range(6):
        env = gym.make(ENV_ID).unwrapped
        obs, _ = env.reset(seed=seed)
        for _ in range(200):
            action, _ = shielded.predict(obs, deterministic=True)
            batch = _batch(obs)
            vel, _ = action_velocities(config, action_table(config)[None], batch["robot"][:, ROBOT.theta, None])
            every_action_collides = (observed_action_outcomes(config, batch, vel)[1] == EVENT_COLLISION).all()
            obs, _, terminated, truncated, info = env.step(int(action))
            if info["event"] == "collision":
                collisions += 1
                unavoidable += bool(every_action_collides)
            if terminated or truncated:
                break
    assert collisions == unavoidable
    assert shielded.masked_steps > 0  # the straight walk meets people: the shield acted


def test_the_shield_keeps_the_policys_choice_when_it_is_safe(ppo_model):
    """Where nothing is masked the shielded action is the policy's own deterministic one; a
    single observation gives a single action, a batch a batch."""
    from sb3_crowd.vec_env import make_crowd_vec_env

    venv = make_crowd_vec_env(ENV_ID, n_envs=8, seed=3)
    obs = venv.reset()
    shielded = Shielded(ppo_model, ENV_ID)
    safe = safe_actions(env_config(ENV_ID), obs)
    own, _ = ppo_model.predict(obs, deterministic=True)
    got, _ = shielded.predict(obs, deterministic=True)
    free = safe.all(axis=1)
    assert free.any()
    np.testing.assert_array_equal(got[free], own[free])
    assert all(safe[i, a] for i, a in enumerate(got))
    single, _ = shielded.predict({k: v[0] for k, v in obs.items()}, deterministic=True)
    assert np.ndim(single) == 0 and single == got[0]
    sampled, _ = Shielded(ppo_model, ENV_ID, seed=0).predict(obs, deterministic=False)
    assert all(safe[i, a] for i, a in enumerate(sampled))


def test_the_shield_refuses_what_it_cannot_mask(ppo_model):
    from sb3_crowd.models import load_model

    with pytest.raises(TypeError, match="lookahead"):
        Shielded(load_model("sarl-invisible"), ENV_ID)
    with pytest.raises(ValueError, match="81"):
        Shielded(ppo_model, env_config(ENV_ID, rotation_samples=8))
    with pytest.raises(ValueError, match="discrete actions; the env has velocity"):
        safe_actions(env_config(ENV_ID, action_type="velocity"), {})


def test_eval_shield_flag(ppo_model, tmp_path, capsys):
    from sb3_crowd.cli import main

    path = tmp_path / "ppo.zip"
    ppo_model.save(path)
    assert main(["eval", "--model", str(path), "--episodes", "2", "--shield", "--no-progress"]) == 0
    assert "(shielded)" in capsys.readouterr().out
    assert main(["eval", "--model", "orca", "--episodes", "2", "--shield", "--no-progress"]) == 2
    assert "--shield needs a discrete-action PPO, A2C or DQN model, not ORCA" in capsys.readouterr().err


def test_the_envs_give_the_mask_to_sb3_contribs_maskable_ppo():
    """``action_masks()`` of the gymnasium env, the batched env and the SB3 adapter are the
    shield's mask; MaskablePPO trains on them and its masked choice is the shielded one."""
    sb3_contrib = pytest.importorskip("sb3_contrib")
    from sb3_contrib.common.maskable.utils import get_action_masks, is_masking_supported

    from sb3_crowd.vec_env import make_crowd_vec_env

    config = env_config(ENV_ID)
    env = gym.make(ENV_ID)
    obs, _ = env.reset(seed=1)
    np.testing.assert_array_equal(env.unwrapped.action_masks(), safe_actions(config, _batch(obs))[0])
    venv = make_crowd_vec_env(ENV_ID, n_envs=4, seed=2)
    obs = venv.reset()
    assert is_masking_supported(venv)
    masks = get_action_masks(venv)
    assert masks.shape == (4, config.n_actions)
    np.testing.assert_array_equal(masks, safe_actions(config, obs))
    np.testing.assert_array_equal(venv.env_method("action_masks", indices=[2])[0], masks[2])
    model = sb3_contrib.MaskablePPO("MultiInputPolicy", venv, n_steps=16, batch_size=32, n_epochs=1, seed=0)
    model.learn(64)
    obs = venv.reset()
    masked, _ = model.predict(obs, action_masks=get_action_masks(venv), deterministic=True)
    shielded, _ = Shielded(model, ENV_ID).predict(obs, deterministic=True)
    np.testing.assert_array_equal(masked, shielded)


def test_the_shielded_export_acts_as_the_shield(straight_model, tmp_path):
    """``export_onnx(..., shield=True)`` (``sb3-crowd export --shield``): the graph's action is the
    shielded one, on states where some actions collide, and the controller drives with it; value
    policies and velocity actions are refused."""
    pytest.importorskip("onnxruntime")
    import onnx

    from sb3_crowd.deploy import Controller
    from sb3_crowd.export import export_onnx, inference_session, session_outputs

    path = export_onnx(straight_model, tmp_path / "shielded.onnx", shield=True)
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert meta["shield"] == "true"
    plain = export_onnx(straight_model, tmp_path / "plain.onnx")
    assert {p.key: p.value for p in onnx.load(str(plain)).metadata_props}["shield"] == "false"
    config = env_config(ENV_ID, lookahead="linear")  # what the graph builds from positions and velocities
    shielded = Shielded(straight_model, config)
    session, plain_session = inference_session(path), inference_session(plain)
    changed = 0
    for _, obs in _close_states(ENV_ID, lookahead="linear"):
        batch = {k: v for k, v in _batch(obs).items() if k in ("robot", "humans", "humans_mask")}
        (_, action), (_, own) = session_outputs(session, batch), session_outputs(plain_session, batch)
        assert int(action[0]) == int(shielded.predict(_batch(obs), deterministic=True)[0][0])
        assert safe_actions(config, _batch(obs))[0, int(action[0])]
        changed += int(action[0] != own[0])
    assert changed > 0  # the straight walk heads into people: the graph's mask acted
    controller = Controller.from_onnx(path)
    controller.act((0.0, -4.0, np.pi / 2), (0.0, 0.0), (0.0, 4.0), [[0.0, -3.2]], 0.3, 0.0)
    assert controller.last.status == "move"
    # a human 0.8 m ahead: the straight move would touch them within the step, the graph turns away
    assert controller.last.action != int(np.argmax(controller.last.action_logits))
    with pytest.raises(ValueError, match="already charges collisions"):
        export_onnx("sarl-invisible", tmp_path / "v.onnx", shield=True)


def test_render_draws_the_shielded_policy(straight_model, tmp_path, capsys):
    """``sb3-crowd render --shield``: the shielded model's episode (the straight walk no longer
    ends in a collision on a case where it did), labelled as shielded; ORCA beside it stays as is."""
    from sb3_crowd.cli import main
    from sb3_crowd.visualize import render_to_file

    path = tmp_path / "straight.zip"
    straight_model.save(path)
    plain = render_to_file(tmp_path / "plain.png", model=str(path), case=0, split="val")["traces"][0]
    shielded = render_to_file(tmp_path / "shielded.png", model=str(path), case=0, split="val", shield=True)
    trace = shielded["traces"][0]
    assert plain.event == "collision" and trace.event != "collision"
    assert trace.label.endswith("(shielded)")
    argv = ["render", "--compare", "orca", str(path), "--shield", "--split", "val", "--out", str(tmp_path / "c.png")]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "(shielded)" in printed and "ORCA" in printed and "ORCA (shielded)" not in printed
    with pytest.raises(ValueError, match="--value-map"):
        render_to_file(tmp_path / "v.png", model=str(path), value_map=3, shield=True)
