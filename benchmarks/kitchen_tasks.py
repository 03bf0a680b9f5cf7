"""
What does a trained kitchen agent do to the four tasks' objects? ``FrankaKitchenGoal-v1`` counts an episode a success
only when the microwave, kettle, light switch and slide cabinet are all at their targets, so a success rate of 0 does
not say whether the arm touches anything. The model (a ``benchmarks/train.py`` cell's checkpoint) runs the episodes
of that cell's evaluations (one reset with ``10_000 + seed``, then unseeded resets) deterministically; per episode and
task: whether the task was done at the end and at any step, how far its object's joints moved from the reset, and
how far the arm's joints travelled. For a DiffSubgoal model also what its subgoals asked: the share of steps whose
pursued subgoal the current state already meets (the env's test: every task's elements within 0.3), the share whose
subgoal is the env's goal, and per task the share whose subgoal puts that task's object elsewhere than it is (farther
than 0.3). With ``--dataset`` the same counts for the cell's prior data, episode by episode, say what the data show of
each task, and for a DiffSubgoal model the same subgoal shares for the states k steps ahead in the data (the targets
its high level was trained on) and what its V says of the data (by tasks done, and the high level's advantage). A
DiffSubgoal checkpoint saved within its offline phase is refused: it pursues the env's goal until the phase ends.

    python benchmarks/kitchen_tasks.py --model <results>/checkpoints/FrankaKitchenGoal-v1_diffsubgoal_seed0/model.zip \
        --env FrankaKitchenGoal-v1 --seed 0 --dataset <results>/datasets/FrankaKitchenGoal-v1_100000_seed1000.npz \
        --output <results>/kitchen_tasks_FrankaKitchenGoal-v1_diffsubgoal_seed0.json
"""

from __future__ import annotations

import argparse

import numpy as np
from model_episodes import add_model_arguments, load_cell_model, replay_and_write
from train import dataset_position_in_goal, evaluation_env

from sb3_diffsubgoal.common.evaluation import record_episode
from sb3_diffsubgoal.datasets import ObservationDataset, load_dataset
from sb3_diffsubgoal.envs.gripper_goal import PositionInGoal
from sb3_diffsubgoal.envs.kitchen import KITCHEN_GOAL_ID, TASK_THRESHOLD, goal_slices

MOVED = 0.05  # a task object whose joints moved by more than this (L2, radians or metres) from the reset was touched
ARM_JOINTS = slice(0, 7)  # the observation's first 7 entries: the arm's joint angles (then 2 finger joints)


def objects(kitchen, goals: np.ndarray) -> np.ndarray:
    """The task objects' part of goals ``(..., G)``: all of the env's, the end of ``EndEffectorInGoal``'s."""
    return goals[..., goals.shape[-1] - kitchen.goal.shape[0] :]


def desired_goal(env) -> np.ndarray:
    """The env's desired goal (fixed in the kitchen; with ``EndEffectorInGoal``, the arm's home position first)."""
    goal = env.unwrapped.goal
    return np.concatenate([env.position_target(goal), goal]) if isinstance(env, PositionInGoal) else goal


def episode_record(kitchen, achieved: np.ndarray, arm: np.ndarray, desired: np.ndarray) -> dict:
    """
    One episode from its achieved goals (T + 1, G) and arm joint angles (T + 1, 7): the tasks done at the end, how far
    the arm's joints travelled from the first state, and per task: done at the end, done at any step, and the largest
    distance of its object's joints from where they were at the first state.
    """
    achieved, desired = objects(kitchen, achieved), objects(kitchen, desired)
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


def subgoal_record(
    kitchen, achieved: np.ndarray, subgoals: np.ndarray, desired: np.ndarray, goal_threshold: float | None = None
) -> dict:
    """
    What the subgoals (T, G) pursued from the achieved goals (T, G) asked: the share of steps whose subgoal the state
    already meets (the env's test, every task), the share whose subgoal is the desired goal (G,) itself (the same test),
    and per task the share whose subgoal moves that task's object (its elements farther than the task threshold from
    where they are). With the model's own goal-reached radius (DiffSubgoal's ``goal_threshold``, an L2 distance over
    the whole goal), also the share met already by that test (``share_met_by_goal_threshold``), the one its low level
    is rewarded by.
    """
    if goal_threshold is not None:  # the model's test reads the whole goal (an end effector's position too)
        by_radius = float(np.mean(np.linalg.norm(subgoals - achieved, axis=-1) <= goal_threshold))
    achieved, subgoals, desired = objects(kitchen, achieved), objects(kitchen, subgoals), objects(kitchen, desired)
    met = kitchen.tasks_done(achieved, subgoals).all(-1)
    at_goal = kitchen.tasks_done(subgoals, desired[None]).all(-1)
    asks = {
        task: float(np.mean(np.linalg.norm(subgoals[:, part] - achieved[:, part], axis=-1) >= TASK_THRESHOLD))
        for task, part in zip(kitchen.tasks, goal_slices(kitchen.tasks), strict=True)
    }
    record = {"share_met_already": float(met.mean()), "share_at_goal": float(at_goal.mean()), "share_asks_to_move": asks}
    if goal_threshold is not None:
        record["share_met_by_goal_threshold"] = by_radius
    return record


def run_episode(model, env) -> dict:
    """
    One deterministic episode from the env's next (unseeded) reset: what happened to each task's object, and what the
    subgoals asked when the model pursues subgoals (its ``predict`` state holds them).
    """
    episode = record_episode(model, env)
    achieved = np.array([observation["achieved_goal"] for observation in episode["observations"]])
    arm = np.array([observation["observation"][ARM_JOINTS] for observation in episode["observations"]])
    desired = episode["observations"][0]["desired_goal"]
    record = episode_record(env.unwrapped, achieved, arm, desired)
    if episode["states"] and episode["states"][0] is not None:
        subgoals = np.array([state[0][0] for state in episode["states"]])
        record["subgoals"] = subgoal_record(
            env.unwrapped, achieved[:-1], subgoals, desired, getattr(model, "goal_threshold", None)
        )
    return record


def summarise_subgoals(records: list[dict]) -> dict:
    """The mean over episodes of :func:`subgoal_record`'s shares."""
    shares = [share for share in ("share_met_already", "share_at_goal", "share_met_by_goal_threshold") if share in records[0]]
    return {
        **{share: float(np.mean([record[share] for record in records])) for share in shares},
        "share_asks_to_move": {
            task: float(np.mean([record["share_asks_to_move"][task] for record in records]))
            for task in records[0]["share_asks_to_move"]
        },
    }


def summarise(episodes: list[dict]) -> dict:
    """
    Per task: the share of episodes that did it at the end, at any step, and that moved its object; with subgoals, the
    mean of their shares (``subgoals``; None without).
    """

    def share(task: str, test) -> float:
        return float(np.mean([test(episode["tasks"][task]) for episode in episodes]))

    with_subgoals = [episode["subgoals"] for episode in episodes if "subgoals" in episode]
    return {
        "subgoals": summarise_subgoals(with_subgoals) if with_subgoals else None,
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


def indices_ahead(episode_lengths: np.ndarray, steps: int) -> np.ndarray:
    """For each state of episodes laid end to end, the index of its episode's state ``steps`` ahead (or its last)."""
    ends = np.repeat(np.cumsum(episode_lengths), episode_lengths) - 1
    return np.minimum(np.arange(int(np.sum(episode_lengths))) + steps, ends)


def dataset_tasks(dataset: ObservationDataset, env, subgoal_steps: int | None, goal_threshold: float | None) -> dict:
    """
    :func:`summarise` over the prior data's episodes (their achieved goals, the env's fixed task targets); with
    ``subgoal_steps`` k, each state's subgoal is the episode's state k steps ahead (the last state near the end), as
    the high level's targets are drawn, tested also with ``goal_threshold`` (see :func:`subgoal_record`).
    """
    starts = np.cumsum(dataset.episode_lengths)[:-1]
    ahead = None if subgoal_steps is None else dataset.achieved_goal[indices_ahead(dataset.episode_lengths, subgoal_steps)]
    targets = np.split(ahead, starts) if ahead is not None else [None] * len(dataset.episode_lengths)
    desired, episodes = desired_goal(env), []
    for achieved, observations, episode_targets in zip(
        np.split(dataset.achieved_goal, starts), np.split(dataset.observation, starts), targets, strict=True
    ):
        record = episode_record(env.unwrapped, achieved, observations[:, ARM_JOINTS], desired)
        if episode_targets is not None:
            record["subgoals"] = subgoal_record(env.unwrapped, achieved, episode_targets, desired, goal_threshold)
        episodes.append(record)
    return {"episodes": len(episodes), **summarise(episodes)}


def data_values(model, dataset: ObservationDataset, env, chunk: int = 20_000) -> dict:
    """
    What a DiffSubgoal model's V says of its prior data, towards the env's goal g: the mean V(s, g) over the states
    with each number of tasks done, and the mean advantage V(s_{t+k}, g) - V(s_t, g) of the high level's weighting
    (section 3) over the pairs whose tasks done fall, stay or rise from s_t to the state k steps ahead.
    """
    kitchen = env.unwrapped
    goals = np.repeat(desired_goal(env)[None], len(dataset.observation), axis=0)
    observations = {"observation": dataset.observation, "achieved_goal": dataset.achieved_goal, "desired_goal": goals}
    values = np.concatenate(
        [
            model.predict_value({key: array[start : start + chunk] for key, array in observations.items()})
            for start in range(0, len(dataset.observation), chunk)
        ]
    )
    done = kitchen.tasks_done(objects(kitchen, dataset.achieved_goal), kitchen.goal[None]).sum(-1)
    ahead = indices_ahead(dataset.episode_lengths, model.subgoal_steps)
    change, advantage = np.sign(done[ahead] - done), values[ahead] - values
    signs = {"fall": -1, "stay": 0, "rise": 1}
    return {
        "value_by_tasks_done": {
            str(count): {"states": int((done == count).sum()), "mean": float(values[done == count].mean())}
            for count in np.unique(done)
        },
        "advantage_by_change": {
            name: {"pairs": int((change == sign).sum()), "mean": float(advantage[change == sign].mean())}
            for name, sign in signs.items()
            if (change == sign).any()
        },
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_model_arguments(parser, env_help=KITCHEN_GOAL_ID)
    parser.add_argument("--dataset", default=None, help="the cell's prior data (.npz): the same counts for its episodes")
    parser.add_argument("--gripper-in-goal", action="store_true", help="the model was trained on EndEffectorInGoal's goals")
    parser.set_defaults(goal_cell=None, action_scale=1.0)  # train.py's evaluation env options
    args = parser.parse_args()
    if args.env != KITCHEN_GOAL_ID:
        parser.error(f"--env must be {KITCHEN_GOAL_ID}, got {args.env}")
    env = evaluation_env(args)
    model = load_cell_model(args, env)
    done, planned = getattr(model, "pretrain_progress", (0, 0))
    if 0 < done < planned:  # its predict passes the env's goal on as the subgoal until the phase is complete
        parser.error(
            f"--model {args.model}: its offline phase stopped at {done} of {planned} updates, so it proposes no "
            "subgoals yet; give a checkpoint saved after its pretraining"
        )
    subgoal_steps = getattr(model, "subgoal_steps", None)  # DiffSubgoal's k
    goal_threshold = getattr(model, "goal_threshold", None)  # and its goal-reached radius (None: the env's test)
    dataset = load_dataset(args.dataset, env=env.unwrapped) if args.dataset else None
    if dataset is not None and args.gripper_in_goal:  # the data's goals as the model's
        dataset = dataset_position_in_goal(dataset, env)
    data = dataset_tasks(dataset, env, subgoal_steps, goal_threshold) if dataset is not None else None
    if data is not None and subgoal_steps is not None:
        data["values"] = data_values(model, dataset, env)
    replay_and_write(
        args, model, env, run_episode, summarise,
        model_algo=args.algo, subgoal_steps=subgoal_steps, goal_threshold=goal_threshold, dataset=data,
    )  # fmt: skip


if __name__ == "__main__":
    main()
