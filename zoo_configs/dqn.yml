# DQN (stable_baselines3.DQN) with SARL's interaction + attention pooling as features extractor,
# rl-zoo3 format, keyed by env id (every registered CrowdNav/ id). Run with
# `python -m sb3_crowd.zoo train --algo dqn --env ...` (or `sb3-crowd zoo train ...`), which
# makes `SARLExtractor` resolvable in policy_kwargs.
# Model-free Q over the env's 81 discrete moves (DVL, by contrast, learns V and plans one step
# ahead with the known dynamics); gamma 0.98 per 0.25 s step ~ the paper's 0.9 per second.
# PPO's cloning and reward (1,000 ORCA episodes, three DAgger rounds, the progress term), cloned
# as Q-values rather than logits (bc_q_temperature, docs/training.md "SB3's own algorithms"):
# the logits' Q lost its cloned policy within 50k env steps. A cloned policy needs no random
# start: epsilon stays at 0.05. 1M env steps without early stopping (patience 0): the val
# success swings by 0.1 between validations while it climbs, and patience 4 stopped the 400k run
# at 125k. Chosen on the val split: results/dqn_recipe.md.
CrowdNav/CircleCrossing-v0: &dqn
  policy: 'MultiInputPolicy'
  n_timesteps: !!float 1e6
  patience: 0
  env_kwargs:
    progress_reward_factor: 1.0
    progress_discount: 1.0
  bc_episodes: 1000
  bc_epochs: 10
  bc_dagger_rounds: 3
  bc_q_temperature: 0.05
  n_envs: 4
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 128
  learning_rate: !!float 1e-4
  gamma: 0.98
  train_freq: 4
  gradient_steps: 1
  target_update_interval: 2000
  exploration_fraction: 0.3
  exploration_initial_eps: 0.05
  exploration_final_eps: 0.05
  max_grad_norm: 10
  policy_kwargs: "dict(features_extractor_class=SARLExtractor, net_arch=[150, 100])"

CrowdNav/CircleCrossingVisible-v0:
  <<: *dqn

CrowdNav/SquareCrossing-v0:
  <<: *dqn

CrowdNav/SquareCrossingVisible-v0:
  <<: *dqn

CrowdNav/Mixed-v0:
  <<: *dqn

# Static obstacles (docs/environments.md "Obstacles"): the policy does not read them.
CrowdNav/CircleCrossingObstacles-v0:
  <<: *dqn

CrowdNav/Corridor-v0:
  <<: *dqn

CrowdNav/LargeCrowd-v0:
  <<: *dqn
