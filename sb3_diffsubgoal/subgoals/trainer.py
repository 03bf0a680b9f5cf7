"""Training of the offline models (V and pi_h) from observation-only trajectories: pretraining and fine-tuning."""

from __future__ import annotations

import time
from typing import Any, Protocol

import numpy as np
import torch as th
from stable_baselines3.common.logger import Logger

from sb3_diffsubgoal.common.guards import check_finite_parameters
from sb3_diffsubgoal.common.metrics import TrainingMetrics
from sb3_diffsubgoal.common.progress import make_progress_bar
from sb3_diffsubgoal.common.trajectories import TrajectoryStore
from sb3_diffsubgoal.common.utils import fused_polyak_update
from sb3_diffsubgoal.subgoals.diffusion import (
    DiffusionSubgoalPolicy,
    advantage_weighted_subgoal_loss,
    denoising_loss,
)
from sb3_diffsubgoal.subgoals.value import GoalValueNetwork, goal_value_loss


class TrajectoryBatchSource(Protocol):
    """What the trainer needs from a replay buffer (``DiffSubgoalHerReplayBuffer`` provides it)."""

    trajectories: TrajectoryStore

    def sample_value_batch(self, batch_size: int, gamma: float) -> dict[str, np.ndarray]: ...

    def sample_subgoal_batch(self, batch_size: int, subgoal_steps: int) -> dict[str, np.ndarray]: ...


class SubgoalTrainer:
    """
    Gradient steps of the state-goal value function (goal-conditioned IQL) and of the diffusion subgoal policy
    (denoising + advantage-weighted sample error). It holds references to modules owned by the algorithm, so
    it is not saved itself.

    :param value_net: V(s, g)
    :param value_net_target: Polyak target of ``value_net``
    :param value_optimizer: Optimizer of ``value_net``
    :param subgoal_policy: pi_h(g_sub | s, g)
    :param subgoal_optimizer: Optimizer of ``subgoal_policy``
    :param gamma: Discount factor
    :param expectile: IQL expectile tau (paper: 0.7)
    :param tau: Polyak rate of the value target (paper: 0.005)
    :param subgoal_steps: Subgoal horizon k
    :param awr_temperature: AWR temperature beta (paper: 1.0)
    :param subgoal_loss_weight: Weight alpha_w of the advantage-weighted term
    :param device: Torch device
    :param check_finite: Stop pretraining with :class:`~sb3_diffsubgoal.common.guards.NonFiniteTrainingError` at a
        NaN or infinite loss or parameter, checked at every logging interval (the error names the first bad update)
    """

    def __init__(
        self,
        value_net: GoalValueNetwork,
        value_net_target: GoalValueNetwork,
        value_optimizer: th.optim.Optimizer,
        subgoal_policy: DiffusionSubgoalPolicy,
        subgoal_optimizer: th.optim.Optimizer,
        *,
        gamma: float,
        expectile: float,
        tau: float,
        subgoal_steps: int,
        awr_temperature: float,
        subgoal_loss_weight: float,
        device: th.device,
        check_finite: bool = True,
    ) -> None:
        self.value_net = value_net
        self.value_net_target = value_net_target
        self.value_optimizer = value_optimizer
        self.subgoal_policy = subgoal_policy
        self.subgoal_optimizer = subgoal_optimizer
        self.gamma = gamma
        self.expectile = expectile
        self.tau = tau
        self.subgoal_steps = subgoal_steps
        self.awr_temperature = awr_temperature
        self.subgoal_loss_weight = subgoal_loss_weight
        self.device = device
        self.check_finite = check_finite

    def _to_torch(self, batch: dict[str, np.ndarray]) -> dict[str, th.Tensor]:
        return {key: th.as_tensor(value, dtype=th.float32, device=self.device) for key, value in batch.items()}

    def fit_normalizers(self, store: TrajectoryStore) -> None:
        """Set the input statistics and goal bounds of both models from the stored trajectories."""
        for module in (self.value_net, self.value_net_target, self.subgoal_policy):
            module.state_normalizer.fit(store.states())
            module.goal_normalizer.fit(store.achieved_goals)

    def train_value(self, batch: dict[str, np.ndarray]) -> dict[str, th.Tensor]:
        """One expectile-regression step on V, then a Polyak update of its target (metrics as 0-d tensors)."""
        data = self._to_torch(batch)
        batch_size = len(data["state"])
        with th.no_grad():  # the target network at s and s' in one forward
            target_both = self.value_net_target(
                th.cat([data["state"], data["next_state"]]), th.cat([data["goal"], data["goal"]])
            )
            target_values = (target_both[0][:batch_size], target_both[1][:batch_size])
            target_next_values = (target_both[0][batch_size:], target_both[1][batch_size:])
        values = self.value_net(data["state"], data["goal"])
        loss = goal_value_loss(
            values, target_values, target_next_values, data["reward"], data["mask"], self.gamma, self.expectile
        )
        self.value_optimizer.zero_grad()
        loss.backward()
        self.value_optimizer.step()
        fused_polyak_update(self.value_net.parameters(), self.value_net_target.parameters(), self.tau)
        return {"value_loss": loss.detach(), "value_mean": ((values[0] + values[1]) / 2).mean().detach()}

    def train_subgoal(self, batch: dict[str, np.ndarray]) -> dict[str, th.Tensor]:
        """One step of the high-level loss: L_denoise + alpha_w * advantage-weighted sample error (metrics as 0-d tensors)."""
        data = self._to_torch(batch)
        policy = self.subgoal_policy
        batch_size = len(data["state"])
        with th.no_grad():  # A = V̄(g_sub, g) - V̄(s, g) (Eq. 14), both values in one forward
            values = self.value_net.value(th.cat([data["subgoal_state"], data["state"]]), th.cat([data["goal"], data["goal"]]))
            advantage = values[:batch_size] - values[batch_size:]
        target = policy.goal_normalizer(data["subgoal"])
        condition = policy.condition(data["state"], data["goal"])
        step = th.randint(0, policy.n_diffusion_steps, (len(target),), device=self.device)
        noise = th.randn_like(target)
        predicted_noise = policy.predict_noise(policy.add_noise(target, step, noise), step, condition)
        loss_denoise = denoising_loss(predicted_noise, noise)
        loss_weighted = advantage_weighted_subgoal_loss(
            policy.sample_normalized(condition), target, advantage, self.awr_temperature
        )
        loss = loss_denoise + self.subgoal_loss_weight * loss_weighted
        self.subgoal_optimizer.zero_grad()
        loss.backward()
        self.subgoal_optimizer.step()
        return {
            "subgoal_loss": loss.detach(),
            "denoising_loss": loss_denoise.detach(),
            "weighted_subgoal_loss": loss_weighted.detach(),
            "subgoal_advantage": advantage.mean(),
        }

    def train_step(
        self, source: TrajectoryBatchSource, batch_size: int, value: bool = True, subgoal_policy: bool = True
    ) -> dict[str, th.Tensor]:
        """
        One step of each model on fresh batches from ``source`` (V first).

        :param source: Replay buffer with the trajectories
        :param batch_size: Batch size
        :param value: Whether V takes its step
        :param subgoal_policy: Whether the subgoal policy takes its step
        :return: The metrics of the models that stepped, as 0-d tensors
        """
        metrics = self.train_value(source.sample_value_batch(batch_size, self.gamma)) if value else {}
        if subgoal_policy:
            metrics.update(self.train_subgoal(source.sample_subgoal_batch(batch_size, self.subgoal_steps)))
        return metrics

    def pretrain(
        self,
        source: TrajectoryBatchSource,
        n_steps: int,
        batch_size: int,
        logger: Logger | None = None,
        progress_bar: bool = False,
        log_interval: int = 1000,
        n_subgoal_policy_steps: int | None = None,
        steps_done: int = 0,
        max_steps: int | None = None,
    ) -> dict[str, float]:
        """
        Offline pretraining loop: ``n_steps`` steps of V and ``n_subgoal_policy_steps`` of the subgoal policy (by
        default as many), logged as ``pretrain/<metric>`` (averaged over each ``log_interval``) with
        ``pretrain/steps`` as the x axis and ``pretrain/time_elapsed`` (s, of this call). With two different counts
        the loop runs the larger one: V takes its steps first and the subgoal policy its steps last (fewer policy
        steps all see the most trained V; more, and the first ones see V still training). The loop may be split over
        several calls (``steps_done``, ``max_steps``): the input statistics are fitted in the first call only, so a
        continued loop trains the same models on the same inputs.

        :param source: Replay buffer with the trajectories
        :param n_steps: Number of gradient steps of each model (of V alone when ``n_subgoal_policy_steps`` is given)
        :param batch_size: Batch size
        :param logger: SB3 logger (None: no logging)
        :param progress_bar: Show a tqdm progress bar
        :param log_interval: Steps between two logger dumps
        :param n_subgoal_policy_steps: Number of gradient steps of the subgoal policy (None: ``n_steps``)
        :param steps_done: Steps of this loop done by earlier calls (0: start it)
        :param max_steps: Run at most this many of the remaining steps (None: all of them)
        :return: Metrics averaged over the last interval (empty when no step was left)
        """
        n_policy_steps = n_steps if n_subgoal_policy_steps is None else n_subgoal_policy_steps
        n_total = max(n_steps, n_policy_steps)
        first_policy_step = n_total - n_policy_steps + 1
        last_step = n_total if max_steps is None else min(n_total, steps_done + max_steps)
        start = time.perf_counter()
        if steps_done == 0:
            self.fit_normalizers(source.trajectories)
        window = TrainingMetrics()
        averages: dict[str, Any] = {}
        for step in make_progress_bar(
            range(steps_done + 1, last_step + 1), desc="pretraining V and subgoal policy", disable=not progress_bar
        ):
            window.add(
                step, self.train_step(source, batch_size, value=step <= n_steps, subgoal_policy=step >= first_policy_step)
            )
            if step % log_interval == 0 or step == last_step:
                averages = window.read("pretraining" if self.check_finite else None)
                if self.check_finite:
                    networks = {"value_net": self.value_net, "subgoal_policy": self.subgoal_policy}
                    check_finite_parameters(networks, step, "pretraining")
                if logger is not None:
                    for key, value in averages.items():
                        logger.record(f"pretrain/{key}", value)
                    logger.record("pretrain/steps", step)
                    logger.record("pretrain/time_elapsed", int(time.perf_counter() - start))
                    logger.dump(step=step)
        return averages
