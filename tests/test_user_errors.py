"""User errors: every bad argument, setting or file gets one clear error before any work starts.

The cases of results/robustness.md "User errors": a run directory resumed with other settings,
``--val-freq -1``, unwritable or misplaced outputs, out-of-range numbers, case numbers beyond their
split, hyperparameters out of range, silent truncations in the envs, NaN observations, logs
without metrics, and the resume bookkeeping (no validation repeated, the run's wall-clock kept).
Training here is tiny (16 env steps, 2 validation cases).
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

ENV = "CrowdNav/CircleCrossing-v0"
#: A tiny run: 16 env steps in 4 worlds after 2 imitation episodes.
TINY = dict(
    n_timesteps=16, n_envs=4, il_episodes=2, il_epochs=1, batch_size=8, buffer_size=400, target_update_interval=8
)
RUN = dict(seed=0, val_cases=2, threads=1, progress_bar=False, verbose=0)


def _train(out, **kwargs):
    from sb3_crowd.training import train

    return train("dvl", kwargs.pop("policy", "sarl"), kwargs.pop("env", ENV), str(out), **{**RUN, **kwargs})


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A finished tiny run (validated once, at the end: val_freq -1)."""
    out = tmp_path_factory.mktemp("runs") / "tiny"
    _train(out, overrides=dict(TINY), val_freq=-1)
    return out


@pytest.fixture
def run_copy(tiny_run, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(tiny_run, out)
    return out


def _snapshot(out: Path) -> dict:
    return {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}


# -- 3: a run directory resumes only with its own settings -------------------------------------------
@pytest.mark.parametrize(
    "change,named",
    [
        (dict(seed=1), "seed: 0 in the run, 1 asked"),
        (dict(policy="lm_sarl"), "policy: 'SARLPolicy' in the run, 'LMSARLPolicy' asked"),
        (dict(env="CrowdNav/CircleCrossingVisible-v0"), "env: 'CrowdNav/CircleCrossing-v0' in the run"),
        (dict(overrides={**TINY, "gamma": 0.8}), "gamma: 0.9 in the run, 0.8 asked"),
        (dict(overrides={**TINY, "n_envs": 2}), "n_envs: 4 in the run, 2 asked"),
        (dict(overrides={**TINY, "n_timesteps": 8}), "n_timesteps: 16 in the run, 8 asked"),
        (dict(val_cases=3), "val_cases: 2 in the run, 3 asked"),
    ],
    ids=["seed", "policy", "env", "hyperparameter", "n_envs", "fewer-steps", "val-cases"],
)
def test_a_run_is_not_resumed_with_other_settings(run_copy, change, named):
    before = _snapshot(run_copy)
    kwargs = {"overrides": dict(TINY), "val_freq": -1, **change}
    with pytest.raises(ValueError, match="holds a run with other settings") as exc:
        _train(run_copy, **kwargs)
    assert named in str(exc.value) and "--overwrite" in str(exc.value)
    assert _snapshot(run_copy) == before  # nothing rewritten


def test_the_checkpoint_itself_is_compared(run_copy):
    """A hyperparameters.json that claims other settings than its checkpoint (what the old
    resume left behind) does not let a resume through."""
    path = run_copy / "hyperparameters.json"
    hyper = json.loads(path.read_text())
    path.write_text(json.dumps({**hyper, "seed": 1, "gamma": 0.8}))
    with pytest.raises(ValueError, match=r"checkpoint.zip seed: 0 in the run, 1 asked.*checkpoint.zip gamma"):
        _train(run_copy, seed=1, overrides={**TINY, "gamma": 0.8}, val_freq=-1)
    path.unlink()  # no hyperparameters.json: the checkpoint alone decides
    with pytest.raises(ValueError, match="checkpoint.zip seed: 0 in the run, 1 asked"):
        _train(run_copy, seed=1, overrides=dict(TINY), val_freq=-1)


def test_overwrite_starts_afresh_and_deletes_only_the_runs_files(run_copy):
    (run_copy / "notes.txt").write_text("mine")
    summary = _train(run_copy, seed=1, overrides=dict(TINY), val_freq=-1, overwrite=True)
    assert summary["seed"] == 1 and summary["timesteps"] == 16
    assert json.loads((run_copy / "hyperparameters.json").read_text())["seed"] == 1
    from sb3_crowd.training import checkpoint_settings

    assert checkpoint_settings(str(run_copy / "checkpoint.zip"))["seed"] == 1
    assert (run_copy / "notes.txt").read_text() == "mine"
    assert len((run_copy / "validation.jsonl").read_text().splitlines()) == 1  # the old curve is gone


def test_run_files_without_hyperparameters_are_refused(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "validation.jsonl").write_text('{"timesteps": 0}\n')
    with pytest.raises(ValueError, match="no hyperparameters.json"):
        _train(out, overrides=dict(TINY))


def test_cli_refuses_a_changed_run_in_one_line(run_copy, capsys):
    from sb3_crowd.cli import main

    kv = [f"{k}={v}" for k, v in TINY.items()]
    argv = ["train", "--out", str(run_copy), "--val-cases", "2", "--val-freq", "-1", "--no-progress", "--verbose", "0"]
    assert main([*argv, "--seed", "3", "--hyperparams", *kv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "seed: 0 in the run, 3 asked" in err[0]


def test_the_yaml_policy_is_the_default_method(run_copy, tmp_path):
    """policy: LMSARLPolicy in the YAML and no explicit policy: LM-SARL (not the old --policy default
    sarl); the changed-run error proves it without training."""
    import yaml

    from sb3_crowd.cli import build_parser
    from sb3_crowd.hyperparams import entry_method

    config = tmp_path / "lm.yml"
    config.write_text(yaml.safe_dump({ENV: {"policy": "LMSARLPolicy", **TINY}}))
    assert entry_method("dvl", ENV, str(config)) == "lm_sarl"
    assert build_parser().parse_args(["train", "--out", "x"]).policy is None
    with pytest.raises(ValueError, match="policy: 'SARLPolicy' in the run, 'LMSARLPolicy' asked"):
        _train(run_copy, policy=None, config=str(config), val_freq=-1)
    config.write_text(yaml.safe_dump({ENV: {"policy": "NoSuchPolicy", **TINY}}))
    with pytest.raises(ValueError, match="'NoSuchPolicy' is not the policy of a method"):
        _train(run_copy, policy=None, config=str(config))


# -- 6: --val-freq -1 (and 0) means no periodic validation ----------------------------------------
def test_val_freq_off_validates_once_at_the_end(tiny_run):
    history = [json.loads(line) for line in (tiny_run / "validation.jsonl").read_text().splitlines()]
    assert [p["timesteps"] for p in history] == [16]  # -1 validated at every step before
    assert (tiny_run / "model.zip").exists()
    summary = json.loads((tiny_run / "summary.json").read_text())
    assert summary["selected"]["timesteps"] == 16
    assert json.loads((tiny_run / "hyperparameters.json").read_text())["val_freq"] == 0


def test_val_freq_zero_is_off_too(tmp_path):
    from sb3_crowd.callbacks import ValidationCallback

    for freq in (0, -1, None):
        assert ValidationCallback(ENV, eval_freq=freq).eval_freq == 0
    with pytest.raises(ValueError, match="val_freq must be >= 1"):
        _train(tmp_path / "run", overrides=dict(TINY), val_freq=0.5)


# -- 7: bad arguments and outputs, before any work ----------------------------------------------------
@pytest.fixture
def no_work(monkeypatch):
    """Make every command's work fail loudly: a check that comes first is a check before any work."""

    def work(*args, **kwargs):
        raise AssertionError("work started before the arguments were checked")

    import sb3_crowd.evaluation
    import sb3_crowd.reproduce
    import sb3_crowd.training
    import sb3_crowd.visualize

    monkeypatch.setattr(sb3_crowd.evaluation, "evaluate", work)
    monkeypatch.setattr(sb3_crowd.training, "train", work)
    monkeypatch.setattr(sb3_crowd.reproduce, "reproduce", work)
    monkeypatch.setattr(sb3_crowd.visualize, "render_to_file", work)
    monkeypatch.setattr(sb3_crowd.visualize, "plot_training", work)


def _bad_args(tmp: Path) -> dict:
    a_file = tmp / "a_file"
    a_file.write_text("x")
    a_dir = tmp / "a_dir"
    a_dir.mkdir()
    return {
        "json is a directory": (["eval", "--model", "orca", "--json", str(a_dir)], "--json .*is a directory"),
        "json under a file": (["eval", "--model", "orca", "--json", f"{a_file}/x.json"], "is a file, not a directory"),
        "records is a directory": (["eval", "--model", "orca", "--records", str(a_dir)], "--records .*is a directory"),
        "episodes beyond the split": (["eval", "--model", "orca", "--episodes", "1001"], "the test split has 1000"),
        "first case beyond the split": (
            ["eval", "--model", "orca", "--episodes", "5", "--first-case", "998", "--split", "val"],
            "up to 1002, but the val split has 1000",
        ),
        "negative first case": (["eval", "--model", "orca", "--first-case", "-1"], "--first-case must be >= 0"),
        "zero episodes": (["eval", "--model", "orca", "--episodes", "0"], "--episodes must be >= 1"),
        "nan safety space": (["eval", "--model", "orca", "--safety-space", "nan"], "--safety-space must be a finite"),
        "negative humans": (["eval", "--model", "orca", "--human-num", "-1"], "--human-num must be >= 0"),
        "train out is a file": (["train", "--out", str(a_file)], "--out .*is a file, not a directory"),
        "train out under a file": (["train", "--out", f"{a_file}/run"], "is a file, not a directory"),
        "infinite timesteps": (
            ["train", "--out", str(tmp / "r"), "--timesteps", "inf"],
            "--timesteps must be a finite",
        ),
        "fractional timesteps": (["train", "--out", str(tmp / "r"), "--timesteps", "1.5"], "whole number"),
        "negative threads": (["train", "--out", str(tmp / "r"), "--threads", "-2"], "--threads must be >= 1"),
        "zero val cases": (
            ["train", "--out", str(tmp / "r"), "--val-cases", "0"],
            r"--val-cases must be in \[1, 1000\]",
        ),
        "too many val cases": (["train", "--out", str(tmp / "r"), "--val-cases", "1001"], "--val-cases must be in"),
        "negative seed": (["train", "--out", str(tmp / "r"), "--seed", "-1"], "--seed must be >= 0"),
        "zero envs": (["train", "--out", str(tmp / "r"), "--n-envs", "0"], "--n-envs must be >= 1"),
        "nan val freq": (["train", "--out", str(tmp / "r"), "--val-freq", "nan"], "--val-freq must be a finite"),
        "render case beyond the split": (
            ["render", "--model", "orca", "--case", "1000", "--out", str(tmp / "x.png")],
            "--case: unknown case 1000: split 'test' has cases 0..999",
        ),
        "render out is a directory": (["render", "--model", "orca", "--out", str(a_dir)], "is a directory"),
        "render every zero": (["render", "--model", "orca", "--out", str(tmp / "x.png"), "--every", "0"], "> 0"),
        "plot out is a directory": (["plot-training", str(tmp), "--out", str(a_dir)], "is a directory"),
        "reproduce episodes": (["reproduce", "--episodes", "1001"], "the test split has 1000"),
        "reproduce out is a file": (["reproduce", "--out", str(a_file)], "is a file, not a directory"),
        "reproduce negative seed": (["reproduce", "--train", "--seeds", "-1"], "--seeds must be >= 0"),
        "reproduce runs under a file": (["reproduce", "--train", "--runs", f"{a_file}/r"], "is a file"),
    }


CASES = [
    "json is a directory",
    "json under a file",
    "records is a directory",
    "episodes beyond the split",
    "first case beyond the split",
    "negative first case",
    "zero episodes",
    "nan safety space",
    "negative humans",
    "train out is a file",
    "train out under a file",
    "infinite timesteps",
    "fractional timesteps",
    "negative threads",
    "zero val cases",
    "too many val cases",
    "negative seed",
    "zero envs",
    "nan val freq",
    "render case beyond the split",
    "render out is a directory",
    "render every zero",
    "plot out is a directory",
    "reproduce episodes",
    "reproduce out is a file",
    "reproduce negative seed",
    "reproduce runs under a file",
]


@pytest.mark.parametrize("case", CASES)
def test_bad_arguments_give_one_line_and_exit_code_2_before_any_work(tmp_path, capsys, no_work, case):
    from sb3_crowd.cli import main

    argv, message = _bad_args(tmp_path)[case]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"sb3-crowd {argv[0]}: error: ")
    import re

    assert re.search(message, err[0]), err[0]


def test_the_case_list_is_complete(tmp_path):
    assert sorted(CASES) == sorted(_bad_args(tmp_path))


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs Linux's /proc")
def test_an_unwritable_place_is_refused_before_the_evaluation(capsys, no_work):
    from sb3_crowd.cli import main

    assert main(["eval", "--model", "orca", "--json", "/proc/x.json"]) == 2
    assert "--json /proc/x.json: cannot write in /proc" in capsys.readouterr().err


def test_a_permission_error_is_named(tmp_path, capsys, monkeypatch, no_work):
    """Root can write anywhere, so the refusal is simulated where the check probes the directory."""
    import tempfile

    from sb3_crowd.cli import main

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(tempfile, "TemporaryFile", refuse)
    assert main(["train", "--out", str(tmp_path / "run")]) == 2
    assert "cannot write in" in capsys.readouterr().err and not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    "error", [PermissionError(13, "Permission denied", "x.png"), IsADirectoryError(21, "Is a directory", "d")]
)
def test_os_errors_during_a_command_are_one_line(tmp_path, monkeypatch, capsys, error):
    """An OSError a command meets late (a disk that fills, a file removed meanwhile) is one line too."""
    import sb3_crowd.visualize
    from sb3_crowd.cli import main

    def fail(*args, **kwargs):
        raise error

    monkeypatch.setattr(sb3_crowd.visualize, "plot_training", fail)
    assert main(["plot-training", str(tmp_path), "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and error.strerror in err[0]


def test_out_of_range_hyperparameters_stop_train_before_anything_is_written(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(ValueError, match="'batch_size' .*must be >= 1, got -4"):
        _train(out, overrides={**TINY, "batch_size": -4})
    assert not out.exists()


def test_a_corrupt_replay_buffer_or_checkpoint_is_named(run_copy):
    (run_copy / "replay_buffer.pkl").write_bytes(b"\x80\x04not a pickle at all")
    with pytest.raises(ValueError, match=r"replay_buffer.pkl: not a readable replay buffer \(UnpicklingError"):
        _train(run_copy, overrides=dict(TINY), val_freq=-1)
    (run_copy / "checkpoint.zip").write_bytes(b"garbage")
    with pytest.raises(ValueError, match="checkpoint.zip: not a readable checkpoint"):
        _train(run_copy, overrides=dict(TINY), val_freq=-1)


# -- 8: silent acceptance --------------------------------------------------------------------------
@pytest.mark.parametrize(
    "key,value,message",
    [
        ("buffer_size", 0, "must be >= 1, got 0"),
        ("gamma", 5, r"must be in \[0, 1\], got 5"),
        ("exploration_initial_eps", float("nan"), "must be finite, got nan"),
        ("exploration_initial_eps", "nan", "must be finite"),  # YAML reads nan as a string
        ("batch_size", -4, "must be >= 1, got -4"),
        ("tau", 0.0, r"must be in \(0, 1\]"),
        ("exploration_fraction", 0.0, r"must be in \(0, 1\]"),
        ("learning_rate", "lin_-1e-3", "finite number > 0"),
        ("learning_rate", 0.0, "must be > 0"),
        ("il_episodes", -1, "must be >= 0"),
        ("gradient_steps", 0, r"must be >= 1 \(or -1"),
        ("max_grad_norm", float("inf"), "must be finite"),
    ],
)
def test_out_of_range_hyperparameters_are_refused(key, value, message):
    from sb3_crowd.hyperparams import validate_entry

    with pytest.raises(ValueError, match=f"cfg.yml: hyperparameter '?{key}'?.*{message}"):
        validate_entry({key: value}, "cfg.yml", ENV)


def test_dvl_checks_its_own_arguments():
    from sb3_crowd.dvl import DVL
    from sb3_crowd.vec_env import make_crowd_vec_env

    env = make_crowd_vec_env(ENV, n_envs=2, seed=0)
    for kwargs, message in (
        (dict(gamma=5), r"DVL: gamma must be in \[0, 1\]"),
        (dict(buffer_size=0), "DVL: buffer_size must be >= 1"),
        (dict(exploration_initial_eps=float("nan")), "DVL: exploration_initial_eps must be finite"),
        (dict(train_freq=(0, "step")), "DVL: train_freq must be >= 1"),
    ):
        with pytest.raises(ValueError, match=message):
            DVL("SARLPolicy", env, il_episodes=0, **kwargs)
    with pytest.raises(TypeError, match="batch_size must be a number"):
        DVL("SARLPolicy", env, il_episodes=0, batch_size="big")
    DVL("SARLPolicy", env, il_episodes=0, gradient_steps=-1)  # SB3's "one per env step"


def test_predict_refuses_a_nan_observation():
    from sb3_crowd.dvl import DVL
    from sb3_crowd.vec_env import make_crowd_vec_env

    env = make_crowd_vec_env(ENV, n_envs=2, seed=0)
    model = DVL("SARLPolicy", env, il_episodes=0)
    obs = env.reset()
    model.predict(obs, deterministic=True)
    for key in ("robot", "humans_next"):
        bad = {k: v.copy() for k, v in obs.items()}
        bad[key].reshape(-1)[3] = np.nan
        with pytest.raises(ValueError, match=f"observation entry '{key}' contains NaN"):
            model.predict(bad, deterministic=True)  # was action 0, as if it chose to stop


def test_a_missing_replay_buffer_is_warned_about(run_copy):
    (run_copy / "replay_buffer.pkl").unlink()
    with pytest.warns(UserWarning, match="replay_buffer.pkl is missing: resuming with an empty replay buffer"):
        _train(run_copy, overrides=dict(TINY), val_freq=-1)


def test_vector_env_cases_and_sizes_are_not_truncated():
    import gymnasium as gym

    from crowd_sim.env import CrowdNavVectorEnv
    from sb3_crowd.vec_env import make_crowd_vec_env

    venv = CrowdNavVectorEnv(num_envs=1)
    for cases in ([1.7], ["3"], [True], [3.0]):  # the single env refuses case=3.0 too
        with pytest.raises(TypeError, match="reset option 'cases' must be ints"):
            venv.reset(options={"split": "test", "cases": cases})
    assert venv.reset(options={"split": "test", "cases": np.array([2], np.int32)})[1]["case"].tolist() == [2]
    with pytest.raises(TypeError, match="num_envs must be an int, got 2.5"):
        gym.make_vec(ENV, num_envs=2.5, vectorization_mode="vector_entry_point")
    with pytest.raises(ValueError, match="num_envs must be >= 1"):
        CrowdNavVectorEnv(num_envs=0)
    with pytest.raises(TypeError, match="n_envs must be an int, got 2.5"):
        make_crowd_vec_env(ENV, n_envs=2.5)


def test_config_bounds_keep_the_observation_finite():
    from crowd_sim.config import CrowdNavConfig
    from crowd_sim.env import CrowdNavEnv

    with pytest.raises(ValueError, match="robot_v_pref must be at most 100 m/s, got 1e"):
        CrowdNavEnv(robot_v_pref=1e300)  # was inf in the observation
    with pytest.raises(ValueError, match="circle_radius must be at most 1000 m"):
        CrowdNavConfig(circle_radius=1e5)
    with pytest.raises(ValueError, match="beyond the observation bound"):
        CrowdNavConfig(robot_v_pref=50.0, time_limit=1000.0)
    with pytest.raises(ValueError, match="success_reward must be at most"):
        CrowdNavConfig(success_reward=1e9)
    obs, _ = CrowdNavEnv(robot_v_pref=2.0, time_limit=100.0).reset(seed=0)
    assert all(np.isfinite(v).all() for v in obs.values())


def test_a_config_that_is_not_a_config_is_named():
    from crowd_sim.config import CrowdNavConfig
    from crowd_sim.env import CrowdNavEnv, CrowdNavVectorEnv

    for make in (CrowdNavEnv, CrowdNavVectorEnv):
        with pytest.raises(TypeError, match="config must be a crowd_sim.config.CrowdNavConfig"):
            make(config="notaconfig")
        with pytest.raises(TypeError, match="config must be a crowd_sim.config.CrowdNavConfig"):
            make(config="notaconfig", human_num=3)  # was: str.replace() takes no keyword arguments
    with pytest.raises(TypeError, match=r"unknown CrowdNav config field\(s\) \['human_numm'\]"):
        CrowdNavEnv(config=CrowdNavConfig(), human_numm=3)


def test_plot_training_refuses_a_log_without_metrics(tmp_path, capsys):
    from sb3_crowd.cli import main
    from sb3_crowd.visualize import plot_training

    log = tmp_path / "nometrics.jsonl"
    log.write_text('{"a": 1}\n{"timesteps": 5}\n')
    out = tmp_path / "fig.png"
    with pytest.raises(ValueError, match="no validation metrics to plot"):
        plot_training(log, out)
    assert main(["plot-training", str(log), "--out", str(out)]) == 2
    assert "no validation metrics to plot (2 records" in capsys.readouterr().err
    assert not out.exists()  # an empty figure was written, exit code 0
    (tmp_path / "empty.jsonl").write_text("")
    with pytest.raises(ValueError, match="0 records"):
        plot_training(tmp_path / "empty.jsonl", out)
    (tmp_path / "summary.json").write_text("{}")
    with pytest.raises(ValueError, match="a file, not a run directory"):
        plot_training(tmp_path / "summary.json", out)


# -- resume bookkeeping ---------------------------------------------------------------------------
def test_a_resumed_validation_repeats_no_step_and_keeps_the_clock(tmp_path):
    """Killed after validating step 96 and checkpointing step 96 (or after validating 192 with
    the checkpoint still at 96): the resumed callback validates next at 192 (resp. 288), not at
    the first step, and its clock continues from the checkpoint's run seconds."""
    from stable_baselines3.common.logger import configure

    from sb3_crowd.callbacks import ValidationCallback
    from sb3_crowd.dvl import DVL
    from sb3_crowd.vec_env import make_crowd_vec_env

    model = DVL("SARLPolicy", make_crowd_vec_env(ENV, n_envs=8, seed=0), il_episodes=0)
    model.set_logger(configure(None, []))
    model.num_timesteps = 96
    model.wall_clock["run"] = 50.0
    for last, next_at in ((96, 192), (192, 288)):
        points = [dict(timesteps=t, success_rate=0.5, reward=0.1, wall_clock=t / 10) for t in range(0, last + 1, 96)]
        (tmp_path / "validation.jsonl").write_text("".join(json.dumps(p) + "\n" for p in points))
        callback = ValidationCallback(ENV, eval_freq=96, n_cases=2, save_dir=str(tmp_path))
        validated = []
        callback.validate = lambda cb=callback, seen=validated: seen.append(cb.num_timesteps)
        before = time.perf_counter()
        callback.init_callback(model)
        assert before - 50.0 <= callback._start <= time.perf_counter() - 50.0  # the checkpoint's seconds
        for steps in range(104, next_at + 1, 8):
            model.num_timesteps = steps
            callback.on_step()
        assert validated == [next_at]  # was [104]: every resume validated again at once
        model.num_timesteps = 96


def test_summary_wall_clock_counts_the_run_up_to_its_checkpoint(run_copy):
    """Killed after its last checkpoint, before summary.json: the rerun's wall-clock is the run's,
    not only the rerun's fraction of a second."""
    import zipfile

    summary = json.loads((run_copy / "summary.json").read_text())
    with zipfile.ZipFile(run_copy / "checkpoint.zip") as zf:
        run_seconds = json.loads(zf.read("data"))["wall_clock"]["run"]  # kept in the checkpoint
    assert 0 < run_seconds <= summary["wall_clock_s"]
    (run_copy / "summary.json").unlink()
    again = _train(run_copy, overrides=dict(TINY), val_freq=-1)
    assert again["wall_clock_s"] >= run_seconds  # was the rerun's own fraction of a second
    assert again["history"] == summary["history"]


def test_extending_a_run_records_its_earlier_total(run_copy):
    """More env steps than the run's extends it (hyperparameters.json keeps the earlier total);
    fewer is refused (see test_a_run_is_not_resumed_with_other_settings)."""
    summary = _train(run_copy, overrides={**TINY, "n_timesteps": 24}, val_freq=-1)
    assert summary["timesteps"] == 24
    hyper = json.loads((run_copy / "hyperparameters.json").read_text())
    assert hyper["n_timesteps"] == 24 and hyper["extended_from"] == [16]
    _train(run_copy, overrides={**TINY, "n_timesteps": 24}, val_freq=-1)  # the same again: resumes
    assert json.loads((run_copy / "hyperparameters.json").read_text())["extended_from"] == [16]
