"""Which model a default SARL run should end with, and when it should stop: decided without the test cases.

The test cases are for reporting only, so this study judges every selection and stopping rule on
a **development split**: 500 cases of the train split's scene generator far beyond any case a
training run draws (``DEV_FIRST_CASE``), from seeds no run trains on. Validation (the val split,
cases 0-499, as in every run) and the confirmation pass (val cases 500-999) are what the rules
may look at; the development split only says how good the model each rule picked is.

    python benchmarks/selection_study.py train --setting invisible --seeds 100 101 102
    python benchmarks/selection_study.py rules --setting invisible --seeds 100 101 102

``train`` runs the default recipe (``sb3_crowd.training.train``, as ``sb3-crowd train --algo dvl
--policy sarl``) with a snapshot of every validated model, one seed at a time, resumable (a
finished seed is skipped, a killed one resumes from its checkpoint). Stopping early does not
change a run before it stops (the schedules are set by the full budget), so one full run per seed
shows every stopping rule: a rule that stops after validation *i* ends with the wall-clock of
that point. ``rules`` replays every rule on each seed's validation curve, evaluates the model it
picks on the development split (cached), and writes ``results/selection_study.{md,json}``.

``cost`` asks what cheaper validation buys (:data:`COST_RULES`: every second validation, the
first 250 val cases): skipping a validation does not change training either, so the same full
runs show each schedule's time to quality and final model, judged on the development split::

    python benchmarks/selection_study.py cost --setting visible --seeds 120 121 122 123 --root runs/vis_cost --factor 8
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

from sb3_crowd.paper import SARL_LINE, line_misses
from sb3_crowd.reproduce import SETTINGS, label, learned_methods

#: The development split: train-split scenes this far on are never drawn by a training run (a run
#: of the default recipe draws a few thousand; the split has 2**32 - 2001).
DEV_FIRST_CASE = 2**31
DEV_CASES = 500
#: Val cases the confirmation pass adds: 500-999, after the 500 every validation runs.
CONFIRM_FIRST_CASE, CONFIRM_CASES = 500, 500


def run_dir(root: str, setting: str, seed: int) -> str:
    return os.path.join(root, f"{setting}_s{seed}")


def train_seeds(
    setting: str, seeds: list, root: str, threads: int, overrides: dict = None, policy: str = "sarl"
) -> None:
    """Train the default recipe of ``policy`` (a method; with ``overrides``, a candidate's changes)
    on each seed into ``root``."""
    from sb3_crowd.training import train

    for seed in seeds:
        out = run_dir(root, setting, seed)
        if os.path.exists(os.path.join(out, "summary.json")):
            print(f"{out}: done", flush=True)
            continue
        started = time.perf_counter()
        train(
            "dvl",
            policy,
            SETTINGS[setting],
            out,
            seed=seed,
            threads=threads,
            progress_bar=False,
            snapshots=True,
            verbose=1,
            overrides=overrides or None,
        )
        print(f"{out}: trained in {time.perf_counter() - started:.0f} s", flush=True)


class Cache:
    """Evaluations of snapshots, kept in ``<run>/evals.json`` (a key per model, split and cases)."""

    def __init__(self, path: str):
        self.path = path
        self.data = json.load(open(path)) if os.path.exists(path) else {}

    def evaluate(
        self, model_path: str, env_id: str, split: str, first_case: int, cases: int, planning: float = None
    ) -> dict:
        """The model's metrics on ``cases`` cases of ``split``; with ``planning``, planning with that
        discomfort penalty factor (``set_planning_discomfort_factor``) instead of its own."""
        from sb3_crowd.evaluation import RESULT_KEYS, evaluate
        from sb3_crowd.models import load_model

        key = [os.path.basename(model_path), split, first_case, cases]
        key = json.dumps(key if planning is None else [*key, f"planning={planning}"])
        if key not in self.data:
            started = time.perf_counter()
            model = load_model(model_path)
            if planning is not None:
                model.policy.set_planning_discomfort_factor(planning)
            m = evaluate(model, env_id, cases, split=split, first_case=first_case, progress=False)
            self.data[key] = {k: m[k] for k in RESULT_KEYS} | {"eval_seconds": time.perf_counter() - started}
            with open(self.path + ".tmp", "w") as f:
                json.dump(self.data, f, indent=1)
            os.replace(self.path + ".tmp", self.path)
        return self.data[key]


def trained_runs(root: str, setting: str, seeds: list):
    """``(seed, run directory, its summary.json, its evaluation cache)`` of each seed's finished
    run under ``root``; a seed not trained yet is skipped with a message."""
    for seed in seeds:
        out = run_dir(root, setting, seed)
        path = os.path.join(out, "summary.json")
        if not os.path.exists(path):
            print(f"{out}: not trained yet, skipped", flush=True)
            continue
        yield seed, out, json.load(open(path)), Cache(os.path.join(out, "evals.json"))


def replay(history: list, rule: dict, confirm) -> tuple:
    """The point a rule selects on ``history``, the index of the validation it stops after and the
    number of models its confirmation pass re-validated, with the code a run uses
    (:func:`sb3_crowd.callbacks.stop_index`, :func:`~sb3_crowd.callbacks.confirmed_choice`).

    ``rule``: ``patience`` (``None``: run to the end) and ``confirm`` (0: off); ``confirm(point)``
    returns a point's metrics on the confirmation cases.
    """
    from sb3_crowd.callbacks import confirmed_choice, selection_score, stop_index

    stop = stop_index(history, rule["patience"])
    stop = len(history) - 1 if stop is None else stop
    seen = history[: stop + 1]
    if rule.get("last") or rule.get("average"):  # the average is of the last models
        return seen[-1], stop, 0
    if not rule["confirm"]:
        return max(seen, key=selection_score), stop, 0
    chosen, pooled = confirmed_choice(seen, confirm, rule["confirm"])
    return chosen, stop, len(pooled)


RULES = {
    "best of the whole run (today)": dict(patience=None, confirm=0),
    "patience 3": dict(patience=3, confirm=0),
    "patience 4": dict(patience=4, confirm=0),
    "patience 6": dict(patience=6, confirm=0),
    "whole run, confirm top 3": dict(patience=None, confirm=3),
    "patience 4, confirm top 3": dict(patience=4, confirm=3),
    "patience 6, confirm top 3": dict(patience=6, confirm=3),
    "last model": dict(patience=None, confirm=0, last=True),
    "weight average of the last 4 models": dict(patience=None, confirm=0, average=4),
}


def averaged_snapshot(out: str, points: list, k: int) -> str:
    """A model whose value network is the mean of the value networks of the ``k`` validated models
    ``points[-k:]`` (their snapshots), saved once as ``<run>/averaged_last<k>.zip``."""
    path = os.path.join(out, f"averaged_last{k}.zip")
    if not os.path.exists(path):
        from sb3_crowd.dvl import DVL

        models = [DVL.load(p["snapshot"], device="cpu") for p in points[-k:]]
        state = models[-1].policy.value_net.state_dict()
        for key, value in state.items():
            if value.dtype.is_floating_point:
                state[key] = sum(m.policy.value_net.state_dict()[key] for m in models) / len(models)
        models[-1].policy.value_net.load_state_dict(state)
        models[-1].save(path)
    return path


def study(setting: str, seeds: list, root: str, results: str, note: str = "") -> dict:
    from sb3_crowd.callbacks import selection_score

    env_id = SETTINGS[setting]
    line = SARL_LINE[setting]
    per_seed = {}
    for seed, out, summary, cache in trained_runs(root, setting, seeds):
        history = summary["history"]

        def confirm(point, cache=cache):
            return cache.evaluate(point["snapshot"], env_id, "val", CONFIRM_FIRST_CASE, CONFIRM_CASES)

        rows = {}
        for name, rule in RULES.items():
            chosen, stop, confirmed = replay(history, rule, confirm)
            model = averaged_snapshot(out, history, rule["average"]) if rule.get("average") else chosen["snapshot"]
            dev = cache.evaluate(model, env_id, "train", DEV_FIRST_CASE, DEV_CASES)
            ranked = sorted(history[: stop + 1], key=selection_score, reverse=True)
            confirm_s = sum(confirm(p)["eval_seconds"] for p in ranked[:confirmed])
            rows[name] = dict(
                model_step=chosen["timesteps"],
                stopped_at_step=history[stop]["timesteps"],
                wall_clock=history[stop]["wall_clock"] + confirm_s,
                cpu_time=history[stop]["cpu_time"] + confirm_s,
                dev=dev,
                meets=not line_misses(dev, line),
                misses=line_misses(dev, line),
            )
            print(
                f"seed {seed} {name:32s} step {chosen['timesteps']:>6d} stop {rows[name]['stopped_at_step']:>6d} "
                f"{rows[name]['wall_clock']:5.0f} s  dev {dev['success_rate']:.3f}/{dev['collision_rate']:.3f}/"
                f"{dev['nav_time']:.2f}/{dev['reward']:.3f} {'meets' if rows[name]['meets'] else 'misses'}",
                flush=True,
            )
        # time to quality: the first validation whose best model so far meets the line on dev
        quality, best = None, None
        for point in history:
            if best is None or selection_score(point) > selection_score(best):
                best = point
            dev = cache.evaluate(best["snapshot"], env_id, "train", DEV_FIRST_CASE, DEV_CASES)
            if not line_misses(dev, line):
                quality = dict(wall_clock=point["wall_clock"], cpu_time=point["cpu_time"], step=point["timesteps"])
                break
        per_seed[seed] = dict(
            wall_clock=summary["wall_clock_s"],
            cpu_time=history[-1]["cpu_time"],
            il_seconds=summary["pretrain_s"],
            validation_s=sum(p["validation_s"] for p in history),
            time_to_quality=quality,
            rows=rows,
        )
    report = dict(
        setting=setting,
        env=env_id,
        line=line,
        dev_split=dict(split="train", first_case=DEV_FIRST_CASE, cases=DEV_CASES),
        confirm_split=dict(split="val", first_case=CONFIRM_FIRST_CASE, cases=CONFIRM_CASES),
        command=f"python benchmarks/selection_study.py rules --setting {setting} --seeds {' '.join(map(str, seeds))}",
        train_command=f"python benchmarks/selection_study.py train --setting {setting} --seeds {' '.join(map(str, seeds))}",
        rules=RULES,
        note=note,
        seeds=per_seed,
    )
    os.makedirs(results, exist_ok=True)
    with open(os.path.join(results, f"selection_study_{setting}.json"), "w") as f:
        json.dump(report, f, indent=1)
    with open(os.path.join(results, f"selection_study_{setting}.md"), "w") as f:
        f.write(markdown(report))
    return report


def replanned_history(history: list, cache: "Cache", env_id: str, factor: float, patience: int, val_cases: int) -> list:
    """``history`` as validation would have seen it had every model planned with discomfort factor
    ``factor``: each point's val metrics re-measured on the same val cases (cached), up to the
    validation at which patience ``patience`` stops on that curve (the later ones a run would not
    have validated)."""
    from sb3_crowd.callbacks import stop_index
    from sb3_crowd.evaluation import VALIDATION_KEYS

    seen = []
    for point in history:
        m = cache.evaluate(point["snapshot"], env_id, "val", 0, val_cases, planning=factor)
        seen.append({**point, **{k: m[k] for k in VALIDATION_KEYS}})
        if stop_index(seen, patience) is not None:
            break
    return seen


def line_first_choice(seen: list, line: dict, discomfort_weight: float = None) -> dict:
    """The best point by :func:`~sb3_crowd.callbacks.selection_score` among those whose val metrics
    clear ``line``, or the best of all when none does: a run that held a model at the line on val
    ends with one. ``discomfort_weight``: a candidate score that also charges that weight times
    the val discomfort frequency (success + reward - weight x discomfort)."""
    from sb3_crowd.callbacks import best_point

    if discomfort_weight is None:
        return best_point(seen, "line_first", lambda point: line_misses(point, line))
    clear = [point for point in seen if not line_misses(point, line)] or seen
    return max(clear, key=lambda p: p["success_rate"] + p["reward"] - discomfort_weight * p["discomfort_freq"])


def compare(
    setting: str,
    seeds: list,
    roots: list,
    names: list,
    results: str,
    note: str = "",
    planning: list = None,
    select_planning: list = None,
    line_first: list = None,
    full_run: list = None,
    report_name: str = None,
    policy: str = "sarl",
    discomfort_weight: list = None,
) -> dict:
    """Candidate recipes side by side, paired by seed: each root's runs (one per seed, the same
    seeds), the model the default stopping rule picks (patience :data:`DEFAULT_PATIENCE`), judged
    on the development split. ``planning``: per candidate, ``None`` (the model as it was trained)
    or a discomfort penalty factor the picked model plans with at evaluation (the same runs can
    then be two candidates). ``select_planning``: per candidate, ``None`` (stop and select on the
    run's own validation curve) or a factor every validated model plans with while the stopping
    rule and the selection read the curve (:func:`replanned_history`). ``line_first``: the names
    of candidates that select with :func:`line_first_choice` instead of the score alone;
    ``full_run``: those that do not stop early (every validation of the run is a candidate);
    ``discomfort_weight``: per candidate, ``None`` or the weight a line-first candidate's score
    charges the val discomfort with (:func:`line_first_choice`). Writes
    ``results/<report_name>.{md,json}`` (default ``recipe_candidates_<setting>``)."""
    from sb3_crowd.training import DEFAULT_PATIENCE

    env_id = SETTINGS[setting]
    line = SARL_LINE[setting]
    rule = dict(patience=DEFAULT_PATIENCE, confirm=0)
    table = {}
    planning = list(planning or [None] * len(names))
    select_planning = list(select_planning or [None] * len(names))
    discomfort_weight = list(discomfort_weight or [None] * len(names))
    line_first_names, full_run_names = set(line_first or ()), set(full_run or ())
    for name, root, factor, select_factor, weight in zip(names, roots, planning, select_planning, discomfort_weight):
        by_line = name in line_first_names
        run_rule = dict(rule, patience=None) if name in full_run_names else rule
        for seed, out, summary, cache in trained_runs(root, setting, seeds):
            hyperparams = json.load(open(os.path.join(out, "hyperparameters.json")))
            history = summary["history"]
            if select_factor is not None:
                history = replanned_history(
                    history, cache, env_id, select_factor, run_rule["patience"], hyperparams["val_cases"]
                )
            chosen, stop, _ = replay(history, run_rule, None)
            if by_line:
                chosen = line_first_choice(history[: stop + 1], line, weight)

            def judge(point, cache=cache, factor=factor):
                return cache.evaluate(point["snapshot"], env_id, "train", DEV_FIRST_CASE, DEV_CASES, planning=factor)

            dev = judge(chosen)
            quality = first_quality(history[: stop + 1], judge, line)
            print(
                f"{name} seed {seed}: step {chosen['timesteps']}, dev {line_misses(dev, line) or 'meets'}; quality "
                + ("never" if quality is None else f"at {quality['cpu_time']:.0f} CPU s"),
                flush=True,
            )
            table.setdefault(name, {})[seed] = dict(
                root=root,
                planning_discomfort_factor_at_evaluation=factor,
                planning_discomfort_factor_at_selection=select_factor,
                line_first=by_line,
                discomfort_weight=weight,
                full_run=name in full_run_names,
                hyperparams=hyperparams,
                model_step=chosen["timesteps"],
                stopped_at_step=history[stop]["timesteps"],
                cpu_time=history[stop]["cpu_time"],
                wall_clock=history[stop]["wall_clock"],
                dev=dev,
                misses=line_misses(dev, line),
                time_to_quality=None
                if quality is None
                else dict(cpu_time=quality["cpu_time"], step=quality["timesteps"]),
            )
    report = dict(setting=setting, env=env_id, line=line, rule=rule, seeds=seeds, note=note, candidates=table)
    report["command"] = (
        f"python benchmarks/selection_study.py compare --setting {setting} --seeds {' '.join(map(str, seeds))} "
        f"--roots {' '.join(roots)} --names {' '.join(names)}"
        + "".join(
            f" --{flag} {' '.join('-' if f is None else str(f) for f in factors)}"
            for flag, factors in (
                ("planning", planning),
                ("select-planning", select_planning),
                ("discomfort-weight", discomfort_weight),
            )
            if any(f is not None for f in factors)
        )
        + "".join(
            f" --{flag} {' '.join(chosen)}"
            for flag, chosen in (("line-first", line_first), ("full-run", full_run))
            if chosen
        )
        + (f" --name {report_name}" if report_name else "")
        + (f" --policy {policy}" if policy != "sarl" else "")
    )
    # the visible line bounds the discomfort frequency too: then the tables show it
    with_discomfort = "discomfort_freq" in line
    lines = [
        f"# Candidate recipes for {label(policy)} ({setting}), paired by seed, judged on the development split",
        "",
        f"Command: `{report['command']}` (each root's runs: `python benchmarks/selection_study.py train "
        "--root ROOT --hyperparams ...`, the candidate's changes to the default recipe).",
        "",
        f"Each run's model is the one the default stopping rule picks (patience {DEFAULT_PATIENCE}, on the val "
        f"split); it is judged on {DEV_CASES} train-split scenes from case {DEV_FIRST_CASE} on, which no run "
        "draws. No test case is used. The line: " + ", ".join(f"{k} {op} {v}" for k, (op, v) in line.items()) + ".",
        "",
        "| candidate | seeds meeting the line on dev | mean dev success | mean dev collision | mean dev time (s) "
        + ("| mean dev discomfort " if with_discomfort else "")
        + "| mean dev reward | median CPU time to the stop (s) | time to quality: median CPU s | worst CPU s | never |",
        "|---|---|---|---|---|---|---|---|---|---|" + ("---|" if with_discomfort else ""),
    ]
    for name, rows in table.items():
        r = list(rows.values())
        ttq = quality_times(r)
        lines.append(
            f"| {name} | {sum(not x['misses'] for x in r)} / {len(r)} | "
            f"{statistics.mean(x['dev']['success_rate'] for x in r):.3f} | "
            f"{statistics.mean(x['dev']['collision_rate'] for x in r):.3f} | "
            f"{statistics.mean(x['dev']['nav_time'] for x in r):.2f} | "
            + (f"{statistics.mean(x['dev']['discomfort_freq'] for x in r):.3f} | " if with_discomfort else "")
            + f"{statistics.mean(x['dev']['reward'] for x in r):.3f} | "
            f"{statistics.median(x['cpu_time'] for x in r):.0f} | {statistics.median(ttq):.0f} | {max(ttq):.0f} | "
            f"{sum(x.get('time_to_quality', 0) is None for x in r)} |"
        )
    what = "success / collision / time" + (" / discomfort" if with_discomfort else "") + " / reward"
    lines += [
        "",
        "Time to quality: the CPU time of the first validation at which the best model so far (by the "
        "selection score, planning as the candidate's model is evaluated) meets the line on the development "
        "split; a seed that never does counts as its whole run.",
        "",
        f"| candidate | seed | model step | stopped at step | dev {what} | misses | time to quality (CPU s / env steps) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, rows in table.items():
        for seed, x in rows.items():
            d = x["dev"]
            discomfort = f"{d['discomfort_freq']:.3f} / " if with_discomfort else ""
            lines.append(
                f"| {name} | {seed} | {x['model_step']} | {x['stopped_at_step']} | {d['success_rate']:.3f} / "
                f"{d['collision_rate']:.3f} / {d['nav_time']:.2f} / {discomfort}{d['reward']:.3f} | "
                f"{'; '.join(x['misses']) or '-'} | {quality_text(x)} |"
            )
    lines += ["", "Each candidate's changes (its runs' `hyperparameters.json` against the first candidate's):", ""]
    base = next(iter(table.values()), {})
    base_hp = next(iter(base.values()))["hyperparams"] if base else {}
    for name, rows in table.items():
        hp = next(iter(rows.values()))["hyperparams"]
        diff = {k: hp.get(k) for k in sorted(set(hp) | set(base_hp)) if hp.get(k) != base_hp.get(k) and k != "seed"}
        first = next(iter(rows.values()))
        factor, select_factor = (first[f"planning_discomfort_factor_at_{k}"] for k in ("evaluation", "selection"))
        after = "" if factor is None else f"; the picked model evaluated planning with discomfort factor {factor}"
        if first["full_run"]:
            after = "; no early stop: every validation of the run a candidate" + after
        if first["line_first"]:
            weight = first.get("discomfort_weight")
            score = "the score" if weight is None else f"success + reward - {weight:g} x discomfort"
            after = (
                f"; selection: the best by {score} among the val points that clear the line (else among all)" + after
            )
        if select_factor is not None:
            after = (
                f"; every validated model re-validated planning with discomfort factor {select_factor}, "
                "the stopping rule and the selection reading that curve" + after
            )
        lines.append(f"- {name}: {json.dumps(diff) if diff else 'the default recipe'}{after}")
    if note:
        lines += ["", f"Machine: {note}"]
    os.makedirs(results, exist_ok=True)
    report_name = report_name or f"recipe_candidates_{setting}"
    with open(os.path.join(results, f"{report_name}.json"), "w") as f:
        json.dump(report, f, indent=1)
    with open(os.path.join(results, f"{report_name}.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    print("\n".join(lines))
    return report


def quality_times(rows: list) -> list:
    """Each row's CPU time to quality, a row that never reached the line counted as its whole run
    (its CPU time to the stop)."""
    return [(x.get("time_to_quality") or {}).get("cpu_time", x["cpu_time"]) for x in rows]


def quality_text(row: dict) -> str:
    if "time_to_quality" not in row:  # a report written before time to quality was measured
        return "-"
    q = row["time_to_quality"]
    return "never" if q is None else f"{q['cpu_time']:.0f} / {q['step']}"


#: Cheaper validation schedules judged by ``cost``: validate every ``every``-th time of the run's
#: schedule (the first and the last validation always), on the first ``cases`` val cases.
COST_RULES = {
    "every validation, 500 val cases (today)": dict(every=1, cases=500),
    "every second validation, 500 val cases": dict(every=2, cases=500),
    "every validation, 250 val cases": dict(every=1, cases=250),
    "every second validation, 250 val cases": dict(every=2, cases=250),
}


def cheaper_history(history: list, every: int, cases: int, run_cases: int, revalidate, cpu_share: float) -> list:
    """``history`` as a run validating every ``every``-th time on ``cases`` of the val cases would
    have seen it: the points it validates (the first, every ``every``-th, the last), with their val
    metrics on the first ``cases`` cases (``revalidate(point, cases)``, unless ``cases`` is the run's
    own ``run_cases``), and each point's ``cpu_time`` counting only that schedule's validations.

    A validation's CPU seconds are taken as its wall-clock ``validation_s`` times ``cpu_share`` (the
    run's CPU time over its wall-clock), and as proportional to its number of cases (the worlds run
    as one batch, so the cost per world-step hardly depends on the batch size). Skipping a
    validation does not change training (the schedules are set by ``n_timesteps``), so the run's
    snapshots are the models the cheaper run would have validated."""
    from sb3_crowd.evaluation import VALIDATION_KEYS

    if every < 1 or not 0 < cases <= run_cases:
        raise ValueError(f"every must be >= 1 and cases in 1..{run_cases}, got every={every}, cases={cases}")
    last = len(history) - 1
    seen, run_spent, rule_spent = [], 0.0, 0.0
    for i, point in enumerate(history):
        cost = point["validation_s"] * cpu_share
        run_spent += cost
        if i % every and i != last:
            continue
        rule_spent += cost * cases / run_cases
        p = dict(point, cpu_time=point["cpu_time"] - run_spent + rule_spent)
        if cases != run_cases:
            m = revalidate(point, cases)
            p.update({k: m[k] for k in VALIDATION_KEYS})
        seen.append(p)
    return seen


def first_quality(seen: list, judge, line: dict):
    """The first point of ``seen`` at which the best model so far (by the selection score) meets
    ``line`` by ``judge(point)`` (its metrics on the development split), or ``None``."""
    from sb3_crowd.callbacks import selection_score

    best = None
    for point in seen:
        if best is None or selection_score(point) > selection_score(best):
            best = point
        if not line_misses(judge(best), line):
            return point
    return None


def validation_cost(setting: str, seeds: list, root: str, results: str, factor: float, note: str = "") -> dict:
    """Each of :data:`COST_RULES` replayed on full runs with snapshots (``train``; the recipe runs to
    the end): the model it ends with and its time to quality, judged on the development split, the
    model planning with discomfort factor ``factor`` (the recipe's final factor; ``None``: as
    trained). Writes ``results/validation_cost_<setting>.{md,json}``."""
    from sb3_crowd.callbacks import selection_score

    env_id = SETTINGS[setting]
    line = SARL_LINE[setting]
    per_seed = {}
    for seed, out, summary, cache in trained_runs(root, setting, seeds):
        history = summary["history"]
        run_cases = json.load(open(os.path.join(out, "hyperparameters.json")))["val_cases"]
        cpu_share = history[-1]["cpu_time"] / history[-1]["wall_clock"]

        def revalidate(point, cases, cache=cache):
            return cache.evaluate(point["snapshot"], env_id, "val", 0, cases)

        def judge(point, cache=cache):
            return cache.evaluate(point["snapshot"], env_id, "train", DEV_FIRST_CASE, DEV_CASES, planning=factor)

        rows = {}
        for name, rule in COST_RULES.items():
            seen = cheaper_history(history, rule["every"], rule["cases"], run_cases, revalidate, cpu_share)
            chosen = max(seen, key=selection_score)
            dev = judge(chosen)
            quality = first_quality(seen, judge, line)
            rows[name] = dict(
                validations=len(seen),
                validation_cpu_s=sum(p["validation_s"] for p in history) * cpu_share
                - (history[-1]["cpu_time"] - seen[-1]["cpu_time"]),
                cpu_time=seen[-1]["cpu_time"],
                model_step=chosen["timesteps"],
                dev=dev,
                misses=line_misses(dev, line),
                time_to_quality=None
                if quality is None
                else dict(cpu_time=quality["cpu_time"], step=quality["timesteps"]),
            )
            reached = "never" if quality is None else f"at {quality['cpu_time']:.0f} CPU s"
            print(
                f"seed {seed} {name:40s} step {chosen['timesteps']:>6d} dev {line_misses(dev, line) or 'meets'}; "
                f"quality {reached}",
                flush=True,
            )
        per_seed[seed] = dict(
            cpu_time=history[-1]["cpu_time"], il_seconds=summary["pretrain_s"], cpu_share=cpu_share, rows=rows
        )
    report = dict(
        setting=setting,
        env=env_id,
        line=line,
        planning_discomfort_factor=factor,
        dev_split=dict(split="train", first_case=DEV_FIRST_CASE, cases=DEV_CASES),
        rules=COST_RULES,
        command=f"python benchmarks/selection_study.py cost --setting {setting} --seeds {' '.join(map(str, seeds))} "
        f"--root {root}" + ("" if factor is None else f" --factor {factor:g}"),
        train_command=f"python benchmarks/selection_study.py train --setting {setting} "
        f"--seeds {' '.join(map(str, seeds))} --root {root}",
        note=note,
        seeds=per_seed,
    )
    os.makedirs(results, exist_ok=True)
    with open(os.path.join(results, f"validation_cost_{setting}.json"), "w") as f:
        json.dump(report, f, indent=1)
    text = cost_markdown(report)
    with open(os.path.join(results, f"validation_cost_{setting}.md"), "w") as f:
        f.write(text)
    print(text)
    return report


def cost_choice(report: dict) -> str:
    """The rule the recipe takes, by a rule fixed before the runs: of the rules whose final models
    meet the line on dev in at least as many seeds as today's, the one with the lowest median time
    to quality (a seed that never reaches the line counts as its whole run); today's on a tie."""
    seeds = report["seeds"].values()
    names = list(report["rules"])

    def meeting(name):
        return sum(not s["rows"][name]["misses"] for s in seeds)

    def median_ttq(name):
        rows = [s["rows"][name] for s in seeds]
        return statistics.median(
            r["time_to_quality"]["cpu_time"] if r["time_to_quality"] else r["cpu_time"] for r in rows
        )

    today = names[0]
    eligible = [n for n in names if meeting(n) >= meeting(today)]
    return min(eligible, key=lambda n: (median_ttq(n), n != today))


def cost_markdown(report: dict) -> str:
    seeds = report["seeds"]
    line = ", ".join(f"{k} {op} {v}" for k, (op, v) in report["line"].items())
    factor = report["planning_discomfort_factor"]
    planning = "" if factor is None else f", planning with discomfort factor {factor:g} (the recipe's final factor)"
    lines = [
        f"# Cheaper validation for SARL ({report['setting']}): what it buys, judged on a development split",
        "",
        f"Commands: `{report['train_command']}` (the default recipe, one seed at a time, a snapshot of every "
        f"validated model), then `{report['command']}`.",
        "",
        "No test case is used. Each rule validates fewer times (every second validation of the run's "
        "schedule, the first and the last always) or on fewer val cases (the first 250 of the 500), and "
        "selects the best of what it validated by the run's score (success rate + reward on val). Skipping "
        "a validation does not change training, so one full run per seed shows every rule: its models are "
        "the run's snapshots, its CPU time the run's with only its own validations counted (a "
        "validation's CPU seconds are its wall-clock times the run's CPU share, and proportional to its "
        "cases). The models are judged on the development split"
        f"{planning}: {report['dev_split']['cases']} train-split scenes from case "
        f"{report['dev_split']['first_case']} on, which no run draws. The line: {line}. Time to quality: "
        "the CPU time of the first validation at which the rule's best model so far meets the line there.",
        "",
        "| rule | validations | final model meets the line on dev | time to quality: median CPU s | worst CPU s "
        "| never | mean validation CPU s per run | mean dev success | mean dev time (s) | mean dev reward |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name in report["rules"]:
        rows = [s["rows"][name] for s in seeds.values() if name in s["rows"]]
        if not rows:
            continue
        reached = [r["time_to_quality"]["cpu_time"] for r in rows if r["time_to_quality"]]
        never = len(rows) - len(reached)
        # a seed that never reaches the line counts as its whole run, so the median does not flatter
        ttq = sorted(reached + [r["cpu_time"] for r in rows if not r["time_to_quality"]])
        lines.append(
            f"| {name} | {rows[0]['validations']} | {sum(not r['misses'] for r in rows)} / {len(rows)} | "
            f"{statistics.median(ttq):.0f} | {max(ttq):.0f} | {never} | "
            f"{statistics.mean(r['validation_cpu_s'] for r in rows):.0f} | "
            f"{statistics.mean(r['dev']['success_rate'] for r in rows):.3f} | "
            f"{statistics.mean(r['dev']['nav_time'] for r in rows):.2f} | "
            f"{statistics.mean(r['dev']['reward'] for r in rows):.3f} |"
        )
    if seeds:
        lines += [
            "",
            "The choice, by a rule fixed before the runs: of the rules whose final models meet the line on dev "
            "in at least as many seeds as today's, the lowest median time to quality (today's on a tie): "
            f"**{cost_choice(report)}**.",
        ]
    lines += [
        "",
        "Per seed (the final model's step; its dev success / collision / time / discomfort / reward; the "
        "time to quality, CPU s / env steps):",
        "",
        "| seed | rule | model step | dev metrics | misses | time to quality |",
        "|---|---|---|---|---|---|",
    ]
    for seed, s in seeds.items():
        for name, r in s["rows"].items():
            d, q = r["dev"], r["time_to_quality"]
            reached = "never" if q is None else f"{q['cpu_time']:.0f} / {q['step']}"
            lines.append(
                f"| {seed} | {name} | {r['model_step']} | {d['success_rate']:.3f} / {d['collision_rate']:.3f} / "
                f"{d['nav_time']:.2f} / {d['discomfort_freq']:.3f} / {d['reward']:.3f} | "
                f"{'; '.join(r['misses']) or '-'} | {reached} |"
            )
    if report.get("note"):
        lines += ["", f"Machine: {report['note']}"]
    return "\n".join(lines) + "\n"


def markdown(report: dict) -> str:
    seeds = report["seeds"]
    line = ", ".join(f"{k} {op} {v}" for k, (op, v) in report["line"].items())
    lines = [
        f"# Selection and stopping rules for SARL ({report['setting']}), judged on a development split",
        "",
        f"Commands: `{report['train_command']}` (the default recipe, one seed at a time, a snapshot of every "
        f"validated model), then `{report['command']}`.",
        "",
        "No test case is used here. The rules look at the validation curve (val cases 0-499, what every run "
        "validates on) and, for the confirmation pass, val cases 500-999. The model each rule picks is judged "
        f"on the development split: {report['dev_split']['cases']} train-split scenes from case "
        f"{report['dev_split']['first_case']} on, which no training run draws. The line: {line}.",
        "",
        "A rule with patience *p* stops after *p* validations in a row that did not improve the best (success "
        "rate + reward on val); its wall-clock is the run's at that validation, plus the confirmation pass. "
        "Stopping early does not change a run before it stops, so one full run per seed shows every rule.",
        "",
        "Wall-clock depends on what ran beside the runs (see the note below); CPU time is the "
        "process's CPU seconds, what a dedicated core would take for these single-threaded runs.",
        "",
        "| rule | seeds meeting the line on dev | median CPU time (s) | worst CPU time (s) | median wall-clock (s) | mean dev success | mean dev time (s) | mean dev reward |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name in report["rules"]:
        rows = [s["rows"][name] for s in seeds.values() if name in s["rows"]]
        if not rows:
            continue
        walls = [r["wall_clock"] for r in rows]
        cpus = [r["cpu_time"] for r in rows]
        lines.append(
            f"| {name} | {sum(r['meets'] for r in rows)} / {len(rows)} | {statistics.median(cpus):.0f} | "
            f"{max(cpus):.0f} | {statistics.median(walls):.0f} | "
            f"{statistics.mean(r['dev']['success_rate'] for r in rows):.3f} | "
            f"{statistics.mean(r['dev']['nav_time'] for r in rows):.2f} | "
            f"{statistics.mean(r['dev']['reward'] for r in rows):.3f} |"
        )
    lines += [
        "",
        "Time to quality: the first validation at which the best model so far meets the line on the "
        "development split (CPU s / wall-clock s / env steps); where the run's time went:",
        "",
        "| seed | time to quality | run CPU time (s) | run wall-clock (s) | imitation (s) | validations (s) |",
        "|---|---|---|---|---|---|",
    ]
    for seed, s in seeds.items():
        q = s["time_to_quality"]
        ttq = f"{q['cpu_time']:.0f} / {q['wall_clock']:.0f} / {q['step']}" if q else "never"
        lines.append(
            f"| {seed} | {ttq} | {s['cpu_time']:.0f} | {s['wall_clock']:.0f} | {s['il_seconds']:.0f} | "
            f"{s['validation_s']:.0f} |"
        )
    if report.get("note"):
        lines += ["", f"Machine: {report['note']}"]
    lines += ["", "Per seed (model's step; dev success / collision / time / reward; misses):", ""]
    lines += [
        "| seed | rule | model step | stopped at step | wall-clock (s) | dev metrics | misses |",
        "|---|---|---|---|---|---|---|",
    ]
    for seed, s in seeds.items():
        for name, r in s["rows"].items():
            d = r["dev"]
            lines.append(
                f"| {seed} | {name} | {r['model_step']} | {r['stopped_at_step']} | {r['wall_clock']:.0f} | "
                f"{d['success_rate']:.3f} / {d['collision_rate']:.3f} / {d['nav_time']:.2f} / {d['reward']:.3f} | "
                f"{'; '.join(r['misses']) or '-'} |"
            )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("phase", choices=["train", "rules", "compare", "cost"])
    parser.add_argument("--setting", choices=sorted(SETTINGS), default="invisible")
    parser.add_argument("--seeds", type=int, nargs="+", default=[100, 101, 102])
    parser.add_argument("--root", default="runs/selection")
    parser.add_argument("--roots", nargs="+", default=None, help="compare: each candidate's --root")
    parser.add_argument("--names", nargs="+", default=None, help="compare: each candidate's name")
    parser.add_argument(
        "--planning",
        nargs="+",
        default=None,
        help="compare: per candidate, '-' (as trained) or the discomfort penalty factor its model plans with",
    )
    parser.add_argument(
        "--select-planning",
        nargs="+",
        default=None,
        help="compare: per candidate, '-' or the discomfort factor every validated model plans with for the selection",
    )
    parser.add_argument(
        "--discomfort-weight",
        nargs="+",
        default=None,
        help="compare: per candidate, '-' or the weight a --line-first candidate's score charges val discomfort with",
    )
    parser.add_argument(
        "--line-first",
        nargs="+",
        default=None,
        metavar="NAME",
        help="compare: candidates that select the best val point clearing the line (else the best)",
    )
    parser.add_argument(
        "--full-run",
        nargs="+",
        default=None,
        metavar="NAME",
        help="compare: candidates that do not stop early (the best of the whole run)",
    )
    parser.add_argument(
        "--name", default=None, help="compare: the report's file name (default: recipe_candidates_<setting>)"
    )
    parser.add_argument("--policy", choices=learned_methods(), default="sarl", help="the method (train, compare)")
    parser.add_argument(
        "--factor",
        type=float,
        default=None,
        help="cost: the discomfort factor the judged models plan with (the recipe's final factor)",
    )
    parser.add_argument("--results", default="results")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--note", default="", help="what ran beside the training runs, for the report")
    parser.add_argument(
        "--hyperparams",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="train: a candidate recipe's changes, as for sb3-crowd train (use its own --root)",
    )
    args = parser.parse_args(argv)
    if args.phase == "train":
        from sb3_crowd.cli import _parse_kv

        overrides = dict(map(_parse_kv, args.hyperparams))
        train_seeds(args.setting, args.seeds, args.root, args.threads, overrides, args.policy)
    elif args.phase == "compare":
        if not args.roots or len(args.roots) != len(args.names or []):
            parser.error("compare needs --roots and as many --names")
        factors = {}
        for flag in ("planning", "select_planning", "discomfort_weight"):
            given = getattr(args, flag)
            if given is not None and len(given) != len(args.names):
                parser.error(f"--{flag.replace('_', '-')} needs one entry per candidate ('-': as trained)")
            factors[flag] = None if given is None else [None if p == "-" else float(p) for p in given]
        weighted = {n for n, w in zip(args.names, factors["discomfort_weight"] or []) if w is not None}
        if weighted - set(args.line_first or ()):
            parser.error("--discomfort-weight: only --line-first candidates take a weight")
        for flag in ("line_first", "full_run"):
            unknown = set(getattr(args, flag) or ()) - set(args.names)
            if unknown:
                parser.error(f"--{flag.replace('_', '-')} names no candidate: {', '.join(sorted(unknown))}")
        compare(
            args.setting,
            args.seeds,
            args.roots,
            args.names,
            args.results,
            args.note,
            **factors,
            line_first=args.line_first,
            full_run=args.full_run,
            report_name=args.name,
            policy=args.policy,
        )
    elif args.phase == "cost":
        validation_cost(args.setting, args.seeds, args.root, args.results, args.factor, args.note)
    else:
        study(args.setting, args.seeds, args.root, args.results, args.note)
    return 0


if __name__ == "__main__":
    sys.exit(main())
