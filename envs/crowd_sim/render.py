"""Frames of a crowd world: ``rgb_array`` images (and a live window for ``render_mode="human"``).

The figure is built once and its artists are moved every frame, so recording every step stays
cheap. Frames are ``uint8 [FRAME_SIZE, FRAME_SIZE, 3]``; world coordinates map to pixels by
:meth:`FrameRenderer.to_pixel`.
"""

from __future__ import annotations

from typing import Tuple

import numpy as np

from crowd_sim.config import CrowdNavConfig

FRAME_SIZE = 480  # pixels, square frames
ROBOT_COLOR = "#f2c200"
GOAL_COLOR = "#d62728"
HUMAN_CMAP = "tab10"


class FrameRenderer:
    """Draws world ``w`` of a :class:`~crowd_sim.world.CrowdWorld` to an RGB array."""

    def __init__(self, config: CrowdNavConfig, human: bool = False, dpi: int = 80):
        import matplotlib

        from matplotlib.figure import Figure
        from matplotlib.patches import Circle

        self.config = config
        self.human = human
        half = max(config.circle_radius, config.square_width / 2) + 1.0
        self.extent = (-half, half)
        inches = FRAME_SIZE / dpi
        if human:
            import matplotlib.pyplot as plt

            self.fig = plt.figure(figsize=(inches, inches), dpi=dpi)
            plt.ion()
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
        cmap = matplotlib.colormaps[HUMAN_CMAP]
        self.goal = self.ax.plot([], [], marker="*", color=GOAL_COLOR, markersize=14, linestyle="none")[0]
        self.robot = Circle((0, 0), config.robot_radius, facecolor=ROBOT_COLOR, edgecolor="black", zorder=3)
        self.ax.add_patch(self.robot)
        self.humans = []
        self.labels = []
        for i in range(config.max_humans):
            c = Circle((0, 0), config.human_radius, facecolor=cmap(i % 10), edgecolor="black", alpha=0.9, zorder=2)
            self.ax.add_patch(c)
            self.humans.append(c)
            self.labels.append(self.ax.text(0, 0, str(i), ha="center", va="center", fontsize=9, zorder=4))
        self.clock = self.ax.text(0.02, 0.97, "", transform=self.ax.transAxes, va="top", fontsize=11)

    def to_pixel(self, x: float, y: float) -> Tuple[int, int]:
        """(row, column) of world point (x, y) in a frame."""
        lo, hi = self.extent
        col = (x - lo) / (hi - lo) * FRAME_SIZE
        row = (hi - y) / (hi - lo) * FRAME_SIZE
        return int(row), int(col)

    def draw(self, world, w: int = 0) -> np.ndarray:
        self.goal.set_data([world.robot_goal[w, 0]], [world.robot_goal[w, 1]])
        self.robot.center = tuple(world.robot_pos[w])
        self.robot.set_radius(world.robot_radius[w])
        for i, (c, t) in enumerate(zip(self.humans, self.labels)):
            present = bool(world.human_mask[w, i])
            c.set_visible(present)
            t.set_visible(present)
            if present:
                c.center = tuple(world.human_pos[w, i])
                c.set_radius(world.human_radius[w, i])
                t.set_position(tuple(world.human_pos[w, i]))
        self.clock.set_text(f"t = {world.time[w]:.2f} s")
        self.fig.canvas.draw()
        frame = np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()
        if self.human:
            self.fig.canvas.flush_events()
        return frame

    def close(self) -> None:
        if self.human:
            import matplotlib.pyplot as plt

            plt.close(self.fig)
