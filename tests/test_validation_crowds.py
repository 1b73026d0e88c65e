"""Validation on several crowd sizes (a DVL recipe's ``val_crowds``): a model trained on varied
crowds is selected on the crowds it is for."""

from __future__ import annotations

import json

import pytest

from sb3_crowd.baselines import ORCAPolicy
from sb3_crowd.callbacks import validation_metrics
from sb3_crowd.evaluation import VALIDATION_KEYS, evaluate
from sb3_crowd.training import selection_report, train

ENV = "CrowdNav/CircleCrossing-v0"
TRAIN = dict(
    n_timesteps=160, n_envs=8, il_episodes=8, il_epochs=1, batch_size=32, buffer_size=4000, target_update_interval=160
)


def test_validation_on_crowds_pools_each_sizes_own_val_cases():
    policy, velocity = ORCAPolicy(), dict(action_type="velocity")  # the ORCA robot's own actions
    pooled = validation_metrics(policy, ENV, 6, crowds=(2, 9), **velocity)
    assert list(pooled["crowds"]) == ["2", "9"]
    assert len(pooled["records"]) == 12
    for humans in (2, 9):
        alone = evaluate(policy, ENV, 6, split="val", progress=False, human_num=humans, **velocity)
        assert pooled["crowds"][str(humans)] == {k: alone[k] for k in VALIDATION_KEYS}
    two, nine = (pooled["crowds"][k]["collision_rate"] for k in ("2", "9"))
    assert pooled["collision_rate"] == pytest.approx((two + nine) / 2)
    plain = validation_metrics(policy, ENV, 6, **velocity)
    assert "crowds" not in plain
    assert plain["reward"] == evaluate(policy, ENV, 6, split="val", progress=False, **velocity)["reward"]


def test_a_run_with_val_crowds_validates_on_each_and_reports_each(tmp_path):
    run = tmp_path / "varied"
    entry = dict(TRAIN, val_cases=4, validations=2, val_crowds=[3, 7], env_kwargs=dict(human_num=7, min_humans=1))
    summary = train("dvl", "sarl", ENV, str(run), overrides=entry, progress_bar=False, verbose=0)
    assert [p["timesteps"] for p in summary["history"]] == [0, 80, 160]
    for point in summary["history"]:
        assert sorted(point["crowds"]) == ["3", "7"]
        rates = [point["crowds"][k]["success_rate"] for k in ("3", "7")]
        assert point["success_rate"] == pytest.approx(sum(rates) / 2)
    assert json.load(open(run / "hyperparameters.json"))["val_crowds"] == [3, 7]
    report = "\n".join(selection_report(summary))
    assert "pooled over the crowd sizes" in report and "\n  3 humans: success" in report and "\n  7 humans:" in report
    # a resume with other validation crowds is another run: refused, naming the setting
    with pytest.raises(ValueError, match="val_crowds"):
        train("dvl", "sarl", ENV, str(run), overrides=dict(entry, val_crowds=[3]), progress_bar=False, verbose=0)


@pytest.mark.parametrize(
    "bad, message",
    [
        ([], "'val_crowds'.* must be a non-empty list"),
        ("5", "'val_crowds'.* must be a non-empty list"),
        ([5, 0], "'val_crowds'.* must hold human counts >= 1"),
        ([5, 2.5], "'val_crowds'.* must hold human counts >= 1"),
        ([5, 5], "'val_crowds'.* lists 5 twice"),
        ([5, 30], "'val_crowds': 30 humans: max_humans"),
    ],
)
def test_bad_val_crowds_get_a_clear_error(tmp_path, bad, message):
    entry = dict(TRAIN, val_crowds=bad, env_kwargs=dict(max_humans=20))
    with pytest.raises(ValueError, match=message):
        train("dvl", "sarl", ENV, str(tmp_path / "run"), overrides=entry, progress_bar=False, verbose=0)
    assert not (tmp_path / "run").exists()
