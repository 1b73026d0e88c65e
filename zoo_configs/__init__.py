"""rl-zoo3 hyperparameter files, installed as ``sb3_crowd.zoo_configs`` (package data)."""
