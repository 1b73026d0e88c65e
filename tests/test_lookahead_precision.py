"""``lookahead_precision``: DVL's training-time decisions in bfloat16.

The bfloat16 lookahead stays close to float32's and keeps V in float32 (no ties from rounding),
it is used exactly while ``learn()`` runs (rollouts and validations) and never after, it is saved
with the model and recorded for a resume, and bad settings are refused with clear errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from crowd_sim.env import CrowdNavVectorEnv, env_config
from sb3_crowd import DVL
from sb3_crowd.dvl.policies import LOOKAHEAD_PRECISIONS
from sb3_crowd.models import load_model

pytestmark = pytest.mark.usefixtures("one_thread")

ENV = "CrowdNav/CircleCrossing-v0"


def val_observations(cases=16, steps=8):
    """Observations of the first steps of val cases, the robot walking at random."""
    venv = CrowdNavVectorEnv(num_envs=cases, config=env_config(ENV), autoreset=False)
    obs, _ = venv.reset(options={"split": "val", "cases": np.arange(cases)})
    rng = np.random.default_rng(0)
    seen = []
    for _ in range(steps):
        seen.append({k: th.as_tensor(v.copy()) for k, v in obs.items()})
        obs, *_ = venv.step(rng.integers(0, 81, cases))
    return {k: th.cat([o[k] for o in seen]) for k in seen[0]}


@pytest.mark.parametrize("name", ["sarl-invisible", "lm_sarl-invisible"])
def test_bfloat16_lookahead_is_close_to_float32_and_v_stays_float32(name):
    policy = load_model(name).policy
    policy.set_training_mode(False)
    obs = val_observations()
    with th.no_grad():
        q32 = policy.q_values(obs)
        with policy.value_net.lookahead_precision("bfloat16"):
            q16 = policy.q_values(obs)
    assert q16.dtype == th.float32
    assert float((q32 - q16).abs().max()) < 0.03
    assert not th.equal(q32, q16)  # the hidden layers did run in bfloat16
    # V's own layer is float32: the 81 values of a state are as distinct as float32's. Rounded to
    # bfloat16 (steps of about 0.001 near V's 0.3), most neighbouring actions would tie.
    distinct32 = np.mean([len(set(row.tolist())) for row in q32])
    distinct16 = np.mean([len(set(row.tolist())) for row in q16])
    assert distinct16 >= 0.95 * distinct32
    assert float((q32.argmax(1) == q16.argmax(1)).float().mean()) > 0.6


def test_the_precision_holds_only_inside_its_block():
    net = load_model("sarl-invisible").policy.value_net
    assert net.lookahead_dtype == th.float32
    with net.lookahead_precision("bfloat16"):
        assert net.lookahead_dtype == th.bfloat16
    assert net.lookahead_dtype == th.float32
    with pytest.raises(RuntimeError), net.lookahead_precision("bfloat16"):
        raise RuntimeError("inside")
    assert net.lookahead_dtype == th.float32


def test_learn_plans_in_bfloat16_and_the_model_in_float32_after_it(tmp_path):
    model = DVL("SARLPolicy", ENV, il_episodes=2, il_epochs=1, lookahead_precision="bfloat16", seed=0)
    net = model.policy.value_net
    seen = []
    lookahead = net.lookahead_values

    def spy(*args):
        seen.append(net.lookahead_dtype)
        return lookahead(*args)

    net.lookahead_values = spy
    model.learn(40)
    assert seen and set(seen) == {th.bfloat16}
    seen.clear()
    obs = {k: v.numpy() for k, v in val_observations(cases=2, steps=1).items()}
    model.predict(obs, deterministic=True)
    assert seen == [th.float32]
    del net.lookahead_values
    model.save(tmp_path / "m.zip")
    loaded = DVL.load(tmp_path / "m.zip")
    assert loaded.lookahead_precision == "bfloat16"
    assert loaded.policy.value_net.lookahead_dtype == th.float32


def test_the_default_is_float32_and_older_files_load_with_it():
    assert DVL("SARLPolicy", ENV, il_episodes=0, seed=0).lookahead_precision == "float32"
    assert load_model("sarl-invisible").lookahead_precision == "float32"  # saved before the setting
    assert set(LOOKAHEAD_PRECISIONS) == {"float32", "bfloat16"}


@pytest.mark.parametrize(
    "policy, precision, error",
    [
        ("SARLPolicy", "half", r"lookahead_precision must be one of \[.auto., .bfloat16., .float32.\]"),
        ("CADRLPolicy", "bfloat16", "for SARL's and LM-SARL's attention value networks, not JointStateExtractor"),
        ("LSTMRLPolicy", "bfloat16", "not LSTMRLExtractor"),
    ],
)
def test_bad_precisions_are_refused(policy, precision, error):
    with pytest.raises(ValueError, match=error):
        DVL(policy, ENV, il_episodes=0, lookahead_precision=precision)


def test_a_resume_with_another_precision_is_refused(tmp_path):
    from sb3_crowd.training import train

    kwargs = dict(
        env_id=ENV,
        policy="sarl",
        seed=0,
        val_freq=32,
        val_cases=2,
        overrides=dict(n_timesteps=32, n_envs=2, il_episodes=2, il_epochs=1, lookahead_precision="bfloat16"),
        progress_bar=False,
        verbose=0,
    )
    train(out=str(tmp_path / "run"), **kwargs)
    kwargs["overrides"] = {**kwargs["overrides"], "lookahead_precision": "float32"}
    with pytest.raises(ValueError, match="lookahead_precision: 'bfloat16' in the run, 'float32' asked"):
        train(out=str(tmp_path / "run"), **kwargs)


@pytest.mark.parametrize("native", [True, False])
def test_auto_is_bfloat16_only_for_attention_networks_on_a_bf16_device(monkeypatch, native):
    import sb3_crowd.dvl.policies as policies

    monkeypatch.setattr(policies, "native_bfloat16", lambda device_type="cpu": native)
    sarl = DVL("SARLPolicy", ENV, il_episodes=0, lookahead_precision="auto", seed=0)
    cadrl = DVL("CADRLPolicy", ENV, il_episodes=0, lookahead_precision="auto", seed=0)
    assert sarl.planned_precision == ("bfloat16" if native else "float32")
    assert cadrl.planned_precision == "float32"  # its lookahead has no reduced-precision path
    assert DVL("SARLPolicy", ENV, il_episodes=0, lookahead_precision="bfloat16").planned_precision == "bfloat16"
    seen = []
    net = sarl.policy.value_net
    lookahead = net.lookahead_values
    net.lookahead_values = lambda *args: seen.append(net.lookahead_dtype) or lookahead(*args)
    sarl.learn(8)
    assert set(seen) == {th.bfloat16 if native else th.float32}


def test_native_bfloat16_answers_without_failing():
    from sb3_crowd.dvl.policies import native_bfloat16

    assert isinstance(native_bfloat16("cpu"), bool)
    assert native_bfloat16("meta") is False
