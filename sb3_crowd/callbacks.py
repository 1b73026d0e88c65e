"""SB3 callbacks: model selection on the validation cases, and atomic checkpoints."""

from __future__ import annotations

import json
import os
import time
from typing import Any, Dict, List, Optional

from stable_baselines3.common.callbacks import BaseCallback

from sb3_crowd.evaluation import evaluate


def atomic_save(model, path: str) -> None:
    """Save an SB3 model so that a kill never leaves a truncated file (write, then rename)."""
    path = path if path.endswith(".zip") else path + ".zip"
    tmp = path[:-4] + ".tmp.zip"
    model.save(tmp)
    os.replace(tmp, path)


def selection_score(point: Dict[str, Any]) -> tuple:
    """Model selection order: validation success rate first, then discounted reward.

    Reward alone favours fast robots that collide now and then; the paper's rows (and a user)
    care first about never colliding, then about time.
    """
    return (point["success_rate"], point["reward"])


class ValidationCallback(BaseCallback):
    """Evaluate on the reference validation cases every ``eval_freq`` env steps; keep the best.

    With ``snapshots``, every validated model is also kept in ``<save_dir>/snapshots/``.
    Logs ``val/success_rate``, ``val/collision_rate``, ``val/nav_time``, ``val/reward`` and
    ``val/wall_clock`` (s since training started), appends each point to
    ``<save_dir>/validation.jsonl`` (the learning curve), and saves the best model so far (by
    :func:`selection_score`: success rate, then reward) to ``<save_dir>/model.zip``. Validation uses the val split only, never the test cases.
    """

    def __init__(self, env_id: Any, eval_freq: int = 20_000, n_cases: int = 300,
                 save_dir: Optional[str] = None, snapshots: bool = False, verbose: int = 0,
                 **env_overrides: Any):
        super().__init__(verbose)
        self.snapshots = snapshots
        self.env_id = env_id
        self.eval_freq = int(eval_freq)
        self.n_cases = int(n_cases)
        self.save_dir = save_dir
        self.env_overrides = env_overrides
        self.best_reward = -float("inf")
        self.best_score = (-float("inf"), -float("inf"))
        self.history: List[Dict[str, Any]] = []
        self._last_eval = 0
        self._start = 0.0

    def _init_callback(self) -> None:
        if self.save_dir:
            os.makedirs(self.save_dir, exist_ok=True)
            path = os.path.join(self.save_dir, "validation.jsonl")
            if os.path.exists(path):  # resuming: keep the curve and the best so far
                with open(path) as f:
                    self.history = [json.loads(line) for line in f if line.strip()]
                if self.history:
                    best = max(self.history, key=selection_score)
                    self.best_score, self.best_reward = selection_score(best), best["reward"]
        self._start = time.perf_counter() - (self.history[-1]["wall_clock"] if self.history else 0.0)
        self._last_eval = self.num_timesteps

    def _on_training_start(self) -> None:
        if not self.history:
            self.validate()  # the curve's first point: after imitation, before RL

    def _on_step(self) -> bool:
        if self.num_timesteps - self._last_eval >= self.eval_freq:
            self.validate()
        return True

    def _on_training_end(self) -> None:
        if self.num_timesteps > self._last_eval:
            self.validate()

    def validate(self) -> Dict[str, Any]:
        self._last_eval = self.num_timesteps
        metrics = evaluate(self.model, self.env_id, self.n_cases, split="val", progress=False, **self.env_overrides)
        point = {k: metrics[k] for k in ("success_rate", "collision_rate", "timeout_rate", "nav_time", "reward")}
        point.update(timesteps=int(self.num_timesteps), wall_clock=time.perf_counter() - self._start,
                     episodes=int(getattr(self.model, "_episode_num", 0)))
        self.history.append(point)
        for k in ("success_rate", "collision_rate", "reward", "wall_clock"):
            self.logger.record(f"val/{k}", point[k])
        if point["nav_time"] is not None:
            self.logger.record("val/nav_time", point["nav_time"])
        score = selection_score(point)
        improved = score > self.best_score
        if improved:
            self.best_score = score
            self.best_reward = point["reward"]
        if self.save_dir:
            if improved:
                atomic_save(self.model, os.path.join(self.save_dir, "model.zip"))
            if self.snapshots:  # every validated model, for studies of the learning curve
                point["snapshot"] = os.path.join(self.save_dir, "snapshots", f"step_{self.num_timesteps}.zip")
                os.makedirs(os.path.dirname(point["snapshot"]), exist_ok=True)
                atomic_save(self.model, point["snapshot"])
            point["best"] = improved
            with open(os.path.join(self.save_dir, "validation.jsonl"), "a") as f:
                f.write(json.dumps(point) + "\n")
        if self.verbose:
            nav = f"{point['nav_time']:.2f}" if point["nav_time"] is not None else "n/a"
            print(f"[val {self.num_timesteps:>8d} steps, {point['wall_clock']:6.0f} s] success "
                  f"{point['success_rate']:.3f} collision {point['collision_rate']:.3f} time {nav} "
                  f"reward {point['reward']:.4f}{'  *best*' if improved else ''}", flush=True)
        return point


class CheckpointCallback(BaseCallback):
    """Every ``save_freq`` env steps, atomically save the model and its replay buffer (for resuming)."""

    def __init__(self, save_dir: str, save_freq: int = 20_000, save_replay_buffer: bool = True, verbose: int = 0):
        super().__init__(verbose)
        self.save_dir = save_dir
        self.save_freq = int(save_freq)
        self.save_replay_buffer = save_replay_buffer
        self._last = 0

    def _init_callback(self) -> None:
        os.makedirs(self.save_dir, exist_ok=True)
        self._last = self.num_timesteps

    def _on_step(self) -> bool:
        if self.num_timesteps - self._last >= self.save_freq:
            self.save()
        return True

    def save(self) -> None:
        self._last = self.num_timesteps
        atomic_save(self.model, os.path.join(self.save_dir, "checkpoint.zip"))
        if self.save_replay_buffer and getattr(self.model, "replay_buffer", None) is not None:
            path = os.path.join(self.save_dir, "replay_buffer.pkl")
            tmp = path + ".tmp"
            self.model.save_replay_buffer(tmp)
            os.replace(tmp if os.path.exists(tmp) else tmp + ".pkl", path)
