"""Human models: what moves the humans of a crowd world, chosen by the config's ``human_model``.

A human model turns the world's arrays into the humans' next velocities, for a whole batch of
worlds in one call (:meth:`HumanModel.velocities`). The worlds (:class:`crowd_sim.world.CrowdWorld`
and the multi-robot :class:`crowd_sim.multi_agent.MultiRobotWorld`) call it after every step and
reset, so the velocities it returns are the ones the humans move with at the next step and the
"true next states" of the observation's ``humans_next``.

The registry maps names to model classes (as CrowdNav's ``policy_factory`` and HighwayEnv's
``other_vehicles_type`` do)::

    import numpy as np
    import gymnasium as gym
    from crowd_sim.humans import HumanModel, register_human_model

    class StandStill(HumanModel):
        def velocities(self, config, robot_pos, robot_vel, robot_radius, robot_mask,
                       human_pos, human_vel, human_goal, human_radius, human_v_pref, human_mask):
            return np.zeros(human_pos.shape)

    register_human_model("still", StandStill)
    env = gym.make("CrowdNav/CircleCrossing-v0", human_model="still")

``"orca"`` (:class:`crowd_sim.humans.orca.ORCAHumans`, the paper's humans) is the default;
``"social_force"`` (:class:`crowd_sim.humans.social_force.SocialForceHumans`) moves them with
PySocialForce's social force model. The settings are listed in docs/settings.md.

Static obstacles are the config's ``obstacles`` (polygons, :mod:`crowd_sim.obstacles`): a model
that avoids them reads ``config.obstacles`` in :meth:`HumanModel.velocities` and sets
``handles_obstacles = True``; both built-in models do. A world with obstacles refuses a model
that does not, rather than let its humans walk through walls.
"""

from __future__ import annotations

import abc
from typing import TYPE_CHECKING, Dict, Tuple, Type

import numpy as np

if TYPE_CHECKING:  # the config validates names against this registry: no import at run time
    from crowd_sim.config import CrowdNavConfig

__all__ = [
    "HumanModel",
    "HUMAN_MODELS",
    "DEFAULT_HUMAN_MODEL",
    "register_human_model",
    "human_model_class",
    "make_human_model",
    "available_human_models",
]

#: The model of a config that does not name one.
DEFAULT_HUMAN_MODEL = "orca"


class HumanModel(abc.ABC):
    """The interface of a human model: the humans' next velocities from the world's state.

    A model is built without arguments (:func:`make_human_model`) and gets every setting from
    the config passed to each call, so one instance can serve any world. It should be picklable
    (vector envs copy their worlds to subprocesses).
    """

    #: The registry name (set by :func:`register_human_model`).
    name: str = ""
    #: Whether :meth:`velocities` avoids ``config.obstacles`` (worlds with obstacles require it).
    handles_obstacles: bool = False

    @abc.abstractmethod
    def velocities(
        self,
        config: "CrowdNavConfig",
        robot_pos: np.ndarray,
        robot_vel: np.ndarray,
        robot_radius: np.ndarray,
        robot_mask: np.ndarray,
        human_pos: np.ndarray,
        human_vel: np.ndarray,
        human_goal: np.ndarray,
        human_radius: np.ndarray,
        human_v_pref: np.ndarray,
        human_mask: np.ndarray,
    ) -> np.ndarray:
        """The humans' next velocities ``[B, H, 2]`` (m/s, world frame) in ``B`` worlds.

        Shapes (float64 unless said): ``robot_pos``, ``robot_vel`` ``[B, R, 2]`` (m, m/s);
        ``robot_radius`` ``[B, R]`` (m); ``robot_mask`` ``[B, R]`` bool (robot present);
        ``human_pos``, ``human_vel``, ``human_goal`` ``[B, H, 2]`` (m, m/s, m);
        ``human_radius`` (m), ``human_v_pref`` (m/s) ``[B, H]``; ``human_mask`` ``[B, H]`` bool
        (slot holds a human). ``config.robot_visible`` says whether the humans may react to the
        robots; ``config.obstacles`` are the static obstacles (polygons ``[k, 2]``, shared by
        every world), to be avoided when ``handles_obstacles``. Padded slots (``human_mask`` False) must get zero velocity. The inputs must not
        be modified.
        """


#: name → model class. Add entries with :func:`register_human_model`.
HUMAN_MODELS: Dict[str, Type[HumanModel]] = {}


def register_human_model(name: str, cls: Type[HumanModel]) -> Type[HumanModel]:
    """Make ``cls`` available as ``human_model=name`` (replaces an earlier entry of that name).

    Returns ``cls``; raises ``TypeError`` unless ``cls`` is a :class:`HumanModel` subclass.
    """
    if not isinstance(name, str) or not name:
        raise TypeError(f"a human model name must be a non-empty str, got {name!r}")
    if not (isinstance(cls, type) and issubclass(cls, HumanModel)):
        raise TypeError(f"human model {name!r} must be a subclass of crowd_sim.humans.HumanModel, got {cls!r}")
    HUMAN_MODELS[name] = cls
    if not cls.__dict__.get("name"):
        cls.name = name
    return cls


def available_human_models() -> Tuple[str, ...]:
    """The registered names, sorted."""
    return tuple(sorted(HUMAN_MODELS))


def human_model_class(name: str) -> Type[HumanModel]:
    """The class registered as ``name``; ``ValueError`` listing the registered names otherwise."""
    try:
        return HUMAN_MODELS[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown human_model {name!r}; available: {list(available_human_models())} "
            "(add one with crowd_sim.humans.register_human_model)"
        ) from None


def make_human_model(name: str = DEFAULT_HUMAN_MODEL) -> HumanModel:
    """A new instance of the model registered as ``name``."""
    return human_model_class(name)()


# The built-in models register themselves on import.
from crowd_sim.humans import orca as _orca  # noqa: E402,F401
from crowd_sim.humans import social_force as _social_force  # noqa: E402,F401
