"""Optuna sweeps through the rl-zoo3 bridge: two workers, one study, in SQLite and in PostgreSQL.

The PostgreSQL test starts a throw-away server from Debian's ``postgresql`` package on loopback
(initdb + postgres in a temp dir, a free port, trust auth; as the ``postgres`` user when run as
root, since PostgreSQL refuses to run as root) and skips when the binaries are absent. See
docs/sweeps.md.
"""

import glob
import os
import pwd
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time

import pytest
import yaml

pytest.importorskip("rl_zoo3")
optuna = pytest.importorskip("optuna")

ENV_ID = "CrowdNav/CircleCrossing-v0"
#: A trial of a few dozen steps: 2 ORCA demonstrations, one world, one evaluation episode.
TINY = [
    "-n",
    "64",
    "--n-trials",
    "1",
    "--sampler",
    "random",
    "--pruner",
    "none",
    "--n-evaluations",
    "1",
    "--eval-episodes",
    "1",
    "--no-optim-plots",
    "--num-threads",
    "1",
    "--hyperparams",
    "il_episodes:2",
    "il_epochs:1",
    "n_envs:1",
]
WORKER_TIMEOUT = 300


def _workers(tmp_path, extra_per_worker):
    """Run one ``python -m sb3_crowd.zoo train --optimize`` worker per item, all at once."""
    env = dict(os.environ, OMP_NUM_THREADS="1", MPLBACKEND="Agg")
    procs = []
    for i, extra in enumerate(extra_per_worker):
        log = open(tmp_path / f"worker{i}.log", "w")
        cmd = [
            sys.executable,
            "-m",
            "sb3_crowd.zoo",
            "train",
            "--algo",
            "dvl",
            "--env",
            ENV_ID,
            "-f",
            str(tmp_path / "logs"),
            "--optimize",
            "--seed",
            str(i + 1),
            *extra,
            *TINY,
        ]
        procs.append((subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=log, stderr=subprocess.STDOUT), log))
    failed = []
    for i, (proc, log) in enumerate(procs):
        try:
            rc = proc.wait(timeout=WORKER_TIMEOUT)
        except subprocess.TimeoutExpired:
            proc.kill()
            rc = proc.wait()
        log.close()
        if rc != 0:
            failed.append(f"worker {i} exited with {rc}:\n" + (tmp_path / f"worker{i}.log").read_text()[-3000:])
    assert not failed, "\n".join(failed)


def _complete(study):
    return [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]


def test_sqlite_two_workers_default_storage(tmp_path, capsys):
    """No --storage: the bridge's SQLite default (LOGDIR/optuna.db), one study for both workers;
    then ``--trial-id 0`` retrains trial 0 (which plain rl-zoo3 ignores)."""
    _workers(tmp_path, [[], []])
    storage = f"sqlite:///{tmp_path / 'logs' / 'optuna.db'}"
    study = optuna.load_study(storage=storage, study_name="dvl-CrowdNav-CircleCrossing-v0")
    trials = _complete(study)
    assert len(trials) == 2 and {t.number for t in trials} == {0, 1}
    assert all(t.value is not None for t in trials)
    assert study.user_attrs["policy"] == "SARLPolicy"  # rl-zoo3 stores the YAML's defaults

    from sb3_crowd import zoo

    logdir = tmp_path / "retrain"
    rc = zoo.run(
        "train",
        [
            "--algo",
            "dvl",
            "--env",
            ENV_ID,
            "-n",
            "32",
            "-f",
            str(logdir),
            "--seed",
            "0",
            "--storage",
            storage,
            "--study-name",
            "dvl-CrowdNav-CircleCrossing-v0",
            "--trial-id",
            "0",
            "--num-threads",
            "1",
            "--eval-freq",
            "-1",
            "--hyperparams",
            "il_episodes:2",
            "il_epochs:1",
            "n_envs:1",
            "batch_size:16",
        ],
    )
    assert rc == 0
    (config,) = glob.glob(str(logdir / "dvl" / "*" / "CrowdNav-CircleCrossing-v0" / "config.yml"))
    with open(config) as f:
        saved = dict(yaml.load(f, Loader=yaml.UnsafeLoader))
    params = study.trials[0].params
    assert saved["learning_rate"] == pytest.approx(params["learning_rate"])
    assert saved["gradient_steps"] == params["gradient_steps"] and saved["optimizer"] == params["optimizer"]
    assert saved["batch_size"] == 16  # --hyperparams win over the study's trial
    capsys.readouterr()


# ------------------------------------------------------------------ PostgreSQL


def _postgres_bindir():
    """The folder of Debian's (or the PATH's) ``initdb`` and ``postgres``, or None."""
    candidates = sorted(
        glob.glob("/usr/lib/postgresql/*/bin"),
        key=lambda d: int(d.split("/")[-2]) if d.split("/")[-2].isdigit() else 0,
        reverse=True,
    )
    if shutil.which("initdb"):
        candidates.insert(0, os.path.dirname(shutil.which("initdb")))
    for d in candidates:
        if all(os.access(os.path.join(d, b), os.X_OK) for b in ("initdb", "postgres")):
            return d
    return None


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def postgres_url():
    """A PostgreSQL server on 127.0.0.1:<free port> in a temp dir, for this test only."""
    psycopg2 = pytest.importorskip("psycopg2", reason="psycopg2 (the `zoo` extra: psycopg2-binary) is not installed")
    bindir = _postgres_bindir()
    if bindir is None:
        pytest.skip(
            "PostgreSQL server binaries (initdb, postgres) not found: install Debian's `postgresql` "
            "package (`apt-get install postgresql`; .ci/setup does, best effort)"
        )
    run_as = {}
    if os.geteuid() == 0:  # initdb and postgres refuse to run as root
        try:
            user = pwd.getpwnam("postgres")
        except KeyError:
            pytest.skip("running as root and there is no `postgres` user to run the PostgreSQL server as")
        run_as = dict(user=user.pw_uid, group=user.pw_gid, extra_groups=[])
    root = tempfile.mkdtemp(prefix="sb3crowd-pg-")
    proc = None
    try:
        if run_as:
            os.chown(root, run_as["user"], run_as["group"])
        data = os.path.join(root, "data")
        init = subprocess.run(
            [os.path.join(bindir, "initdb"), "-D", data, "-A", "trust", "-U", "postgres", "-E", "UTF8", "--no-sync"],
            cwd=root,
            capture_output=True,
            text=True,
            **run_as,
        )
        assert init.returncode == 0, init.stdout + init.stderr
        port = _free_port()
        log = open(os.path.join(root, "server.log"), "w")
        proc = subprocess.Popen(
            [
                os.path.join(bindir, "postgres"),
                "-D",
                data,
                "-p",
                str(port),
                "-k",
                root,
                "-c",
                "listen_addresses=127.0.0.1",
                "-c",
                "fsync=off",
                "-c",
                "full_page_writes=off",
            ],
            cwd=root,
            stdout=log,
            stderr=subprocess.STDOUT,
            **run_as,
        )
        log.close()
        deadline = time.monotonic() + 60
        while True:
            try:
                psycopg2.connect(host="127.0.0.1", port=port, user="postgres", dbname="postgres").close()
                break
            except psycopg2.OperationalError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    with open(os.path.join(root, "server.log")) as f:
                        pytest.fail("PostgreSQL did not start:\n" + f.read())
                time.sleep(0.2)
        yield f"postgresql+psycopg2://postgres@127.0.0.1:{port}/postgres"
    finally:
        if proc is not None and proc.poll() is None:
            proc.send_signal(signal.SIGINT)  # fast shutdown
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        shutil.rmtree(root, ignore_errors=True)


def test_postgresql_two_workers(tmp_path, postgres_url):
    """Two workers (as on two machines) against one study in a PostgreSQL server."""
    study_name = "crowd-sweep"
    _workers(tmp_path, [["--storage", postgres_url, "--study-name", study_name]] * 2)
    study = optuna.load_study(storage=postgres_url, study_name=study_name)
    trials = _complete(study)
    assert len(trials) == 2 and {t.number for t in trials} == {0, 1}
    assert {tuple(sorted(t.params)) for t in trials} == {
        tuple(
            sorted(
                [
                    "learning_rate",
                    "batch_size",
                    "gradient_steps",
                    "target_update_interval",
                    "exploration_fraction",
                    "exploration_initial_eps",
                    "exploration_final_eps",
                    "optimizer",
                ]
            )
        )
    }
    # different --seed per worker: different random start-up samples
    assert trials[0].params != trials[1].params
    assert not glob.glob(str(tmp_path / "logs" / "optuna.db"))  # the URL given, no SQLite default
