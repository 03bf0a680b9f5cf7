from sb3_diffsubgoal.explore.buffers import ExPLOReReplayBuffer, PriorTransitions
from sb3_diffsubgoal.explore.explore import ExPLORe

__all__ = ["ExPLORe", "ExPLOReReplayBuffer", "PriorTransitions"]
