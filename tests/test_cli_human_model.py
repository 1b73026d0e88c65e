"""``--human-model`` on the command line: train on, evaluate on and draw another human model."""

import json

import pytest

from sb3_crowd.cli import main


def _eval(tmp_path, *extra):
    out = tmp_path / f"row{len(list(tmp_path.iterdir()))}.json"
    code = main(["eval", "--model", "orca", "--episodes", "6", "--no-progress", "--json", str(out), *extra])
    assert code == 0
    return json.loads(out.read_text())


def test_eval_runs_the_human_model_asked_for(tmp_path):
    orca = _eval(tmp_path)
    assert _eval(tmp_path, "--human-model", "orca") == orca  # the env's default, spelled out
    social = _eval(tmp_path, "--human-model", "social_force")
    assert social["reward"] != orca["reward"]  # other humans, other episodes


def test_unknown_human_model_is_one_line(capsys):
    assert main(["eval", "--model", "orca", "--human-model", "sfm", "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("sb3-crowd eval: error: --human-model: unknown human model 'sfm' (available: orca, ")
    assert "social_force" in err and "\n" not in err


@pytest.mark.parametrize("command", ["render", "report", "train"])
def test_every_command_with_humans_refuses_an_unknown_one(command, tmp_path, capsys):
    argv = {
        "render": ["render", "--model", "orca", "--out", str(tmp_path / "x.png")],
        "report": ["report", "--model", "orca", "--out", str(tmp_path / "r")],
        "train": ["train", "--out", str(tmp_path / "run")],
    }[command]
    assert main([*argv, "--human-model", "nobody"]) == 2
    assert "--human-model: unknown human model 'nobody'" in capsys.readouterr().err


def test_train_records_the_human_model(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["train", "--out", str(out), "--human-model", "social_force", "--timesteps", "32", "--n-envs", "16"]
    argv += ["--hyperparams", "il_episodes=4", "il_epochs=1", "--val-cases", "4", "--no-progress", "--threads", "1"]
    assert main(argv) == 0
    settings = json.loads((out / "hyperparameters.json").read_text())
    assert settings["env_kwargs"] == {"human_model": "social_force"}
    printed = capsys.readouterr().out
    assert "on the val split" in printed and "paper's SARL" not in printed  # no paper line off the paper's world
