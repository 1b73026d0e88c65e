"""A navigation controller for a robot: an exported policy, run with onnxruntime.

:class:`Controller` needs numpy and onnxruntime only (no torch, Stable-Baselines3 or simulator;
onnxruntime is imported when a file is opened). It takes what a robot's perception gives, the
robot's pose and velocity, the goal and the humans' positions over time, and returns a velocity
command::

    controller = Controller.from_onnx("policy.onnx")  # written by `sb3-crowd export`
    vx, vy = controller.act(robot_pose, robot_velocity, goal, humans_xy, humans_radius, t)

Per call it (1) associates the humans it is given with the ones it saw before and estimates their
velocities (below), (2) applies the stop rules (goal reached, a human touching the robot), else
(3) runs the exported graph and returns the chosen action's velocity: a value policy's one-step
lookahead over the discrete actions with constant-velocity human prediction, or a PPO, A2C, DQN
or SAC model's greedy action (:mod:`sb3_crowd.export`). :attr:`Controller.last` holds the whole :class:`Decision` (status, action index, Q
values, the velocities it estimated).

**Commands.** Holonomic models (all shipped ones): ``(vx, vy)`` in m/s in the world frame (a
model with velocity actions, SAC's: its action, within the file's ``action_bounds``).
Unicycle models: ``(v, dtheta)``: turn by ``dtheta`` rad, then drive at ``v`` m/s along the new
heading for one time step (the simulator's unicycle step; a base that takes an angular rate gets
``dtheta / time_step`` rad/s). Stop is ``(0, 0)`` for both.

**Humans' velocities.** Each human seen is a track. A new call's positions are matched to the
tracks' predicted positions (last position + velocity · elapsed time) greedily, nearest pair
first, a pair only while it is closer than ``gate_speed`` · elapsed time; ``humans_ids``, when
perception has them, match by id instead. A matched track's velocity is the finite difference of
its positions smoothed exponentially, ``v ← α (p_t − p_prev) / (t − t_prev) + (1 − α) v`` with
α = ``smoothing`` (1, the default: the plain finite difference, which is exactly what the
simulator's observations hold, since its humans move at constant velocity over a step; about 0.5
for noisy positions). A human seen for the first time has velocity 0 (the simulator's humans
start at rest). A track not seen is kept for ``track_timeout`` s (so a human hidden for a frame or
two keeps its velocity) and then dropped. Written here with numpy rather than with a tracking
library (filterpy, scipy's assignment solver) to keep the controller's dependencies at numpy and
onnxruntime; greedy matching is optimal enough when humans are farther apart than they move
in a step.

**Bad input and stop rules.** NaN or inf in any input, a wrong shape, a non-positive radius, or a
time that does not increase: ``ValueError``. A file that is not an sb3-crowd export (or of an
unknown format version): ``ValueError`` from :meth:`Controller.from_onnx`. Goal reached (the
robot's centre within ``goal_tolerance`` of the goal, default the robot's radius, the
simulator's success rule): stop, status ``"goal_reached"``. A human touching or inside the
robot (centre distance below the sum of the radii): stop, status ``"collision"``. An empty crowd
(``humans_xy`` of shape ``[0, 2]``): the policy runs with one padded, absent slot (as for an
observation without humans); status ``"move"``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Optional, Sequence

import numpy as np

#: The ``format`` metadata of a file :mod:`sb3_crowd.export` writes and the versions read here
#: (version 1: value policies only, without ``policy_kind`` and ``action_type``).
FORMAT = "sb3-crowd-value-policy"
FORMAT_VERSIONS = (1, 2)
INPUT_NAMES = ("robot", "humans", "humans_mask")
OUTPUT_NAMES = ("q_values", "action")
#: The outputs of each kind of export, ``(policy_kind, action_type)`` → names (as
#: :data:`sb3_crowd.export.OUTPUTS`; repeated here so that this module needs no torch).
OUTPUTS = {
    ("lookahead", "discrete"): OUTPUT_NAMES,
    ("q_network", "discrete"): ("q_values", "action"),
    ("actor", "discrete"): ("action_logits", "action"),
    ("actor", "velocity"): ("action",),
}
#: Decision statuses.
MOVE, GOAL_REACHED, COLLISION = "move", "goal_reached", "collision"


@dataclass
class Decision:
    """One call of :meth:`Controller.act`.

    ``command`` ``[2]`` (see the module docstring), ``status`` (``"move"``, ``"goal_reached"``,
    ``"collision"``), ``action`` (index into the action table; -1 when stopped by a rule and for
    velocity actions), ``q_values`` ``[n_actions]`` (value policies and DQN; ``None`` otherwise
    and when stopped by a rule), ``humans_velocity`` ``[n, 2]`` (m/s, the estimates given to the
    policy, in the order of ``humans_xy``), ``track_ids`` ``[n]``, ``action_logits``
    ``[n_actions]`` (PPO and A2C on discrete actions; ``None`` otherwise).
    """

    command: np.ndarray
    status: str
    action: int = -1
    q_values: Optional[np.ndarray] = None
    humans_velocity: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    track_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    action_logits: Optional[np.ndarray] = None


def read_metadata(session: Any) -> Dict[str, Any]:
    """The export's metadata (JSON values decoded) from an onnxruntime session; a ``ValueError``
    for a file that is not an sb3-crowd export of a known format version."""
    raw = dict(session.get_modelmeta().custom_metadata_map)
    if raw.get("format") != FORMAT:
        raise ValueError(
            f"not an sb3-crowd policy export (metadata format {raw.get('format')!r}, expected {FORMAT!r}); "
            "write one with `sb3-crowd export --model M --out policy.onnx`"
        )
    meta: Dict[str, Any] = {}
    for key, value in raw.items():
        try:
            meta[key] = json.loads(value)
        except ValueError:
            meta[key] = value
    if meta.get("format_version") not in FORMAT_VERSIONS:
        raise ValueError(
            f"unsupported export format version {meta.get('format_version')!r} (this reader: {FORMAT_VERSIONS})"
        )
    meta.setdefault("policy_kind", "lookahead")
    meta.setdefault("action_type", "discrete")
    kind = (meta["policy_kind"], meta["action_type"])
    if kind not in OUTPUTS:
        raise ValueError(f"unknown policy kind {kind[0]!r} with {kind[1]!r} actions (this reader: {sorted(OUTPUTS)})")
    inputs = tuple(i.name for i in session.get_inputs())
    outputs = tuple(o.name for o in session.get_outputs())
    if inputs != INPUT_NAMES or outputs != OUTPUTS[kind]:
        raise ValueError(
            f"export with inputs {inputs} and outputs {outputs}, expected {INPUT_NAMES} and {OUTPUTS[kind]}"
        )
    return meta


def session_options(threads: int = 1) -> Any:
    """onnxruntime session options for one decision at a time: ``threads`` intra-op threads (1:
    one core, no thread hand-offs for a graph of small operations), one inter-op thread,
    sequential execution, every graph optimisation (Gemm + bias + ReLU fusion, constant folding)."""
    import onnxruntime as ort

    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads must be an int >= 1, got {threads!r}")
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return options


def _finite(name: str, value: Any, shape: Sequence[int]) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.shape != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or inf: {a.tolist()}")
    return a


class Controller:
    """A crowd-navigation controller over an exported policy (see the module docstring).

    :param session: an onnxruntime ``InferenceSession`` of a file written by :mod:`sb3_crowd.export`.
    :param robot_radius: the robot's radius in m (default: the model's training value).
    :param v_pref: the robot's preferred speed in m/s (default: the model's; the action speeds
        are fixed by the model's action table).
    :param smoothing: α of the humans' velocity filter, in (0, 1] (1: plain finite differences).
    :param gate_speed: m/s; a position matches a track only within ``gate_speed`` · elapsed time
        of the track's prediction.
    :param track_timeout: s a track is kept without being seen.
    :param goal_tolerance: m; stop when the robot's centre is this close to the goal (default:
        the robot's radius).
    """

    def __init__(
        self,
        session: Any,
        *,
        robot_radius: Optional[float] = None,
        v_pref: Optional[float] = None,
        smoothing: float = 1.0,
        gate_speed: float = 3.0,
        track_timeout: float = 1.0,
        goal_tolerance: Optional[float] = None,
    ):
        self.session = session
        self.metadata = read_metadata(session)
        config = self.metadata["config"]
        self.config: Dict[str, Any] = config
        self.kinematics: str = self.metadata["kinematics"]
        self.time_step = float(self.metadata["time_step"])
        self.policy_kind: str = self.metadata["policy_kind"]
        self.action_type: str = self.metadata["action_type"]
        self.output_names = OUTPUTS[(self.policy_kind, self.action_type)]
        if self.action_type == "discrete":
            self.action_table = np.asarray(self.metadata["action_table"], dtype=np.float64)  # [A, 2]
            speed, angle = self.action_table[:, 0], self.action_table[:, 1]
            if self.kinematics == "holonomic":  # computed as the simulator computes an action's velocity
                self.commands = np.stack([speed * np.cos(angle), speed * np.sin(angle)], axis=-1)
            else:
                self.commands = self.action_table.copy()
        else:  # the policy's output is the command, within these bounds ([2, 2]: low, high)
            self.action_bounds = np.asarray(self.metadata["action_bounds"], dtype=np.float64)
        self.robot_radius = float(config["robot_radius"] if robot_radius is None else robot_radius)
        self.v_pref = float(config["robot_v_pref"] if v_pref is None else v_pref)
        self.goal_tolerance = float(self.robot_radius if goal_tolerance is None else goal_tolerance)
        for name, value in (
            ("robot_radius", self.robot_radius),
            ("v_pref", self.v_pref),
            ("gate_speed", gate_speed),
            ("track_timeout", track_timeout),
        ):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if not (np.isfinite(self.goal_tolerance) and self.goal_tolerance >= 0):
            raise ValueError(f"goal_tolerance must be a finite number >= 0, got {goal_tolerance!r}")
        if not (0.0 < float(smoothing) <= 1.0):
            raise ValueError(f"smoothing must be in (0, 1], got {smoothing!r}")
        self.smoothing = float(smoothing)
        self.gate_speed = float(gate_speed)
        self.track_timeout = float(track_timeout)
        self.last: Optional[Decision] = None
        self.reset()

    @classmethod
    def from_onnx(cls, path: str | Path, *, threads: int = 1, **kwargs: Any) -> "Controller":
        """A controller over the exported file ``path``; onnxruntime on the CPU with ``threads``
        intra-op threads (1 by default: one core, predictable latency). Further keyword arguments
        go to :class:`Controller`."""
        import onnxruntime as ort

        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no exported policy file {str(path)!r}")
        try:
            session = ort.InferenceSession(
                str(path), sess_options=session_options(int(threads)), providers=["CPUExecutionProvider"]
            )
        except Exception as exc:  # onnxruntime's InvalidProtobuf, Fail, ...
            raise ValueError(f"{path}: not a readable ONNX file ({type(exc).__name__}: {str(exc)[:200]})") from None
        try:
            return cls(session, **kwargs)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None

    def reset(self) -> None:
        """Forget every track and the last time (a new episode, or perception restarted)."""
        self._t: Optional[float] = None
        self._pos = np.zeros((0, 2))
        self._vel = np.zeros((0, 2))
        self._seen = np.zeros(0)
        self._ids = np.zeros(0, dtype=np.int64)
        self._external = np.zeros(0, dtype=object)
        self._next_id = 0

    # -- tracking -------------------------------------------------------------------------------
    def _associate(self, xy: np.ndarray, t: float, ids: Optional[Sequence[Any]]) -> np.ndarray:
        """For each of ``n`` positions, the index of its track or -1 (a new human) ``[n]``."""
        n, k = len(xy), len(self._pos)
        match = np.full(n, -1, dtype=np.int64)
        if n == 0 or k == 0:
            return match
        if ids is not None:
            where = {key: i for i, key in enumerate(self._external)}
            for j, key in enumerate(ids):
                match[j] = where.get(key, -1)
            return match
        elapsed = t - self._seen  # [k]
        predicted = self._pos + self._vel * elapsed[:, None]
        dist = np.linalg.norm(xy[:, None, :] - predicted[None, :, :], axis=2)  # [n, k]
        allowed = dist <= self.gate_speed * elapsed[None, :]
        order = np.argsort(np.where(allowed, dist, np.inf), axis=None, kind="stable")
        order = order[: int(allowed.sum())]  # the allowed pairs, nearest first
        used_det, used_track = [False] * n, [False] * k
        for j, i in zip((order // k).tolist(), (order % k).tolist()):  # Python ints: no numpy scalars
            if used_det[j] or used_track[i]:
                continue
            match[j] = i
            used_det[j] = used_track[i] = True
        return match

    def _update_tracks(self, xy: np.ndarray, t: float, ids: Optional[Sequence[Any]]) -> tuple:
        match = self._associate(xy, t, ids)
        n = len(xy)
        vel = np.zeros((n, 2))
        known = match >= 0
        if known.any():
            i = match[known]
            raw = (xy[known] - self._pos[i]) / (t - self._seen[i])[:, None]
            vel[known] = self.smoothing * raw + (1.0 - self.smoothing) * self._vel[i]
        track_ids = np.where(known, self._ids[np.maximum(match, 0)] if len(self._ids) else -1, -1)
        new = ~known
        track_ids[new] = np.arange(self._next_id, self._next_id + int(new.sum()))
        self._next_id += int(new.sum())
        # Tracks not seen now stay until they time out.
        unseen = np.ones(len(self._pos), bool)
        unseen[match[known]] = False
        keep = unseen & (t - self._seen <= self.track_timeout)
        external = np.full(n, None, dtype=object)
        if ids is not None:
            for j in range(n):  # element by element: an id may be a tuple
                external[j] = ids[j]
        self._pos = np.concatenate([xy, self._pos[keep]])
        self._vel = np.concatenate([vel, self._vel[keep]])
        self._seen = np.concatenate([np.full(n, t), self._seen[keep]])
        self._ids = np.concatenate([track_ids, self._ids[keep]])
        self._external = np.concatenate([external, self._external[keep]])
        return vel, track_ids

    # -- acting ---------------------------------------------------------------------------------
    def act(
        self,
        robot_pose: Sequence[float],
        robot_velocity: Sequence[float],
        goal: Sequence[float],
        humans_xy: Any,
        humans_radius: Any,
        t: float,
        humans_ids: Optional[Sequence[Any]] = None,
    ) -> np.ndarray:
        """The command ``[2]`` for this instant (see the module docstring).

        :param robot_pose: (x, y, θ): m, m, rad (world frame).
        :param robot_velocity: (vx, vy) m/s, world frame (odometry).
        :param goal: (gx, gy) m.
        :param humans_xy: ``[n, 2]`` m, the humans seen now (``n`` may change between calls, 0 too).
        :param humans_radius: m, a scalar or ``[n]``.
        :param t: time in s; must increase from call to call.
        :param humans_ids: optional ``[n]`` hashable ids from perception (then tracks match by id).
        """
        pose = _finite("robot_pose", robot_pose, (3,))
        velocity = _finite("robot_velocity", robot_velocity, (2,))
        goal = _finite("goal", goal, (2,))
        xy = np.asarray(humans_xy, dtype=np.float64)
        if xy.size == 0:
            xy = xy.reshape(0, 2)
        if xy.ndim != 2 or xy.shape[1] != 2:
            raise ValueError(f"humans_xy must have shape [n, 2], got {xy.shape}")
        xy = _finite("humans_xy", xy, xy.shape)
        n = len(xy)
        radius = np.asarray(humans_radius, dtype=np.float64)
        radius = np.full(n, float(radius)) if radius.ndim == 0 else radius
        radius = _finite("humans_radius", radius, (n,))
        if (radius <= 0).any():
            raise ValueError(f"humans_radius must be > 0, got {radius.tolist()}")
        if humans_ids is not None and len(humans_ids) != n:
            raise ValueError(f"humans_ids has {len(humans_ids)} ids for {n} humans")
        if humans_ids is not None and len(set(humans_ids)) != n:
            raise ValueError(f"humans_ids must be distinct, got {list(humans_ids)}")
        t = float(t)
        if not np.isfinite(t):
            raise ValueError(f"t must be finite, got {t!r}")
        if self._t is not None and t <= self._t:
            raise ValueError(f"t must increase between calls: got {t} after {self._t}")
        humans_vel, track_ids = self._update_tracks(xy, t, humans_ids)
        self._t = t

        def stop(status: str) -> np.ndarray:
            self.last = Decision(np.zeros(2), status, humans_velocity=humans_vel, track_ids=track_ids)
            return self.last.command

        if np.hypot(*(goal - pose[:2])) < self.goal_tolerance:
            return stop(GOAL_REACHED)
        if n and (np.linalg.norm(xy - pose[:2], axis=1) < radius + self.robot_radius).any():
            return stop(COLLISION)
        robot = np.array(
            [[pose[0], pose[1], velocity[0], velocity[1], self.robot_radius, goal[0], goal[1], self.v_pref, pose[2]]],
            dtype=np.float32,
        )
        humans = np.zeros((1, max(n, 1), 5), dtype=np.float32)  # one absent slot for an empty crowd
        mask = np.zeros((1, max(n, 1)), dtype=np.float32)
        if n:
            humans[0, :, 0:2] = xy
            humans[0, :, 2:4] = humans_vel
            humans[0, :, 4] = radius
            mask[0] = 1.0
        outputs = self.session.run(list(self.output_names), {"robot": robot, "humans": humans, "humans_mask": mask})
        if self.action_type == "velocity":
            low, high = self.action_bounds
            command = np.clip(outputs[0][0].astype(np.float64), low, high)
            self.last = Decision(command, MOVE, -1, None, humans_vel, track_ids)
            return command.copy()
        scores, action = outputs
        a = int(action[0])
        command = self.commands[a].copy()
        if self.policy_kind == "actor":
            self.last = Decision(command, MOVE, a, None, humans_vel, track_ids, action_logits=scores[0])
        else:
            self.last = Decision(command, MOVE, a, scores[0], humans_vel, track_ids)
        return command.copy()
