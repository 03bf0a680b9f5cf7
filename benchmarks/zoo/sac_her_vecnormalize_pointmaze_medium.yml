# SB3 SAC+HER as benchmarks/train.py's cells run it on PointMaze Medium (2x256 networks, batch 256, learning_starts
# 1000, HER future with 4 sampled goals, SB3's gamma 0.99 and learning rate 3e-4), plus VecNormalize, the setting that
# made rl-zoo3's FetchReach recipe work (benchmark.md): does SAC+HER's Medium row need normalised inputs too?
# (rl-zoo3 has no PointMaze recipe; its FetchReach gamma 0.95 is a 20-step horizon, too short for a maze)
PointMaze_Medium-v3:
  n_timesteps: !!float 30000
  policy: 'MultiInputPolicy'
  env_kwargs:
    continuing_task: False
  buffer_size: 1000000
  ent_coef: 'auto'
  batch_size: 256
  learning_starts: 1000
  normalize: True
  replay_buffer_class: HerReplayBuffer
  replay_buffer_kwargs: "dict(goal_selection_strategy='future', n_sampled_goal=4)"
  policy_kwargs: "dict(net_arch=[256, 256])"
