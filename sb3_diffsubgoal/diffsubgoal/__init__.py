from sb3_diffsubgoal.diffsubgoal.diffsubgoal import PAPER_SIZES, DiffSubgoal
from sb3_diffsubgoal.diffsubgoal.policies import DiffSubgoalPolicy, MultiInputPolicy

__all__ = ["PAPER_SIZES", "DiffSubgoal", "DiffSubgoalPolicy", "MultiInputPolicy"]
