# SAC (stable_baselines3.SAC) with SARL's interaction + attention pooling as features extractor,
# rl-zoo3 format, keyed by env id (every registered CrowdNav/ id). Run with
# `sb3-crowd train --algo sac --env ... --out DIR` (`--policy lstm_rl` etc. for another method's
# extractor), or through rl-zoo3: `sb3-crowd zoo train --algo sac --env ...`.
# SAC needs continuous actions: env_kwargs action_type 'velocity' makes the robot's action the
# velocity (vx, vy) in [-v_pref, v_pref]^2 (holonomic; docs/settings.md), which SAC's tanh-squashed
# policy reaches through SB3's rescaling of the Box to [-1, 1]. Evaluate with
# `sb3-crowd eval --model DIR/model.zip` (it sees the velocity actions in the file).
# gamma 0.98 per 0.25 s step ~ the paper's 0.9 per second. As PPO's recipe: ORCA's velocities
# cloned into the actor (1,000 episodes, three DAgger rounds), then 50k env steps in which only
# the Q-networks learn (bc_*: `sb3-crowd train` runs them before learn(); the rl-zoo3 bridge turns
# them into callbacks), and the progress term (progress_discount 1). The entropy coefficient is
# still learned but starts at 0.01, not SAC's 1.0: from 1.0 the first updates after the warm-up
# pushed the cloned actor to random velocities and lost it. Chosen on the val split:
# results/sac_recipe.md. Validation and every evaluation report the paper's reward.
CrowdNav/CircleCrossing-v0: &sac
  policy: 'MultiInputPolicy'
  n_timesteps: !!float 4e5
  env_kwargs:
    action_type: 'velocity'
    progress_reward_factor: 1.0
    progress_discount: 1.0
  bc_episodes: 1000
  bc_epochs: 10
  bc_dagger_rounds: 3
  bc_critic_steps: 50000
  n_envs: 4
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 256
  learning_rate: !!float 3e-4
  gamma: 0.98
  tau: 0.005
  train_freq: 4
  gradient_steps: 1
  ent_coef: 'auto_0.01'
  policy_kwargs: "dict(features_extractor_class=SARLExtractor, net_arch=[150, 100])"

CrowdNav/CircleCrossingVisible-v0:
  <<: *sac

CrowdNav/SquareCrossing-v0:
  <<: *sac

CrowdNav/SquareCrossingVisible-v0:
  <<: *sac

CrowdNav/Mixed-v0:
  <<: *sac

# Static obstacles (docs/environments.md "Obstacles"): the policy does not read them.
CrowdNav/CircleCrossingObstacles-v0:
  <<: *sac

CrowdNav/Corridor-v0:
  <<: *sac

CrowdNav/LargeCrowd-v0:
  <<: *sac
