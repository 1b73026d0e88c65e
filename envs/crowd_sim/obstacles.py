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
    "swept_disc_hits",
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


def _point_to_segment(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance ``[...]`` from points ``[..., 2]`` to the segments ``a -> b`` (``[..., 2]`` each),
    pairing them elementwise (numpy broadcasting)."""
    e = b - a
    length_sq = np.sum(e * e, axis=-1)
    t = np.clip(np.sum((points - a) * e, axis=-1) / np.where(length_sq > 0, length_sq, 1.0), 0.0, 1.0)
    closest = a + t[..., None] * e
    return np.sqrt(np.sum((points - closest) ** 2, axis=-1))


def point_segment_distance(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Distance ``[..., S]`` from each point ``[..., 2]`` to each segment: ``[S, 4]`` shared by every
    point, or ``[..., S, 4]`` segments of each point (leading dimensions broadcast)."""
    p = np.asarray(points, dtype=np.float64)[..., None, :]
    segments = np.asarray(segments, dtype=np.float64)
    return _point_to_segment(p, segments[..., :2], segments[..., 2:])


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
    """Distance ``[..., S]`` between the segments ``p0 -> p1`` (``[..., 2]`` each) and ``segments``
    (``[S, 4]``, or ``[..., S, 4]``; leading dimensions broadcast)."""
    a, b = segments[..., :2], segments[..., 2:]
    q0, q1 = p0[..., None, :], p1[..., None, :]

    def cross(o, u, v):
        return (u[..., 0] - o[..., 0]) * (v[..., 1] - o[..., 1]) - (u[..., 1] - o[..., 1]) * (v[..., 0] - o[..., 0])

    d1, d2 = cross(a, b, q0), cross(a, b, q1)
    d3, d4 = cross(q0, q1, a), cross(q0, q1, b)
    proper = (d1 * d2 < 0) & (d3 * d4 < 0)
    ends = np.minimum(_point_to_segment(q0, a, b), _point_to_segment(q1, a, b))
    # The obstacle's endpoints against the moving segment.
    back = np.minimum(_point_to_segment(a, q0, q1), _point_to_segment(b, q0, q1))
    return np.where(proper, 0.0, np.minimum(ends, back))


def swept_disc_hits(start: np.ndarray, end: np.ndarray, radius, segments: np.ndarray, mask=None) -> np.ndarray:
    """Whether a disc of ``radius`` moving straight from ``start`` to ``end`` (``[..., 2]``) comes
    closer than ``radius`` to one of ``segments`` at any time of the move (``[...]`` bool).

    ``segments``: ``[S, 4]`` (ax, ay, bx, by) shared by every move, or ``[..., S, 4]`` per move
    (an observation's ``obstacles``); ``mask`` ``[..., S]`` (optional): which of them count. All
    leading dimensions broadcast. The edge test of :func:`swept_disc_overlaps`, the simulator's
    robot-obstacle check.
    """
    start = np.asarray(start, dtype=np.float64)
    end = np.asarray(end, dtype=np.float64)
    segments = np.asarray(segments, dtype=np.float64)
    if segments.shape[-2] == 0:
        shape = np.broadcast_shapes(start.shape[:-1], end.shape[:-1], segments.shape[:-2])
        return np.zeros(shape, dtype=bool)
    d = _segment_segment_distance(start, end, segments)
    if mask is not None:
        d = np.where(np.asarray(mask).astype(bool), d, np.inf)
    return d.min(axis=-1) < np.asarray(radius, dtype=np.float64)


def swept_disc_overlaps(start: np.ndarray, end: np.ndarray, radius, polygons: Sequence) -> np.ndarray:
    """Whether a disc of ``radius`` moving straight from ``start`` to ``end`` (``[..., 2]``)
    overlaps an obstacle at any time of the move (``[...]`` bool): the step's collision check,
    as the human check uses the closest point of the step's relative motion."""
    start = np.asarray(start, dtype=np.float64)
    end = np.asarray(end, dtype=np.float64)
    segments = obstacle_segments(polygons)
    if len(segments) == 0:
        return np.zeros(start.shape[:-1], dtype=bool)
    near = swept_disc_hits(start, end, radius, segments)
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
