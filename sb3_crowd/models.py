"""Shipped and saved models: find them by name or path, load them with clear errors.

Models trained by this project ship inside the package (``sb3_crowd/pretrained/*.zip``), so
``load_model("sarl-invisible")`` works after ``pip install``. SB3 model files can carry pickled
Python objects: load only files from sources you trust.
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Any, List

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
    raise FileNotFoundError(f"no model file {str(name_or_path)!r} and no shipped model of that name "
                            f"(shipped: {shipped_models()})")


def load_model(name_or_path: str | Path, env: Any = None, **kwargs: Any):
    """Load a saved DVL model (path or shipped name); one clear ``ValueError`` for a bad file."""
    from sb3_crowd.dvl import DVL

    path = resolve_model_path(name_or_path)
    if not zipfile.is_zipfile(path):
        raise ValueError(f"{path}: not a model file (not a zip archive; truncated or corrupted?)")
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
            bad = zf.testzip()
    except (zipfile.BadZipFile, OSError) as exc:
        raise ValueError(f"{path}: unreadable model archive ({exc})") from exc
    if bad is not None:
        raise ValueError(f"{path}: corrupted model archive (bad entry {bad!r})")
    if "data" not in names or "policy.pth" not in names:
        raise ValueError(f"{path}: not a Stable-Baselines3 model (missing 'data' or 'policy.pth'; has {sorted(names)})")
    try:
        return DVL.load(path, env=env, **kwargs)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc
    except Exception as exc:  # unpickling or state-dict errors of a foreign model
        raise ValueError(f"{path}: cannot load as a DVL model ({type(exc).__name__}: {exc})") from exc
