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

#: Number of reference test cases the paper evaluates on.
TEST_EPISODES = 500
