# rl-zoo3 hyperparameters for DiffSubgoal: `sb3-diffsubgoal train --env PointMaze_UMaze-v3` (docs/rl_zoo.md).
# Every key except the zoo's own (n_timesteps, env_kwargs, n_envs, ...) is a DiffSubgoal constructor argument.
# CPU-sized: 2x256 networks, batch 256. The paper's sizes (3x512 value/SAC nets, batch 1024) need a GPU.
# offline_dataset "generated:<env_id>?n_steps=<N>&seed=<S>" is generated once by the env's scripted generator and cached
# in $SB3_DIFFSUBGOAL_CACHE (default ~/.cache/sb3_diffsubgoal)/datasets/; a file path or a local Minari id works too.
# replay_buffer_class is spelled out so that `sb3-diffsubgoal enjoy` hands the env to DiffSubgoal.load.
# VecNormalize (normalize: True) is not supported. SawyerReach-v0 needs `pip install "sb3-diffsubgoal[metaworld]"`.
# One file: hyperparams/diffsubgoal.yml is a symbolic link to sb3_diffsubgoal/hyperparams/diffsubgoal.yml (shipped in the wheel).

PointMaze_UMaze-v3:
  n_timesteps: !!float 3e4
  policy: MultiInputPolicy
  env_kwargs:
    continuing_task: False
  offline_dataset: "generated:PointMaze_UMaze-v3?n_steps=200000&seed=0"
  replay_buffer_class: DiffSubgoalHerReplayBuffer
  subgoal_steps: 25
  pretrain_steps: 10000
  pretrain_batch_size: 256
  value_net_arch: [256, 256]
  subgoal_net_arch: [256, 256]
  learning_starts: 1000
  batch_size: 256
  policy_kwargs: "dict(net_arch=[256, 256])"

PointMaze_Medium-v3:
  n_timesteps: !!float 1e5
  policy: MultiInputPolicy
  env_kwargs:
    continuing_task: False
  offline_dataset: "generated:PointMaze_Medium-v3?n_steps=200000&seed=0"
  replay_buffer_class: DiffSubgoalHerReplayBuffer
  subgoal_steps: 25
  pretrain_steps: 10000
  pretrain_batch_size: 256
  value_net_arch: [256, 256]
  subgoal_net_arch: [256, 256]
  learning_starts: 1000
  batch_size: 256
  policy_kwargs: "dict(net_arch=[256, 256])"

PointMaze_Large-v3:
  n_timesteps: !!float 3e5
  policy: MultiInputPolicy
  env_kwargs:
    continuing_task: False
  offline_dataset: "generated:PointMaze_Large-v3?n_steps=500000&seed=0"
  replay_buffer_class: DiffSubgoalHerReplayBuffer
  subgoal_steps: 25
  # V ranks goals up to ~pretrain_steps x 0.005 steps away; 40k beat 10k on two paired seeds (benchmark.md)
  pretrain_steps: 40000
  pretrain_batch_size: 256
  value_net_arch: [256, 256]
  subgoal_net_arch: [256, 256]
  learning_starts: 1000
  batch_size: 256
  policy_kwargs: "dict(net_arch=[256, 256])"

# Registered by sb3_diffsubgoal.envs (12 x 16 cells, 1000-step episodes)
PointMaze_Ultra-v3:
  n_timesteps: !!float 1e6
  policy: MultiInputPolicy
  env_kwargs:
    continuing_task: False
  offline_dataset: "generated:PointMaze_Ultra-v3?n_steps=1000000&seed=0"
  replay_buffer_class: DiffSubgoalHerReplayBuffer
  subgoal_steps: 25
  pretrain_steps: 50000
  pretrain_batch_size: 256
  value_net_arch: [256, 256]
  subgoal_net_arch: [256, 256]
  learning_starts: 1000
  batch_size: 256
  policy_kwargs: "dict(net_arch=[256, 256])"

FetchReach-v4:
  n_timesteps: !!float 2e4
  policy: MultiInputPolicy
  offline_dataset: "generated:FetchReach-v4?n_steps=100000&seed=0"
  replay_buffer_class: DiffSubgoalHerReplayBuffer
  subgoal_steps: 15
  # the low level's inputs normalised by the dataset, with rl-zoo3's SAC gamma and learning rate for FetchReach:
  # 1.00 success from 3k online steps on every seed measured, against 0.70 at 6k without (benchmark.md)
  normalize_low_level: true
  gamma: 0.95
  learning_rate: !!float 1e-3
  pretrain_steps: 5000
  pretrain_batch_size: 256
  value_net_arch: [256, 256]
  subgoal_net_arch: [256, 256]
  learning_starts: 1000
  batch_size: 256
  policy_kwargs: "dict(net_arch=[256, 256])"

FetchPickAndPlace-v4:
  n_timesteps: !!float 1e6
  policy: MultiInputPolicy
  # goals [gripper xyz, object xyz] for the env and the data (the env's reward and success unchanged), the goal test
  # on the whole vector, and FetchReach's low-level settings: 0.59 mean success at 80k steps (3 seeds), where on the
  # env's goals the object was moved in 0-2 % of the episodes and success stayed at 0.03 (benchmark.md)
  env_wrapper: sb3_diffsubgoal.envs.gripper_goal.GripperInGoal
  offline_dataset: "generated:FetchPickAndPlace-v4?n_steps=500000&seed=0&goals=gripper_in_goal"
  goal_threshold: 0.05
  normalize_low_level: true
  gamma: 0.95
  learning_rate: !!float 1e-3
  replay_buffer_class: DiffSubgoalHerReplayBuffer
  subgoal_steps: 15
  pretrain_steps: 20000
  pretrain_batch_size: 256
  value_net_arch: [256, 256]
  subgoal_net_arch: [256, 256]
  learning_starts: 1000
  batch_size: 256
  policy_kwargs: "dict(net_arch=[256, 256])"

# Registered by sb3_diffsubgoal.envs: metaworld reach-v3 with 3-D observation = achieved goal (tool-centre point)
SawyerReach-v0:
  n_timesteps: !!float 2e4
  policy: MultiInputPolicy
  offline_dataset: "generated:SawyerReach-v0?n_steps=100000&seed=0"
  replay_buffer_class: DiffSubgoalHerReplayBuffer
  subgoal_steps: 15
  pretrain_steps: 5000
  pretrain_batch_size: 256
  value_net_arch: [256, 256]
  subgoal_net_arch: [256, 256]
  learning_starts: 1000
  batch_size: 256
  policy_kwargs: "dict(net_arch=[256, 256])"

# Registered by sb3_diffsubgoal.envs: SawyerReach with multiworld's task parameters (2 cm per action unit, the hand at
# its commanded position within a step, goals in (-0.2, 0.55, 0.05)-(0.2, 0.75, 0.3), 50 steps); see docs/datasets.md
SawyerReach-v1:
  n_timesteps: !!float 1e4
  policy: MultiInputPolicy
  offline_dataset: "generated:SawyerReach-v1?n_steps=100000&seed=0"
  replay_buffer_class: DiffSubgoalHerReplayBuffer
  subgoal_steps: 15
  pretrain_steps: 5000
  pretrain_batch_size: 256
  value_net_arch: [256, 256]
  subgoal_net_arch: [256, 256]
  learning_starts: 1000
  batch_size: 256
  policy_kwargs: "dict(net_arch=[256, 256])"

# Registered by sb3_diffsubgoal.envs: FrankaKitchen-v1 with Box goals over microwave, kettle, light switch and slide
# cabinet (reward = number of tasks done, success = all four); the CALVIN stand-in. The generator runs ~190 steps/s.
FrankaKitchenGoal-v1:
  n_timesteps: !!float 3e5
  policy: MultiInputPolicy
  offline_dataset: "generated:FrankaKitchenGoal-v1?n_steps=100000&seed=0"
  replay_buffer_class: DiffSubgoalHerReplayBuffer
  subgoal_steps: 25
  pretrain_steps: 20000
  pretrain_batch_size: 256
  value_net_arch: [256, 256]
  subgoal_net_arch: [256, 256]
  learning_starts: 1000
  batch_size: 256
  policy_kwargs: "dict(net_arch=[256, 256])"

# AntMaze: 27-D observations (no contact forces, the D4RL state without xy), the dataset made by the learned
# waypoint controller (sb3_diffsubgoal/data/ant_waypoint_controller.zip; 1M steps take 11-30 min to generate).
AntMaze_UMaze-v5:
  n_timesteps: !!float 3e5
  policy: MultiInputPolicy
  env_kwargs:
    continuing_task: False
    include_cfrc_ext_in_observation: False
  offline_dataset: "generated:AntMaze_UMaze-v5?n_steps=1000000&seed=0"
  replay_buffer_class: DiffSubgoalHerReplayBuffer
  subgoal_steps: 25
  pretrain_steps: 20000
  pretrain_batch_size: 256
  value_net_arch: [256, 256]
  subgoal_net_arch: [256, 256]
  learning_starts: 1000
  batch_size: 256
  policy_kwargs: "dict(net_arch=[256, 256])"

AntMaze_Medium-v5:
  n_timesteps: !!float 5e5
  policy: MultiInputPolicy
  env_kwargs:
    continuing_task: False
    include_cfrc_ext_in_observation: False
  offline_dataset: "generated:AntMaze_Medium-v5?n_steps=1000000&seed=0"
  replay_buffer_class: DiffSubgoalHerReplayBuffer
  subgoal_steps: 25
  pretrain_steps: 20000
  pretrain_batch_size: 256
  value_net_arch: [256, 256]
  subgoal_net_arch: [256, 256]
  learning_starts: 1000
  batch_size: 256
  policy_kwargs: "dict(net_arch=[256, 256])"

AntMaze_Large-v5:
  n_timesteps: !!float 1e6
  policy: MultiInputPolicy
  env_kwargs:
    continuing_task: False
    include_cfrc_ext_in_observation: False
  offline_dataset: "generated:AntMaze_Large-v5?n_steps=1000000&seed=0"
  replay_buffer_class: DiffSubgoalHerReplayBuffer
  subgoal_steps: 25
  pretrain_steps: 20000
  pretrain_batch_size: 256
  value_net_arch: [256, 256]
  subgoal_net_arch: [256, 256]
  learning_starts: 1000
  batch_size: 256
  policy_kwargs: "dict(net_arch=[256, 256])"

# Registered by sb3_diffsubgoal.envs (12 x 16 cells, 2000-step episodes); k = 50 as in the paper
AntMaze_Ultra-v5:
  n_timesteps: !!float 2e6
  policy: MultiInputPolicy
  env_kwargs:
    continuing_task: False
    include_cfrc_ext_in_observation: False
  offline_dataset: "generated:AntMaze_Ultra-v5?n_steps=1000000&seed=0"
  replay_buffer_class: DiffSubgoalHerReplayBuffer
  subgoal_steps: 50
  pretrain_steps: 20000
  pretrain_batch_size: 256
  value_net_arch: [256, 256]
  subgoal_net_arch: [256, 256]
  learning_starts: 1000
  batch_size: 256
  policy_kwargs: "dict(net_arch=[256, 256])"
