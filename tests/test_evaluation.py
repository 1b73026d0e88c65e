"""The evaluation protocol: the paper's ORCA rows, check episodes (docs/settings.md "Check values"), metrics, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

import crowd_sim  # noqa: F401
from crowd_sim.env import CrowdNavEnv
from sb3_crowd.baselines import ORCAPolicy
from sb3_crowd.evaluation import RESULT_KEYS, ROW_KEYS, EpisodeRecord, evaluate, intervals, summarize
from sb3_crowd.paper import GAMMA

INVISIBLE = "CrowdNav/CircleCrossing-v0"
VISIBLE = "CrowdNav/CircleCrossingVisible-v0"


@pytest.fixture(scope="module")
def orca_invisible():
    return evaluate(ORCAPolicy(), INVISIBLE, 500, action_type="velocity", progress=False)


@pytest.fixture(scope="module")
def orca_visible():
    return evaluate(ORCAPolicy(safety_space=0.1), VISIBLE, 500, action_type="velocity", progress=False)


# -- the paper's ORCA rows ------------------------------------------------------------------
def test_orca_invisible_row_matches_table_one(orca_invisible):
    m = orca_invisible
    assert m["episodes"] == 500 and len(m["records"]) == 500
    assert m["success_rate"] == pytest.approx(0.43, abs=0.02)
    assert m["collision_rate"] == pytest.approx(0.57, abs=0.02)
    assert m["nav_time"] == pytest.approx(10.86, abs=0.15)
    assert m["reward"] == pytest.approx(0.054, abs=0.01)
    assert m["success_rate"] + m["collision_rate"] + m["timeout_rate"] == pytest.approx(1.0)
    # discomfort is counted from d_min < 0.2 m although the invisible setting's penalty is 0
    assert m["discomfort_freq"] > 0.1


def test_orca_visible_row_matches_the_reference_code(orca_visible):
    m = orca_visible
    assert m["success_rate"] >= 0.99
    assert m["collision_rate"] <= 0.01
    assert m["nav_time"] == pytest.approx(11.98, abs=0.2)
    assert m["reward"] == pytest.approx(0.291, abs=0.01)


def test_records_cover_the_reference_cases_in_order(orca_invisible):
    recs = orca_invisible["records"]
    assert [r["case"] for r in recs] == list(range(500))
    for r in recs:
        assert r["event"] in ("success", "collision", "timeout")
        assert r["time"] == pytest.approx(0.25 * r["steps"])
        assert 0 <= r["discomfort_steps"] <= r["steps"]
        if r["event"] == "collision":
            assert r["min_separation"] < 0
        if r["event"] == "timeout":
            assert r["time"] == 24.25


# -- check episodes (docs/settings.md "Check values") -----------------------------------------------------------------
def test_check_episode_test_case_0_collides_at_6s(orca_invisible):
    r = orca_invisible["records"][0]
    assert (r["case"], r["event"]) == (0, "collision")
    assert r["time"] == pytest.approx(6.0)
    assert r["steps"] == 24


def test_check_episode_test_case_1_collides_at_3_25s(orca_invisible):
    r = orca_invisible["records"][1]
    assert (r["case"], r["event"]) == (1, "collision")
    assert r["time"] == pytest.approx(3.25)
    # discomfort penalty off (Table I): only the collision counts, discounted by its step
    assert r["discounted_reward"] == pytest.approx(-0.25 * GAMMA ** (12 * 0.25 * 1.0))


def test_check_episode_validation_case_0_succeeds_at_9_75s():
    m = evaluate(ORCAPolicy(), INVISIBLE, 1, split="val", action_type="velocity", progress=False)
    r = m["records"][0]
    assert (r["case"], r["event"]) == (0, "success")
    assert r["time"] == pytest.approx(9.75)
    assert r["discounted_reward"] == pytest.approx(GAMMA ** (38 * 0.25))
    assert m["success_rate"] == 1.0 and m["nav_time"] == pytest.approx(9.75)
    assert m["reward"] == pytest.approx(GAMMA**9.5)


def test_check_episodes_in_a_single_env():
    # the same three episodes, stepping CrowdNavEnv by hand
    policy = ORCAPolicy()
    env = CrowdNavEnv(action_type="velocity", discomfort_penalty_factor=0.0)
    for (split, case), (event, t) in {
        ("test", 0): ("collision", 6.0),
        ("test", 1): ("collision", 3.25),
        ("val", 0): ("success", 9.75),
    }.items():
        obs, _ = env.reset(options={"split": split, "case": case})
        while True:
            action, _ = policy.predict(obs)
            obs, r, term, trunc, info = env.step(action)
            if term or trunc:
                break
        assert (info["event"], info["time"]) == (event, pytest.approx(t)), (split, case)


# -- metrics --------------------------------------------------------------------------------
def _manual_episode(policy, config_kwargs, split, case):
    env = CrowdNavEnv(**config_kwargs)
    obs, _ = env.reset(options={"split": split, "case": case})
    ret, steps, discomfort, min_sep, path = 0.0, 0, 0, np.inf, 0.0
    while True:
        action, _ = policy.predict(obs)
        pos_before = env.world.robot_pos[0].copy()
        obs, r, term, trunc, info = env.step(action)
        ret += r * GAMMA ** (steps * 0.25 * 1.0)
        steps += 1
        discomfort += info["event"] == "discomfort"
        min_sep = min(min_sep, info["min_dist"])
        path += float(np.linalg.norm(env.world.robot_pos[0] - pos_before))
        if term or trunc:
            return dict(
                case=case,
                event=info["event"],
                time=info["time"],
                steps=steps,
                discounted_reward=ret,
                discomfort_steps=discomfort,
                min_separation=min_sep,
                path_length=path,
            )


def test_discounted_return_and_record_fields_match_a_manual_rollout():
    # visible setting: discomfort penalty on, so the return has many discounted terms
    policy = ORCAPolicy()
    kwargs = dict(robot_visible=True, discomfort_penalty_factor=0.5, action_type="velocity")
    m = evaluate(policy, VISIBLE, 6, action_type="velocity", progress=False)
    n_discomfort = 0
    for rec in m["records"]:
        manual = _manual_episode(policy, kwargs, "test", rec["case"])
        assert rec["event"] == manual["event"]
        assert rec["steps"] == manual["steps"]
        assert rec["time"] == pytest.approx(manual["time"])
        assert rec["discounted_reward"] == pytest.approx(manual["discounted_reward"], abs=1e-9)
        assert rec["discomfort_steps"] == manual["discomfort_steps"]
        assert rec["min_separation"] == pytest.approx(manual["min_separation"])
        assert rec["path_length"] == pytest.approx(manual["path_length"])
        n_discomfort += rec["discomfort_steps"]
    assert n_discomfort > 0


def _rec(case, event, time, steps, reward, discomfort=0, min_sep=0.5, path=1.0):
    return EpisodeRecord(case, event, time, steps, reward, discomfort, min_sep, path)


def test_summarize_hand_made_records():
    recs = [
        _rec(0, "success", 10.0, 40, 0.9**9.75, discomfort=4, min_sep=0.1, path=8.0),
        _rec(1, "success", 12.0, 48, 0.9**11.75, discomfort=0, min_sep=0.3, path=9.0),
        _rec(2, "collision", 3.0, 12, -0.25 * 0.9**2.75, discomfort=2, min_sep=-0.1, path=3.0),
        _rec(3, "timeout", 24.25, 97, 0.0, discomfort=0, min_sep=2.0, path=0.0),
    ]
    m = summarize(recs)
    assert m["success_rate"] == 0.5
    assert m["collision_rate"] == 0.25
    assert m["timeout_rate"] == 0.25
    assert m["nav_time"] == pytest.approx(11.0)  # successes only
    assert m["discomfort_freq"] == pytest.approx(6 / (40 + 48 + 12 + 97))  # over all steps
    assert m["reward"] == pytest.approx((0.9**9.75 + 0.9**11.75 - 0.25 * 0.9**2.75) / 4)
    assert m["episodes"] == 4
    assert m["path_length"] == pytest.approx(5.0)
    assert m["min_separation"] == pytest.approx((0.1 + 0.3 - 0.1 + 2.0) / 4)
    assert len(m["records"]) == 4
    # dict records work too, and give the same result
    m2 = summarize(m["records"])
    assert {k: m2[k] for k in ROW_KEYS} == {k: m[k] for k in ROW_KEYS}


def test_summarize_without_successes_and_empty():
    m = summarize([_rec(0, "collision", 2.0, 8, -0.25 * 0.9**1.75)])
    assert m["nav_time"] is None and m["success_rate"] == 0.0
    assert m["reward"] == pytest.approx(-0.25 * 0.9**1.75)
    with pytest.raises(ValueError):
        summarize([])


class _StopPolicy:
    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.zeros(len(obs["robot"]), dtype=np.int64), None


def test_evaluate_timeouts_with_a_stopping_policy():
    m = evaluate(_StopPolicy(), INVISIBLE, 5, progress=False)
    assert m["timeout_rate"] == 1.0 and m["nav_time"] is None
    assert m["reward"] == 0.0 and m["path_length"] == 0.0
    for r in m["records"]:
        assert (r["event"], r["time"], r["steps"]) == ("timeout", 24.25, 97)


@pytest.mark.parametrize("env_id, safety", [(INVISIBLE, 0.0), (VISIBLE, 0.1)])
def test_batched_evaluation_gives_the_same_records(env_id, safety):
    policy = ORCAPolicy(safety_space=safety)
    kw = dict(action_type="velocity", progress=False)
    full = evaluate(policy, env_id, 5, **kw)
    one = evaluate(policy, env_id, 5, batch_size=1, **kw)
    two = evaluate(policy, env_id, 5, batch_size=2, **kw)
    assert one["records"] == full["records"]
    assert two["records"] == full["records"]
    tail = evaluate(policy, env_id, 2, first_case=3, **kw)
    assert tail["records"] == full["records"][3:5]


def test_evaluate_records_match_the_shared_500_run(orca_invisible):
    m = evaluate(ORCAPolicy(), INVISIBLE, 3, first_case=10, action_type="velocity", progress=False)
    assert m["records"] == orca_invisible["records"][10:13]


def test_evaluate_bad_arguments():
    with pytest.raises(ValueError, match="episodes"):
        evaluate(ORCAPolicy(), INVISIBLE, 0, progress=False)
    with pytest.raises(TypeError, match="predict"):
        evaluate(object(), INVISIBLE, 1, progress=False)
    with pytest.raises(ValueError, match="CrowdNav/Nope-v0"):
        evaluate(ORCAPolicy(), "CrowdNav/Nope-v0", 1, progress=False)
    with pytest.raises(ValueError, match="safety_space"):
        ORCAPolicy(safety_space=-0.1)
    with pytest.raises(ValueError, match="safety_space"):
        ORCAPolicy(safety_space=float("nan"))


def test_evaluate_rejects_a_registered_non_crowdnav_id():
    with pytest.raises(ValueError, match="CartPole-v1"):
        evaluate(ORCAPolicy(), "CartPole-v1", 1, action_type="velocity", progress=False)


# -- CLI ------------------------------------------------------------------------------------
def test_cli_eval_orca_writes_the_json_row(tmp_path, capsys):
    from sb3_crowd.cli import main

    out = tmp_path / "row.json"
    rc = main(["eval", "--model", "orca", "--episodes", "20", "--json", str(out), "--no-progress"])
    assert rc == 0
    data = json.loads(out.read_text())
    # the paper's columns and the episode count, then the trajectory metrics and the intervals
    assert set(RESULT_KEYS) | {"episodes"} <= set(data)
    assert all(f"{k}_ci" in data for k in RESULT_KEYS if data[k] is not None)
    assert data["episodes"] == 20
    expected = evaluate(ORCAPolicy(), INVISIBLE, 20, action_type="velocity", progress=False)
    expected |= intervals(expected)  # the CLI adds the 95% intervals to evaluate()'s row
    for k in data:
        assert data[k] == pytest.approx(expected[k]), k
    stdout = capsys.readouterr().out
    assert "| ORCA |" in stdout


def test_cli_eval_visible_with_safety_space_and_records(tmp_path):
    from sb3_crowd.cli import main

    out, recs = tmp_path / "row.json", tmp_path / "records.json"
    rc = main(
        [
            "eval",
            "--model",
            "orca",
            "--safety-space",
            "0.1",
            "--env",
            VISIBLE,
            "--episodes",
            "5",
            "--json",
            str(out),
            "--records",
            str(recs),
            "--no-progress",
        ]
    )
    assert rc == 0
    full = json.loads(recs.read_text())
    expected = evaluate(ORCAPolicy(0.1), VISIBLE, 5, action_type="velocity", progress=False)
    assert full["records"] == expected["records"]  # JSON round-trips floats exactly
    assert json.loads(out.read_text())["reward"] == pytest.approx(expected["reward"])


def test_cli_bad_env_id_exits_2_with_message(tmp_path, capsys):
    from sb3_crowd.cli import main

    out = tmp_path / "row.json"
    rc = main(
        ["eval", "--model", "orca", "--env", "CrowdNav/Nope-v0", "--episodes", "2", "--json", str(out), "--no-progress"]
    )
    assert rc == 2
    err = capsys.readouterr().err
    assert "CrowdNav/Nope-v0" in err
    assert not out.exists()


def test_cli_non_crowdnav_env_id_exits_2(capsys):
    from sb3_crowd.cli import main

    rc = main(["eval", "--model", "orca", "--env", "CartPole-v1", "--episodes", "2", "--no-progress"])
    assert rc == 2
    assert "CartPole-v1" in capsys.readouterr().err


def test_cli_bad_arguments_exit_nonzero(capsys):
    from sb3_crowd.cli import main

    assert main(["eval", "--model", "orca", "--episodes", "0", "--no-progress"]) == 2
    assert "episodes" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["eval", "--policy", "nope"])
    assert exc.value.code == 2


# -- the metric registry --------------------------------------------------------------------
def test_registry_keeps_the_paper_row_and_its_order():
    from sb3_crowd.evaluation import METRICS, RESULT_KEYS, TABLE_HEADER, VALIDATION_KEYS

    assert ROW_KEYS == (
        "success_rate",
        "collision_rate",
        "timeout_rate",
        "nav_time",
        "discomfort_freq",
        "reward",
        "episodes",
    )
    assert RESULT_KEYS == ROW_KEYS[:-1]
    assert VALIDATION_KEYS == (
        "success_rate",
        "collision_rate",
        "timeout_rate",
        "nav_time",
        "discomfort_freq",
        "reward",
    )
    m = summarize([_rec(0, "success", 10.0, 40, 0.5)])
    assert list(m) == [*METRICS, "records"]
    assert TABLE_HEADER.splitlines() == [
        "| method | success | collision | time (s) | discomfort | reward |",
        "|---|---|---|---|---|---|",
    ]


def test_format_row_shows_rates_with_three_decimals():
    from sb3_crowd.evaluation import format_row

    m = dict(success_rate=0.986, collision_rate=0.014, nav_time=10.554, discomfort_freq=0.0234, reward=0.3314)
    assert format_row("SARL", m) == "| SARL | 0.986 | 0.014 | 10.55 | 0.023 | 0.331 |"  # 0.986 is not 0.99
    assert format_row("SARL", dict(m, nav_time=None)) == "| SARL | 0.986 | 0.014 | n/a | 0.023 | 0.331 |"


def test_metric_entries_are_checked():
    from sb3_crowd.evaluation import Metric, register_metric, unregister_metric

    with pytest.raises(ValueError, match="better"):
        Metric("x", len, "x", better="bigger")
    with pytest.raises(ValueError, match="identifier"):
        Metric("records", len, "records")
    with pytest.raises(ValueError, match="validation=True"):
        Metric("x", len, "x", headline=True)
    with pytest.raises(ValueError, match="already registered"):
        register_metric(Metric("reward", len, "reward"))
    with pytest.raises(KeyError, match="nope"):
        unregister_metric("nope")


def test_a_registered_metric_reaches_every_reader(tmp_path):
    """A new metric is one entry: evaluate(), the eval row and table, validation points and their
    logs, reproduce's results, columns and plots, and the training curves all pick it up."""
    import time

    from stable_baselines3.common.logger import configure

    from sb3_crowd import evaluation, visualize
    from sb3_crowd import reproduce as rp
    from sb3_crowd.callbacks import ValidationCallback
    from sb3_crowd.evaluation import METRICS, Metric, format_row, register_metric, row, unregister_metric

    before = tuple(ROW_KEYS)
    register_metric(
        Metric(
            "mean_steps",
            lambda ep: float(np.mean(ep.steps)),
            "steps",
            "mean steps per episode",
            better="lower",
            digits=1,
            row=True,
            validation=True,
            headline=True,
            paper_column=True,
        )
    )
    try:
        m = evaluate(_StopPolicy(), INVISIBLE, 3, progress=False)
        assert m["mean_steps"] == 97.0 and list(m)[-2:] == ["mean_steps", "records"]
        assert list(row(m)) == [*before, "mean_steps"]
        assert evaluation.TABLE_HEADER.splitlines()[0].endswith("| reward | steps |")  # read when used
        assert format_row("stop", m).endswith("| 97.0 |")
        # validation: the point and the val/ log
        cb = ValidationCallback(INVISIBLE, n_cases=2)
        cb.model = _StopPolicy()
        cb.model.logger = configure(None, [])
        cb._start, cb._cpu_start = time.perf_counter(), time.process_time()
        point = cb.validate()
        assert point["mean_steps"] == 97.0 and cb.logger.name_to_value["val/mean_steps"] == 97.0
        # reproduce: the result row, both tables' columns, the CSV and a bar plot
        assert "mean_steps" in rp.METRICS
        for setting in ("invisible", "visible"):
            assert ("mean_steps", "steps", 1) in rp._columns(setting)
        assert "steps 97.0" in rp._brief(m)
        results = {"invisible": {"orca": dict(mean=rp.mean_row([m]), seeds=[dict(m, seed=None, path=None)])}}
        rp.write_outputs(results, str(tmp_path), "cmd", 3, 1.0)
        assert "| steps |" in (tmp_path / "table_invisible.md").read_text()
        assert json.loads((tmp_path / "results.json").read_text())["invisible"]["orca"]["mean_steps"] == 97.0
        assert "paper_mean_steps" in (tmp_path / "results.csv").read_text()
        assert (tmp_path / "figures" / "reproduce_mean_steps.png").exists()
        # the training curves
        (tmp_path / "validation.jsonl").write_text(json.dumps(dict(point, timesteps=10)) + "\n")
        assert "mean_steps" in visualize.CURVE_KEYS
        assert visualize.load_training_log(tmp_path)["mean_steps"].tolist() == [97.0]
    finally:
        unregister_metric("mean_steps")
    assert "mean_steps" not in METRICS and tuple(ROW_KEYS) == before
    assert "mean_steps" not in evaluate(_StopPolicy(), INVISIBLE, 1, progress=False)


def test_cli_deprecated_policy_orca_still_works_with_a_warning(tmp_path, capsys):
    from sb3_crowd.cli import main

    out = tmp_path / "row.json"
    assert main(["eval", "--policy", "orca", "--episodes", "2", "--json", str(out), "--no-progress"]) == 0
    assert "--policy orca is deprecated here, use --model orca" in capsys.readouterr().err
    assert json.loads(out.read_text())["episodes"] == 2
