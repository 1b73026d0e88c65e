# PPO (stable_baselines3.PPO) with SARL's interaction + attention pooling as features extractor,
# rl-zoo3 format, keyed by env id (every registered CrowdNav/ id). Run with
# `python -m sb3_crowd.zoo train --algo ppo --env ...` (or `sb3-crowd zoo train ...`), which
# makes `SARLExtractor` resolvable in policy_kwargs.
# The robot acts with the 81 discrete moves of the env; gamma 0.98 per 0.25 s step is close to
# the paper's 0.9 per second. PPO needs far more steps than DVL, which plans with the known
# dynamics, and a denser reward than +1 at the goal: the recipe trains on the paper's reward plus
# the progress term (env_kwargs, docs/settings.md "Training reward options"; with
# progress_discount 1: a discount below 1 pays the robot for lingering far from its goal) after
# cloning 1,000 ORCA episodes and three rounds of DAgger (ORCA labels the states the cloned policy
# visits), then 50k env steps in which only the critic learns (bc_*: `sb3-crowd train` runs them
# before learn(); the rl-zoo3 bridge turns them into callbacks). No entropy bonus (ent_coef 0):
# the cloned policy is not pushed towards uniform moves. The run validates and ships a Polyak
# average of the policy (averaging_tau 0.1 per update, about the last 10 updates; the bridge makes
# it a callback too). 1.2M env steps with the learning rate decaying over them: validation's
# patience usually stops the run earlier, once val stops improving. Chosen on the val split:
# results/ppo_recipe.md. Validation and every evaluation report the paper's reward.
CrowdNav/CircleCrossing-v0: &ppo
  policy: 'MultiInputPolicy'
  n_timesteps: !!float 1.2e6
  env_kwargs:
    progress_reward_factor: 1.0
    progress_discount: 1.0
  bc_episodes: 1000
  bc_epochs: 10
  bc_dagger_rounds: 3
  bc_critic_steps: 50000
  averaging_tau: 0.1
  n_envs: 8
  n_steps: 256
  batch_size: 256
  n_epochs: 10
  learning_rate: 'lin_3e-4'
  gamma: 0.98
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(features_extractor_class=SARLExtractor, net_arch=dict(pi=[150, 100], vf=[150, 100]))"

CrowdNav/CircleCrossingVisible-v0:
  <<: *ppo

CrowdNav/SquareCrossing-v0:
  <<: *ppo

CrowdNav/SquareCrossingVisible-v0:
  <<: *ppo

CrowdNav/Mixed-v0:
  <<: *ppo

# Static obstacles (docs/environments.md "Obstacles"): the policy does not read them.
CrowdNav/CircleCrossingObstacles-v0:
  <<: *ppo

CrowdNav/Corridor-v0:
  <<: *ppo

CrowdNav/LargeCrowd-v0:
  <<: *ppo
