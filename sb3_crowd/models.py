"""Shipped and saved models: find them by name or path, load them safely, check them against an env.

Models trained by this project ship inside the package (``sb3_crowd/pretrained/*.zip``), so
``load_model("sarl-invisible")`` works after ``pip install``. A bare name (no path separator, not
ending in ``.zip``) only ever means a shipped model; anything else is a path
(:func:`resolve_model_path`), so a file in the working directory cannot take a shipped name.

SB3 model files carry pickled Python objects (the ``data`` entry's ``:serialized:`` values), and
unpickling can run any code the file's author chose (docs/robustness.md). :func:`load_model`
therefore never hands them to pickle/cloudpickle unless asked to (``trusted=True``): every pickled
entry is passed to SB3 as a ``custom_objects`` value, rebuilt by a restricted unpickler that can
only reference the classes of :func:`safe_globals` (spaces, schedules, the registered methods'
policies and extractors, optimisers: no functions that run code), or dropped when it is run-time
state of the training env. SB3 reads the weights with ``torch.load(weights_only=True)``. Every
file this project writes (``model.zip``, ``checkpoint.zip``, snapshots, the shipped models) loads
that way.

:func:`check_model_env` compares what a model was trained with (action set, time step,
kinematics) with an env's settings; :func:`sb3_crowd.evaluation.evaluate` and the CLI call it.
"""

from __future__ import annotations

import base64
import contextlib
import contextvars
import io
import json
import os
import pickle
import zipfile
from pathlib import Path
from typing import Any, Dict, Iterator, List, Optional, Sequence

import numpy as np

PRETRAINED_DIR = Path(__file__).resolve().parent / "pretrained"


#: Shipped variants beyond the paper's setting, ``{method}-{setting}-{variant}``: the env kwargs
#: each was trained with (the paper's setting otherwise; docs/training.md).
SHIPPED_VARIANTS: Dict[str, Dict[str, Any]] = {"varied": {"human_num": 20, "min_humans": 1}}


def shipped_models() -> List[str]:
    """Names of the models shipped with the package (``sarl-invisible``, ..., and the variants
    such as ``sarl-invisible-varied``)."""
    return sorted(p.stem for p in PRETRAINED_DIR.glob("*.zip"))


def parse_shipped_name(name: str) -> tuple:
    """``(method, setting, variant)`` of a shipped model's name: ``"sarl-invisible"`` gives
    ``("sarl", "invisible", None)``, ``"sarl-invisible-varied"`` ``("sarl", "invisible", "varied")``
    (:data:`SHIPPED_VARIANTS`). A ``ValueError`` for any other form."""
    parts = str(name).split("-")
    if len(parts) == 2 and all(parts):
        return parts[0], parts[1], None
    if len(parts) == 3 and all(parts) and parts[2] in SHIPPED_VARIANTS:
        return parts[0], parts[1], parts[2]
    raise ValueError(
        f"{name!r} is not a shipped model's name: '{{method}}-{{setting}}' or "
        f"'{{method}}-{{setting}}-{{variant}}' with a variant of {sorted(SHIPPED_VARIANTS)}"
    )


def table_models() -> List[str]:
    """The shipped models of the paper's tables: ``{method}-{setting}``, no variant."""
    return [n for n in shipped_models() if parse_shipped_name(n)[2] is None]


def is_path(name_or_path: str | os.PathLike) -> bool:
    """Whether a model argument is a path: a ``Path``, or a string with a path separator or ending
    in ``.zip``. Anything else is the name of a shipped model."""
    if isinstance(name_or_path, os.PathLike):
        return True
    text = str(name_or_path)
    seps = {"/", os.sep} | ({os.altsep} if os.altsep else set())
    return any(sep in text for sep in seps) or text.endswith(".zip")


def resolve_model_path(name_or_path: str | Path) -> Path:
    """A model file's path from a path or the name of a shipped model.

    A bare name (``sarl-invisible``: no separator, no ``.zip``) is only looked up among the
    shipped models, never in the working directory (``./sarl-invisible.zip`` is a path). A path
    is the file itself, or with ``.zip`` appended when it has no ``.zip`` ending (as SB3's
    ``save`` writes it); it is never rewritten otherwise (``rs/model.v2`` is not ``rs/model.zip``).
    """
    if not is_path(name_or_path):
        shipped = PRETRAINED_DIR / f"{name_or_path}.zip"
        if shipped.is_file():
            return shipped
        raise FileNotFoundError(
            f"no model file {str(name_or_path)!r}: a bare name only means a shipped model, and none has that "
            f"name (shipped: {shipped_models()}); a model file is given by its path (with a directory or "
            f"ending in .zip, e.g. ./{name_or_path}.zip)"
        )
    p = Path(name_or_path)
    candidates = [p] if str(p).endswith(".zip") else [p, Path(str(p) + ".zip")]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    what = " (a directory)" if p.is_dir() else ""
    raise FileNotFoundError(f"no model file {str(name_or_path)!r}{what}")


#: What a safely loaded model file may reference from its pickled entries besides the classes of
#: the registered methods (:func:`safe_globals`): optimisers, schedules, spaces and numpy's array /
#: generator reconstructors. Anything else stops the load with an error instead of being imported
#: or called.
SAFE_GLOBALS = frozenset(
    {
        ("sb3_crowd.dvl.policies", "MultiInputPolicy"),
        ("sb3_crowd.dvl.policies", "ValuePolicy"),
        ("torch.optim.adam", "Adam"),
        ("torch.optim.sgd", "SGD"),
        ("torch.optim.rmsprop", "RMSprop"),  # A2C's optimiser (policy_kwargs["optimizer_class"])
        ("torch.nn.modules.activation", "ReLU"),
        ("torch.nn.modules.activation", "Tanh"),
        ("stable_baselines3.common.utils", "LinearSchedule"),
        ("stable_baselines3.common.utils", "FloatSchedule"),
        ("stable_baselines3.common.utils", "ConstantSchedule"),
        ("rl_zoo3.utils", "SimpleLinearSchedule"),  # 'lin_<x>' of rl-zoo3's configs: a float times progress
        ("stable_baselines3.common.type_aliases", "TrainFreq"),
        ("stable_baselines3.common.type_aliases", "TrainFrequencyUnit"),
        ("stable_baselines3.common.buffers", "ReplayBuffer"),
        ("stable_baselines3.common.buffers", "DictReplayBuffer"),
        ("stable_baselines3.common.buffers", "RolloutBuffer"),
        ("stable_baselines3.common.buffers", "DictRolloutBuffer"),
        # SB3's own policies of the algorithms zoo_configs/ ships (PPO, A2C, DQN, SAC)
        ("stable_baselines3.common.policies", "ActorCriticPolicy"),
        ("stable_baselines3.common.policies", "MultiInputActorCriticPolicy"),
        ("stable_baselines3.dqn.policies", "DQNPolicy"),
        ("stable_baselines3.dqn.policies", "MultiInputPolicy"),
        ("stable_baselines3.sac.policies", "SACPolicy"),
        ("stable_baselines3.sac.policies", "MultiInputPolicy"),
        ("gymnasium.spaces.box", "Box"),
        ("gymnasium.spaces.dict", "Dict"),
        ("gymnasium.spaces.discrete", "Discrete"),
        ("collections", "OrderedDict"),
        ("collections", "deque"),
        ("numpy", "dtype"),
        ("numpy", "ndarray"),
        ("numpy._core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "scalar"),
        ("numpy._core.numeric", "_frombuffer"),
        ("numpy.core.multiarray", "_reconstruct"),
        ("numpy.core.multiarray", "scalar"),
        ("numpy.core.numeric", "_frombuffer"),
        ("numpy.random._pickle", "__generator_ctor"),
        ("numpy.random._pickle", "__bit_generator_ctor"),
        ("numpy.random._pcg64", "PCG64"),
        ("numpy.random.bit_generator", "SeedSequence"),
        ("numpy.random.bit_generator", "__pyx_unpickle_SeedSequence"),
    }
)


def safe_globals() -> frozenset:
    """:data:`SAFE_GLOBALS` plus the policy, extractor and extra classes of every registered method
    (:mod:`sb3_crowd.methods`): a registered method is code the user installed, not code a file brings."""
    from sb3_crowd.methods import registered_classes

    return SAFE_GLOBALS | {(cls.__module__, cls.__qualname__) for cls in registered_classes()}


#: Pickled entries that only hold the training env's run-time state (last observations, episode
#: statistics): a safe load drops them; SB3 rebuilds them if training continues.
RUNTIME_STATE_KEYS = ("_last_obs", "_last_original_obs", "_last_episode_starts", "ep_info_buffer", "ep_success_buffer")


class _RestrictedUnpickler(pickle.Unpickler):
    def __init__(self, file, allowed: frozenset):
        super().__init__(file)
        self.allowed = allowed

    def find_class(self, module: str, name: str):
        if (module, name) not in self.allowed:
            raise pickle.UnpicklingError(f"refers to {module}.{name}, which is not on the safe list")
        return super().find_class(module, name)


def _read_data(path: str | Path) -> Dict[str, Any]:
    """The ``data`` JSON of an SB3 model file (plain JSON: nothing is unpickled here)."""
    try:
        with zipfile.ZipFile(path) as zf:
            data = json.loads(zf.read("data"))
    except (KeyError, ValueError, zipfile.BadZipFile, OSError, EOFError) as exc:
        raise ValueError(f"{path}: corrupted model archive: its 'data' entry is not readable JSON ({exc})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: corrupted model archive: its 'data' entry is not a JSON object")
    return data


#: How to opt in to unrestricted loading, for the refusal message.
TRUST_HINT = (
    "unpickling it could run code from the file; only for a file you trust: "
    "--trust-model-file on the command line, load_model(..., trusted=True) in Python"
)


def safe_custom_objects(path: str | Path, skip: Sequence[str] = ()) -> Dict[str, Any]:
    """SB3 ``custom_objects`` for every pickled entry of a model file's ``data`` but those in
    ``skip`` (which the caller replaces: SB3 then never reads them), built without unrestricted
    unpickling (see :func:`safe_globals`); a ``ValueError`` names the file, the entry that cannot
    be rebuilt that way and why, and how to opt in to unpickling it."""
    data = _read_data(path)
    allowed = safe_globals()
    objects: Dict[str, Any] = {}
    for key, item in data.items():
        if not (isinstance(item, dict) and ":serialized:" in item) or key in skip:
            continue
        if key in RUNTIME_STATE_KEYS:
            objects[key] = None
            continue
        try:
            raw = base64.b64decode(str(item[":serialized:"]).encode())
            objects[key] = _RestrictedUnpickler(io.BytesIO(raw), allowed).load()
        except Exception as exc:  # UnpicklingError, a corrupted payload, ...
            raise ValueError(f"{path}: pickled entry {key!r} cannot be loaded safely ({exc}): {TRUST_HINT}") from None
    return objects


#: The ``trusted`` of :func:`load_model` calls that give none (``False`` outside :func:`trusting`).
_TRUSTED: contextvars.ContextVar[bool] = contextvars.ContextVar("sb3_crowd_trusted_model_files", default=False)


@contextlib.contextmanager
def trusting(trusted: bool = True) -> Iterator[None]:
    """Within the block, :func:`load_model` calls without ``trusted`` use ``trusted`` (for code
    that loads models through other functions, e.g. ``sb3-crowd render --trust-model-file``)."""
    token = _TRUSTED.set(bool(trusted))
    try:
        yield
    finally:
        _TRUSTED.reset(token)


def is_shipped(path: str | Path) -> bool:
    """Whether ``path`` is one of the model files that ship with the package."""
    try:
        return Path(path).resolve().parent == Path(PRETRAINED_DIR).resolve()
    except OSError:
        return False


#: The module of the policy class an SB3 algorithm's file names (``data["policy_class"]``), for
#: the algorithms :func:`load_model` reads besides DVL; PPO and A2C share theirs (see
#: :func:`model_algorithm`).
POLICY_MODULES = {
    "stable_baselines3.common.policies": ("ppo", "a2c"),
    "stable_baselines3.dqn.policies": ("dqn",),
    "stable_baselines3.sac.policies": ("sac",),
}


def model_algorithm(data: Dict[str, Any]) -> Optional[str]:
    """The algorithm that saved a model file, from its ``data`` JSON (:func:`check_archive`):
    ``"dvl"``, ``"ppo"``, ``"a2c"``, ``"dqn"``, ``"sac"``, or ``None`` for any other. PPO and A2C
    save the same policy classes; PPO's file also holds its ``clip_range`` and ``n_epochs``."""
    if "il_episodes" in data:  # DVL's own settings
        return "dvl"
    policy = data.get("policy_class")
    module = policy.get("__module__") if isinstance(policy, dict) else None
    algos = POLICY_MODULES.get(module, ())
    if len(algos) == 2:
        return "ppo" if "clip_range" in data and "n_epochs" in data else "a2c"
    return algos[0] if algos else None


def _crowd_observations(data: Dict[str, Any]) -> bool:
    """Whether a file's observation space is a Dict (the crowd envs'), read from its JSON."""
    space = data.get("observation_space")
    return isinstance(space, dict) and str(space.get(":type:", "")).endswith("spaces.dict.Dict'>")


def load_model(name_or_path: str | Path, env: Any = None, *, trusted: Optional[bool] = None, **kwargs: Any):
    """Load a saved model (path or shipped name): DVL, or PPO, A2C, DQN or SAC on the crowd envs
    (``sb3-crowd train --algo ppo ...``, :mod:`sb3_crowd.model_free`); one clear ``ValueError``
    for a bad file.

    The algorithm is read from the file (:func:`model_algorithm`); a file of another algorithm, or
    of SB3's own algorithms for other observations than the crowd envs' Dict, is refused.
    By default no pickled object of the file is unpickled (:func:`safe_custom_objects`): a file
    that names anything outside :func:`safe_globals` is refused with a ``ValueError`` saying which
    entry and why. ``trusted=True`` unpickles the file as SB3 does (it can run code: only for
    files you trust). ``trusted=None`` (default) means ``False``, or what an enclosing
    :func:`trusting` block says. Further keyword arguments go to the algorithm's ``load``
    (``custom_objects`` given there win).
    """
    from sb3_crowd.hyperparams import algorithm_class

    if trusted is None:
        trusted = _TRUSTED.get()
    path = resolve_model_path(name_or_path)
    data = check_archive(path)
    algo = model_algorithm(data)
    if algo is None or (algo != "dvl" and not _crowd_observations(data)):
        policy = data.get("policy_class", {})
        origin = (
            f" (its policy comes from {policy['__module__']})"
            if isinstance(policy, dict) and "__module__" in policy
            else ""
        )
        what = "not for the crowd envs' observations" if algo else "not PPO, A2C, DQN or SAC either"
        raise ValueError(f"{path}: not a DVL model: saved by another algorithm{origin}, {what}")
    return load_sb3(algorithm_class(algo), path, env=env, trusted=trusted, **kwargs)


def model_env_kwargs(model: Any) -> Dict[str, Any]:
    """The env settings a loaded model needs beyond the env id's defaults: a model with ``Box``
    actions (SAC, or PPO/A2C trained on ``action_type="velocity"``) without a saved crowd config
    acts with velocities, so ``{"action_type": "velocity"}``; a model trained on a unicycle robot
    drives one, so ``{"kinematics": "unicycle"}`` (its actions turn the robot; a holonomic robot
    cannot take them); ``{}`` otherwise. The other action settings (time step, action set) are
    left to the env, and :func:`check_model_env` names any difference."""
    from gymnasium import spaces

    config = model_crowd_config(model)
    if config is None and isinstance(getattr(model, "action_space", None), spaces.Box):
        return {"action_type": "velocity"}
    if config is not None and config.kinematics != "holonomic":
        return {"kinematics": config.kinematics}
    return {}


def check_archive(path: str | Path) -> Dict[str, Any]:
    """The ``data`` JSON of the SB3 model file ``path`` after checking the archive is whole; a
    ``ValueError`` that starts with the path says what is wrong (nothing is unpickled here)."""
    path = Path(path)
    if not zipfile.is_zipfile(path):
        raise ValueError(f"{path}: not a model file (not a zip archive; truncated or corrupted?)")
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
            comment = zf.comment
            bad = zf.testzip()
        with open(path, "rb") as f:  # the end record must end the file, else the file was cut
            f.seek(max(path.stat().st_size - 22 - len(comment), 0))  # short and zipfile found an
            ends_well = f.read(4) == b"PK\x05\x06"  # inner archive's (torch's .pth are zips too)
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
        raise ValueError(f"{path}: unreadable model archive ({type(exc).__name__}: {exc})") from exc
    except Exception as exc:  # zlib.error and the like from a corrupted member
        raise ValueError(f"{path}: corrupted model archive ({type(exc).__name__}: {exc})") from exc
    if not ends_well:
        raise ValueError(f"{path}: truncated or corrupted model archive (its zip end record is missing)")
    if bad is not None:
        raise ValueError(f"{path}: corrupted model archive (bad entry {bad!r})")
    if "data" not in names or "policy.pth" not in names:
        raise ValueError(f"{path}: not a Stable-Baselines3 model (missing 'data' or 'policy.pth'; has {sorted(names)})")
    return _read_data(path)


def load_sb3(algo_class: type, path: str | Path, *, trusted: Optional[bool] = None, **kwargs: Any):
    """``algo_class.load(path, **kwargs)`` (any SB3 algorithm), restricted as :func:`load_model`
    unless ``trusted``; errors are one ``ValueError`` starting with the path."""
    if trusted is None:
        trusted = _TRUSTED.get()
    check_archive(path)
    if not trusted:
        given = dict(kwargs.get("custom_objects") or {})
        kwargs["custom_objects"] = {**safe_custom_objects(path, skip=tuple(given)), **given}
    name = getattr(algo_class, "__name__", "model")
    try:
        return algo_class.load(path, **kwargs)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc
    except Exception as exc:  # unpickling or state-dict errors of a foreign model
        text = str(exc).strip()
        first = text.splitlines()[0][:300] if text else ""
        if "Weights only load failed" in text or "PytorchStreamReader" in text:  # torch.load of a .pth
            why = "torch.load(weights_only=True) cannot read them" if "Weights only" in text else first
            raise ValueError(
                f"{path}: corrupted model archive: its weights are not a readable torch file ({why})"
            ) from exc
        raise ValueError(f"{path}: cannot load as a {name} model ({type(exc).__name__}: {first})") from exc


# -- a model against an env --------------------------------------------------------------------------
#: The env settings a model's actions mean something only under (the action table is built from
#: the last four, the lookahead steps by ``time_step``): an env must have the model's.
ACTION_FIELDS = ("action_type", "kinematics", "time_step", "speed_samples", "rotation_samples", "robot_v_pref")
_UNITS = {"time_step": " s", "robot_v_pref": " m/s"}


def model_crowd_config(policy: Any):
    """The :class:`crowd_sim.config.CrowdNavConfig` a model was trained with (DVL models and value
    policies save it in ``policy_kwargs["crowd_config"]``), or ``None`` for other policies."""
    from crowd_sim.config import CrowdNavConfig

    for obj in (policy, getattr(policy, "policy", None)):
        config = getattr(obj, "crowd_config", None) if obj is not None else None
        if isinstance(config, CrowdNavConfig):
            return config
    return None


def _describe(config, keys) -> List[str]:
    parts = []
    for key in keys:
        value = config.n_actions if key == "n_actions" else getattr(config, key)
        if key == "n_actions":
            parts.append(f"{value} actions")
        elif key == "action_type":
            parts.append(f"{value} actions")
        elif key == "kinematics":
            parts.append(f"{value} kinematics")
        else:
            parts.append(f"{key} {value:g}{_UNITS.get(key, '')}")
    return parts


def check_model_env(policy: Any, env_config: Any, name: Optional[str] = None) -> None:
    """Raise a ``ValueError`` spelling out every difference between what ``policy`` was trained
    with and the env ``env_config`` (a :class:`~crowd_sim.config.CrowdNavConfig`) in the settings
    its actions depend on (:data:`ACTION_FIELDS`: the action table and its kinematics, the time
    step), e.g. "the model was trained with 49 actions, time_step 0.5 s; the env has 81 actions,
    time_step 0.25 s". Other settings (``robot_visible``, ``human_num``, ``lookahead``, the
    reward's discomfort factor, ...) may differ: that is a cross-evaluation. Policies without a
    saved crowd config are checked on their action space only; ORCA and other policies without
    either pass.
    """
    from gymnasium import spaces

    from crowd_sim.world import action_table

    prefix = f"{name}: " if name else ""
    model = model_crowd_config(policy)
    if model is None:
        space = getattr(policy, "action_space", None)
        if isinstance(space, spaces.Discrete):
            if env_config.action_type != "discrete":
                raise ValueError(
                    f"{prefix}the model takes Discrete({space.n}) actions; the env has {env_config.action_type} actions"
                )
            if space.n != env_config.n_actions:
                raise ValueError(
                    f"{prefix}the model was trained with {space.n} actions; the env has {env_config.n_actions} actions"
                )
        elif isinstance(space, spaces.Box) and env_config.action_type == "discrete":
            raise ValueError(f"{prefix}the model takes continuous actions {space}; the env has discrete actions")
        return
    keys = [k for k in ACTION_FIELDS if getattr(model, k) != getattr(env_config, k)]
    if model.action_type == env_config.action_type == "discrete":
        if model.n_actions != env_config.n_actions:
            keys.insert(0, "n_actions")
        elif not keys and not np.array_equal(action_table(model), action_table(env_config)):
            raise ValueError(f"{prefix}the model's action table differs from the env's")
    if not keys:
        return
    fix = ", ".join(f"{k}={getattr(model, k)!r}" for k in keys if k != "n_actions")  # what to pass
    raise ValueError(
        f"{prefix}the model was trained with {', '.join(_describe(model, keys))}; "
        f"the env has {', '.join(_describe(env_config, keys))}. Its actions only mean what they did in "
        f"training on an env with the same action set, time step and kinematics (env kwargs {fix})"
    )
