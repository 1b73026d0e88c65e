"""sb3_crowd: crowd-aware robot navigation with deep RL as a Stable-Baselines3 plugin.

    from sb3_crowd import DVL
    model = DVL("SARLPolicy", "CrowdNav/CircleCrossing-v0")
"""

import crowd_sim  # noqa: F401  (registers the CrowdNav/ ids)
from sb3_crowd.dvl import DVL, CADRLPolicy, LMSARLPolicy, LSTMRLPolicy, SARLPolicy, ValuePolicy
from sb3_crowd.extractors import CADRLExtractor, LMSARLExtractor, LSTMRLExtractor, SARLExtractor

__all__ = ["DVL", "SARLPolicy", "LMSARLPolicy", "LSTMRLPolicy", "CADRLPolicy", "ValuePolicy",
           "SARLExtractor", "LMSARLExtractor", "LSTMRLExtractor", "CADRLExtractor"]
__version__ = "0.1.0"
