"""The recipe's model-selection rule (``selection``) and how its validations plan (``validation_planning``)."""

from __future__ import annotations

import json
import warnings

import pytest

from sb3_crowd import callbacks
from sb3_crowd.callbacks import best_point, selection_score
from sb3_crowd.paper import SARL_LINE, line_misses
from sb3_crowd.training import paper_target, selection_rule, train

VISIBLE = "CrowdNav/CircleCrossingVisible-v0"
TRAIN = dict(n_timesteps=256, n_envs=4, il_episodes=4, il_epochs=1, batch_size=32, buffer_size=4000)
#: Val points of a visible run: the fast one scores best but passes too close to people.
FAST = dict(success_rate=0.99, collision_rate=0.01, timeout_rate=0.0, nav_time=9.8, discomfort_freq=0.06, reward=0.36)
AT_LINE = dict(
    success_rate=0.99, collision_rate=0.01, timeout_rate=0.0, nav_time=10.2, discomfort_freq=0.03, reward=0.34
)
SLOW = dict(success_rate=1.0, collision_rate=0.0, timeout_rate=0.0, nav_time=11.5, discomfort_freq=0.01, reward=0.30)
#: At the line too, a little slower than AT_LINE (a lower score) and further from people.
CALM = dict(AT_LINE, nav_time=10.4, discomfort_freq=0.01, reward=0.335)


def visible_misses(point):
    return line_misses(point, SARL_LINE["visible"])


def test_line_first_keeps_the_best_model_at_the_line_and_score_the_best_score():
    history = [dict(SLOW, timesteps=0), dict(FAST, timesteps=1), dict(AT_LINE, timesteps=2)]
    assert selection_score(history[1]) > selection_score(history[2])
    assert best_point(history)["timesteps"] == 1
    assert best_point(history, "line_first", visible_misses)["timesteps"] == 2
    # none at the line: the best by the score, as "score" picks
    assert best_point(history[:2], "line_first", visible_misses)["timesteps"] == 1
    assert best_point([], "line_first", visible_misses) is None


def test_line_first_comfort_charges_the_score_for_discomfort():
    history = [dict(SLOW, timesteps=0), dict(FAST, timesteps=1), dict(AT_LINE, timesteps=2), dict(CALM, timesteps=3)]
    assert selection_score(history[2]) > selection_score(history[3])
    assert callbacks.comfort_score(history[3]) > callbacks.comfort_score(history[2])
    assert best_point(history, "line_first", visible_misses)["timesteps"] == 2
    assert best_point(history, "line_first_comfort", visible_misses)["timesteps"] == 3
    # none at the line: the best of all by the comfort score, not the fast one the score prefers
    assert best_point(history[:2], "line_first", visible_misses)["timesteps"] == 1
    assert best_point(history[:2], "line_first_comfort", visible_misses)["timesteps"] == 0
    with pytest.raises(ValueError, match="needs the target's misses"):
        best_point(history, "line_first_comfort")


def test_bad_selection_rules_get_a_clear_error():
    with pytest.raises(ValueError, match="selection must be one of score, line_first, line_first_comfort"):
        best_point([dict(FAST)], "best")
    with pytest.raises(ValueError, match="needs the target's misses"):
        best_point([dict(FAST)], "line_first")
    with pytest.raises(ValueError, match="needs the target's misses"):
        callbacks.ValidationCallback(VISIBLE, selection="line_first")


def test_the_paper_target_of_a_run():
    what, misses = paper_target("sarl", VISIBLE)
    assert "SARL visible line" in what and misses(AT_LINE) == [] and misses(FAST) == visible_misses(FAST) != []
    what, misses = paper_target("lstm_rl", "CrowdNav/CircleCrossing-v0")
    assert "LSTM-RL invisible row" in what and "nav_time" in misses(dict(SLOW, nav_time=12.5))
    assert paper_target("sarl", "CrowdNav/Corridor-v0") is None
    assert paper_target("sarl", VISIBLE, {"human_num": 20}) is None  # another world
    with pytest.warns(UserWarning, match="selecting by the score alone"):
        assert selection_rule("line_first", "sarl", "CrowdNav/Corridor-v0") == ("score", None)
    assert selection_rule("score", "sarl", VISIBLE) == ("score", None)


def _scripted_validation(monkeypatch, points):
    """Validation that returns ``points`` in turn and records the factor the policy planned with."""
    seen = []

    def evaluate(model, env_id, n_cases, **kwargs):
        seen.append(model.policy.planning_discomfort_factor)
        return dict(points[min(len(seen) - 1, len(points) - 1)])

    monkeypatch.setattr(callbacks, "evaluate", evaluate)
    return seen


@pytest.mark.parametrize(
    "selection, kept, flags",
    [
        ("score", 1, [True, True, False, False]),
        ("line_first", 2, [True, True, True, False]),
        ("line_first_comfort", 3, [True, False, True, True]),  # FAST is worse than SLOW by the comfort score
    ],
)
def test_a_run_ships_the_model_its_rule_selects(tmp_path, monkeypatch, selection, kept, flags):
    """model.zip, the summary's point and the curve's ``best`` flags follow the recipe's rule, and
    the validations plan with the final factor (restored for training) under ``validation_planning: final``."""
    seen = _scripted_validation(monkeypatch, [SLOW, FAST, AT_LINE, CALM])
    overrides = dict(
        TRAIN,
        n_timesteps=384,
        final_planning_discomfort_factor=8.0,
        validation_planning="final",
        selection=selection,
    )
    out = tmp_path / "run"
    summary = train(
        "dvl", "sarl", VISIBLE, str(out), overrides=overrides, val_freq=128, val_cases=2, progress_bar=False, verbose=0
    )
    history = summary["history"]
    assert len(history) == 4 and seen == [8.0] * 4
    assert summary["selected"]["timesteps"] == history[kept]["timesteps"]
    assert [p["best"] for p in history] == flags
    # validated with the final factor already: not measured again, no "selected_on"
    assert summary["selected"]["planning_discomfort_factor"] == 8.0 and "selected_on" not in summary["selected"]
    assert summary["selected"]["reward"] == history[kept]["reward"]
    settings = json.load(open(out / "hyperparameters.json"))
    assert settings.get("selection", "score") == selection and settings["validation_planning"] == "final"
    from sb3_crowd.models import load_model

    assert load_model(str(out / "model.zip")).policy.planning_discomfort_factor == 8.0
    # resumed with another rule: refused, naming it
    other = "score" if selection == "line_first" else "line_first"
    with pytest.raises(ValueError, match="selection"):
        train("dvl", "sarl", VISIBLE, str(out), overrides=dict(overrides, selection=other), val_freq=128, val_cases=2)


def test_validations_plan_as_the_model_trains_by_default(tmp_path, monkeypatch):
    seen = _scripted_validation(monkeypatch, [SLOW])
    overrides = dict(TRAIN, final_planning_discomfort_factor=8.0, validation_planning="training")
    summary = train(
        "dvl",
        "sarl",
        VISIBLE,
        str(tmp_path / "run"),
        overrides=overrides,
        val_freq=0,
        val_cases=2,
        progress_bar=False,
        verbose=0,
    )
    assert seen == [None, 8.0]  # the env's own factor while validating, then model.zip's again
    assert "selected_on" in summary["selected"]  # then measured again planning with the final factor


@pytest.mark.parametrize(
    "overrides, message",
    [
        (dict(selection="best"), "'selection' .* must be one of score, line_first, line_first_comfort, got 'best'"),
        (dict(validation_planning="always"), "'validation_planning' .* must be one of training, final"),
        (dict(validation_planning="final"), "needs the entry's final_planning_discomfort_factor"),
    ],
)
def test_bad_selection_settings_get_a_clear_error(tmp_path, overrides, message):
    with pytest.raises(ValueError, match=message):
        train("dvl", "sarl", "CrowdNav/CircleCrossing-v0", str(tmp_path / "run"), overrides=overrides)
    assert not (tmp_path / "run").exists()


def test_line_first_and_the_confirmation_pass_are_not_combined(tmp_path):
    for selection in ("line_first", "line_first_comfort"):
        with pytest.raises(ValueError, match=f"{selection}' and confirm"):
            train("dvl", "sarl", VISIBLE, str(tmp_path / "run"), overrides=dict(selection=selection), confirm=2)


def test_line_first_without_a_paper_target_selects_by_the_score(tmp_path, monkeypatch):
    _scripted_validation(monkeypatch, [SLOW])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        train(
            "dvl",
            "sarl",
            "CrowdNav/SquareCrossing-v0",
            str(tmp_path / "run"),
            overrides=dict(TRAIN, selection="line_first"),
            val_freq=0,
            val_cases=2,
            progress_bar=False,
            verbose=0,
        )
    assert any("selecting by the score alone" in str(w.message) for w in caught)


def test_the_target_is_the_validation_worlds():
    """CADRL trains among one human and validates among the paper's five: its row is its target,
    in what a run prints too; validation pooled over several crowds has none."""
    from sb3_crowd.training import selection_report

    cadrl = {"human_num": 1, "max_humans": 5}
    rule, misses = selection_rule("line_first", "cadrl", VISIBLE, {"max_humans": 5})
    assert rule == "line_first" and misses(dict(AT_LINE, nav_time=12.0)) == ["nav_time"]
    point = dict(AT_LINE, timesteps=96000, wall_clock=300.0)
    summary = dict(selected=point, method="cadrl", env=VISIBLE, env_kwargs=cadrl, model="runs/x/model.zip")
    assert "CADRL visible row" in selection_report(summary)[1]
    pooled = dict(summary, method="sarl", env_kwargs={"max_humans": 20}, selected=dict(point, crowds={"5": {}}))
    assert not any("the paper's" in line for line in selection_report(pooled))
    with pytest.warns(UserWarning, match="score alone"):
        assert selection_rule("line_first", "sarl", VISIBLE, None) == ("score", None)
