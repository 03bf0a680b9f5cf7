# rl-zoo3 hyperparameters for DiffSubgoal (the zoo bridge `sb3-diffsubgoal train` is a later issue; these keys are
# DiffSubgoal constructor arguments, so `DiffSubgoal("MultiInputPolicy", env, **section)` accepts them today).
# CPU-sized: 2x256 networks, batch 256. The paper's sizes (3x512, batch 1024) need a GPU.

PointMaze_UMaze-v3:
  n_timesteps: !!float 3e4
  policy: MultiInputPolicy
  env_kwargs:
    continuing_task: False
  offline_dataset: datasets/PointMaze_UMaze-v3_200000.npz   # sb3-diffsubgoal dataset generate PointMaze_UMaze-v3 -o ...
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
  offline_dataset: datasets/PointMaze_Medium-v3_200000.npz
  subgoal_steps: 25
  pretrain_steps: 10000
  pretrain_batch_size: 256
  value_net_arch: [256, 256]
  subgoal_net_arch: [256, 256]
  learning_starts: 1000
  batch_size: 256
  policy_kwargs: "dict(net_arch=[256, 256])"
