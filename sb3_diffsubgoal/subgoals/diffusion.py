"""Conditional diffusion model of subgoals, pi_h(g_sub | s, g) (paper appendix A.1)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch as th
from torch import nn

from sb3_diffsubgoal.common.utils import Normalizer, build_mlp


def vp_beta_schedule(n_steps: int, beta_min: float = 0.1, beta_max: float = 10.0) -> th.Tensor:
    """
    Variance-preserving noise schedule of Eq. 12:

        beta_i = 1 - exp(-beta_min / N - 0.5 * (beta_max - beta_min) * (2i - 1) / N^2),  i = 1..N

    :param n_steps: Number of diffusion steps N
    :param beta_min: beta_min
    :param beta_max: beta_max
    :return: Tensor (N,) of betas, for N = 5 about [0.196, 0.459, 0.636, 0.755, 0.835]
    """
    i = th.arange(1, n_steps + 1, dtype=th.float64)
    exponent = beta_min / n_steps + 0.5 * (beta_max - beta_min) * (2 * i - 1) / n_steps**2
    return (1.0 - th.exp(-exponent)).float()


def denoising_loss(predicted_noise: th.Tensor, noise: th.Tensor) -> th.Tensor:
    """
    Denoising (epsilon-prediction) loss, ``E ||eps - eps_theta(x_i, i, c)||^2`` (appendix A.1).

    :param predicted_noise: eps_theta output (B, G)
    :param noise: the noise that was added (B, G)
    :return: Scalar loss (mean over batch of the squared norm)
    """
    return ((predicted_noise - noise) ** 2).sum(dim=-1).mean()


def advantage_weighted_subgoal_loss(
    sampled_subgoal: th.Tensor, target_subgoal: th.Tensor, advantage: th.Tensor, temperature: float, max_weight: float = 100.0
) -> th.Tensor:
    """
    Advantage-weighted sample error of the high-level loss (appendix A.3, Eq. 14):

        mean[ min(exp(beta * A), max_weight) * ||x0_hat - g_sub||^2 ],   A = V̄(g_sub, g) - V̄(s, g)

    :param sampled_subgoal: x0_hat drawn through the reverse chain (B, G), differentiable
    :param target_subgoal: g_sub from the data (B, G)
    :param advantage: A (B,), no gradient
    :param temperature: AWR temperature beta
    :param max_weight: Clip of the exponential weights
    :return: Scalar loss
    """
    weights = th.clamp(th.exp(temperature * advantage), max=max_weight).detach()
    return (weights * ((sampled_subgoal - target_subgoal) ** 2).sum(dim=-1)).mean()


def sinusoidal_embedding(steps: th.Tensor, dim: int) -> th.Tensor:
    """
    Sinusoidal embedding of integer diffusion steps.

    :param steps: (B,) integer steps
    :param dim: Even embedding size
    :return: (B, dim)
    """
    half = dim // 2
    frequencies = th.exp(-math.log(10_000.0) * th.arange(half, device=steps.device) / max(half - 1, 1))
    angles = steps.float().unsqueeze(-1) * frequencies
    return th.cat([th.sin(angles), th.cos(angles)], dim=-1)


class DiffusionSubgoalPolicy(nn.Module):
    """
    High-level policy: a DDPM over goal-space subgoals with N steps and the VP schedule of Eq. 12, conditioned on
    the high-level state s and the goal g. Works in normalised goal coordinates; the statistics are buffers.

    :param state_dim: Size of the high-level state s = [observation, achieved_goal] (``high_level_state``)
    :param goal_dim: Size of g and of the subgoal
    :param net_arch: Hidden widths of the noise predictor (paper table: 256, 256; reference code: 3 x 512)
    :param n_diffusion_steps: N (paper: 5)
    :param beta_min: beta_min of Eq. 12
    :param beta_max: beta_max of Eq. 12
    :param time_embedding_dim: Size of the sinusoidal step embedding (reference: 16)
    :param activation_fn: Activation of the noise predictor. The reference uses Mish; the default SiLU is the same
        smooth, self-gated family and 4-5x faster on CPU (pass ``nn.Mish`` for the reference)
    """

    betas: th.Tensor
    alphas: th.Tensor
    alpha_bars: th.Tensor
    step_embeddings: th.Tensor

    def __init__(
        self,
        state_dim: int,
        goal_dim: int,
        net_arch: Sequence[int] = (256, 256),
        n_diffusion_steps: int = 5,
        beta_min: float = 0.1,
        beta_max: float = 10.0,
        time_embedding_dim: int = 16,
        activation_fn: type[nn.Module] = nn.SiLU,
    ) -> None:
        super().__init__()
        self.goal_dim = goal_dim
        self.n_diffusion_steps = n_diffusion_steps
        self.time_embedding_dim = time_embedding_dim
        self.state_normalizer = Normalizer(state_dim)
        self.goal_normalizer = Normalizer(goal_dim)
        betas = vp_beta_schedule(n_diffusion_steps, beta_min, beta_max)
        self.register_buffer("betas", betas)
        self.register_buffer("alphas", 1.0 - betas)
        self.register_buffer("alpha_bars", th.cumprod(1.0 - betas, dim=0))
        # Constants of the reverse chain, computed once: the step embeddings and, per step index, the coefficients
        # of x_{i-1} = (x_i - beta_i / sqrt(1 - alpha_bar_i) eps) / sqrt(alpha_i) + sigma_i z (same float32 values
        # as computing them from the buffers at every step)
        steps = th.arange(n_diffusion_steps)
        self.register_buffer("step_embeddings", sinusoidal_embedding(steps, time_embedding_dim), persistent=False)
        alpha_bars = self.alpha_bars
        self._noise_coefs = [(betas[i] / (1.0 - alpha_bars[i]).sqrt()).item() for i in steps.tolist()]
        self._alpha_sqrts = [self.alphas[i].sqrt().item() for i in steps.tolist()]
        self._posterior_stds = [0.0] + [
            (betas[i] * (1.0 - alpha_bars[i - 1]) / (1.0 - alpha_bars[i])).sqrt().item() for i in steps.tolist()[1:]
        ]
        input_dim = goal_dim + time_embedding_dim + state_dim + goal_dim
        self.noise_predictor = build_mlp(input_dim, goal_dim, net_arch, activation_fn)

    def condition(self, state: th.Tensor, goal: th.Tensor) -> th.Tensor:
        """Normalised conditioning vector [s, g]."""
        return th.cat([self.state_normalizer(state), self.goal_normalizer(goal)], dim=-1)

    def predict_noise(self, noisy_subgoal: th.Tensor, step: th.Tensor, condition: th.Tensor) -> th.Tensor:
        """
        eps_theta(x_i, i, c).

        :param noisy_subgoal: x_i (B, G), normalised coordinates
        :param step: (B,) step indices in [0, N) (index 0 is diffusion step i = 1)
        :param condition: (B, C) from :meth:`condition`
        :return: predicted noise (B, G)
        """
        return self.noise_predictor(th.cat([noisy_subgoal, self.step_embeddings[step], condition], dim=-1))

    def add_noise(self, subgoal: th.Tensor, step: th.Tensor, noise: th.Tensor) -> th.Tensor:
        """Forward process ``x_i = sqrt(alpha_bar_i) x_0 + sqrt(1 - alpha_bar_i) eps`` (normalised coordinates)."""
        alpha_bar = self.alpha_bars[step].unsqueeze(-1)
        return alpha_bar.sqrt() * subgoal + (1.0 - alpha_bar).sqrt() * noise

    def sample_normalized(
        self, condition: th.Tensor, generator: th.Generator | None = None, noise: th.Tensor | None = None
    ) -> th.Tensor:
        """
        Draw x_0 through the full reverse chain (differentiable with respect to the network).

        :param condition: (B, C) conditioning vectors
        :param generator: Optional torch generator for reproducible noise
        :param noise: Optional standard normal draws (N, B, G): ``noise[0]`` is x_N, ``noise[j]`` the posterior noise
            of the j-th reverse step (the last step adds none); overrides ``generator``
        :return: (B, G) samples in normalised goal coordinates
        """
        batch_size = condition.shape[0]
        shape = (batch_size, self.goal_dim)

        def draw(index: int) -> th.Tensor:
            if noise is not None:
                return noise[index]
            return th.randn(shape, generator=generator, device=condition.device)

        x = draw(0)
        for index in reversed(range(self.n_diffusion_steps)):
            embedding = self.step_embeddings[index].expand(batch_size, -1)
            predicted_noise = self.noise_predictor(th.cat([x, embedding, condition], dim=-1))
            x = (x - self._noise_coefs[index] * predicted_noise) / self._alpha_sqrts[index]
            if index > 0:
                x = x + self._posterior_stds[index] * draw(self.n_diffusion_steps - index)
        return x

    @th.no_grad()
    def predict_subgoal(
        self, state: th.Tensor, goal: th.Tensor, n_samples: int = 32, generator: th.Generator | None = None
    ) -> th.Tensor:
        """
        Acting rule of the paper: the mean of ``n_samples`` subgoals, clipped to the goal bounds of the data.
        With a ``generator`` (deterministic acting), the noise of the ``n_samples`` chains is drawn once and shared by
        every row, so a row's subgoal depends on that row alone, not on the rest of the batch or the number of envs.

        :param state: (B, state_dim)
        :param goal: (B, goal_dim)
        :param n_samples: Number of samples averaged per row
        :param generator: Optional torch generator for reproducible noise
        :return: (B, goal_dim) subgoals in goal coordinates
        """
        condition = self.condition(state, goal).repeat_interleave(n_samples, dim=0)
        noise = None
        if generator is not None:
            shared = th.randn((self.n_diffusion_steps, n_samples, self.goal_dim), generator=generator, device=state.device)
            noise = shared.repeat(1, state.shape[0], 1)  # row b, sample j reads shared[:, j], as condition is laid out
        samples = self.sample_normalized(condition, noise=noise)
        mean = samples.view(state.shape[0], n_samples, self.goal_dim).mean(dim=1)
        return self.goal_normalizer.clip(self.goal_normalizer.unnormalize(mean))
