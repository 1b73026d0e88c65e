"""The shipped SARL models reproduce the paper's rows on the 500 reference test cases."""

import pytest

from sb3_crowd.evaluation import RESULT_KEYS, evaluate
from sb3_crowd.models import SHIPPED_VARIANTS, load_model, parse_shipped_name, resolve_model_path, shipped_models

# Targets ("at least the paper, on every column").
TARGETS = {
    "sarl-invisible": (
        "CrowdNav/CircleCrossing-v0",
        dict(success_rate=(">=", 0.99), collision_rate=("<=", 0.01), nav_time=("<=", 10.55), reward=(">=", 0.338)),
    ),
    "sarl-visible": (
        "CrowdNav/CircleCrossingVisible-v0",
        dict(success_rate=(">=", 0.98), nav_time=("<=", 10.8), discomfort_freq=("<=", 0.04), reward=(">=", 0.325)),
    ),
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
    # the paper's columns and the episode count, then the trajectory metrics and the intervals
    assert set(RESULT_KEYS) | {"episodes"} <= set(row)
    assert all(f"{k}_ci" in row for k in RESULT_KEYS if row[k] is not None)
    assert row["episodes"] == 10


# -- every shipped model: named {method}-{setting}, with its training metadata ---------------------
@pytest.mark.parametrize("name", shipped_models())
def test_every_shipped_model_has_metadata_and_the_method_s_policy(name):
    import json

    from sb3_crowd.methods import methods
    from sb3_crowd.models import PRETRAINED_DIR
    from sb3_crowd.reproduce import LEARNED, SETTINGS

    POLICIES = {name: m.policy.__name__ for name, m in methods().items()}
    from sb3_crowd.vec_env import make_crowd_vec_env

    method, setting, variant = parse_shipped_name(name)
    assert method in LEARNED and setting in SETTINGS, name
    meta = json.loads((PRETRAINED_DIR / f"{name}.json").read_text())
    assert (meta["method"], meta["setting"], meta["env"]) == (method, setting, SETTINGS[setting])
    assert meta["wall_clock_s"] > 0 and meta["timesteps"] > 0
    model = load_model(name)
    assert type(model.policy).__name__ == POLICIES[method], (name, type(model.policy).__name__)
    assert model.crowd_config.robot_visible == (setting == "visible")
    # a variant says what it was trained on, and was: its config holds the variant's env kwargs
    assert meta.get("variant") == variant
    if variant is not None:
        assert meta["env_kwargs"] == SHIPPED_VARIANTS[variant]
        for key, value in SHIPPED_VARIANTS[variant].items():
            assert getattr(model.crowd_config, key) == value, (name, key)
    obs = make_crowd_vec_env(SETTINGS[setting], n_envs=4, seed=0).reset()  # the paper's five humans
    actions, _ = model.predict(obs, deterministic=True)
    assert actions.shape == (4,) and ((0 <= actions) & (actions < 81)).all()


@pytest.mark.slow
def test_results_json_is_what_the_shipped_models_give():
    """``results/results.json`` (from ``sb3-crowd reproduce --use-shipped``) is reproducible."""
    import json
    from pathlib import Path

    from sb3_crowd.reproduce import evaluate_method

    table = json.loads((Path(__file__).resolve().parents[1] / "results" / "results.json").read_text())
    for setting, rows in table.items():
        for method, row in rows.items():
            name = f"{method}-{setting}"
            path = None if method == "orca" else str(resolve_model_path(name))
            ours = evaluate_method(setting, method, path, 500, progress=False)
            for key, value in row.items():
                assert ours[key] == pytest.approx(value, abs=1e-9), (name, key)


# -- a crowd of zero: every shipped model reaches its goal alone -------------------------------------
def _empty_world_success(name: str, episodes: int) -> float:
    from sb3_crowd.reproduce import SETTINGS

    setting = parse_shipped_name(name)[1]
    return evaluate(load_model(name), SETTINGS[setting], episodes, progress=False, human_num=0)["success_rate"]


@pytest.mark.parametrize("name", shipped_models())
def test_every_shipped_model_reaches_its_goal_in_an_empty_world(name):
    """The first 20 test cases without humans (all 500: the slow test below)."""
    assert _empty_world_success(name, 20) >= 0.99


@pytest.mark.slow
@pytest.mark.parametrize("name", shipped_models())
def test_every_shipped_model_reaches_its_goal_in_an_empty_world_on_all_500_cases(name):
    assert _empty_world_success(name, 500) >= 0.99
