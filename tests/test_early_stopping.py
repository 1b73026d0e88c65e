"""Early stopping (``patience``) and the confirmation pass (``confirm``) of a training run."""

from __future__ import annotations

import json

import pytest

from sb3_crowd import callbacks, evaluation
from sb3_crowd.callbacks import confirmed_choice, pooled_point, stop_index
from sb3_crowd.training import train

ENV = "CrowdNav/CircleCrossing-v0"
TRAIN = dict(
    n_timesteps=800, n_envs=8, il_episodes=8, il_epochs=1, batch_size=32, buffer_size=4000, target_update_interval=160
)
VAL_FREQ = 80  # 10 validations after the one before RL


def _point(step: int, success: float, reward: float) -> dict:
    return dict(timesteps=step, success_rate=success, collision_rate=1 - success, reward=reward)


def test_stop_index_counts_validations_without_a_better_model():
    scores = [(0.5, 0.1), (0.9, 0.3), (0.9, 0.29), (0.8, 0.3), (0.95, 0.3), (0.9, 0.3), (0.9, 0.3), (0.9, 0.3)]
    history = [_point(i * 10, s, r) for i, (s, r) in enumerate(scores)]
    assert stop_index(history, None) is None
    assert stop_index(history, 1) == 2  # index 2 does not beat index 1
    assert stop_index(history, 2) == 3
    assert stop_index(history, 3) == 7  # index 4 is better: the count starts again
    assert stop_index(history, 4) is None
    # a tie is not an improvement
    assert stop_index([_point(0, 0.5, 0.1), _point(1, 0.5, 0.1), _point(2, 0.5, 0.1)], 1) == 2


def test_the_point_before_rl_is_not_a_model_to_beat():
    """RL that starts below its imitation (0.9 before RL, then 0.5) is not stopped for it: the
    count runs from the first RL validation, against RL's own best."""
    history = [_point(0, 0.9, 0.3), _point(10, 0.5, 0.1), _point(20, 0.6, 0.1), _point(30, 0.7, 0.1)]
    assert stop_index(history[:1], 1) is None
    assert stop_index(history, 2) is None  # 0.5, 0.6, 0.7: each beats RL's best so far
    assert stop_index(history + [_point(40, 0.6, 0.1), _point(50, 0.6, 0.1)], 2) == 5


def test_a_critic_warm_ups_validations_are_not_counted():
    """The SAC run that motivated it: a clone at 0.99 val success, two warm-up validations that
    see the same frozen actor, then RL dips and climbs back. With the warm-up's points counted,
    patience 4 stopped it at 125k steps while it was still climbing; without them it goes on."""
    clone = (0.99, 0.288)
    scores = [clone, clone, clone, (0.46, 0.092), (0.73, 0.237), (0.90, 0.339)]
    history = [_point(i * 25_000, s, r) for i, (s, r) in enumerate(scores)]
    assert stop_index(history, 4) == 5  # the 25k point (the clone again) became the model to beat
    assert stop_index(history, 4, pretrained_until=50_000) is None
    # past the warm-up the count is as before, against RL's own best
    flat = history + [_point(150_000 + 25_000 * i, 0.85, 0.3) for i in range(4)]
    assert stop_index(flat, 4, pretrained_until=50_000) == 9


def test_confirmed_choice_keeps_the_best_on_all_cases():
    history = [_point(0, 0.5, 0.1), _point(10, 0.996, 0.34), _point(20, 0.994, 0.345), _point(30, 0.99, 0.33)]
    second_half = {10: _point(10, 0.980, 0.33), 20: _point(20, 0.994, 0.345), 30: _point(30, 1.0, 0.35)}
    asked = []

    def confirm(point):
        asked.append(point["timesteps"])
        return second_half[point["timesteps"]]

    chosen, pooled = confirmed_choice(history, confirm, 2)
    assert sorted(asked) == [10, 20]  # only the two best on the first cases
    assert chosen["timesteps"] == 20  # 0.994 on both beats 0.996 then 0.980
    by_step = {p["timesteps"]: p for p in pooled}
    assert by_step[20]["success_rate"] == pytest.approx(0.994)
    assert by_step[10]["success_rate"] == pytest.approx(0.988)
    assert pooled_point(history[1], second_half[10])["success_rate"] == pytest.approx(0.988)


def _constant_validation(monkeypatch, scores=None):
    """Validation that returns fixed metrics (``scores``: success per call; default all equal), so
    when a run stops is known in advance."""
    calls = []

    def evaluate(model, env_id, n_cases, **kwargs):
        success = (scores or {}).get(len(calls), 0.5)
        calls.append(kwargs.get("first_case", 0))
        return dict(
            success_rate=success,
            collision_rate=1 - success,
            timeout_rate=0.0,
            nav_time=10.0,
            discomfort_freq=0.0,
            reward=0.1 * success,
        )

    monkeypatch.setattr(callbacks, "evaluate", evaluate)  # the validations
    monkeypatch.setattr(evaluation, "evaluate", evaluate)  # the confirmation pass
    return calls


def test_a_run_with_patience_stops_and_a_rerun_does_not_train_on(tmp_path, monkeypatch):
    _constant_validation(monkeypatch, {1: 0.6})  # the first RL validation is the best, then ties
    out = tmp_path / "run"
    kwargs = dict(seed=0, overrides=dict(TRAIN), val_freq=VAL_FREQ, val_cases=2, threads=1, progress_bar=False)
    summary = train("dvl", "sarl", ENV, str(out), patience=2, verbose=0, **kwargs)
    steps = [p["timesteps"] for p in summary["history"]]
    assert len(steps) == 4 and summary["stopped_early"]  # before RL, the best, two without improvement
    assert summary["timesteps"] < TRAIN["n_timesteps"]
    assert summary["selected"]["timesteps"] == steps[1]
    again = train("dvl", "sarl", ENV, str(out), patience=2, verbose=0, **kwargs)
    assert again["timesteps"] == summary["timesteps"] and again["history"] == summary["history"]
    # without patience the same directory trains on to the end
    whole = train("dvl", "sarl", ENV, str(out), patience=None, verbose=0, **kwargs)
    assert whole["timesteps"] == TRAIN["n_timesteps"] and not whole["stopped_early"]


def test_the_confirmation_pass_re_validates_the_best_models_and_ships_its_choice(tmp_path, monkeypatch):
    # the second validation after RL is best on the first cases; the confirmation calls come after
    # the 11 validations and favour the first validation after RL
    calls = _constant_validation(monkeypatch, {1: 0.6, 2: 0.7, 11: 0.4, 12: 0.9})
    out = tmp_path / "run"
    summary = train(
        "dvl",
        "sarl",
        ENV,
        str(out),
        seed=0,
        overrides=dict(TRAIN),
        val_freq=VAL_FREQ,
        val_cases=2,
        threads=1,
        progress_bar=False,
        verbose=0,
        confirm=2,
    )
    assert calls[-2:] == [2, 2]  # the confirmation cases follow the validation cases
    steps = [p["timesteps"] for p in summary["history"]]
    assert sorted(p["timesteps"] for p in summary["confirmation"]["candidates"]) == sorted(steps[1:3])
    # the one of step[1]: (0.6 + 0.9) / 2 against (0.7 + 0.4) / 2
    assert summary["selected"]["timesteps"] == steps[1]
    assert summary["selected"]["success_rate"] == pytest.approx(0.75)
    kept = sorted(p.name for p in (out / "candidates").iterdir())
    assert kept == sorted(f"step_{s}.zip" for s in steps[1:3])
    assert (out / "model.zip").read_bytes() == (out / "candidates" / f"step_{steps[1]}.zip").read_bytes()
    assert json.loads((out / "hyperparameters.json").read_text())["confirm"] == 2
    # rerun: the pass's evaluations are read back, not redone
    n = len(calls)
    again = train(
        "dvl",
        "sarl",
        ENV,
        str(out),
        seed=0,
        overrides=dict(TRAIN),
        val_freq=VAL_FREQ,
        val_cases=2,
        threads=1,
        progress_bar=False,
        verbose=0,
        confirm=2,
    )
    assert len(calls) == n and again["selected"] == summary["selected"]


@pytest.mark.parametrize(
    "kwargs,message",
    [
        (dict(patience=0), "patience must be >= 1"),
        (dict(patience=1.5), "patience must be an integer"),
        (dict(confirm=-1), "confirm must be >= 0"),
        (dict(confirm=2, val_cases=600), "confirm needs as many more val cases"),
        (dict(patience=3, budget=60), "not for a budget run"),
    ],
)
def test_bad_stopping_arguments_get_a_clear_error(tmp_path, kwargs, message):
    with pytest.raises((ValueError, TypeError), match=message):
        train("dvl", "sarl", ENV, str(tmp_path / "run"), progress_bar=False, verbose=0, **kwargs)
    assert not (tmp_path / "run").exists()


def test_cli_passes_patience_and_confirm(monkeypatch):
    from sb3_crowd import cli, training

    seen = {}

    def fake_train(*args, **kwargs):
        seen.update(kwargs)
        return dict(selected=None, model="m.zip", env=ENV, history=[])

    monkeypatch.setattr(training, "train", fake_train)
    assert cli.main(["train", "--out", "x", "--patience", "0", "--confirm", "3"]) == 0
    assert seen["patience"] is None and seen["confirm"] == 3
    cli.main(["train", "--out", "x"])
    assert seen["patience"] == training.DEFAULT_PATIENCE and seen["confirm"] == training.DEFAULT_CONFIRM


def test_cli_uses_the_recipe_entrys_patience(monkeypatch):
    """Without --patience a run stops as its recipe entry says: the visible entry trains to the end
    (``patience: 0``), an entry without the key stops with DEFAULT_PATIENCE; --patience and an
    override win over the entry."""
    from sb3_crowd import cli, training

    seen = {}

    def fake_train(*args, **kwargs):
        seen.update(kwargs)
        return dict(selected=None, model="m.zip", env=ENV, history=[])

    monkeypatch.setattr(training, "train", fake_train)
    visible = ["train", "--out", "x", "--env", "CrowdNav/CircleCrossingVisible-v0"]
    for method in ("sarl", "lm_sarl", "cadrl"):  # the generated method files carry the key
        cli.main([*visible, "--policy", method])
        assert seen["patience"] is None, method
    cli.main(visible + ["--patience", "5"])
    assert seen["patience"] == 5
    cli.main(visible + ["--hyperparams", "patience=3"])
    assert seen["patience"] == 3
    cli.main(["train", "--out", "x", "--env", ENV])
    assert seen["patience"] == training.DEFAULT_PATIENCE
    cli.main(["train", "--out", "x", "--algo", "ppo", "--env", "CrowdNav/CircleCrossingVisible-v0"])
    assert seen["patience"] == training.DEFAULT_PATIENCE  # ppo.yml has no patience key
    # an SB3 algorithm's entry may hold the key too
    cli.main(["train", "--out", "x", "--algo", "ppo", "--env", ENV, "--hyperparams", "patience=0"])
    assert seen["patience"] is None
    cli.main(["train", "--out", "x", "--algo", "ppo", "--env", ENV, "--hyperparams", "patience=2"])
    assert seen["patience"] == 2


@pytest.mark.parametrize("algo", ["dvl", "dqn"])
@pytest.mark.parametrize("bad, message", [(-1, "must be >= 0"), (2.5, "must be an integer"), ("x", "must be a number")])
def test_a_bad_recipe_patience_gets_a_clear_error(algo, bad, message):
    from sb3_crowd.training import recipe_patience

    with pytest.raises(ValueError, match=f"'patience'.*{message}"):
        recipe_patience(algo, "sarl", "CrowdNav/CircleCrossingVisible-v0", overrides={"patience": bad})


def test_the_recipe_patience_is_not_a_dvl_argument(tmp_path):
    """train() reads ``patience`` from its argument, never from the entry (which DVL's constructor
    does not accept): an entry's key does not reach DVL, and the run records the patience it ran with."""
    run = tmp_path / "run"
    train(
        "dvl",
        "sarl",
        ENV,
        str(run),
        overrides=dict(TRAIN, n_timesteps=160, patience=0),
        val_freq=VAL_FREQ,
        val_cases=20,
        progress_bar=False,
        verbose=0,
        patience=2,
    )
    assert json.load(open(run / "hyperparameters.json"))["patience"] == 2


def test_a_recipe_entry_sets_the_runs_validation_and_the_arguments_override_it(tmp_path):
    """``val_cases`` and ``validations`` of an entry: the run validates on that many val cases,
    that many times (n_timesteps / validations apart); ``val_cases=``/``val_freq=`` win over them."""
    entry = dict(TRAIN, n_timesteps=160, val_cases=7, validations=2)
    run = tmp_path / "recipe"
    summary = train("dvl", "sarl", ENV, str(run), overrides=entry, progress_bar=False, verbose=0)
    settings = json.load(open(run / "hyperparameters.json"))
    assert settings["val_cases"] == 7 and settings["val_freq"] == 80
    assert "validations" not in settings  # read by train(), not a DVL argument
    assert [p["timesteps"] for p in summary["history"]] == [0, 80, 160]
    given = tmp_path / "given"
    train("dvl", "sarl", ENV, str(given), overrides=entry, val_cases=5, val_freq=160, progress_bar=False, verbose=0)
    settings = json.load(open(given / "hyperparameters.json"))
    assert settings["val_cases"] == 5 and settings["val_freq"] == 160


@pytest.mark.parametrize(
    "bad, message",
    [
        (dict(val_cases=0), "'val_cases'.*must be in \\[1, 1000\\]"),
        (dict(val_cases=1001), "'val_cases'.*must be in \\[1, 1000\\]"),
        (dict(validations=0), "'validations'.*must be >= 1"),
        (dict(validations=2.5), "'validations'.*must be an integer"),
    ],
)
def test_a_bad_recipe_validation_gets_a_clear_error(tmp_path, bad, message):
    with pytest.raises(ValueError, match=message):
        train("dvl", "sarl", ENV, str(tmp_path / "run"), overrides=dict(TRAIN, **bad), progress_bar=False, verbose=0)
    assert not (tmp_path / "run").exists()
