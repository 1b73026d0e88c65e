"""Static obstacles of a crowd world: the geometry every part of the simulator shares.

Obstacles are the config's ``obstacles``: polygons ``[k, 2]`` (m, world frame) with their vertices
in counter-clockwise order, or ``k = 2`` for one two-sided segment (a thin wall), as the ORCA
kernel takes them (:func:`crowd_sim.orca.orca_velocities`, ``obstacles=``). The same polygons are
shared by every world of a batch and every episode of an env.

The functions here answer what the scenarios (where humans may start), the world (when the robot
hits an obstacle), the observation (which edges the robot sees) and the tests ask::

    import numpy as np
    from crowd_sim.obstacles import disc_overlaps, obstacle_segments, signed_distance

    square = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
    segments = obstacle_segments([square])  # [4, 4]: (ax, ay, bx, by) per edge
    print(signed_distance(np.array([[0.0, 0.0], [1.5, 0.0]]), [square]))  # [-0.5  1. ]
    print(disc_overlaps(np.array([0.0, 0.75]), 0.3, [square]))  # True: the disc reaches the edge
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = [
    "as_polygons",
    "obstacle_segments",
    "point_segment_distance",
    "points_inside",
    "signed_distance",
    "disc_overlaps",
    "swept_disc_overlaps",
    "visible_segments",
]


def as_polygons(obstacles: Sequence) -> list:
    """The obstacles as a list of float64 arrays ``[k, 2]`` (a config's tuples, or arrays)."""
    return [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in obstacles]


def obstacle_segments(polygons: Sequence) -> np.ndarray:
    """Every edge of ``polygons`` as ``[S, 4]`` = (ax, ay, bx, by): a polygon of ``k >= 3``
    vertices has ``k`` edges (closed), a segment (``k = 2``) one."""
    rows = []
    for p in as_polygons(polygons):
        if len(p) == 2:
            rows.append(np.concatenate([p[0], p[1]])[None])
        else:
            rows.append(np.concatenate([p, np.roll(p, -1, axis=0)], axis=1))
    return np.concatenate(rows, axis=0) if rows else np.zeros((0, 4))


def point_segment_distance(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Distance ``[..., S]`` from each point ``[..., 2]`` to each segment ``[S, 4]``."""
    p = np.asarray(points, dtype=np.float64)[..., None, :]
    a, b = segments[:, :2], segments[:, 2:]
    e = b - a
    length_sq = np.sum(e * e, axis=-1)
    t = np.clip(np.sum((p - a) * e, axis=-1) / np.where(length_sq > 0, length_sq, 1.0), 0.0, 1.0)
    closest = a + t[..., None] * e
    return np.sqrt(np.sum((p - closest) ** 2, axis=-1))


def points_inside(points: np.ndarray, polygons: Sequence) -> np.ndarray:
    """Whether each point ``[..., 2]`` lies strictly inside any polygon (``[...]`` bool; a
    two-sided segment has no inside). Even-odd ray casting, one polygon at a time."""
    p = np.asarray(points, dtype=np.float64)
    x, y = p[..., 0, None], p[..., 1, None]
    inside = np.zeros(p.shape[:-1], dtype=bool)
    for poly in as_polygons(polygons):
        if len(poly) < 3:
            continue
        ax, ay = poly[:, 0], poly[:, 1]
        bx, by = np.roll(ax, -1), np.roll(ay, -1)
        straddles = (ay > y) != (by > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_cross = ax + (y - ay) * (bx - ax) / (by - ay)
        crossings = np.sum(straddles & (x < x_cross), axis=-1)
        inside |= crossings % 2 == 1
    return inside


def signed_distance(points: np.ndarray, polygons: Sequence) -> np.ndarray:
    """Distance ``[...]`` (m) from each point ``[..., 2]`` to the nearest obstacle edge, negative
    inside a polygon; ``inf`` without obstacles."""
    segments = obstacle_segments(polygons)
    p = np.asarray(points, dtype=np.float64)
    if len(segments) == 0:
        return np.full(p.shape[:-1], np.inf)
    d = point_segment_distance(p, segments).min(axis=-1)
    return np.where(points_inside(p, polygons), -d, d)


def disc_overlaps(centres: np.ndarray, radius, polygons: Sequence) -> np.ndarray:
    """Whether a disc of ``radius`` at each centre ``[..., 2]`` overlaps an obstacle: its centre
    inside a polygon or an edge closer than ``radius`` (``[...]`` bool)."""
    return signed_distance(centres, polygons) < np.asarray(radius, dtype=np.float64)


def _segment_segment_distance(p0: np.ndarray, p1: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Distance ``[..., S]`` between the segments ``p0 -> p1`` (``[..., 2]`` each) and ``segments``."""
    a, b = segments[:, :2], segments[:, 2:]
    q0, q1 = p0[..., None, :], p1[..., None, :]

    def cross(o, u, v):
        return (u[..., 0] - o[..., 0]) * (v[..., 1] - o[..., 1]) - (u[..., 1] - o[..., 1]) * (v[..., 0] - o[..., 0])

    d1, d2 = cross(a, b, q0), cross(a, b, q1)
    d3, d4 = cross(q0, q1, a), cross(q0, q1, b)
    proper = (d1 * d2 < 0) & (d3 * d4 < 0)
    move = np.concatenate([p0, p1], axis=-1).reshape(-1, 4)
    ends = np.minimum(point_segment_distance(p0, segments), point_segment_distance(p1, segments))
    # The obstacle's endpoints against the moving segment: [S, N] -> [..., S].
    back = np.minimum(point_segment_distance(a, move), point_segment_distance(b, move)).T
    back = back.reshape(p0.shape[:-1] + (len(segments),))
    return np.where(proper, 0.0, np.minimum(ends, back))


def swept_disc_overlaps(start: np.ndarray, end: np.ndarray, radius, polygons: Sequence) -> np.ndarray:
    """Whether a disc of ``radius`` moving straight from ``start`` to ``end`` (``[..., 2]``)
    overlaps an obstacle at any time of the move (``[...]`` bool): the step's collision check,
    as the human check uses the closest point of the step's relative motion."""
    start = np.asarray(start, dtype=np.float64)
    end = np.asarray(end, dtype=np.float64)
    segments = obstacle_segments(polygons)
    if len(segments) == 0:
        return np.zeros(start.shape[:-1], dtype=bool)
    near = _segment_segment_distance(start, end, segments).min(axis=-1) < np.asarray(radius, dtype=np.float64)
    # A move that stays inside a polygon crosses no edge: the start point tells.
    return near | points_inside(start, polygons) | points_inside(end, polygons)


def visible_segments(segments: np.ndarray, robot_pos: np.ndarray, slots: int) -> tuple:
    """The obstacle edges each robot observes: its ``slots`` nearest, nearest first.

    ``segments`` ``[S, 4]``, ``robot_pos`` ``[N, 2]``. Returns ``(edges [N, slots, 4], mask
    [N, slots])`` (float64; padded slots are zeros with mask 0).
    """
    n = len(robot_pos)
    out = np.zeros((n, slots, 4))
    mask = np.zeros((n, slots))
    if len(segments) == 0 or slots == 0:
        return out, mask
    d = point_segment_distance(robot_pos, segments)  # [N, S]
    order = np.argsort(d, axis=1, kind="stable")[:, :slots]
    k = order.shape[1]
    out[:, :k] = segments[order]
    mask[:, :k] = 1.0
    return out, mask
