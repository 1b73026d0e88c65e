"""Benchmark scripts end to end, in small runs.

- benchmarks/bench_sb3_algorithms.py (the equal-budget table), in its --quick mode: every kind of
  row trains under the budget (DVL; an SB3 algorithm with ORCA cloning and another extractor,
  PPO+LSTM-RL; SAC on velocity actions; A2C), is evaluated on the test cases, and the report gives
  each row its seeds' spread; a rerun trains nothing again.
- benchmarks/ppo_seeds.py (PPO's default run on fresh seeds): a tiny run, its test evaluations and
  the report's counts.
"""

import importlib.util
import json
import os
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _script(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def bench():
    return _script("bench_sb3_algorithms")


def test_spread_is_the_mean_and_the_sample_deviation(bench):
    assert bench.spread([0.99, 0.97, 0.98]) == "0.980 ± 0.010"
    assert bench.spread([0.5]) == "0.500"
    assert bench.spread([None, None]) == "n/a"
    assert bench.seeds_of("ppo", None) == [0, 1, 2] and bench.seeds_of("sac", None) == [0]
    assert bench.seeds_of("sac", [4, 5]) == [4, 5]


def test_quick_run_trains_every_kind_of_row_and_reports_it(bench, tmp_path, capsys):
    args = ["--quick", "--algos", "dvl", "a2c", "sac", "ppo_lstm", "--seeds", "0"]
    args += ["--root", str(tmp_path / "runs"), "--results", str(tmp_path)]
    assert bench.main(args) == 0
    doc = json.loads((tmp_path / "sb3_algorithms.json").read_text())
    runs = {r["algo"]: r for r in doc["runs"]}
    assert sorted(runs) == ["a2c", "dvl", "ppo_lstm", "sac"]
    for algo, r in runs.items():
        assert r["budget"] == 2.0 and r["timesteps"] > 0 and r["stopped_by_budget"], algo
        assert r["test"]["selected"]["episodes"] == 6, algo
    # PPO+LSTM-RL: PPO's recipe with the LSTM-RL extractor, its ORCA cloning charged to the budget
    assert "LSTMRLExtractor" in runs["ppo_lstm"]["hyperparameters"]["policy_kwargs"]
    assert runs["ppo_lstm"]["behaviour_cloning"]["demo_episodes"] > 0
    assert runs["ppo_lstm"]["env_steps_start_seconds"] >= runs["ppo_lstm"]["pretrain_seconds"] > 0
    assert "velocity" in runs["sac"]["hyperparameters"]["env_kwargs"]
    summary = {g["algo"]: g for g in doc["summary"]}
    assert summary["sac"]["success_rate"] == [runs["sac"]["test"]["selected"]["success_rate"]]
    text = (tmp_path / "sb3_algorithms.md").read_text()
    assert "| 2 | PPO+LSTM-RL | 0 |" in text and "| 2 | SAC+SARL (velocity) | 0 |" in text
    assert (tmp_path / "sb3_algorithms_curves.png").stat().st_size > 0
    capsys.readouterr()
    # resumable: a rerun reads the finished runs, and the report keeps a row this call did not ask for
    assert bench.main([*args[:2], "a2c", *args[6:]]) == 0
    assert "trained already" in capsys.readouterr().out
    assert len(json.loads((tmp_path / "sb3_algorithms.json").read_text())["runs"]) == 4
    assert os.path.isdir(tmp_path / "runs" / "quick_b2_wall_time" / "dvl_s0")


def test_bad_budgets_are_refused(bench, tmp_path):
    with pytest.raises(SystemExit):
        bench.main(["--quick", "--budgets", "0", "--root", str(tmp_path)])


def test_ppo_seeds_runs_a_seed_evaluates_it_and_keeps_rows_of_gone_runs(tmp_path, capsys):
    study = _script("ppo_seeds")
    tiny = ["n_timesteps=64", "n_envs=2", "n_steps=16", "batch_size=32", "n_epochs=1"]
    tiny += ["bc_episodes=4", "bc_epochs=1", "bc_dagger_rounds=0", "bc_critic_steps=0"]
    args = ["--root", str(tmp_path / "runs"), "--results", str(tmp_path), "--val-cases", "2", "--episodes", "4"]
    assert study.main(["--seeds", "3", *args, "--hyperparams", *tiny]) == 0
    doc = json.loads((tmp_path / "ppo_seeds.json").read_text())
    (row,) = doc["seeds"]
    assert row["seed"] == 3 and row["timesteps"] == 64 and row["pretrain_s"] > 0
    # the checks stop at the first selected model at 0.95 test success, or run over every validation
    assert len(row["checked"]) == len(row["history"]) or row["checked"][-1]["success_rate"] >= study.SUCCESS_GOAL
    assert row["final_misses"] == study.line_misses(row["final"], study.LINE)
    text = (tmp_path / "ppo_seeds.md").read_text()
    met = int(not row["final_misses"])
    assert f"The final model met the line on {met} of 1 seeds" in text and "first 4 reference test cases" in text
    # a seed whose run directory is gone keeps its row
    import shutil

    shutil.rmtree(tmp_path / "runs" / "s3")
    assert study.main(["--seeds", "3", *args]) == 0
    assert json.loads((tmp_path / "ppo_seeds.json").read_text())["seeds"] == doc["seeds"]
