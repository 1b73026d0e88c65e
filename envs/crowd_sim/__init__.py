"""crowd_sim: a batched crowd simulator with gymnasium environments (ORCA humans by default).

Importing the package registers the ``CrowdNav/...`` ids with gymnasium::

    import gymnasium as gym
    import crowd_sim  # noqa: F401  (or gym.make("crowd_sim:CrowdNav/CircleCrossing-v0"))

    env = gym.make("CrowdNav/CircleCrossing-v0")
"""

from crowd_sim import scenarios as _scenarios
from crowd_sim.config import CrowdNavConfig
from crowd_sim.orca import orca_velocities

__all__ = ["CrowdNavConfig", "orca_velocities", "register_envs", "ENV_IDS"]
#: Which distribution this ``crowd_sim`` is: the authors' CrowdNav and its forks install an
#: unrelated package of the same name (docs/environments.md, "The crowd_sim name").
DISTRIBUTION = "sb3-crowd"
try:  # the version is defined once, in pyproject.toml
    from importlib.metadata import PackageNotFoundError, version

    __version__ = version("sb3-crowd")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0+unknown"

#: Registered ids and their default kwargs (every other config field keeps its default, docs/settings.md).
ENV_IDS = {
    # Paper Table I: the robot is invisible to the humans, no discomfort penalty.
    "CrowdNav/CircleCrossing-v0": dict(scenario="circle_crossing", robot_visible=False, discomfort_penalty_factor=0.0),
    # Paper Table II: the humans see and avoid the robot; discomfort penalty on.
    "CrowdNav/CircleCrossingVisible-v0": dict(
        scenario="circle_crossing", robot_visible=True, discomfort_penalty_factor=0.5
    ),
    "CrowdNav/SquareCrossing-v0": dict(scenario="square_crossing", robot_visible=False, discomfort_penalty_factor=0.0),
    "CrowdNav/SquareCrossingVisible-v0": dict(
        scenario="square_crossing", robot_visible=True, discomfort_penalty_factor=0.5
    ),
    # The reference code's training mix (static and crossing crowds of 0-5 humans).
    "CrowdNav/Mixed-v0": dict(scenario="mixed", robot_visible=False, discomfort_penalty_factor=0.0),
    # Static obstacles (docs/environments.md "Obstacles"): circle crossing around three convex
    # obstacles inside the circle, humans blind to the robot; and a corridor walked both ways.
    "CrowdNav/CircleCrossingObstacles-v0": dict(
        scenario="circle_crossing",
        robot_visible=False,
        discomfort_penalty_factor=0.0,
        obstacles=_scenarios.random_convex_obstacles(_scenarios.CIRCLE_OBSTACLES_SEED),
    ),
    "CrowdNav/Corridor-v0": dict(
        scenario="corridor", robot_visible=True, discomfort_penalty_factor=0.5, obstacles=_scenarios.corridor_walls()
    ),
    # A large arena for big crowds (docs/environments.md "Performance"): square crossing in a 30 m
    # square, the robot crossing 24 m of it; 50 humans by default, human_num=200 fits.
    "CrowdNav/LargeCrowd-v0": dict(
        scenario="square_crossing",
        human_num=50,
        square_width=30.0,
        circle_radius=12.0,
        time_limit=50.0,
        robot_visible=False,
        discomfort_penalty_factor=0.0,
    ),
}


def register_envs() -> None:
    """Register every id of ``ENV_IDS`` with gymnasium (idempotent)."""
    import gymnasium

    for env_id, kwargs in ENV_IDS.items():
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(
            id=env_id,
            entry_point="crowd_sim.env:CrowdNavEnv",
            vector_entry_point="crowd_sim.env:CrowdNavVectorEnv",
            kwargs=dict(kwargs),
            disable_env_checker=False,
        )


register_envs()
