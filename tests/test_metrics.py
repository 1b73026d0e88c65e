"""The social-navigation metrics, hand-computed on constructed trajectories; their intervals; the
eval JSON, ``--episodes-out`` and reproduce's interval table (docs/evaluation.md)."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from sb3_crowd import evaluation as ev
from sb3_crowd.baselines import ORCAPolicy
from sb3_crowd.evaluation import (
    METRICS,
    REPORT_KEYS,
    ROW_KEYS,
    EpisodeRecord,
    Episodes,
    Metric,
    Trajectories,
    evaluate,
    intervals,
    json_row,
    register_metric,
    summarize,
    unregister_metric,
)

INVISIBLE = "CrowdNav/CircleCrossing-v0"
DT = 0.25
R = 0.3  # robot and human radius


def traj(robot_pos, robot_vel=None, human_pos=None, human_vel=None, goal=(0.0, 4.0), event="success"):
    """One episode of ``T = len(robot_pos) - 1`` steps as a one-episode :class:`Trajectories`.

    ``robot_vel`` defaults to the positions' differences / dt (zero at t = 0); ``human_pos``
    ``[T+1, H, 2]`` (no humans by default), ``human_vel`` defaults to zero."""
    p = np.asarray(robot_pos, dtype=float)
    T = len(p) - 1
    v = np.vstack([np.zeros((1, 2)), np.diff(p, axis=0) / DT]) if robot_vel is None else np.asarray(robot_vel, float)
    hp = np.zeros((T + 1, 0, 2)) if human_pos is None else np.asarray(human_pos, dtype=float)
    hv = np.zeros_like(hp) if human_vel is None else np.asarray(human_vel, dtype=float)
    H = hp.shape[1]
    return Trajectories(
        dt=DT,
        steps=np.array([T]),
        event=np.array([event]),
        robot_pos=p[None],
        robot_vel=v[None],
        robot_goal=np.array([goal], dtype=float),
        robot_radius=np.array([R]),
        human_pos=hp[None],
        human_vel=hv[None],
        human_radius=np.full((1, H), R),
        human_mask=np.ones((1, H), dtype=bool),
    )


def batch(*ts: Trajectories) -> Trajectories:
    """Several one-episode trajectories as one batch, padded (by repeating the last state) to the longest."""
    T = max(t.robot_pos.shape[1] for t in ts)

    def pad(a):  # [1, T_i, ...] -> [1, T, ...]
        return np.concatenate([a, np.repeat(a[:, -1:], T - a.shape[1], axis=1)], axis=1)

    H = max(t.human_pos.shape[2] for t in ts)

    def pad_h(a, fill=0.0):
        extra = H - a.shape[-2] if a.ndim == 4 else H - a.shape[-1]
        if a.ndim == 4:
            return np.concatenate([a, np.full(a.shape[:2] + (extra, 2), fill)], axis=2)
        return np.concatenate([a, np.full(a.shape[:1] + (extra,), fill, dtype=a.dtype)], axis=1)

    return Trajectories(
        dt=DT,
        steps=np.concatenate([t.steps for t in ts]),
        event=np.concatenate([t.event for t in ts]),
        robot_pos=np.concatenate([pad(t.robot_pos) for t in ts]),
        robot_vel=np.concatenate([pad(t.robot_vel) for t in ts]),
        robot_goal=np.concatenate([t.robot_goal for t in ts]),
        robot_radius=np.concatenate([t.robot_radius for t in ts]),
        human_pos=np.concatenate([pad_h(pad(t.human_pos)) for t in ts]),
        human_vel=np.concatenate([pad_h(pad(t.human_vel)) for t in ts]),
        human_radius=np.concatenate([pad_h(t.human_radius, R) for t in ts]),
        human_mask=np.concatenate([pad_h(t.human_mask, False) for t in ts]),
    )


def measure(key: str, tr: Trajectories) -> np.ndarray:
    return METRICS[key].measure(tr)


def straight(n_steps: int, step: float = 1.0, start=(0.0, -4.0)):
    """Robot positions straight up the y axis, ``step`` m per step."""
    return [(start[0], start[1] + step * k) for k in range(n_steps + 1)]


# -- the metrics on constructed trajectories ------------------------------------------------------
def test_spl_straight_detour_and_failure():
    direct = traj(straight(8))  # 8 m in 8 steps, start-goal 8 m
    detour = traj([(0, -4), (3, 0), (0, 4)])  # 5 m + 5 m for a straight line of 8 m
    failed = traj(straight(8), event="collision")
    short = traj([(0, -4), (0, 3.8)])  # success within the goal radius: path < straight line
    np.testing.assert_allclose(measure("spl", batch(direct, detour, failed, short)), [1.0, 0.8, 0.0, 1.0])


def test_path_length_of_the_trajectory():
    tr = batch(traj([(0, -4), (3, 0), (0, 4)]), traj(straight(3)))
    np.testing.assert_allclose(tr.path_length, [10.0, 3.0])  # the padding of the second adds nothing


def test_stalled_time_counts_steps_below_the_stall_speed():
    # speeds of steps 1..5: 1, 0, 0, 0.03, 1 (m/s): three below 0.05 m/s
    v = [(0, 0), (0, 1), (0, 0), (0, 0), (0, 0.03), (0, 1)]
    p = np.cumsum(np.array(v) * DT, axis=0)
    assert measure("stalled_time", traj(p, robot_vel=v))[0] == pytest.approx(3 * DT)


def test_failure_to_progress_needs_a_window_without_progress():
    w = int(ev.PROGRESS_WINDOW / DT)  # 20 steps
    moving = traj(straight(30, 0.1))  # 0.1 m per step: 2 m per window
    waiting = traj(straight(5, 0.1) + [(0, -3.5)] * 22 + [(0, -3.4), (0, -3.3)])  # 22 steps still
    short = traj([(0, -4)] * (w - 1))  # still, but shorter than one window
    np.testing.assert_array_equal(measure("failure_to_progress", batch(moving, waiting, short)), [0, 1, 0])


def test_speed_acceleration_and_jerk():
    # speeds 1, 2, 2 m/s along y from rest: a = 4, 4, 0 m/s^2; j (t >= 2) = 0, 16 m/s^3
    v = [(0, 0), (0, 1), (0, 2), (0, 2)]
    tr = traj(np.cumsum(np.array(v) * DT, axis=0), robot_vel=v)
    assert measure("speed_mean", tr)[0] == pytest.approx(5 / 3)
    assert measure("speed_max", tr)[0] == pytest.approx(2.0)
    assert measure("acceleration_mean", tr)[0] == pytest.approx(8 / 3)
    assert measure("acceleration_max", tr)[0] == pytest.approx(4.0)
    assert measure("jerk_mean", tr)[0] == pytest.approx(8.0)
    assert measure("jerk_max", tr)[0] == pytest.approx(16.0)


def test_jerk_is_vector_valued_and_undefined_for_one_step():
    # a reversal at constant speed: a_1 = (0, 4), a_2 = (0, -8): |j_2| = 12 / dt = 48
    v = [(0, 0), (0, 1), (0, -1)]
    tr = batch(traj(np.cumsum(np.array(v) * DT, axis=0), robot_vel=v), traj(straight(1)))
    np.testing.assert_allclose(measure("jerk_mean", tr), [48.0, np.nan])
    np.testing.assert_allclose(measure("acceleration_max", tr), [8.0, 16.0])  # 0 -> 4 m/s in one step


def test_path_irregularity_is_heading_change_per_metre():
    east_north_east = traj([(0, 0), (1, 0), (1, 1), (2, 1)])  # turns of pi/2 twice over 3 m
    with_a_stop = traj([(0, 0), (1, 0), (1, 0), (1, 1)])  # the stop carries the heading: pi/2 over 2 m
    wrap = traj([(0, 0), (-1, 0.17632698), (-2, 0)])  # 170 deg then -170 deg: a 20 deg turn
    line = traj(straight(4))
    still = traj([(0, 0)] * 3)
    got = measure("path_irregularity", batch(east_north_east, with_a_stop, wrap, line, still))
    path_wrap = 2 * math.hypot(1, 0.17632698)
    np.testing.assert_allclose(got, [np.pi / 3, np.pi / 4, math.radians(20) / path_wrap, 0.0, np.nan], atol=1e-7)


def _approach():
    """Robot still at the origin; one human walking in from x = 2 m: edge distances at
    t = 0..4 of 1.4, 1.4, 0.4, 0.3, 1.0 m (centre distances minus 0.6 m)."""
    robot = [(0, 0)] * 5
    human = np.array([[(2.0, 0)], [(2.0, 0)], [(1.0, 0)], [(0.9, 0)], [(1.6, 0)]])
    return traj(robot, robot_vel=np.zeros((5, 2)), human_pos=human)


def test_min_dist_is_the_smallest_edge_distance_at_the_states():
    tr = batch(_approach(), traj(straight(2)))  # the second has no humans
    np.testing.assert_allclose(measure("min_dist", tr), [0.3, np.nan])


def test_space_intrusions_share_of_steps():
    tr = _approach()  # steps 1..4: 1.4, 0.4, 0.3, 1.0 m
    assert measure("personal_space_intrusion", tr)[0] == pytest.approx(2 / 4)  # < 0.45 m
    assert measure("social_space_intrusion", tr)[0] == pytest.approx(3 / 4)  # < 1.2 m
    assert ev.space_intrusion(1.5)(tr)[0] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="radius"):
        ev.space_intrusion(0)


def test_time_to_collision_constant_velocity():
    radius = np.full(5, 0.6)
    rel_pos = np.array([(5.0, 0), (5.0, 0), (0, 5.0), (0.3, 0), (5.0, 0.5)])
    rel_vel = np.array([(-2.0, 0), (1.0, 0), (1.0, 0), (1.0, 0), (-1.0, 0)])
    got = ev.time_to_collision(rel_pos, rel_vel, radius)
    # head-on at 2 m/s closing over 4.4 m; moving apart; passing by; overlapping now; grazing
    want = [2.2, np.inf, np.inf, 0.0, 5.0 - math.sqrt(0.6**2 - 0.5**2)]
    np.testing.assert_allclose(got, want)


def test_min_ttc_of_an_episode():
    # robot at 1 m/s east, human 5 m ahead walking west at 1 m/s; at t = 2 the gap is 4 - 0.6 m, closing at 2 m/s
    T = 2
    robot = [(0.25 * k, 0) for k in range(T + 1)]
    rv = [(0, 0)] + [(1.0, 0)] * T
    human = np.array([[(5.0 - 0.25 * k, 0)] for k in range(T + 1)])
    hv = np.array([[(0, 0)]] + [[(-1.0, 0)]] * T)
    meeting = traj(robot, robot_vel=rv, human_pos=human, human_vel=hv)
    parallel = traj(robot, robot_vel=rv, human_pos=human + [0, 3.0], human_vel=np.zeros_like(hv) + [1.0, 0])
    got = measure("min_ttc", batch(meeting, parallel, traj(straight(2))))
    np.testing.assert_allclose(got, [(4.0 - 0.6) / 2, np.inf, np.nan])


def test_trajectory_metrics_average_over_the_episodes_that_count():
    recs = [
        EpisodeRecord(0, "success", 10.0, 40, 0.5, 0, 0.3, 8.0, {"min_ttc": 2.0, "min_dist": 0.5}),
        EpisodeRecord(1, "success", 10.0, 40, 0.5, 0, 0.3, 8.0, {"min_ttc": math.inf, "min_dist": 0.3}),
        EpisodeRecord(2, "success", 10.0, 40, 0.5, 0, math.inf, 8.0, {"min_ttc": math.nan, "min_dist": math.nan}),
    ]
    m = summarize(recs)
    assert m["min_ttc"] == 2.0  # the episode that never met a human and the one without humans left out
    assert m["min_dist"] == pytest.approx(0.4)


def test_records_without_trajectory_values_still_summarize():
    """Records written before the trajectory metrics existed (no ``values``): those metrics are None."""
    m = summarize([dict(case=0, event="success", time=10.0, steps=40, discounted_reward=0.5,
                        discomfort_steps=0, min_separation=0.3, path_length=8.0)])  # fmt: skip
    assert m["success_rate"] == 1.0 and m["spl"] is None and m["min_ttc"] is None
    assert intervals(m)["spl_ci"] is None


# -- intervals ---------------------------------------------------------------------------------------
def _wilson_by_hand(k, n, z=1.959963984540054):
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return centre - half, centre + half


@pytest.mark.parametrize("k,n", [(0, 10), (9, 10), (499, 500), (213, 500)])
def test_wilson_interval_matches_the_formula(k, n):
    np.testing.assert_allclose(ev.wilson_interval(k, n), _wilson_by_hand(k, n), atol=1e-12)
    assert ev.wilson_interval(0, 0) is None


def _recs(values, event="success"):
    return [EpisodeRecord(i, event, 10.0, 40, float(v), i % 3, 0.3, 8.0) for i, v in enumerate(values)]


def test_bootstrap_interval_is_reproducible_and_covers_the_mean():
    rng = np.random.default_rng(3)
    m = summarize(_recs(rng.normal(0.3, 0.05, 200)))
    a, b = intervals(m), intervals(m)
    assert a == b  # fixed seed
    low, high = a["reward_ci"]
    assert low < m["reward"] < high
    # about 1.96 standard errors either side
    se = np.std([r["discounted_reward"] for r in m["records"]], ddof=1) / math.sqrt(200)
    assert high - low == pytest.approx(2 * 1.96 * se, rel=0.2)


def test_bootstrap_of_constant_data_and_of_one_episode():
    m = summarize(_recs([0.25] * 5))
    assert intervals(m)["reward_ci"] == [0.25, 0.25]
    one = summarize(_recs([0.25]))
    assert intervals(one)["reward_ci"] is None
    assert intervals(one)["success_rate_ci"] == pytest.approx(list(_wilson_by_hand(1, 1)))


def test_discomfort_interval_is_a_ratio_over_episodes():
    m = summarize(_recs(np.linspace(0, 1, 60)))  # discomfort steps 0, 1, 2, 0, ... of 40 each
    low, high = intervals(m)["discomfort_freq_ci"]
    assert m["discomfort_freq"] == pytest.approx(1 / 40)
    assert low < m["discomfort_freq"] < high


def test_nav_time_interval_uses_the_successes():
    recs = _recs([0.3] * 4) + [EpisodeRecord(9, "collision", 2.0, 8, -0.2, 0, -0.1, 2.0)]
    recs[0].time = 12.0
    m = summarize(recs)
    low, high = intervals(m)["nav_time_ci"]
    assert m["nav_time"] == 10.5
    assert 10.0 <= low <= 10.5 <= high <= 12.0


# -- evaluate(): recording, the JSON, --episodes-out ------------------------------------------------------
@pytest.fixture(scope="module")
def orca20():
    return evaluate(ORCAPolicy(), INVISIBLE, 20, action_type="velocity", progress=False)


def test_evaluate_fills_every_trajectory_metric(orca20):
    trajectory_keys = [k for k, m in METRICS.items() if m.measure is not None]
    assert {"spl", "min_ttc", "jerk_mean", "personal_space_intrusion"} <= set(trajectory_keys)
    for r in orca20["records"]:
        assert set(r["values"]) == set(trajectory_keys)
        if r["event"] == "collision":  # on a collision course at some state (the check is between states)
            assert r["values"]["spl"] == 0.0 and math.isfinite(r["values"]["min_ttc"])
    for key in trajectory_keys:
        assert orca20[key] is not None, key


def test_recorded_trajectories_agree_with_the_episode_loop(orca20):
    """The trajectory's own path length (a measure) equals the loop's ``path_length`` record."""
    register_metric(Metric("traj_path", lambda ep: None, "traj path", measure=lambda tr: tr.path_length))
    try:
        m = evaluate(ORCAPolicy(), INVISIBLE, 20, action_type="velocity", progress=False)
    finally:
        unregister_metric("traj_path")
    for r in m["records"]:
        assert r["values"]["traj_path"] == pytest.approx(r["path_length"], abs=1e-9)


def test_the_paper_metrics_do_not_change_with_trajectory_recording(orca20):
    saved = {k: unregister_metric(k) for k in [k for k, m in METRICS.items() if m.measure is not None]}
    try:
        bare = evaluate(ORCAPolicy(), INVISIBLE, 20, action_type="velocity", progress=False)
    finally:
        for metric in saved.values():
            register_metric(metric)
    assert all(r["values"] == {} for r in bare["records"])  # nothing recorded: no metric needs it
    assert {k: bare[k] for k in METRICS if k in bare} == {k: orca20[k] for k in bare if k != "records"}


def test_json_row_keeps_the_row_and_adds_metrics_and_intervals(orca20):
    j = json_row(orca20)
    assert list(j)[: len(ROW_KEYS)] == list(ROW_KEYS)
    assert {k: j[k] for k in ROW_KEYS} == ev.row(orca20)
    for key in ("path_length", "spl", "stalled_time", "speed_mean", "acceleration_mean", "jerk_mean",
                "path_irregularity", "min_dist", "personal_space_intrusion", "min_ttc"):  # fmt: skip
        assert j[key] == orca20[key]
        low, high = j[f"{key}_ci"]
        assert low <= j[key] <= high, key
    assert "episodes_ci" not in j
    assert j["success_rate_ci"] == pytest.approx(list(_wilson_by_hand(round(20 * j["success_rate"]), 20)))


def test_register_a_social_radius(orca20):
    old = METRICS["social_space_intrusion"]
    register_metric(ev.intrusion_metric("social_space_intrusion", 3.0), replace=True)
    try:
        m = evaluate(ORCAPolicy(), INVISIBLE, 20, action_type="velocity", progress=False)
    finally:
        register_metric(old, replace=True)
    assert m["social_space_intrusion"] > orca20["social_space_intrusion"]
    assert m["personal_space_intrusion"] == orca20["personal_space_intrusion"]
    assert METRICS["social_space_intrusion"] is old and list(METRICS).index("social_space_intrusion") > 0


def test_measure_is_checked():
    with pytest.raises(TypeError, match="measure"):
        Metric("x", len, "x", measure=3)
    register_metric(Metric("bad_shape", lambda ep: None, "bad", measure=lambda tr: np.zeros(2)))
    try:
        with pytest.raises(ValueError, match="bad_shape"):
            evaluate(ORCAPolicy(), INVISIBLE, 3, action_type="velocity", progress=False)
    finally:
        unregister_metric("bad_shape")


def test_cli_json_and_episodes_csv(tmp_path):
    from sb3_crowd.cli import main

    out, rows = tmp_path / "row.json", tmp_path / "episodes.csv"
    argv = ["eval", "--model", "orca", "--episodes", "6", "--no-progress", "--json", str(out)]
    assert main(argv + ["--episodes-out", str(rows)]) == 0
    j = json.loads(out.read_text())
    assert j["episodes"] == 6 and "min_ttc_ci" in j and "spl" in j
    with open(rows) as f:
        table = list(csv.DictReader(f))
    assert len(table) == 6 and [int(r["case"]) for r in table] == list(range(6))
    assert list(table[0])[:2] == ["case", "event"] and "episodes" not in table[0]
    assert set(table[0]) == {"case", "event", *(k for k in REPORT_KEYS if k != "episodes")}
    for r in table:
        assert float(r["success_rate"]) == (r["event"] == "success")
        assert (r["nav_time"] == "") == (r["event"] != "success")
    spl = [float(r["spl"]) for r in table]
    assert np.mean(spl) == pytest.approx(j["spl"])


def test_cli_episodes_out_refuses_a_bad_path_before_evaluating(tmp_path, capsys, monkeypatch):
    from sb3_crowd.cli import main

    monkeypatch.setattr(ev, "evaluate", lambda *a, **k: pytest.fail("evaluated"))
    assert main(["eval", "--model", "orca", "--episodes", "2", "--episodes-out", str(tmp_path / "e.txt")]) == 2
    assert ".csv or .parquet" in capsys.readouterr().err
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        assert main(["eval", "--model", "orca", "--episodes", "2", "--episodes-out", str(tmp_path / "e.parquet")]) == 2
        assert "pyarrow" in capsys.readouterr().err


def test_parquet_episodes_when_pyarrow_is_installed(orca20, tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    ev.write_episodes(orca20, tmp_path / "e.parquet")
    table = pq.read_table(tmp_path / "e.parquet").to_pydict()
    assert table["case"] == list(range(20)) and len(table["min_ttc"]) == 20


# -- reproduce prints and tables the intervals --------------------------------------------------------
def test_reproduce_brief_and_interval_table(tmp_path, orca20):
    from sb3_crowd import reproduce as rp

    row = {k: orca20[k] for k in rp.METRICS} | intervals(orca20, rp.METRICS) | {"episodes": 20}
    brief = rp._brief(row)
    assert brief.startswith("success 0.") and "success 0." in brief and "[" in brief
    results = {"invisible": {"orca": dict(mean=rp.mean_row([row]), seeds=[dict(row, seed=None, path=None)])}}
    rp.write_outputs(results, str(tmp_path), "cmd", 20, 1.0)
    text = (tmp_path / "table_invisible.md").read_text()
    main_table, rest = text.split("95% intervals over the 20 cases")
    assert "| ORCA | 0." in main_table and "[" not in main_table  # the paper table keeps its cells
    ci = row["success_rate_ci"]
    assert f"| ORCA | [{ci[0]:.3f}, {ci[1]:.3f}] |" in rest
    assert set(json.loads((tmp_path / "results.json").read_text())["invisible"]["orca"]) == set(rp.METRICS)
    # several seeds: the interval of the mean over the seeds (t over the seeds' values)
    other = dict(row, success_rate=row["success_rate"] - 0.1, reward=row["reward"] + 0.02)
    seeds = [dict(row, seed=0), dict(other, seed=1)]
    two = {"invisible": {"sarl": dict(mean=rp.mean_row(seeds), seeds=seeds)}}
    rp.write_outputs(two, str(tmp_path), "cmd", 20, 1.0)
    main_table, rest = (tmp_path / "table_invisible.md").read_text().split("95% intervals of the mean over the 2")
    lo, hi = evaluation_seed_interval([row["success_rate"], other["success_rate"]], rate=True)
    assert "± 0.050" in main_table and f"| SARL | [{lo:.3f}, {hi:.3f}] |" in rest
    assert 0.0 <= lo < row["success_rate"] - 0.05 < hi <= 1.0


def evaluation_seed_interval(values, rate):
    from sb3_crowd.evaluation import seed_interval

    return seed_interval(values, rate=rate)


def test_seed_interval_is_the_t_interval_of_the_seed_mean():
    from scipy import stats

    from sb3_crowd.evaluation import seed_interval

    values = [0.025, 0.039, 0.017]
    expected = stats.t.interval(0.95, 2, loc=np.mean(values), scale=stats.sem(values))
    np.testing.assert_allclose(seed_interval(values), expected)
    assert seed_interval(values, rate=True)[0] == 0.0  # a share is clipped to [0, 1]
    assert seed_interval([0.3, None, 0.5]) == seed_interval([0.3, 0.5])  # a seed without a value is left out
    assert seed_interval([0.3]) is None and seed_interval([0.2, 0.2]) == [0.2, 0.2]


def test_episodes_values_default_to_nan():
    ep = Episodes([EpisodeRecord(0, "success", 1.0, 4, 0.1, 0, 0.3, 1.0, {"spl": 0.5}),
                   EpisodeRecord(1, "success", 1.0, 4, 0.1, 0, 0.3, 1.0)])  # fmt: skip
    np.testing.assert_allclose(ep.value("spl"), [0.5, np.nan])
    np.testing.assert_allclose(ep.value("nope"), [np.nan, np.nan])
