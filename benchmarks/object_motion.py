"""
Does a trained Fetch manipulation agent move the object at all? FetchPickAndPlace counts an episode a success when
the object ends within 5 cm of the goal, and a few goals are that close to the object's start, so a policy that
never touches the object still scores a few per cent. The model (a ``benchmarks/train.py`` cell's checkpoint, or an
rl-zoo3 run's model with its ``vecnormalize.pkl``) runs the episodes of that cell's evaluations (one reset with
``10_000 + seed``, then unseeded resets) deterministically; per episode: success, whether the goal was met at the
reset already, how close the gripper came to the object, and how far the object was pushed and lifted.

    python benchmarks/object_motion.py --model <results>/checkpoints/FetchPickAndPlace-v4_diffsubgoal_seed0/model.zip \
        --env FetchPickAndPlace-v4 --seed 0 --output <results>/object_motion_FetchPickAndPlace-v4_diffsubgoal_seed0.json
"""

from __future__ import annotations

import argparse

import numpy as np
from model_episodes import add_model_arguments, load_cell_model, replay_and_write, saved_transitions
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
from train import evaluation_env

from sb3_diffsubgoal.common.evaluation import record_episode
from sb3_diffsubgoal.common.utils import reported_success

# Fetch's observation: gripper position (0:3), object position (3:6), ...; its success radius
GRIPPER, OBJECT = slice(0, 3), slice(3, 6)
OBJECT_GOAL = slice(-3, None)  # the object's part of a goal: all of the env's, the end of GripperInGoal's
SUCCESS_RADIUS = 0.05
MOVED = 0.02  # metres: an object pushed or lifted by more than this was touched
DISTANCE_BANDS = ((0.0, 0.05), (0.05, 0.1), (0.1, 0.2), (0.2, float("inf")))  # gripper to object, metres


class NormalizedInputs:
    """A model trained under ``VecNormalize``, predicting from raw observations with its saved statistics."""

    def __init__(self, model, statistics: VecNormalize) -> None:
        self.model, self.statistics = model, statistics
        self.num_timesteps = model.num_timesteps

    def predict(self, observation, **kwargs):
        return self.model.predict(self.statistics.normalize_obs(observation), **kwargs)


def run_episode(model, env) -> dict:
    """One deterministic episode from the env's next (unseeded) reset: its success and what happened to the object."""
    episode = record_episode(model, env)
    observations = np.array([observation["observation"] for observation in episode["observations"]])
    goal = episode["observations"][0]["desired_goal"][OBJECT_GOAL]
    start = observations[0, OBJECT]
    shift = np.linalg.norm(observations[:, OBJECT] - start, axis=1)
    return {
        "success": reported_success(episode["info"]),
        "met_at_reset": bool(np.linalg.norm(start - goal) < SUCCESS_RADIUS),
        "closest_gripper_to_object": float(np.min(np.linalg.norm(observations[:, GRIPPER] - observations[:, OBJECT], axis=1))),
        "largest_object_shift": float(shift.max()),
        "highest_object_lift": float(np.max(observations[:, OBJECT][:, 2] - start[2])),
        "goal_in_the_air": bool(goal[2] - start[2] > SUCCESS_RADIUS),
        **subgoals_asked(episode),
    }


def subgoals_asked(episode: dict) -> dict:
    """
    How far from the achieved goal the subgoal pursued at each step of a DiffSubgoal episode (whose ``predict``
    state is ``(subgoals, steps since proposal)``) asked it to go: the median, and the share of steps whose subgoal
    was met already (within the success radius: nothing asked of the low level). With ``GripperInGoal``'s goals
    (``[gripper, object]``) also the share of steps whose subgoal put the gripper nearer the object than it was.
    None for models without subgoals.
    """
    if any(state is None for state in episode["states"]):
        return {
            "median_subgoal_distance": None,
            "share_of_steps_subgoal_met": None,
            "share_of_steps_subgoal_gripper_nearer": None,
        }
    achieved = np.array([observation["achieved_goal"] for observation in episode["observations"][:-1]])
    subgoals = np.array([state[0][0] for state in episode["states"]])
    distances = np.linalg.norm(subgoals - achieved, axis=1)
    nearer = None
    if subgoals.shape[1] == 6:  # GripperInGoal: [gripper, object]
        observations = np.array([observation["observation"] for observation in episode["observations"][:-1]])
        gripper_to_object = np.linalg.norm(observations[:, GRIPPER] - observations[:, OBJECT], axis=1)
        nearer = float(np.mean(np.linalg.norm(subgoals[:, GRIPPER] - observations[:, OBJECT], axis=1) < gripper_to_object))
    return {
        "median_subgoal_distance": float(np.median(distances)),
        "share_of_steps_subgoal_met": float(np.mean(distances < SUCCESS_RADIUS)),
        "share_of_steps_subgoal_gripper_nearer": nearer,
    }


def summarise(episodes: list[dict]) -> dict:
    def share(key: str, threshold: float | None = None) -> float:
        values = [episode[key] > threshold if threshold is not None else episode[key] for episode in episodes]
        return float(np.mean(values))

    return {
        "success_rate": share("success"),
        "met_at_reset": share("met_at_reset"),
        "episodes_object_moved": share("largest_object_shift", MOVED),
        "episodes_object_lifted": share("highest_object_lift", MOVED),
        "median_closest_gripper_to_object": float(np.median([episode["closest_gripper_to_object"] for episode in episodes])),
        "goal_in_the_air": share("goal_in_the_air"),
        **{
            key: None if episodes[0][key] is None else float(aggregate([episode[key] for episode in episodes]))
            for key, aggregate in (
                ("share_of_steps_subgoal_met", np.mean),
                ("median_subgoal_distance", np.median),
                ("share_of_steps_subgoal_gripper_nearer", np.mean),
            )
        },
    }


def guidance_and_approach(path: str) -> dict:
    """
    What DiffSubgoal's guidance reward r_i = 2 sigma(V(s', g_sub) - V(s, g_sub)) - 1 (as stored with each online
    transition of a saved replay buffer, whose ``desired_goal`` is the subgoal pursued) paid for moving the gripper
    towards the object: the share of the transitions whose subgoal was met already, r_i's mean on those and the
    others, on steps that brought the gripper more than 5 mm nearer the object and on steps that took it more than
    5 mm away, and by the gripper's distance from the object, the correlation of r_i with the distance it closed.
    """
    buffer, rows = saved_transitions(path)
    before, after = rows(buffer.observations["observation"]), rows(buffer.next_observations["observation"])
    subgoals, achieved = rows(buffer.observations["desired_goal"]), rows(buffer.observations["achieved_goal"])
    subgoal_met = np.linalg.norm(subgoals - achieved, axis=1) < SUCCESS_RADIUS
    reward = rows(buffer.intrinsic_rewards)
    distance = np.linalg.norm(before[:, GRIPPER] - before[:, OBJECT], axis=1)
    closed = distance - np.linalg.norm(after[:, GRIPPER] - after[:, OBJECT], axis=1)
    stored = np.isfinite(reward)

    def mean(mask: np.ndarray) -> float | None:
        return float(reward[mask & stored].mean()) if (mask & stored).any() else None

    bands = {}
    for low, high in DISTANCE_BANDS:
        band = stored & (distance >= low) & (distance < high)
        correlation = np.corrcoef(reward[band], closed[band])[0, 1] if band.sum() > 2 else np.nan
        bands[f"{100 * low:g}-{100 * high:g} cm" if np.isfinite(high) else f">= {100 * low:g} cm"] = {
            "transitions": int(band.sum()),
            "correlation": None if not np.isfinite(correlation) else float(correlation),
        }
    return {
        "online_transitions": len(reward),
        "share_subgoal_met": float(subgoal_met.mean()),
        "mean_reward": {"subgoal_met": mean(subgoal_met), "subgoal_not_met": mean(~subgoal_met)},
        "mean_reward_when_not_met": {
            "approaching": mean(~subgoal_met & (closed > 0.005)),
            "moving_away": mean(~subgoal_met & (closed < -0.005)),
        },
        "correlation_with_distance_closed": bands,
    }


def load_model(args: argparse.Namespace, env):
    model = load_cell_model(args, env)
    if args.vecnormalize is None:
        return model
    statistics = VecNormalize.load(args.vecnormalize, DummyVecEnv([lambda: env]))
    statistics.training = False
    return NormalizedInputs(model, statistics)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_model_arguments(parser, env_help="a Fetch env id with an object")
    parser.add_argument("--name", default=None, help="the result's name for the model (default: --algo)")
    parser.add_argument("--vecnormalize", default=None, help="the VecNormalize statistics the model trained under")
    parser.add_argument("--replay-buffer", default=None, help="DiffSubgoal's saved replay buffer: its guidance rewards")
    parser.add_argument("--gripper-in-goal", action="store_true", help="the model was trained on GripperInGoal's goals")
    parser.set_defaults(goal_cell=None, action_scale=1.0)  # train.py's evaluation env without maze options
    args = parser.parse_args()
    if not args.env.startswith(("FetchPickAndPlace", "FetchPush", "FetchSlide")):
        parser.error(f"--env must be a Fetch env with an object, got {args.env}")
    env = evaluation_env(args)
    guidance = guidance_and_approach(args.replay_buffer) if args.replay_buffer else None
    replay_and_write(
        args, load_model(args, env), env, run_episode, summarise, model_algo=args.name or args.algo, training_steps=guidance
    )


if __name__ == "__main__":
    main()
