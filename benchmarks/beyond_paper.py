"""Beyond the paper's world: the obstacle rows and the cross-human-model table.

Every step is an ``sb3-crowd`` command, run in a subprocess and written into the results next
to its numbers; a step whose output exists is reused, so the study resumes after a kill (a
killed training run resumes from its last checkpoint).

``obstacles``: on ``CrowdNav/CircleCrossingObstacles-v0`` (three random convex obstacles inside
the circle, humans blind to the robot), evaluate on the 500 test cases the ORCA robot (it sees
the obstacles) and the shipped SARL (trained on the paper's empty circle: it cannot see
obstacles, the ablation); with ``--train-obstacle-policy``, also train SARL+obstacles with the
default recipe and add its row. The ORCA row of ``CrowdNav/Corridor-v0`` is reported too. Writes ``results/obstacles.{json,md}``.

``cross``: SARL trained on ORCA humans (the shipped ``sarl-invisible``/``sarl-visible``) and on
social-force humans (trained here with ``--human-model social_force``), each tested on both human
models, in both settings of ``robot_visible``. Writes ``results/cross_human_model.{json,md}``.

``crowds``: SARL trained beyond the paper's training crowd, each with the default recipe, seed 0,
selected on the five-human val cases: on a unicycle robot (``kinematics="unicycle"``, tested on
the 500 test cases) and on crowds of 1-20 humans (``human_num=20, min_humans=1``), tested among 5,
10 and 20 humans next to the shipped SARL trained on five. Writes ``results/crowd_variants.{json,md}``.

``figures``: a trajectory figure and an animation of each new scenario (obstacles, corridor,
social-force humans) into ``results/figures/``.

    python benchmarks/beyond_paper.py obstacles cross figures

Model selection uses the val split only (the training runs' own validation); the 500 test cases
are evaluated once per row, for reporting.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import subprocess
import sys
import time

from sb3_crowd.models import SHIPPED_VARIANTS

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
OBSTACLE_ENV = "CrowdNav/CircleCrossingObstacles-v0"
CORRIDOR_ENV = "CrowdNav/Corridor-v0"
SETTING_ENV = {"invisible": "CrowdNav/CircleCrossing-v0", "visible": "CrowdNav/CircleCrossingVisible-v0"}
#: The obstacle-aware policy's goal on the obstacle scenario's test cases.
OBSTACLE_GOAL = dict(success_rate=(">=", 0.95), collision_rate=("<=", 0.03), cpu_s=("<=", 1200))
#: Validation of SARL+obstacles costs ~4x SARL's (5 humans + 17 obstacle edges attended in each
#: of the 81 lookahead states): 8 validations on 250 val cases instead of 16 on 500 keep the
#: selection inside the 20-minute budget.
#: SARL+obstacles sized for the 20-minute budget (set before training, not tuned on any split):
#: 40k env steps, 500 imitation episodes, 5 validations of 200 val cases, and the extractor attends
#: to the 6 nearest edges (11 entities per lookahead state instead of 22).
OBSTACLE_TRAIN_ARGS = (
    "--timesteps",
    "40000",
    "--val-cases",
    "200",
    "--val-freq",
    "8000",
    "--hyperparams",
    "il_episodes=500",
    "policy_kwargs=dict(features_extractor_kwargs=dict(nearest_segments=6))",
)
KEYS = ("success_rate", "collision_rate", "timeout_rate", "nav_time", "discomfort_freq", "reward", "min_dist")


def sb3_crowd(*args: str) -> list:
    return [sys.executable, "-m", "sb3_crowd.cli", *args]


def shown(cmd: list) -> str:
    """The command as a user types it."""
    return "sb3-crowd " + " ".join(shlex.quote(a) for a in cmd[3:])


#: Training runs' torch threads (``--threads``); evaluations always run with one.
TRAIN_THREADS = [1]


def run(cmd: list, log: str, threads: int = 1) -> float:
    """Run ``cmd`` with ``threads`` torch/BLAS threads; its output goes to ``log``. Returns its wall-clock."""
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads), MPLBACKEND="Agg")
    print("$", shown(cmd), flush=True)
    start = time.perf_counter()
    with open(log, "a") as f:
        subprocess.run(cmd, check=True, stdout=f, stderr=subprocess.STDOUT, env=env, cwd=ROOT)
    return time.perf_counter() - start


def train(runs: str, name: str, env_id: str, policy: str, *extra: str) -> dict:
    out = os.path.join(runs, name)
    cmd = sb3_crowd(
        "train",
        "--algo",
        "dvl",
        "--policy",
        policy,
        "--env",
        env_id,
        "--out",
        out,
        "--threads",
        str(TRAIN_THREADS[0]),
        "--no-progress",
    )
    cmd += list(extra)
    summary = os.path.join(out, "summary.json")
    if not os.path.exists(summary):
        os.makedirs(out, exist_ok=True)
        run(cmd, os.path.join(runs, name + ".log"), TRAIN_THREADS[0])
    with open(summary) as f:
        s = json.load(f)
    return dict(
        command=shown(cmd),
        model=os.path.join(out, "model.zip"),
        wall_clock_s=s["wall_clock_s"],
        # the single-threaded process's own CPU seconds up to its last validation: its wall-clock
        # on a core of its own, whatever shared the machine
        cpu_s=s["history"][-1]["cpu_time"] if s["history"] else None,
        pretrain_s=s["pretrain_s"],
        timesteps=s["timesteps"],
        stopped_early=bool(s.get("stopped_early")),
        selected_val=s["selected"],
    )


def evaluate(runs: str, name: str, model: str, env_id: str, *extra: str) -> dict:
    path = os.path.join(runs, "eval", name + ".json")
    cmd = sb3_crowd("eval", "--model", model, "--env", env_id, "--episodes", "500", "--no-progress", *extra)
    if not os.path.exists(path):
        os.makedirs(os.path.dirname(path), exist_ok=True)
        seconds = run([*cmd, "--json", path + ".tmp"], os.path.join(runs, "eval", name + ".log"))
        with open(path + ".tmp") as f:
            row = json.load(f)
        row["eval_seconds"] = seconds
        with open(path + ".tmp", "w") as f:
            json.dump(row, f, indent=1)
        os.replace(path + ".tmp", path)
    with open(path) as f:
        row = json.load(f)
    return dict(command=shown(cmd), **{k: row.get(k) for k in KEYS}, eval_seconds=row["eval_seconds"])


def provenance(model: str) -> str:
    """The run's ``provenance.txt`` (how a run that did not start from this script came to be in
    its folder, written by whoever put it there), as a sentence for the report, or nothing."""
    path = os.path.join(os.path.dirname(model), "provenance.txt")
    return open(path).read().strip() + " " if os.path.exists(path) else ""


def shipped_as(model: str, name: str) -> str:
    """The sentence "It is shipped as ``name``" when the package's model of that name is this file, else nothing."""
    from sb3_crowd.models import PRETRAINED_DIR

    shipped = PRETRAINED_DIR / f"{name}.zip"
    if shipped.exists() and open(shipped, "rb").read() == open(model, "rb").read():
        return f"It is shipped as `{name}` (the same file). "
    return ""


def val_curve(model: str) -> list:
    """The run's validation curve (its ``validation.jsonl``: the val split's five-human cases, on
    which every run is selected, or each of its ``val_crowds``) as report lines: where the selected
    model came from and what RL did after it."""
    path = os.path.join(os.path.dirname(model), "validation.jsonl")
    if not os.path.exists(path):
        return []
    points = [json.loads(line) for line in open(path) if line.strip()]

    def rates(p: dict) -> str:
        return f"{p['success_rate']:.3f} / {p['collision_rate']:.3f} / {p['timeout_rate']:.3f}"

    sizes = list(points[0].get("crowds") or {}) if points else []
    if sizes:
        cells = [f"{p['timesteps']}: " + ", ".join(rates(p["crowds"][n]) for n in sizes) for p in points]
        where = "the val cases at " + ", ".join(f"{n}" for n in sizes) + " humans, in that order"
    else:
        cells = [f"{p['timesteps']}: {rates(p)}" for p in points]
        where = "the five-human val cases"
    start = "the trained model it starts from" if _started_from(path) else "the imitation-only model"
    return [
        f"Its validation curve (env steps: success / collision / timeout on {where}; step 0 is {start}): "
        + "; ".join(cells)
        + ".",
        "",
    ]


def _started_from(validation_path: str) -> bool:
    settings = os.path.join(os.path.dirname(validation_path), "hyperparameters.json")
    return os.path.exists(settings) and "init_from" in json.load(open(settings))


def cell(value, digits=3) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def table(rows: list, first: str) -> list:
    lines = [
        f"| {first} | success | collision | timeout | time (s) | discomfort | reward | min. distance (m) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, m in rows:
        lines.append(
            f"| {label} | {cell(m['success_rate'])} | {cell(m['collision_rate'])} | {cell(m['timeout_rate'])} | "
            f"{cell(m['nav_time'], 2)} | {cell(m['discomfort_freq'])} | {cell(m['reward'], 4)} | {cell(m['min_dist'])} |"
        )
    return lines


def meets(m: dict, goal: dict) -> bool:
    for key, (op, bound) in goal.items():
        v = m.get(key)
        if v is None or (op == ">=" and v < bound) or (op == "<=" and v > bound):
            return False
    return True


#: What shared the machine, for the reports (``--note``); the default is the obstacle and
#: cross-human-model studies' own runs.
DEFAULT_NOTE = (
    "The obstacle and cross-human-model studies ran side by side (one process each) while other "
    "engineers' tests and benchmarks shared the machine (load average 4-5 on 2 cores), so wall-clock "
    "is inflated; CPU time, the single-threaded training process's own seconds, is what the run takes "
    "on a core of its own."
)
NOTE = [DEFAULT_NOTE]


def machine() -> str:
    threads = TRAIN_THREADS[0]
    how = (
        "every command ran with one torch thread"
        if threads == 1
        else f"training ran with {threads} torch threads, evaluations with one"
    )
    return (
        f"Machine: 2 CPU cores, no GPU; {how} (python {platform.python_version()}). {NOTE[0]} "
        "Training wall-clock counts imitation and validation."
    )


def write(results: str, name: str, doc: dict, lines: list) -> None:
    with open(os.path.join(results, name + ".json"), "w") as f:
        json.dump(doc, f, indent=1)
    with open(os.path.join(results, name + ".md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    print("wrote", os.path.join(results, name + ".md"))


def study_obstacles(runs: str, results: str, train_policy: bool = False) -> None:
    rows = {
        "ORCA robot": evaluate(runs, "obstacles_orca", "orca", OBSTACLE_ENV),
        "SARL (shipped sarl-invisible, blind to obstacles)": evaluate(
            runs, "obstacles_sarl_shipped", "sarl-invisible", OBSTACLE_ENV
        ),
    }
    trained = None
    if train_policy:
        trained = train(runs, "sarl_obstacles", OBSTACLE_ENV, "sarl_obstacles", *OBSTACLE_TRAIN_ARGS)
        rows["SARL+obstacles (trained here)"] = evaluate(
            runs, "obstacles_sarl_obstacles", trained["model"], OBSTACLE_ENV
        )
    corridor = {"ORCA robot": evaluate(runs, "corridor_orca", "orca", CORRIDOR_ENV)}
    lines = [
        f"# Static obstacles: `{OBSTACLE_ENV}`, 500 test cases",
        "",
        "Command: `python benchmarks/beyond_paper.py obstacles"
        + (" --train-obstacle-policy" if train_policy else "")
        + "` (each row's own command is listed below).",
        "",
        machine(),
        "",
        *table(list(rows.items()), "robot"),
        "",
    ]
    ok = None
    if trained is not None:
        ours = {**rows["SARL+obstacles (trained here)"], "cpu_s": trained["cpu_s"]}
        ok = meets(ours, OBSTACLE_GOAL)
        lines += [
            f"SARL+obstacles trained in {trained['wall_clock_s'] / 60:.1f} min wall-clock, "
            f"{(trained['cpu_s'] or 0) / 60:.1f} min CPU time ({trained['timesteps']} env steps; "
            f"imitation {trained['pretrain_s']:.0f} s), selected on the val cases (val success "
            f"{cell(trained['selected_val'].get('success_rate'))}). Goal: success >= 0.95, collision <= 0.03, "
            f"trained within 20 minutes (CPU time, see above): **{'met' if ok else 'not met'}**. "
            "One run, seed 0; its settings (`OBSTACLE_TRAIN_ARGS` in the script: 40k env steps, 500 "
            "imitation episodes, the 6 nearest edges) were set for the time budget before it ran and "
            "not tuned on any split." + (" " + provenance(trained["model"])).rstrip(),
            "",
        ]
    else:
        lines += [
            "SARL+obstacles (`--policy sarl_obstacles`) has no row yet: with the default recipe its "
            "lookahead attends over 22 entities (5 humans and 17 obstacle edges) in each of the 81 "
            "candidate states, about 4x SARL's work per decision, and a run of 120,000 env steps does "
            "not fit a 20-minute budget on this machine. `--train-obstacle-policy` trains and adds it.",
            "",
        ]
    lines += [
        f"## `{CORRIDOR_ENV}` (humans see the robot), 500 test cases",
        "",
        *table(list(corridor.items()), "robot"),
        "",
        "## Commands",
        "",
        *([f"- training: `{trained['command']}`"] if trained else []),
        *[f"- {label}: `{m['command']}`" for label, m in {**rows, "corridor ORCA": corridor["ORCA robot"]}.items()],
        "",
    ]
    write(
        results,
        "obstacles",
        dict(env=OBSTACLE_ENV, goal=OBSTACLE_GOAL, goal_met=ok, training=trained, rows=rows, corridor=corridor),
        lines,
    )


def study_cross(runs: str, results: str, settings=tuple(SETTING_ENV)) -> None:
    doc, lines = (
        {},
        [
            "# Cross-human-model table: trained on ORCA or social-force humans, tested on both",
            "",
            "Command: `python benchmarks/beyond_paper.py cross` (each row's own command is listed below).",
            "",
            machine()
            + " The ORCA-trained models are the shipped ones; the social-force models were trained here with the "
            "default recipe and `--human-model social_force`, selected on the val split (of social-force humans).",
            "",
        ],
    )
    commands = []
    for setting in settings:
        env_id = SETTING_ENV[setting]
        sf = train(runs, f"sarl_social_force_{setting}", env_id, "sarl", "--human-model", "social_force")
        commands.append(
            f"- training ({setting}, social force): `{sf['command']}` "
            f"({sf['wall_clock_s'] / 60:.1f} min wall-clock, {(sf['cpu_s'] or 0) / 60:.1f} min CPU time, "
            f"{sf['timesteps']} env steps)"
        )
        models = {"ORCA": f"sarl-{setting}", "social force": sf["model"]}
        rows = []
        for trained_on, model in models.items():
            for tested_on, human_model in (("ORCA", "orca"), ("social force", "social_force")):
                name = f"cross_{setting}_{trained_on.replace(' ', '_')}_on_{human_model}"
                m = evaluate(runs, name, model, env_id, "--human-model", human_model)
                rows.append((f"trained on {trained_on}, tested on {tested_on}", m))
                commands.append(f"- {setting}, trained on {trained_on}, tested on {tested_on}: `{m['command']}`")
        for human_model, label in (("orca", "ORCA"), ("social_force", "social force")):
            m = evaluate(
                runs,
                f"cross_{setting}_orca_robot_on_{human_model}",
                "orca",
                env_id,
                "--human-model",
                human_model,
                *(["--safety-space", "0.1"] if setting == "visible" else []),
            )
            rows.append((f"ORCA robot (reference), tested on {label}", m))
            commands.append(f"- {setting}, ORCA robot on {label}: `{m['command']}`")
        doc[setting] = dict(env=env_id, training=sf, rows=rows)
        lines += [f"## {setting.capitalize()} robot (`{env_id}`), 500 test cases", "", *table(rows, "SARL"), ""]
    lines += ["## Commands", "", *commands, ""]
    write(results, "cross_human_model", doc, lines)


#: SARL on a unicycle robot: success on the 500 test cases (invisible).
UNICYCLE_GOAL = dict(success_rate=(">=", 0.95))
#: SARL trained on crowds of 1-20 humans: success among 20 humans, per setting.
VARIED_GOAL = {"invisible": dict(success_rate=(">=", 0.80)), "visible": dict(success_rate=(">=", 0.95))}
#: The varied crowd's env kwargs (those of the shipped ``sarl-*-varied``), as --hyperparams YAML.
VARIED_KWARGS = "env_kwargs={" + ", ".join(f"{k}: {v}" for k, v in SHIPPED_VARIANTS["varied"].items()) + "}"
CROWD_SIZES = (5, 10, 20)


def unicycle_section(runs: str, lines: list, doc: dict, commands: list) -> None:
    """The unicycle robot's row, appended to the report's ``lines``, ``doc`` and ``commands``."""
    uni = train(
        runs,
        "sarl_unicycle_invisible",
        SETTING_ENV["invisible"],
        "sarl",
        "--hyperparams",
        "env_kwargs={kinematics: unicycle}",
    )
    uni_row = evaluate(runs, "unicycle_invisible", uni["model"], SETTING_ENV["invisible"])
    holo = evaluate(runs, "unicycle_reference_holonomic", "sarl-invisible", SETTING_ENV["invisible"])
    ok = meets(uni_row, UNICYCLE_GOAL)
    lines += [
        f'## A unicycle robot (`{SETTING_ENV["invisible"]}`, `kinematics="unicycle"`), 500 test cases',
        "",
        "The unicycle's 81 actions: stop, and 5 speeds times 16 rotations in [-π/4, π/4] per 0.25 s step "
        "(it turns, then drives along its new heading), as in the authors' code. Its imitation learning runs "
        "the holonomic ORCA robot's paths with the heading of motion as the robot's heading.",
        "",
        *table(
            [("SARL, unicycle (trained here)", uni_row), ("SARL, holonomic (shipped sarl-invisible)", holo)], "robot"
        ),
        "",
        f"Trained in {uni['wall_clock_s'] / 60:.1f} min wall-clock, {(uni['cpu_s'] or 0) / 60:.1f} min CPU time "
        f"({uni['timesteps']} env steps"
        + ("; it stopped early, after four validations without a better model" if uni["stopped_early"] else "")
        + "). "
        f"Goal: success >= 0.95: **{'met' if ok else 'not met'}**." + (" " + provenance(uni["model"])).rstrip(),
        "",
    ]
    commands += [f"- unicycle training: `{uni['command']}`", f"- unicycle test: `{uni_row['command']}`"]
    doc["unicycle"] = dict(goal=UNICYCLE_GOAL, goal_met=ok, training=uni, row=uni_row, holonomic=holo)


def study_crowds(
    runs: str,
    results: str,
    settings=tuple(SETTING_ENV),
    unicycle: bool = True,
    from_shipped: bool = False,
    val_crowds: tuple = (),
    tag: str = "",
) -> None:
    """Writes ``crowd_variants`` (the unicycle row and the varied crowds of ``settings``), or with
    ``unicycle=False`` (``--no-unicycle``) ``crowd_variants_<settings>``: the varied crowds only.
    ``from_shipped`` (``--from-shipped``): each varied run starts from the shipped five-human model
    of its setting (``--init-from sarl-<setting>``: a curriculum, five humans then 1-20) instead of
    ORCA imitation; the report is then ``..._from_shipped``. ``val_crowds`` (``--val-crowds 5 20``):
    each varied run validates on those crowd sizes (the recipe key ``val_crowds``) instead of the
    five-human val cases; the report is then ``..._val<sizes>``. ``tag`` (``--tag``): appended to
    the report's name, so a repeat of a study does not overwrite the report of a shipped model."""
    from sb3_crowd.paper import SARL_LINE, line_misses

    name = "crowd_variants" if unicycle else "crowd_variants_" + "_".join(settings)
    name += "_from_shipped" if from_shipped else ""
    crowds_tag = ("_val" + "_".join(str(c) for c in val_crowds)) if val_crowds else ""
    name += crowds_tag + tag
    lines = [
        "# SARL beyond the paper's training crowd: "
        + ("a unicycle robot, crowds of 1-20 humans" if unicycle else "crowds of 1-20 humans"),
        "",
        "Command: `python benchmarks/beyond_paper.py crowds"
        + (f" --settings {' '.join(settings)}".rstrip() if tuple(settings) != tuple(SETTING_ENV) else "")
        + ("" if unicycle else " --no-unicycle")
        + (" --from-shipped" if from_shipped else "")
        + (f" --val-crowds {' '.join(str(c) for c in val_crowds)}" if val_crowds else "")
        + (f" --threads {TRAIN_THREADS[0]}" if TRAIN_THREADS[0] != 1 else "")
        + (f" --tag {tag}" if tag else "")
        + "` (each row's own command is listed below).",
        "",
        machine().replace("The obstacle and cross-human-model studies ran", "The training runs ran"),
        "",
        "Each model: the default recipe (`zoo_configs/dvl.yml`), seed 0, one run, selected on the val split's "
        + (
            f"cases at {', '.join(str(c) for c in val_crowds)} humans pooled (`val_crowds`)"
            if val_crowds
            else "five-human cases (as every run)"
        )
        + "; the test cases are evaluated once per row, for reporting."
        + (
            " Each varied run starts from the shipped five-human model of its setting (`--init-from`), not "
            "from ORCA imitation: a curriculum, five humans first, then 1-20."
            if from_shipped
            else ""
        ),
        "",
    ]
    doc, commands = {}, []
    if unicycle:
        unicycle_section(runs, lines, doc, commands)
    for setting in settings:
        env_id = SETTING_ENV[setting]
        init = ("--init-from", f"sarl-{setting}") if from_shipped else ()
        run_name = f"sarl_varied_{setting}" + ("_from_shipped" if from_shipped else "") + crowds_tag
        crowds = (f"val_crowds=[{', '.join(str(c) for c in val_crowds)}]",) if val_crowds else ()
        varied = train(runs, run_name, env_id, "sarl", *init, "--hyperparams", VARIED_KWARGS, *crowds)
        commands.append(f"- varied crowd training ({setting}): `{varied['command']}`")
        rows, per_size = [], {}
        for size in CROWD_SIZES:
            for label, model in (
                ("1-20 humans (trained here)", varied["model"]),
                ("5 humans (shipped)", f"sarl-{setting}"),
            ):
                tag = "varied" if model == varied["model"] else "shipped"
                cached = f"crowd_{setting}_{tag}" + (
                    ("_from_shipped" if from_shipped else "") + crowds_tag if tag == "varied" else ""
                )
                m = evaluate(runs, f"{cached}_{size}", model, env_id, "--human-num", str(size))
                rows.append((f"{size} humans, trained on {label}", m))
                per_size[f"{tag}_{size}"] = m
                commands.append(f"- {setting}, {size} humans, trained on {label}: `{m['command']}`")
        at20 = meets(per_size["varied_20"], VARIED_GOAL[setting])
        at5 = line_misses(per_size["varied_5"], SARL_LINE[setting])
        goal = ", ".join(f"{k.split('_')[0]} {op} {v}" for k, (op, v) in VARIED_GOAL[setting].items())
        lines += [
            f"## Crowds of 1-20 humans, {setting} robot (`{env_id}`), 500 test cases per crowd size",
            "",
            *table(rows, "SARL"),
            "",
            f"The varied model trained in {varied['wall_clock_s'] / 60:.1f} min wall-clock, "
            f"{(varied['cpu_s'] or 0) / 60:.1f} min CPU time ({varied['timesteps']} env steps). "
            + provenance(varied["model"])
            + shipped_as(varied["model"], f"sarl-{setting}-varied")
            + "Goal among 20 "
            f"humans, {goal}: **{'met' if at20 else 'not met'}**; among 5 humans, the paper's SARL line: "
            f"**{'met' if not at5 else 'not met (' + '; '.join(at5) + ')'}**.",
            "",
            *val_curve(varied["model"]),
        ]
        doc[f"varied_{setting}"] = dict(
            goal=VARIED_GOAL[setting],
            goal_met_20=at20,
            line_misses_5=at5,
            training=varied,
            rows=rows,
            shipped_as=f"sarl-{setting}-varied" if shipped_as(varied["model"], f"sarl-{setting}-varied") else None,
        )
    lines += ["## Commands", "", *commands, ""]
    write(results, name, doc, lines)


def figures(runs: str, results: str) -> None:
    out = os.path.join(results, "figures")
    model = os.path.join(runs, "sarl_obstacles", "model.zip")
    jobs = [
        # the trained SARL+obstacles once its run has finished (summary.json), else the ORCA robot
        (
            "obstacles_case0",
            model if os.path.exists(os.path.join(runs, "sarl_obstacles", "summary.json")) else "orca",
            OBSTACLE_ENV,
            (),
        ),
        ("corridor_orca_case0", "orca", CORRIDOR_ENV, ()),
        ("social_force_visible_case0", "sarl-visible", SETTING_ENV["visible"], ("--human-model", "social_force")),
    ]
    for name, who, env_id, extra in jobs:
        for ext in ("png", "gif"):
            path = os.path.join(out, f"{name}.{ext}")
            if not os.path.exists(path):
                run(
                    sb3_crowd("render", "--model", who, "--env", env_id, "--case", "0", "--out", path, *extra),
                    os.path.join(runs, "figures.log"),
                )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("parts", nargs="+", choices=["obstacles", "cross", "crowds", "figures"])
    parser.add_argument("--runs", default="runs/study29", help="training runs and cached evaluations")
    parser.add_argument("--results", default="results")
    parser.add_argument(
        "--train-obstacle-policy", action="store_true", help="obstacles: train SARL+obstacles and add its row"
    )
    parser.add_argument(
        "--settings",
        nargs="*",
        choices=sorted(SETTING_ENV),
        default=sorted(SETTING_ENV),
        help="cross, crowds: the settings run (crowds: none, the unicycle row only)",
    )
    parser.add_argument("--no-unicycle", action="store_true", help="crowds: the varied crowds only")
    parser.add_argument(
        "--from-shipped",
        action="store_true",
        help="crowds: start each varied run from the shipped five-human model (--init-from) instead of imitation",
    )
    parser.add_argument(
        "--val-crowds",
        nargs="+",
        type=int,
        default=(),
        metavar="N",
        help="crowds: each varied run validates on these crowd sizes, pooled (the recipe key val_crowds)",
    )
    parser.add_argument(
        "--tag", default="", help="crowds: appended to the report's name (a repeat beside a shipped model's report)"
    )
    parser.add_argument("--threads", type=int, default=1, help="torch threads of the training runs (default 1)")
    parser.add_argument("--note", default=DEFAULT_NOTE, help="a sentence on what shared the machine, for the report")
    args = parser.parse_args(argv)
    TRAIN_THREADS[0], NOTE[0] = args.threads, args.note
    os.makedirs(args.runs, exist_ok=True)
    for part in args.parts:
        if part == "obstacles":
            study_obstacles(args.runs, args.results, args.train_obstacle_policy)
        elif part == "cross":
            study_cross(args.runs, args.results, args.settings)
        elif part == "crowds":
            study_crowds(
                args.runs,
                args.results,
                args.settings,
                unicycle=not args.no_unicycle,
                from_shipped=args.from_shipped,
                val_crowds=tuple(args.val_crowds),
                tag=args.tag,
            )
        else:
            figures(args.runs, args.results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
