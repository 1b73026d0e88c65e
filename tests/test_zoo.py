"""The rl-zoo3 bridge (sb3_crowd.zoo): train every shipped YAML entry briefly, then enjoy it."""

import glob
import os

import pytest
import yaml

pytest.importorskip("rl_zoo3")

from sb3_crowd import zoo  # noqa: E402

ENV_ID = "CrowdNav/CircleCrossing-v0"
ENV_DIR = ENV_ID.replace("/", "-")  # rl-zoo3's folder name of the env id

#: Tiny overrides per algo (rl-zoo3's --hyperparams KEY:VALUE syntax), a few hundred steps.
OVERRIDES = {
    "dvl": (200, ["il_episodes:10", "il_epochs:1", "n_envs:2", "batch_size:16"]),
    "ppo": (256, ["n_envs:2", "n_steps:64", "batch_size:32", "n_epochs:1"]),
    "dqn": (200, ["n_envs:2", "batch_size:16", "learning_starts:50"]),
    "dvl_paper": (200, ["il_episodes:10", "il_epochs:1", "n_envs:2", "batch_size:16"]),
}


def test_default_config_and_argv():
    for algo in ("dvl", "ppo", "dqn"):
        path = zoo.default_config(algo)
        assert path is not None and path.endswith(f"{algo}.yml")
        with open(path) as f:
            table = yaml.safe_load(f)
        assert ENV_ID in table
    assert zoo.default_config("a2c") is None
    argv = zoo.build_argv("train", ["--algo", "dvl", "--env", ENV_ID])
    assert argv[argv.index("--gym-packages") + 1] == "crowd_sim"
    assert argv[argv.index("-conf") + 1] == zoo.default_config("dvl")
    argv = zoo.build_argv("train", ["--algo", "ppo", "-conf", "my.yml", "--gym-packages", "foo"])
    assert argv.count("-conf") == 1 and argv[argv.index("--gym-packages") + 1: ][:2] == ["crowd_sim", "foo"]
    assert "-conf" not in zoo.build_argv("enjoy", ["--algo", "dvl"])


def test_register():
    zoo.register()
    import rl_zoo3.exp_manager
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_SAMPLER
    from rl_zoo3.utils import ALGOS

    from sb3_crowd import DVL, SARLExtractor

    assert ALGOS["dvl"] is DVL and "dvl" in HYPERPARAMS_SAMPLER
    kwargs = eval("dict(features_extractor_class=SARLExtractor)", vars(rl_zoo3.exp_manager))
    assert kwargs["features_extractor_class"] is SARLExtractor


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


@pytest.mark.parametrize("entry", ["dvl", "dvl_paper", "ppo", "dqn"])
def test_train_then_enjoy(entry, tmp_path, capsys):
    """Each shipped YAML (zoo_configs/dvl.yml, dvl_paper.yml, ppo.yml, dqn.yml) for ENV_ID."""
    n, hyperparams = OVERRIDES[entry]
    algo = entry.split("_")[0]
    conf = ["-conf", zoo.default_config(entry)] if entry != algo else []  # else: the bridge's default
    logdir = str(tmp_path)
    rc = zoo.run("train", ["--algo", algo, "--env", ENV_ID, "-n", str(n), "-f", logdir, "--seed", "0",
                           "--num-threads", "1", "--eval-freq", "-1", *conf, "--hyperparams", *hyperparams])
    assert rc == 0
    run_dir = os.path.join(logdir, algo, f"{ENV_DIR}_1")
    model_path = os.path.join(run_dir, f"{ENV_DIR}.zip")
    assert os.path.isfile(model_path)
    with open(os.path.join(run_dir, ENV_DIR, "config.yml")) as f:
        saved = dict(yaml.load(f, Loader=yaml.UnsafeLoader))
    if algo == "dvl":
        assert saved["il_episodes"] == 10 and saved["optimizer"] == ("sgd" if entry == "dvl_paper" else "adam")
    from rl_zoo3.utils import ALGOS

    model = ALGOS[algo].load(model_path, device="cpu")
    if algo == "dvl":
        assert model.il_episodes == 10 and model.batch_size == 16 and model.n_envs == 2
        # dvl.yml: 'lin_1e-3' (rl-zoo3's linear schedule); dvl_paper.yml: constant 1e-3
        assert model.lr_schedule(0.5) == pytest.approx(1e-3 if entry == "dvl_paper" else 0.5e-3)
        assert model.num_timesteps >= n
    else:
        extractor = model.policy.q_net.features_extractor if algo == "dqn" else model.policy.features_extractor
        assert type(extractor).__name__ == "SARLExtractor"
    capsys.readouterr()
    rc = zoo.run("enjoy", ["--algo", algo, "--env", ENV_ID, "-f", logdir, "-n", "120", "--no-render",
                           "--num-threads", "1", "--seed", "0"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "Episode Length" in out  # at least one episode finished (timeouts at 97 steps)


def test_cli_zoo_subcommand(tmp_path):
    from sb3_crowd.cli import build_parser

    args = build_parser().parse_args(["zoo", "enjoy", "--algo", "dvl", "--env", ENV_ID, "-f", str(tmp_path)])
    assert args.zoo_command == "enjoy" and args.zoo_args == ["--algo", "dvl", "--env", ENV_ID, "-f", str(tmp_path)]
    assert not glob.glob(str(tmp_path / "*"))
