"""``planning_discomfort_factor``: the value policies plan with a discomfort penalty of their own.

The lookahead's reward R(s, a) takes the factor (the compiled and the numpy path alike), the
value network and the TD targets do not change, the factor is saved with the model and goes into
the ONNX graph, and bad values are refused."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from crowd_sim.env import CrowdNavVectorEnv, env_config
from sb3_crowd import DVL
from sb3_crowd.dvl.policies import SARLPolicy
from sb3_crowd.models import load_model

ENV = "CrowdNav/CircleCrossing-v0"  # the invisible setting: the env's own factor is 0


def close_observations(cases=6, steps=12, config=None):
    """Observations of the test cases' first steps with the humans moved next to the robot, so
    that many of the 81 moves end inside the discomfort distance."""
    venv = CrowdNavVectorEnv(num_envs=cases, config=config or env_config(ENV), autoreset=False)
    obs, _ = venv.reset(options={"split": "test", "cases": np.arange(cases)})
    rng = np.random.default_rng(3)
    seen = []
    for _ in range(steps):
        seen.append({k: v.copy() for k, v in obs.items()})
        obs, *_ = venv.step(rng.integers(0, 81, cases))
    out = {k: np.concatenate([o[k] for o in seen]) for k in seen[0]}
    offset = rng.uniform(-0.8, 0.8, out["humans"][..., :2].shape).astype(np.float32)
    shift = out["robot"][:, None, :2] + offset - out["humans"][..., :2]
    for key in ("humans", "humans_next"):  # both moved alike: a linear lookahead stays linear
        out[key][..., :2] += shift
    return out


def model(factor=None):
    kwargs = {} if factor is None else {"policy_kwargs": dict(planning_discomfort_factor=factor)}
    return DVL("SARLPolicy", ENV, seed=0, device="cpu", verbose=0, **kwargs)


def rewards(policy, obs, generic=False):
    tensors = {k: th.as_tensor(v) for k, v in obs.items()}
    with th.no_grad():
        if generic:
            vel, _ = policy.next_robot(tensors["robot"])
            return policy._rewards(tensors, vel)[0].numpy()
        _, robot_next = policy.next_robot(tensors["robot"])
        return policy._lookahead_rewards(tensors, robot_next)[0].numpy().astype(np.float64)


def test_default_plans_with_the_envs_reward():
    policy = model().policy
    assert policy.planning_discomfort_factor is None
    assert policy.planning_config is policy.crowd_config
    assert policy.crowd_config.discomfort_penalty_factor == 0.0


def test_the_factor_adds_its_penalty_to_the_lookahead_reward():
    obs = close_observations()
    base, planned = model().policy, model(2.0).policy
    assert planned.crowd_config == base.crowd_config  # the env's config is kept as it is
    assert planned.planning_config.discomfort_penalty_factor == 2.0
    r0, r2 = rewards(base, obs), rewards(planned, obs)
    diff = r2 - r0
    assert (diff <= 1e-7).all()  # a penalty, never a bonus
    penalised = diff < -1e-7
    assert penalised.mean() > 0.02  # the moves into the discomfort zone (many others collide)
    # (d_min - 0.2) * factor * dt, with d_min in (0, 0.2): at most 0.2 * 2 * 0.25 below
    assert diff.min() >= -0.2 * 2.0 * 0.25 - 1e-6
    # the compiled kernel and the numpy reward agree on the planning reward
    np.testing.assert_allclose(r2, rewards(planned, obs, generic=True), rtol=0, atol=1e-6)


def test_the_factor_changes_actions_not_values():
    obs = close_observations()
    base, planned = model(), model(2.0)
    planned.policy.load_state_dict(base.policy.state_dict())
    tensors = {k: th.as_tensor(v) for k, v in obs.items()}
    with th.no_grad():
        assert th.equal(base.policy.value(tensors), planned.policy.value(tensors))
        q0, q2 = base.policy.q_values(tensors), planned.policy.q_values(tensors)
    assert not th.equal(q0, q2)
    rewards_ = th.zeros(len(obs["robot"]))
    dones = th.zeros(len(obs["robot"]))
    assert th.equal(
        base.td_targets(rewards_, tensors, dones, tensors), planned.td_targets(rewards_, tensors, dones, tensors)
    )


def test_the_factor_is_saved_with_the_model(tmp_path):
    m = model(1.5)
    m.save(tmp_path / "m.zip")
    loaded = load_model(str(tmp_path / "m.zip"))
    assert loaded.policy.planning_discomfort_factor == 1.5
    assert loaded.policy.planning_config.discomfort_penalty_factor == 1.5
    assert loaded.policy.crowd_config.discomfort_penalty_factor == 0.0


def test_the_exported_graph_plans_with_the_factor():
    """The module ``sb3-crowd export`` writes gives the planning policy's Q values and actions."""
    from sb3_crowd import export

    config = env_config(ENV, lookahead="linear")
    th.manual_seed(0)
    policies = [
        SARLPolicy(*_spaces(), lr_schedule=lambda _: 1e-3, crowd_config=config, planning_discomfort_factor=f).eval()
        for f in (None, 2.0)
    ]
    policies[1].load_state_dict(policies[0].state_dict())
    obs = close_observations(config=config)
    q = []
    for policy in policies:
        graph = export.LookaheadGraph(policy).eval()
        with th.no_grad():
            q_graph, a_graph = graph(*(th.as_tensor(obs[k]) for k in export.INPUT_NAMES))
        q_policy = export.policy_q_values(policy, obs)
        np.testing.assert_allclose(q_graph.numpy(), q_policy, rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(a_graph.numpy(), q_policy.argmax(1))
        q.append(q_policy)
    assert not np.array_equal(q[0], q[1])
    assert export.onnx_metadata(policies[1])  # its metadata is written from the planning config


@pytest.mark.parametrize(
    "bad, error", [(-0.1, ValueError), (float("nan"), ValueError), (float("inf"), ValueError), ("2", TypeError)]
)
def test_bad_factors_are_refused(bad, error):
    with pytest.raises(error, match="planning_discomfort_factor"):
        SARLPolicy(
            *_spaces(),
            lr_schedule=lambda _: 1e-3,
            planning_discomfort_factor=bad,
        )


def _spaces():
    from crowd_sim.env import make_spaces

    return make_spaces(env_config(ENV))


def test_eval_plans_with_the_given_factor(tmp_path, capsys):
    """``sb3-crowd eval --planning-discomfort`` changes the shipped model's decisions, not the
    env's reward; bad input is a one-line error."""
    import json

    from sb3_crowd.cli import main

    rows = {}
    for factor in (None, 5.0):
        out = tmp_path / f"{factor}.json"
        extra = [] if factor is None else ["--planning-discomfort", str(factor)]
        argv = ["eval", "--model", "sarl-invisible", "--episodes", "20", "--no-progress", "--json", str(out), *extra]
        assert main(argv) == 0
        rows[factor] = json.load(open(out))
    assert "planning discomfort 5" in capsys.readouterr().out
    assert rows[5.0]["discomfort_freq"] < rows[None]["discomfort_freq"]
    for argv, message in (
        (["--model", "sarl-invisible", "--planning-discomfort", "-1"], ">= 0"),
        (["--model", "orca", "--planning-discomfort", "1"], "not ORCA"),
    ):
        assert main(["eval", "--episodes", "2", "--no-progress", *argv]) == 2
        assert message in capsys.readouterr().err


def test_the_recipes_final_factor_is_set_on_the_selected_model(tmp_path):
    """``final_planning_discomfort_factor`` (the visible recipe's): training and selection plan
    as before, then ``model.zip`` plans with the factor, its val metrics are measured again so,
    and a rerun of the finished run gives the same file and summary."""
    from sb3_crowd.training import selection_report, train

    out = str(tmp_path / "run")
    kwargs = dict(
        overrides={
            "n_timesteps": 256,
            "n_envs": 8,
            "il_episodes": 8,
            "il_epochs": 1,
            "final_planning_discomfort_factor": 3.0,
            "validation_planning": "training",  # validated as trained, then measured again at 3
            "selection": "score",
        },
        val_freq=128,
        val_cases=16,
        progress_bar=False,
        verbose=0,
        snapshots=True,
    )
    summary = train("dvl", "sarl", "CrowdNav/CircleCrossingVisible-v0", out, **kwargs)
    selected = summary["selected"]
    assert selected["planning_discomfort_factor"] == 3.0
    from sb3_crowd.callbacks import selection_score

    point = max(summary["history"], key=selection_score)
    assert selected["timesteps"] == point["timesteps"]
    assert selected["selected_on"]["reward"] == point["reward"]  # what selection saw, kept
    loaded = load_model(summary["model"])
    assert loaded.policy.planning_discomfort_factor == 3.0
    snapshot = load_model(point["snapshot"])  # the same network, planning with the env's reward
    assert snapshot.policy.planning_discomfort_factor is None
    for a, b in zip(loaded.policy.parameters(), snapshot.policy.parameters()):
        assert th.equal(a, b)
    from sb3_crowd.evaluation import evaluate

    snapshot.policy.set_planning_discomfort_factor(3.0)
    again = evaluate(snapshot, "CrowdNav/CircleCrossingVisible-v0", 16, split="val", progress=False)
    assert again["discomfort_freq"] == selected["discomfort_freq"]
    assert "planning with discomfort factor 3" in selection_report(summary)[0]
    import json

    assert json.load(open(tmp_path / "run" / "hyperparameters.json"))["final_planning_discomfort_factor"] == 3.0
    rerun = train("dvl", "sarl", "CrowdNav/CircleCrossingVisible-v0", out, **kwargs)
    assert rerun["selected"] == selected


def test_bad_final_factors_are_refused(tmp_path):
    from sb3_crowd.training import train

    for bad, message in ((-1.0, ">= 0"), ("x", "must be a number")):
        with pytest.raises(ValueError, match=f"final_planning_discomfort_factor.*{message}"):
            train(
                "dvl",
                "sarl",
                "CrowdNav/CircleCrossingVisible-v0",
                str(tmp_path / "run"),
                overrides={"final_planning_discomfort_factor": bad},
            )
