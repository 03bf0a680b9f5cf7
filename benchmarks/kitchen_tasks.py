"""
What does a trained kitchen agent do to the four tasks' objects? ``FrankaKitchenGoal-v1`` counts an episode a success
only when the microwave, kettle, light switch and slide cabinet are all at their targets, so a success rate of 0 does
not say whether the arm touches anything. The model (a ``benchmarks/train.py`` cell's checkpoint) runs the episodes
of that cell's evaluations (one reset with ``10_000 + seed``, then unseeded resets) deterministically; per episode and
task: whether the task was done at the end and at any step, how far its object's joints moved from the reset, and
how far the arm's joints travelled. With ``--dataset`` the same counts for the cell's prior data, episode by episode,
say what the data show of each task.

    python benchmarks/kitchen_tasks.py --model <results>/checkpoints/FrankaKitchenGoal-v1_diffsubgoal_seed0/model.zip \
        --env FrankaKitchenGoal-v1 --seed 0 --dataset <results>/datasets/FrankaKitchenGoal-v1_100000_seed1000.npz \
        --output <results>/kitchen_tasks_FrankaKitchenGoal-v1_diffsubgoal_seed0.json
"""

from __future__ import annotations

import argparse

import numpy as np
from model_episodes import add_model_arguments, load_cell_model, replay_and_write
from train import evaluation_env

from sb3_diffsubgoal.common.evaluation import record_episode
from sb3_diffsubgoal.datasets import load_dataset
from sb3_diffsubgoal.envs.kitchen import KITCHEN_GOAL_ID, goal_slices

MOVED = 0.05  # a task object whose joints moved by more than this (L2, radians or metres) from the reset was touched
ARM_JOINTS = slice(0, 7)  # the observation's first 7 entries: the arm's joint angles (then 2 finger joints)


def episode_record(kitchen, achieved: np.ndarray, arm: np.ndarray, desired: np.ndarray) -> dict:
    """
    One episode from its achieved goals (T + 1, G) and arm joint angles (T + 1, 7): the tasks done at the end, how far
    the arm's joints travelled from the first state, and per task: done at the end, done at any step, and the largest
    distance of its object's joints from where they were at the first state.
    """
    done = kitchen.tasks_done(achieved, desired[None])
    tasks = {
        task: {
            "done_at_end": bool(done[-1, index]),
            "done_at_any_step": bool(done[:, index].any()),
            "largest_move": float(np.linalg.norm(achieved[:, part] - achieved[0, part], axis=1).max()),
        }
        for index, (task, part) in enumerate(zip(kitchen.tasks, goal_slices(kitchen.tasks), strict=True))
    }
    return {
        "tasks_done_at_end": int(done[-1].sum()),
        "largest_arm_joint_travel": float(np.linalg.norm(arm - arm[0], axis=1).max()),
        "tasks": tasks,
    }


def run_episode(model, env) -> dict:
    """One deterministic episode from the env's next (unseeded) reset: what happened to each task's object."""
    episode = record_episode(model, env)
    achieved = np.array([observation["achieved_goal"] for observation in episode["observations"]])
    arm = np.array([observation["observation"][ARM_JOINTS] for observation in episode["observations"]])
    return episode_record(env.unwrapped, achieved, arm, episode["observations"][0]["desired_goal"])


def summarise(episodes: list[dict]) -> dict:
    """Per task: the share of episodes that did it at the end, at any step, and that moved its object."""

    def share(task: str, test) -> float:
        return float(np.mean([test(episode["tasks"][task]) for episode in episodes]))

    return {
        "mean_tasks_done_at_end": float(np.mean([episode["tasks_done_at_end"] for episode in episodes])),
        "median_largest_arm_joint_travel": float(np.median([episode["largest_arm_joint_travel"] for episode in episodes])),
        "per_task": {
            task: {
                "episodes_done_at_end": share(task, lambda record: record["done_at_end"]),
                "episodes_done_at_any_step": share(task, lambda record: record["done_at_any_step"]),
                "episodes_object_moved": share(task, lambda record: record["largest_move"] > MOVED),
            }
            for task in episodes[0]["tasks"]
        },
    }


def dataset_tasks(path: str, env) -> dict:
    """:func:`summarise` over the prior data's episodes (their achieved goals, the env's fixed task targets)."""
    dataset = load_dataset(path, env=env)
    starts = np.cumsum(dataset.episode_lengths)[:-1]
    episodes = [
        episode_record(env.unwrapped, achieved, observations[:, ARM_JOINTS], env.unwrapped.goal)
        for achieved, observations in zip(
            np.split(dataset.achieved_goal, starts), np.split(dataset.observation, starts), strict=True
        )
    ]
    return {"episodes": len(episodes), **summarise(episodes)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_model_arguments(parser, env_help=KITCHEN_GOAL_ID)
    parser.add_argument("--dataset", default=None, help="the cell's prior data (.npz): the same counts for its episodes")
    parser.set_defaults(goal_cell=None, action_scale=1.0, gripper_in_goal=False)  # train.py's evaluation env options
    args = parser.parse_args()
    if args.env != KITCHEN_GOAL_ID:
        parser.error(f"--env must be {KITCHEN_GOAL_ID}, got {args.env}")
    env = evaluation_env(args)
    data = dataset_tasks(args.dataset, env) if args.dataset else None
    replay_and_write(args, load_cell_model(args, env), env, run_episode, summarise, model_algo=args.algo, dataset=data)


if __name__ == "__main__":
    main()
