"""sb3_crowd: crowd-aware robot navigation with deep RL as a Stable-Baselines3 plugin.

from sb3_crowd import DVL
model = DVL("SARLPolicy", "CrowdNav/CircleCrossing-v0")
"""


def _import_simulator():
    """Import sb3-crowd's ``crowd_sim`` (registering the CrowdNav/ ids), or say clearly that another
    package of that name (the authors' CrowdNav, a fork) shadows it."""
    import importlib.util

    try:
        import crowd_sim
    except ImportError as exc:
        error: Exception | None = exc
        crowd_sim = None
    else:
        error = None
    if crowd_sim is not None and getattr(crowd_sim, "DISTRIBUTION", None) == "sb3-crowd":
        return crowd_sim
    spec = importlib.util.find_spec("crowd_sim")
    where = spec.origin if spec is not None else "nowhere"
    raise ImportError(
        f"`import crowd_sim` loads {where}, which is not sb3-crowd's simulator: CrowdNav and its forks "
        "install a different package named crowd_sim. Use sb3-crowd in a virtual environment without "
        "them (docs/environments.md, 'The crowd_sim name')" + (f"; the import failed with: {error}" if error else "")
    ) from error


def _torch_installed() -> bool:
    try:
        import torch  # noqa: F401
    except ImportError:
        return False
    return True


# A robot that runs an exported policy has numpy and onnxruntime only: without torch the package
# imports empty, so that `sb3_crowd.deploy` (which needs neither torch nor the simulator) loads.
if _torch_installed():
    _import_simulator()
    from sb3_crowd.dvl import DVL, CADRLPolicy, LMSARLPolicy, LSTMRLPolicy, SARLPolicy, ValuePolicy  # noqa: E402
    from sb3_crowd.extractors import CADRLExtractor, LMSARLExtractor, LSTMRLExtractor, SARLExtractor  # noqa: E402
    from sb3_crowd.methods import Method, get_method, methods, register_method  # noqa: E402 (registers the paper's methods)

__all__ = [
    "DVL",
    "SARLPolicy",
    "LMSARLPolicy",
    "LSTMRLPolicy",
    "CADRLPolicy",
    "ValuePolicy",
    "SARLExtractor",
    "LMSARLExtractor",
    "LSTMRLExtractor",
    "CADRLExtractor",
    "Method",
    "register_method",
    "get_method",
    "methods",
]
try:  # the version is defined once, in pyproject.toml
    from importlib.metadata import PackageNotFoundError, version

    __version__ = version("sb3-crowd")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0+unknown"
