"""``averaging_tau`` for SB3's own algorithms: a Polyak average of the policy's parameters
(``sb3_crowd.model_free.PolicyAveraging``), validated, selected and saved in place of the policy.

The average follows θ̄ ← (1 − τ) θ̄ + τ θ once per update and starts from the policy ``learn()``
gets; inside ``averaged()`` the policy holds it and afterwards its own weights come back exactly;
a run's ``model.zip`` is an average and its checkpoint the online policy, with the average of the
checkpoint's step beside it, read back on resume (a missing one is said); the recipe key is
checked like DVL's, and the rl-zoo3 bridge turns it into the callback.
"""

import json
import os

import pytest
import stable_baselines3 as sb3
import torch as th
import yaml

from sb3_crowd.extractors import SARLExtractor
from sb3_crowd.hyperparams import validate_entry
from sb3_crowd.model_free import PolicyAveraging
from sb3_crowd.models import load_model
from sb3_crowd.training import train
from sb3_crowd.vec_env import make_crowd_vec_env

ENV_ID = "CrowdNav/CircleCrossing-v0"
TINY_PPO = dict(n_envs=2, n_steps=16, batch_size=16, n_epochs=1, bc_episodes=0)
RUN = dict(val_cases=3, val_freq=32, progress_bar=False, verbose=0, threads=1)


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def tiny_ppo():
    env = make_crowd_vec_env(ENV_ID, n_envs=2, seed=0)
    kwargs = dict(features_extractor_class=SARLExtractor)
    return sb3.PPO("MultiInputPolicy", env, n_steps=16, batch_size=16, n_epochs=1, seed=0, policy_kwargs=kwargs)


def parameters(model):
    return [p.detach().clone() for p in model.policy.parameters()]


def test_the_average_is_a_polyak_average_per_update_and_swaps_in_exactly():
    model = tiny_ppo()
    averaging = PolicyAveraging(0.25)
    averaging.init_callback(model)
    with averaging.averaged():  # before learn() starts there is no average: nothing is swapped
        assert averaging.average is None
    averaging.on_training_start({}, {})
    start = parameters(model)
    assert all(th.equal(a, p) for a, p in zip(averaging.average, start))  # starts from the policy
    with th.no_grad():
        for p in model.policy.parameters():
            p.add_(1.0)
    averaging.on_rollout_start()  # no env step since the start: no update to average
    assert all(th.equal(a, p) for a, p in zip(averaging.average, start))
    model.num_timesteps += 32
    averaging.on_rollout_start()
    online = parameters(model)
    for a, p0, p1 in zip(averaging.average, start, online):
        assert th.allclose(a, 0.75 * p0 + 0.25 * p1)
    with averaging.averaged():
        assert all(th.equal(p, a) for p, a in zip(model.policy.parameters(), averaging.average))
    assert all(th.equal(p, q) for p, q in zip(model.policy.parameters(), online))


def test_finish_with_average_leaves_the_average_in_the_policy():
    model = tiny_ppo()
    averaging = PolicyAveraging(0.5, finish_with_average=True)
    model.learn(64, callback=[averaging])
    assert all(th.equal(p, a) for p, a in zip(model.policy.parameters(), averaging.average))
    # ... and it is not the policy the last update left: the average lags it
    online = tiny_ppo()
    online.learn(64)
    assert any(not th.equal(p, q) for p, q in zip(model.policy.parameters(), online.policy.parameters()))


def test_after_a_cloning_callback_the_average_starts_from_the_clone():
    """rl-zoo3's order (the bridge's callbacks: ORCACloning, then PolicyAveraging)."""
    from sb3_crowd.model_free import BC_DEFAULTS, ORCACloning, clone_orca

    bc = dict(bc_episodes=4, bc_epochs=1)
    model, cloned = tiny_ppo(), tiny_ppo()
    clone_orca(cloned, ENV_ID, {}, {**BC_DEFAULTS, **bc}, seed=0)
    averaging = PolicyAveraging(1e-6)  # one update in 32 steps: the average barely moves
    model.learn(32, callback=[ORCACloning(ENV_ID, verbose=0, **bc), averaging])
    assert all(th.allclose(a, p, atol=1e-5) for a, p in zip(averaging.average, cloned.policy.parameters()))
    assert any(not th.allclose(a, p, atol=1e-5) for a, p in zip(averaging.average, tiny_ppo().policy.parameters()))


@pytest.mark.parametrize("tau", [0, 1.5, -0.1])
def test_a_bad_tau_is_refused(tau):
    with pytest.raises(ValueError, match="averaging_tau"):
        PolicyAveraging(tau)
    with pytest.raises(ValueError, match="ppo.yml: hyperparameter 'averaging_tau'"):
        validate_entry({"averaging_tau": tau}, "ppo.yml", ENV_ID, algo="ppo")


def test_a_run_selects_and_saves_the_average_and_resumes_it(tmp_path):
    out = tmp_path / "ppo_avg"
    overrides = dict(n_timesteps=64, averaging_tau=0.5, **TINY_PPO)
    run = dict(RUN, val_freq=0)  # validated once, when learn() ends: model.zip is that average
    summary = train("ppo", "sarl", ENV_ID, str(out), overrides=overrides, **run)
    assert json.loads((out / "hyperparameters.json").read_text())["averaging_tau"] == 0.5
    # the checkpoint is the online policy, its step's average beside it (and only that one)
    assert sorted(f for f in os.listdir(out) if f.startswith("policy_average_")) == ["policy_average_64.pt"]
    average = th.load(out / "policy_average_64.pt", weights_only=True)
    assert average["timesteps"] == 64 and average["tau"] == 0.5
    checkpoint = load_model(out / "checkpoint.zip")
    assert any(not th.equal(p, a) for p, a in zip(checkpoint.policy.parameters(), average["average"]))
    # the validation saw the average, after the last update: model.zip is it
    assert summary["selected"]["timesteps"] == 64
    selected = load_model(out / "model.zip")
    assert all(th.equal(p, a) for p, a in zip(selected.policy.parameters(), average["average"]))

    # resuming reads the checkpoint's average back (no warning) and keeps averaging from it
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        train("ppo", "sarl", ENV_ID, str(out), overrides={**overrides, "n_timesteps": 96}, **run)
    assert sorted(f for f in os.listdir(out) if f.startswith("policy_average_")) == ["policy_average_96.pt"]
    resumed = th.load(out / "policy_average_96.pt", weights_only=True)["average"]
    assert any(not th.equal(a, b) for a, b in zip(resumed, average["average"]))

    # a checkpoint without its average resumes with a fresh one, and says so
    os.remove(out / "policy_average_96.pt")
    with pytest.warns(UserWarning, match="no policy average for the checkpoint at 96 env steps"):
        train("ppo", "sarl", ENV_ID, str(out), overrides={**overrides, "n_timesteps": 128}, **run)


def test_the_rl_zoo3_bridge_makes_it_a_callback_for_sb3_algorithms_only(tmp_path):
    from sb3_crowd import zoo

    conf = tmp_path / "ppo.yml"
    conf.write_text(yaml.safe_dump({ENV_ID: {"policy": "MultiInputPolicy", "n_timesteps": 64, "averaging_tau": 0.1}}))
    copy = zoo.conf_for_rl_zoo3(str(conf), str(tmp_path / "logs"), algo="ppo")
    entry = yaml.safe_load(open(copy))[ENV_ID]
    assert "averaging_tau" not in entry
    assert entry["callback"] == [{"sb3_crowd.model_free.PolicyAveraging": {"tau": 0.1, "finish_with_average": True}}]
    # DVL's constructor takes the key: its file goes to rl-zoo3 as it is
    assert zoo.conf_for_rl_zoo3(str(conf), str(tmp_path / "logs"), algo="dvl") == str(conf)
    # on the command line too: the item moves into the copy
    argv = ["--algo", "ppo", "--env", ENV_ID, "-conf", str(conf), "-f", str(tmp_path / "logs2")]
    argv += ["--hyperparams", "averaging_tau:0.2", "n_epochs:1"]
    out = zoo.argv_for_rl_zoo3(argv)
    assert out[out.index("--hyperparams") + 1 :] == ["n_epochs:1"]
    copy = out[out.index("-conf") + 1]
    assert yaml.safe_load(open(copy))[ENV_ID]["callback"][0]["sb3_crowd.model_free.PolicyAveraging"]["tau"] == 0.2
