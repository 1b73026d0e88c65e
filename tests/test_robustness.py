"""Robustness: determinism, interruption (SIGKILL and crash points), bad files, safe loading.

Builds on the existing tests (tests/test_env.py: same seed within a process, vector env vs single
envs on reference cases; tests/test_dvl.py: save/load, CLI resume, truncated and foreign files)
and covers what they do not: episodes across processes and a pickle round trip, seeded episodes
through autoresets across ``make`` and ``make_vec``, bit-identical training, a run killed with
SIGKILL and resumed, kills at every point of a checkpoint write, corrupted and foreign model
files, bad YAML configs, and loading the shipped models without unpickling. results/robustness.md
lists every case and its outcome. The soak run is marked ``slow``.
"""

from __future__ import annotations

import base64
import copy
import json
import os
import pickle
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import crowd_sim
from crowd_sim.checks import episode_digest
from crowd_sim.env import CrowdNavEnv, CrowdNavVectorEnv
from sb3_crowd.models import shipped_models

ENV_IDS = sorted(crowd_sim.ENV_IDS)
ENV = "CrowdNav/CircleCrossing-v0"


# -- determinism -----------------------------------------------------------------------------------
#: (env id, kwargs) pairs whose digests are compared across processes.
DIGEST_CASES = [(env_id, {}) for env_id in ENV_IDS] + [
    (ENV, {"kinematics": "unicycle"}),
    (ENV, {"action_type": "velocity", "randomize_attributes": True}),
    ("CrowdNav/SquareCrossingVisible-v0", {"human_num": 20, "kinematics": "unicycle", "action_type": "velocity"}),
]


def all_digests() -> list:
    return [episode_digest(env_id, 7, **kw) for env_id, kw in DIGEST_CASES]


def test_same_seed_bit_identical_across_processes():
    here = all_digests()
    code = (
        "from crowd_sim.checks import episode_digest; "
        f"print([episode_digest(env_id, 7, **kw) for env_id, kw in {DIGEST_CASES!r}])"
    )
    env = dict(os.environ, PYTHONHASHSEED="12345", OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300, check=True)
    there = eval(out.stdout.strip().splitlines()[-1])
    assert there == here
    assert len(set(here)) == len(here)  # the cases differ (the digest sees the settings)


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("kinematics", ["holonomic", "unicycle"])
def test_make_and_make_vec_give_the_same_seeded_episodes(env_id, kinematics):
    """reset(seed=s) episodes, autoresets included: make_vec world i == make seeded s + i, and the
    SB3 adapter (make_crowd_vec_env(seed=s)) too."""
    from sb3_crowd.vec_env import make_crowd_vec_env

    n, seed = 3, 21
    venv = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", kinematics=kinematics)
    sb3 = make_crowd_vec_env(env_id, n_envs=n, seed=seed, kinematics=kinematics)
    singles = [gym.make(env_id, kinematics=kinematics) for _ in range(n)]
    vobs, _ = venv.reset(seed=seed)
    sobs = sb3.reset()
    obs = [e.reset(seed=seed + i)[0] for i, e in enumerate(singles)]
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(150):
        for i in range(n):
            for k in obs[i]:
                np.testing.assert_array_equal(vobs[k][i], obs[i][k])
                np.testing.assert_array_equal(sobs[k][i], obs[i][k])
        actions = np.where(rng.random(n) < 0.6, 25, rng.integers(0, 81, n))  # mostly toward the goal
        vobs, vr, vterm, vtrunc, vinfo = venv.step(actions)
        sobs, sr, sdone, sinfo = sb3.step(actions)
        for i, env in enumerate(singles):
            o, r, term, trunc, info = env.step(int(actions[i]))
            assert (vr[i], bool(vterm[i]), bool(vtrunc[i])) == (r, term, trunc)
            assert np.float32(r) == sr[i] and bool(sdone[i]) == (term or trunc)
            assert (vinfo["event"][i], vinfo["min_dist"][i], vinfo["time"][i]) == (
                info["event"],
                info["min_dist"],
                info["time"],
            )
            if term or trunc:
                ends += 1
                o, _ = env.reset()  # the next episode from the same generator, as the vector env does
            obs[i] = o
    assert ends >= n  # every world went through at least one autoreset on average


def _continue(env, rng, steps, vector):
    out = []
    for _ in range(steps):
        if vector:
            n = env.num_envs
            actions = rng.integers(0, 81, n)
            res = env.step(actions)
        else:
            res = env.step(int(rng.integers(0, 81)))
            if res[2] or res[3]:
                res = res + (env.reset(),)
        out.append(res)
    return out


def _assert_same(a, b):
    if isinstance(a, dict):
        assert set(a) == set(b)
        for k in a:
            _assert_same(a[k], b[k])
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _assert_same(x, y)
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b)
    elif type(a).__name__ == "Tensor":
        assert a.dtype == b.dtype and a.shape == b.shape and bool((a == b).all())
    else:
        assert a == b or (a != a and b != b), (a, b)


@pytest.mark.parametrize(
    "make",
    [
        lambda: gym.make(ENV),
        lambda: gym.make("CrowdNav/Mixed-v0", kinematics="unicycle"),
        lambda: CrowdNavEnv(scenario="square_crossing", robot_visible=True, human_num=10),
        lambda: CrowdNavVectorEnv(num_envs=3, robot_visible=True),
    ],
    ids=["made", "mixed-unicycle", "raw-square-visible", "vector"],
)
@pytest.mark.parametrize("clone", ["pickle", "deepcopy"])
def test_pickle_round_trip_continues_bit_identically(make, clone):
    env = make()
    vector = isinstance(env, CrowdNavVectorEnv)
    env.reset(seed=3)
    rng = np.random.default_rng(1)
    _continue(env, rng, 30, vector)  # mid-episode (or a few episodes in)
    twin = pickle.loads(pickle.dumps(env)) if clone == "pickle" else copy.deepcopy(env)
    a = _continue(env, np.random.default_rng(2), 120, vector)
    b = _continue(twin, np.random.default_rng(2), 120, vector)
    _assert_same(a, b)


def test_sb3_vec_env_pickle_round_trip():
    from sb3_crowd.vec_env import make_crowd_vec_env

    env = make_crowd_vec_env(ENV, n_envs=4, seed=0)
    env.reset()
    twin = pickle.loads(pickle.dumps(env))
    for _ in range(60):
        actions = np.full(4, 25)
        _assert_same(env.step(actions)[:3], twin.step(actions)[:3])


def _tiny_dvl(seed, **kwargs):
    from sb3_crowd.dvl import DVL
    from sb3_crowd.vec_env import make_crowd_vec_env

    env = make_crowd_vec_env(ENV, n_envs=4, seed=seed)
    kwargs = {**dict(il_episodes=8, il_epochs=2, batch_size=32, learning_starts=0, target_update_interval=40), **kwargs}
    return DVL("SARLPolicy", env, seed=seed, device="cpu", **kwargs)


def test_same_training_seed_gives_the_same_model():
    """Same seed, CPU, one thread: bit-identical weights, target, optimiser state and buffer after
    imitation and 160 env steps (40 updates); another seed differs."""
    import torch as th

    threads = th.get_num_threads()
    th.set_num_threads(1)
    try:
        runs = [_tiny_dvl(seed).learn(160) for seed in (0, 0, 1)]
    finally:
        th.set_num_threads(threads)
    a, b, c = runs
    assert a._n_updates == b._n_updates == 40
    for x, y in zip(a.policy.state_dict().values(), b.policy.state_dict().values()):
        assert th.equal(x, y)
    _assert_same(a.policy.optimizer.state_dict()["state"], b.policy.optimizer.state_dict()["state"])
    for k in a.replay_buffer.observations:
        np.testing.assert_array_equal(a.replay_buffer.observations[k], b.replay_buffer.observations[k])
    np.testing.assert_array_equal(a.replay_buffer.rewards, b.replay_buffer.rewards)
    assert a.replay_buffer.pos == b.replay_buffer.pos and a.num_timesteps == b.num_timesteps
    assert any(not th.equal(x, y) for x, y in zip(a.policy.state_dict().values(), c.policy.state_dict().values()))


# -- interruption ------------------------------------------------------------------------------------
TRAIN = dict(
    n_timesteps=480, n_envs=8, il_episodes=8, il_epochs=1, batch_size=32, buffer_size=4000, target_update_interval=160
)
VAL_FREQ = 96  # validation and checkpoint every 96 env steps: 5 checkpoints in a run


def _train_code(out: str) -> str:
    return (
        f"from sb3_crowd.training import train; train('dvl', 'sarl', {ENV!r}, {out!r}, seed=0, "
        f"overrides={TRAIN!r}, val_freq={VAL_FREQ}, val_cases=2, threads=1, progress_bar=False, verbose=0)"
    )


def _run_state(out: Path) -> dict:
    """What must match between a resumed and an uninterrupted run."""
    from stable_baselines3.common.save_util import load_from_pkl

    from sb3_crowd.dvl import DVL

    model = DVL.load(out / "checkpoint.zip", device="cpu")
    buffer = load_from_pkl(out / "replay_buffer.pkl")
    return dict(
        timesteps=model.num_timesteps,
        buffer_rows=buffer.size(),
        buffer_pos=buffer.pos,
        full=buffer.full,
        progress=model._current_progress_remaining,
        exploration=model.exploration_rate,
        n_calls=model._n_calls,
        n_updates=model._n_updates,
        pretrained=model.pretrained,
        lr=model.policy.optimizer.param_groups[0]["lr"],
        summary_timesteps=json.loads((out / "summary.json").read_text())["timesteps"],
    )


def test_sigkill_mid_run_then_resume_matches_an_uninterrupted_run(tmp_path):
    from sb3_crowd.training import train

    # the killed run: SIGKILL at a random moment between its second and fourth checkpoint (of five).
    # The moment is a random fraction of the measured checkpoint interval, so a fast machine cannot
    # finish the run before the kill and a slow one is not killed before its first checkpoint.
    killed = tmp_path / "killed"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen(
        [sys.executable, "-c", _train_code(str(killed))], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    try:
        deadline = time.monotonic() + 240
        written, last = [], None  # the moments the checkpoint was (re)written
        while len(written) < 2:
            assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
            assert time.monotonic() < deadline, "no second checkpoint within 240 s"
            try:
                st = (killed / "checkpoint.zip").stat()
                now = (st.st_ino, st.st_mtime_ns)
            except FileNotFoundError:
                now = None
            if now is not None and now != last:
                written.append(time.monotonic())
                last = now
            time.sleep(0.005)
        interval = written[1] - written[0]
        time.sleep(float(np.random.default_rng().uniform(0.0, interval)))
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert not (killed / "summary.json").exists(), "the run ended before the kill"
    from sb3_crowd.models import load_model

    assert load_model(killed / "checkpoint.zip").num_timesteps % VAL_FREQ == 0  # a whole checkpoint
    kwargs = dict(
        seed=0, overrides=dict(TRAIN), val_freq=VAL_FREQ, val_cases=2, threads=1, progress_bar=False, verbose=0
    )
    train("dvl", "sarl", ENV, str(killed), **kwargs)  # resume
    # the uninterrupted run
    whole = tmp_path / "whole"
    train("dvl", "sarl", ENV, str(whole), **kwargs)
    resumed, reference = _run_state(killed), _run_state(whole)
    assert resumed == reference
    assert reference["timesteps"] == TRAIN["n_timesteps"] and reference["progress"] == 0.0
    assert not [p.name for p in killed.iterdir() if ".tmp" in p.name]  # no temporary file left
    # killed after its last checkpoint, before its summary: the rerun only writes the summary
    summary = json.loads((whole / "summary.json").read_text())
    (whole / "summary.json").unlink()
    again = train("dvl", "sarl", ENV, str(whole), **kwargs)
    assert again["timesteps"] == summary["timesteps"] and again["history"] == summary["history"]
    assert again["selected"] == summary["selected"] and again["selected"] is not None


def _buffer_model(tmp_path):
    """A DVL model with a replay buffer and no imitation, for checkpoint-write tests."""
    model = _tiny_dvl(0, il_episodes=0, buffer_size=4000)
    obs = model.env.reset()
    return model, obs


def _add_rows(model, obs, k):
    for _ in range(k):
        model.replay_buffer.add(
            obs,
            obs,
            np.zeros((model.n_envs, 1)),
            np.zeros(model.n_envs),
            np.zeros(model.n_envs),
            [{} for _ in range(model.n_envs)],
        )


def _check_pair(save_dir: Path):
    """checkpoint.zip and replay_buffer.pkl are complete and from the same save (buffer rows ==
    num_timesteps in these tests); returns num_timesteps, or None when no save completed."""
    from stable_baselines3.common.save_util import load_from_pkl

    from sb3_crowd.callbacks import recover_checkpoint

    recover_checkpoint(str(save_dir))
    assert not [p.name for p in save_dir.iterdir() if ".tmp" in p.name]
    ckpt, buf = save_dir / "checkpoint.zip", save_dir / "replay_buffer.pkl"
    if not ckpt.exists():
        return None
    with zipfile.ZipFile(ckpt) as zf:
        assert zf.testzip() is None
        steps = json.loads(zf.read("data"))["num_timesteps"]
    assert load_from_pkl(buf).pos == steps
    return steps


@pytest.mark.parametrize("crash_at", ["buffer write", "model write", "buffer rename", "model rename"])
def test_a_crash_at_any_point_of_a_checkpoint_write_leaves_a_consistent_pair(tmp_path, monkeypatch, crash_at):
    """A failure injected at each point of save_checkpoint: the next resume sees the previous pair or
    the new one, never a model next to a buffer of another step, never a truncated file."""
    from sb3_crowd import callbacks

    model, obs = _buffer_model(tmp_path)
    _add_rows(model, obs, 3)
    model.num_timesteps = 3
    callbacks.save_checkpoint(model, str(tmp_path))
    assert _check_pair(tmp_path) == 3
    _add_rows(model, obs, 2)
    model.num_timesteps = 5

    class Crash(BaseException):
        pass

    real_replace, real_save, real_save_buffer = os.replace, type(model).save, type(model).save_replay_buffer
    renames = []

    def replace(src, dst):
        renames.append(dst)
        if (crash_at == "buffer rename" and len(renames) == 1) or (crash_at == "model rename" and len(renames) == 2):
            raise Crash
        real_replace(src, dst)

    def half_written(real):
        def write(self, path, *args, **kwargs):
            real(self, path, *args, **kwargs)
            data = Path(path).read_bytes()
            Path(path).write_bytes(data[: len(data) // 2])  # killed halfway through the write
            raise Crash

        return write

    monkeypatch.setattr(callbacks.os, "replace", replace)
    if crash_at == "buffer write":
        monkeypatch.setattr(type(model), "save_replay_buffer", half_written(real_save_buffer))
    if crash_at == "model write":
        monkeypatch.setattr(type(model), "save", half_written(real_save))
    with pytest.raises(Crash):
        callbacks.save_checkpoint(model, str(tmp_path))
    monkeypatch.undo()
    expected = 5 if crash_at == "model rename" else 3  # rolled forward only once the buffer was renamed
    assert _check_pair(tmp_path) == expected


def test_sigkill_during_checkpoint_writes_never_leaves_a_broken_pair(tmp_path):
    """A child process saving checkpoints in a loop, SIGKILLed at random moments, 12 times."""
    from sb3_crowd import callbacks

    model, obs = _buffer_model(tmp_path)
    rng = np.random.default_rng()
    seen = []
    for _attempt in range(12):
        pid = os.fork()
        if pid == 0:  # child: save, grow the buffer, save again ...
            try:
                while True:
                    _add_rows(model, obs, 1)
                    model.num_timesteps = model.replay_buffer.pos
                    callbacks.save_checkpoint(model, str(tmp_path))
            finally:
                os._exit(0)
        time.sleep(float(rng.uniform(0.05, 0.6)))
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        steps = _check_pair(tmp_path)  # recovers, then checks
        seen.append(steps)
        if steps is not None:  # the next child continues from the saved state
            from stable_baselines3.common.save_util import load_from_pkl

            model.replay_buffer = load_from_pkl(tmp_path / "replay_buffer.pkl")
    assert any(s is not None for s in seen)


def test_resume_tolerates_a_validation_curve_cut_by_a_kill(tmp_path):
    from sb3_crowd.callbacks import _read_jsonl

    path = tmp_path / "validation.jsonl"
    path.write_text(json.dumps({"timesteps": 1, "reward": 0.1}) + "\n" + '{"timesteps": 2, "rew')
    assert _read_jsonl(str(path)) == [{"timesteps": 1, "reward": 0.1}]
    assert path.read_text().endswith("}\n")  # rewritten: the next append starts a fresh line
    path.write_text('{"a": 1}\nnot json\n{"b": 2}\n')
    with pytest.raises(ValueError, match="validation.jsonl: line 2"):
        _read_jsonl(str(path))


# -- bad model files ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("models")
    model = _tiny_dvl(0, il_episodes=0)
    path = d / "good.zip"
    model.save(path)
    return path


def _corrupt(good: Path, how: str, dest: Path) -> Path:
    data = good.read_bytes()
    if how == "empty":
        dest.write_bytes(b"")
    elif how == "truncated to 10 bytes":
        dest.write_bytes(data[:10])
    elif how == "truncated to half":
        dest.write_bytes(data[: len(data) // 2])
    elif how == "missing its last 30 bytes":
        dest.write_bytes(data[:-30])
    elif how == "flipped bytes in a member":
        with zipfile.ZipFile(good) as zf:
            info = zf.getinfo("policy.pth")
        body = bytearray(data)
        start = info.header_offset + 30 + len(info.filename) + len(info.extra) + 100
        body[start : start + 64] = bytes(b ^ 0xFF for b in body[start : start + 64])
        dest.write_bytes(bytes(body))
    elif how == "text file":
        dest.write_text("this is not a model\n")
    elif how == "random bytes":
        dest.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    elif how in ("data not JSON", "data a JSON list", "weights not torch", "no data entry"):
        with zipfile.ZipFile(good) as src, zipfile.ZipFile(dest, "w") as out:
            for item in src.infolist():
                content = src.read(item.filename)
                if item.filename == "data" and how == "no data entry":
                    continue
                if item.filename == "data" and how == "data not JSON":
                    content = b"{not json"
                if item.filename == "data" and how == "data a JSON list":
                    content = b"[1, 2, 3]"
                if item.filename == "policy.pth" and how == "weights not torch":
                    content = b"garbage" * 100
                out.writestr(item, content)
    elif how == "foreign zip":
        with zipfile.ZipFile(dest, "w") as zf:
            zf.writestr("hello.txt", "not a model")
    return dest


BAD_FILES = {
    "empty": "not a zip archive",
    "truncated to 10 bytes": "not a zip archive",
    "truncated to half": "not a zip archive",
    "missing its last 30 bytes": "truncated or corrupted model archive",
    "flipped bytes in a member": "corrupted model archive",
    "text file": "not a zip archive",
    "random bytes": "not a zip archive",
    "data not JSON": "its 'data' entry is not readable JSON",
    "data a JSON list": "its 'data' entry is not a JSON object",
    "weights not torch": "corrupted model archive: its weights are not a readable torch file",
    "no data entry": "not a Stable-Baselines3 model",
    "foreign zip": "not a Stable-Baselines3 model",
}


@pytest.mark.parametrize("how", sorted(BAD_FILES))
@pytest.mark.parametrize("trusted", [None, False])
def test_bad_model_files_give_one_clear_error_naming_the_file(model_file, tmp_path, how, trusted):
    from sb3_crowd.models import load_model

    bad = _corrupt(model_file, how, tmp_path / f"bad-{how.replace(' ', '_')}.zip")
    with pytest.raises(ValueError, match=BAD_FILES[how]) as exc:
        load_model(bad, trusted=trusted)
    assert str(bad) in str(exc.value)


def test_a_model_cut_anywhere_gives_a_clear_error(model_file, tmp_path):
    """A write cut short at any of 40 points (what a kill without write-then-rename leaves)."""
    from sb3_crowd.models import load_model

    data = model_file.read_bytes()
    bad = tmp_path / "cut.zip"
    for cut in np.linspace(0, len(data) - 1, 40).astype(int):
        bad.write_bytes(data[:cut])
        with pytest.raises(ValueError, match="cut.zip: (not a model file|truncated or corrupted)"):
            load_model(bad)


def test_other_algorithms_files_are_named_as_such(tmp_path):
    from stable_baselines3 import PPO

    from sb3_crowd.models import load_model

    path = tmp_path / "ppo.zip"
    PPO("MlpPolicy", "CartPole-v1", n_steps=16, batch_size=16, device="cpu").save(path)
    for trusted in (None, False):
        with pytest.raises(
            ValueError,
            match=r"ppo\.zip: not a DVL model: saved by another algorithm "
            r"\(its policy comes from stable_baselines3\.common\.policies\)",
        ):
            load_model(path, trusted=trusted)


def test_a_model_for_another_observation_space_gives_a_clear_error(model_file):
    from sb3_crowd.models import load_model
    from sb3_crowd.vec_env import make_crowd_vec_env

    for kwargs in ({"human_num": 10}, {"kinematics": "unicycle", "rotation_samples": 8}):
        other = make_crowd_vec_env(ENV, n_envs=1, **kwargs)
        with pytest.raises(ValueError, match=r"good\.zip: (Observation|Action) spaces do not match"):
            load_model(model_file, env=other)
    with pytest.raises(FileNotFoundError, match="no model file"):
        load_model(model_file.parent)  # a directory


# -- bad YAML configs --------------------------------------------------------------------------------
BASE = {"policy": "SARLPolicy", "n_timesteps": 64, "n_envs": 2, "il_episodes": 2, "il_epochs": 1}
BAD_CONFIGS = {
    "unknown key": ({"batchsize": 10}, r"unknown hyperparameter\(s\) \['batchsize'\]"),
    "int as word": ({"batch_size": "big"}, r"'batch_size' must be a number, got 'big'"),
    "fractional int": ({"gradient_steps": 1.5}, r"'gradient_steps' must be an integer, got 1.5"),
    "timesteps as word": ({"n_timesteps": "lots"}, r"'n_timesteps' must be a number"),
    "zero envs": ({"n_envs": 0}, r"'n_envs' must be >= 1"),
    "float as list": ({"gamma": [0.9]}, r"'gamma' must be a number"),
    "bool as float": ({"tau": True}, r"'tau' must be a number, got True"),
    "bad schedule": ({"learning_rate": "fast"}, r"learning_rate: expected a number or 'lin_<number>'"),
    "optimizer as int": ({"optimizer": 3}, r"'optimizer' must be a string"),
    "unknown env field": (
        {"env_kwargs": {"human_numm": 5}},
        r"'env_kwargs': unknown CrowdNav config field\(s\) \['human_numm'\]",
    ),
    "env field wrong type": ({"env_kwargs": {"human_num": "five"}}, r"'env_kwargs': human_num must be an int"),
    "env kwargs not a mapping": ({"env_kwargs": [1, 2]}, r"'env_kwargs' must be a mapping"),
    "policy kwargs code": (
        {"policy_kwargs": "__import__('os').system('touch PWNED')"},
        r"policy_kwargs .*only dict\(...\) of literal values",
    ),
    "policy kwargs syntax": ({"policy_kwargs": "dict(net_arch=[150,"}, r"policy_kwargs .* is not a Python expression"),
    "policy kwargs not a dict": ({"policy_kwargs": 5}, r"'policy_kwargs' must be a mapping"),
}


def _write_yaml(path: Path, entry) -> Path:
    import yaml

    path.write_text(yaml.safe_dump({ENV: entry}))
    return path


@pytest.mark.parametrize("case", sorted(BAD_CONFIGS))
def test_bad_yaml_configs_give_one_clear_error_naming_the_file_and_the_key(tmp_path, case):
    from sb3_crowd.training import train

    change, message = BAD_CONFIGS[case]
    path = _write_yaml(tmp_path / "bad.yml", {**BASE, **change})
    out = tmp_path / "run"
    with pytest.raises(ValueError, match=message) as exc:
        train("dvl", "sarl", ENV, str(out), config=str(path), progress_bar=False, verbose=0)
    assert str(exc.value).startswith(f"{path}: ")
    assert not out.exists()  # rejected before anything is written
    assert not (Path.cwd() / "PWNED").exists()


@pytest.mark.parametrize(
    "text,message",
    [
        ("batch_size: [1, 2\n", "not valid YAML"),
        ("- a\n- b\n", "expected a mapping of env ids to hyperparameters, got a list"),
        (f"{ENV}: 5\n", "must be a mapping of hyperparameters"),
        ("CrowdNav/Other-v0:\n  batch_size: 3\n", "no entry for env id"),
    ],
    ids=["syntax", "list", "entry-not-mapping", "no-entry"],
)
def test_malformed_yaml_files(tmp_path, text, message):
    from sb3_crowd.hyperparams import load_entry

    path = tmp_path / "bad.yml"
    path.write_text(text)
    with pytest.raises(ValueError, match=message) as exc:
        load_entry("dvl", ENV, str(path))
    assert str(exc.value).startswith(str(path))
    path.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ValueError, match="not a text"):
        load_entry("dvl", ENV, str(path))


def test_yaml_number_quirks_are_accepted(tmp_path):
    from sb3_crowd.hyperparams import load_entry, parse_policy_kwargs, validate_entry

    path = tmp_path / "ok.yml"
    path.write_text(
        f"{ENV}:\n  il_learning_rate: 1e-3\n  buffer_size: !!float 1e5\n  gamma: 0.9\n"
        f'  policy_kwargs: "dict(net_arch=[150, 100, 100])"\n'
    )
    params = validate_entry(load_entry("dvl", ENV, str(path)), str(path), ENV)
    assert params["il_learning_rate"] == 1e-3 and params["buffer_size"] == 100000
    assert isinstance(params["buffer_size"], int)
    assert parse_policy_kwargs(params["policy_kwargs"], str(path)) == {"net_arch": [150, 100, 100]}


def test_cli_reports_a_bad_config_in_one_line(tmp_path, capsys):
    from sb3_crowd.cli import main

    path = _write_yaml(tmp_path / "bad.yml", {**BASE, "batch_size": "big"})
    assert main(["train", "--config", str(path), "--out", str(tmp_path / "run"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"sb3-crowd train: error: {path}: hyperparameter 'batch_size' must be a number, got 'big'"]


# -- shipped models: no unpickling -------------------------------------------------------------------
def _serialized_keys(path) -> set:
    with zipfile.ZipFile(path) as zf:
        data = json.loads(zf.read("data"))
    return {k for k, v in data.items() if isinstance(v, dict) and ":serialized:" in v}


@pytest.mark.parametrize("name", shipped_models())
def test_shipped_models_load_without_unpickling(name, monkeypatch):
    import cloudpickle
    import torch as th
    from stable_baselines3.common import save_util

    from sb3_crowd.dvl import DVL
    from sb3_crowd.models import PRETRAINED_DIR, load_model, safe_custom_objects
    from sb3_crowd.vec_env import make_crowd_vec_env

    path = PRETRAINED_DIR / f"{name}.zip"
    reference = DVL.load(path, device="cpu")  # SB3's own loading, unpickling everything
    assert set(safe_custom_objects(path)) == _serialized_keys(path)  # every pickled entry replaced

    def refuse(*args, **kwargs):
        raise AssertionError("a pickled entry was unpickled")

    monkeypatch.setattr(cloudpickle, "loads", refuse)
    monkeypatch.setattr(save_util.cloudpickle, "loads", refuse)
    monkeypatch.setattr(pickle, "loads", refuse)
    model = load_model(name, device="cpu")
    monkeypatch.undo()
    assert model.policy_kwargs == reference.policy_kwargs
    assert model.observation_space == reference.observation_space and model.action_space == reference.action_space
    assert repr(model.learning_rate) == repr(reference.learning_rate)
    assert model.crowd_config == reference.crowd_config and model.num_timesteps == reference.num_timesteps
    for (k, x), (k2, y) in zip(model.policy.state_dict().items(), reference.policy.state_dict().items()):
        assert k == k2 and th.equal(x, y)
    obs = make_crowd_vec_env(model.crowd_config, n_envs=16, seed=5).reset()
    np.testing.assert_array_equal(
        model.predict(obs, deterministic=True)[0], reference.predict(obs, deterministic=True)[0]
    )


class _Payload:
    """Unpickling this runs a shell command (what a malicious model file can do)."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_safe_loading_refuses_a_file_that_would_run_code(model_file, tmp_path, monkeypatch):
    from sb3_crowd.models import load_model

    marker = tmp_path / "PWNED"
    evil = tmp_path / "evil.zip"
    with zipfile.ZipFile(model_file) as src, zipfile.ZipFile(evil, "w") as out:
        for item in src.infolist():
            content = src.read(item.filename)
            if item.filename == "data":
                data = json.loads(content)
                data["lr_schedule"][":serialized:"] = base64.b64encode(pickle.dumps(_Payload(marker))).decode()
                content = json.dumps(data).encode()
            out.writestr(item, content)
    with pytest.raises(
        ValueError,
        match=r"evil\.zip: pickled entry 'lr_schedule' cannot be loaded safely "
        r"\(refers to posix\.system",
    ):
        load_model(evil, trusted=False)
    shipped = tmp_path / "pretrained"
    shipped.mkdir()
    (shipped / "sarl-evil.zip").write_bytes(evil.read_bytes())
    monkeypatch.setattr("sb3_crowd.models.PRETRAINED_DIR", shipped)
    with pytest.raises(ValueError, match="cannot be loaded safely"):
        load_model("sarl-evil")  # a file among the shipped models is loaded safely by default
    assert not marker.exists()


# -- soak ------------------------------------------------------------------------------------------------
def test_soak_rounds_record_memory_and_the_growth_after_the_buffer_filled(tmp_path):
    """A few tiny rounds of the soak loop: one sample per round, the summary of the rounds after
    the replay buffer filled, and the JSON written."""
    from sb3_crowd.soak import soak

    out = tmp_path / "soak.json"
    s = soak(
        float("inf"),
        max_rounds=3,
        buffer_size=100,
        n_envs=2,
        round_steps=50,
        eval_cases=2,
        il_episodes=2,
        out=str(out),
        verbose=False,
    )
    assert s["rounds"] == len(s["samples"]) == 3 and s["timesteps"] == 150
    assert [p["timesteps"] for p in s["samples"]] == [50, 100, 150]
    assert s["buffer_rows"] == 50 and s["buffer_fixed_mb"] > 0
    assert all(p["buffer_full"] and p["buffer_rows"] == 50 for p in s["samples"])  # 50 rows of 2 worlds per round
    assert all(p["rss_mb"] > 0 and p["live_objects"] > 0 for p in s["samples"])
    # the checkpoint (model + replay buffer) is on disk, and the files it opened were closed
    assert all(p["checkpoint_disk_mb"] > 0 and p["open_files"] > 0 for p in s["samples"])
    assert s["open_files_last"] == s["open_files_first"]
    assert s["rounds_after_full"] == 2 and s["rss_at_full_mb"] == s["samples"][1]["rss_mb"]
    assert s["rss_growth_after_full_mb"] == s["samples"][2]["rss_mb"] - s["samples"][1]["rss_mb"]
    assert json.loads(out.read_text())["rounds"] == 3


@pytest.mark.slow
def test_soak_memory_stays_flat_once_the_buffer_is_full(tmp_path):
    """A 10-minute soak (``sb3_crowd.soak``, benchmarks/soak.py's loop): RSS grows by < 20 MB after
    the replay buffer filled."""
    from sb3_crowd.soak import soak

    s = soak(600, buffer_size=20_000, round_steps=2_000, eval_cases=20, out=str(tmp_path / "soak.json"), verbose=False)
    assert s.get("rounds_after_full", 0) >= 5, "the buffer filled too late to judge"
    assert s["rss_growth_after_full_mb"] < 20, s["rss_growth_after_full_mb"]
