"""
Progress bars in the style of SB3's ``learn(progress_bar=True)``: tqdm's rich bar, so that dataset generation,
pretraining and online training look the same in one run.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable
from typing import Any

from tqdm import TqdmExperimentalWarning
from tqdm.rich import tqdm


def make_progress_bar(iterable: Iterable | None = None, **kwargs: Any) -> tqdm:
    """
    A rich tqdm bar, without tqdm's warning that its rich bar is experimental (SB3 silences it too).

    :param iterable: What to iterate over (or None and ``total=`` with ``update``)
    :param kwargs: tqdm's options (``total``, ``desc``, ``unit``, ``disable``, ...)
    :return: The bar (an iterator and a context manager, like tqdm's)
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=TqdmExperimentalWarning)
        return tqdm(iterable, **kwargs)
