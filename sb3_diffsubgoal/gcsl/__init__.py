from sb3_diffsubgoal.gcsl.buffers import HindsightReplayBuffer
from sb3_diffsubgoal.gcsl.gcsl import GCSL
from sb3_diffsubgoal.gcsl.policies import GCSLPolicy, MultiInputPolicy

__all__ = ["GCSL", "GCSLPolicy", "HindsightReplayBuffer", "MultiInputPolicy"]
