"""Benchmark scripts end to end, in small runs.

- benchmarks/bench_sb3_algorithms.py (the equal-budget table), in its --quick mode: every kind of
  row trains under the budget (DVL; an SB3 algorithm with ORCA cloning and another extractor,
  PPO+LSTM-RL; SAC on velocity actions; A2C), is evaluated on the test cases, and the report gives
  each row its seeds' spread; a rerun trains nothing again, and a run whose directory is gone keeps
  its row.
- benchmarks/ppo_seeds.py (PPO's default run on fresh seeds): a tiny run, its test evaluations and
  the report's counts.
- benchmarks/shield_study.py (the collision shield on trained models): both ways on val, the report.
- benchmarks/bench_lookahead_precision.py (float32 against bfloat16): every row and the agreement.
- benchmarks/sb3_recipes.py (the recipes of PPO, A2C, DQN, SAC): the choice among candidates' val
  curves, what the report says of the yml file, and its errors.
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
    # a study spread over sessions: a run whose directory is gone keeps its row, untrained
    import shutil

    before = json.loads((tmp_path / "sb3_algorithms.json").read_text())["runs"]
    shutil.rmtree(tmp_path / "runs")
    capsys.readouterr()
    assert bench.main([*args[:2], "a2c", "dvl", *args[6:]]) == 0
    assert capsys.readouterr().out.count("kept from the report's JSON") == 2
    assert json.loads((tmp_path / "sb3_algorithms.json").read_text())["runs"] == before  # and the unasked rows


def test_the_report_counts_seconds_on_the_budgets_clock(bench):
    """A CPU-clock run on a shared machine: its training, pretraining, env steps/s and the time of
    its selected point are the CPU seconds the budget counted, not the longer wall-clock."""
    point = dict(timesteps=4000, train_seconds=150.0, train_cpu_seconds=100.0, success_rate=0.9, reward=0.3)
    run = dict(
        clock="cpu",
        train_seconds=330.0,
        train_cpu_seconds=300.0,
        pretrain_seconds=60.0,
        env_steps_start_seconds=50.0,
        timesteps=10000,
        history=[point],
    )
    assert bench.clock_seconds(run) == 300.0 and bench.clock_seconds(run, point) == 100.0
    assert bench.pretrain_clock_seconds(run) == 50.0
    wall = dict(run, clock="wall")
    assert bench.clock_seconds(wall) == 330.0 and bench.clock_seconds(wall, point) == 150.0
    rows = [dict(run, budget=300.0, algo="dvl", seed=0, test=dict(selected=dict(success_rate=0.9)))]
    for r in rows:
        r["test"]["selected"].update(collision_rate=0.1, timeout_rate=0.0, nav_time=10.0, reward=0.3)
    (summary,) = bench.summary_rows(rows)
    assert summary["steps_per_s"] == [10000 / 250.0]


def test_bad_budgets_are_refused(bench, tmp_path):
    with pytest.raises(SystemExit):
        bench.main(["--quick", "--budgets", "0", "--root", str(tmp_path)])


def test_ppo_seeds_runs_a_seed_evaluates_it_and_keeps_rows_of_gone_runs(tmp_path, capsys):
    study = _script("ppo_seeds")
    tiny = ["n_timesteps=64", "n_envs=2", "n_steps=16", "batch_size=32", "n_epochs=1"]
    tiny += ["bc_episodes=4", "bc_epochs=1", "bc_dagger_rounds=0", "bc_critic_steps=0", "patience=0"]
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
    # PPO's final model is also reported under the collision shield, judged against the same line
    assert row["final_shielded_misses"] == study.line_misses(row["final_shielded"], study.LINE)
    assert "Under the one-step collision shield" in text
    # a seed whose run directory is gone keeps its row
    import shutil

    shutil.rmtree(tmp_path / "runs" / "s3")
    assert study.main(["--seeds", "3", *args]) == 0
    assert json.loads((tmp_path / "ppo_seeds.json").read_text())["seeds"] == doc["seeds"]
    # it stops as sb3-crowd train does: here the overrides' patience 0, no early stop
    assert row["patience"] is None and "none (the recipe's patience 0)" in text


def test_the_fresh_seed_study_runs_another_algorithm_with_its_recipes_patience(tmp_path):
    study = _script("ppo_seeds")
    tiny = ["n_timesteps=64", "n_envs=2", "batch_size=16", "learning_starts=16", "buffer_size=400"]
    tiny += ["bc_episodes=4", "bc_epochs=1", "bc_dagger_rounds=0"]
    args = ["--root", str(tmp_path / "runs"), "--results", str(tmp_path), "--val-cases", "2", "--episodes", "4"]
    assert study.main(["--algo", "dqn", "--seeds", "3", *args, "--hyperparams", *tiny]) == 0
    (row,) = json.loads((tmp_path / "dqn_seeds.json").read_text())["seeds"]
    assert row["algo"] == "dqn" and row["timesteps"] == 64
    assert row["patience"] is None  # dqn.yml's patience 0: no early stop
    text = (tmp_path / "dqn_seeds.md").read_text()
    assert text.startswith("# DQN+SARL's default run on fresh seeds") and "zoo_configs/dqn.yml" in text
    assert "none (the recipe's patience 0)" in text


def test_shield_study_reports_each_model_with_and_without_the_shield(tmp_path):
    from stable_baselines3 import PPO

    from sb3_crowd.vec_env import make_crowd_vec_env

    path = tmp_path / "ppo.zip"
    PPO("MultiInputPolicy", make_crowd_vec_env(n_envs=1, seed=0), n_steps=16, batch_size=16, seed=0).save(path)
    study = _script("shield_study")
    argv = ["--model", f"untrained={path}", "--made-by", "untrained=PPO(...).save", "--val-cases", "3"]
    assert study.main([*argv, "--results", str(tmp_path), "--name", "s"]) == 0
    report = json.loads((tmp_path / "s.json").read_text())
    entry = report["models"]["untrained"]
    assert set(entry) >= {"val"} and "test" not in entry  # no test cases without --test
    assert entry["val"]["on"]["decisions"] > 0 and "decisions" not in entry["val"]["off"]
    # the untrained policy walks into people; shielded, it does not collide where it need not
    assert entry["val"]["on"]["collision_rate"] <= entry["val"]["off"]["collision_rate"]
    text = (tmp_path / "s.md").read_text()
    assert "| untrained | val (3) | on |" in text and "the test cases were not run" in text
    with pytest.raises(SystemExit):
        study.main(["--model", "no-path-given", "--results", str(tmp_path)])


def test_the_precision_benchmark_times_both_precisions_and_their_agreement(tmp_path):
    study = _script("bench_lookahead_precision")
    argv = ["--models", "sarl-visible", "--repeats", "1", "--episodes", "4", "--rl-steps", "2", "--threads", "1"]
    assert study.main([*argv, "--results", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "lookahead_precision.json").read_text())
    whats = {r["what"] for r in report["rows"]}
    assert whats == {"decision", "validation", "rl: action selection", "rl: gradient updates", "rl: whole stretch"}
    assert all(r["float32"] > 0 and r["bfloat16"] > 0 for r in report["rows"])
    agreement = report["agreement"]["sarl-visible"]
    assert agreement["states"] > 0 and 0.5 < agreement["same_action"] <= 1.0
    assert set(report["validation_metrics"]["sarl-visible"]) == {"float32", "bfloat16"}
    assert "| sarl-visible | one validation (4 val cases) | 1 |" in (tmp_path / "lookahead_precision.md").read_text()


def _fake_run(out, points, finished=True):
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "validation.jsonl"), "w") as f:
        for steps, success, reward in points:
            row = dict(timesteps=steps, wall_clock=steps / 100, success_rate=success, reward=reward)
            f.write(json.dumps(dict(row, collision_rate=1 - success, nav_time=10.5)) + "\n")
    with open(os.path.join(out, "hyperparameters.json"), "w") as f:
        json.dump({"n_timesteps": points[-1][0]}, f)
    if finished:
        with open(os.path.join(out, "summary.json"), "w") as f:
            json.dump({"timesteps": points[-1][0], "wall_clock_s": 99.0, "stopped_early": False}, f)


def test_recipe_choice_reads_the_val_curves_only(tmp_path, monkeypatch):
    recipes = _script("sb3_recipes")
    plain, cloned = str(tmp_path / "plain"), str(tmp_path / "cloned")
    monkeypatch.setitem(
        recipes.CANDIDATES,
        "a2c",
        {"a2c.yml": ("as it is", "--timesteps 200", plain), "cloned": ("cloning", "--timesteps 400", cloned)},
    )
    monkeypatch.setitem(recipes.IN_ZOO_CONFIG, "a2c", "a2c.yml")  # what the yml file holds, here
    _fake_run(plain, [(0, 0.0, -0.1), (100, 0.2, 0.0)])
    # the cloned run's best point is in the middle of its (unfinished) curve
    _fake_run(cloned, [(0, 0.7, 0.15), (100, 0.99, 0.34), (200, 0.95, 0.30)], finished=False)
    results = tmp_path / "results"
    results.mkdir()
    # an earlier report chose the yml's recipe and tested it: that result stays, under its name
    test = dict(command="sb3-crowd eval ...", success_rate=0.5, collision_rate=0.25, nav_time=12.0, reward=0.125)
    (results / "a2c_recipe.json").write_text(json.dumps(dict(chosen="a2c.yml", candidates={}, test=test)))
    assert recipes.main(["--algo", "a2c", "--results", str(results)]) == 0
    report = json.loads((results / "a2c_recipe.json").read_text())
    assert report["algo"] == "a2c" and report["chosen"] == "cloned" and report["test"] is None
    assert report["earlier_tests"] == [dict(test, chosen="a2c.yml")]
    assert "Chosen before (an earlier round of candidates): **a2c.yml**" in (results / "a2c_recipe.md").read_text()
    assert report["candidates"]["cloned"]["best"]["timesteps"] == 100
    md = (results / "a2c_recipe.md").read_text()
    assert md.startswith("# The A2C+SARL recipe") and "sb3_recipes.py --algo a2c" in md
    assert "zoo_configs/a2c.yml still holds **a2c.yml**, not the chosen candidate." in md
    assert "0.990 / 0.010 / 10.50 / 0.340" in md and "stopped at 200 steps" in md
    # a candidate the user names is chosen whatever the curves say
    assert recipes.main(["--algo", "a2c", "--results", str(results), "--chosen", "a2c.yml"]) == 0
    assert "zoo_configs/a2c.yml is this recipe." in (results / "a2c_recipe.md").read_text()


def test_a_candidate_run_again_does_not_keep_the_test_result_of_its_replaced_model(tmp_path, monkeypatch):
    recipes = _script("sb3_recipes")
    out = str(tmp_path / "cloned")
    monkeypatch.setitem(recipes.CANDIDATES, "sac", {"cloned": ("cloning", "--timesteps 400", out)})
    _fake_run(out, [(0, 0.7, 0.15), (100, 0.99, 0.34)])
    model = tmp_path / "cloned" / "model.zip"
    model.write_bytes(b"the model the earlier report tested")
    results = tmp_path / "results"
    results.mkdir()
    test = dict(command="sb3-crowd eval ...", success_rate=0.5, collision_rate=0.25, nav_time=12.0, reward=0.125)
    test["model_sha256"] = recipes.file_sha256(str(model))
    (results / "sac_recipe.json").write_text(json.dumps(dict(chosen="cloned", candidates={}, test=test)))
    # the same model file: its test result stands
    assert recipes.main(["--algo", "sac", "--results", str(results)]) == 0
    report = json.loads((results / "sac_recipe.json").read_text())
    assert report["test"] == test and report["earlier_tests"] == []
    # the candidate ran again into the same directory: the result is the earlier run's
    model.write_bytes(b"a model from a new run of the same candidate")
    assert recipes.main(["--algo", "sac", "--results", str(results)]) == 0
    report = json.loads((results / "sac_recipe.json").read_text())
    assert report["chosen"] == "cloned" and report["test"] is None
    assert report["earlier_tests"] == [dict(test, chosen="cloned", rerun=True)]
    md = (results / "sac_recipe.md").read_text()
    assert "Chosen before (an earlier run of the same candidate, whose model file this run replaced): **cloned**" in md
    assert "Its selected model on the 500 test cases" not in md


def test_recipe_script_names_the_candidates_it_knows(tmp_path, capsys, monkeypatch):
    recipes = _script("sb3_recipes")
    with pytest.raises(SystemExit):
        recipes.main(["--algo", "dqn", "--only", "no such", "--results", str(tmp_path)])
    err = capsys.readouterr().err
    assert "no dqn candidate 'no such'" in err and "'dqn.yml'" in err
    monkeypatch.setitem(recipes.CANDIDATES, "dqn", {"dqn.yml": ("as it is", "", str(tmp_path / "never_run"))})
    assert recipes.main(["--algo", "dqn", "--results", str(tmp_path)]) == 1
    assert "no dqn candidate has a validation point yet" in capsys.readouterr().err
    assert not (tmp_path / "dqn_recipe.md").exists()


def _point(i, success, reward):
    # a validation every 1000 env steps, each 10 s of wall-clock; 100 CPU s of training between them
    return dict(
        timesteps=1000 * i,
        success_rate=success,
        collision_rate=1.0 - success,
        timeout_rate=0.0,
        nav_time=10.0,
        discomfort_freq=0.0,
        reward=reward,
        validation_s=10.0,
        cpu_time=110.0 * (i + 1),
        wall_clock=110.0 * (i + 1),
        snapshot=f"step_{1000 * i}.zip",
    )


def test_cheaper_validation_replays_the_run_with_only_its_own_validations_counted():
    study = _script("selection_study")
    history = [_point(i, s, 0.3) for i, s in enumerate([0.5, 0.9, 0.95, 0.97, 0.99])]
    asked = []

    def revalidate(point, cases):
        asked.append((point["snapshot"], cases))
        return dict(point, success_rate=1.0 - point["timesteps"] / 1e4)  # the subset ranks them the other way

    # every second validation: 0, 2000, 4000 (the last always); two validations' seconds saved by the end
    seen = study.cheaper_history(history, 2, 500, 500, revalidate, cpu_share=1.0)
    assert [p["timesteps"] for p in seen] == [0, 2000, 4000]
    assert [p["cpu_time"] for p in seen] == [110.0, 320.0, 530.0]
    assert not asked  # the run's own cases: its own val metrics
    # half the cases: every point re-measured on them, each validation at half its cost
    seen = study.cheaper_history(history, 1, 250, 500, revalidate, cpu_share=0.5)
    assert asked == [(p["snapshot"], 250) for p in history]
    assert [p["cpu_time"] for p in seen] == [107.5 * (i + 1) for i in range(5)]  # 5 CPU s each, half counted
    assert [p["success_rate"] for p in seen] == [1.0, 0.9, 0.8, 0.7, 0.6]
    with pytest.raises(ValueError, match="cases in 1..500"):
        study.cheaper_history(history, 1, 600, 500, revalidate, 1.0)

    # time to quality: the first point whose best model so far meets the line on the judge's split
    line = {"success_rate": (">=", 0.99)}
    dev = {"step_2000.zip": 0.992, "step_3000.zip": 0.98, "step_4000.zip": 0.995}
    judge = lambda p: dict(success_rate=dev.get(p["snapshot"], 0.5))  # noqa: E731
    assert study.first_quality(history, judge, line)["timesteps"] == 2000
    assert study.first_quality(history[:2], judge, line) is None


def test_cheaper_validation_report_counts_a_seed_that_never_reaches_the_line_as_its_whole_run():
    study = _script("selection_study")
    dev = dict(success_rate=0.99, collision_rate=0.01, nav_time=10.2, discomfort_freq=0.02, reward=0.34)
    row = lambda q, misses: dict(  # noqa: E731
        validations=9,
        validation_cpu_s=60.0,
        cpu_time=900.0,
        model_step=120000,
        dev=dev,
        misses=misses,
        time_to_quality=q,
    )
    name = next(iter(study.COST_RULES))
    report = dict(
        setting="visible",
        line={"success_rate": (">=", 0.98)},
        planning_discomfort_factor=8.0,
        dev_split=dict(split="train", first_case=study.DEV_FIRST_CASE, cases=study.DEV_CASES),
        rules={name: study.COST_RULES[name]},
        command="cmd",
        train_command="train",
        note="alone",
        seeds={
            "120": dict(rows={name: row(dict(cpu_time=200.0, step=30000), [])}),
            "121": dict(rows={name: row(None, ["success_rate 0.97 < 0.98"])}),
        },
    )
    text = study.cost_markdown(report)
    # median of 200 and the never-reaching seed's whole run (900), worst 900, one seed never
    assert f"| {name} | 9 | 1 / 2 | 550 | 900 | 1 | 60 | 0.990 | 10.20 | 0.340 |" in text
    assert "| 121 | " + name + " | 120000 |" in text and "| never |" in text
    assert "planning with discomfort factor 8" in text and "Machine: alone" in text


def _metrics(success: float) -> dict:
    """A cached evaluation's metrics with this success rate (the rest at the visible line)."""
    return dict(
        success_rate=success,
        collision_rate=1 - success,
        nav_time=10.0,
        discomfort_freq=0.02,
        reward=0.34,
        timeout_rate=0.0,
        eval_seconds=1.0,
    )


def test_cheaper_validation_study_reads_finished_runs_and_their_cached_evaluations(tmp_path, capsys):
    study = _script("selection_study")
    out = tmp_path / "visible_s120"
    out.mkdir()
    history = [_point(i, s, 0.3) for i, s in enumerate([0.5, 0.9, 0.95, 0.97, 0.99])]
    (out / "summary.json").write_text(json.dumps(dict(history=history, pretrain_s=50.0)))
    (out / "hyperparameters.json").write_text(json.dumps(dict(val_cases=500)))
    evals = {}
    for p in history:
        name = p["snapshot"]
        # on dev, planning with factor 8: only the last two models meet the visible line
        dev = 0.99 if p["timesteps"] >= 3000 else 0.9
        evals[json.dumps([name, "train", study.DEV_FIRST_CASE, study.DEV_CASES, "planning=8.0"])] = _metrics(dev)
        evals[json.dumps([name, "val", 0, 250])] = _metrics(p["success_rate"])
    (out / "evals.json").write_text(json.dumps(evals))
    report = study.validation_cost("visible", [120, 121], str(tmp_path), str(tmp_path / "results"), 8.0, "alone")
    assert "not trained yet" in capsys.readouterr().out  # seed 121
    rows = report["seeds"][120]["rows"]
    today, sparse = rows["every validation, 500 val cases (today)"], rows["every second validation, 500 val cases"]
    assert today["time_to_quality"] == dict(cpu_time=440.0, step=3000)  # at 3000 steps, 4 validations counted
    assert sparse["time_to_quality"] == dict(cpu_time=530.0, step=4000)  # 3000 is not validated; 2 skipped
    assert today["model_step"] == sparse["model_step"] == 4000 and not today["misses"]
    assert today["validation_cpu_s"] == 50.0 and sparse["validation_cpu_s"] == 30.0
    half = rows["every validation, 250 val cases"]
    assert half["time_to_quality"] == dict(cpu_time=420.0, step=3000)  # 4 validations at half their cost
    # the rule fixed before the runs: as many seeds at the line as today's, then the lowest median
    assert study.cost_choice(report) == "every validation, 250 val cases"
    text = (tmp_path / "results" / "validation_cost_visible.md").read_text()
    assert text.startswith("# Cheaper validation") and "**every validation, 250 val cases**" in text


def test_candidate_comparison_reports_each_candidates_time_to_quality(tmp_path):
    """selection_study.py compare: paired candidates, each seed's time to quality on the dev split
    (the first validation whose best model so far meets the line), a seed that never reaches it
    counted as its whole run."""
    study = _script("selection_study")
    # candidate "fast" meets the line on dev from 2000 steps (seed 120) or never (seed 121)
    steps = dict(base=120000, fast=90000)
    for name, first_good in (("base", {120: 3000, 121: 4000}), ("fast", {120: 2000, 121: None})):
        for seed in (120, 121):
            out = tmp_path / name / f"visible_s{seed}"
            out.mkdir(parents=True)
            history = [_point(i, s, 0.3) for i, s in enumerate([0.5, 0.9, 0.95, 0.97, 0.99])]
            (out / "summary.json").write_text(json.dumps(dict(history=history, pretrain_s=50.0)))
            (out / "hyperparameters.json").write_text(json.dumps(dict(val_cases=250, n_timesteps=steps[name])))
            good = first_good[seed]
            evals = {
                json.dumps([p["snapshot"], "train", study.DEV_FIRST_CASE, study.DEV_CASES, "planning=8.0"]): _metrics(
                    0.99 if good is not None and p["timesteps"] >= good else 0.9
                )
                for p in history
            }
            (out / "evals.json").write_text(json.dumps(evals))
    report = study.compare(
        "visible",
        [120, 121],
        [str(tmp_path / "base"), str(tmp_path / "fast")],
        ["base", "fast"],
        str(tmp_path / "results"),
        planning=[8.0, 8.0],
        full_run=["base", "fast"],
        report_name="candidates",
    )
    fast = report["candidates"]["fast"]
    assert fast[120]["time_to_quality"] == dict(cpu_time=330.0, step=2000)
    assert fast[121]["time_to_quality"] is None
    assert report["candidates"]["base"][121]["time_to_quality"] == dict(cpu_time=550.0, step=4000)
    text = (tmp_path / "results" / "candidates.md").read_text()
    # base: median of 440 and 550; fast: 330 and its never-reaching seed's whole run (550), one never
    rows = {
        line.split(" | ")[0]: line
        for line in text.splitlines()
        if line.startswith(("| base | 2 / 2", "| fast | 1 / 2"))
    }
    assert rows["| base"].endswith("| 495 | 550 | 0 |") and rows["| fast"].endswith("| 440 | 550 | 1 |")
    assert "| fast | 121 | 4000 | 4000 |" in text and text.count("< 0.98 | never |") == 1
    assert '- fast: {"n_timesteps": 90000}' in text


def test_a_discomfort_weight_keeps_the_calmer_model_at_the_line():
    """selection_study.py's line-first choice with --discomfort-weight: among the val points at the
    visible line, success + reward - weight x discomfort; without it, the score alone."""
    from sb3_crowd.paper import SARL_LINE

    study = _script("selection_study")
    point = dict(success_rate=0.996, collision_rate=0.004, timeout_rate=0.0, nav_time=9.6)
    fast = dict(point, timesteps=1, discomfort_freq=0.036, reward=0.366)
    calm = dict(point, timesteps=2, discomfort_freq=0.016, reward=0.356)
    rude = dict(point, timesteps=3, discomfort_freq=0.06, reward=0.380)  # over the line's 0.04
    line = SARL_LINE["visible"]
    assert study.line_first_choice([fast, calm, rude], line)["timesteps"] == 1
    assert study.line_first_choice([fast, calm, rude], line, 2.0)["timesteps"] == 2
    assert study.line_first_choice([fast, calm, rude], line, 0.2)["timesteps"] == 1
    assert study.line_first_choice([rude], line, 2.0)["timesteps"] == 3  # none at the line: the best of all
    with pytest.raises(SystemExit):
        study.main(["compare", "--roots", "a", "--names", "a", "--discomfort-weight", "2"])  # not line-first


def test_the_crowd_study_reports_each_validation_crowd_of_a_run(tmp_path):
    """benchmarks/beyond_paper.py: a varied run validated on 5 and 20 humans shows both curves,
    and says what step 0 was (a run from a trained model has no imitation)."""
    study = _script("beyond_paper")
    run = tmp_path / "run"
    run.mkdir()
    rates = dict(success_rate=1.0, collision_rate=0.0, timeout_rate=0.0)
    point = dict(timesteps=0, **rates, crowds={"5": rates, "20": dict(rates, success_rate=0.9, collision_rate=0.1)})
    (run / "validation.jsonl").write_text(json.dumps(point) + "\n")
    (run / "hyperparameters.json").write_text(json.dumps(dict(init_from=dict(model="sarl-visible"))))
    lines = study.val_curve(str(run / "model.zip"))
    assert "at 5, 20 humans" in lines[0] and "step 0 is the trained model it starts from" in lines[0]
    assert "0: 1.000 / 0.000 / 0.000, 0.900 / 0.100 / 0.000." in lines[0]
    (run / "hyperparameters.json").write_text("{}")
    (run / "validation.jsonl").write_text(json.dumps(dict(timesteps=0, **rates)) + "\n")
    lines = study.val_curve(str(run / "model.zip"))
    assert "the five-human val cases; step 0 is the imitation-only model): 0: 1.000 / 0.000 / 0.000." in lines[0]


def test_the_beyond_paper_reports_say_where_a_copied_run_came_from(tmp_path):
    """benchmarks/beyond_paper.py: a run put into the study's folder by hand says how in its
    ``provenance.txt``, and the report says it; a run the script trained says nothing more."""
    study = _script("beyond_paper")
    model = tmp_path / "run" / "model.zip"
    model.parent.mkdir()
    assert study.provenance(str(model)) == ""
    (model.parent / "provenance.txt").write_text("It ran as `--out runs/elsewhere` and was copied here.\n")
    assert study.provenance(str(model)) == "It ran as `--out runs/elsewhere` and was copied here. "
