# rl-zoo3's SAC recipe for FetchReach (sac_fetchreach_net256.yml: VecNormalize, gamma 0.95, learning rate 1e-3,
# with the 2x256 networks of benchmarks/train.py's cells) on FetchPickAndPlace at the 40k online steps of the
# fetchpickandplace_tuned grid (rl-zoo3's own FetchPickAndPlace recipe is TQC with 3x512 networks, batch 2048 and
# 1M steps: a GPU's budget)
FetchPickAndPlace-v4:
  n_timesteps: !!float 40000
  policy: 'MultiInputPolicy'
  buffer_size: 1000000
  ent_coef: 'auto'
  batch_size: 256
  gamma: 0.95
  learning_rate: 0.001
  learning_starts: 1000
  normalize: True
  replay_buffer_class: HerReplayBuffer
  replay_buffer_kwargs: "dict(goal_selection_strategy='future', n_sampled_goal=4)"
  policy_kwargs: "dict(net_arch=[256, 256])"
