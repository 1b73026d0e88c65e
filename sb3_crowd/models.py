"""Shipped and saved models: find them by name or path, load them with clear errors.

Models trained by this project ship inside the package (``sb3_crowd/pretrained/*.zip``), so
``load_model("sarl-invisible")`` works after ``pip install``.

SB3 model files carry pickled Python objects (the ``data`` entry's ``:serialized:`` values), and
unpickling can run any code the file's author chose: load only files from sources you trust
(docs/robustness.md). The shipped models, and any file with ``trusted=False``, are loaded without
handing those objects to pickle/cloudpickle: every pickled entry is passed to SB3 as a
``custom_objects`` value, rebuilt by a restricted unpickler that can only reference the classes of
:func:`safe_globals` (spaces, schedules, the registered methods' policies and extractors,
optimisers: no functions that run code), or
dropped when it is run-time state of the training env. SB3 reads the weights with
``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import base64
import io
import json
import pickle
import zipfile
from pathlib import Path
from typing import Any, Dict, List, Optional

PRETRAINED_DIR = Path(__file__).resolve().parent / "pretrained"


def shipped_models() -> List[str]:
    """Names of the models shipped with the package (``sarl-invisible``, ...)."""
    return sorted(p.stem for p in PRETRAINED_DIR.glob("*.zip"))


def resolve_model_path(name_or_path: str | Path) -> Path:
    """A model file's path from a path or the name of a shipped model."""
    p = Path(name_or_path)
    for candidate in (p, p.with_suffix(".zip") if p.suffix != ".zip" else p):
        if candidate.is_file():
            return candidate
    shipped = PRETRAINED_DIR / f"{p.stem}.zip"
    if p.parent == Path(".") and shipped.is_file():
        return shipped
    raise FileNotFoundError(
        f"no model file {str(name_or_path)!r} and no shipped model of that name (shipped: {shipped_models()})"
    )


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
        ("torch.nn.modules.activation", "ReLU"),
        ("torch.nn.modules.activation", "Tanh"),
        ("stable_baselines3.common.utils", "LinearSchedule"),
        ("stable_baselines3.common.utils", "FloatSchedule"),
        ("stable_baselines3.common.utils", "ConstantSchedule"),
        ("stable_baselines3.common.type_aliases", "TrainFreq"),
        ("stable_baselines3.common.type_aliases", "TrainFrequencyUnit"),
        ("stable_baselines3.common.buffers", "ReplayBuffer"),
        ("stable_baselines3.common.buffers", "DictReplayBuffer"),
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


def safe_custom_objects(path: str | Path) -> Dict[str, Any]:
    """SB3 ``custom_objects`` for every pickled entry of a model file's ``data``, built without
    unrestricted unpickling (see :func:`safe_globals`); a ``ValueError`` names the file and the
    entry that cannot be rebuilt that way."""
    data = _read_data(path)
    allowed = safe_globals()
    objects: Dict[str, Any] = {}
    for key, item in data.items():
        if not (isinstance(item, dict) and ":serialized:" in item):
            continue
        if key in RUNTIME_STATE_KEYS:
            objects[key] = None
            continue
        try:
            raw = base64.b64decode(str(item[":serialized:"]).encode())
            objects[key] = _RestrictedUnpickler(io.BytesIO(raw), allowed).load()
        except Exception as exc:  # UnpicklingError, a corrupted payload, ...
            raise ValueError(
                f"{path}: pickled entry {key!r} cannot be loaded safely ({exc}); "
                f"load_model(..., trusted=True) unpickles it, do that only for a file you trust"
            ) from None
    return objects


def is_shipped(path: str | Path) -> bool:
    """Whether ``path`` is one of the model files that ship with the package."""
    try:
        return Path(path).resolve().parent == Path(PRETRAINED_DIR).resolve()
    except OSError:
        return False


def load_model(name_or_path: str | Path, env: Any = None, *, trusted: Optional[bool] = None, **kwargs: Any):
    """Load a saved DVL model (path or shipped name); one clear ``ValueError`` for a bad file.

    ``trusted``: ``None`` (default) loads the shipped models safely (no unrestricted unpickling,
    see :func:`safe_custom_objects`) and other files as SB3 does (unpickling their objects: only
    for files you trust); ``False`` loads any file safely; ``True`` always unpickles.
    Further keyword arguments go to ``DVL.load`` (``custom_objects`` given there win).
    """
    from sb3_crowd.dvl import DVL

    path = resolve_model_path(name_or_path)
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
    data = _read_data(path)
    if "il_episodes" not in data:  # DVL's own settings: absent from other algorithms' files
        policy = data.get("policy_class", {})
        origin = (
            f" (its policy comes from {policy['__module__']})"
            if isinstance(policy, dict) and "__module__" in policy
            else ""
        )
        raise ValueError(f"{path}: not a DVL model: saved by another algorithm{origin}")
    safe = (not trusted) if trusted is not None else is_shipped(path)
    if safe:
        kwargs["custom_objects"] = {**safe_custom_objects(path), **(kwargs.get("custom_objects") or {})}
    try:
        return DVL.load(path, env=env, **kwargs)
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
        raise ValueError(f"{path}: cannot load as a DVL model ({type(exc).__name__}: {first})") from exc
