"""Looking at navigation policies: trajectories, animations with attention, value maps, curves.

Everything here draws on bare Agg figures (``matplotlib.figure.Figure``), never pyplot, so it runs
headless and never opens a window. The ``sb3-crowd render`` and ``sb3-crowd plot-training``
commands are thin wrappers around these functions::

    from sb3_crowd.visualize import run_episode, save_trajectory, save_animation, save_value_map
    model = load_model("runs/sarl/model.zip")
    trace = run_episode(model, "CrowdNav/CircleCrossing-v0", case=3, label="SARL")
    save_trajectory(trace, "traj.png")        # paper Fig. 5 (one panel)
    save_animation(trace, "episode.gif")      # attention as shade and numbers (paper's video)
    save_value_map(model, trace, 8, "vm.png")  # paper Fig. 7 (and Fig. 6's attention scene)

**What the attention shows.** A DVL value policy picks its action from V of the 81 lookahead
next states, so the extractor's ``attention_weights`` after ``predict`` are those of 81 imagined
states. :func:`policy_attention` instead recomputes SARL's attention for the *current*
observation (robot and humans now; ``attention="current"``, the default): the weights of V(s_t),
i.e. how the network weighs each human in the state the robot is in. ``attention="chosen"``
takes the weights of the lookahead state of the action actually taken (V(s'_{a*}), with the
humans' next states). Models without an attention extractor (ORCA, CADRL-style nets) get none.
"""

from __future__ import annotations

import csv
import glob
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Union

import numpy as np

from crowd_sim.config import SPLIT_SIZE, SPLITS, CrowdNavConfig
from crowd_sim.fields import ROBOT
from crowd_sim.render import (
    FRAME_SIZE,
    EpisodeTrace,
    FrameRenderer,
    TraceRecorder,
    plot_limits,
    plot_scene,
    plot_trajectory,
)
from sb3_crowd.evaluation import HEADLINE_KEYS, METRICS

#: File types of ``sb3-crowd render --out``.
IMAGE_EXTS = (".png",)
ANIMATION_EXTS = (".gif", ".mp4")
RENDER_EXTS = IMAGE_EXTS + ANIMATION_EXTS
#: File types of figures (training curves, value maps).
FIGURE_EXTS = (".png", ".pdf", ".svg")
VIDEO_EXTRA_HINT = 'pip install "sb3-crowd[video]"'
ATTENTION_MODES = ("current", "chosen", "none")


class VideoDependencyError(ImportError):
    """imageio / imageio-ffmpeg (the ``video`` extra) is missing for writing an MP4."""


# -- policies ----------------------------------------------------------------------------------
@dataclass
class PolicySpec:
    """A policy to run: the object with ``predict``, its label and the env fields it needs."""

    policy: Any
    label: str
    overrides: Dict[str, Any] = field(default_factory=dict)
    kind: str = "model"  # "model" or "orca"


def _label_of_path(spec: str) -> str:
    p = Path(spec)
    stem = p.stem if p.suffix == ".zip" else p.name
    if stem in ("model", "checkpoint", "best", "best_model") and p.parent.name:
        return p.parent.name
    return stem


def resolve_policy(spec: str, safety_space: float = 0.0, label: Optional[str] = None) -> PolicySpec:
    """``"orca"`` (the ORCA robot), a model path or a shipped model name; ``"LABEL=SPEC"`` names it.

    Raises ``FileNotFoundError`` for a model that does not exist, ``ValueError`` for a bad file.
    """
    spec = str(spec)
    if label is None and "=" in spec and not os.path.exists(spec):
        label, spec = spec.split("=", 1)
    if spec.lower() == "orca":
        from sb3_crowd.baselines import ORCAPolicy

        name = "ORCA" + (f" (safety {safety_space:g} m)" if safety_space else "")
        return PolicySpec(ORCAPolicy(safety_space=safety_space), label or name, {"action_type": "velocity"}, "orca")
    from sb3_crowd.models import load_model, model_env_kwargs

    model = load_model(spec, device="cpu")
    # SAC (velocity actions) is drawn in an env that takes velocities
    return PolicySpec(model, label or _label_of_path(spec), model_env_kwargs(model))


def _sb3_policy(policy: Any):
    """The SB3 ``BasePolicy`` of a model (or the policy itself), else ``None``."""
    inner = getattr(policy, "policy", policy)
    return inner if hasattr(inner, "obs_to_tensor") else None


def attention_extractor(policy: Any):
    """The features extractor whose ``attention_weights`` describe the humans (SARL), or ``None``."""
    inner = _sb3_policy(policy)
    if inner is None:
        return None
    candidates = []
    value_net = getattr(inner, "value_net", None)
    if value_net is not None:
        candidates.append(getattr(value_net, "features_extractor", None))
    candidates += [getattr(inner, "features_extractor", None), getattr(inner, "pi_features_extractor", None)]
    for c in candidates:
        if c is not None and hasattr(c, "attention_weights"):
            return c
    return None


def policy_attention(
    policy: Any, obs: Dict[str, np.ndarray], mode: str = "current", action: Optional[int] = None
) -> Optional[np.ndarray]:
    """Attention weights ``[H]`` of one observation (see the module docstring), or ``None``.

    ``mode="current"``: run the attention extractor on ``obs`` itself. ``mode="chosen"``: the
    weights of the lookahead state of ``action`` (call right after ``predict(obs)``; DVL only).
    """
    if mode not in ATTENTION_MODES:
        raise ValueError(f"attention mode must be one of {list(ATTENTION_MODES)}, got {mode!r}")
    extractor = attention_extractor(policy)
    if extractor is None or mode == "none":
        return None
    import torch as th

    if mode == "chosen":
        w = extractor.attention_weights
        n_actions = getattr(getattr(_sb3_policy(policy), "action_speed", None), "shape", [0])[0]
        if w is None or action is None or not n_actions or w.shape[0] != n_actions:
            raise ValueError("attention='chosen' needs a DVL value policy, right after predict() on one observation")
        return w[int(action)].cpu().numpy().astype(np.float64)
    inner = _sb3_policy(policy)
    obs_t, _ = inner.obs_to_tensor(obs)
    with th.no_grad():
        extractor(obs_t)
    return extractor.attention_weights[0].cpu().numpy().astype(np.float64)


def check_case(case: int, split: str = "test") -> None:
    """A clear ``ValueError`` for a reference case that does not exist."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {list(SPLITS)}, got {split!r}")
    if isinstance(case, bool) or not isinstance(case, (int, np.integer)):
        raise TypeError(f"case must be an int, got {case!r}")
    if not 0 <= int(case) < SPLIT_SIZE[split]:
        raise ValueError(f"unknown case {case}: split {split!r} has cases 0..{SPLIT_SIZE[split] - 1}")


def run_episode(
    policy: Any,
    env: Union[str, CrowdNavConfig] = "CrowdNav/CircleCrossing-v0",
    case: int = 0,
    split: str = "test",
    label: str = "",
    attention: str = "current",
    deterministic: bool = True,
    **overrides: Any,
) -> EpisodeTrace:
    """Run ``policy`` on reference case ``case`` of ``split`` to the episode's end; record it.

    ``policy``: anything with an SB3-style ``predict`` (a model, :class:`ORCAPolicy`) or a
    :class:`PolicySpec` (whose env overrides, e.g. ORCA's ``action_type="velocity"``, apply).
    Returns an :class:`~crowd_sim.render.EpisodeTrace` with the observations, actions and the
    attention of every state (``attention``: ``"current"``, ``"chosen"`` or ``"none"``).
    """
    from crowd_sim.env import CrowdNavEnv, env_config

    if isinstance(policy, PolicySpec):
        overrides = {**policy.overrides, **overrides}
        label = label or policy.label
        policy = policy.policy
    if not hasattr(policy, "predict"):
        raise TypeError(f"policy must have a predict(obs) method, got {type(policy).__name__}")
    check_case(case, split)
    config = env_config(env, **overrides)
    if attention not in ATTENTION_MODES:
        raise ValueError(f"attention must be one of {list(ATTENTION_MODES)}, got {attention!r}")
    has_attention = attention != "none" and attention_extractor(policy) is not None
    e = CrowdNavEnv(config=config)
    obs, _ = e.reset(options={"split": split, "case": int(case)})
    rec = TraceRecorder(config, label=label)
    event = "none"
    while True:
        action, _ = policy.predict(obs, deterministic=deterministic)
        att = None
        if has_attention:
            att = policy_attention(policy, obs, attention, action if attention == "chosen" else None)
        rec.add(e.world, 0, attention=att, obs=obs)
        rec.add_action(action)
        obs, _, terminated, truncated, info = e.step(action)
        if terminated or truncated:
            event = info["event"]
            break
    final_att = policy_attention(policy, obs, "current") if has_attention else None
    rec.add(e.world, 0, attention=final_att, obs=obs)
    e.close()
    return rec.finish(event=event, case=int(case), split=split)


# -- figures -----------------------------------------------------------------------------------
def new_figure(width: float, height: float, dpi: int = 110, **kwargs: Any):
    """A pyplot-free Agg figure (headless)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=dpi, **kwargs)
    FigureCanvasAgg(fig)
    return fig


def _check_ext(path: Union[str, Path], exts: Sequence[str], what: str) -> str:
    ext = Path(path).suffix.lower()
    if ext not in exts:
        raise ValueError(f"{what} must end with {', '.join(exts)}; got {str(path)!r}")
    return ext


def _save(fig, path: Union[str, Path], dpi: Optional[int] = None) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, bbox_inches="tight")


def save_trajectory(
    trace: EpisodeTrace, path: Union[str, Path], every: float = 1.0, label_every: Optional[float] = 1.0, dpi: int = 110
) -> None:
    """The paper's trajectory figure for one episode (PNG/PDF/SVG)."""
    _check_ext(path, FIGURE_EXTS, "trajectory figure")
    fig = new_figure(5.0, 5.0, dpi)
    plot_trajectory(fig.add_subplot(1, 1, 1), trace, every=every, label_every=label_every)
    _save(fig, path)


def save_comparison(
    traces: Sequence[EpisodeTrace],
    path: Union[str, Path],
    every: float = 1.0,
    label_every: Optional[float] = 2.0,
    dpi: int = 110,
) -> None:
    """The paper's Fig. 5: one test case, one panel per policy, side by side."""
    _check_ext(path, FIGURE_EXTS, "comparison figure")
    if not traces:
        raise ValueError("nothing to compare")
    n = len(traces)
    fig = new_figure(3.4 * n, 3.7, dpi, layout="constrained")
    axes = [fig.add_subplot(1, n, i + 1) for i in range(n)]
    limits = plot_limits(traces)
    for i, (ax, tr) in enumerate(zip(axes, traces)):
        plot_trajectory(ax, tr, every=every, label_every=label_every, legend=i == 0, limits=limits)
        if i:
            ax.set_ylabel("")
    t0 = traces[0]
    if t0.case is not None:
        env = "robot visible" if t0.config is not None and t0.config.robot_visible else "robot invisible"
        fig.suptitle(f"{t0.split} case {t0.case} ({env})", fontsize=10, y=1.04)
    _save(fig, path)


def animation_frames(
    trace: EpisodeTrace, size: int = FRAME_SIZE, attention: bool = True, note: Optional[str] = None
) -> List[np.ndarray]:
    """One ``uint8 [size, size, 3]`` frame per step: time, paths so far, attention shade + numbers."""
    renderer = FrameRenderer(trace.config, size=size)
    show = attention and trace.has_attention
    if note is None:
        note = "shade & numbers: attention of the current state" if show else ""
    frames = [renderer.draw_trace(trace, k, attention=show, note=note) for k in range(len(trace))]
    renderer.close()
    return frames


def write_gif(frames: Sequence[np.ndarray], path: Union[str, Path], fps: float, hold: float = 1.0) -> None:
    """An animated GIF with Pillow (a matplotlib dependency: no extra needed); loops forever."""
    from PIL import Image

    images = [
        Image.fromarray(f).quantize(colors=64, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
        for f in frames
    ]
    durations = [int(round(1000.0 / fps))] * len(images)
    durations[-1] += int(round(1000.0 * hold))  # pause on the last frame
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    images[0].save(path, save_all=True, append_images=images[1:], duration=durations, loop=0, optimize=True, disposal=1)


def _imageio_for_video():
    try:
        import imageio.v2 as imageio
    except ImportError as exc:
        raise VideoDependencyError(f"writing .mp4 needs imageio (the video extra): {VIDEO_EXTRA_HINT}") from exc
    try:
        import imageio_ffmpeg  # noqa: F401  (ships the ffmpeg binary that imageio's plugin runs)
    except ImportError as exc:
        raise VideoDependencyError(f"writing .mp4 needs imageio-ffmpeg (the video extra): {VIDEO_EXTRA_HINT}") from exc
    return imageio


def write_mp4(frames: Sequence[np.ndarray], path: Union[str, Path], fps: float, hold: float = 1.0) -> None:
    """An H.264 MP4 through imageio's ffmpeg plugin (the binary of the imageio-ffmpeg wheel)."""
    imageio = _imageio_for_video()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    frames = list(frames) + [frames[-1]] * int(round(hold * fps))
    with imageio.get_writer(
        str(path),
        format="FFMPEG",
        mode="I",
        fps=fps,
        codec="libx264",
        quality=7,
        pixelformat="yuv420p",
        macro_block_size=16,
        ffmpeg_log_level="error",
    ) as writer:
        for f in frames:
            writer.append_data(f)


def save_animation(
    trace: EpisodeTrace,
    path: Union[str, Path],
    fps: Optional[float] = None,
    size: Optional[int] = None,
    attention: bool = True,
) -> None:
    """The episode as ``.gif`` (default 400 px) or ``.mp4`` (default 480 px), real time by default."""
    ext = _check_ext(path, ANIMATION_EXTS, "animation file")
    if ext == ".mp4":
        _imageio_for_video()  # fail before drawing anything
    fps = float(fps) if fps else 1.0 / trace.dt
    if fps <= 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    size = int(size) if size else (400 if ext == ".gif" else FRAME_SIZE)
    frames = animation_frames(trace, size=size, attention=attention)
    (write_gif if ext == ".gif" else write_mp4)(frames, path, fps)


# -- value maps (paper Fig. 7) -------------------------------------------------------------------
def q_values(model: Any, obs: Dict[str, np.ndarray]) -> np.ndarray:
    """Q(s, a) ``[n_actions]`` of one observation from a DVL value policy."""
    import torch as th

    inner = _sb3_policy(model)
    if inner is None or not hasattr(inner, "q_values"):
        raise ValueError(f"a value map needs a DVL value policy (model.policy.q_values); got {type(model).__name__}")
    obs_t, _ = inner.obs_to_tensor(obs)
    with th.no_grad():
        return inner.q_values(obs_t)[0].cpu().numpy().astype(np.float64)


def plot_value_map(
    ax,
    q: np.ndarray,
    config: CrowdNavConfig,
    theta: float = 0.0,
    chosen: Optional[int] = None,
    goal_direction: Optional[float] = None,
    colorbar_fig=None,
) -> Any:
    """Q of every move as a polar heat map over (heading, speed) on a polar ``ax``.

    Action ``1 + n_speeds * h + k`` is heading h at speed k (0 is stop): cell (h, k) spans
    headings around h (world frame; for a unicycle, the robot's heading ``theta`` plus the
    rotation) and speeds ``(speed_{k-1}, speed_k]``. The chosen action is starred; the goal
    direction is dashed. Returns the mesh (for a colorbar).
    """
    from crowd_sim.world import action_table

    table = action_table(config)
    n_s, n_r = config.speed_samples, config.rotation_samples
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (1 + n_s * n_r,):
        raise ValueError(f"expected {1 + n_s * n_r} Q values, got shape {q.shape}")
    speeds = table[1 : 1 + n_s, 0]
    angles = table[1::n_s, 1] + (theta if config.kinematics == "unicycle" else 0.0)
    if config.kinematics == "holonomic":
        width = 2 * np.pi / n_r
        edges = np.concatenate([angles - width / 2, [angles[-1] + width / 2]])
    else:
        mid = (angles[1:] + angles[:-1]) / 2
        edges = np.concatenate([[2 * angles[0] - mid[0]], mid, [2 * angles[-1] - mid[-1]]])
    r_edges = np.concatenate([[0.0], speeds])
    grid = q[1:].reshape(n_r, n_s)  # [heading, speed]
    TH, R = np.meshgrid(edges, r_edges)
    mesh = ax.pcolormesh(TH, R, grid.T, cmap="viridis", shading="flat")
    ax.set_ylim(0, speeds[-1])
    ax.set_yticks(speeds)
    ax.set_yticklabels([f"{s:.2f}" for s in speeds], fontsize=6, color="white")
    ax.tick_params(axis="x", labelsize=7)
    ax.grid(True, color="white", alpha=0.3, linewidth=0.5)
    if goal_direction is not None:
        ax.plot([goal_direction, goal_direction], [0, speeds[-1]], color="white", linestyle="--", linewidth=1.0)
    if chosen is not None:
        chosen = int(chosen)
        if chosen == 0:
            ax.plot([0], [0], marker="*", color="white", markeredgecolor="black", markersize=13)
        else:
            h, k = divmod(chosen - 1, n_s)
            r_mid = (r_edges[k] + r_edges[k + 1]) / 2
            ax.plot([angles[h]], [r_mid], marker="*", color="white", markeredgecolor="black", markersize=13)
    return mesh


def save_value_map(
    model: Any, trace: EpisodeTrace, step: int, path: Union[str, Path], dpi: int = 110
) -> Dict[str, Any]:
    """Fig. 7 (and Fig. 6): the scene at ``step`` with humans shaded by attention, and Q of every move.

    Returns ``{"q": [n_actions], "chosen": int, "attention": [H] or None}``.
    """
    _check_ext(path, FIGURE_EXTS, "value map")
    n = len(trace)
    if isinstance(step, bool) or not isinstance(step, (int, np.integer)):
        raise TypeError(f"step must be an int, got {step!r}")
    if not 0 <= step < n - 1:
        raise ValueError(
            f"step {step} is outside the episode: it has steps 0..{n - 2} "
            f"(the robot acted {n - 1} times, {trace.event} at {trace.duration:.2f} s)"
        )
    if not trace.obs:
        raise ValueError("the episode was recorded without observations")
    config = trace.config
    q = q_values(model, trace.obs[step])
    chosen = int(np.argmax(q))
    taken = int(np.asarray(trace.actions[step]).reshape(-1)[0]) if trace.actions else chosen
    r = trace.robot_pos[step]
    goal_dir = math.atan2(trace.robot_goal[1] - r[1], trace.robot_goal[0] - r[0])
    fig = new_figure(9.6, 4.9, dpi)
    ax_scene = fig.add_axes((0.06, 0.09, 0.40, 0.76))
    plot_scene(ax_scene, trace, step)
    ax_q = fig.add_axes((0.52, 0.09, 0.36, 0.72), projection="polar")
    theta = float(trace.obs[step]["robot"][ROBOT.theta])
    mesh = plot_value_map(ax_q, q, config, theta=theta, chosen=taken, goal_direction=goal_dir)
    cax = fig.add_axes((0.92, 0.12, 0.015, 0.66))
    cb = fig.colorbar(mesh, cax=cax)
    cb.set_label("Q(s, a) = R(s, a) + γ̄ V(s'_a)", fontsize=8)
    cb.ax.tick_params(labelsize=7)
    ax_q.set_title(
        f"Q of each move: heading (°) × speed (m/s)\n★ chosen, dashed: goal direction, stop: {q[0]:.3f}",
        fontsize=9,
        pad=12,
    )
    what = "attention of the current state" if trace.has_attention else "no attention"
    ax_scene.set_title(f"humans shaded by {what}", fontsize=9)
    label = f"{trace.label}, " if trace.label else ""
    fig.suptitle(
        f"{label}{trace.split} case {trace.case}, step {step} (t = {trace.time[step]:.2f} s)", fontsize=10, y=0.985
    )
    _save(fig, path)
    att = trace.attention[step] if trace.attention is not None else None
    return {"q": q, "chosen": taken, "attention": att}


# -- training curves -----------------------------------------------------------------------------
#: The curves: the metric registry's headline metrics (:data:`sb3_crowd.evaluation.HEADLINE_KEYS`).
CURVE_KEYS = HEADLINE_KEYS
#: Columns of a loaded curve besides the metrics.
_AXES = ("timesteps", "wall_clock")


def curve_title(key: str) -> str:
    """The panel title of a curve: "validation " and the metric's table header ("validation time (s)")."""
    return "validation " + METRICS[key].header


def _float(x) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return float("nan")
    return v


def load_training_log(logdir: Union[str, Path]) -> Dict[str, Any]:
    """The validation curve of a run directory as arrays.

    Reads ``LOGDIR/validation.jsonl`` (written by :class:`~sb3_crowd.callbacks.ValidationCallback`),
    else the SB3 CSV log ``LOGDIR/logs/progress.csv`` (or ``LOGDIR/progress.csv``; rows with
    ``val/success_rate``), else tensorboard event files (``val/*`` scalars). Returns
    ``{"timesteps", "wall_clock", *CURVE_KEYS}`` (success rate, collision rate, navigation time, reward)
    (float arrays, NaN where missing) and ``"source"`` (the file read).
    """
    logdir = Path(logdir)
    if logdir.is_file() and logdir.suffix == ".jsonl":
        return _from_jsonl(logdir)
    if logdir.is_file():
        raise ValueError(f"{logdir}: a file, not a run directory (or a validation .jsonl file)")
    if not logdir.is_dir():
        raise FileNotFoundError(f"no run directory {str(logdir)!r}")
    if (logdir / "validation.jsonl").is_file():
        out = _from_jsonl(logdir / "validation.jsonl")
        if len(out["timesteps"]):
            return out
    for csv_path in (logdir / "logs" / "progress.csv", logdir / "progress.csv"):
        if csv_path.is_file():
            out = _from_csv(csv_path)
            if len(out["timesteps"]):
                return out
    events = sorted(
        glob.glob(str(logdir / "logs" / "**" / "events.out.tfevents.*"), recursive=True)
        + glob.glob(str(logdir / "events.out.tfevents.*"))
    )
    if events:
        out = _from_tensorboard(events)
        if len(out["timesteps"]):
            return out
    raise FileNotFoundError(
        f"{logdir}: no validation curve (no validation.jsonl, no logs/progress.csv with "
        "val/ columns, no tensorboard events with val/ scalars)"
    )


def _columns(rows: List[Dict[str, float]], source: str) -> Dict[str, Any]:
    rows = sorted(rows, key=lambda r: r["timesteps"])
    out: Dict[str, Any] = {
        k: np.array([r.get(k, float("nan")) for r in rows], dtype=np.float64) for k in (*_AXES, *CURVE_KEYS)
    }
    out["source"] = source
    return out


def _from_jsonl(path: Path) -> Dict[str, Any]:
    rows = []
    with open(path) as f:
        for n, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                d = json.loads(line)
            except json.JSONDecodeError as exc:
                raise ValueError(f"{path}:{n}: not JSON ({exc})") from exc
            rows.append({k: _float(d.get(k)) for k in (*_AXES, *CURVE_KEYS)})
    return _columns(rows, str(path))


def _from_csv(path: Path) -> Dict[str, Any]:
    rows = []
    with open(path, newline="") as f:
        for d in csv.DictReader(f):
            if not d.get("val/success_rate"):
                continue
            row = {k: _float(d.get(f"val/{k}")) for k in (*CURVE_KEYS, "wall_clock")}
            row["timesteps"] = _float(d.get("time/total_timesteps"))
            if math.isnan(row["wall_clock"]):
                row["wall_clock"] = _float(d.get("time/time_elapsed"))
            rows.append(row)
    return _columns(rows, str(path))


def _from_tensorboard(paths: Sequence[str]) -> Dict[str, Any]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    by_step: Dict[int, Dict[str, float]] = {}
    for p in paths:
        acc = EventAccumulator(p, size_guidance={"scalars": 0})
        acc.Reload()
        tags = acc.Tags().get("scalars", [])
        for key in (*CURVE_KEYS, "wall_clock"):
            tag = f"val/{key}"
            if tag in tags:
                for ev in acc.Scalars(tag):
                    by_step.setdefault(int(ev.step), {"timesteps": float(ev.step)})[key] = float(ev.value)
    rows = [r for r in by_step.values() if "success_rate" in r]
    return _columns(rows, paths[0] if len(paths) == 1 else os.path.dirname(paths[0]))


def plot_training(
    logdirs: Union[str, Path, Sequence[Union[str, Path]]],
    path: Union[str, Path],
    labels: Optional[Sequence[str]] = None,
    dpi: int = 110,
) -> List[Dict[str, Any]]:
    """Each :data:`CURVE_KEYS` metric (validation success, collision, time, reward) against env steps
    (top) and wall-clock (bottom).

    Several run directories are overlaid (one colour each). Returns the loaded curves. A
    ``ValueError`` for a log without a single validation point (no empty figure is written).
    """
    _check_ext(path, FIGURE_EXTS, "training-curve figure")
    if isinstance(logdirs, (str, Path)):
        logdirs = [logdirs]
    logdirs = list(logdirs)
    if labels is not None and len(labels) != len(logdirs):
        raise ValueError(f"got {len(labels)} labels for {len(logdirs)} run directories")
    curves = [load_training_log(d) for d in logdirs]
    names = list(labels) if labels else [Path(d).name or str(d) for d in logdirs]
    keys = tuple(CURVE_KEYS)
    for c in curves:  # an empty figure would look like a plot of nothing learned
        if not any((np.isfinite(c["timesteps"]) & np.isfinite(c[k])).any() for k in keys):
            raise ValueError(
                f"{c['source']}: no validation metrics to plot ({len(c['timesteps'])} records, none with "
                f"env steps and one of {', '.join(keys)})"
            )
    fig = new_figure(3.25 * len(keys), 5.6, dpi)
    axes = fig.subplots(2, len(keys), squeeze=False)
    for c, name in zip(curves, names):
        for j, key in enumerate(keys):
            for row, (xkey, scale) in enumerate((("timesteps", 1e3), ("wall_clock", 60.0))):
                x, y = c[xkey] / scale, c[key]
                ok = np.isfinite(x) & np.isfinite(y)
                axes[row, j].plot(x[ok], y[ok], marker="o", markersize=3, linewidth=1.3, label=name)
    for j, key in enumerate(keys):
        axes[0, j].set_title(curve_title(key), fontsize=10)
        axes[0, j].set_xlabel("env steps (thousands)", fontsize=8)
        axes[1, j].set_xlabel("wall-clock (min)", fontsize=8)
        for row in range(2):
            ax = axes[row, j]
            ax.grid(True, alpha=0.3)
            ax.tick_params(labelsize=8)
            if METRICS[key].rate:
                ax.set_ylim(-0.02, 1.02)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("validation curve: " + ", ".join(names), fontsize=10)
    fig.tight_layout()
    _save(fig, path)
    return curves


# -- frame timing --------------------------------------------------------------------------------
def frame_time(
    env_id: str = "CrowdNav/CircleCrossing-v0",
    frames: int = 100,
    size: int = FRAME_SIZE,
    blit: bool = True,
    attention: bool = False,
) -> float:
    """Mean milliseconds to render one ``rgb_array`` frame (steps not counted)."""
    import time

    from crowd_sim.env import CrowdNavEnv

    env = CrowdNavEnv(render_mode="rgb_array", config=_config(env_id))
    env.reset(options={"split": "test", "case": 0})
    env._renderer = FrameRenderer(env.config, size=size, blit=blit)
    att = np.full(env.config.max_humans, 1.0 / env.config.max_humans) if attention else None
    env._renderer.draw(env.world, 0, attention=att)
    start = time.perf_counter()
    for _ in range(int(frames)):
        env._renderer.draw(env.world, 0, attention=att)
    ms = (time.perf_counter() - start) / int(frames) * 1000.0
    env.close()
    return ms


def _config(env: Union[str, CrowdNavConfig], **overrides: Any) -> CrowdNavConfig:
    from crowd_sim.env import env_config

    return env_config(env, **overrides)


# -- the command line's work -----------------------------------------------------------------------
def _shielded(spec: PolicySpec, env: str, overrides: Dict[str, Any]) -> PolicySpec:
    """``spec`` acting under the collision shield (ORCA, a baseline, stays as it is)."""
    if spec.kind == "orca":
        return spec
    from sb3_crowd.shield import Shielded

    config = _config(env, **{**spec.overrides, **overrides})
    return PolicySpec(Shielded(spec.policy, config), f"{spec.label} (shielded)", spec.overrides, spec.kind)


def render_to_file(
    out: Union[str, Path],
    *,
    model: Optional[str] = None,
    policy: Optional[str] = None,
    compare: Optional[Sequence[str]] = None,
    env: str = "CrowdNav/CircleCrossing-v0",
    case: int = 0,
    split: str = "test",
    value_map: Optional[int] = None,
    attention: str = "current",
    safety_space: float = 0.0,
    every: float = 1.0,
    label_every: Optional[float] = None,
    fps: Optional[float] = None,
    size: Optional[int] = None,
    shield: bool = False,
    **overrides: Any,
) -> Dict[str, Any]:
    """What ``sb3-crowd render`` does; checks every argument before loading any model. With
    ``shield``, every model (not ORCA) acts under :class:`sb3_crowd.shield.Shielded`."""
    chosen = [x is not None for x in (model, policy, compare)]
    if sum(chosen) != 1:
        raise ValueError("give exactly one of --model, --policy or --compare")
    if value_map is not None:
        _check_ext(out, FIGURE_EXTS, "--out of a value map")
        if model is None:
            raise ValueError("--value-map needs --model (a DVL value policy); ORCA and --compare have no value map")
    elif compare is not None:
        _check_ext(out, FIGURE_EXTS, "--out of a comparison")
    else:
        _check_ext(out, RENDER_EXTS, "--out")
    if policy is not None and policy.lower() != "orca":
        raise ValueError(f"unknown --policy {policy!r} (built-in: orca)")
    check_case(case, split)
    _config(env, **overrides)  # unknown env id / field: fail before loading models
    if Path(out).suffix.lower() == ".mp4":
        _imageio_for_video()
    if shield and value_map is not None:
        raise ValueError("--value-map draws a value policy's Q values; --shield masks PPO, A2C and DQN models")
    specs = [resolve_policy(s, safety_space) for s in (compare or [model or policy])]
    if shield:
        specs = [_shielded(s, env, overrides) for s in specs]
    traces = [run_episode(s, env, case, split, attention=attention, **overrides) for s in specs]
    ext = Path(out).suffix.lower()
    if value_map is not None:
        info = save_value_map(specs[0].policy, traces[0], int(value_map), out)
        return {"out": str(out), "traces": traces, **info}
    if compare is not None:
        save_comparison(traces, out, every=every, label_every=2.0 if label_every is None else label_every or None)
    elif ext in ANIMATION_EXTS:
        save_animation(traces[0], out, fps=fps, size=size, attention=attention != "none")
    else:
        save_trajectory(traces[0], out, every=every, label_every=1.0 if label_every is None else label_every or None)
    return {"out": str(out), "traces": traces}
