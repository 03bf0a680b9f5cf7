"""Training quantities kept on the device as they are produced and read once per logging interval."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import torch as th

from sb3_diffsubgoal.common.guards import check_finite_metrics


class TrainingMetrics:
    """
    Collects the quantities of successive gradient steps (0-d tensors or floats) without reading them, so an update
    costs no host-device synchronisation; :meth:`read` copies them in one transfer, checks them and averages them.
    """

    def __init__(self) -> None:
        self._tensors: dict[str, list[tuple[int, th.Tensor]]] = {}
        self._floats: dict[str, list[tuple[int, float]]] = {}
        self._order: dict[str, None] = {}  # every key, in the order it was first added

    def add(self, update: int, metrics: Mapping[str, th.Tensor | float]) -> None:
        """
        :param update: Index of the gradient step the quantities come from
        :param metrics: ``{"critic_loss": tensor(0.3), "guidance_coef": 0.9, ...}``
        """
        for key, value in metrics.items():
            self._order.setdefault(key, None)
            if isinstance(value, th.Tensor):
                self._tensors.setdefault(key, []).append((update, value.detach().reshape(())))
            else:
                self._floats.setdefault(key, []).append((update, float(value)))

    def read(self, phase: str | None = None) -> dict[str, float]:
        """
        Mean of each quantity since the last read, then forget them.

        :param phase: "online" or "pretraining": raise :class:`~sb3_diffsubgoal.common.guards.NonFiniteTrainingError`
            naming the earliest update with a NaN or infinite quantity; None: no check
        :return: ``{key: mean}``
        """
        values: dict[str, list[tuple[int, float]]] = dict(self._floats)
        tensors = [tensor for rows in self._tensors.values() for _, tensor in rows]
        if tensors:
            host = iter(th.stack(tensors).float().cpu().tolist())
            for key, rows in self._tensors.items():
                values[key] = [(update, next(host)) for update, _ in rows]
        self._tensors, self._floats = {}, {}
        key_order = self._order
        self._order = {}
        if phase is not None:
            order = {key: position for position, key in enumerate(key_order)}  # within an update: the order of add
            bad = [(u, order[key], key, v) for key, rows in values.items() for u, v in rows if not math.isfinite(v)]
            if bad:
                update, _, key, value = min(bad)
                check_finite_metrics({key: value}, update, phase)
        return {key: float(np.mean([value for _, value in rows])) for key, rows in values.items()}
