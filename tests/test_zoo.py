"""The rl-zoo3 bridge (sb3_crowd.zoo): train every shipped YAML entry briefly, then enjoy it."""

import argparse
import glob
import os

import pytest
import yaml

pytest.importorskip("rl_zoo3")

import crowd_sim  # noqa: E402
from sb3_crowd import zoo  # noqa: E402
from sb3_crowd.hyperparams import apply_method  # noqa: E402
from sb3_crowd.hyperparams import load_entry as load_hyperparameters
from sb3_crowd.methods import methods as _methods  # noqa: E402

METHODS = {name: m.changes for name, m in _methods().items()}
#: The methods that run on envs with obstacles only (not in the paper's recipe, dvl_paper.yml).
OBSTACLE_METHODS = {name for name, m in _methods().items() if m.needs_obstacles}
PAPER_METHODS = [m for m in METHODS if m not in OBSTACLE_METHODS]

ENV_ID = "CrowdNav/CircleCrossing-v0"
ENV_IDS = sorted(crowd_sim.ENV_IDS)
OBSTACLE_ENV_IDS = sorted(k for k, v in crowd_sim.ENV_IDS.items() if v.get("obstacles"))
CADRL_ENV = {"human_num": 1, "max_humans": 5}

#: Tiny overrides per algo (rl-zoo3's --hyperparams KEY:VALUE syntax), a few hundred steps.
DVL_TINY = (200, ["il_episodes:10", "il_epochs:1", "n_envs:2", "batch_size:16"])
OVERRIDES = {
    "dvl": DVL_TINY,
    # the recipe's ORCA cloning, small: rl-zoo3 runs it as the callbacks the bridge writes
    "ppo": (
        256,
        ["n_envs:2", "n_steps:64", "batch_size:32", "n_epochs:1", "bc_episodes:4", "bc_epochs:1"]
        + ["bc_dagger_rounds:1", "bc_dagger_episodes:2", "bc_critic_steps:128"],
    ),
    "dqn": (
        200,
        ["n_envs:2", "batch_size:16", "learning_starts:50", "bc_episodes:4", "bc_epochs:1", "bc_dagger_rounds:0"],
    ),
}
#: Every shipped (file, method) with the policy it trains; DVL methods via `--method` on the
#: default fast recipe (dvl.yml / dvl_<method>.yml) and on the paper's recipe (-conf dvl_paper.yml).
ENTRIES = {
    **{("dvl", m): METHODS[m]["policy"] for m in METHODS},
    **{("dvl_paper", m): METHODS[m]["policy"] for m in PAPER_METHODS},
    ("ppo", "sarl"): "SARLExtractor",
    ("dqn", "sarl"): "SARLExtractor",
}
#: The default run: each (file, method) once, on a representative env id (all ids covered).
REPRESENTATIVE = {
    ("dvl", "sarl"): "CrowdNav/CircleCrossing-v0",
    ("dvl", "lm_sarl"): "CrowdNav/CircleCrossingVisible-v0",
    ("dvl", "lstm_rl"): "CrowdNav/SquareCrossing-v0",
    ("dvl", "cadrl"): "CrowdNav/CircleCrossing-v0",
    ("dvl", "sarl_obstacles"): "CrowdNav/CircleCrossingObstacles-v0",
    ("dvl_paper", "sarl"): "CrowdNav/CircleCrossingVisible-v0",
    ("dvl_paper", "lm_sarl"): "CrowdNav/CircleCrossing-v0",
    ("dvl_paper", "lstm_rl"): "CrowdNav/CircleCrossingVisible-v0",
    ("dvl_paper", "cadrl"): "CrowdNav/CircleCrossing-v0",
    ("ppo", "sarl"): "CrowdNav/SquareCrossingVisible-v0",
    ("dqn", "sarl"): "CrowdNav/Mixed-v0",
}


def _entry_files():
    """(config name, method) -> the shipped file rl-zoo3 reads (dvl.yml's method files included)."""
    files = {("dvl", m): zoo.default_config("dvl", m) for m in METHODS}
    files.update({("dvl_paper", m): zoo.default_config("dvl_paper") for m in PAPER_METHODS})
    files.update({(algo, "sarl"): zoo.default_config(algo) for algo in ("ppo", "dqn")})
    return files


def _grid():
    """Every (file, method) x every env id of its file; the REPRESENTATIVE ones by default."""
    params = []
    for key, path in _entry_files().items():
        with open(path) as f:
            env_ids = list(yaml.safe_load(f))
        for env_id in env_ids:
            marks = () if REPRESENTATIVE[key] == env_id else (pytest.mark.slow,)
            params.append(pytest.param(*key, env_id, marks=marks, id=f"{key[0]}-{key[1]}-{env_id.split('/')[1]}"))
    return params


def test_default_config_and_argv():
    for algo in ("dvl", "ppo", "dqn", "a2c", "sac"):
        path = zoo.default_config(algo)
        assert path is not None and path.endswith(f"{algo}.yml")
        with open(path) as f:
            table = yaml.safe_load(f)
        assert ENV_ID in table
    assert zoo.default_config("td3") is None
    assert zoo.default_config("dvl", "sarl") == zoo.default_config("dvl")
    assert zoo.default_config("dvl", "cadrl").endswith("dvl_cadrl.yml")
    argv = zoo.build_argv("train", ["--algo", "dvl", "--env", ENV_ID])
    assert argv[argv.index("--gym-packages") + 1] == "crowd_sim"
    assert argv[argv.index("-conf") + 1] == zoo.default_config("dvl")
    argv = zoo.build_argv("train", ["--algo", "ppo", "-conf", "my.yml", "--gym-packages", "foo"])
    assert argv.count("-conf") == 1 and argv[argv.index("--gym-packages") + 1 :][:2] == ["crowd_sim", "foo"]
    assert "-conf" not in zoo.build_argv("enjoy", ["--algo", "dvl"])
    assert "--storage" not in zoo.build_argv("train", ["--algo", "dvl", "--env", ENV_ID])


def test_method_argv():
    argv = zoo.build_argv("train", ["--algo", "dvl", "--method", "lstm_rl", "--env", ENV_ID])
    assert "--method" not in argv and argv[argv.index("-conf") + 1] == zoo.default_config("dvl", "lstm_rl")
    assert zoo.build_argv("train", ["--algo", "dvl", "--method=sarl"])[-1] == zoo.default_config("dvl")
    # an explicit -conf: the method's changes go into (the last) --hyperparams, the user's keys win
    paper = zoo.default_config("dvl_paper")
    argv = zoo.build_argv(
        "train",
        [
            "--algo",
            "dvl",
            "--env",
            ENV_ID,
            "-conf",
            paper,
            "--method",
            "cadrl",
            "--hyperparams",
            "il_episodes:10",
            "-n",
            "5",
        ],
    )
    i = argv.index("--hyperparams")
    assert argv[i + 1 : i + 4] == ["policy:'CADRLPolicy'", f"env_kwargs:{CADRL_ENV!r}", "il_episodes:10"]
    assert argv[i + 4] == "-n" and argv.count("--hyperparams") == 1 and argv.count("-conf") == 1
    argv = zoo.build_argv(
        "train",
        ["--algo", "dvl", "-conf", paper, "--method", "cadrl", "--env", ENV_ID, "--hyperparams=policy:'LSTMRLPolicy'"],
    )
    assert argv[argv.index("--hyperparams") + 1 :][:2] == [f"env_kwargs:{CADRL_ENV!r}", "policy:'LSTMRLPolicy'"]
    for bad in (["--algo", "ppo", "--method", "cadrl"], ["--algo", "dvl", "--method", "orca"]):
        with pytest.raises(ValueError, match="--method"):
            zoo.build_argv("train", bad)
    with pytest.raises(ValueError, match="train option"):
        zoo.build_argv("enjoy", ["--algo", "dvl", "--method", "cadrl"])
    assert zoo.run("train", ["--algo", "ppo", "--method", "lstm_rl"]) == 2


def test_optimize_defaults_to_sqlite(tmp_path):
    argv = zoo.build_argv(
        "train", ["--algo", "dvl", "--method", "cadrl", "--env", ENV_ID, "-f", str(tmp_path), "--optimize"]
    )
    assert argv[argv.index("--storage") + 1] == f"sqlite:///{tmp_path}/optuna.db"
    assert argv[argv.index("--study-name") + 1] == "dvl_cadrl-CrowdNav-CircleCrossing-v0"
    argv = zoo.build_argv(
        "train",
        [
            "--algo",
            "dvl",
            "--env",
            ENV_ID,
            "-conf",
            zoo.default_config("dvl_paper"),
            "--method",
            "lstm_rl",
            "--trial-id",
            "3",
        ],
    )
    assert argv[argv.index("--storage") + 1] == f"sqlite:///{os.path.abspath('logs')}/optuna.db"
    assert argv[argv.index("--study-name") + 1] == "dvl_paper-lstm_rl-CrowdNav-CircleCrossing-v0"
    argv = zoo.build_argv(
        "train", ["--algo", "ppo", "--env", ENV_ID, "-optimize", "--storage", "x.log", "--study-name", "s"]
    )
    assert argv.count("--storage") == 1 and argv.count("--study-name") == 1
    argv = zoo.build_argv("train", ["--algo", "dvl", "--env", ENV_ID, "--optimize", "--storage=postgresql://u@h/db"])
    if zoo._only_psycopg2():  # SQLAlchemy >= 2.1 would use psycopg 3 for a bare postgresql://
        assert "--storage=postgresql+psycopg2://u@h/db" in argv
    assert argv[argv.index("--study-name") + 1] == "dvl-CrowdNav-CircleCrossing-v0"


def test_method_configs_are_generated_from_dvl_yml():
    """dvl_<method>.yml == dvl.yml with the method's changes (one source of the fast recipe)."""
    assert zoo.write_method_configs(check=True) == [], "stale: run `python -m sb3_crowd.zoo configs`"
    with open(zoo.default_config("dvl")) as f:
        base = yaml.safe_load(f)
    for method in METHODS:
        with open(zoo.default_config("dvl", method)) as f:
            table = yaml.safe_load(f)
        ids = OBSTACLE_ENV_IDS if method in OBSTACLE_METHODS else list(base)  # its extractor needs obstacles
        assert table == {env_id: apply_method(base[env_id], method) for env_id in ids}
        for env_id in table:  # what sb3-crowd train --policy reads is the same entry
            assert load_hyperparameters("dvl", env_id, method=method) == table[env_id]
            assert table[env_id]["policy"] == METHODS[method]["policy"]
    with open(zoo.default_config("dvl", "cadrl")) as f:
        assert all(e["env_kwargs"] == CADRL_ENV for e in yaml.safe_load(f).values())
    paper = load_hyperparameters("dvl", ENV_ID, "paper", method="cadrl")
    assert paper["env_kwargs"] == CADRL_ENV and paper["optimizer"] == "sgd" and paper["policy"] == "CADRLPolicy"


def test_entries_cover_the_registered_env_ids():
    for (name, method), path in _entry_files().items():
        with open(path) as f:
            table = yaml.safe_load(f)
        if name == "dvl_paper":  # the paper's settings only (Tables I and II)
            assert set(table) == {"CrowdNav/CircleCrossing-v0", "CrowdNav/CircleCrossingVisible-v0"}
        elif method in OBSTACLE_METHODS:
            assert sorted(table) == OBSTACLE_ENV_IDS, path
        else:
            assert sorted(table) == ENV_IDS, path


def test_every_entry_builds_in_rl_zoo3(tmp_path, capsys):
    """rl-zoo3's ExperimentManager reads each (file, env id) entry and builds env and model."""
    import numpy as np
    from rl_zoo3.exp_manager import ExperimentManager

    from crowd_sim.env import env_config

    zoo.register()
    for (name, method), path in _entry_files().items():
        algo = name.split("_")[0]
        path = zoo.conf_for_rl_zoo3(path, str(tmp_path), algo=algo)  # the bc_* keys (and averaging) as callbacks
        with open(path) as f:
            env_ids = list(yaml.safe_load(f))
        extra = {"policy": METHODS[method]["policy"]} if name == "dvl_paper" else {}
        if name == "dvl_paper" and "env_kwargs" in METHODS[method]:
            extra["env_kwargs"] = METHODS[method]["env_kwargs"]
        for env_id in env_ids:
            manager = ExperimentManager(
                argparse.Namespace(),
                algo,
                env_id,
                str(tmp_path),
                config=path,
                verbose=0,
                hyperparams={"n_envs": 1, **extra},
                seed=0,
                device="cpu",
            )
            model, _ = manager.setup_experiment()
            env = model.get_env()
            action, _ = model.predict(env.reset(), deterministic=True)
            assert np.shape(action) == (1,)
            if algo == "dvl":
                assert type(model.policy).__name__ == ENTRIES[(name, method)]
                config = env.get_attr("config")[0]
                # CADRL trains with one human (its env_kwargs), the others with the env's crowd
                # (Mixed-v0 draws its own 0-5 humans; LargeCrowd-v0 has 50)
                own = env_config(env_id)
                want = (1, 5) if method == "cadrl" else (own.human_num, own.max_humans)
                assert (config.human_num, config.max_humans) == want, (name, method, env_id)
            env.close()
    capsys.readouterr()


@pytest.mark.parametrize("name, method, env_id", _grid())
def test_train_then_enjoy(name, method, env_id, tmp_path, capsys):
    """Each shipped (file, method) through the bridge: train a few hundred steps, then enjoy."""
    algo = name.split("_")[0]
    n, hyperparams = OVERRIDES[algo]
    if name == "dvl" and method == "lm_sarl":  # rl-zoo3's own -conf with the method's file
        select = ["-conf", zoo.default_config("dvl", method)]
    elif name == "dvl_paper":
        select = ["-conf", zoo.default_config(name), "--method", method]
    else:
        select = ["--method", method]
    logdir, env_dir = str(tmp_path), env_id.replace("/", "-")  # rl-zoo3's folder name of the env id
    rc = zoo.run(
        "train",
        [
            "--algo",
            algo,
            "--env",
            env_id,
            "-n",
            str(n),
            "-f",
            logdir,
            "--seed",
            "0",
            "--num-threads",
            "1",
            "--eval-freq",
            "-1",
            *select,
            "--hyperparams",
            *hyperparams,
        ],
    )
    assert rc == 0
    run_dir = os.path.join(logdir, algo, f"{env_dir}_1")
    model_path = os.path.join(run_dir, f"{env_dir}.zip")
    assert os.path.isfile(model_path)
    with open(os.path.join(run_dir, env_dir, "config.yml")) as f:
        saved = dict(yaml.load(f, Loader=yaml.UnsafeLoader))
    if algo == "dvl":
        assert saved["il_episodes"] == 10 and saved["optimizer"] == ("sgd" if name == "dvl_paper" else "adam")
        assert saved["policy"] == ENTRIES[(name, method)]
        assert saved.get("env_kwargs") == (CADRL_ENV if method == "cadrl" else None)
    from rl_zoo3.utils import ALGOS

    model = ALGOS[algo].load(model_path, device="cpu")
    if algo == "dvl":
        assert type(model.policy).__name__ == ENTRIES[(name, method)]
        assert model.il_episodes == 10 and model.batch_size == 16 and model.n_envs == 2
        assert model.observation_space["humans"].shape[0] == 5  # CADRL too: max_humans 5
        # dvl.yml: 'lin_1e-3' (rl-zoo3's linear schedule); dvl_paper.yml: constant 1e-3
        assert model.lr_schedule(0.5) == pytest.approx(1e-3 if name == "dvl_paper" else 0.5e-3)
        assert model.num_timesteps >= n
    else:
        extractor = model.policy.q_net.features_extractor if algo == "dqn" else model.policy.features_extractor
        assert type(extractor).__name__ == ENTRIES[(name, method)]
    if algo == "ppo":  # the bridge's callbacks ran the cloning, from the --hyperparams bc_* values
        out = capsys.readouterr().out
        assert "ORCA cloning: " in out and "and 1 DAgger rounds" in out
        (cloning,) = [c["sb3_crowd.model_free.ORCACloning"] for c in saved["callback"] if "ORCACloning" in str(c)]
        assert cloning["bc_episodes"] == 4 and cloning["env_id"] == env_id
    capsys.readouterr()
    # rl-zoo3's enjoy replays the training env_kwargs; CADRL is then watched among five humans
    five = ["--env-kwargs", "human_num:5"] if method == "cadrl" else []
    rc = zoo.run(
        "enjoy",
        [
            "--algo",
            algo,
            "--env",
            env_id,
            "-f",
            logdir,
            "-n",
            "120",
            "--no-render",
            "--num-threads",
            "1",
            "--seed",
            "0",
            *five,
        ],
    )
    assert rc == 0
    out = capsys.readouterr().out
    assert "Episode Length" in out  # at least one episode finished (timeouts at 97 steps)


def test_the_bridge_runs_the_cloning_keys_as_callbacks_for_rl_zoo3(tmp_path, capsys):
    from rl_zoo3.utils import get_callback_list

    from sb3_crowd.model_free import CriticWarmUp, ORCACloning

    conf = tmp_path / "ppo.yml"
    conf.write_text(
        f"{ENV_ID}: &ppo\n  policy: 'MultiInputPolicy'\n  n_timesteps: !!float 1e3\n  bc_episodes: 50\n"
        "  bc_dagger_rounds: 2\n  bc_critic_steps: 500\n  env_kwargs: {progress_reward_factor: 1.0}\n"
        "CrowdNav/Mixed-v0:\n  <<: *ppo\n  bc_critic_steps: 0\n"
    )
    zoo.check_conf(["--algo", "ppo", "--env", ENV_ID, "-conf", str(conf)])  # the user's file passes the check
    argv = zoo.argv_for_rl_zoo3(["--algo", "ppo", "--env", ENV_ID, "-conf", str(conf), "-f", str(tmp_path / "logs")])
    copy = argv[argv.index("-conf") + 1]
    assert copy != str(conf) and "run as the callbacks sb3_crowd.model_free.ORCACloning" in capsys.readouterr().err
    with open(copy) as f:
        table = yaml.safe_load(f)
    cloning = dict(bc_episodes=50, bc_dagger_rounds=2, env_kwargs={"progress_reward_factor": 1.0})
    assert table[ENV_ID] == {
        "policy": "MultiInputPolicy",
        "n_timesteps": 1000.0,
        "env_kwargs": {"progress_reward_factor": 1.0},
        "callback": [
            {"sb3_crowd.model_free.ORCACloning": dict(env_id=ENV_ID, **cloning)},
            {"sb3_crowd.model_free.CriticWarmUp": {"steps": 500}},
        ],
    }
    # no warm-up without its steps; each entry's demonstrations come from its own env id
    assert table["CrowdNav/Mixed-v0"]["callback"] == [
        {"sb3_crowd.model_free.ORCACloning": dict(env_id="CrowdNav/Mixed-v0", **cloning)}
    ]
    # rl-zoo3 builds the callbacks from the entry, in order: cloning first, then the warm-up
    built = get_callback_list({"callback": table[ENV_ID]["callback"]})
    assert [type(c) for c in built] == [ORCACloning, CriticWarmUp]
    assert built[0].bc["bc_episodes"] == 50 and built[0].bc["bc_dagger_rounds"] == 2 and built[1].steps == 500
    # DVL's final planning factor and the entry's patience are sb3-crowd train's only (DVL's
    # constructor has no such arguments)
    dvl = zoo.default_config("dvl")
    visible = load_hyperparameters("dvl", "CrowdNav/CircleCrossingVisible-v0", dvl)
    assert visible["final_planning_discomfort_factor"] == 8.0 and visible["patience"] == 0
    with open(zoo.conf_for_rl_zoo3(dvl, str(tmp_path / "dvl"))) as f:
        stripped = yaml.safe_load(f)["CrowdNav/CircleCrossingVisible-v0"]
    assert "final_planning_discomfort_factor" not in stripped and "patience" not in stripped
    assert "callback" not in stripped
    # a file without them is passed on as it is
    plain = [
        "--algo",
        "dvl",
        "-conf",
        os.path.join(os.path.dirname(zoo.default_config("dvl")), "dvl_paper.yml"),
        "-f",
        str(tmp_path),
    ]
    assert zoo.argv_for_rl_zoo3(plain) == plain


def test_register():
    zoo.register()
    import rl_zoo3.exp_manager
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_SAMPLER
    from rl_zoo3.utils import ALGOS

    from sb3_crowd import DVL, SARLExtractor

    assert ALGOS["dvl"] is DVL and "dvl" in HYPERPARAMS_SAMPLER
    kwargs = eval("dict(features_extractor_class=SARLExtractor)", vars(rl_zoo3.exp_manager))
    assert kwargs["features_extractor_class"] is SARLExtractor
    assert hasattr(rl_zoo3.exp_manager.ExperimentManager.read_hyperparameters, "__wrapped__")  # --trial-id 0


def test_optimize_samplers_keep_the_extractor():
    import optuna
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_SAMPLER

    from sb3_crowd import SARLExtractor

    zoo.register()
    args = {"using_her_replay_buffer": False, "her_kwargs": {}}
    trial = optuna.create_study().ask()
    dvl = HYPERPARAMS_SAMPLER["dvl"](trial, 81, 1, args)
    assert "policy_kwargs" not in dvl and "policy" not in dvl

    class Manager:  # what the sampler wrappers read: the YAML's preprocessed hyperparameters
        _hyperparams = {"policy_kwargs": dict(features_extractor_class=SARLExtractor)}

    zoo._ACTIVE_MANAGER[:] = [Manager()]
    try:
        for algo in ("ppo", "dqn"):
            sampled = HYPERPARAMS_SAMPLER[algo](optuna.create_study().ask(), 81, 2, args)
            assert sampled["policy_kwargs"]["features_extractor_class"] is SARLExtractor
            assert "net_arch" in sampled["policy_kwargs"]
    finally:
        zoo._ACTIVE_MANAGER.clear()


def test_cli_zoo_subcommand(tmp_path):
    from sb3_crowd.cli import build_parser

    args = build_parser().parse_args(["zoo", "enjoy", "--algo", "dvl", "--env", ENV_ID, "-f", str(tmp_path)])
    assert args.zoo_command == "enjoy" and args.zoo_args == ["--algo", "dvl", "--env", ENV_ID, "-f", str(tmp_path)]
    args = build_parser().parse_args(["zoo", "train", "--algo", "dvl", "--method", "cadrl", "--env", ENV_ID])
    assert args.zoo_args == ["--algo", "dvl", "--method", "cadrl", "--env", ENV_ID]
    assert not glob.glob(str(tmp_path / "*"))
