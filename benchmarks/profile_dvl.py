"""Where the time of a default SARL training run goes (cProfile of ``sb3_crowd.training.train``).

Runs the default ``sb3-crowd train`` recipe (``zoo_configs/dvl.yml``, SARL, invisible) for a
shortened run under cProfile: the recipe's 1,000 ORCA demonstrations (``--il-episodes`` to change),
then ``--validations`` validation intervals of the recipe's own length (``n_timesteps // 16`` env
steps between validations on 500 val cases, as in a full run), and splits the wall-clock into
non-overlapping parts:

- imitation (``DVL.pretrain``: demonstrations, regression, buffer seeding);
- validation (``ValidationCallback.validate``: 500 val episodes with the 81-action lookahead);
- checkpoints (``save_checkpoint``: model + replay buffer, atomically);
- action selection while training (SB3's ``_sample_action``, i.e. ``DVL.predict``: the 81 next
  states of every world, their rewards, one forward pass, ε-greedy);
- env stepping while training (the batched worlds, through the SB3 VecEnv adapter; validation and
  imitation step their own batched envs);
- gradient updates (``DVL.train``: buffer sampling, TD targets, backward, Adam);
- the rest (SB3's collection loop, buffer writes, logging).

Also splits one forward pass of the SARL value network on a lookahead batch (32 worlds x 81
actions x 5 humans) by module: φ_e (embedding), ψ_h (interaction), ψ_α (attention), f_v (planning).
Fractions, not seconds, are the result: the machine is shared; cProfile's own overhead inflates
Python-heavy parts a little.

    python benchmarks/profile_dvl.py [--validations 2] [--il-episodes 1000]

Writes ``results/dvl_profile.md`` and ``results/dvl_profile.json``.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import sys
import tempfile
import time

PARTS = {  # (file suffix, function) -> part; cumulative times, the parts do not nest in each other
    "imitation": [("sb3_crowd/dvl/dvl.py", "pretrain")],
    "validation": [("sb3_crowd/callbacks.py", "validate")],
    "checkpoints": [("sb3_crowd/callbacks.py", "save_checkpoint")],
    "action selection": [("stable_baselines3/common/off_policy_algorithm.py", "_sample_action")],
    "env stepping": [("sb3_crowd/vec_env.py", "step_wait")],
    "gradient updates": [("sb3_crowd/dvl/dvl.py", "train")],
}


def cumulative(stats: pstats.Stats, file_suffix: str, func: str) -> float:
    return sum(
        ct
        for (f, _, name), (_, _, _, ct, _) in stats.stats.items()
        if name == func and f.replace(os.sep, "/").endswith(file_suffix)
    )


def forward_split(repeats: int = 20) -> dict:
    """Seconds per forward pass of each SARL module on a 32 x 81 lookahead batch."""
    import torch as th

    from sb3_crowd import DVL
    from sb3_crowd.state import observation_joint_state, self_state
    from sb3_crowd.vec_env import make_crowd_vec_env

    env = make_crowd_vec_env("CrowdNav/CircleCrossing-v0", n_envs=32, seed=0)
    model = DVL("SARLPolicy", env, il_episodes=0, seed=0)
    obs = model.policy.obs_to_tensor(env.reset())[0]
    with th.no_grad():
        nxt = model.policy.lookahead(obs)["next_obs"]
        vnet = model.policy.value_net
        ext = vnet.features_extractor
        state = observation_joint_state(nxt, ext.humans_key, ext.holonomic, ext.local_map)
        e = ext.embedding(state)
        pair = th.cat([e, e.mean(dim=1, keepdim=True).expand_as(e)], dim=2)
        features = ext(nxt)
        planning = vnet.planning

        def timed(fn):
            fn()
            start = time.perf_counter()
            for _ in range(repeats):
                fn()
            return (time.perf_counter() - start) / repeats

        parts = {
            "joint state transform": timed(
                lambda: (
                    observation_joint_state(nxt, ext.humans_key, ext.holonomic),
                    self_state(nxt["robot"], ext.holonomic),
                )
            ),
            "φ_e embedding": timed(lambda: ext.embedding(state)),
            "ψ_h interaction": timed(lambda: ext.interaction(e)),
            "ψ_α attention": timed(lambda: ext.attention(pair)),
            "f_v planning": timed(lambda: planning(features)),
        }
        whole = timed(lambda: vnet(nxt))
    return dict(batch=f"{state.shape[0]} states x {state.shape[1]} humans", whole_s=whole, parts_s=parts)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--validations", type=int, default=2, help="validation intervals to run (2)")
    parser.add_argument("--il-episodes", type=int, default=None, help="demonstrations (the recipe's 1,000)")
    parser.add_argument("--results", default="results")
    parser.add_argument("--note", default="", help="a sentence on the machine's load, for the report")
    args = parser.parse_args(argv)

    import torch as th

    from sb3_crowd.training import VALIDATIONS_PER_RUN, load_hyperparameters, train

    th.set_num_threads(1)
    env_id = "CrowdNav/CircleCrossing-v0"
    recipe = load_hyperparameters("dvl", env_id, None, None, policy="sarl")
    val_freq = int(float(recipe["n_timesteps"])) // VALIDATIONS_PER_RUN
    overrides = {"n_timesteps": val_freq * args.validations}
    if args.il_episodes is not None:
        overrides["il_episodes"] = args.il_episodes
    with tempfile.TemporaryDirectory() as out:
        profiler = cProfile.Profile()
        start = time.perf_counter()
        profiler.enable()
        train(
            "dvl",
            "sarl",
            env_id,
            out,
            seed=0,
            threads=1,
            progress_bar=False,
            overrides=overrides,
            val_freq=val_freq,
            verbose=0,
        )
        profiler.disable()
        total = time.perf_counter() - start
    stats = pstats.Stats(profiler)
    seconds = {part: sum(cumulative(stats, f, fn) for f, fn in keys) for part, keys in PARTS.items()}
    seconds["rest (SB3 loop, buffer writes, logging, set-up)"] = total - sum(seconds.values())
    forward = forward_split()
    result = dict(
        env=env_id,
        recipe_val_freq=val_freq,
        validations=args.validations,
        il_episodes=overrides.get("il_episodes", recipe["il_episodes"]),
        n_envs=recipe["n_envs"],
        total_s=total,
        seconds=seconds,
        fractions={k: v / total for k, v in seconds.items()},
        forward=forward,
        note=args.note,
    )
    os.makedirs(args.results, exist_ok=True)
    with open(os.path.join(args.results, "dvl_profile.json"), "w") as f:
        json.dump(result, f, indent=1)
    cmd = (
        "python benchmarks/profile_dvl.py"
        + (f" --validations {args.validations}" if args.validations != 2 else "")
        + (f" --il-episodes {args.il_episodes}" if args.il_episodes is not None else "")
    )
    lines = [
        "# Where a default SARL training run spends its time",
        "",
        f"Command: `{cmd}`",
        "",
        f"The default recipe (zoo_configs/dvl.yml, {recipe['n_envs']} batched worlds, {env_id}) under cProfile: "
        f"{result['il_episodes']} ORCA demonstrations, then {args.validations} validation intervals of "
        f"{val_freq} env steps (the full run's 120,000 / 16), each ending with a validation on 500 val cases "
        f"and a checkpoint. One process, torch single-threaded. {total:.0f} s in all."
        + (f" {args.note}" if args.note else ""),
        "",
        "| part | share of wall-clock | share after imitation (what repeats every interval) | seconds |",
        "|---|---|---|---|",
    ]
    rl = total - seconds["imitation"]
    for k, v in sorted(seconds.items(), key=lambda kv: -kv[1]):
        after = "–" if k == "imitation" else f"{v / rl:.0%}"
        lines.append(f"| {k} | {v / total:.0%} | {after} | {v:.1f} |")
    fw = forward["parts_s"]
    lines += [
        "",
        f"One forward pass of the SARL value network on a lookahead batch ({forward['batch']}): "
        f"{forward['whole_s'] * 1e3:.1f} ms in all; by module (timed alone):",
        "",
        "| module | ms | share of the sum |",
        "|---|---|---|",
    ]
    for k, v in fw.items():
        lines.append(f"| {k} | {v * 1e3:.1f} | {v / sum(fw.values()):.0%} |")
    lines.append("")
    with open(os.path.join(args.results, "dvl_profile.md"), "w") as f:
        f.write("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
