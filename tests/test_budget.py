"""Training under a time budget (sb3_crowd.budget): the clock, the budget callback, ``train(budget=...,
callbacks=...)`` and ``train_sb3``. Time is a fake clock advanced by one second per env step, so
every count below is exact and nothing depends on how fast the machine is."""

import json
import os

import pytest
import stable_baselines3 as sb3
from stable_baselines3.common.callbacks import BaseCallback

from sb3_crowd.budget import (
    BUDGET_FILE,
    Budget,
    BudgetCallback,
    TrainingClock,
    follow_clock,
    sb3_recipe,
    train_sb3,
)
from sb3_crowd.callbacks import ValidationCallback
from sb3_crowd.extractors import SARLExtractor
from sb3_crowd.vec_env import make_crowd_vec_env

ENV_ID = "CrowdNav/CircleCrossing-v0"
TINY_DQN = dict(
    learning_starts=64,
    batch_size=32,
    train_freq=1,
    target_update_interval=50,
    buffer_size=2000,
    exploration_fraction=0.5,
    exploration_final_eps=0.05,
)
TINY_DVL = dict(il_episodes=10, il_epochs=1, n_envs=4, batch_size=32)


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


class FakeTime:
    """A (wall, cpu) time source that only moves when told (cpu at half the wall's pace)."""

    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t, self.t / 2


class Tick(BaseCallback):
    """Advances a fake clock by ``dt`` seconds per env step; counts the events it sees."""

    def __init__(self, fake: FakeTime, dt: float = 1.0):
        super().__init__()
        self.fake, self.dt = fake, dt
        self.steps = self.starts = self.ends = 0

    def _on_training_start(self) -> None:
        self.starts += 1

    def _on_step(self) -> bool:
        self.steps += 1
        self.fake.t += self.dt
        return True

    def _on_training_end(self) -> None:
        self.ends += 1


@pytest.fixture
def fake_time(monkeypatch):
    """Every TrainingClock (including those train() builds) reads this fake time."""
    fake = FakeTime()
    monkeypatch.setattr(TrainingClock, "now", staticmethod(fake))
    return fake


def dqn(n_envs=2):
    env = make_crowd_vec_env(ENV_ID, n_envs=n_envs, seed=0)
    model = sb3.DQN(
        "MultiInputPolicy",
        env,
        policy_kwargs=dict(features_extractor_class=SARLExtractor),
        seed=0,
        device="cpu",
        **TINY_DQN,
    )
    return model, env


# -- the clock and the budget ----------------------------------------------------------------------------
def test_training_clock_counts_from_start_and_skips_paused_spans():
    fake = FakeTime()
    clock = TrainingClock("wall", now=fake)
    assert clock.both() == (0.0, 0.0)  # not started
    fake.t = 100.0
    clock.start()
    fake.t = 103.0
    with clock.paused():
        fake.t = 110.0
    fake.t = 112.0
    assert clock.both() == (5.0, 2.5) and clock.seconds() == 5.0
    assert TrainingClock("cpu", now=fake).kind == "cpu"
    cpu = TrainingClock("cpu", now=fake)
    cpu.start()
    fake.t = 116.0
    assert cpu.seconds() == 2.0  # the cpu half of the source
    with pytest.raises(ValueError, match="clock must be 'wall' or 'cpu'"):
        TrainingClock("gpu")


def test_budget_checks_its_settings():
    assert Budget.of(3) == Budget(3.0) and Budget(3.0).validations == 16 and Budget(3.0).clock == "wall"
    spec = Budget(2.0, validations=4, clock="cpu", follow_schedule=True)
    assert Budget.of(spec) is spec
    with pytest.raises(ValueError, match="seconds must be > 0"):
        Budget(0)
    with pytest.raises(ValueError, match="validations must be an integer >= 1"):
        Budget(1.0, validations=0)
    with pytest.raises(ValueError, match="clock must be 'wall' or 'cpu'"):
        Budget(1.0, clock="gpu")


def test_follow_clock_swaps_the_class_only():
    model, env = dqn()
    base = follow_clock(model, lambda: 0.25)
    assert base is sb3.DQN and type(model) is not sb3.DQN and isinstance(model, sb3.DQN)
    assert type(model).__name__ == "DQN" and "_update_current_progress_remaining" not in vars(model)
    model._update_current_progress_remaining(0, 100)
    assert model._current_progress_remaining == 0.25
    model.__class__ = base
    env.close()


# -- the callback ------------------------------------------------------------------------------------------
def test_budget_callback_stops_learn_and_runs_the_schedules_over_the_budget(tmp_path):
    fake = FakeTime()
    model, env = dqn(n_envs=2)
    callback = BudgetCallback(
        ENV_ID,
        Budget(10.0, validations=2, follow_schedule=True),
        n_cases=2,
        save_dir=str(tmp_path),
        clock=TrainingClock("wall", now=fake),
    )
    model.learn(10**9, callback=[callback, Tick(fake)])  # the budget, not the steps, ends it
    report = callback.report()
    # the first env step that sees 10 s spent (the 11th) stops learn()
    assert report["stopped_by_budget"] and model.num_timesteps == 11 * 2
    assert report["train_seconds"] >= 10.0 and report["train_cpu_seconds"] == report["train_seconds"] / 2
    assert type(model) is sb3.DQN  # the clock-driven class is gone once learn() returns
    assert report["progress_remaining_at_end"] < 0.05 and model.exploration_rate == pytest.approx(0.05)
    # validations: at the start, at the mark half-way (5 s), at the end
    assert [p["timesteps"] for p in callback.history] == [0, 6 * 2, 11 * 2]
    assert [p["train_seconds"] for p in callback.history][:2] == [0.0, 5.0]
    assert all(0 <= p["train_seconds"] <= report["train_seconds"] for p in callback.history)
    assert os.path.isfile(tmp_path / "model.zip")
    with open(tmp_path / BUDGET_FILE) as f:
        assert json.load(f) == report
    assert report["budget"] == 10.0 and report["clock"] == "wall" and report["validation_seconds"] >= 0
    env.close()


def test_budget_callback_without_follow_schedule_keeps_the_step_schedules(tmp_path):
    fake = FakeTime()
    model, env = dqn(n_envs=2)
    callback = BudgetCallback(
        ENV_ID, Budget(4.0, validations=1), n_cases=2, save_dir=str(tmp_path), clock=TrainingClock("wall", now=fake)
    )
    model.learn(10**6, callback=[callback, Tick(fake)])
    report = callback.report()
    assert report["stopped_by_budget"] and model.num_timesteps == 5 * 2
    assert report["progress_remaining_at_end"] > 0.9 and model.exploration_rate > 0.9  # barely started
    assert [p["timesteps"] for p in callback.history] == [0, 5 * 2]  # start and end only
    env.close()


def test_budget_callback_ends_with_the_steps_if_they_run_out_first(tmp_path):
    fake = FakeTime()
    model, env = dqn(n_envs=2)
    callback = BudgetCallback(ENV_ID, 1000.0, n_cases=2, save_dir=str(tmp_path), clock=TrainingClock("wall", now=fake))
    model.learn(20, callback=[callback, Tick(fake)])
    assert not callback.report()["stopped_by_budget"] and model.num_timesteps == 20
    env.close()


class _SlowValidation(ValidationCallback):
    """Validation that takes 100 s of the fake clock."""

    def validate(self):
        self.fake.t += 100.0
        return super().validate()


class SlowValidationBudget(BudgetCallback, _SlowValidation):
    pass


def test_the_clock_is_paused_while_validating(tmp_path):
    fake = FakeTime()
    model, env = dqn(n_envs=2)
    callback = SlowValidationBudget(
        ENV_ID, Budget(10.0, validations=2), n_cases=2, save_dir=str(tmp_path), clock=TrainingClock("wall", now=fake)
    )
    callback.fake = fake
    model.learn(10**9, callback=[callback, Tick(fake)])
    report = callback.report()
    # 300 s of validation and still as many steps as without it: none of it was charged
    assert fake.t >= 300 and model.num_timesteps == 11 * 2 and len(callback.history) == 3
    assert report["train_seconds"] == pytest.approx(fake.t - 300.0) and report["train_seconds"] < 20
    assert [p["train_seconds"] for p in callback.history][:2] == [0.0, 5.0]
    env.close()


# -- train(budget=..., callbacks=...) ----------------------------------------------------------------------
def test_train_calls_extra_callbacks(tmp_path):
    from sb3_crowd.training import train

    spy = Tick(FakeTime())
    summary = train(
        "dvl",
        "sarl",
        ENV_ID,
        str(tmp_path / "run"),
        overrides=dict(TINY_DVL, n_timesteps=64),
        val_freq=32,
        val_cases=2,
        progress_bar=False,
        verbose=0,
        callbacks=[spy],
    )
    assert spy.starts == 1 and spy.ends == 1
    assert spy.steps == summary["timesteps"] // TINY_DVL["n_envs"] == 64 // TINY_DVL["n_envs"]
    assert not os.path.exists(tmp_path / "run" / BUDGET_FILE)  # no budget: the step-based run


def test_train_stops_at_the_budget_and_validates_over_it(tmp_path, fake_time):
    from sb3_crowd.training import train

    out = tmp_path / "run"
    tick = Tick(fake_time)
    summary = train(
        "dvl",
        "sarl",
        ENV_ID,
        str(out),
        overrides=dict(TINY_DVL, n_timesteps=10**9),
        val_freq=10**12,
        val_cases=2,
        progress_bar=False,
        verbose=0,
        callbacks=[tick],
        budget=Budget(8.0, validations=2, follow_schedule=True),
    )
    n_envs = TINY_DVL["n_envs"]
    assert summary["timesteps"] == 9 * n_envs and tick.steps == 9 and tick.ends == 1
    assert summary["pretrain_s"] > 0  # ORCA imitation ran, inside learn()
    with open(out / BUDGET_FILE) as f:
        report = json.load(f)
    assert report["stopped_by_budget"] and report["budget"] == 8.0 and report["train_seconds"] >= 8.0
    assert report["progress_remaining_at_end"] < 0.05  # the exploration decay ran over the budget
    assert [p["timesteps"] for p in summary["history"]] == [0, 5 * n_envs, 9 * n_envs]
    assert all("train_seconds" in p for p in summary["history"])
    assert os.path.isfile(out / "model.zip") and os.path.isfile(out / "checkpoint.zip")
    from sb3_crowd.dvl import DVL

    assert type(DVL.load(out / "checkpoint.zip", device="cpu")) is DVL


# -- train_sb3 ----------------------------------------------------------------------------------------------
def test_sb3_recipe_resolves_the_extractor_and_refuses_code():
    params = sb3_recipe("ppo", ENV_ID, dict(n_envs=2))
    assert params["policy_kwargs"]["features_extractor_class"] is SARLExtractor
    assert params["n_envs"] == 2 and isinstance(params["n_timesteps"], int) and callable(params["learning_rate"])
    assert sb3_recipe("dqn", ENV_ID)["policy_kwargs"]["net_arch"] == [150, 100]
    with pytest.raises(ValueError, match="only dict"):
        sb3_recipe("ppo", ENV_ID, dict(policy_kwargs="dict(x=__import__('os').getcwd())"))
    with pytest.raises(ValueError, match="unknown features_extractor_class 'Nope'"):
        sb3_recipe("ppo", ENV_ID, dict(policy_kwargs="dict(features_extractor_class='Nope')"))
    with pytest.raises(ValueError, match="unknown hyperparameter"):
        sb3_recipe("ppo", ENV_ID, dict(not_a_ppo_argument=1))


def test_train_sb3_trains_ppo_under_a_budget(tmp_path, fake_time):
    out = tmp_path / "ppo"
    tick = Tick(fake_time)
    record = train_sb3(
        "ppo",
        ENV_ID,
        str(out),
        Budget(6.0, validations=2, follow_schedule=True),
        overrides=dict(n_envs=2, n_steps=4, batch_size=8, n_epochs=1, bc_episodes=0),
        n_timesteps=10**9,
        val_cases=2,
        callbacks=[tick],
        verbose=0,
    )
    assert record["stopped_by_budget"] and record["timesteps"] == 7 * 2 and tick.steps == 7
    assert [p["timesteps"] for p in record["history"]] == [0, 4 * 2, 7 * 2]
    # on the clock, not the steps: PPO sets it once per rollout, the last one ending at 4 of the 6 s
    assert record["progress_remaining_at_end"] == pytest.approx(1 - 4 / 6)
    assert record["hyperparameters"]["n_steps"] == "4" and "SARLExtractor" in record["hyperparameters"]["policy_kwargs"]
    for name in ("final.zip", "model.zip", BUDGET_FILE, "validation.jsonl"):
        assert os.path.isfile(out / name), name
    assert record["final_model"] == str(out / "final.zip") and record["selected_model"] == str(out / "model.zip")
    loaded = sb3.PPO.load(record["final_model"], device="cpu")
    assert type(loaded) is sb3.PPO and type(loaded.policy.features_extractor) is SARLExtractor
    with pytest.raises(ValueError, match="train DVL with sb3_crowd.training.train"):
        train_sb3("dvl", ENV_ID, str(tmp_path / "dvl"), 1.0)


def test_sb3_crowd_train_charges_the_orca_cloning_to_its_budget(tmp_path, fake_time, monkeypatch):
    """sb3-crowd train's PPO under a budget: a cloning of 3 of the 6 s leaves learn() the other 3."""
    import sb3_crowd.model_free
    from sb3_crowd.training import train

    def clone(model, *args, **kwargs):
        fake_time.t += 3.0
        return dict(kind="discrete", demo_episodes=1, epochs=1, train_accuracy=0.5, held_out_accuracy=None, dagger=[])

    monkeypatch.setattr(sb3_crowd.model_free, "clone_orca", clone)
    tick = Tick(fake_time)
    out = tmp_path / "ppo"
    train(
        "ppo",
        "sarl",
        ENV_ID,
        str(out),
        overrides=dict(n_envs=2, n_steps=4, batch_size=8, n_epochs=1, bc_episodes=1, bc_critic_steps=0),
        val_cases=2,
        progress_bar=False,
        verbose=0,
        callbacks=[tick],
        budget=Budget(6.0, validations=2),
    )
    with open(out / BUDGET_FILE) as f:
        report = json.load(f)
    assert report["stopped_by_budget"] and tick.steps == 4 and report["env_steps_start_seconds"] == 3.0


@pytest.mark.parametrize("count_pretraining, steps", [(True, 4), (False, 7)])
def test_train_sb3_charges_the_orca_cloning_to_the_budget(tmp_path, fake_time, monkeypatch, count_pretraining, steps):
    """As DVL's imitation is: a cloning that takes 3 of the 6 s leaves learn() the other 3."""
    import sb3_crowd.model_free

    def clone(model, *args, **kwargs):
        fake_time.t += 3.0
        return dict(kind="discrete", demo_episodes=1)

    monkeypatch.setattr(sb3_crowd.model_free, "clone_orca", clone)
    tick = Tick(fake_time)
    record = train_sb3(
        "ppo",
        ENV_ID,
        str(tmp_path / "ppo"),
        Budget(6.0, validations=2),
        overrides=dict(n_envs=2, n_steps=4, batch_size=8, n_epochs=1, bc_episodes=1, bc_critic_steps=0),
        n_timesteps=10**9,
        val_cases=2,
        callbacks=[tick],
        count_pretraining=count_pretraining,
        verbose=0,
    )
    assert record["stopped_by_budget"] and tick.steps == steps and record["timesteps"] == steps * 2
    assert record["env_steps_start_seconds"] == (3.0 if count_pretraining else 0.0)
    assert record["behaviour_cloning"]["demo_episodes"] == 1 and "seconds" in record["behaviour_cloning"]
