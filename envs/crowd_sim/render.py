"""Pictures of a crowd world: ``rgb_array`` frames, a live window, trajectory and scene plots.

:class:`FrameRenderer` draws one world to a ``uint8 [size, size, 3]`` frame (``FRAME_SIZE`` = 480
by default; world coordinates map to pixels by :meth:`FrameRenderer.to_pixel`). The figure is
built once; every frame restores a cached background and redraws only the moving artists
(blitting), so recording every step costs ~1-2 ms a frame. With ``human=True`` the same frames
go to a live pyplot window (``render_mode="human"``); otherwise a bare Agg canvas is used, so no
display is needed.

Colours are fixed so that tests can find the agents in a frame: the robot is ``ROBOT_COLOR``
(gold), human slot i is ``HUMAN_COLORS[i % len(HUMAN_COLORS)]``, the goal is a ``GOAL_COLOR``
star. When attention weights are given, each human is shaded by its weight relative to the
step's largest one (``ATTENTION_CMAP``, see :func:`attention_colors`) and the weight is written
next to it.

Static figures (the paper's Fig. 5 trajectories, the scene of Fig. 6/7) draw an
:class:`EpisodeTrace` (the states of one episode, recorded by :class:`TraceRecorder`) into any
matplotlib axes: :func:`plot_trajectory` and :func:`plot_scene`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from crowd_sim.config import CrowdNavConfig

FRAME_SIZE = 480  # pixels, square frames
ROBOT_COLOR = "#f2c200"
GOAL_COLOR = "#d62728"
#: One colour per human slot (cycled): no yellow or red, so that the robot and goal stay distinct.
HUMAN_COLORS = (
    "#1f77b4",
    "#2ca02c",
    "#9467bd",
    "#ff7f0e",
    "#17becf",
    "#8c564b",
    "#e377c2",
    "#7f7f7f",
    "#393b79",
    "#637939",
)
#: Static obstacles: filled light grey (lighter than the grey human), dark grey outline.
OBSTACLE_COLOR = "#c8c8c8"
OBSTACLE_EDGE_COLOR = "#606060"
#: Colormap of the attention shades (light: little attention, dark: the most attended human).
ATTENTION_CMAP = "Reds"
#: Shade range used in ATTENTION_CMAP: weight 0 → ATTENTION_RANGE[0], the largest → [1].
ATTENTION_RANGE = (0.08, 0.85)
#: Length in seconds of the velocity ticks drawn from each agent (v · VELOCITY_SECONDS).
VELOCITY_SECONDS = 1.0


def human_color(i: int) -> str:
    """Colour of human slot ``i`` in frames and trajectory plots."""
    return HUMAN_COLORS[i % len(HUMAN_COLORS)]


def hex_to_rgb(color: str) -> np.ndarray:
    """``"#rrggbb"`` → ``uint8 [3]`` (what a frame's pixel holds inside an opaque patch)."""
    import matplotlib.colors as mcolors

    return np.round(np.array(mcolors.to_rgb(color)) * 255).astype(np.uint8)


def attention_colors(weights: np.ndarray, mask: Optional[np.ndarray] = None) -> np.ndarray:
    """RGBA shades ``[H, 4]`` of attention weights ``[H]``: relative to the largest present weight.

    The most attended human gets ``ATTENTION_CMAP(ATTENTION_RANGE[1])``, a weight of 0 gets
    ``ATTENTION_CMAP(ATTENTION_RANGE[0])``; the weights themselves are printed as numbers.
    """
    import matplotlib

    w = np.nan_to_num(np.asarray(weights, dtype=np.float64), nan=0.0)
    m = np.ones(w.shape, bool) if mask is None else np.asarray(mask, bool)
    top = w[m].max() if m.any() else 0.0
    rel = np.where(m, w / top, 0.0) if top > 0 else np.zeros_like(w)
    lo, hi = ATTENTION_RANGE
    return matplotlib.colormaps[ATTENTION_CMAP](lo + (hi - lo) * np.clip(rel, 0.0, 1.0))


def _is_dark(rgba) -> bool:
    r, g, b = rgba[:3]
    return 0.299 * r + 0.587 * g + 0.114 * b < 0.5


def world_extent(config: CrowdNavConfig) -> Tuple[float, float]:
    """Half-open square ``(lo, hi)`` in m that frames and plots show (both axes)."""
    half = max(config.circle_radius, config.square_width / 2) + 1.0
    return (-half, half)


# -- episodes as arrays ------------------------------------------------------------------------
@dataclass
class EpisodeTrace:
    """The states of one episode of one world, one row per step (``T`` = steps + 1).

    ``robot_pos``, ``robot_vel`` ``[T, 2]``; ``human_pos``, ``human_vel`` ``[T, H, 2]``;
    ``time`` ``[T]``; ``robot_radius`` (m), ``robot_goal`` ``[2]``, ``human_radius`` ``[H]`` and
    ``human_mask`` ``[H]`` are constant over an episode. ``attention`` ``[T, H]`` (NaN where not
    known) holds the policy's attention weights per state, ``actions`` the action taken in each
    state (``T - 1`` of them), ``obs`` the observation dicts (for value maps), ``event`` how
    the episode ended, ``label`` the policy's name for plot titles.
    """

    dt: float
    time: np.ndarray
    robot_pos: np.ndarray
    robot_vel: np.ndarray
    robot_radius: float
    robot_goal: np.ndarray
    human_pos: np.ndarray
    human_vel: np.ndarray
    human_radius: np.ndarray
    human_mask: np.ndarray
    attention: Optional[np.ndarray] = None
    actions: List[Any] = field(default_factory=list)
    obs: List[Dict[str, np.ndarray]] = field(default_factory=list)
    event: str = "none"
    label: str = ""
    case: Optional[int] = None
    split: Optional[str] = None
    config: Optional[CrowdNavConfig] = None

    def __len__(self) -> int:
        return len(self.time)

    @property
    def duration(self) -> float:
        return float(self.time[-1])

    @property
    def has_attention(self) -> bool:
        return self.attention is not None and bool(np.isfinite(self.attention).any())

    def scene(self, k: int) -> Dict[str, Any]:
        """Keyword arguments of :meth:`FrameRenderer.draw_scene` for step ``k``."""
        att = None
        if self.attention is not None and np.isfinite(self.attention[k]).any():
            att = self.attention[k]
        return dict(
            robot_pos=self.robot_pos[k],
            robot_vel=self.robot_vel[k],
            robot_radius=self.robot_radius,
            goal=self.robot_goal,
            human_pos=self.human_pos[k],
            human_vel=self.human_vel[k],
            human_radius=self.human_radius,
            human_mask=self.human_mask,
            time=self.time[k],
            attention=att,
        )

    def title(self) -> str:
        """``"<label>: success in 10.75 s"`` (or collision / timeout at t)."""
        verbs = {"success": "success in", "collision": "collision at", "timeout": "timeout at"}
        what = verbs.get(self.event, self.event)
        name = f"{self.label}: " if self.label else ""
        return f"{name}{what} {self.duration:.2f} s"


class TraceRecorder:
    """Collects the states of world ``w`` step by step into an :class:`EpisodeTrace`."""

    def __init__(self, config: CrowdNavConfig, label: str = ""):
        self.config = config
        self.label = label
        self.rows: List[Dict[str, np.ndarray]] = []
        self.attention: List[Optional[np.ndarray]] = []
        self.actions: List[Any] = []
        self.obs: List[Dict[str, np.ndarray]] = []
        self._static: Optional[Dict[str, np.ndarray]] = None

    def add(
        self, world, w: int = 0, attention: Optional[np.ndarray] = None, obs: Optional[Dict[str, np.ndarray]] = None
    ) -> None:
        if self._static is None:
            self._static = dict(
                robot_radius=float(world.robot_radius[w]),
                robot_goal=world.robot_goal[w].copy(),
                human_radius=world.human_radius[w].copy(),
                human_mask=world.human_mask[w].copy(),
            )
        self.rows.append(
            dict(
                time=float(world.time[w]),
                robot_pos=world.robot_pos[w].copy(),
                robot_vel=world.robot_vel[w].copy(),
                human_pos=world.human_pos[w].copy(),
                human_vel=world.human_vel[w].copy(),
            )
        )
        self.attention.append(None if attention is None else np.asarray(attention, dtype=np.float64).reshape(-1))
        if obs is not None:
            self.obs.append({k: np.array(v, copy=True) for k, v in obs.items()})

    def add_action(self, action: Any) -> None:
        self.actions.append(np.array(action, copy=True))

    def finish(self, event: str = "none", **extra: Any) -> EpisodeTrace:
        if not self.rows:
            raise ValueError("no states recorded")
        H = len(self._static["human_mask"])
        attention = None
        if any(a is not None for a in self.attention):
            attention = np.full((len(self.rows), H), np.nan)
            for k, a in enumerate(self.attention):
                if a is not None:
                    attention[k, : len(a)] = a[:H]
        stack = {k: np.stack([r[k] for r in self.rows]) for k in self.rows[0]}
        return EpisodeTrace(
            dt=self.config.time_step,
            attention=attention,
            actions=list(self.actions),
            obs=list(self.obs),
            event=event,
            label=self.label,
            config=self.config,
            **stack,
            **self._static,
            **extra,
        )


# -- frames ----------------------------------------------------------------------------------
class FrameRenderer:
    """Draws one world (or one state of an :class:`EpisodeTrace`) to an RGB array.

    :param config: the world's settings (extent, number of human slots).
    :param human: draw into a live pyplot window too (``render_mode="human"``).
    :param dpi: dots per inch at ``FRAME_SIZE`` (text sizes scale with ``size``).
    :param size: frame side in pixels.
    :param blit: reuse a cached background and redraw only the moving artists (fast); ``False``
        redraws the whole figure every frame.
    :param velocities: draw each agent's velocity as a tick of ``VELOCITY_SECONDS`` seconds
        (below the discs, so the discs keep their colour).
    """

    def __init__(
        self,
        config: CrowdNavConfig,
        human: bool = False,
        dpi: int = 80,
        size: int = FRAME_SIZE,
        blit: bool = True,
        velocities: bool = True,
    ):
        import matplotlib
        from matplotlib.collections import LineCollection
        from matplotlib.figure import Figure
        from matplotlib.patches import Circle

        self.config = config
        self.human = human
        self.size = int(size)
        self.blit = bool(blit)
        self.velocities = bool(velocities)
        self.extent = world_extent(config)
        dpi = dpi * self.size / FRAME_SIZE  # same layout at every size
        inches = (self.size + 1e-6) / dpi  # (the epsilon keeps int(inches * dpi) == size)
        if human:
            import matplotlib.pyplot as plt

            self.fig = plt.figure(figsize=(inches, inches), dpi=dpi)
            try:
                self.fig.canvas.manager.set_window_title("crowd_sim")
            except Exception:  # pragma: no cover - backend without a window
                pass
            plt.ion()
            if _interactive_backend():
                plt.show(block=False)
        else:
            from matplotlib.backends.backend_agg import FigureCanvasAgg

            # A bare Agg figure: no pyplot, no display needed (works headless).
            self.fig = Figure(figsize=(inches, inches), dpi=dpi)
            FigureCanvasAgg(self.fig)
        self.ax = self.fig.add_axes((0, 0, 1, 1))
        self.ax.set_xlim(*self.extent)
        self.ax.set_ylim(*self.extent)
        self.ax.set_aspect("equal")
        self.ax.set_xticks([])
        self.ax.set_yticks([])
        self.ax.set_facecolor("white")
        for spine in self.ax.spines.values():
            spine.set_edgecolor("#bbbbbb")
        fs = 9  # points: the dpi scales text with `size`
        self.paths = self.ax.add_collection(LineCollection([], linewidths=1.0, alpha=0.5, zorder=1))
        self.velocity = self.ax.add_collection(LineCollection([], colors="black", linewidths=1.2, zorder=1.5))
        self.goal = self.ax.plot([], [], marker="*", color=GOAL_COLOR, markersize=14, linestyle="none", zorder=1.8)[0]
        draw_obstacles(self.ax, config)  # drawn once: part of the cached background
        self.robot = Circle((0, 0), config.robot_radius, facecolor=ROBOT_COLOR, edgecolor="black", zorder=3)
        self.ax.add_patch(self.robot)
        self.humans: List[Circle] = []
        self.labels = []
        self.scores = []
        for i in range(config.max_humans):
            c = Circle((0, 0), config.human_radius, facecolor=human_color(i), edgecolor="black", alpha=1.0, zorder=2)
            self.ax.add_patch(c)
            self.humans.append(c)
            # the slot number as a mathtext marker: drawn as a cached path, ~5x cheaper than a Text
            self.labels.append(
                self.ax.plot(
                    [0],
                    [0],
                    marker=f"${i}$",
                    markersize=6.5 if i < 10 else 9,
                    markeredgewidth=0,
                    color="white",
                    linestyle="none",
                    zorder=4,
                )[0]
            )
            self.scores.append(self.ax.text(0, 0, "", ha="left", va="bottom", fontsize=fs, zorder=4, color="#333333"))
        self.clock = self.ax.text(0.02, 0.97, "", transform=self.ax.transAxes, va="top", fontsize=11, zorder=5)
        self.status = self.ax.text(
            0.98, 0.97, "", transform=self.ax.transAxes, va="top", ha="right", fontsize=11, zorder=5
        )
        self.note = self.ax.text(
            0.02, 0.02, "", transform=self.ax.transAxes, va="bottom", fontsize=8, color="#555555", zorder=5
        )
        # the attention weights as a list (as in the paper's video), only when attention is given
        self.panel = self.ax.text(
            0.02,
            0.91,
            "",
            transform=self.ax.transAxes,
            va="top",
            fontsize=8,
            family="monospace",
            color="#333333",
            zorder=5,
        )
        self._animated = [
            self.paths,
            self.velocity,
            self.goal,
            *self.humans,
            self.robot,
            *self.labels,
            *self.scores,
            self.clock,
            self.status,
            self.note,
            self.panel,
        ]
        self._animated.sort(key=lambda a: a.get_zorder())  # blitting draws them in this order
        self._background = None
        self.blit = self.blit and bool(getattr(self.fig.canvas, "supports_blit", False))
        self._human_colors = [human_color(i) for i in range(config.max_humans)]
        self._path_colors = [matplotlib.colors.to_rgba(ROBOT_COLOR)] + [
            matplotlib.colors.to_rgba(c) for c in self._human_colors
        ]
        if self.blit:
            for a in self._animated:
                a.set_animated(True)
            self.fig.canvas.mpl_connect("draw_event", self._invalidate)

    def _invalidate(self, event=None) -> None:
        self._background = None

    def to_pixel(self, x: float, y: float) -> Tuple[int, int]:
        """(row, column) of world point (x, y) in a frame."""
        lo, hi = self.extent
        col = (x - lo) / (hi - lo) * self.size
        row = (hi - y) / (hi - lo) * self.size
        return int(row), int(col)

    def draw(self, world, w: int = 0, attention: Optional[np.ndarray] = None, status: str = "") -> np.ndarray:
        """Frame of world ``w`` of a :class:`~crowd_sim.world.CrowdWorld` (``uint8 [size, size, 3]``)."""
        return self.draw_scene(
            robot_pos=world.robot_pos[w],
            robot_vel=world.robot_vel[w],
            robot_radius=world.robot_radius[w],
            goal=world.robot_goal[w],
            human_pos=world.human_pos[w],
            human_vel=world.human_vel[w],
            human_radius=world.human_radius[w],
            human_mask=world.human_mask[w],
            time=world.time[w],
            attention=attention,
            status=status,
        )

    def draw_trace(
        self,
        trace: EpisodeTrace,
        k: int,
        attention: bool = True,
        paths: bool = True,
        status: Optional[str] = None,
        note: str = "",
    ) -> np.ndarray:
        """Frame of step ``k`` of an episode, with the paths so far and the attention (if any)."""
        scene = trace.scene(k)
        if not attention:
            scene["attention"] = None
        if status is None:
            status = trace.label + (f"  [{trace.event}]" if k == len(trace) - 1 and trace.event != "none" else "")
        hist = None
        if paths and k > 0:
            hist = (trace.robot_pos[: k + 1], trace.human_pos[: k + 1])
        return self.draw_scene(**scene, status=status, paths=hist, note=note)

    def draw_scene(
        self,
        robot_pos,
        robot_vel,
        robot_radius,
        goal,
        human_pos,
        human_vel,
        human_radius,
        human_mask,
        time: float,
        attention: Optional[np.ndarray] = None,
        status: str = "",
        paths: Optional[Tuple[np.ndarray, np.ndarray]] = None,
        note: str = "",
    ) -> np.ndarray:
        """Frame of one state given as arrays (one world: ``human_pos [H, 2]`` ...).

        ``attention`` ``[H]``: shade the humans by it and print the weights; ``paths``:
        ``(robot [k, 2], humans [k, H, 2])`` positions so far, drawn as thin lines.
        """
        self.goal.set_data([goal[0]], [goal[1]])
        self.robot.center = (float(robot_pos[0]), float(robot_pos[1]))
        self.robot.set_radius(float(robot_radius))
        mask = np.asarray(human_mask, bool)
        shades = attention_colors(attention, mask) if attention is not None else None
        segs = [np.stack([robot_pos, robot_pos + np.asarray(robot_vel) * VELOCITY_SECONDS])]
        for i, (c, t, s) in enumerate(zip(self.humans, self.labels, self.scores)):
            present = bool(mask[i])
            c.set_visible(present)
            t.set_visible(present)
            s.set_visible(present and shades is not None)
            if not present:
                continue
            x, y = float(human_pos[i, 0]), float(human_pos[i, 1])
            r = float(human_radius[i])
            c.center = (x, y)
            c.set_radius(r)
            t.set_data([x], [y])
            segs.append(np.stack([human_pos[i], human_pos[i] + np.asarray(human_vel[i]) * VELOCITY_SECONDS]))
            if shades is None:
                c.set_facecolor(self._human_colors[i])
                t.set_color("white")
            else:
                c.set_facecolor(shades[i])
                t.set_color("white" if _is_dark(shades[i]) else "black")
                s.set_position((x + 0.7 * r, y + 0.7 * r))
                s.set_text(f"{float(attention[i]):.2f}")
        self.velocity.set_segments(segs)
        self.velocity.set_visible(self.velocities)
        if paths is not None:
            rp, hp = paths
            lines = [np.asarray(rp)] + [np.asarray(hp)[:, i] for i in range(len(mask)) if mask[i]]
            colors = [self._path_colors[0]] + [self._path_colors[1 + i] for i in range(len(mask)) if mask[i]]
            self.paths.set_segments(lines)
            self.paths.set_color(colors)
            self.paths.set_visible(True)
        else:
            self.paths.set_visible(False)
        if shades is not None:
            self.panel.set_text(
                "attention\n" + "\n".join(f"#{i}: {float(attention[i]):.2f}" for i in range(len(mask)) if mask[i])
            )
            self.panel.set_visible(True)
        else:
            self.panel.set_visible(False)
        self.clock.set_text(f"t = {float(time):.2f} s")
        self.status.set_text(status)
        self.note.set_text(note)
        return self._render()

    def _render(self) -> np.ndarray:
        canvas = self.fig.canvas
        if not self.blit:
            canvas.draw()
        else:
            if self._background is None:
                canvas.draw()  # everything but the animated artists
                self._background = canvas.copy_from_bbox(self.fig.bbox)
            else:
                canvas.restore_region(self._background)
            for a in self._animated:
                if a.get_visible():
                    self.fig.draw_artist(a)
        if self.human:
            if self.blit:
                canvas.blit(self.fig.bbox)
            canvas.flush_events()
        if not hasattr(canvas, "buffer_rgba"):  # pragma: no cover - a non-Agg GUI backend
            return None
        rgba = np.asarray(canvas.buffer_rgba())
        frame = np.empty(rgba.shape[:2] + (3,), np.uint8)
        for ch in range(3):  # channel by channel: ~5x faster than rgba[..., :3].copy()
            frame[..., ch] = rgba[..., ch]
        return frame

    def close(self) -> None:
        if self.human:
            import matplotlib.pyplot as plt

            plt.close(self.fig)


def _interactive_backend() -> bool:
    """Whether pyplot's backend opens windows (``plt.show`` is only called then)."""
    import matplotlib

    return matplotlib.get_backend().lower() not in ("agg", "pdf", "ps", "svg", "pgf", "cairo", "template")


# -- static plots ------------------------------------------------------------------------------
def draw_obstacles(ax, config: Optional[CrowdNavConfig]) -> None:
    """The static obstacles of ``config`` on ``ax``: polygons filled grey, segments as thick lines."""
    from matplotlib.patches import Polygon

    for poly in () if config is None else config.obstacles:
        ax.add_patch(
            Polygon(
                np.asarray(poly),
                closed=len(poly) > 2,
                facecolor=OBSTACLE_COLOR,
                edgecolor=OBSTACLE_EDGE_COLOR,
                linewidth=1.5 if len(poly) > 2 else 3.0,
                zorder=1.2,
            )
        )


def plot_limits(traces: Sequence[EpisodeTrace], margin: float = 0.5) -> Tuple[np.ndarray, np.ndarray]:
    """Axis limits ``(lo [2], hi [2])`` in m that show every agent of ``traces`` (whole metres)."""
    pts = []
    for trace in traces:
        pts += [trace.robot_pos, trace.robot_goal[None]] + [
            trace.human_pos[:, i] for i in range(len(trace.human_mask)) if trace.human_mask[i]
        ]
    allp = np.concatenate(pts)
    allp = allp[np.all(np.abs(allp) < 50, axis=1)]  # e.g. the mixed scenario's parked dummy human
    lo = np.floor(allp.min(axis=0) - 0.5 - margin)
    hi = np.ceil(allp.max(axis=0) + 0.5 + margin)
    config = traces[0].config
    if config is not None:
        elo, ehi = world_extent(config)
        lo, hi = np.maximum(lo, elo), np.minimum(hi, ehi)
    return lo, hi


def _setup_axes(ax, trace: EpisodeTrace, limits: Optional[Tuple[np.ndarray, np.ndarray]] = None) -> None:
    lo, hi = plot_limits([trace]) if limits is None else limits
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.tick_params(labelsize=8)


def plot_trajectory(
    ax,
    trace: EpisodeTrace,
    every: float = 1.0,
    label_every: Optional[float] = 1.0,
    title: Optional[str] = None,
    fontsize: float = 6.5,
    legend: bool = True,
    limits: Optional[Tuple[np.ndarray, np.ndarray]] = None,
) -> None:
    """The paper's Fig. 5 in one axes: every agent's path, its disc every ``every`` s, time labels.

    Paths are coloured per agent (humans: ``human_color(i)``, hollow discs; the robot: filled
    ``ROBOT_COLOR`` discs with a black rim), the goal is a red star; discs at t = 0, every, 2 every,
    ... and at the end, labelled with their time every ``label_every`` s (``None``: no labels; a
    standing human is labelled once). ``limits``: ``(lo, hi)`` of :func:`plot_limits` (to share
    axes between panels).
    """
    from matplotlib.patches import Circle

    _setup_axes(ax, trace, limits)
    draw_obstacles(ax, trace.config)
    dt = trace.dt
    n = len(trace)
    step = max(int(round(every / dt)), 1)
    marks = sorted(set(range(0, n, step)) | {n - 1})
    label_step = None if label_every is None else max(int(round(label_every / dt)), 1)
    ax.plot(*trace.robot_goal, marker="*", color=GOAL_COLOR, markersize=15, linestyle="none", zorder=5, label="goal")
    humans = [i for i in range(len(trace.human_mask)) if trace.human_mask[i]]
    for i in humans:
        p = trace.human_pos[:, i]
        if np.all(np.abs(p) > 50):
            continue
        col = human_color(i)
        ax.plot(p[:, 0], p[:, 1], color=col, linewidth=1.2, zorder=1)
        for k in marks:
            ax.add_patch(Circle(p[k], trace.human_radius[i], fill=False, edgecolor=col, linewidth=1.0, zorder=2))
        ax.text(
            p[0, 0],
            p[0, 1],
            str(i),
            color=col,
            fontsize=fontsize + 2,
            ha="center",
            va="center",
            fontweight="bold",
            zorder=3,
        )
    rp = trace.robot_pos
    ax.plot(rp[:, 0], rp[:, 1], color=ROBOT_COLOR, linewidth=1.8, zorder=3)
    for k in marks:
        ax.add_patch(
            Circle(
                rp[k], trace.robot_radius, facecolor=ROBOT_COLOR, edgecolor="black", linewidth=0.6, alpha=0.9, zorder=4
            )
        )
    if label_step is not None:
        labelled = [k for k in marks if k % label_step == 0]
        if labelled[-1] != n - 1:  # always label the end; drop a regular label just before it
            if (n - 1 - labelled[-1]) < label_step / 2 and len(labelled) > 1:
                labelled.pop()
            labelled.append(n - 1)
        last = {}  # per agent: where its last label is (a standing agent is labelled once)
        for k in labelled:
            t = f"{trace.time[k]:.0f}" if abs(trace.time[k] - round(trace.time[k])) < 1e-6 else f"{trace.time[k]:.2f}"
            agents = [(-1, rp[k], trace.robot_radius, "black")] + [
                (i, trace.human_pos[k, i], trace.human_radius[i], human_color(i)) for i in humans
            ]
            for i, p, r, col in agents:
                if np.all(np.abs(p) > 50) or (i >= 0 and i in last and np.hypot(*(p - last[i])) < r):
                    continue
                last[i] = p
                ax.text(p[0] + r * 0.8, p[1] + r * 0.8, t, fontsize=fontsize, color=col, zorder=6)
    if trace.event == "collision":  # where it happened
        ax.plot(*rp[-1], marker="X", color="black", markeredgecolor="white", markersize=10, linestyle="none", zorder=7)
    if legend:
        from matplotlib.lines import Line2D

        handles = [
            Line2D([], [], marker="o", color=ROBOT_COLOR, markeredgecolor="black", linestyle="-", label="robot"),
            Line2D([], [], marker="*", color=GOAL_COLOR, linestyle="none", markersize=10, label="goal"),
        ]
        ax.legend(handles=handles, loc="upper right", fontsize=7, framealpha=0.8)
    ax.set_title(trace.title() if title is None else title, fontsize=9)


def scene_limits(trace: EpisodeTrace, k: int, margin: float = 1.0, min_span: float = 6.0):
    """A square view ``(lo, hi)`` of step ``k``: the robot, its goal and the humans (zoomed in)."""
    pts = [trace.robot_pos[k][None], trace.robot_goal[None], trace.human_pos[k][trace.human_mask]]
    allp = np.concatenate(pts)
    allp = allp[np.all(np.abs(allp) < 50, axis=1)]
    lo, hi = allp.min(axis=0) - margin, allp.max(axis=0) + margin
    centre, half = (lo + hi) / 2, max((hi - lo).max(), min_span) / 2
    return centre - half, centre + half


def plot_scene(
    ax,
    trace: EpisodeTrace,
    k: int,
    attention: bool = True,
    history: bool = True,
    fontsize: float = 8,
    limits: Optional[Tuple[np.ndarray, np.ndarray]] = None,
) -> None:
    """State ``k`` of an episode in one axes (the paper's Fig. 6): humans numbered, shaded by
    attention with the weights written next to them (and listed), velocities as arrows (where
    each agent is in 1 s), the robot's path so far. ``limits``: default :func:`scene_limits`."""
    from matplotlib.patches import Circle

    _setup_axes(ax, trace, scene_limits(trace, k) if limits is None else limits)
    rp, rv = trace.robot_pos[k], trace.robot_vel[k]
    att = (
        trace.attention[k]
        if (attention and trace.attention is not None and np.isfinite(trace.attention[k]).any())
        else None
    )
    mask = trace.human_mask
    shades = attention_colors(att, mask) if att is not None else None
    ax.plot(*trace.robot_goal, marker="*", color=GOAL_COLOR, markersize=15, linestyle="none", zorder=5)
    if history and k > 0:
        ax.plot(
            trace.robot_pos[: k + 1, 0],
            trace.robot_pos[: k + 1, 1],
            color=ROBOT_COLOR,
            linestyle="--",
            linewidth=1.2,
            zorder=1,
        )
    for i in range(len(mask)):
        if not mask[i]:
            continue
        p, v, r = trace.human_pos[k, i], trace.human_vel[k, i], trace.human_radius[i]
        face = shades[i] if shades is not None else human_color(i)
        ax.add_patch(Circle(p, r, facecolor=face, edgecolor="black", linewidth=0.8, zorder=2))
        if np.hypot(*v) > 1e-6:
            ax.annotate("", xy=p + v, xytext=p, arrowprops=dict(arrowstyle="->", color="black", lw=1.0), zorder=3)
        dark = _is_dark(face) if shades is not None else True
        ax.text(
            p[0],
            p[1],
            str(i),
            ha="center",
            va="center",
            fontsize=fontsize,
            zorder=4,
            color="white" if dark else "black",
            fontweight="bold",
        )
        if att is not None:
            ax.text(
                p[0] + 0.8 * r,
                p[1] + 0.8 * r,
                f"{att[i]:.2f}",
                fontsize=fontsize - 1,
                zorder=6,
                color="#222222",
                bbox=dict(boxstyle="round,pad=0.15", facecolor="white", alpha=0.75, linewidth=0),
            )
    ax.add_patch(Circle(rp, trace.robot_radius, facecolor=ROBOT_COLOR, edgecolor="black", zorder=3))
    if np.hypot(*rv) > 1e-6:
        ax.annotate("", xy=rp + rv, xytext=rp, arrowprops=dict(arrowstyle="->", color="black", lw=1.2), zorder=4)
    if att is not None:  # the weights as a list too (labels next to humans can overlap in a dense crowd)
        rows = "\n".join(f"#{i}: {att[i]:.2f}" for i in range(len(mask)) if mask[i])
        ax.text(
            0.02,
            0.98,
            "attention\n" + rows,
            transform=ax.transAxes,
            va="top",
            ha="left",
            fontsize=fontsize - 1,
            family="monospace",
            zorder=7,
            bbox=dict(boxstyle="round,pad=0.3", facecolor="white", alpha=0.85, edgecolor="#cccccc"),
        )
    ax.set_title(f"t = {trace.time[k]:.2f} s (step {k})", fontsize=9)
