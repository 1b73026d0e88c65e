"""The paper's numbers (Chen et al., ICRA 2019) and the evaluation constants, in one place.

Tables I and II as printed in the paper (docs/settings.md), keyed like ``results.json``:
``{method: {metric: value}}`` with metrics ``success_rate``, ``collision_rate``, ``nav_time``,
``discomfort_freq`` (Table II only) and ``reward``.
"""

from __future__ import annotations

#: Discount factor of the value and of the reported discounted reward (docs/settings.md).
GAMMA = 0.9

TABLE_INVISIBLE = {
    "orca": dict(success_rate=0.43, collision_rate=0.57, nav_time=10.86, reward=0.054),
    "cadrl": dict(success_rate=0.78, collision_rate=0.22, nav_time=10.80, reward=0.222),
    "lstm_rl": dict(success_rate=0.95, collision_rate=0.03, nav_time=11.82, reward=0.279),
    "sarl": dict(success_rate=1.00, collision_rate=0.00, nav_time=10.55, reward=0.338),
    "lm_sarl": dict(success_rate=1.00, collision_rate=0.00, nav_time=10.46, reward=0.342),
}

TABLE_VISIBLE = {
    "orca": dict(success_rate=0.99, collision_rate=0.00, nav_time=12.29, discomfort_freq=0.00, reward=0.284),
    "cadrl": dict(success_rate=0.94, collision_rate=0.03, nav_time=10.82, discomfort_freq=0.10, reward=0.291),
    "lstm_rl": dict(success_rate=0.98, collision_rate=0.02, nav_time=11.29, discomfort_freq=0.05, reward=0.299),
    "sarl": dict(success_rate=0.99, collision_rate=0.01, nav_time=10.58, discomfort_freq=0.02, reward=0.332),
    "lm_sarl": dict(success_rate=1.00, collision_rate=0.00, nav_time=10.59, discomfort_freq=0.03, reward=0.334),
}

#: The line a trained SARL is held to, per setting: ``{metric: (">=" or "<=", bound)}``. Invisible:
#: the paper's SARL row, its success and collision printed to two decimals (1.00 and 0.00) read as
#: at least 0.99 and at most 0.01. Visible: the paper's row within a margin (success 0.99 -> 0.98,
#: time 10.58 -> 10.8 s, discomfort 0.02 -> 0.04, reward 0.332 -> 0.325), since its robot is seen.
SARL_LINE = {
    "invisible": dict(
        success_rate=(">=", 0.99), collision_rate=("<=", 0.01), nav_time=("<=", 10.55), reward=(">=", 0.338)
    ),
    "visible": dict(
        success_rate=(">=", 0.98), nav_time=("<=", 10.8), discomfort_freq=("<=", 0.04), reward=(">=", 0.325)
    ),
}


def line_misses(metrics: dict, line: dict) -> list:
    """The metrics of ``metrics`` that miss ``line`` (a :data:`SARL_LINE` entry), as
    ``"success 0.986 < 0.99"`` strings; a missing or ``None`` value misses. ``[]``: the line is met."""
    misses = []
    for key, (op, bound) in line.items():
        value = metrics.get(key)
        if value is None:
            misses.append(f"{key} not measured")
        elif (op == ">=" and value < bound) or (op == "<=" and value > bound):
            misses.append(f"{key} {value:.4g} {'<' if op == '>=' else '>'} {bound:g}")
    return misses


#: Number of reference test cases the paper evaluates on.
TEST_EPISODES = 500
