"""Named layouts of the observation vectors: the one place that says which column is what.

Every reader of ``obs["robot"]``, ``obs["humans"]`` (and ``humans_next``) indexes it through
these layouts instead of numbers, so adding a field is a change here only::

    from crowd_sim.fields import HUMAN, ROBOT

    robot[..., ROBOT.v_pref]        # one column (an int index): [...]
    robot[..., ROBOT.goal]          # a named group (a slice): [..., 2] = (gx, gy)
    humans[..., HUMAN.vel]          # [..., H, 2] = (vx, vy)

A layout works the same on numpy arrays and torch tensors (indices and slices only).
"""

from __future__ import annotations

from typing import Dict, Iterator, Mapping, Sequence, Tuple


class Layout:
    """An ordered tuple of field names, with each name an index and each group a slice.

    ``Layout(("px", "py", "vx", "vy"), groups={"pos": ("px", "py")})``: ``layout.px == 0``,
    ``layout.pos == slice(0, 2)``, ``len(layout) == 4``. A group must be contiguous.
    """

    def __init__(self, fields: Sequence[str], groups: Mapping[str, Sequence[str]] = ()):
        fields = tuple(fields)
        if len(set(fields)) != len(fields):
            raise ValueError(f"duplicate field names in {fields}")
        self.fields: Tuple[str, ...] = fields
        self.index: Dict[str, int] = {name: i for i, name in enumerate(fields)}
        self.groups: Dict[str, slice] = {}
        for group, names in dict(groups).items():
            idx = [self.index[n] for n in names]
            if idx != list(range(idx[0], idx[0] + len(idx))):
                raise ValueError(f"group {group!r} = {tuple(names)} is not contiguous in {fields}")
            self.groups[group] = slice(idx[0], idx[-1] + 1)
        clash = set(self.groups) & set(self.index)
        if clash:
            raise ValueError(f"group names {sorted(clash)} are also field names")

    def __getattr__(self, name: str):
        # Only reached for names that are not attributes: fields and groups.
        index = self.__dict__.get("index", {})
        if name in index:
            return index[name]
        groups = self.__dict__.get("groups", {})
        if name in groups:
            return groups[name]
        raise AttributeError(f"no field or group {name!r} (fields: {self.__dict__.get('fields')})")

    def __len__(self) -> int:
        return len(self.fields)

    def __iter__(self) -> Iterator[str]:
        return iter(self.fields)

    def __repr__(self) -> str:
        return f"Layout({self.fields})"

    def span(self, first: str, last: str) -> slice:
        """The slice from field ``first`` to field ``last``, both included."""
        return slice(self.index[first], self.index[last] + 1)


#: ``obs["robot"]`` ``[..., 9]``: position, velocity (m/s, world frame), radius, goal, preferred
#: speed, heading (rad).
ROBOT = Layout(
    ("px", "py", "vx", "vy", "radius", "gx", "gy", "v_pref", "theta"),
    groups={"pos": ("px", "py"), "vel": ("vx", "vy"), "goal": ("gx", "gy")},
)

#: ``obs["humans"]`` and ``obs["humans_next"]`` per slot ``[..., H, 5]``: position, velocity, radius.
HUMAN = Layout(("px", "py", "vx", "vy", "radius"), groups={"pos": ("px", "py"), "vel": ("vx", "vy")})

#: The field names (kept for callers that want plain tuples).
ROBOT_FIELDS = ROBOT.fields
HUMAN_FIELDS = HUMAN.fields
