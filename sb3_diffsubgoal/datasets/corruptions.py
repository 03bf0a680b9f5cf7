"""Dataset corruptions of the paper's robustness study: fewer, fragmented, noisy or unsuccessful trajectories."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sb3_diffsubgoal.datasets.format import ObservationDataset

CORRUPTIONS = ("mini", "incomplete", "noisy", "unsuccess")


def _rebuild(dataset: ObservationDataset, episodes: list[dict[str, np.ndarray]], kind: str, **details) -> ObservationDataset:
    metadata = {**dataset.metadata, "corruption": {"kind": kind, **details}}
    return ObservationDataset.from_episodes(episodes, metadata=metadata)


def keep_fraction(dataset: ObservationDataset, fraction: float, rng: np.random.Generator) -> ObservationDataset:
    """``mini``: keep a random ``fraction`` of the trajectories (at least one)."""
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"mini: fraction must be in (0, 1], got {fraction}")
    n_keep = max(1, round(fraction * dataset.n_episodes))
    kept = np.sort(rng.choice(dataset.n_episodes, size=n_keep, replace=False))
    return _rebuild(dataset, [dataset.episode(int(i)) for i in kept], "mini", fraction=fraction)


def split_into_fragments(dataset: ObservationDataset, fragment_length: int) -> ObservationDataset:
    """``incomplete``: cut every trajectory into consecutive fragments of ``fragment_length`` transitions."""
    if fragment_length < 1:
        raise ValueError(f"incomplete: fragment_length must be >= 1, got {fragment_length}")
    fragments = []
    for episode in dataset.iter_episodes():
        n_states = len(episode["observation"])
        for start in range(0, n_states - 1, fragment_length):
            stop = min(start + fragment_length + 1, n_states)
            fragment = {key: value[start:stop] for key, value in episode.items() if key != "actions"}
            if "actions" in episode:
                fragment["actions"] = episode["actions"][start : stop - 1]
            fragments.append(fragment)
    return _rebuild(dataset, fragments, "incomplete", fragment_length=fragment_length)


def add_observation_noise(
    dataset: ObservationDataset, noise_scale: float, rng: np.random.Generator, noisy_goals: bool = True
) -> ObservationDataset:
    """``noisy``: add N(0, noise_scale^2) to every observation (and achieved goal, unless ``noisy_goals`` is False)."""
    if noise_scale < 0:
        raise ValueError(f"noisy: noise_scale must be >= 0, got {noise_scale}")
    keys = ("observation", "achieved_goal") if noisy_goals else ("observation",)
    episodes = []
    for episode in dataset.iter_episodes():
        noisy = dict(episode)
        for key in keys:
            noisy[key] = episode[key] + noise_scale * rng.standard_normal(episode[key].shape)
        episodes.append(noisy)
    return _rebuild(dataset, episodes, "noisy", noise_scale=noise_scale, noisy_goals=noisy_goals)


def drop_through_region(dataset: ObservationDataset, center: Sequence[float], radius: float) -> ObservationDataset:
    """``unsuccess``: drop every trajectory whose achieved goals come within ``radius`` of ``center``."""
    center_array = np.asarray(center, dtype=np.float32)
    if center_array.shape != (dataset.goal_dim,):
        raise ValueError(f"unsuccess: center must have the goal dim {dataset.goal_dim}, got shape {center_array.shape}")
    if radius <= 0:
        raise ValueError(f"unsuccess: radius must be > 0, got {radius}")
    kept = [
        episode
        for episode in dataset.iter_episodes()
        if np.linalg.norm(episode["achieved_goal"] - center_array, axis=-1).min() > radius
    ]
    if not kept:
        raise ValueError(f"unsuccess: every trajectory passes within {radius} of {center_array.tolist()}; nothing is left")
    return _rebuild(dataset, kept, "unsuccess", center=center_array.tolist(), radius=radius)


def corrupt(
    dataset: ObservationDataset,
    kind: str,
    *,
    fraction: float = 0.1,
    fragment_length: int = 50,
    noise_scale: float = 0.1,
    noisy_goals: bool = True,
    center: Sequence[float] | None = None,
    radius: float = 0.5,
    seed: int = 0,
) -> ObservationDataset:
    """
    A corrupted copy of ``dataset`` (the original is unchanged); the corruption is recorded in the metadata.

    :param dataset: The clean dataset
    :param kind: "mini" (keep ``fraction`` of the trajectories), "incomplete" (fragments of ``fragment_length``
        transitions), "noisy" (Gaussian observation noise of std ``noise_scale``) or "unsuccess" (drop trajectories
        that pass within ``radius`` of ``center`` in goal space, e.g. the evaluation goal)
    :param fraction: For "mini"
    :param fragment_length: For "incomplete"
    :param noise_scale: For "noisy"
    :param noisy_goals: For "noisy": also perturb the achieved goals
    :param center: For "unsuccess" (required)
    :param radius: For "unsuccess"
    :param seed: Seed of the random choices ("mini", "noisy")
    :return: The corrupted dataset
    """
    rng = np.random.default_rng(seed)
    if kind == "mini":
        return keep_fraction(dataset, fraction, rng)
    if kind == "incomplete":
        return split_into_fragments(dataset, fragment_length)
    if kind == "noisy":
        return add_observation_noise(dataset, noise_scale, rng, noisy_goals)
    if kind == "unsuccess":
        if center is None:
            raise ValueError("unsuccess: pass center=, the goal-space point whose trajectories are dropped")
        return drop_through_region(dataset, center, radius)
    raise ValueError(f"Unknown corruption {kind!r}: expected one of {CORRUPTIONS}")
