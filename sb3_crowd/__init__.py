"""sb3_crowd: crowd-aware robot navigation with deep RL as a Stable-Baselines3 plugin."""
