from sb3_diffsubgoal.diffsubgoal.diffsubgoal import DiffSubgoal
from sb3_diffsubgoal.diffsubgoal.policies import DiffSubgoalPolicy, MultiInputPolicy

__all__ = ["DiffSubgoal", "DiffSubgoalPolicy", "MultiInputPolicy"]
