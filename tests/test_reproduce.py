"""`sb3-crowd reproduce`: every method on the same cases, tables, JSON, CSV and plots."""

import csv
import json
import shutil

import numpy as np
import pytest

from sb3_crowd import reproduce as rp
from sb3_crowd.paper import TABLE_INVISIBLE

TINY = dict(n_timesteps=64, n_envs=4, il_episodes=4, il_epochs=1, batch_size=16, learning_starts=0)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """All four learned methods, tiny, trained through ``reproduce(source="train")``."""
    root = tmp_path_factory.mktemp("reproduce")
    results = rp.reproduce(
        "invisible",
        episodes=2,
        source="train",
        out=str(root / "out"),
        runs_dir=str(root / "runs"),
        seeds=[0],
        variants=["linear", "humans10"],
        overrides=TINY,
        train_kwargs=dict(val_cases=2, val_freq=32),
        progress=False,
    )
    return root, results


def test_reproduce_trains_every_method_and_writes_the_tables(trained):
    root, results = trained
    out = root / "out"
    data = json.loads((out / "results.json").read_text())
    assert list(data) == ["invisible"]
    assert list(data["invisible"]) == list(rp.METHODS)
    for method, row in data["invisible"].items():
        assert set(row) == set(rp.METRICS), method
        assert (
            0 <= row["success_rate"] <= 1
            and abs(row["success_rate"] + row["collision_rate"] + row["timeout_rate"] - 1) < 1e-9
        )
    table = (out / "table_invisible.md").read_text()
    for name in ("ORCA", "CADRL", "LSTM-RL", "SARL", "LM-SARL"):
        assert f"| {name} |" in table
    # the paper's number is beside ours: ORCA's invisible success 0.43
    assert f"({TABLE_INVISIBLE['orca']['success_rate']:.3f}," in table
    assert "ordering" in table
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["method"] for r in rows] == list(rp.METHODS)
    assert float(rows[0]["paper_success_rate"]) == TABLE_INVISIBLE["orca"]["success_rate"]
    for metric in ("success_rate", "collision_rate", "nav_time", "reward"):
        assert (out / "figures" / f"reproduce_{metric}.png").stat().st_size > 1000
    assert not (out / "figures" / "reproduce_discomfort_freq.png").exists()  # Table I has no discomfort
    for variant in ("linear", "humans10"):
        assert (out / f"table_invisible_{variant}.md").exists()
    variants = json.loads((out / "results_variants.json").read_text())
    assert set(variants["invisible"]) == {"linear", "humans10"}
    # training wall-clock is reported per learned method
    for method in rp.LEARNED:
        assert results["invisible"][method]["seeds"][0]["train_seconds"] > 0


def test_reproduce_runs_are_resumed_not_retrained(trained, monkeypatch):
    root, results = trained

    def fail(*args, **kwargs):
        raise AssertionError("retrained a finished run")

    monkeypatch.setattr("sb3_crowd.training.train", fail)
    again = rp.reproduce(
        "invisible",
        episodes=2,
        source="train",
        out=str(root / "again"),
        runs_dir=str(root / "runs"),
        seeds=[0],
        methods=["sarl"],
        overrides=TINY,
        progress=False,
    )
    assert again["invisible"]["sarl"]["mean"] == results["invisible"]["sarl"]["mean"]  # same model, same cases


def test_cadrl_trains_with_one_human_and_validates_with_five(trained):
    root, _ = trained
    hp = json.loads((root / "runs" / "invisible_cadrl_s0" / "hyperparameters.json").read_text())
    assert hp["env_kwargs"] == {"human_num": 1, "max_humans": 5}
    from sb3_crowd.models import load_model

    model = load_model(root / "runs" / "invisible_cadrl_s0" / "model.zip")
    assert model.observation_space["humans"].shape[0] == 5  # tested with five by maximin


def test_use_shipped_reads_the_package_models(trained, tmp_path, monkeypatch):
    root, results = trained
    shipped = tmp_path / "pretrained"
    shipped.mkdir()
    for method in rp.LEARNED:
        shutil.copy(root / "runs" / f"invisible_{method}_s0" / "model.zip", shipped / f"{method}-invisible.zip")
    (shipped / "sarl-invisible.json").write_text(json.dumps({"seed": 0, "wall_clock_s": 12.5}))
    monkeypatch.setattr("sb3_crowd.models.PRETRAINED_DIR", shipped)
    from sb3_crowd.cli import main

    out = tmp_path / "out"
    assert (
        main(
            [
                "reproduce",
                "--setting",
                "invisible",
                "--use-shipped",
                "--episodes",
                "2",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    data = json.loads((out / "results.json").read_text())
    for method in rp.METHODS:
        assert data["invisible"][method] == results["invisible"][method]["mean"], method
    assert "12" in (out / "table_invisible.md").read_text().split("| SARL |")[1].splitlines()[0]
    (shipped / "cadrl-invisible.zip").unlink()
    with pytest.raises(FileNotFoundError, match="cadrl-invisible.zip"):
        rp.reproduce("invisible", episodes=2, out=str(tmp_path / "x"), progress=False)


def test_bad_arguments_are_rejected(tmp_path):
    with pytest.raises(ValueError, match="unknown setting"):
        rp.reproduce("both-ways", out=str(tmp_path))
    with pytest.raises(ValueError, match="unknown method"):
        rp.reproduce("invisible", methods=["dqn"], out=str(tmp_path))
    with pytest.raises(ValueError, match="unknown variant"):
        rp.reproduce("invisible", variants=["humans99"], out=str(tmp_path))
    with pytest.raises(ValueError, match="source"):
        rp.reproduce("invisible", source="download", out=str(tmp_path))


def test_tolerance_and_ordering_verdicts():
    paper = TABLE_INVISIBLE["sarl"]
    good = dict(paper, success_rate=paper["success_rate"] - 0.03, nav_time=paper["nav_time"] + 0.5)
    assert all(rp.within_tolerance(good, paper).values())
    bad = dict(paper, reward=paper["reward"] - 0.03, collision_rate=0.04)
    ok = rp.within_tolerance(bad, paper)
    assert not ok["reward"] and not ok["collision_rate"] and ok["success_rate"]
    assert not rp.within_tolerance(dict(paper, nav_time=None), paper)["nav_time"]

    def entry(reward):
        return {"mean": {"reward": reward}}

    holds = {"cadrl": entry(0.2), "lstm_rl": entry(0.28), "sarl": entry(0.34), "lm_sarl": entry(0.33)}
    assert "**holds**" in rp._ordering(holds)
    holds["lstm_rl"] = entry(0.35)
    assert "**does not hold**" in rp._ordering(holds)


def test_mean_and_spread_over_seeds():
    rows = [
        dict(success_rate=1.0, collision_rate=0.0, timeout_rate=0.0, nav_time=10.0, discomfort_freq=0.0, reward=0.3),
        dict(success_rate=0.0, collision_rate=1.0, timeout_rate=0.0, nav_time=None, discomfort_freq=0.0, reward=0.1),
    ]
    mean = rp.mean_row(rows)
    assert mean["success_rate"] == 0.5 and mean["nav_time"] == 10.0 and np.isclose(mean["reward"], 0.2)
    assert np.isclose(rp.spread(rows, "reward"), 0.1)
    assert rp.spread(rows[:1], "reward") is None


def test_value_policies_accept_other_crowd_sizes():
    """A model trained on 5 humans predicts on 10 (SB3's shape check would refuse)."""
    import gymnasium as gym

    from sb3_crowd.dvl import DVL

    env = gym.make("CrowdNav/CircleCrossing-v0")
    model = DVL("SARLPolicy", env, il_episodes=0, learning_starts=0, seed=0)
    big = gym.make("CrowdNav/CircleCrossing-v0", human_num=10)
    obs, _ = big.reset(seed=1)
    action, _ = model.predict(obs, deterministic=True)
    assert big.action_space.contains(int(action))
    batch = {k: np.stack([v, v]) for k, v in obs.items()}
    actions, _ = model.predict(batch, deterministic=True)
    assert actions.shape == (2,) and actions[0] == actions[1] == action


def test_ship_copies_a_run_with_its_metadata(trained, tmp_path):
    root, _ = trained
    target = rp.ship(str(root / "runs" / "invisible_sarl_s0"), "sarl", "invisible", dest=str(tmp_path))
    meta = json.loads((tmp_path / "sarl-invisible.json").read_text())
    assert meta["seed"] == 0 and meta["wall_clock_s"] > 0 and meta["timesteps"] == 64
    from sb3_crowd.models import load_model

    lines = (root / "runs" / "invisible_sarl_s0" / "validation.jsonl").read_text().splitlines()
    selected = [p["timesteps"] for p in map(json.loads, lines) if p.get("best")][-1]
    assert load_model(target).num_timesteps == selected  # the run's selected model, not its last
    with pytest.raises(ValueError, match="cannot ship"):
        rp.ship(str(root / "runs" / "invisible_sarl_s0"), "orca", "invisible", dest=str(tmp_path))
    from sb3_crowd.cli import main

    assert main(["reproduce", "--use-shipped", "--ship", "--out", str(tmp_path / "o")]) == 2  # needs --train


def _fake_run(path, seed, success, reward):
    path.mkdir(parents=True)
    selected = dict(success_rate=success, collision_rate=1 - success, timeout_rate=0.0, nav_time=10.0, reward=reward)
    (path / "summary.json").write_text(json.dumps(dict(seed=seed, selected=selected)))
    return str(path)


def test_val_choice_ships_the_seed_best_on_val(tmp_path):
    a = _fake_run(tmp_path / "s0", 0, 0.990, 0.340)
    b = _fake_run(tmp_path / "s1", 1, 0.996, 0.335)  # 2 x 0.996 + 0.335 > 2 x 0.990 + 0.340
    c = _fake_run(tmp_path / "s2", 2, 0.996, 0.335)  # ties with s1: the first given wins
    run, points = rp.val_choice([a, b, c])
    assert run == b
    assert [p["seed"] for p in points] == [0, 1, 2] and points[1]["score"] > points[0]["score"]
    assert rp.val_choice([c, b])[0] == c
    with pytest.raises(FileNotFoundError, match="has not finished"):
        rp.val_choice([a, str(tmp_path / "missing")])
    with pytest.raises(ValueError, match="no runs"):
        rp.val_choice([])


def test_ship_follows_the_recipe_selection_rule(tmp_path, monkeypatch):
    """A line_first recipe ships the best seed on val among those at the paper's line there, as each
    of its runs kept its best validation at the line; a score recipe the best score."""
    shipped = tmp_path / "pretrained"
    shipped.mkdir()
    monkeypatch.setattr("sb3_crowd.models.PRETRAINED_DIR", shipped)
    runs = tmp_path / "runs"
    fast = dict(success_rate=1.0, collision_rate=0.0, timeout_rate=0.0, nav_time=9.5, discomfort_freq=0.05, reward=0.37)
    calm = dict(fast, nav_time=10.2, discomfort_freq=0.01, reward=0.34)  # lower score, at the visible line
    for seed in (0, 1):
        path = runs / f"visible_sarl_s{seed}"
        path.mkdir(parents=True)
        (path / "summary.json").write_text(json.dumps(dict(seed=seed, selected=[fast, calm][seed])))
        (path / "model.zip").write_bytes(b"model")

    def ships(selection, first=fast):
        rows = {str(seed): dict(val=[first, calm][seed], recipe=dict(selection=selection)) for seed in (0, 1)}
        out = tmp_path / f"{selection}_{first['discomfort_freq']}"
        out.mkdir()
        (out / rp.SEED_ROWS).write_text(json.dumps(dict(visible=dict(sarl=rows))))
        rp.ship_best(str(out), "visible", "sarl", [0, 1], str(runs))
        return json.loads((shipped / "sarl-visible.json").read_text())

    assert ships("score")["seed"] == 0
    meta = ships("line_first")
    assert meta["seed"] == 1 and "paper's target" in meta["chosen_on"]
    assert [p["seed"] for p in meta["candidates"]] == [0, 1]
    at_line = dict(fast, discomfort_freq=0.035)  # the fast seed at the line too
    assert ships("line_first", at_line)["seed"] == 0
    meta = ships("line_first_comfort", at_line)
    assert meta["seed"] == 1 and "2 x discomfort" in meta["chosen_on"]


def test_ship_keeps_the_recipe_and_the_val_candidates(trained, tmp_path):
    root, _ = trained
    run, points = rp.val_choice([str(root / "runs" / "invisible_sarl_s0")])
    rp.ship(run, "sarl", "invisible", dest=str(tmp_path), candidates=points)
    meta = json.loads((tmp_path / "sarl-invisible.json").read_text())
    assert meta["recipe"]["n_timesteps"] == 64 and meta["recipe"]["seed"] == 0
    assert meta["candidates"][0]["seed"] == 0 and "val" in meta["chosen_on"]


def test_cli_ship_chooses_among_the_seeds_on_val(trained, tmp_path, monkeypatch):
    root, _ = trained
    monkeypatch.setattr("sb3_crowd.models.PRETRAINED_DIR", tmp_path)
    from sb3_crowd.cli import main

    argv = ["reproduce", "--setting", "invisible", "--train", "--seeds", "0", "--runs", str(root / "runs")]
    argv += ["--out", str(tmp_path / "o"), "--episodes", "2", "--methods", "sarl", "--ship", "--no-progress"]
    assert main(argv) == 0
    meta = json.loads((tmp_path / "sarl-invisible.json").read_text())
    assert [p["seed"] for p in meta["candidates"]] == [0] and (tmp_path / "sarl-invisible.zip").is_file()


def _study(tmp_path, seeds, **kwargs):
    return rp.reproduce(
        "invisible",
        episodes=2,
        source="train",
        out=str(tmp_path / "out"),
        runs_dir=str(tmp_path / "runs"),
        seeds=seeds,
        methods=["sarl"],
        overrides=kwargs.pop("overrides", TINY),
        train_kwargs=dict(val_cases=2, val_freq=32),
        progress=False,
        **kwargs,
    )


def test_a_study_outlives_its_run_directories(tmp_path, monkeypatch):
    """Each seed's row is recorded as soon as it is evaluated; a later call keeps the rows of gone
    runs (same recipe) instead of training them again, and retrains when the recipe changed."""
    from sb3_crowd import training

    calls = []
    original = training.train

    def second_seed_killed(*args, **kwargs):
        calls.append(kwargs["seed"])
        if kwargs["seed"] == 1:
            raise KeyboardInterrupt  # the session ends while seed 1 trains
        return original(*args, **kwargs)

    monkeypatch.setattr(training, "train", second_seed_killed)
    with pytest.raises(KeyboardInterrupt):
        _study(tmp_path, [0, 1])
    rows = rp.recorded_rows(str(tmp_path / "out"))["invisible"]["sarl"]
    assert list(rows) == ["0"] and rows["0"]["recipe"]["patience"] == 4  # the default run's stopping
    assert rows["0"]["val"]["success_rate"] is not None and rows["0"]["timesteps"] == 64
    monkeypatch.setattr(training, "train", original)
    first = _study(tmp_path, [0, 1])
    shutil.rmtree(tmp_path / "runs")  # the next session has no run directories

    def fail(*args, **kwargs):
        raise AssertionError("retrained a recorded seed")

    monkeypatch.setattr(training, "train", fail)
    again = _study(tmp_path, [0, 1])
    assert again["invisible"]["sarl"]["mean"] == first["invisible"]["sarl"]["mean"]
    assert [r["kept"] for r in again["invisible"]["sarl"]["seeds"]] == [True, True]
    assert "| SARL |" in (tmp_path / "out" / "table_invisible.md").read_text()
    with pytest.raises(AssertionError, match="retrained"):  # another recipe: the rows do not count
        _study(tmp_path, [0], overrides=dict(TINY, il_epochs=2))


def test_ship_follows_the_best_recorded_seed_on_val(tmp_path, monkeypatch):
    shipped = tmp_path / "pretrained"
    shipped.mkdir()
    monkeypatch.setattr("sb3_crowd.models.PRETRAINED_DIR", shipped)
    _study(tmp_path, [0, 1], ship=True)
    rows = rp.recorded_rows(str(tmp_path / "out"))["invisible"]["sarl"]
    meta = json.loads((shipped / "sarl-invisible.json").read_text())
    from sb3_crowd.callbacks import selection_score

    best = max([0, 1], key=lambda seed: (selection_score(rows[str(seed)]["val"]), -seed))
    assert meta["seed"] == best and [p["seed"] for p in meta["candidates"]] == [0, 1]
    shutil.rmtree(tmp_path / "runs")  # gone, but the best is the shipped model: only candidates change
    assert rp.ship_best(str(tmp_path / "out"), "invisible", "sarl", [0, 1], str(tmp_path / "runs")) is None
    meta["seed"] = 1 - best  # the shipped model is not the best seed's, whose run is gone
    (shipped / "sarl-invisible.json").write_text(json.dumps(meta))
    with pytest.raises(FileNotFoundError, match="is gone"):
        rp.ship_best(str(tmp_path / "out"), "invisible", "sarl", [0, 1], str(tmp_path / "runs"))
    with pytest.raises(ValueError, match="no recorded"):
        rp.ship_best(str(tmp_path / "out"), "invisible", "lstm_rl", [0], str(tmp_path / "runs"))
    with pytest.raises(ValueError, match="ship needs"):
        rp.reproduce("invisible", source="shipped", ship=True, out=str(tmp_path / "o"))
