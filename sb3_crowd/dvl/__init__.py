"""Deep V-learning (DVL) with value policies (SARL, LM-SARL, any crowd extractor)."""

from sb3_crowd.dvl.dvl import DVL
from sb3_crowd.dvl.policies import CADRLPolicy, LMSARLPolicy, LSTMRLPolicy, MultiInputPolicy, SARLPolicy, ValuePolicy

__all__ = ["DVL", "SARLPolicy", "LMSARLPolicy", "LSTMRLPolicy", "CADRLPolicy", "MultiInputPolicy", "ValuePolicy"]
