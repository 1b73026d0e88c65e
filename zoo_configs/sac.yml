# SAC (stable_baselines3.SAC) with SARL's interaction + attention pooling as features extractor,
# rl-zoo3 format, keyed by env id (every registered CrowdNav/ id). Run with
# `sb3-crowd train --algo sac --env ... --out DIR` (`--policy lstm_rl` etc. for another method's
# extractor), or through rl-zoo3: `sb3-crowd zoo train --algo sac --env ...`.
# SAC needs continuous actions: env_kwargs action_type 'velocity' makes the robot's action the
# velocity (vx, vy) in [-v_pref, v_pref]^2 (holonomic; docs/settings.md), which SAC's tanh-squashed
# policy reaches through SB3's rescaling of the Box to [-1, 1]. Evaluate with
# `sb3-crowd eval --model DIR/model.zip` (it sees the velocity actions in the file).
# gamma 0.98 per 0.25 s step ~ the paper's 0.9 per second. Behaviour cloning of ORCA first:
# `--hyperparams bc_episodes=500` (docs/training.md "SB3's own algorithms").
CrowdNav/CircleCrossing-v0: &sac
  policy: 'MultiInputPolicy'
  n_timesteps: !!float 2e5
  n_envs: 4
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 256
  learning_rate: !!float 3e-4
  gamma: 0.98
  tau: 0.005
  train_freq: 4
  gradient_steps: 1
  ent_coef: 'auto'
  env_kwargs:
    action_type: 'velocity'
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
