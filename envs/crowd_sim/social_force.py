"""The batched social-force kernel (PySocialForce 1.1.2's step), beside ``crowd_sim.orca``.

The code lives in :mod:`crowd_sim.humans.social_force` (the social-force human model); this module
is the kernel's short import path: ``from crowd_sim.social_force import social_force_velocities``.
"""

from crowd_sim.humans.social_force import (  # noqa: F401
    SocialForceParams,
    obstacle_points,
    social_force_velocities,
)

__all__ = ["SocialForceParams", "obstacle_points", "social_force_velocities"]
