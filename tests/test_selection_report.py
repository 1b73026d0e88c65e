"""What a finished training run prints about the model it selected (on the val split)."""

from sb3_crowd.paper import SARL_LINE, line_misses
from sb3_crowd.training import selection_report

GOOD = dict(success_rate=0.996, collision_rate=0.004, nav_time=10.41, discomfort_freq=0.01, reward=0.342)


def summary(point, method="sarl", env="CrowdNav/CircleCrossing-v0", env_kwargs=None):
    point = dict(point, timesteps=96000, wall_clock=310.0)
    return dict(selected=point, method=method, env=env, env_kwargs=env_kwargs or {}, model="runs/x/model.zip")


def test_line_misses_names_each_missed_metric():
    assert line_misses(GOOD, SARL_LINE["invisible"]) == []
    misses = line_misses(dict(GOOD, success_rate=0.986, collision_rate=0.014), SARL_LINE["invisible"])
    assert misses == ["success_rate 0.986 < 0.99", "collision_rate 0.014 > 0.01"]
    assert line_misses(dict(GOOD, nav_time=None), SARL_LINE["invisible"]) == ["nav_time not measured"]


def test_sarl_run_says_whether_val_clears_the_line():
    lines = selection_report(summary(GOOD))
    assert "success 0.996" in lines[0] and "96000 env steps" in lines[0]
    assert lines[1].startswith("the paper's SARL invisible line") and lines[1].endswith("cleared")
    assert "sb3-crowd eval --model runs/x/model.zip" in lines[2]
    # the README's seed-0 run of an earlier recipe: 0.986 must not read as a pass
    missed = selection_report(summary(dict(GOOD, success_rate=0.986)))
    assert "missed (success_rate 0.986 < 0.99)" in missed[1]


def test_visible_line_checks_discomfort():
    env = "CrowdNav/CircleCrossingVisible-v0"
    assert selection_report(summary(GOOD, env=env))[1].endswith("cleared")
    lines = selection_report(summary(dict(GOOD, discomfort_freq=0.05), env=env))
    assert "discomfort_freq 0.05 > 0.04" in lines[1]


def test_other_methods_use_the_tolerance_of_their_paper_row():
    lstm = dict(success_rate=0.95, collision_rate=0.03, nav_time=13.0, reward=0.28)
    lines = selection_report(summary(lstm, method="lstm_rl"))
    assert "LSTM-RL invisible row" in lines[1] and "missed (nav_time)" in lines[1]


def test_no_line_outside_the_paper_settings():
    assert len(selection_report(summary(GOOD, env="CrowdNav/SquareCrossing-v0"))) == 1
    assert len(selection_report(summary(GOOD, env_kwargs={"human_model": "social_force"}))) == 1
    shaped = selection_report(summary(GOOD, env_kwargs={"progress_reward_factor": 1.0}))  # same world, same line
    assert shaped[1].endswith("cleared")
    assert "no validation ran" in selection_report(dict(selected=None))[0]
