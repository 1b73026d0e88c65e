"""Frames of the crowd world: every id in rgb_array, agents where the state says, speed, video, headless."""

from __future__ import annotations

import os
import subprocess
import sys
import time
import warnings

import gymnasium as gym
import numpy as np
import pytest

import crowd_sim
from crowd_sim.env import CrowdNavEnv, CrowdNavVectorEnv
from crowd_sim.render import (
    FRAME_SIZE,
    GOAL_COLOR,
    HUMAN_COLORS,
    ROBOT_COLOR,
    FrameRenderer,
    TraceRecorder,
    attention_colors,
    hex_to_rgb,
    human_color,
    plot_scene,
    plot_trajectory,
)

ENV_IDS = sorted(crowd_sim.ENV_IDS)
GO = 25  # heading pi/2 at full speed


def _inside_frame(rc, size=FRAME_SIZE):
    return 0 <= rc[0] < size and 0 <= rc[1] < size


def _agent_checks(renderer, world, w=0, attention=None):
    """(pixel, expected colour, what) for the robot's centre and a point inside each human's disc.

    A human is probed 0.6 r above its centre (its slot number is drawn at the centre); points
    covered by another agent's disc are skipped; a disc under 8 px in radius (a large arena) is
    checked for its colour anywhere inside it.
    """
    discs = [(world.robot_pos[w], world.robot_radius[w])] + [
        (world.human_pos[w, i], world.human_radius[w, i]) for i in np.flatnonzero(world.human_mask[w])
    ]
    checks = [(renderer.to_pixel(*world.robot_pos[w]), hex_to_rgb(ROBOT_COLOR), "robot")]
    shades = None if attention is None else attention_colors(attention, world.human_mask[w])
    for i in np.flatnonzero(world.human_mask[w]):
        x, y = world.human_pos[w, i]
        probe = np.array([x, y + 0.6 * world.human_radius[w, i]])
        others = [(p, r) for p, r in discs if not np.array_equal(p, world.human_pos[w, i])]
        if any(np.hypot(*(probe - p)) < r + 0.1 for p, r in others):
            continue
        expected = hex_to_rgb(human_color(i)) if shades is None else np.round(shades[i, :3] * 255).astype(np.uint8)
        radius_px = abs(renderer.to_pixel(x, y)[0] - renderer.to_pixel(x, y + world.human_radius[w, i])[0])
        if radius_px < 8:  # a large arena's small disc: its colour somewhere inside it (number, rim)
            checks.append((renderer.to_pixel(x, y), expected, f"human {i}", max(radius_px - 1, 1)))
        else:
            checks.append((renderer.to_pixel(*probe), expected, f"human {i}"))
    return [c for c in checks if _inside_frame(c[0], renderer.size)]


def _assert_agents_drawn(frame, renderer, world, w=0, attention=None, atol=0):
    checks = _agent_checks(renderer, world, w, attention)
    assert len(checks) >= 2, "nothing to check"
    for (row, col), expected, what, *window in checks:
        if window:  # any pixel of the small disc
            k = window[0]
            patch = frame[max(row - k, 0) : row + k + 1, max(col - k, 0) : col + k + 1].astype(int)
            assert (np.abs(patch - expected.astype(int)).max(-1) <= atol).any(), f"{what}: colour not in its disc"
            continue
        got = frame[row, col].astype(int)
        assert np.abs(got - expected.astype(int)).max() <= atol, (
            f"{what}: pixel {got} at {(row, col)}, expected {expected}"
        )


def test_palette_is_distinct():
    colours = [hex_to_rgb(c).astype(int) for c in (ROBOT_COLOR, GOAL_COLOR, "#ffffff", *HUMAN_COLORS)]
    for a in range(len(colours)):
        for b in range(a + 1, len(colours)):
            assert np.abs(colours[a] - colours[b]).sum() > 60, (a, b)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_every_id_renders_rgb_array_with_agents_where_the_state_says(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(options={"split": "test", "case": 4})
    base = env.unwrapped
    frames = [env.render()]
    for _ in range(6):
        _, _, term, trunc, _ = env.step(GO)
        frames.append(env.render())
        if term or trunc:
            break
    for f in frames:
        assert isinstance(f, np.ndarray) and f.dtype == np.uint8 and f.shape == (FRAME_SIZE, FRAME_SIZE, 3)
    assert not np.array_equal(frames[0], frames[-1])
    _assert_agents_drawn(frames[-1], base._renderer, base.world)
    env.close()


def test_agents_at_projected_pixels_over_an_episode_and_with_attention():
    env = CrowdNavEnv(render_mode="rgb_array", human_num=7)
    env.reset(options={"split": "test", "case": 11})
    renderer = FrameRenderer(env.config)
    rng = np.random.default_rng(0)
    stale = renderer.draw(env.world)
    for _ in range(4):
        env.step(GO)
    with pytest.raises(AssertionError):  # the checks see that agents have moved
        _assert_agents_drawn(stale, renderer, env.world)
    for _step in range(30):
        frame = renderer.draw(env.world)
        _assert_agents_drawn(frame, renderer, env.world)
        att = rng.dirichlet(np.ones(7))
        frame = renderer.draw(env.world, attention=att)
        _assert_agents_drawn(frame, renderer, env.world, attention=att, atol=1)
        _, _, term, trunc, _ = env.step(int(rng.integers(0, 81)))
        if term or trunc:
            break


def test_attention_shades_follow_the_weights():
    shades = attention_colors(np.array([0.1, 0.6, 0.3, 0.0]), np.array([True, True, True, False]))
    lum = shades[:, :3] @ np.array([0.299, 0.587, 0.114])
    assert lum[1] < lum[2] < lum[0]  # darker = more attention
    np.testing.assert_allclose(attention_colors(np.zeros(3)), attention_colors(np.zeros(3)))  # no NaN, no crash


def test_blitting_gives_the_same_frames_as_full_redraws_and_other_sizes_map_pixels():
    env = CrowdNavEnv(human_num=5)
    env.reset(options={"split": "test", "case": 1})
    for _ in range(5):
        env.step(GO)
    fast, slow = FrameRenderer(env.config, blit=True), FrameRenderer(env.config, blit=False)
    att = np.array([0.1, 0.5, 0.2, 0.15, 0.05])
    for kw in ({}, {"attention": att}, {}):
        np.testing.assert_array_equal(fast.draw(env.world, **kw), slow.draw(env.world, **kw))
    for size in (240, 320, 401):
        small = FrameRenderer(env.config, size=size)
        frame = small.draw(env.world)
        assert frame.shape == (size, size, 3)
        _assert_agents_drawn(frame, small, env.world)


def test_frame_time_is_low():
    env = CrowdNavEnv(render_mode="rgb_array")
    env.reset(options={"split": "test", "case": 0})
    env.render()
    times = []
    for _ in range(3):
        start = time.perf_counter()
        for _ in range(30):
            _, _, term, trunc, _ = env.step(GO)
            if term or trunc:
                env.reset()
            env.render()
        times.append((time.perf_counter() - start) / 30 * 1000)
    # ~3 ms on an idle core; generous bound for loaded CI machines
    assert min(times) < 40, f"{min(times):.1f} ms per step + frame"


def test_vector_env_frames_are_one_per_world():
    venv = CrowdNavVectorEnv(num_envs=3, render_mode="rgb_array")
    venv.reset(options={"split": "test", "cases": [0, 1, 2]})
    venv.step(np.full(3, GO))
    frames = venv.render()
    assert frames.shape == (3, FRAME_SIZE, FRAME_SIZE, 3) and frames.dtype == np.uint8
    for w in range(3):
        _assert_agents_drawn(frames[w], venv._renderer, venv.world, w)
    venv.close()


def test_human_mode_under_agg_draws_without_a_window():
    import matplotlib

    matplotlib.use("Agg", force=True)
    env = gym.make("CrowdNav/SquareCrossing-v0", render_mode="human")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env.reset(options={"split": "test", "case": 0})
        env.step(GO)
        assert env.render() is None
    env.close()


def test_record_video_wrapper(tmp_path):
    pytest.importorskip("moviepy")  # gymnasium's RecordVideo writes with moviepy
    from gymnasium.wrappers import RecordVideo

    folder = tmp_path / "videos"
    env = RecordVideo(
        gym.make("CrowdNav/CircleCrossing-v0", render_mode="rgb_array"),
        str(folder),
        episode_trigger=lambda e: True,
        disable_logger=True,
    )
    env.reset(options={"split": "test", "case": 0})
    for _ in range(5):
        env.step(GO)
    env.close()
    videos = list(folder.glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000


def test_trajectory_and_scene_plots_write_readable_pngs(tmp_path):
    import matplotlib.image as mpimg
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    env = CrowdNavEnv()
    env.reset(options={"split": "test", "case": 2})
    rec = TraceRecorder(env.config, label="go")
    for _ in range(20):
        rec.add(env.world, attention=np.full(5, 0.2))
        _, _, term, trunc, info = env.step(GO)
        if term or trunc:
            break
    rec.add(env.world)
    trace = rec.finish(event=info["event"])
    assert len(trace) == trace.human_pos.shape[0] and trace.attention.shape == (len(trace), 5)
    assert np.isnan(trace.attention[-1]).all() and trace.has_attention
    fig = Figure(figsize=(8, 4))
    FigureCanvasAgg(fig)
    plot_trajectory(fig.add_subplot(1, 2, 1), trace)
    plot_scene(fig.add_subplot(1, 2, 2), trace, 5)
    out = tmp_path / "t.png"
    fig.savefig(out)
    img = mpimg.imread(out)
    assert img.ndim == 3 and img.shape[0] > 100


_HEADLESS = """
import sys
import gymnasium as gym
import crowd_sim
for env_id in sorted(crowd_sim.ENV_IDS):
    for mode in ("rgb_array", "human"):
        env = gym.make(env_id, render_mode=mode)
        env.reset(options={"split": "test", "case": 0})
        env.step(25)
        frame = env.render()
        if mode == "rgb_array":
            assert frame.shape == (480, 480, 3) and str(frame.dtype) == "uint8", frame.shape
        else:
            assert frame is None
        env.close()
import matplotlib
print("OK", matplotlib.get_backend())
"""


@pytest.mark.parametrize("backend", [None, "Agg"], ids=["MPLBACKEND-unset", "MPLBACKEND-Agg"])
def test_headless_in_a_fresh_process(backend):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MPLBACKEND")}
    if backend:
        env["MPLBACKEND"] = backend
    proc = subprocess.run([sys.executable, "-c", _HEADLESS], capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split()[0] == "OK"
    assert proc.stdout.split()[1].lower() == "agg"
