"""sb3_crowd.visualize and the render / plot-training commands: files written and read back, errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch as th

import crowd_sim  # noqa: F401
from crowd_sim.config import CrowdNavConfig
from sb3_crowd import DVL
from sb3_crowd.baselines import ORCAPolicy
from sb3_crowd.cli import main
from sb3_crowd.vec_env import make_crowd_vec_env
from sb3_crowd.visualize import (
    animation_frames,
    load_training_log,
    plot_value_map,
    policy_attention,
    q_values,
    run_episode,
    save_animation,
    save_value_map,
)

ENV_ID = "CrowdNav/CircleCrossing-v0"


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    th.set_num_threads(1)
    model = DVL(
        "SARLPolicy", make_crowd_vec_env(ENV_ID, n_envs=4, seed=0), il_episodes=20, il_epochs=2, seed=0, device="cpu"
    )
    model.learn(100)
    path = tmp_path_factory.mktemp("model") / "tiny.zip"
    model.save(path)
    return str(path)


@pytest.fixture(scope="module")
def model(model_path):
    return DVL.load(model_path, device="cpu")


@pytest.fixture(scope="module")
def trace(model):
    return run_episode(model, ENV_ID, case=1, label="tiny")


def _run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


# -- episodes and attention ---------------------------------------------------------------------
def test_run_episode_records_states_actions_and_current_attention(model, trace):
    n = len(trace)
    assert n >= 2 and len(trace.actions) == n - 1 and len(trace.obs) == n
    assert trace.event in ("success", "collision", "timeout")
    assert trace.robot_pos.shape == (n, 2) and trace.human_pos.shape == (n, 5, 2)
    np.testing.assert_allclose(trace.robot_pos[0], [0.0, -4.0])
    np.testing.assert_allclose(trace.time, np.arange(n) * 0.25)
    assert trace.attention.shape == (n, 5)
    np.testing.assert_allclose(trace.attention.sum(axis=1), 1.0, atol=1e-5)
    # "current": the extractor's weights on the observation itself (not on the 81 lookahead states)
    k = min(3, n - 1)
    obs_t, _ = model.policy.obs_to_tensor(trace.obs[k])
    extractor = model.policy.value_net.features_extractor
    with th.no_grad():
        extractor(obs_t)
    np.testing.assert_allclose(trace.attention[k], extractor.attention_weights[0].numpy(), atol=1e-6)
    # the recorded actions are what the model picks in those states
    a, _ = model.predict(trace.obs[k], deterministic=True)
    assert int(a) == int(trace.actions[k])


def test_chosen_attention_is_the_lookahead_state_of_the_action(model, trace):
    obs = trace.obs[2]
    action, _ = model.predict(obs, deterministic=True)
    chosen = policy_attention(model, obs, "chosen", int(action))
    assert chosen.shape == (5,) and abs(chosen.sum() - 1) < 1e-5
    current = policy_attention(model, obs, "current")
    assert current.shape == (5,) and not np.allclose(chosen, current, atol=0)  # different states, different weights
    assert policy_attention(ORCAPolicy(), obs) is None


def test_orca_episode_has_no_attention_and_frames_no_numbers():
    from sb3_crowd.visualize import resolve_policy

    spec = resolve_policy("orca")
    assert spec.overrides == {"action_type": "velocity"} and spec.label == "ORCA"
    tr = run_episode(spec, ENV_ID, case=0)
    assert tr.attention is None and not tr.has_attention and tr.label == "ORCA"
    frames = animation_frames(tr, size=200)
    assert len(frames) == len(tr) and frames[0].shape == (200, 200, 3) and frames[0].dtype == np.uint8


def test_q_grid_layout_heading_by_speed():
    """Action 1 + 5 h + k is heading h (2πh/16) at speed k: the mesh cell (k, h) holds its Q."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    config = CrowdNavConfig()
    fig = Figure()
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="polar")
    h, k = 6, 3
    q = np.zeros(81)
    q[1 + 5 * h + k] = 1.0
    mesh = plot_value_map(ax, q, config, chosen=1 + 5 * h + k)
    grid = np.asarray(mesh.get_array()).reshape(5, 16)  # [speed, heading]
    assert np.unravel_index(np.argmax(grid), grid.shape) == (k, h)
    star = ax.lines[-1]
    np.testing.assert_allclose(star.get_xdata()[0], 2 * np.pi * h / 16)
    with pytest.raises(ValueError, match="81 Q values"):
        plot_value_map(ax, np.zeros(80), config)


def test_value_map_api(model, trace, tmp_path):
    out = tmp_path / "vm.png"
    info = save_value_map(model, trace, 1, out)
    assert out.stat().st_size > 1000
    q = q_values(model, trace.obs[1])
    np.testing.assert_allclose(info["q"], q)
    assert info["chosen"] == int(trace.actions[1]) == int(np.argmax(q))
    with pytest.raises(ValueError, match="outside the episode"):
        save_value_map(model, trace, len(trace) + 3, tmp_path / "x.png")
    with pytest.raises(ValueError, match="DVL value policy"):
        q_values(ORCAPolicy(), trace.obs[0])


# -- the render command ---------------------------------------------------------------------------
def test_render_png(model_path, tmp_path, capsys):
    import matplotlib.image as mpimg

    out = tmp_path / "traj.png"
    code, stdout, err = _run(capsys, "render", "--model", model_path, "--case", "2", "--out", str(out))
    assert code == 0, err
    assert "test case 2" in stdout and str(out) in stdout
    img = mpimg.imread(out)
    assert img.ndim == 3 and min(img.shape[:2]) > 200


def test_render_gif_has_one_frame_per_state(model_path, tmp_path, capsys):
    from PIL import Image

    out = tmp_path / "ep.gif"
    code, _, err = _run(capsys, "render", "--model", model_path, "--case", "1", "--out", str(out), "--size", "160")
    assert code == 0, err
    tr = run_episode(DVL.load(model_path, device="cpu"), ENV_ID, case=1)
    with Image.open(out) as im:
        assert im.size == (160, 160)
        assert im.n_frames == len(tr)
    assert out.stat().st_size < 1_000_000


def test_render_mp4_reads_back(trace, tmp_path):
    imageio = pytest.importorskip("imageio.v2")
    pytest.importorskip("imageio_ffmpeg")
    out = tmp_path / "ep.mp4"
    save_animation(trace, out, size=240)
    reader = imageio.get_reader(str(out))
    frames = [f for f in reader]
    reader.close()
    assert frames[0].shape == (240, 240, 3)
    assert len(frames) >= len(trace)  # + one second held on the last frame


@pytest.mark.parametrize(
    "missing, named", [(("imageio_ffmpeg",), "imageio-ffmpeg"), (("imageio", "imageio.v2"), "imageio")]
)
def test_mp4_without_the_video_extra_names_it(missing, named, tmp_path, capsys, monkeypatch):
    for name in missing:
        monkeypatch.setitem(sys.modules, name, None)  # `import name` now raises ImportError
    out = tmp_path / "ep.mp4"
    code, _, err = _run(capsys, "render", "--model", "orca", "--case", "0", "--out", str(out))
    assert code == 2
    assert 'pip install "sb3-crowd[video]"' in err and f"needs {named} " in err
    assert not out.exists()


def test_render_value_map_and_compare(model_path, tmp_path, capsys):
    import matplotlib.image as mpimg

    vm = tmp_path / "vm.png"
    code, _, err = _run(capsys, "render", "--model", model_path, "--case", "0", "--value-map", "1", "--out", str(vm))
    assert code == 0, err
    assert mpimg.imread(vm).shape[1] > mpimg.imread(vm).shape[0]  # scene + polar map side by side
    cmp = tmp_path / "cmp.png"
    code, stdout, err = _run(
        capsys, "render", "--compare", "orca", f"SARL={model_path}", "--case", "0", "--out", str(cmp)
    )
    assert code == 0, err
    assert "ORCA:" in stdout and "SARL:" in stdout
    img = mpimg.imread(cmp)
    assert img.shape[1] > 1.5 * img.shape[0]  # two panels in a row


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--model", "orca", "--case", "5000"], "unknown case 5000"),
        (["--model", "orca", "--case", "-1"], "unknown case -1"),
        (["--model", "orca", "--out-ext", ".avi"], ".png, .gif, .mp4"),
        (["--model", "no/such/model.zip"], "no model file"),
        (["--model", "not-a-shipped-model"], "no model file"),
        (["--model", "orca", "--value-map", "2"], "--value-map needs --model"),
        (["--model", "orca", "--env", "CrowdNav/Nope-v0"], "unknown env id"),
        (["--model", "dwa"], "no model file 'dwa'"),
        (["--policy", "dwa"], "unknown --policy"),
        (["--compare", "orca", "orca", "--out-ext", ".gif"], "comparison must end with .png"),
    ],
)
def test_render_bad_input(argv, message, tmp_path, capsys):
    ext = ".png"
    if "--out-ext" in argv:
        i = argv.index("--out-ext")
        ext = argv[i + 1]
        argv = argv[:i] + argv[i + 2 :]
    out = tmp_path / f"x{ext}"
    code, _, err = _run(capsys, "render", *argv, "--out", str(out))
    assert code == 2
    assert message in err and err.startswith("sb3-crowd render: error:")
    assert not out.exists()


def test_render_value_map_step_past_the_end(model_path, tmp_path, capsys):
    code, _, err = _run(capsys, "render", "--model", model_path, "--value-map", "500", "--out", str(tmp_path / "v.png"))
    assert code == 2 and "outside the episode" in err


def test_render_needs_a_policy(capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["render", "--out", str(tmp_path / "x.png")])
    assert exc.value.code == 2


_HEADLESS = """
import sys
from sb3_crowd.cli import main
rc = main(["render", "--model", "orca", "--case", "0", "--out", sys.argv[1]])
assert rc == 0, rc
assert "matplotlib.pyplot" not in sys.modules  # bare Agg figures only: no window, no plt.show()
print("OK")
"""


def test_render_headless_in_a_fresh_process(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MPLBACKEND")}
    env["OMP_NUM_THREADS"] = "1"
    out = tmp_path / "orca.gif"
    proc = subprocess.run(
        [sys.executable, "-c", _HEADLESS, str(out)], capture_output=True, text=True, env=env, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().endswith("OK") and out.stat().st_size > 1000


# -- training curves --------------------------------------------------------------------------------
POINTS = [
    dict(
        success_rate=0.5 + 0.1 * i,
        collision_rate=0.4 - 0.1 * i,
        timeout_rate=0.1,
        nav_time=None if i == 0 else 12.0 - i,
        reward=0.1 + 0.05 * i,
        timesteps=1000 * i,
        wall_clock=30.0 * (i + 1),
        episodes=10 * i,
    )
    for i in range(4)
]


def _jsonl_run(root):
    root.mkdir()
    with open(root / "validation.jsonl", "w") as f:
        for p in POINTS:
            f.write(json.dumps(p) + "\n")
    return root


def _csv_run(root):
    (root / "logs").mkdir(parents=True)
    cols = [
        "time/total_timesteps",
        "train/loss",
        "val/success_rate",
        "val/collision_rate",
        "val/nav_time",
        "val/reward",
        "val/wall_clock",
    ]
    lines = [",".join(cols)]
    for p in POINTS:
        lines.append(f"{p['timesteps'] + 50},0.1,,,,,")  # a training row without validation
        nav = "" if p["nav_time"] is None else p["nav_time"]
        lines.append(
            f"{p['timesteps']},0.1,{p['success_rate']},{p['collision_rate']},{nav},{p['reward']},{p['wall_clock']}"
        )
    (root / "logs" / "progress.csv").write_text("\n".join(lines) + "\n")
    return root


def _tb_run(root):
    from torch.utils.tensorboard import SummaryWriter

    (root / "logs").mkdir(parents=True)
    w = SummaryWriter(str(root / "logs"))
    for p in POINTS:
        for k in ("success_rate", "collision_rate", "reward", "wall_clock", "nav_time"):
            if p[k] is not None:
                w.add_scalar(f"val/{k}", p[k], p["timesteps"])
        w.add_scalar("train/loss", 0.1, p["timesteps"] + 50)
    w.close()
    return root


@pytest.mark.parametrize(
    "make, source", [(_jsonl_run, "validation.jsonl"), (_csv_run, "progress.csv"), (_tb_run, "logs")]
)
def test_training_curves_from_each_log_format(make, source, tmp_path, capsys):
    import matplotlib.image as mpimg

    run = make(tmp_path / "run")
    curve = load_training_log(run)
    assert source in curve["source"]
    np.testing.assert_allclose(curve["timesteps"], [0, 1000, 2000, 3000])
    np.testing.assert_allclose(curve["success_rate"], [0.5, 0.6, 0.7, 0.8], atol=1e-6)
    np.testing.assert_allclose(curve["wall_clock"], [30, 60, 90, 120], atol=1e-4)
    assert np.isnan(curve["nav_time"][0]) and curve["nav_time"][3] == pytest.approx(9.0)
    out = tmp_path / "curve.png"
    code, stdout, err = _run(capsys, "plot-training", str(run), "--out", str(out))
    assert code == 0, err
    assert "4 validation points" in stdout
    assert mpimg.imread(out).shape[1] > 500


def test_plot_training_errors(tmp_path, capsys):
    code, _, err = _run(capsys, "plot-training", str(tmp_path / "missing"), "--out", str(tmp_path / "c.png"))
    assert code == 2 and "no run directory" in err
    (tmp_path / "empty").mkdir()
    code, _, err = _run(capsys, "plot-training", str(tmp_path / "empty"), "--out", str(tmp_path / "c.png"))
    assert code == 2 and "no validation curve" in err
    run = _jsonl_run(tmp_path / "run")
    code, _, err = _run(capsys, "plot-training", str(run), "--out", str(tmp_path / "c.gif"))
    assert code == 2 and ".png" in err
    code, _, err = _run(capsys, "plot-training", str(run), str(run), "--labels", "a", "--out", str(tmp_path / "c.png"))
    assert code == 2 and "labels" in err
