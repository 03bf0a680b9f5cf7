"""
The arm's end-effector position as part of ``FrankaKitchenGoal-v1``'s goal.

The kitchen's goal is the four tasks' object joints. A subgoal in that space cannot say where the arm should go while
every object is still: in 50k online steps DiffSubgoal's low level moved no object on three of four cells, whether its
subgoals were met already (k = 25) or asked for a move (k = 50, seed 1; a finer goal-reached test), the gap that
kept it off FetchPickAndPlace until :class:`~sb3_diffsubgoal.envs.gripper_goal.GripperInGoal` put the gripper in the
goal (benchmark.md, the kitchen and FetchPickAndPlace sections). :class:`EndEffectorInGoal` does the same here: the
goal becomes ``[end effector xyz, object joints]``. Kitchen observations hold joint angles, not the end effector's
position, so it is computed from the arm's joint angles by forward kinematics on the kitchen's MuJoCo model (a
scratch ``MjData``: the env's own state is untouched; the observation noise of the joint angles moves it by about a
millimetre). The desired end-effector position is the arm's home, where the end effector is at the robot's initial
joint angles: the arm back where it started once the tasks are done.
"""

from __future__ import annotations

from typing import Any, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_diffsubgoal.datasets.format import ObservationDataset
from sb3_diffsubgoal.envs.gripper_goal import PositionInGoal, with_position_in_goal
from sb3_diffsubgoal.envs.kitchen import KITCHEN_GOAL_ID, FrankaKitchenGoalEnv

END_EFFECTOR_SITE = "end_effector"  # the Franka model's site between the fingers (the data generator's IK target)
ROBOT_JOINTS = slice(0, 9)  # FrankaKitchen-v1 observations start with the robot's 9 joint angles (7 arm, 2 fingers)


class EndEffectorKinematics:
    """
    The kitchen's end-effector position from its observations' robot joint angles (forward kinematics).

    :param robot: The kitchen's ``FrankaRobot`` (``FrankaKitchenGoalEnv.robot``: its MuJoCo ``model``, ``init_qpos``)
    """

    def __init__(self, robot: Any) -> None:
        import mujoco

        self._mujoco = mujoco
        self.model = robot.model
        self.data = mujoco.MjData(self.model)  # scratch: never the env's own
        self.site = self.model.site(END_EFFECTOR_SITE).id
        self.home = self.positions(np.asarray(robot.init_qpos)[None, ROBOT_JOINTS])[0]

    def positions(self, observations: np.ndarray) -> np.ndarray:
        """
        :param observations: Kitchen observations ``(N, 59)`` (or just their robot joint angles, ``(N, 9)``)
        :return: The end effector's xyz in each, ``(N, 3)``
        """
        positions = np.empty((len(observations), 3))
        for index, joints in enumerate(np.asarray(observations)[:, ROBOT_JOINTS]):
            self.data.qpos[ROBOT_JOINTS] = joints
            self._mujoco.mj_kinematics(self.model, self.data)
            positions[index] = self.data.site_xpos[self.site]
        return positions


class EndEffectorInGoal(PositionInGoal):
    """
    ``FrankaKitchenGoal-v1`` whose goals hold the end effector's position: ``achieved_goal = [end effector xyz, object
    joints]``, ``desired_goal = [home xyz, task targets]``; the reward (tasks done) and success stay the env's
    (:class:`~sb3_diffsubgoal.envs.gripper_goal.PositionInGoal`). Offline data get the same goals through
    :func:`with_end_effector_in_goal`.

    :param env: ``FrankaKitchenGoal-v1`` (any wrappers above it)
    """

    def __init__(self, env: gym.Env) -> None:
        if not isinstance(env.unwrapped, FrankaKitchenGoalEnv):
            raise ValueError(
                f"EndEffectorInGoal needs {KITCHEN_GOAL_ID}, got {env.spec.id if env.spec else type(env.unwrapped).__name__}"
            )
        super().__init__(env)
        self.kinematics = EndEffectorKinematics(cast(FrankaKitchenGoalEnv, env.unwrapped).robot)

    def position(self, observation: np.ndarray) -> np.ndarray:
        return self.kinematics.positions(observation[None])[0]

    def position_target(self, desired_goal: np.ndarray) -> np.ndarray:
        return self.kinematics.home.copy()


def with_end_effector_in_goal(dataset: ObservationDataset, env: gym.Env | None = None) -> ObservationDataset:
    """
    Kitchen data with the goals of :class:`EndEffectorInGoal`: each state's achieved goal becomes ``[end effector
    xyz, object joints]``; observations, episodes and actions are kept.

    :param dataset: ``FrankaKitchenGoal-v1`` data (59-D observations, the object joints as achieved goals)
    :param env: A ``FrankaKitchenGoal-v1`` env whose model to use, wrapped or not (one is made and closed when None)
    :return: A new dataset (its metadata say ``goal_space: "end_effector_in_goal"``)
    """
    own_env = env is None
    kitchen = gym.make(KITCHEN_GOAL_ID) if env is None else env
    try:
        space = cast(spaces.Dict, kitchen.unwrapped.observation_space)  # the kitchen's own, under any goal wrapper
        observation_dim, goal_dim = (cast(spaces.Box, space[key]).shape[0] for key in ("observation", "achieved_goal"))
        if dataset.observation_dim != observation_dim or dataset.goal_dim != goal_dim:
            raise ValueError(
                f"{dataset.source}: with_end_effector_in_goal needs {KITCHEN_GOAL_ID} data ({observation_dim}-D "
                f"observations, the first {ROBOT_JOINTS.stop} the robot's joints; {goal_dim}-D goals), got observation "
                f"dim {dataset.observation_dim} and goal dim {dataset.goal_dim}"
            )
        positions = EndEffectorKinematics(cast(FrankaKitchenGoalEnv, kitchen.unwrapped).robot).positions(dataset.observation)
    finally:
        if own_env:
            kitchen.close()
    return with_position_in_goal(dataset, positions, "end_effector_in_goal")
