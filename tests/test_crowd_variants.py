"""Training crowds beyond the paper's: a crowd of varying size (``min_humans``) and a unicycle robot.

A varied crowd draws each episode's number of humans, so one model can be trained for 1-20 humans
and still be selected on the five-human validation cases; a unicycle robot is pretrained on the
ORCA paths with the heading of motion, and evaluated on a unicycle without being told so.
"""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import crowd_sim  # noqa: F401  (registers the envs)
from crowd_sim.config import CrowdNavConfig
from crowd_sim.env import CrowdNavVectorEnv
from crowd_sim.fields import ROBOT
from crowd_sim.scenarios import episode_human_num, reference_rng, sample_humans

ENV = "CrowdNav/CircleCrossing-v0"
TINY = [
    "--timesteps",
    "64",
    "--n-envs",
    "2",
    "--val-freq",
    "0",
    "--val-cases",
    "3",
    "--no-progress",
    "--verbose",
    "0",
    "--hyperparams",
    "il_episodes=3",
    "il_epochs=1",
    "batch_size=16",
    "buffer_size=1000",
]


# -- a crowd of varying size ------------------------------------------------------------------------
def test_each_episode_draws_its_crowd_size_from_the_range():
    env = gym.make(ENV, human_num=8, min_humans=2)
    counts = []
    for seed in range(400):
        obs, _ = env.reset(seed=seed)
        assert obs["humans"].shape == (8, 5)  # max_humans follows human_num: every size fits
        counts.append(int(obs["humans_mask"].sum()))
    assert set(counts) == set(range(2, 9))
    hist = np.bincount(counts, minlength=9)[2:]
    assert hist.min() > 400 / 7 * 0.5  # uniform, not piled on one end


def test_a_fixed_crowd_draws_no_count():
    """Without ``min_humans`` nothing extra is drawn: the reference cases keep their scenes."""
    config = CrowdNavConfig()
    rng = reference_rng("test", 3)
    state = rng.get_state()[1].copy()
    assert episode_human_num(rng, config) == 5
    assert np.array_equal(rng.get_state()[1], state)
    fixed = sample_humans(reference_rng("test", 3), config)
    ranged = sample_humans(reference_rng("test", 3), config.replace(min_humans=5))  # one draw, then the same crowd size
    assert len(fixed.position) == len(ranged.position) == 5
    assert not np.allclose(fixed.position, ranged.position)  # the count's draw shifts the stream


def test_varied_reference_cases_are_reproducible_and_vary():
    config = CrowdNavConfig(human_num=20, min_humans=1)
    sizes = [len(sample_humans(reference_rng("train", c), config).position) for c in range(60)]
    again = [len(sample_humans(reference_rng("train", c), config).position) for c in range(60)]
    assert sizes == again
    assert min(sizes) < 6 and max(sizes) > 15
    venv = CrowdNavVectorEnv(num_envs=4, config=config)
    obs, _ = venv.reset(options={"split": "train", "cases": np.arange(4)})
    assert obs["humans_mask"].sum(axis=1).tolist() == sizes[:4]


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(human_num=5, min_humans=6), r"min_humans must be in \[0, human_num=5\], got 6"),
        (dict(human_num=5, min_humans=-1), r"min_humans must be in \[0, human_num=5\], got -1"),
        (dict(scenario="mixed", min_humans=1), "scenario 'mixed' draws its own number of humans"),
    ],
)
def test_bad_crowd_ranges_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        CrowdNavConfig(**kwargs)
    with pytest.raises(TypeError, match="min_humans must be an int"):
        CrowdNavConfig(min_humans=1.5)


def test_a_varied_run_is_selected_on_the_five_human_val_cases(tmp_path):
    from sb3_crowd.cli import main
    from sb3_crowd.evaluation import evaluate
    from sb3_crowd.models import load_model
    from sb3_crowd.training import validation_env_kwargs

    assert validation_env_kwargs({"human_num": 20, "min_humans": 1, "max_humans": 20}) == {"max_humans": 20}
    out = tmp_path / "varied"
    args = ["train", "--env", ENV, "--out", str(out), *TINY, "env_kwargs={human_num: 12, min_humans: 1}"]
    assert main(args) == 0
    model = load_model(str(out / "model.zip"))
    assert model.observation_space["humans"].shape == (12, 5)
    for humans in (5, 12):  # the model takes any crowd up to its slots, and a smaller obs too
        assert evaluate(model, ENV, 2, human_num=humans, progress=False)["episodes"] == 2


def _value_net_of(name):
    from stable_baselines3.common.save_util import load_from_zip_file

    from sb3_crowd.models import resolve_model_path

    _, params, _ = load_from_zip_file(str(resolve_model_path(name)), device="cpu", load_data=False)
    return {k: v for k, v in params["policy"].items() if k.startswith("value_net.")}


def test_a_run_fine_tunes_a_shipped_model_on_a_varied_crowd(tmp_path, capsys):
    """--init-from: the run starts from the model's V (no imitation), its target and average too."""
    import torch as th
    from stable_baselines3.common.callbacks import BaseCallback

    from sb3_crowd.training import train

    class AtStart(BaseCallback):
        def _on_training_start(self):
            policy = self.model.policy
            self.nets = {
                n: {k: v.clone() for k, v in getattr(policy, n).state_dict().items()}
                for n in ("value_net", "value_net_target", "value_net_average")
            }

        def _on_step(self):
            return True

    seen = AtStart()
    out = tmp_path / "fine_tuned"
    overrides = dict(
        n_timesteps=64, n_envs=2, batch_size=16, buffer_size=1000, env_kwargs={"human_num": 12, "min_humans": 1}
    )
    summary = train(
        "dvl",
        "sarl",
        ENV,
        str(out),
        overrides=overrides,
        val_freq=0,
        val_cases=3,
        progress_bar=False,
        verbose=0,
        init_from="sarl-invisible",
        callbacks=[seen],
    )
    source = _value_net_of("sarl-invisible")
    for net in seen.nets.values():
        assert all(th.equal(net[k[len("value_net.") :]], v) for k, v in source.items())
    settings = json.loads((out / "hyperparameters.json").read_text())
    assert settings["il_episodes"] == 0 and settings["init_from"]["model"] == "sarl-invisible"
    assert len(settings["init_from"]["sha256"]) == 64
    assert not summary["pretrain_s"]  # no ORCA imitation ran
    # the CLI passes it, and a resume must start from the same model
    from sb3_crowd.cli import main

    capsys.readouterr()
    assert main(["train", "--env", ENV, "--out", str(out), *TINY, "--init-from", "lstm_rl-invisible"]) == 2
    assert "init_from" in capsys.readouterr().err


@pytest.mark.parametrize(
    "algo, policy, model, error, message",
    [
        ("dvl", "sarl", "lstm_rl-invisible", ValueError, "does not fit this run's method"),
        ("dvl", "sarl", "no-such-model", FileNotFoundError, "no model file"),
        ("ppo", "sarl", "sarl-invisible", ValueError, "only DVL runs start from a trained model"),
    ],
)
def test_init_from_a_model_that_cannot_start_the_run_is_refused(tmp_path, algo, policy, model, error, message):
    from sb3_crowd.training import train

    out = tmp_path / "run"
    with pytest.raises(error, match=message):
        train(
            algo,
            policy,
            ENV,
            str(out),
            overrides=dict(n_timesteps=64, n_envs=2),
            val_freq=0,
            val_cases=3,
            progress_bar=False,
            verbose=0,
            init_from=model,
        )
    assert not (out / "model.zip").exists()


# -- a unicycle robot -------------------------------------------------------------------------------
def test_unicycle_demonstrations_face_where_they_move():
    from sb3_crowd.imitation import collect_demonstrations

    config = CrowdNavConfig(kinematics="unicycle")
    demos = collect_demonstrations(config, 3)
    robot = demos.obs["robot"]
    speed = np.hypot(robot[:, ROBOT.vx], robot[:, ROBOT.vy])
    moving = speed > 1e-3
    assert moving.mean() > 0.8
    heading = np.arctan2(robot[moving, ROBOT.vy], robot[moving, ROBOT.vx])
    assert np.allclose(np.cos(robot[moving, ROBOT.theta]), np.cos(heading), atol=1e-5)
    assert np.allclose(np.sin(robot[moving, ROBOT.theta]), np.sin(heading), atol=1e-5)
    assert np.allclose(robot[~moving, ROBOT.theta], np.pi / 2)  # at rest at the start: the start heading
    holonomic = collect_demonstrations(CrowdNavConfig(), 3)  # the same ORCA paths and value targets
    assert np.array_equal(holonomic.returns, demos.returns)
    assert np.allclose(holonomic.obs["robot"][:, ROBOT.theta], np.pi / 2)


def test_a_unicycle_model_trains_and_is_evaluated_on_a_unicycle(tmp_path, capsys):
    from sb3_crowd.cli import main
    from sb3_crowd.models import load_model, model_env_kwargs

    out = tmp_path / "uni"
    assert main(["train", "--env", ENV, "--out", str(out), *TINY, "env_kwargs={kinematics: unicycle}"]) == 0
    model = load_model(str(out / "model.zip"))
    assert model_env_kwargs(model) == {"kinematics": "unicycle"}
    assert model_env_kwargs(load_model("sarl-invisible")) == {}
    capsys.readouterr()
    assert main(["eval", "--model", str(out / "model.zip"), "--episodes", "2", "--no-progress"]) == 0
    assert "| " + str(out / "model.zip") in capsys.readouterr().out
