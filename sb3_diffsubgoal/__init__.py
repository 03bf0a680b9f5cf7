import os

from sb3_diffsubgoal.common.buffers import DiffSubgoalHerReplayBuffer
from sb3_diffsubgoal.common.rnd import RND, RNDRewardWrapper
from sb3_diffsubgoal.diffsubgoal import PAPER_SIZES, DiffSubgoal
from sb3_diffsubgoal.explore import ExPLORe
from sb3_diffsubgoal.gcsl import GCSL
from sb3_diffsubgoal.ris import RIS

with open(os.path.join(os.path.dirname(__file__), "version.txt")) as file_handler:
    __version__ = file_handler.read().strip()

__all__ = [
    "GCSL",
    "PAPER_SIZES",
    "RIS",
    "RND",
    "DiffSubgoal",
    "DiffSubgoalHerReplayBuffer",
    "ExPLORe",
    "RNDRewardWrapper",
    "__version__",
]
