"""The method registry: one entry makes a new method trainable, loadable and evaluable everywhere."""

from __future__ import annotations

import json

import gymnasium as gym
import pytest
import torch as th
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from sb3_crowd import cli, reproduce, zoo
from sb3_crowd.dvl import DVL
from sb3_crowd.dvl.policies import ValuePolicy
from sb3_crowd.methods import BUILTIN, Method, get_method, method_of_policy, methods, register_method, unregister_method
from sb3_crowd.models import load_model, safe_globals
from sb3_crowd.state import JOINT_STATE_DIM, SELF_STATE_DIM, observation_joint_state, self_state

ENV = "CrowdNav/CircleCrossing-v0"


class MeanPoolExtractor(BaseFeaturesExtractor):
    """A small extra method: an MLP of each joint state, averaged over the present humans
    (SARL without attention): obs -> [s, mean e_i] ``[batch, 6 + 16]``."""

    def __init__(self, observation_space: gym.spaces.Dict, hidden: int = 16):
        super().__init__(observation_space, features_dim=SELF_STATE_DIM + hidden)
        self.embed = nn.Sequential(nn.Linear(JOINT_STATE_DIM, hidden), nn.ReLU())

    def forward(self, observations):
        state = observation_joint_state(observations)
        mask = observations["humans_mask"][..., None]
        e = self.embed(state) * mask
        mean = e.sum(dim=1) / mask.sum(dim=1).clamp(min=1.0)
        return th.cat([self_state(observations["robot"]), mean], dim=1)


class MeanPoolPolicy(ValuePolicy):
    def __init__(self, *args, **kwargs):
        kwargs.setdefault("features_extractor_class", MeanPoolExtractor)
        super().__init__(*args, **kwargs)


@pytest.fixture
def mean_pool():
    method = register_method(
        Method(
            "mean_pool",
            "Mean-Pool",
            MeanPoolPolicy,
            MeanPoolExtractor,
            description="SARL's embedding, mean-pooled (no attention).",
        )
    )
    yield method
    unregister_method("mean_pool")


def test_builtin_methods_in_the_papers_row_order():
    assert BUILTIN == ("cadrl", "lstm_rl", "sarl", "lm_sarl", "sarl_obstacles")
    assert [get_method(m).label for m in BUILTIN] == ["CADRL", "LSTM-RL", "SARL", "LM-SARL", "SARL+obstacles"]
    assert get_method("sarl").paper_rows["invisible"]["success_rate"] == 1.00
    assert get_method("cadrl").env_kwargs == {"human_num": 1, "max_humans": 5}
    assert get_method("cadrl").config_file == "dvl_cadrl.yml" and get_method("sarl").config_file == "dvl.yml"
    for name in BUILTIN:  # every reader sees the same policies
        policy = get_method(name).policy
        assert DVL.policy_aliases[policy.__name__] is policy
        assert (policy.__module__, policy.__qualname__) in safe_globals()
        assert zoo.extra_names()[policy.__name__] is policy
        assert method_of_policy(policy.__name__).name == name
    # the tables' settings have no obstacles: a method that needs them is no row
    assert reproduce.table_methods() == ("orca", "cadrl", "lstm_rl", "sarl", "lm_sarl")


def test_register_method_errors():
    with pytest.raises(ValueError, match="already registered"):
        register_method(get_method("sarl"))
    with pytest.raises(ValueError, match="lower-case"):
        register_method(Method("Bad Name", "x", MeanPoolPolicy, MeanPoolExtractor))
    with pytest.raises(ValueError, match="ORCA baseline"):
        register_method(Method("orca", "x", MeanPoolPolicy, MeanPoolExtractor))
    with pytest.raises(TypeError, match="ValuePolicy"):
        register_method(Method("x", "x", MeanPoolExtractor, MeanPoolExtractor))
    with pytest.raises(TypeError, match="BaseFeaturesExtractor"):
        register_method(Method("x", "x", MeanPoolPolicy, MeanPoolPolicy))
    with pytest.raises(ValueError, match="unknown method 'nope'.*sarl"):
        get_method("nope")
    with pytest.raises(ValueError, match="built-in"):
        unregister_method("sarl")
    assert "x" not in methods()


def test_a_registered_method_trains_loads_safely_and_evaluates_through_the_cli(mean_pool, tmp_path, capsys):
    out = tmp_path / "run"
    code = cli.main(
        [
            "train",
            "--policy",
            "mean_pool",
            "--env",
            ENV,
            "--out",
            str(out),
            "--timesteps",
            "64",
            "--n-envs",
            "2",
            "--val-cases",
            "4",
            "--no-progress",
            "--verbose",
            "0",
            "--hyperparams",
            "il_episodes=2",
            "il_epochs=1",
            "batch_size=16",
            "buffer_size=1000",
        ]
    )
    assert code == 0, capsys.readouterr().err
    hyper = json.loads((out / "hyperparameters.json").read_text())
    assert hyper["policy"] == "MeanPoolPolicy"
    # safe loading: no unrestricted unpickling, the registered classes are allowed
    model = load_model(out / "model.zip", trusted=False)
    assert type(model.policy) is MeanPoolPolicy
    assert isinstance(model.policy.value_net.features_extractor, MeanPoolExtractor)
    json_path = tmp_path / "row.json"
    code = cli.main(
        [
            "eval",
            "--model",
            str(out / "model.zip"),
            "--env",
            ENV,
            "--episodes",
            "3",
            "--no-progress",
            "--json",
            str(json_path),
        ]
    )
    assert code == 0, capsys.readouterr().err
    row = json.loads(json_path.read_text())
    assert row["episodes"] == 3 and 0.0 <= row["success_rate"] <= 1.0
    # the tables gain its row, labelled from the registry, with no paper numbers
    assert reproduce.table_methods()[-1] == "mean_pool" and reproduce.label("mean_pool") == "Mean-Pool"
    assert reproduce.paper_row("invisible", "mean_pool") == {}
    assert reproduce.within_tolerance({"success_rate": 1.0}, {}) == {}


def test_an_unregistered_methods_file_is_refused_by_the_safe_loader(mean_pool, tmp_path):
    env = gym.make(ENV)
    model = DVL("MeanPoolPolicy", env, il_episodes=0, buffer_size=10, device="cpu")
    model.save(tmp_path / "m.zip")
    unregister_method("mean_pool")
    with pytest.raises(ValueError, match="not on the safe list"):
        load_model(tmp_path / "m.zip", trusted=False)
    register_method(mean_pool)  # the fixture unregisters it again


def test_training_rejects_an_unknown_method(tmp_path, capsys):
    code = cli.main(["train", "--policy", "nope", "--env", ENV, "--out", str(tmp_path / "r")])
    assert code == 2
    assert "unknown policy 'nope'" in capsys.readouterr().err


def test_a_foreign_crowd_sim_package_is_refused_with_a_clear_error(tmp_path):
    """CrowdNav and its forks install another package named crowd_sim (docs/environments.md)."""
    import os
    import subprocess
    import sys

    fake = tmp_path / "crowd_sim"
    fake.mkdir()
    (fake / "__init__.py").write_text("# the authors' CrowdNav simulator would be here\n")
    env = dict(os.environ, PYTHONPATH=str(tmp_path))
    run = subprocess.run(
        [sys.executable, "-c", "import sb3_crowd"], capture_output=True, text=True, env=env, cwd=tmp_path
    )
    assert run.returncode != 0
    assert f"loads {fake / '__init__.py'}, which is not sb3-crowd's simulator" in run.stderr
    assert "virtual environment" in run.stderr
