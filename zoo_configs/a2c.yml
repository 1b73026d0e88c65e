# A2C (stable_baselines3.A2C) with SARL's interaction + attention pooling as features extractor,
# rl-zoo3 format, keyed by env id (every registered CrowdNav/ id). Run with
# `sb3-crowd train --algo a2c --env ... --out DIR` (`--policy lstm_rl` etc. for another method's
# extractor), or through rl-zoo3: `sb3-crowd zoo train --algo a2c --env ...`.
# The robot acts with the 81 discrete moves of the env; gamma 0.98 per 0.25 s step is close to
# the paper's 0.9 per second. Short synchronous rollouts (16 worlds x 16 steps) with RMSprop, as
# SB3's A2C defaults, and the learning rate decayed to 0. PPO's recipe around A2C's update: the
# paper's reward plus the progress term, after cloning 1,000 ORCA episodes with three rounds of
# DAgger and 50k env steps in which only the critic learns (bc_*, docs/training.md "SB3's own
# algorithms"), no entropy bonus. Without them A2C never reached the goal on val; chosen on the
# val split: results/a2c_recipe.md.
CrowdNav/CircleCrossing-v0: &a2c
  policy: 'MultiInputPolicy'
  n_timesteps: !!float 4e5
  env_kwargs:
    progress_reward_factor: 1.0
    progress_discount: 1.0
  bc_episodes: 1000
  bc_epochs: 10
  bc_dagger_rounds: 3
  bc_critic_steps: 50000
  n_envs: 16
  n_steps: 16
  learning_rate: 'lin_7e-4'
  gamma: 0.98
  gae_lambda: 0.95
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(features_extractor_class=SARLExtractor, net_arch=dict(pi=[150, 100], vf=[150, 100]))"

CrowdNav/CircleCrossingVisible-v0:
  <<: *a2c

CrowdNav/SquareCrossing-v0:
  <<: *a2c

CrowdNav/SquareCrossingVisible-v0:
  <<: *a2c

CrowdNav/Mixed-v0:
  <<: *a2c

# Static obstacles (docs/environments.md "Obstacles"): the policy does not read them.
CrowdNav/CircleCrossingObstacles-v0:
  <<: *a2c

CrowdNav/Corridor-v0:
  <<: *a2c

CrowdNav/LargeCrowd-v0:
  <<: *a2c
