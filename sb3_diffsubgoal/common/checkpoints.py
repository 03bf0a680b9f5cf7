"""
Checkpoints to resume a run after a crash: :class:`ResumableCheckpointCallback` (SB3's ``CheckpointCallback`` saving
between rollouts, so that nothing before a checkpoint is lost), :func:`latest_checkpoint` (the newest complete one) and
:func:`latest_pretrain_checkpoint` (the newest of DiffSubgoal's offline phase).

SB3's ``CheckpointCallback`` saves from ``on_step``, which off-policy algorithms call after ``env.step`` but before the
step's transition is stored: its checkpoint at step ``n`` holds ``num_timesteps == n`` but only ``n - n_envs``
transitions, so a resumed run misses one transition per env (and the gradient steps of that rollout).
:class:`ResumableCheckpointCallback` notes that a save is due in ``on_step`` and saves when the next rollout starts (or
training ends), after the transitions are stored and the model trained on them: model, buffer and step count agree.

The callback saves ``<prefix>_<steps>_steps.zip`` (the model), then ``<prefix>_replay_buffer_<steps>_steps.pkl`` and
``<prefix>_vecnormalize_<steps>_steps.pkl`` when asked to. DiffSubgoal's saves are atomic, so a file that exists is
complete; a checkpoint is complete when every file it needs exists (a run killed between the model and the replay
buffer leaves the model only, and that checkpoint is skipped).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass

from stable_baselines3.common.callbacks import CheckpointCallback


@dataclass(frozen=True)
class Checkpoint:
    """
    The files of one checkpoint.

    :param steps: ``num_timesteps`` when it was saved
    :param model: Path of the model zip
    :param replay_buffer: Path of the replay buffer pickle, or None when absent
    :param vecnormalize: Path of the ``VecNormalize`` statistics, or None when absent
    """

    steps: int
    model: str
    replay_buffer: str | None
    vecnormalize: str | None


def list_checkpoints(folder: str | os.PathLike, name_prefix: str = "rl_model") -> list[Checkpoint]:
    """
    The model checkpoints in a folder, oldest first.

    :param folder: The callback's ``save_path``
    :param name_prefix: The callback's ``name_prefix`` (rl-zoo3 and SB3 use ``"rl_model"``)
    :return: One entry per ``<prefix>_<steps>_steps.zip``, with the sibling files that exist
    """
    pattern = re.compile(rf"^{re.escape(name_prefix)}_(\d+)_steps\.zip$")
    try:
        names = set(os.listdir(folder))
    except FileNotFoundError:
        return []
    checkpoints = []
    for name in names:
        match = pattern.match(name)
        if match is None:
            continue
        steps = int(match[1])
        siblings = {kind: f"{name_prefix}_{kind}_{steps}_steps.pkl" for kind in ("replay_buffer", "vecnormalize")}
        found = {kind: os.path.join(folder, sibling) if sibling in names else None for kind, sibling in siblings.items()}
        checkpoints.append(Checkpoint(steps, os.path.join(folder, name), found["replay_buffer"], found["vecnormalize"]))
    return sorted(checkpoints, key=lambda checkpoint: checkpoint.steps)


def latest_checkpoint(
    folder: str | os.PathLike, name_prefix: str = "rl_model", replay_buffer: bool = True, vecnormalize: bool = False
) -> Checkpoint | None:
    """
    The newest complete checkpoint in a folder.

    :param folder: The callback's ``save_path``
    :param name_prefix: The callback's ``name_prefix``
    :param replay_buffer: Require the replay buffer (``CheckpointCallback(save_replay_buffer=True)``)
    :param vecnormalize: Require the ``VecNormalize`` statistics (``save_vecnormalize=True``)
    :return: The checkpoint with the most steps having every required file, or None
    """
    for checkpoint in reversed(list_checkpoints(folder, name_prefix)):
        if (checkpoint.replay_buffer or not replay_buffer) and (checkpoint.vecnormalize or not vecnormalize):
            return checkpoint
    return None


def pretrain_checkpoint_name(name_prefix: str, updates: int) -> str:
    """The file name of DiffSubgoal's offline-phase checkpoint after ``updates`` offline updates."""
    return f"{name_prefix}_pretrain_{updates}_updates.zip"


def latest_pretrain_checkpoint(folder: str | os.PathLike, name_prefix: str = "rl_model") -> str | None:
    """
    The checkpoint of the most offline updates that DiffSubgoal saved for a ``CheckpointCallback`` in its offline
    phase (``<prefix>_pretrain_<updates>_updates.zip``), for a run killed before its first online checkpoint.

    :param folder: The callback's ``save_path``
    :param name_prefix: The callback's ``name_prefix``
    :return: Its path, or None when there is none
    """
    pattern = re.compile(rf"^{re.escape(name_prefix)}_pretrain_(\d+)_updates\.zip$")  # pretrain_checkpoint_name's
    try:
        matches = [(int(match[1]), name) for name in os.listdir(folder) if (match := pattern.match(name))]
    except FileNotFoundError:
        return None
    return os.path.join(folder, max(matches)[1]) if matches else None


class ResumableCheckpointCallback(CheckpointCallback):
    """
    SB3's ``CheckpointCallback`` (same arguments and file names) whose checkpoints are consistent: a save that falls due
    at step ``n`` is made when the next rollout starts (or when training ends), once the rollout's transitions are in the
    replay buffer and the model has trained on them. With ``train_freq=1`` the checkpoint is still named ``n``; with
    longer rollouts it is named after the step at which the rollout ended.
    """

    def _init_callback(self) -> None:
        super()._init_callback()
        self._save_due = False

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0:
            self._save_due = True
        return True

    def _on_rollout_start(self) -> None:
        self._save_if_due()

    def _on_training_end(self) -> None:
        self._save_if_due()

    def _save_if_due(self) -> None:
        """Save the model (and replay buffer, ``VecNormalize`` statistics when asked) if a save is due."""
        if not self._save_due:
            return
        self._save_due = False
        self.num_timesteps = self.model.num_timesteps
        model_path = self._checkpoint_path(extension="zip")
        self.model.save(model_path)
        if self.verbose >= 2:
            print(f"Saving model checkpoint to {model_path}")
        if self.save_replay_buffer and getattr(self.model, "replay_buffer", None) is not None:
            replay_buffer_path = self._checkpoint_path("replay_buffer_", extension="pkl")
            self.model.save_replay_buffer(replay_buffer_path)  # type: ignore[attr-defined]
            if self.verbose > 1:
                print(f"Saving model replay buffer checkpoint to {replay_buffer_path}")
        vec_normalize = self.model.get_vec_normalize_env()
        if self.save_vecnormalize and vec_normalize is not None:
            vec_normalize_path = self._checkpoint_path("vecnormalize_", extension="pkl")
            vec_normalize.save(vec_normalize_path)
            if self.verbose >= 2:
                print(f"Saving model VecNormalize to {vec_normalize_path}")
