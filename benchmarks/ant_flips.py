"""
How often a trained agent's ant flips in AntMaze, and what that costs its evaluation episodes. AntMaze never ends an
episode when the ant lands on its back or side, so a flipped ant lies there until the time limit. The model (any of
``benchmarks/train.py``'s SB3 algorithms, e.g. a cell's checkpoint) runs the episodes of that cell's evaluations (one
reset with ``10_000 + seed``, then unseeded resets) deterministically; per episode: success, whether and when the ant
flipped, the share of its steps spent flipped, the mean action magnitude, and how far the torso got from its start.
With ``--replay-buffer`` (the checkpoint's), also the share of the online training steps that ended with the ant
flipped.

    python benchmarks/ant_flips.py --model <results>/checkpoints/AntMaze_UMaze-v5_diffsubgoal_seed0/model.zip \
        --env AntMaze_UMaze-v5 --seed 0 --output <results>/ant_flips_AntMaze_UMaze-v5_diffsubgoal_seed0.json
"""

from __future__ import annotations

import argparse

import numpy as np
import torch as th
from model_episodes import add_model_arguments, load_cell_model, replay_and_write, saved_transitions
from train import evaluation_env

from sb3_diffsubgoal.common.evaluation import record_episode
from sb3_diffsubgoal.envs.ant_waypoint import is_flipped


def run_episode(model, env) -> dict:
    """One deterministic episode from the env's next (unseeded) reset: its success and the ant's flips."""
    episode = record_episode(model, env)
    observations = episode["observations"]
    flipped = np.array([bool(is_flipped(observation["observation"])) for observation in observations])  # T + 1
    after_each_step = flipped[1:]
    return {
        "success": bool(episode["info"]["is_success"]),
        "steps": len(after_each_step),
        **flip_events(flipped[:-1], after_each_step),  # before and after each step
        "first_flip": int(np.argmax(after_each_step)) + 1 if after_each_step.any() else None,
        "share_flipped": float(np.mean(after_each_step)),
        "flipped_at_end": bool(after_each_step[-1]),
        "mean_abs_action": float(np.mean([np.abs(action).mean() for action in episode["actions"]])),
        "metres_from_start": float(np.linalg.norm(observations[-1]["achieved_goal"] - observations[0]["achieved_goal"])),
    }


def flip_events(flipped_before: np.ndarray, flipped_after: np.ndarray) -> dict:
    """
    Flips (a step from an upright to a flipped ant) and the steps that started upright, the steps at which a flip
    could happen. Their ratio, the flip rate per upright step, compares training and evaluation steps fairly: a
    flipped evaluation ant lies flipped to the end, a flipped training ant only until ``TruncateWhenFlipped`` ends its
    episode, so the share of steps spent flipped says more about the episode's end than about the policy.
    """
    upright = ~flipped_before
    return {"flips": int(np.sum(upright & flipped_after)), "upright_steps": int(np.sum(upright))}


def flips_per_1000_upright_steps(events: list[dict]) -> float | None:
    """The flip rate of several :func:`flip_events` counts, per 1000 steps that started upright (None without any)."""
    upright = sum(event["upright_steps"] for event in events)
    return 1000.0 * sum(event["flips"] for event in events) / upright if upright else None


def summarise(episodes: list[dict]) -> dict:
    first_flips = [episode["first_flip"] for episode in episodes if episode["first_flip"] is not None]
    return {
        "success_rate": float(np.mean([episode["success"] for episode in episodes])),
        "episodes_with_a_flip": len(first_flips) / len(episodes),
        "episodes_flipped_at_end": float(np.mean([episode["flipped_at_end"] for episode in episodes])),
        "median_first_flip_step": float(np.median(first_flips)) if first_flips else None,
        "share_of_steps_flipped": float(np.mean([episode["share_flipped"] for episode in episodes])),
        "mean_abs_action": float(np.mean([episode["mean_abs_action"] for episode in episodes])),
        "median_metres_from_start": float(np.median([episode["metres_from_start"] for episode in episodes])),
        "flips_per_1000_upright_steps": flips_per_1000_upright_steps(episodes),
    }


def entropy_coefficient(model) -> float | None:
    """SAC's entropy coefficient (learned or fixed); None for algorithms without one."""
    if getattr(model, "log_ent_coef", None) is not None:
        return float(th.exp(model.log_ent_coef.detach()).item())
    fixed = getattr(model, "ent_coef_tensor", None)
    return None if fixed is None else float(fixed.item())


def training_steps_flipped(path: str) -> dict:
    """
    The online transitions of a saved (HER) replay buffer: how many, the share whose next state is flipped, and the
    flips per 1000 transitions that started upright (:func:`flip_events`).
    """
    buffer, rows = saved_transitions(path)

    def flipped(observations: np.ndarray) -> np.ndarray:
        return is_flipped(rows(observations))

    before, after = flipped(buffer.observations["observation"]), flipped(buffer.next_observations["observation"])
    rewards = getattr(buffer, "intrinsic_rewards", None)  # DiffSubgoal's stored guidance rewards
    return {
        "online_transitions": int(after.size),
        "share_flipped": float(after.mean()),
        "flips_per_1000_upright_steps": flips_per_1000_upright_steps([flip_events(before, after)]),
        "guidance_reward": None
        if rewards is None
        else guidance_reward_around_flips(before, after, rows(rewards), rows(buffer.ep_start)),
    }


def guidance_reward_around_flips(
    flipped_before: np.ndarray, flipped_after: np.ndarray, rewards: np.ndarray, episode_starts: np.ndarray
) -> dict:
    """
    What DiffSubgoal's guidance reward r_i = 2 sigma(V(s', g_sub) - V(s, g_sub)) - 1 (as stored with each transition,
    on the subgoal pursued) paid the low level around its flips: its mean over upright steps, over the flips
    themselves, over steps of a flipped ant, and over the ``lead`` steps before each flip within its episode
    (``episode_starts``: each row's episode's first row, a HER buffer's ``ep_start``). A flip that pays more than an
    upright step is one the guidance critic learns to seek. Rows without a stored reward (NaN) are left out.
    """
    lead = 10
    flips = np.flatnonzero(~flipped_before & flipped_after)
    rows = flips[:, None] - np.arange(1, lead + 1)[None, :]
    before_flips = rows[rows >= episode_starts[flips][:, None]]

    def mean(mask_or_rows: np.ndarray) -> float | None:
        values = rewards[mask_or_rows]
        values = values[np.isfinite(values)]
        return float(values.mean()) if values.size else None

    return {
        "upright_steps": mean(~flipped_before & ~flipped_after),
        "flips": mean(flips),
        f"{lead}_steps_before_a_flip": mean(before_flips),
        "flipped_steps": mean(flipped_before & flipped_after),
        "rows_with_a_reward": int(np.isfinite(rewards).sum()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_model_arguments(parser, env_help="an AntMaze env id")
    parser.add_argument("--action-scale", type=float, default=1.0, help="the cell's --action-scale (ScaleAction)")
    parser.add_argument("--replay-buffer", default=None, help="the model's saved replay buffer (its training steps)")
    parser.set_defaults(goal_cell=None, gripper_in_goal=False)  # the cells' random goals
    args = parser.parse_args()
    if not args.env.startswith("AntMaze"):
        parser.error(f"--env must be an AntMaze env (an ant that can flip), got {args.env}")
    env = evaluation_env(args)  # benchmarks/train.py's evaluation env
    model = load_cell_model(args, env)
    replay_and_write(
        args,
        model,
        env,
        run_episode,
        summarise,
        model_algo=args.algo,
        action_scale=args.action_scale,
        entropy_coefficient=entropy_coefficient(model),
        training_steps=training_steps_flipped(args.replay_buffer) if args.replay_buffer else None,
    )


if __name__ == "__main__":
    main()
