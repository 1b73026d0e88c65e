"""The batched ORCA kernel, under its original import path.

The code lives in :mod:`crowd_sim.humans.orca` (the ORCA human model); this module keeps
``from crowd_sim.orca import orca_velocities`` working.
"""

from crowd_sim.humans.orca import (  # noqa: F401
    _orca_velocities_info,
    orca_velocities,
)

__all__ = ["orca_velocities"]
