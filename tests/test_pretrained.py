"""The shipped SARL models reproduce the paper's rows on the 500 reference test cases."""

import pytest

from sb3_crowd.evaluation import evaluate
from sb3_crowd.models import load_model, shipped_models

# Issue targets ("at least the paper, on every column").
TARGETS = {
    "sarl-invisible": ("CrowdNav/CircleCrossing-v0",
                       dict(success_rate=(">=", 0.99), collision_rate=("<=", 0.01), nav_time=("<=", 10.55),
                            reward=(">=", 0.338))),
    "sarl-visible": ("CrowdNav/CircleCrossingVisible-v0",
                     dict(success_rate=(">=", 0.98), nav_time=("<=", 10.8), discomfort_freq=("<=", 0.04),
                          reward=(">=", 0.325))),
}


def test_shipped_models_are_listed():
    assert set(TARGETS) <= set(shipped_models())


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_shipped_model_meets_the_paper_row(name):
    env_id, target = TARGETS[name]
    model = load_model(name)
    metrics = evaluate(model, env_id, 500, progress=False)
    for key, (op, bound) in target.items():
        value = metrics[key]
        assert value >= bound if op == ">=" else value <= bound, (key, value, bound)


def test_eval_cli_accepts_a_shipped_name(tmp_path, capsys):
    import json

    from sb3_crowd.cli import main

    out = tmp_path / "row.json"
    assert main(["eval", "--model", "sarl-invisible", "--episodes", "10", "--json", str(out), "--no-progress"]) == 0
    row = json.loads(out.read_text())
    assert set(row) == {"success_rate", "collision_rate", "timeout_rate", "nav_time", "discomfort_freq",
                        "reward", "episodes"}
    assert row["episodes"] == 10
