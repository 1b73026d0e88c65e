"""The method registry: every learned navigation method, described once.

A method is a value policy for :class:`sb3_crowd.DVL` (its features extractor maps the crowd to
features, the policy turns them into the value of each lookahead state). Everything that lists
methods reads this registry: ``DVL.policy_aliases``, ``sb3-crowd train --policy``, the rl-zoo3
bridge (the names its YAML strings may use, the generated ``zoo_configs/dvl_<method>.yml``),
safe model loading (the classes a model file may reference), ``reproduce`` (the table rows, their
labels and the paper's numbers). Adding a method is one module with its classes plus one
:func:`register_method` call::

    from sb3_crowd.methods import Method, register_method

    register_method(Method(name="my_sarl", label="My-SARL", policy=MySARLPolicy,
                           extractor=MySARLExtractor, description="SARL with ..."))

after which ``sb3-crowd train --policy my_sarl ...``, ``load_model`` and ``evaluate`` know it.
Installed packages can register methods without being imported by hand: an entry point in the
group ``sb3_crowd.methods`` naming a module (or a callable) that calls :func:`register_method`
is loaded the first time the registry is read.

ORCA is not in the registry: it is the rule-based baseline (:class:`sb3_crowd.baselines.ORCAPolicy`),
not a model trained here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, Mapping, Optional, Tuple, Type

from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from sb3_crowd import paper
from sb3_crowd.dvl.policies import (
    CADRLPolicy,
    LMSARLPolicy,
    LSTMRLPolicy,
    SARLObstaclesPolicy,
    SARLPolicy,
    ValuePolicy,
)
from sb3_crowd.extractors import (
    CADRLExtractor,
    JointStateExtractor,
    LMSARLExtractor,
    LSTMRLExtractor,
    SARLExtractor,
    SARLObstaclesExtractor,
)

#: The method whose entries ``zoo_configs/dvl.yml`` holds; every other method's file is generated.
BASE_METHOD = "sarl"
ENTRY_POINT_GROUP = "sb3_crowd.methods"


@dataclass(frozen=True)
class Method:
    """One learned method.

    :param name: the id used on the command line and in file names (``"sarl"``); lower case,
        letters, digits and ``_``.
    :param label: the name in tables and plots (``"SARL"``).
    :param policy: the DVL value-policy class (a :class:`~sb3_crowd.dvl.policies.ValuePolicy`).
    :param extractor: the features extractor class the policy uses, which also serves PPO, DQN,
        ... through ``policy_kwargs=dict(features_extractor_class=...)``.
    :param description: one line for help texts and the headers of generated config files.
    :param env_kwargs: env settings of its training runs that differ from the env id's (CADRL
        trains with one human in five observation slots); validation uses the id's own crowd.
    :param extra_classes: further classes a saved model of the method may reference (besides
        ``policy`` and ``extractor``), allowed by the safe loader.
    :param paper_rows: the paper's numbers, ``{"invisible": {...}, "visible": {...}}`` keyed like
        ``results.json`` (empty for a method the paper does not have).
    :param paper_rank: the method's place in the paper's reward ordering (1 = best; equal ranks
        are a tie), ``None`` if the paper does not rank it.
    :param needs_obstacles: the method reads the static obstacles of the observation (keys
        ``obstacles``, ``obstacles_mask``), so it runs on envs with obstacles only: its generated
        config holds just their ids, and it is no row of ``reproduce``'s (obstacle-free) tables.
    """

    name: str
    label: str
    policy: Type[ValuePolicy]
    extractor: Type[BaseFeaturesExtractor]
    description: str = ""
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    extra_classes: Tuple[type, ...] = ()
    paper_rows: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    paper_rank: Optional[int] = None
    needs_obstacles: bool = False

    @property
    def config_file(self) -> str:
        """Its fast-recipe file in ``zoo_configs/``: ``dvl.yml`` for SARL, else ``dvl_<name>.yml``."""
        return "dvl.yml" if self.name == BASE_METHOD else f"dvl_{self.name}.yml"

    @property
    def changes(self) -> Dict[str, Any]:
        """What the method changes in an rl-zoo3 entry of the shared recipe."""
        out: Dict[str, Any] = {"policy": self.policy.__name__}
        if self.env_kwargs:
            out["env_kwargs"] = dict(self.env_kwargs)
        return out

    def classes(self) -> Tuple[type, ...]:
        """Every class a saved model of this method may reference."""
        return (self.policy, self.extractor, *self.extra_classes)


def _paper(name: str) -> Dict[str, Dict[str, float]]:
    return {"invisible": dict(paper.TABLE_INVISIBLE[name]), "visible": dict(paper.TABLE_VISIBLE[name])}


_REGISTRY: Dict[str, Method] = {}
_plugins_loaded = False


def register_method(method: Method, *, replace: bool = False) -> Method:
    """Add ``method`` to the registry (and its policy to ``DVL.policy_aliases``); returns it.

    Raises ``ValueError`` for a bad or taken name (``replace=True`` overwrites) and ``TypeError``
    for a policy that is not a :class:`ValuePolicy` or an extractor that is not a
    ``BaseFeaturesExtractor``.
    """
    from sb3_crowd.dvl.dvl import DVL

    if not isinstance(method, Method):
        raise TypeError(f"register_method expects a Method, got {type(method).__name__}")
    name = method.name
    if not (isinstance(name, str) and name and name.replace("_", "a").isalnum() and name == name.lower()):
        raise ValueError(f"method name must be lower-case letters, digits and '_', got {name!r}")
    if name in _REGISTRY and not replace:
        raise ValueError(f"method {name!r} is already registered (pass replace=True to overwrite)")
    if name == "orca":
        raise ValueError("'orca' names the ORCA baseline, not a learned method")
    if not (isinstance(method.policy, type) and issubclass(method.policy, ValuePolicy)):
        raise TypeError(f"method {name!r}: policy must be a ValuePolicy subclass, got {method.policy!r}")
    if not (isinstance(method.extractor, type) and issubclass(method.extractor, BaseFeaturesExtractor)):
        raise TypeError(
            f"method {name!r}: extractor must be a BaseFeaturesExtractor subclass, got {method.extractor!r}"
        )
    alias = method.policy.__name__
    taken = DVL.policy_aliases.get(alias)
    if taken is not None and taken is not method.policy:
        raise ValueError(f"method {name!r}: DVL already has a different policy named {alias!r}")
    _REGISTRY[name] = method
    DVL.policy_aliases[alias] = method.policy
    return method


def unregister_method(name: str) -> None:
    """Remove a method added with :func:`register_method` (tests; the built-ins stay)."""
    from sb3_crowd.dvl.dvl import DVL

    if name in BUILTIN:
        raise ValueError(f"cannot unregister the built-in method {name!r}")
    method = _REGISTRY.pop(name, None)
    if method is not None and not any(m.policy is method.policy for m in _REGISTRY.values()):
        DVL.policy_aliases.pop(method.policy.__name__, None)


def _load_plugins() -> None:
    """Import the modules that entry points of :data:`ENTRY_POINT_GROUP` name (once)."""
    global _plugins_loaded
    if _plugins_loaded:
        return
    _plugins_loaded = True
    from importlib.metadata import entry_points

    for ep in entry_points(group=ENTRY_POINT_GROUP):
        loaded = ep.load()
        if callable(loaded) and not isinstance(loaded, type):
            loaded()


def methods() -> Dict[str, Method]:
    """The registered methods by name, in the paper's row order first (a copy)."""
    _load_plugins()
    return dict(_REGISTRY)


def get_method(name: str) -> Method:
    """The method called ``name``; a ``ValueError`` lists the registered ones."""
    registry = methods()
    if name not in registry:
        raise ValueError(f"unknown method {name!r} (available: {', '.join(registry)})")
    return registry[name]


def method_of_policy(policy: Any) -> Optional[Method]:
    """The method whose policy class is ``policy`` (a class, an instance or its name), or ``None``."""
    if isinstance(policy, str):
        name = policy
    else:
        name = (policy if isinstance(policy, type) else type(policy)).__name__
    for method in methods().values():
        if method.policy.__name__ == name:
            return method
    return None


def registered_classes() -> Tuple[type, ...]:
    """Every class of every registered method (policies, extractors, extras), without repeats."""
    seen: Dict[type, None] = {}
    for method in methods().values():
        for cls in method.classes():
            seen.setdefault(cls, None)
    return tuple(seen)


# The paper's methods, in the row order of its tables, then the others.
for _method in (
    Method(
        "cadrl",
        "CADRL",
        CADRLPolicy,
        CADRLExtractor,
        description="CADRL (CADRLPolicy): a pairwise value network, the crowd's value the minimum over humans. "
        "Trained with ONE human (human_num 1) in five observation slots (max_humans 5), so the "
        "model runs in the 5-human test envs. rl-zoo3's enjoy replays the training env_kwargs: add "
        "--env-kwargs human_num:5 to watch it among five.",
        env_kwargs={"human_num": 1, "max_humans": 5},
        extra_classes=(JointStateExtractor,),
        paper_rows=_paper("cadrl"),
        paper_rank=4,
    ),
    Method(
        "lstm_rl",
        "LSTM-RL",
        LSTMRLPolicy,
        LSTMRLExtractor,
        description="LSTM-RL (LSTMRLPolicy): the humans, farthest first, through an LSTM (hidden 50).",
        paper_rows=_paper("lstm_rl"),
        paper_rank=3,
    ),
    Method(
        "sarl",
        "SARL",
        SARLPolicy,
        SARLExtractor,
        description="SARL (SARLPolicy): attention over the humans' joint states (the paper's Section III-B).",
        paper_rows=_paper("sarl"),
        paper_rank=1,
    ),
    Method(
        "lm_sarl",
        "LM-SARL",
        LMSARLPolicy,
        LMSARLExtractor,
        description="LM-SARL (LMSARLPolicy): SARL with a local map of the crowd around each human.",
        paper_rows=_paper("lm_sarl"),
        paper_rank=1,
    ),
    # Beyond the paper: static obstacles (envs CrowdNav/CircleCrossingObstacles-v0, CrowdNav/Corridor-v0).
    Method(
        "sarl_obstacles",
        "SARL+obstacles",
        SARLObstaclesPolicy,
        SARLObstaclesExtractor,
        description="SARL+obstacles (SARLObstaclesPolicy): SARL's attention over the humans and the observed "
        "static obstacle edges (each an entity with its own embedding), with an obstacle-aware lookahead. "
        "Envs with obstacles only.",
        needs_obstacles=True,
    ),
):
    register_method(_method)
del _method

#: The names of the built-in methods (the paper's four, then SARL+obstacles).
BUILTIN = tuple(_REGISTRY)
