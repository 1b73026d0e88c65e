"""Memory soak of the training loop: train, evaluate, checkpoint and reload in rounds, for hours.

Each round: ``learn()`` for ``round_steps`` env steps (continuing the same run), evaluate on
``eval_cases`` validation cases, save a checkpoint (model + replay buffer, as ``train()`` does)
and load the model back, then record the process's resident memory (RSS, from /proc), the
replay buffer's size and the number of live Python objects. The replay buffer's arrays are
allocated up front but their pages are only touched as it fills, so RSS is expected to grow until
the buffer is full and then stay flat: :func:`soak` reports the growth after the buffer filled
(and its slope in MB/hour) next to the buffer's fixed size.
``benchmarks/soak.py`` is its command line.
"""

from __future__ import annotations

import gc
import os
import shutil
import tempfile
import time
from typing import Any, Dict, Optional


def rss_mb() -> float:
    """Resident set size of this process in MB (Linux /proc; 0 elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError):
        return 0.0


def open_files() -> int:
    """Number of this process's open file descriptors (Linux /proc; 0 elsewhere)."""
    try:
        return len(os.listdir("/proc/self/fd"))
    except OSError:
        return 0


def disk_mb(folder: str) -> float:
    """Total size in MB of the files under ``folder``."""
    total = 0
    for root, _dirs, files in os.walk(folder):
        for name in files:
            try:
                total += os.path.getsize(os.path.join(root, name))
            except OSError:
                pass
    return total / 2**20


def buffer_nbytes(buffer) -> int:
    """Bytes of the replay buffer's arrays (its fixed size)."""
    import numpy as np

    total = 0
    for value in vars(buffer).values():
        if isinstance(value, np.ndarray):
            total += value.nbytes
        elif isinstance(value, dict):
            total += sum(v.nbytes for v in value.values() if isinstance(v, np.ndarray))
    return total


def soak(
    seconds: float,
    *,
    env_id: str = "CrowdNav/CircleCrossing-v0",
    buffer_size: int = 20_000,
    n_envs: int = 8,
    round_steps: int = 2_000,
    eval_cases: int = 20,
    il_episodes: int = 50,
    seed: int = 0,
    out: Optional[str] = None,
    verbose: bool = True,
    max_rounds: Optional[int] = None,
) -> Dict[str, Any]:
    """Soak a DVL+SARL run in rounds for ``seconds`` (wall-clock; or ``max_rounds`` rounds,
    whichever comes first); returns the summary (also written as JSON to ``out``).

    The summary has the per-round ``samples`` (seconds, timesteps, ``rss_mb``, ``buffer_rows``,
    ``buffer_full``, ``live_objects``, ``open_files``, ``checkpoint_disk_mb``, ``val_success``),
    the RSS, open files and checkpoint disk use first/last/max, the buffer's fixed
    size (``buffer_fixed_mb``) and, once the buffer has been full for two rounds or more,
    ``rss_growth_after_full_mb``, ``objects_growth_after_full``, ``rss_slope_mb_per_hour`` and
    ``rounds_after_full``. Single-threaded (``torch.set_num_threads(1)``).
    """
    import torch as th
    from stable_baselines3.common.logger import Logger

    from sb3_crowd.callbacks import recover_checkpoint, save_checkpoint
    from sb3_crowd.dvl import DVL
    from sb3_crowd.evaluation import evaluate
    from sb3_crowd.vec_env import make_crowd_vec_env

    th.set_num_threads(1)
    start = time.perf_counter()
    env = make_crowd_vec_env(env_id, n_envs=n_envs, seed=seed)
    model = DVL(
        "SARLPolicy",
        env,
        buffer_size=buffer_size,
        batch_size=100,
        gradient_steps=1,
        il_episodes=il_episodes,
        il_epochs=2,
        target_update_interval=1000,
        seed=seed,
        device="cpu",
    )
    model.set_logger(Logger(folder=None, output_formats=[]))
    capacity_rows = model.replay_buffer.buffer_size
    fixed_mb = buffer_nbytes(model.replay_buffer) / 2**20
    samples = []
    workdir = tempfile.mkdtemp(prefix="soak-")
    total = 0
    rounds = 0
    while time.perf_counter() - start < seconds and (max_rounds is None or rounds < max_rounds):
        model.learn(round_steps, reset_num_timesteps=False, progress_bar=False)
        total += round_steps
        metrics = evaluate(model, env_id, eval_cases, split="val", progress=False)
        save_checkpoint(model, workdir)
        recover_checkpoint(workdir)
        reloaded = DVL.load(os.path.join(workdir, "checkpoint.zip"), device="cpu")
        del reloaded
        gc.collect()
        rounds += 1
        point = dict(
            round=rounds,
            seconds=time.perf_counter() - start,
            timesteps=int(model.num_timesteps),
            rss_mb=rss_mb(),
            buffer_rows=int(model.replay_buffer.size()),
            buffer_full=bool(model.replay_buffer.full),
            live_objects=len(gc.get_objects()),
            open_files=open_files(),
            checkpoint_disk_mb=disk_mb(workdir),
            val_success=metrics["success_rate"],
        )
        samples.append(point)
        if out:  # kept after each round: a kill loses none of it
            from sb3_crowd.callbacks import write_json_atomic

            write_json_atomic(out, dict(env=env_id, partial=True, samples=samples), indent=2)
        if verbose:
            print(
                f"[{point['seconds']:7.0f} s] round {rounds:4d} steps {point['timesteps']:8d} rss {point['rss_mb']:7.1f} MB "
                f"buffer {point['buffer_rows']}/{capacity_rows} rows objects {point['live_objects']} "
                f"files {point['open_files']} disk {point['checkpoint_disk_mb']:.1f} MB val success {point['val_success']:.2f}",
                flush=True,
            )
    env.close()
    shutil.rmtree(workdir, ignore_errors=True)
    full = [p for p in samples if p["buffer_full"]]
    summary: Dict[str, Any] = dict(
        env=env_id,
        seconds=time.perf_counter() - start,
        rounds=rounds,
        timesteps=int(model.num_timesteps),
        buffer_size=buffer_size,
        buffer_rows=capacity_rows,
        n_envs=n_envs,
        buffer_fixed_mb=fixed_mb,
        round_steps=round_steps,
        eval_cases=eval_cases,
        rss_first_mb=samples[0]["rss_mb"] if samples else None,
        rss_last_mb=samples[-1]["rss_mb"] if samples else None,
        rss_max_mb=max((p["rss_mb"] for p in samples), default=None),
        open_files_first=samples[0]["open_files"] if samples else None,
        open_files_last=samples[-1]["open_files"] if samples else None,
        open_files_max=max((p["open_files"] for p in samples), default=None),
        checkpoint_disk_mb_first=samples[0]["checkpoint_disk_mb"] if samples else None,
        checkpoint_disk_mb_last=samples[-1]["checkpoint_disk_mb"] if samples else None,
        checkpoint_disk_mb_max=max((p["checkpoint_disk_mb"] for p in samples), default=None),
        samples=samples,
    )
    if len(full) >= 2:
        # growth once the buffer is full: from the first full round on (skipping the round it filled in)
        base = full[1] if len(full) > 2 else full[0]
        later = [p for p in full if p["round"] >= base["round"]]
        hours = (later[-1]["seconds"] - base["seconds"]) / 3600
        summary.update(
            rounds_after_full=len(later),
            rss_at_full_mb=base["rss_mb"],
            rss_growth_after_full_mb=later[-1]["rss_mb"] - base["rss_mb"],
            rss_max_after_full_mb=max(p["rss_mb"] for p in later),
            objects_growth_after_full=later[-1]["live_objects"] - base["live_objects"],
            rss_slope_mb_per_hour=(later[-1]["rss_mb"] - base["rss_mb"]) / hours if hours > 0 else None,
        )
    if out:
        from sb3_crowd.callbacks import write_json_atomic

        write_json_atomic(out, summary, indent=2)
    return summary
