"""Reproduce the paper's two results tables: every method on the same 500 reference test cases.

    sb3-crowd reproduce --setting both --use-shipped            # the shipped models (minutes)
    sb3-crowd reproduce --setting invisible --train --seeds 0 1 2 --out results

For each setting (``invisible``: ``CrowdNav/CircleCrossing-v0``, ``visible``:
``CrowdNav/CircleCrossingVisible-v0``) and each method (``orca``, ``cadrl``, ``lstm_rl``, ``sarl``,
``lm_sarl``) the policy is either the shipped model ``{method}-{setting}`` or trained here with
``sb3_crowd.training.train`` (the fast default recipe, one run per seed, resumable, model selection
on the validation cases), then evaluated with :func:`sb3_crowd.evaluation.evaluate`. Written to
``out``:

- ``table_invisible.md``, ``table_visible.md``: the paper's layout, ours beside the paper's number
  and the difference, whether each row is within the tolerance (:data:`TOLERANCE`), and the training
  wall-clock (with several seeds, mean ± std over them); then a table of each cell's 95% interval:
  over the cases for one seed (:func:`sb3_crowd.evaluation.intervals`), of the mean over the
  seeds for several (:func:`seed_intervals`);
- ``results.json``: ``{setting: {method: {success_rate, collision_rate, timeout_rate, nav_time,
  discomfort_freq, reward}}}`` (the mean over seeds when several were trained);
- ``results.csv`` (one line per setting, method and seed) and ``figures/reproduce_<metric>.png``
  (a bar plot per metric, ours against the paper);
- with ``variants`` (``linear``: constant-velocity lookahead; ``humans10``/``humans20``: the
  same models in larger crowds), ``table_<setting>_<variant>.md`` and ``results_variants.json``.
"""

from __future__ import annotations

import csv
import json
import os
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from sb3_crowd import evaluation
from sb3_crowd.evaluation import HEADLINE_KEYS, RESULT_KEYS, TABLE_KEYS
from sb3_crowd.paper import TABLE_INVISIBLE, TABLE_VISIBLE, TEST_EPISODES

SETTINGS = {"invisible": "CrowdNav/CircleCrossing-v0", "visible": "CrowdNav/CircleCrossingVisible-v0"}
#: The paper's ORCA rows (ORCA is the baseline, not a registered method).
PAPER_ORCA = {"invisible": TABLE_INVISIBLE["orca"], "visible": TABLE_VISIBLE["orca"]}


def learned_methods() -> tuple:
    """The learned methods of the tables: every registered method (:mod:`sb3_crowd.methods`), in
    registry order (the paper's row order for its four), but those that need obstacles (the
    tables' settings have none)."""
    from sb3_crowd.methods import methods

    return tuple(name for name, m in methods().items() if not m.needs_obstacles)


def table_methods() -> tuple:
    """The rows of the tables: ORCA, then :func:`learned_methods`."""
    return ("orca", *learned_methods())


def label(method: str) -> str:
    """A row's name in tables and plots (``"LM-SARL"``)."""
    if method == "orca":
        return "ORCA"
    from sb3_crowd.methods import get_method

    return get_method(method).label


def paper_row(setting: str, method: str) -> Dict[str, float]:
    """The paper's numbers of a row (``{}`` for a method the paper does not have)."""
    if method == "orca":
        return dict(PAPER_ORCA[setting])
    from sb3_crowd.methods import get_method

    return dict(get_method(method).paper_rows.get(setting, {}))


def __getattr__(name: str):
    # The row lists follow the registry, so they are computed when read.
    if name == "METHODS":
        return table_methods()
    if name == "LEARNED":
        return learned_methods()
    if name == "NAMES":
        return {m: label(m) for m in table_methods()}
    if name == "PAPER_TABLES":
        return {s: {m: paper_row(s, m) for m in table_methods()} for s in SETTINGS}
    raise AttributeError(f"module 'sb3_crowd.reproduce' has no attribute {name!r}")


#: ORCA robot's safety space per setting (m): the paper's visible ORCA row uses 0.1 m.
ORCA_SAFETY_SPACE = {"invisible": 0.0, "visible": 0.1}
#: The metrics of each result row: the registry's (:data:`sb3_crowd.evaluation.RESULT_KEYS`).
METRICS = RESULT_KEYS
#: How far ours may fall short of the paper's number and still reproduce it, per metric.
TOLERANCE_AMOUNTS = {"success_rate": 0.03, "collision_rate": 0.03, "nav_time": 0.5, "reward": 0.02}
#: The tolerance against the paper: (direction, amount); "-" (a metric whose higher is better)
#: means ours must be at least paper - amount, "+" (lower is better) at most paper + amount.
TOLERANCE = {
    k: ("-" if evaluation.METRICS[k].better == "higher" else "+", amount) for k, amount in TOLERANCE_AMOUNTS.items()
}
#: Evaluation variants beyond the paper's tables: env overrides on the same models.
VARIANTS = {"linear": dict(lookahead="linear"), "humans10": dict(human_num=10), "humans20": dict(human_num=20)}
VARIANT_TITLES = {
    "linear": 'constant-velocity lookahead (`lookahead="linear"`, deployable)',
    "humans10": "10 humans (models trained on 5; CADRL on 1)",
    "humans20": "20 humans (models trained on 5; CADRL on 1)",
}


def settings_of(setting: str) -> List[str]:
    if setting == "both":
        return list(SETTINGS)
    if setting not in SETTINGS:
        raise ValueError(f"unknown setting {setting!r} (choose from {sorted(SETTINGS)} or 'both')")
    return [setting]


def within_tolerance(metrics: Dict[str, Any], paper: Dict[str, float]) -> Dict[str, bool]:
    """Per metric of :data:`TOLERANCE` that the paper reports: is ours at least as good as the paper
    within the tolerance (``{}`` for a method the paper does not have)."""
    ok = {}
    for key, (direction, amount) in TOLERANCE.items():
        if key not in paper:
            continue
        ours = metrics.get(key)
        if ours is None:
            ok[key] = False
        elif direction == "-":
            ok[key] = ours >= paper[key] - amount - 1e-12
        else:
            ok[key] = ours <= paper[key] + amount + 1e-12
    return ok


def run_dir(runs_dir: str, setting: str, method: str, seed: int) -> str:
    return os.path.join(runs_dir, f"{setting}_{method}_s{seed}")


#: The file in ``out`` that keeps each trained seed's row (its test metrics, val point, recipe,
#: wall-clock and env steps), so a study over many seeds outlives its run directories and can be
#: spread over sessions: ``{setting: {method: {seed: row}}}``.
SEED_ROWS = "seed_rows.json"


def recipe_entry(setting: str, method: str, overrides: Optional[Dict[str, Any]] = None) -> Dict[str, Any]:
    """The recipe a seed of ``method`` trains with in ``setting``: its YAML entry with ``overrides``
    and the stopping rule of ``sb3-crowd train`` (``patience``). A recorded row is kept in place of
    a gone run only when this is unchanged."""
    from sb3_crowd.hyperparams import load_entry
    from sb3_crowd.training import recipe_patience

    entry = load_entry("dvl", SETTINGS[setting], None, overrides, method=method)
    entry["patience"] = recipe_patience("dvl", method, SETTINGS[setting], overrides=overrides)
    return json.loads(json.dumps(entry, sort_keys=True, default=str))


def recorded_rows(out: str) -> Dict[str, Any]:
    """``out``'s :data:`SEED_ROWS` (empty when there is none)."""
    path = os.path.join(out, SEED_ROWS)
    return json.load(open(path)) if os.path.exists(path) else {}


def _record(out: str, setting: str, method: str, seed: int, row: Dict[str, Any]) -> None:
    """Add one seed's row to ``out``'s :data:`SEED_ROWS`, under a lock: two studies of different
    methods may share ``out``."""
    import fcntl

    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, SEED_ROWS + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        rows = recorded_rows(out)
        rows.setdefault(setting, {}).setdefault(method, {})[str(seed)] = row
        tmp = os.path.join(out, SEED_ROWS + ".tmp")
        with open(tmp, "w") as f:
            json.dump(rows, f, indent=1, sort_keys=True)
            f.write("\n")
        os.replace(tmp, os.path.join(out, SEED_ROWS))


def learned_models(
    setting: str,
    method: str,
    source: str,
    runs_dir: str,
    seeds: Sequence[int],
    overrides: Optional[Dict[str, Any]],
    progress: bool,
    train_kwargs: Optional[Dict[str, Any]] = None,
    recorded: Optional[Dict[str, Any]] = None,
) -> List[Dict[str, Any]]:
    """One entry per seed: ``{"seed", "path", "train_seconds"}`` (trained now if ``source="train"``;
    with ``train_kwargs``' ``patience`` unset, the stopping rule of ``sb3-crowd train``).

    ``recorded``: ``{seed: row}`` of seeds trained before (:data:`SEED_ROWS`); a seed whose run
    directory holds no run but whose row has this recipe (:func:`recipe_entry`) is not trained
    again: its entry is the row itself (``"kept": True``, ``path`` ``None``)."""
    from sb3_crowd.models import PRETRAINED_DIR

    if source == "shipped":
        path = PRETRAINED_DIR / f"{method}-{setting}.zip"
        if not path.is_file():
            raise FileNotFoundError(f"no shipped model {path.name} (train it: sb3-crowd reproduce --train)")
        meta = path.with_suffix(".json")
        info = json.load(open(meta)) if meta.is_file() else {}
        return [dict(seed=info.get("seed"), path=str(path), train_seconds=info.get("wall_clock_s"))]
    from sb3_crowd.training import recipe_patience, train

    kwargs = dict(train_kwargs or {})
    # the stopping rule of `sb3-crowd train`, so each row is what a default run of today's recipe gives
    kwargs.setdefault("patience", recipe_patience("dvl", method, SETTINGS[setting], overrides=overrides))
    recipe = recipe_entry(setting, method, overrides) if recorded else None
    out = []
    for seed in seeds:
        d = run_dir(runs_dir, setting, method, seed)
        summary_path = os.path.join(d, "summary.json")
        row = (recorded or {}).get(str(seed))
        if not os.path.exists(d) and row is not None and row.get("recipe") == recipe:
            if progress:
                print(f"{setting} {label(method)} seed {seed}: kept from {SEED_ROWS} (its run directory is gone)")
            out.append(dict(row, kept=True, path=None))
            continue
        if not os.path.exists(summary_path):  # resumable: a killed run continues from its checkpoint
            train(
                "dvl",
                method,
                SETTINGS[setting],
                d,
                seed=seed,
                threads=1,
                progress_bar=progress,
                overrides=overrides,
                verbose=int(progress),
                **kwargs,
            )
        summary = json.load(open(summary_path))
        out.append(
            dict(
                seed=seed,
                path=os.path.join(d, "model.zip"),
                train_seconds=summary["wall_clock_s"],
                timesteps=summary.get("timesteps"),
                val={k: summary["selected"][k] for k in METRICS if k in summary["selected"]},
            )
        )
    return out


def val_choice(runs: Sequence[str]) -> Tuple[str, List[Dict[str, Any]]]:
    """The run whose selected model (``model.zip``) scored best on the val split, and every run's
    val point: ``(run, [{"run", "seed", "score", "success_rate", "reward", ...}, ...])``.

    Each run's ``summary.json`` keeps the val metrics of the model it ended with (after a final
    planning factor, when its recipe has one); they are ordered by
    :func:`sb3_crowd.callbacks.selection_score`, the rule that chose each run's model among its own
    validations. A tie goes to the first run given. The test cases play no part."""
    from sb3_crowd.callbacks import selection_score

    if not runs:
        raise ValueError("no runs to choose from")
    points = []
    for run in runs:
        path = os.path.join(run, "summary.json")
        if not os.path.exists(path):
            raise FileNotFoundError(f"{run} has no summary.json: the run has not finished")
        summary = json.load(open(path))
        val = {k: summary["selected"][k] for k in METRICS if k in summary["selected"]}
        points.append(dict(run=os.path.normpath(run), seed=summary.get("seed"), score=selection_score(val)[0], **val))
    return _best(points)["run"], points


SCORE_CHOICE = "val split: the best selection score of the seeds' models"
LINE_FIRST_CHOICE = (
    "val split: the best selection score among the seeds' models at the paper's target on val (else of all)"
)


def _best(points: List[Dict[str, Any]], selection: str = "score", misses=None) -> Dict[str, Any]:
    """The val point :func:`sb3_crowd.callbacks.best_point` keeps by ``selection`` (the rule that
    chose each run's model among its validations); a tie goes to the first."""
    from sb3_crowd.callbacks import best_point

    return best_point(points, selection, misses)


def _recorded_rule(rows: Dict[str, Any], method: str, setting: str) -> tuple:
    """The ``(selection, misses)`` of the recipe the recorded rows were trained with (rows are kept
    for one recipe only): ``line_first`` (``line_first_comfort``) then ships the best seed on val
    among those at the paper's target there, as each run kept its best validation."""
    from sb3_crowd.training import selection_rule, validation_env_kwargs

    recipe = next(iter(rows.values()), {}).get("recipe") or {}
    world = validation_env_kwargs(recipe.get("env_kwargs") or {}) if not recipe.get("val_crowds") else None
    return selection_rule(recipe.get("selection", "score"), method, SETTINGS[setting], world)


def ship(
    run: str,
    method: str,
    setting: str,
    dest: Optional[str] = None,
    variant: Optional[str] = None,
    candidates: Optional[List[Dict[str, Any]]] = None,
    chosen_on: str = SCORE_CHOICE,
) -> str:
    """Copy a training run's selected model into the package's shipped models (for maintainers).

    Writes ``{method}-{setting}.zip`` and ``{method}-{setting}.json`` (the run's seed, wall-clock,
    CPU time, env steps and directory) to ``dest`` (default ``sb3_crowd/pretrained/``); with a
    ``variant`` (:data:`sb3_crowd.models.SHIPPED_VARIANTS`), ``{method}-{setting}-{variant}.*``,
    whose run must have been trained with the variant's env kwargs. ``candidates``: the val points
    :func:`val_choice` chose the run among, kept in the metadata beside the run's recipe
    (its ``hyperparameters.json``), with ``chosen_on`` saying how.
    """
    import shutil

    from sb3_crowd.models import PRETRAINED_DIR, SHIPPED_VARIANTS

    if method not in learned_methods() or setting not in SETTINGS:
        raise ValueError(
            f"cannot ship {method!r}/{setting!r} (methods {list(learned_methods())}, settings {list(SETTINGS)})"
        )
    if variant is not None and variant not in SHIPPED_VARIANTS:
        raise ValueError(f"unknown variant {variant!r} (variants {sorted(SHIPPED_VARIANTS)})")
    summary = json.load(open(os.path.join(run, "summary.json")))
    hp_path = os.path.join(run, "hyperparameters.json")
    env_kwargs = (json.load(open(hp_path)).get("env_kwargs") if os.path.exists(hp_path) else None) or {}
    want = SHIPPED_VARIANTS[variant] if variant is not None else {}
    if {k: env_kwargs.get(k) for k in want} != want:
        raise ValueError(f"{run} was trained with env_kwargs {env_kwargs}; variant {variant!r} needs {want}")
    name = f"{method}-{setting}" + (f"-{variant}" if variant is not None else "")
    dest = str(dest or PRETRAINED_DIR)
    target = os.path.join(dest, f"{name}.zip")
    shutil.copyfile(os.path.join(run, "model.zip"), target)
    history = summary.get("history") or [{}]
    meta = dict(
        method=method,
        setting=setting,
        env=SETTINGS[setting],
        seed=summary.get("seed"),
        wall_clock_s=summary.get("wall_clock_s"),
        cpu_time_s=history[-1].get("cpu_time"),
        timesteps=summary.get("timesteps"),
        run=os.path.normpath(run),
        recipe=json.load(open(hp_path)) if os.path.exists(hp_path) else None,
    )
    if candidates is not None:
        meta.update(chosen_on=chosen_on, candidates=candidates)
    if variant is not None:
        meta.update(variant=variant, env_kwargs=env_kwargs)
    with open(os.path.join(dest, f"{name}.json"), "w") as f:
        json.dump(meta, f, indent=2)
        f.write("\n")
    return target


def evaluate_method(
    setting: str, method: str, model_path: Optional[str], episodes: int, progress: bool, **overrides: Any
) -> Dict[str, Any]:
    """The paper's metrics of one method (a model path, or ORCA when ``method == "orca"``)."""
    from sb3_crowd.evaluation import evaluate

    if method == "orca":
        from sb3_crowd.baselines import ORCAPolicy

        policy = ORCAPolicy(safety_space=ORCA_SAFETY_SPACE[setting])
        overrides = dict(overrides, action_type="velocity")
        overrides.pop("lookahead", None)  # ORCA does not look ahead
    else:
        from sb3_crowd.models import load_model

        policy = load_model(model_path)
    start = time.perf_counter()
    m = evaluate(policy, SETTINGS[setting], episodes, progress=progress, **overrides)
    seconds = time.perf_counter() - start
    cis = evaluation.intervals(m, METRICS)  # "<key>_ci": the 95% interval over the cases
    return {k: m[k] for k in METRICS} | cis | {"episodes": m["episodes"], "eval_seconds": seconds}


def mean_row(rows: List[Dict[str, Any]]) -> Dict[str, Any]:
    """The mean over seeds of each metric (``nav_time`` over the seeds that had successes)."""
    out = {}
    for key in METRICS:
        values = [r[key] for r in rows if r[key] is not None]
        out[key] = float(np.mean(values)) if values else None
    return out


def spread(rows: List[Dict[str, Any]], key: str) -> Optional[float]:
    values = [r[key] for r in rows if r[key] is not None]
    return float(np.std(values)) if len(values) > 1 else None


def ship_best(out: str, setting: str, method: str, seeds: Sequence[int], runs_dir: str) -> Optional[str]:
    """Ship the model of the seed whose recorded row (:data:`SEED_ROWS` in ``out``) is the best on
    the val split among ``seeds`` by the recipe's own ``selection`` (:func:`_recorded_rule`: the
    score, or with ``line_first`` the best score among the seeds at the paper's target on val; a
    tie goes to the first seed given), with every recorded seed's val point as its candidates. Returns the shipped
    path, or ``None`` when that seed's model is shipped already (its run directory may be gone: it
    was shipped when its row was recorded); then only the metadata's candidates are brought up to
    date. A ``FileNotFoundError`` when the best seed's run is gone and its model is not the shipped
    one. The test cases play no part."""
    from sb3_crowd.callbacks import selection_score
    from sb3_crowd.models import PRETRAINED_DIR

    rows = recorded_rows(out).get(setting, {}).get(method, {})
    points = []
    for seed in seeds:
        if str(seed) in rows:
            val = rows[str(seed)]["val"]
            run = os.path.normpath(run_dir(runs_dir, setting, method, seed))
            points.append(dict(run=run, seed=seed, score=selection_score(val)[0], **val))
    if not points:
        raise ValueError(f"no recorded {setting} {method} seeds among {list(seeds)} in {out}")
    selection, misses = _recorded_rule(rows, method, setting)
    best = _best(points, selection, misses)
    if os.path.exists(os.path.join(best["run"], "summary.json")):
        from sb3_crowd.callbacks import DISCOMFORT_SELECTION_WEIGHT

        comfort = LINE_FIRST_CHOICE.replace(
            "selection score", f"success + reward - {DISCOMFORT_SELECTION_WEIGHT:g} x discomfort"
        )
        chosen_on = dict(line_first=LINE_FIRST_CHOICE, line_first_comfort=comfort).get(selection, SCORE_CHOICE)
        return ship(best["run"], method, setting, candidates=points, chosen_on=chosen_on)
    meta_path = PRETRAINED_DIR / f"{method}-{setting}.json"
    meta = json.load(open(meta_path)) if meta_path.is_file() else {}
    if meta.get("seed") != best["seed"] or os.path.normpath(meta.get("run", "")) != best["run"]:
        raise FileNotFoundError(
            f"seed {best['seed']} is the best {setting} {method} on val, but its run {best['run']} is gone "
            f"and the shipped model is not it (shipped: seed {meta.get('seed')}, {meta.get('run')})"
        )
    meta["candidates"] = points
    with open(meta_path, "w") as f:
        json.dump(meta, f, indent=2)
        f.write("\n")
    return None


def _same_run(row: Optional[Dict[str, Any]], model: Dict[str, Any], episodes: int) -> bool:
    """Whether a recorded row is this finished run's evaluation on ``episodes`` test cases."""
    keys = ("train_seconds", "timesteps", "val")
    return row is not None and row.get("episodes") == episodes and all(row.get(k) == model.get(k) for k in keys)


def reproduce(
    setting: str = "both",
    episodes: int = TEST_EPISODES,
    source: str = "shipped",
    out: str = "results",
    runs_dir: str = "runs/reproduce",
    seeds: Sequence[int] = (0,),
    methods: Optional[Sequence[str]] = None,
    variants: Sequence[str] = (),
    overrides: Optional[Dict[str, Any]] = None,
    train_kwargs: Optional[Dict[str, Any]] = None,
    progress: bool = True,
    ship: bool = False,
) -> Dict[str, Any]:
    """Evaluate (and with ``source="train"`` first train) every method; write the tables.

    ``overrides``: hyperparameters replacing the YAML recipe's; ``train_kwargs``: passed to
    :func:`sb3_crowd.training.train` (``val_cases``, ``val_freq``, ...). Returns
    ``{setting: {method: {"mean": row, "seeds": [row, ...]}}}`` (``row``: metrics, seed, paths, times).

    With ``source="train"`` each seed's row is recorded in ``out/``:data:`SEED_ROWS` as soon as it
    is evaluated, and a later call keeps it when the run directory is gone (a study spread over
    sessions) or reuses it when the run is unchanged. ``ship``: after each seed, ship the method's
    model of the seed best on val so far (:func:`ship_best`)."""
    if source not in ("shipped", "train"):
        raise ValueError(f"source must be 'shipped' or 'train', got {source!r}")
    if ship and source != "train":
        raise ValueError("ship needs source='train'")
    every = table_methods()
    methods = every if methods is None else methods
    unknown = sorted(set(methods) - set(every))
    if unknown:
        raise ValueError(f"unknown method(s) {unknown} (choose from {list(every)})")
    bad = sorted(set(variants) - set(VARIANTS))
    if bad:
        raise ValueError(f"unknown variant(s) {bad} (choose from {sorted(VARIANTS)})")
    if int(episodes) < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    methods = [m for m in every if m in methods]
    os.makedirs(out, exist_ok=True)
    results: Dict[str, Any] = {}
    extra: Dict[str, Any] = {}
    started = time.perf_counter()
    for s in settings_of(setting):
        results[s] = {}
        for method in methods:
            recorded = recorded_rows(out).get(s, {}).get(method, {}) if source == "train" else None
            if method == "orca":
                models = iter([dict(seed=None, path=None, train_seconds=None)])
            elif source == "shipped":
                models = iter(learned_models(s, method, source, runs_dir, seeds, overrides, progress))
            else:  # a seed at a time: each is evaluated and recorded before the next trains
                models = (
                    learned_models(s, method, source, runs_dir, [x], overrides, progress, train_kwargs, recorded)[0]
                    for x in seeds
                )
            rows = []
            for model in models:
                if model.get("kept"):
                    rows.append(model)
                    if variants and progress:
                        print(f"  (no variants for seed {model['seed']}: its run directory is gone)")
                else:
                    prior = (recorded or {}).get(str(model["seed"]))
                    if method != "orca" and source == "train" and _same_run(prior, model, episodes):
                        row = prior | model
                    else:
                        row = evaluate_method(s, method, model["path"], episodes, progress) | model
                    if method != "orca" and source == "train":
                        row["recipe"] = recipe_entry(s, method, overrides)
                        _record(out, s, method, model["seed"], row)
                    rows.append(row)
                    for v in variants:
                        metrics = evaluate_method(s, method, model["path"], episodes, progress, **VARIANTS[v])
                        extra.setdefault(s, {}).setdefault(v, {}).setdefault(method, []).append(metrics | model)
                if ship and method != "orca":
                    done = [r["seed"] for r in rows]
                    shipped = ship_best(out, s, method, done, runs_dir)
                    if shipped and progress:
                        print(f"shipped {shipped} (the best on val of seeds {done})")
            results[s][method] = dict(mean=mean_row(rows), seeds=rows)
            if progress:
                print(f"{s} {label(method)}: {_brief(_shown(results[s][method]))}", flush=True)
    command = _command(setting, episodes, source, seeds, methods, variants, out, runs_dir)
    write_outputs(results, out, command, episodes, time.perf_counter() - started)
    if extra:
        write_variants(results, extra, out, command)
    return results


def _brief(m: Dict[str, Any]) -> str:
    """The headline metrics on one line: "success 0.990, collision 0.010, time 10.55, reward 0.338",
    each followed by its 95% interval when ``m`` has it ("success 0.990 [0.977, 0.996], ...")."""
    return ", ".join(
        f"{metric.label} {metric.format(m[k])}"
        + (f" {evaluation.format_interval(metric, m[f'{k}_ci'])}" if f"{k}_ci" in m else "")
        for k, metric in _metrics(HEADLINE_KEYS)
    )


def seed_intervals(rows: List[Dict[str, Any]]) -> Dict[str, Optional[List[float]]]:
    """``{"<key>_ci": [low, high]}``: the 95% interval of the mean over the seeds' rows of each
    metric (:func:`sb3_crowd.evaluation.seed_interval`, Student t over the seeds)."""
    return {f"{k}_ci": evaluation.seed_interval([r[k] for r in rows], rate=evaluation.METRICS[k].rate) for k in METRICS}


def _shown(entry: Dict[str, Any]) -> Dict[str, Any]:
    """What to print of a method: its one seed's row with the intervals over the cases, or with
    several seeds the mean over them with the interval of that mean over the seeds."""
    rows = entry["seeds"]
    return rows[0] if len(rows) == 1 else entry["mean"] | seed_intervals(rows)


def _interval_lines(by_method: Dict[str, Any], cols: List[tuple], episodes: int) -> List[str]:
    """A compact table of each cell's 95% interval: over the cases for a method with one run, over
    the seeds (of the mean, Student t) for a method with several."""
    rows = [(m, _shown(e)) for m, e in by_method.items()]
    if not all(f"{k}_ci" in r for _, r in rows for k, _, _ in cols):
        return []
    n_seeds = max(len(e["seeds"]) for e in by_method.values())
    head = (
        f"95% intervals over the {episodes} cases (Wilson for rates, BCa bootstrap for means; docs/evaluation.md):"
        if n_seeds == 1
        else f"95% intervals of the mean over the {n_seeds} training seeds (Student t over the seeds' values on "
        "these cases, rates clipped to [0, 1]; a method with one run, ORCA: over the "
        f"{episodes} cases, Wilson for rates, BCa bootstrap for means; docs/evaluation.md):"
    )
    lines = [
        head,
        "",
        "| method (95% interval) | " + " | ".join(c[1] for c in cols) + " |",
        "|---|" + "---|" * len(cols),
    ]
    for m, r in rows:
        cells = [evaluation.format_interval(evaluation.METRICS[k], r[f"{k}_ci"]) for k, _, _ in cols]
        lines.append(f"| {label(m)} | " + " | ".join(cells) + " |")
    return lines + [""]


def _metrics(keys) -> List[tuple]:
    return [(k, evaluation.METRICS[k]) for k in keys]


def _command(setting, episodes, source, seeds, methods, variants, out="results", runs_dir="runs/reproduce") -> str:
    cmd = f"sb3-crowd reproduce --setting {setting} --episodes {episodes} "
    cmd += "--use-shipped" if source == "shipped" else "--train --seeds " + " ".join(map(str, seeds))
    if source == "train" and os.path.normpath(runs_dir) != os.path.normpath("runs/reproduce"):
        cmd += f" --runs {runs_dir}"
    if os.path.normpath(out) != "results":
        cmd += f" --out {out}"
    if list(methods) != list(table_methods()):
        cmd += " --methods " + " ".join(methods)
    if variants:
        cmd += " --variants " + " ".join(variants)
    return cmd


def _cell(ours: Optional[float], paper: Optional[float], digits: int, sd: Optional[float] = None) -> str:
    if ours is None:
        return "n/a"
    text = f"{ours:.{digits}f}" + (f" ± {sd:.{digits}f}" if sd is not None else "")
    if paper is None:
        return text
    return f"{text} ({paper:.{digits}f}, {ours - paper:+.{digits}f})"


def _reported(setting: str) -> set:
    """The metrics the paper's table of ``setting`` reports."""
    return {k for m in table_methods() for k in paper_row(setting, m)}


def _column_keys(setting: str) -> List[str]:
    """The registry's table columns, less those the paper reports for another setting only (its
    Table I has no discomfort column: the invisible robot pays no discomfort penalty)."""
    here, anywhere = _reported(setting), set().union(*(_reported(s) for s in SETTINGS))
    return [k for k in TABLE_KEYS if k in here or k not in anywhere]


def _columns(setting: str) -> List[tuple]:
    """``(key, header, decimals)`` of the table columns of ``setting``."""
    return [(k, m.header, m.digits) for k, m in _metrics(_column_keys(setting))]


def _tolerance_text() -> str:
    """:data:`TOLERANCE` in words: "success ≥ paper − 0.03, ..., time ≤ paper + 0.5 s"."""
    parts = []
    for key, (direction, amount) in TOLERANCE.items():
        m = evaluation.METRICS[key]
        bound = "≥ paper −" if direction == "-" else "≤ paper +"
        parts.append(f"{m.label} {bound} {amount:g}" + (f" {m.unit}" if m.unit else ""))
    return ", ".join(parts)


def _ordering(results_s: Dict[str, Any]) -> str:
    """Does the paper's reward ordering hold among the evaluated methods it ranks
    (:attr:`sb3_crowd.methods.Method.paper_rank`; SARL and LM-SARL ahead of LSTM-RL ahead of CADRL):
    every method of a better rank ahead of every method of a worse one."""
    from sb3_crowd.methods import methods

    ranked = {name: m.paper_rank for name, m in methods().items() if m.paper_rank is not None}
    if not set(ranked) <= set(results_s):
        return f"Ordering: not all {len(ranked)} ranked learned methods were evaluated."
    have = {m: results_s[m]["mean"]["reward"] for m in ranked}
    ranks = sorted(set(ranked.values()))
    groups = [[m for m in ranked if ranked[m] == r] for r in ranks]
    holds = all(min(have[m] for m in better) > max(have[m] for m in worse) for better, worse in zip(groups, groups[1:]))
    claim = " > ".join(", ".join(label(m) for m in g) for g in groups)
    order = " > ".join(f"{label(m)} {r:.3f}" for m, r in sorted(have.items(), key=lambda kv: -kv[1]))
    return (
        f"Paper's reward ordering ({claim}): **{'holds' if holds else 'does not hold'}** "
        f"(ours, by mean reward: {order})."
    )


def _model_label(path: Optional[str]) -> Optional[str]:
    """A shipped model by its name, any other by its path relative to the working directory."""
    if path is None:
        return None
    from sb3_crowd.models import is_shipped

    return Path(path).stem if is_shipped(path) else os.path.relpath(path)


def write_outputs(results: Dict[str, Any], out: str, command: str, episodes: int, seconds: float) -> None:
    """``table_<setting>.md``, ``results.json``, ``results.csv`` and the bar plots."""
    with open(os.path.join(out, "results.json"), "w") as f:
        json.dump({s: {m: results[s][m]["mean"] for m in results[s]} for s in results}, f, indent=2)
        f.write("\n")
    with open(os.path.join(out, "results.csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["setting", "method", "seed", *METRICS, *(f"paper_{k}" for k in METRICS), "train_seconds", "model"])
        for s, by_method in results.items():
            paper = {m: paper_row(s, m) for m in by_method}
            for m, entry in by_method.items():
                for r in entry["seeds"]:
                    w.writerow(
                        [
                            s,
                            m,
                            r.get("seed"),
                            *(r[k] for k in METRICS),
                            *(paper[m].get(k) for k in METRICS),
                            r.get("train_seconds"),
                            _model_label(r.get("path")),
                        ]
                    )
    for s, by_method in results.items():
        paper = {m: paper_row(s, m) for m in by_method}
        cols = _columns(s)
        n_seeds = max(len(e["seeds"]) for e in by_method.values())
        lines = [
            f"# {'Table I' if s == 'invisible' else 'Table II'}: {s} robot ({SETTINGS[s]}), {episodes} reference test cases",
            "",
            f"Command: `{command}` ({seconds:.0f} s for this call, 2 shared CPU cores)."
            + (
                f" Each seed's row is recorded in `{SEED_ROWS}` when it is evaluated, and a later call reuses it: "
                "the seconds of this call leave out the trainings and evaluations of earlier ones, and a "
                "seed's training wall-clock is in the last column (each run on 1 thread)."
                if any("recipe" in r for e in by_method.values() for r in e["seeds"])
                else ""
            ),
            "",
            "Each cell: ours (paper, ours − paper)"
            + (f"; ours is the mean ± std over {n_seeds} training seeds" if n_seeds > 1 else "")
            + ". "
            f"Tolerance: {_tolerance_text()}.",
            "",
            "| method | " + " | ".join(c[1] for c in cols) + " | within tolerance | training wall-clock (s) |",
            "|---|" + "---|" * (len(cols) + 2),
        ]
        for m, entry in by_method.items():
            mean, rows = entry["mean"], entry["seeds"]
            cells = [_cell(mean[k], paper[m].get(k), d, spread(rows, k)) for k, _, d in cols]
            ok = within_tolerance(mean, paper[m])
            verdict = (
                "– (not in the paper)"
                if not ok
                else "yes"
                if all(ok.values())
                else "no: " + ", ".join(k for k, v in ok.items() if not v)
            )
            secs = [r["train_seconds"] for r in rows if r.get("train_seconds") is not None]
            train_s = " / ".join(f"{x:.0f}" for x in secs) if secs else ("–" if m == "orca" else "n/a")
            lines.append(f"| {label(m)} | " + " | ".join(cells) + f" | {verdict} | {train_s} |")
        lines += ["", _ordering(by_method), ""]
        if s == "visible" and "orca" in by_method:
            lines += [
                f"ORCA's robot uses a {ORCA_SAFETY_SPACE[s]} m safety space here (the paper's row); "
                "see docs/differences.md.",
                "",
            ]
        lines += _interval_lines(by_method, cols, episodes)
        with open(os.path.join(out, f"table_{s}.md"), "w") as f:
            f.write("\n".join(lines))
    plot_bars(results, os.path.join(out, "figures"))


def write_variants(results: Dict[str, Any], extra: Dict[str, Any], out: str, command: str) -> None:
    """``table_<setting>_<variant>.md`` (each beside the five-human, true-lookahead row) and JSON."""
    summary = {
        s: {v: {m: mean_row(rows) for m, rows in by_m.items()} for v, by_m in by_v.items()} for s, by_v in extra.items()
    }
    with open(os.path.join(out, "results_variants.json"), "w") as f:
        json.dump(summary, f, indent=2)
        f.write("\n")
    for s, by_v in summary.items():
        cols = _columns(s)
        for v, by_m in by_v.items():
            lines = [
                f"# {s} robot, {VARIANT_TITLES[v]}",
                "",
                f"Command: `{command}`.",
                "",
                "Each cell: this variant (the paper's setting with the same model, difference). "
                "No target: none of the paper's tables covers this.",
                "",
                "| method | " + " | ".join(c[1] for c in cols) + " |",
                "|---|" + "---|" * len(cols),
            ]
            for m, row in by_m.items():
                base = results[s][m]["mean"]
                lines.append(f"| {label(m)} | " + " | ".join(_cell(row[k], base[k], d) for k, _, d in cols) + " |")
            with open(os.path.join(out, f"table_{s}_{v}.md"), "w") as f:
                f.write("\n".join(lines) + "\n")


def plot_bars(results: Dict[str, Any], fig_dir: str) -> List[str]:
    """One bar plot per metric: ours against the paper, per setting and method."""
    from matplotlib.figure import Figure

    os.makedirs(fig_dir, exist_ok=True)
    paths = []
    for key in TABLE_KEYS:
        settings = [s for s in results if key in _column_keys(s)]
        if not settings:
            continue
        fig = Figure(figsize=(4.5 * len(settings), 3.4))
        axes = fig.subplots(1, len(settings), squeeze=False)[0]
        for ax, s in zip(axes, settings):
            methods = list(results[s])
            x = np.arange(len(methods))
            ours = [results[s][m]["mean"][key] or 0.0 for m in methods]
            err = [spread(results[s][m]["seeds"], key) or 0.0 for m in methods]
            paper = [paper_row(s, m).get(key, np.nan) for m in methods]
            ax.bar(x - 0.2, ours, 0.4, yerr=err, label="ours", color="#3b75af")
            ax.bar(x + 0.2, paper, 0.4, label="paper", color="#c8c8c8", edgecolor="#555555")
            ax.set_xticks(x, [label(m) for m in methods], fontsize=8)
            ax.set_title(f"{s}: {key.replace('_', ' ')}", fontsize=9)
            ax.grid(axis="y", alpha=0.3)
        axes[0].legend(fontsize=8)
        fig.tight_layout()
        path = os.path.join(fig_dir, f"reproduce_{key}.png")
        fig.savefig(path, dpi=90)
        paths.append(path)
    return paths
