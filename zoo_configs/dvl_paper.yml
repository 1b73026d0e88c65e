# Deep V-learning, the PAPER's recipe (docs/settings.md "Deep V-learning"), rl-zoo3 format.
# 3,000 ORCA demonstrations, 50 imitation epochs at lr 0.01, SGD with momentum 0.9 (the authors'
# code), 10,000 RL episodes (about 5e5 env steps at ~50 steps an episode; counted here in env
# steps), batch 100,
# target network updated every 50 episodes (~ 2,500 steps), replay 100,000,
# epsilon 0.5 -> 0.1 over the first 40% of training. Expect hours on a CPU.
CrowdNav/CircleCrossing-v0: &paper
  policy: 'SARLPolicy'
  n_timesteps: !!float 5e5
  n_envs: 1
  learning_rate: !!float 1e-3
  buffer_size: 100000
  batch_size: 100
  gamma: 0.9
  train_freq: 1
  gradient_steps: 2
  target_update_interval: 2500
  exploration_fraction: 0.4
  exploration_initial_eps: 0.5
  exploration_final_eps: 0.1
  optimizer: 'sgd'
  il_episodes: 3000
  il_epochs: 50
  il_learning_rate: !!float 1e-2
  il_batch_size: 100

CrowdNav/CircleCrossingVisible-v0:
  <<: *paper
