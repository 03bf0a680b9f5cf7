from sb3_diffsubgoal.ris.policies import LaplaceSubgoalPolicy, MultiInputPolicy, RISPolicy
from sb3_diffsubgoal.ris.ris import RIS

__all__ = ["RIS", "LaplaceSubgoalPolicy", "MultiInputPolicy", "RISPolicy"]
