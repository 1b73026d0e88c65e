# Deep V-learning (sb3_crowd.DVL), rl-zoo3 format, keyed by env id: the FAST recipe (default of
# `sb3-crowd train`). Batched worlds, all 81 actions in one forward pass, Adam, 1,000 ORCA
# demonstrations; see README "Training recipes". The paper's recipe is zoo_configs/dvl_paper.yml.
CrowdNav/CircleCrossing-v0: &fast
  policy: 'SARLPolicy'
  n_timesteps: !!float 1.2e5
  n_envs: 32
  learning_rate: 'lin_1e-3'     # linear decay to 0 over training (rl-zoo3 notation)
  buffer_size: 100000
  batch_size: 256
  gamma: 0.9
  train_freq: 1
  gradient_steps: 2
  target_update_interval: 4000
  exploration_fraction: 0.3
  exploration_initial_eps: 0.3  # the paper's 0.5 slows the robot early on; see README
  exploration_final_eps: 0.1
  optimizer: 'adam'
  il_episodes: 1000
  il_epochs: 10
  il_learning_rate: !!float 1e-3
  il_batch_size: 100

CrowdNav/CircleCrossingVisible-v0:
  <<: *fast

CrowdNav/SquareCrossing-v0:
  <<: *fast

CrowdNav/SquareCrossingVisible-v0:
  <<: *fast
