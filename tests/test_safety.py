"""Safe by default: shipped names, restricted loading of every model file, a model checked against
the env, and the value policies in a world without humans.

results/robustness.md ("Safe by default") lists every case tried here and its outcome.
"""

from __future__ import annotations

import base64
import json
import os
import pickle
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch as th

from sb3_crowd.models import PRETRAINED_DIR

ENV = "CrowdNav/CircleCrossing-v0"


class _Payload:
    """Unpickling this runs a shell command (what a malicious model file can do)."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _evil_copy(good: Path, dest: Path, marker: Path, key: str = "lr_schedule") -> Path:
    """``good`` with its ``key`` entry replaced by a payload that touches ``marker``."""
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(dest, "w") as out:
        for item in src.infolist():
            content = src.read(item.filename)
            if item.filename == "data":
                data = json.loads(content)
                data[key][":serialized:"] = base64.b64encode(pickle.dumps(_Payload(marker))).decode()
                content = json.dumps(data).encode()
            out.writestr(item, content)
    return dest


def _serialized_keys(path) -> set:
    with zipfile.ZipFile(path) as zf:
        data = json.loads(zf.read("data"))
    return {k for k, v in data.items() if isinstance(v, dict) and ":serialized:" in v}


def _no_unpickling(monkeypatch):
    import cloudpickle
    from stable_baselines3.common import save_util

    def refuse(*args, **kwargs):
        raise AssertionError("a pickled entry was unpickled")

    monkeypatch.setattr(cloudpickle, "loads", refuse)
    monkeypatch.setattr(save_util.cloudpickle, "loads", refuse)
    monkeypatch.setattr(pickle, "loads", refuse)


def _tiny_model(**env_kwargs):
    from sb3_crowd import DVL
    from sb3_crowd.vec_env import make_crowd_vec_env

    return DVL("SARLPolicy", make_crowd_vec_env(ENV, n_envs=1, **env_kwargs), il_episodes=0, seed=0, device="cpu")


# -- 1. a shipped name means a shipped file ---------------------------------------------------------
def test_a_file_in_the_working_directory_cannot_take_a_shipped_name(tmp_path, monkeypatch, capsys):
    from sb3_crowd.cli import main
    from sb3_crowd.models import load_model, resolve_model_path

    marker = tmp_path / "PWNED"
    shipped = PRETRAINED_DIR / "sarl-invisible.zip"
    _evil_copy(shipped, tmp_path / "sarl-invisible.zip", marker)
    shutil.copy(tmp_path / "sarl-invisible.zip", tmp_path / "sarl-invisible")
    monkeypatch.chdir(tmp_path)
    assert resolve_model_path("sarl-invisible") == shipped
    model = load_model("sarl-invisible", device="cpu")
    assert model.num_timesteps > 0
    assert main(["eval", "--model", "sarl-invisible", "--episodes", "2", "--no-progress"]) == 0
    assert not marker.exists()
    # a path is a path: the working directory's file, refused because it would run code
    assert resolve_model_path("./sarl-invisible.zip") == Path("./sarl-invisible.zip")
    assert resolve_model_path("sarl-invisible.zip") == Path("sarl-invisible.zip")
    capsys.readouterr()
    assert main(["eval", "--model", "./sarl-invisible.zip", "--episodes", "2", "--no-progress"]) == 2
    assert "cannot be loaded safely" in capsys.readouterr().err
    assert not marker.exists()


def test_bare_names_are_only_shipped_names_and_paths_are_never_rewritten(tmp_path, monkeypatch):
    from sb3_crowd.models import is_path, resolve_model_path

    monkeypatch.chdir(tmp_path)
    (tmp_path / "mine.zip").write_bytes(b"x")
    with pytest.raises(
        FileNotFoundError,
        match=r"no model file 'mine': a bare name only means a shipped model.* a model file is given by its path",
    ):
        resolve_model_path("mine")
    assert resolve_model_path("./mine") == Path("./mine.zip")  # SB3's save appends .zip
    (tmp_path / "rs").mkdir()
    (tmp_path / "rs" / "model.zip").write_bytes(b"x")
    with pytest.raises(FileNotFoundError, match=r"no model file 'rs/model.v2'"):
        resolve_model_path("rs/model.v2")  # not rs/model.zip
    assert is_path("a/b") and is_path("b.zip") and is_path(Path("b")) and not is_path("sarl-invisible")


def test_model_help_says_what_a_path_is(capsys):
    from sb3_crowd.cli import build_parser

    for command in ("eval", "render"):
        with pytest.raises(SystemExit):
            build_parser().parse_args([command, "--help"])
        text = " ".join(capsys.readouterr().out.split())
        assert "a path (it contains a separator or ends in .zip" in text
        assert "never a file in the working directory" in text
        assert "--trust-model-file" in text


# -- 2. no code runs from a model file unless asked -------------------------------------------------
@pytest.fixture(scope="module")
def good_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("safety") / "good.zip"
    _tiny_model().save(path)
    return path


def test_any_model_file_is_loaded_without_unpickling_by_default(good_file, tmp_path, capsys):
    from sb3_crowd.cli import main
    from sb3_crowd.models import load_model

    marker = tmp_path / "PWNED"
    evil = _evil_copy(good_file, tmp_path / "downloaded.zip", marker)
    with pytest.raises(ValueError) as exc:
        load_model(evil)
    message = str(exc.value)
    assert message.startswith(f"{evil}: pickled entry 'lr_schedule' cannot be loaded safely")
    assert "refers to posix.system, which is not on the safe list" in message  # why
    assert "unpickling it could run code" in message
    assert "--trust-model-file" in message and "trusted=True" in message  # how to opt in
    assert main(["eval", "--model", str(evil), "--episodes", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot be loaded safely" in err[0]
    assert not marker.exists()
    # the opt-in unpickles, as SB3 does: the file's code runs
    try:
        load_model(evil, trusted=True)
    except ValueError:
        pass
    assert marker.exists()


def test_trust_model_file_opts_in_on_the_command_line(good_file, tmp_path):
    from sb3_crowd.cli import main

    marker = tmp_path / "PWNED"
    evil = _evil_copy(good_file, tmp_path / "downloaded.zip", marker)
    main(["eval", "--model", str(evil), "--episodes", "1", "--no-progress", "--trust-model-file"])
    assert marker.exists()
    marker.unlink()
    out = tmp_path / "r.png"
    assert main(["render", "--model", str(evil), "--out", str(out)]) == 2
    assert not marker.exists()
    main(["render", "--model", str(evil), "--out", str(out), "--trust-model-file"])
    assert marker.exists()


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A 64-step ``sb3-crowd train`` run (default recipe, shrunk) with snapshots."""
    from sb3_crowd.training import train

    out = tmp_path_factory.mktemp("run") / "sarl"
    overrides = dict(n_timesteps=64, n_envs=2, il_episodes=2, il_epochs=1, batch_size=16)
    train("dvl", "sarl", ENV, str(out), overrides=overrides, val_freq=32, val_cases=2, snapshots=True,
          progress_bar=False, verbose=0)  # fmt: skip
    return out


def test_the_project_s_own_files_load_through_the_restricted_loader(run_dir, monkeypatch):
    from sb3_crowd.dvl import DVL
    from sb3_crowd.models import RUNTIME_STATE_KEYS, load_model, safe_custom_objects
    from sb3_crowd.vec_env import make_crowd_vec_env

    files = [run_dir / "model.zip", run_dir / "checkpoint.zip", *sorted((run_dir / "snapshots").glob("*.zip"))]
    assert len(files) >= 4
    obs = make_crowd_vec_env(ENV, n_envs=8, seed=3).reset()
    for path in files:
        reference = DVL.load(path, device="cpu")  # SB3's own loading, unpickling everything
        objects = safe_custom_objects(path)
        assert set(objects) == _serialized_keys(path), path  # every pickled entry rebuilt or dropped
        assert {k for k, v in objects.items() if v is None} <= set(RUNTIME_STATE_KEYS)
        with monkeypatch.context() as m:
            _no_unpickling(m)
            model = load_model(path, device="cpu")
        assert model.policy_kwargs == reference.policy_kwargs and model.num_timesteps == reference.num_timesteps
        assert repr(model.lr_schedule) == repr(reference.lr_schedule)
        assert model.exploration_schedule(0.5) == reference.exploration_schedule(0.5)
        for (k, x), (k2, y) in zip(model.policy.state_dict().items(), reference.policy.state_dict().items()):
            assert k == k2 and th.equal(x, y)
        np.testing.assert_array_equal(
            model.predict(obs, deterministic=True)[0], reference.predict(obs, deterministic=True)[0]
        )


# -- rl-zoo3's enjoy reads a log folder without running it -----------------------------------------
def _log_folder(root: Path, config_text: str, model: Path) -> Path:
    """A log folder laid out as rl-zoo3's train writes it: ``dvl/<env>_1/{<env>.zip, <env>/*.yml}``."""
    from collections import OrderedDict

    import yaml

    env_dir = ENV.replace("/", "-")
    run = root / "dvl" / f"{env_dir}_1"
    (run / env_dir).mkdir(parents=True)
    shutil.copy(model, run / f"{env_dir}.zip")
    (run / env_dir / "config.yml").write_text(config_text)
    args = OrderedDict([("algo", "dvl"), ("env", ENV), ("env_kwargs", None), ("gym_packages", ["crowd_sim"])])
    (run / env_dir / "args.yml").write_text(yaml.dump(args))
    return run / env_dir


def _zoo_config() -> str:
    from collections import OrderedDict

    import yaml

    return yaml.dump(OrderedDict([("batch_size", 16), ("policy", "SARLPolicy"), ("learning_rate", "lin_1e-3")]))


def test_zoo_yaml_loader_reads_what_rl_zoo3_writes_and_refuses_other_tags(tmp_path):
    import yaml

    pytest.importorskip("rl_zoo3")
    from sb3_crowd.zoo import UntrustedLogFolder, _zoo_yaml_loader, check_saved_hyperparams

    loader = _zoo_yaml_loader()
    text = _zoo_config() + "  - - net\n    - !!python/tuple [1, 2]\n"
    assert yaml.load(text, Loader=loader) == yaml.load(text, Loader=yaml.UnsafeLoader)
    marker = tmp_path / "PWNED"
    for evil in (
        f"!!python/object/apply:os.system ['touch {marker}']\n",
        f"batch_size: !!python/object/apply:os.system ['touch {marker}']\n",
        "policy: !!python/name:os.system\n",
    ):
        with pytest.raises(UntrustedLogFolder, match="names Python code"):
            yaml.load(evil, Loader=loader)
    for key, value in (("env_wrapper", "os.system"), ("normalize", "__import__('os')"), ("callback", "x.Y")):
        d = tmp_path / key
        d.mkdir()
        (d / "config.yml").write_text(yaml.safe_dump({key: value}))
        with pytest.raises(UntrustedLogFolder, match=f"config.yml: sets {key}; rl-zoo3 would run code"):
            check_saved_hyperparams(str(d))
    # the callbacks the bridge writes for a recipe's ORCA cloning are this package's own; one
    # other entry beside them is refused
    ours = [
        {"sb3_crowd.model_free.ORCACloning": {"env_id": ENV, "bc_episodes": 4}},
        "sb3_crowd.model_free.CriticWarmUp",
    ]
    for callbacks, refused in ((ours, False), (ours + ["x.Y"], True)):
        d = tmp_path / f"bridge_{refused}"
        d.mkdir()
        (d / "config.yml").write_text(yaml.safe_dump({"callback": callbacks}))
        if refused:
            with pytest.raises(UntrustedLogFolder, match="sets callback"):
                check_saved_hyperparams(str(d))
        else:
            check_saved_hyperparams(str(d))
    assert not marker.exists()


@pytest.mark.parametrize("where", ["config.yml", "args.yml"])
def test_zoo_enjoy_refuses_a_log_folder_that_runs_code(where, good_file, tmp_path, capsys):
    pytest.importorskip("rl_zoo3")
    from sb3_crowd.zoo import run

    marker = tmp_path / "PWNED"
    env_dir = _log_folder(tmp_path / "logs", _zoo_config(), good_file)
    (env_dir / where).write_text(f"!!python/object/apply:os.system ['touch {marker}']\n")
    argv = ["--algo", "dvl", "--env", ENV, "-f", str(tmp_path / "logs"), "-n", "5", "--no-render"]
    assert run("enjoy", argv) == 2
    err = capsys.readouterr().err
    assert f"{where}: YAML tag" in err and "--trust-model-file" in err
    assert not marker.exists()


def test_zoo_enjoy_loads_the_model_safely_and_trust_opts_in(good_file, tmp_path, capsys):
    pytest.importorskip("rl_zoo3")
    from sb3_crowd.zoo import run

    argv = ["--algo", "dvl", "--env", ENV, "-f", str(tmp_path / "logs"), "-n", "5", "--no-render", "--seed", "0"]
    _log_folder(tmp_path / "logs", _zoo_config(), good_file)
    assert run("enjoy", argv) == 0  # a well-formed folder plays
    marker = tmp_path / "PWNED"
    model = tmp_path / "logs" / "dvl" / f"{ENV.replace('/', '-')}_1" / f"{ENV.replace('/', '-')}.zip"
    _evil_copy(good_file, model, marker, key="exploration_schedule")  # enjoy replaces lr_schedule itself
    capsys.readouterr()
    assert run("enjoy", argv) == 2
    assert "pickled entry 'exploration_schedule' cannot be loaded safely" in capsys.readouterr().err
    assert not marker.exists()
    run("enjoy", [*argv, "--trust-model-file"])
    assert marker.exists()


# -- 4. a model against the env ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def coarse_file(tmp_path_factory):
    """An untrained model of Discrete(49) actions (3 speeds x 16 headings) and a 0.5 s time step."""
    path = tmp_path_factory.mktemp("coarse") / "coarse.zip"
    _tiny_model(speed_samples=3, time_step=0.5).save(path)
    return path


def test_eval_refuses_a_model_trained_with_another_action_set_and_time_step(coarse_file, capsys):
    from sb3_crowd.cli import main
    from sb3_crowd.evaluation import evaluate
    from sb3_crowd.models import load_model

    expected = (
        "the model was trained with 49 actions, time_step 0.5 s, speed_samples 3; "
        "the env has 81 actions, time_step 0.25 s, speed_samples 5"
    )
    assert main(["eval", "--model", str(coarse_file), "--episodes", "2", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"sb3-crowd eval: error: {coarse_file}: {expected}")
    assert "(env kwargs time_step=0.5, speed_samples=3)" in err[0]
    with pytest.raises(ValueError, match=expected):
        evaluate(load_model(coarse_file), ENV, 2, progress=False)
    # the env it was trained for
    evaluate(load_model(coarse_file), ENV, 1, progress=False, speed_samples=3, time_step=0.5)


def test_render_refuses_a_mismatched_model_before_drawing(coarse_file, tmp_path, capsys):
    from sb3_crowd.cli import main

    out = tmp_path / "r.png"
    assert main(["render", "--model", str(coarse_file), "--out", str(out)]) == 2
    assert "the model was trained with 49 actions, time_step 0.5 s" in capsys.readouterr().err
    assert main(["render", "--compare", "orca", f"coarse={coarse_file}", "--out", str(out)]) == 2
    assert "the model was trained with 49 actions" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize(
    "env_kwargs, difference",
    [
        ({"kinematics": "unicycle"}, "holonomic kinematics; the env has unicycle kinematics"),
        ({"robot_v_pref": 1.5}, "robot_v_pref 1 m/s; the env has robot_v_pref 1.5 m/s"),
        (
            {"rotation_samples": 8, "speed_samples": 10},
            "speed_samples 5, rotation_samples 16; the env has speed_samples 10",
        ),
        ({"action_type": "velocity"}, "discrete actions; the env has velocity actions"),
    ],
)
def test_the_check_spells_out_each_difference(env_kwargs, difference):
    from sb3_crowd.evaluation import env_config
    from sb3_crowd.models import check_model_env, load_model

    model = load_model("sarl-invisible")
    with pytest.raises(ValueError) as exc:
        check_model_env(model, env_config(ENV, **env_kwargs), name="sarl-invisible")
    text = str(exc.value)
    assert text.startswith("sarl-invisible: the model was trained with ")
    assert difference in text


def test_cross_evaluation_of_other_settings_stays_allowed():
    from sb3_crowd.evaluation import env_config, evaluate
    from sb3_crowd.models import check_model_env, load_model

    model = load_model("sarl-invisible")
    for kwargs in (
        {"robot_visible": True},
        {"human_num": 10},
        {"human_num": 0},
        {"lookahead": "linear"},
        {"discomfort_penalty_factor": 0.0},
        {"collision_check": "exact"},
    ):
        check_model_env(model, env_config(ENV, **kwargs))
    check_model_env(model, env_config("CrowdNav/SquareCrossingVisible-v0"))
    m = evaluate(model, "CrowdNav/CircleCrossingVisible-v0", 2, progress=False, human_num=3)
    assert m["episodes"] == 2


def test_policies_without_a_crowd_config_are_checked_on_their_action_space():
    from types import SimpleNamespace

    from gymnasium import spaces

    from sb3_crowd.baselines import ORCAPolicy
    from sb3_crowd.evaluation import env_config
    from sb3_crowd.models import check_model_env

    check_model_env(ORCAPolicy(), env_config(ENV, action_type="velocity"))
    check_model_env(SimpleNamespace(action_space=spaces.Discrete(81)), env_config(ENV))
    with pytest.raises(ValueError, match="the model was trained with 49 actions; the env has 81 actions"):
        check_model_env(SimpleNamespace(action_space=spaces.Discrete(49)), env_config(ENV))
    with pytest.raises(ValueError, match="takes continuous actions"):
        check_model_env(SimpleNamespace(action_space=spaces.Box(-1, 1, (2,))), env_config(ENV))


# -- 5. a crowd of zero -------------------------------------------------------------------------------
def test_the_value_of_an_empty_crowd_is_the_discounted_success_reward():
    from crowd_sim.config import CrowdNavConfig
    from sb3_crowd.dvl.policies import empty_crowd_value

    # (px, py, vx, vy, radius, gx, gy, v_pref, theta): 8 m from the goal, radius 0.3
    robot = th.tensor([[0.0, -4.0, 0.0, 0.0, 0.3, 0.0, 4.0, 1.0, np.pi / 2]])
    config = CrowdNavConfig()
    th.testing.assert_close(empty_crowd_value(robot, config, 0.9), th.tensor([0.9**7.7]))
    at_goal = robot.clone()
    at_goal[0, 1] = 3.9
    th.testing.assert_close(empty_crowd_value(at_goal, config, 0.9), th.tensor([1.0]))
    # a unicycle facing away must turn first: pi - pi/4 to turn at pi/4 per 0.25 s step = 0.75 s
    away = robot.clone()
    away[0, 8] = -np.pi / 2
    unicycle = CrowdNavConfig(kinematics="unicycle")
    th.testing.assert_close(empty_crowd_value(away, unicycle, 0.9), th.tensor([0.9 ** (7.7 + 0.75)]))
    th.testing.assert_close(empty_crowd_value(robot, unicycle, 0.9), th.tensor([0.9**7.7]))


def test_values_with_humans_are_unchanged_and_without_them_exact():
    from sb3_crowd.dvl.policies import empty_crowd_value
    from sb3_crowd.models import load_model
    from sb3_crowd.vec_env import make_crowd_vec_env

    for name in ("sarl-invisible", "cadrl-invisible", "lstm_rl-invisible"):
        model = load_model(name)
        obs = model.policy.obs_to_tensor(make_crowd_vec_env(ENV, n_envs=6, seed=1).reset())[0]
        obs["humans_mask"][3:] = 0.0  # three observations without humans
        net = model.policy.value_net
        with th.no_grad():
            value = net(obs)
            states = net.extract_features(obs, net.features_extractor)
            raw = net.planning(states).squeeze(-1)
            if raw.ndim == 2:  # CADRL: the maximin over the humans
                raw = raw.masked_fill(obs["humans_mask"] < 0.5, float("inf")).min(dim=1).values
        assert th.equal(value[:3], raw[:3]), name  # bit for bit where humans are present
        th.testing.assert_close(value[3:], empty_crowd_value(obs["robot"][3:], model.crowd_config, model.policy.gamma))


def test_a_unicycle_robot_facing_away_turns_and_reaches_its_goal():
    from crowd_sim.env import CrowdNavEnv

    model = _tiny_model(kinematics="unicycle", human_num=0)  # untrained: alone, V is exact anyway
    env = CrowdNavEnv(config=model.crowd_config)
    env.reset(options={"split": "test", "case": 0})
    env.world.robot_theta[:] = -np.pi / 2  # the goal is straight behind
    obs, *_ = env.step(0)
    for _ in range(100):
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = env.step(int(action))
        if terminated or truncated:
            break
    assert info["event"] == "success"
