"""The shipped models and the ORCA rows give exactly the committed per-case outcomes.

``tests/data/shipped_cases.json`` holds, for every shipped model and the ORCA robot of both
settings, the event, step count and discounted reward of each of the 500 reference test cases.
A refactoring must leave all of them unchanged: the fast test checks the first
:data:`FAST_CASES` cases of every model (CI), the slow one all 500. Regenerate the file (only
after a deliberate, documented change of behaviour) with::

    python tests/test_shipped_cases.py --write

or add a newly shipped model's cases with ``--add NAME``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

DATA = Path(__file__).resolve().parent / "data" / "shipped_cases.json"
FAST_CASES = 40
SETTINGS = {"invisible": "CrowdNav/CircleCrossing-v0", "visible": "CrowdNav/CircleCrossingVisible-v0"}
ORCA_SAFETY = {"invisible": 0.0, "visible": 0.1}


def entries():
    """``(name, setting)`` of every model the file covers: the shipped ones and ``orca``."""
    from sb3_crowd.models import parse_shipped_name, shipped_models

    names = [(name, parse_shipped_name(name)[1]) for name in shipped_models()]
    return names + [(f"orca-{s}", s) for s in SETTINGS]


def outcomes(name: str, setting: str, episodes: int):
    """``{"event": [...], "steps": [...], "reward": [...]}`` of the first ``episodes`` test cases."""
    from sb3_crowd.evaluation import evaluate

    overrides = {}
    if name.startswith("orca-"):
        from sb3_crowd.baselines import ORCAPolicy

        policy = ORCAPolicy(safety_space=ORCA_SAFETY[setting])
        overrides["action_type"] = "velocity"
    else:
        from sb3_crowd.models import load_model

        policy = load_model(name)
    m = evaluate(policy, SETTINGS[setting], episodes, progress=False, **overrides)
    recs = m["records"]
    return {
        "event": [r["event"] for r in recs],
        "steps": [r["steps"] for r in recs],
        "reward": [r["discounted_reward"] for r in recs],
    }


def _check(episodes: int) -> None:
    expected = json.loads(DATA.read_text())
    names = entries()
    assert sorted(n for n, _ in names) == sorted(expected), "the file does not cover exactly the shipped models"
    for name, setting in names:
        got = outcomes(name, setting, episodes)
        want = {k: v[:episodes] for k, v in expected[name].items()}
        for key in ("event", "steps"):
            diff = [i for i, (a, b) in enumerate(zip(got[key], want[key])) if a != b]
            assert not diff, f"{name}: {key} changed on test cases {diff[:10]}"
        for i, (a, b) in enumerate(zip(got["reward"], want["reward"])):
            assert a == pytest.approx(b, abs=1e-9), f"{name}: discounted reward of test case {i} changed"


def test_shipped_models_first_cases_unchanged():
    _check(FAST_CASES)


def _published_row(name: str) -> dict:
    """The committed row of a model's 500 test cases in its setting's env: ``results/results.json``
    for the tables' models and ORCA; for a variant, its five-human row in the crowd study that
    ships it (the ``results/crowd_variants*.json`` entry whose ``shipped_as`` is ``name``; else
    ``crowd_variants.json``'s)."""
    from sb3_crowd.models import parse_shipped_name

    results = DATA.parents[2] / "results"
    method, setting, variant = parse_shipped_name(name)
    if variant is None:
        return json.loads((results / "results.json").read_text())[setting][method]
    key = f"{variant}_{setting}"
    studies = [json.loads(path.read_text()) for path in sorted(results.glob("crowd_variants*.json"))]
    shipping = [doc[key] for doc in studies if doc.get(key, {}).get("shipped_as") == name]
    assert len(shipping) <= 1, f"{name}: more than one crowd study ships it"
    entry = shipping[0] if shipping else json.loads((results / "crowd_variants.json").read_text())[key]
    return next(row for label, row in dict(entry["rows"]).items() if label.startswith("5 humans, trained on 1-20"))


def test_committed_tables_are_the_committed_cases():
    """``results/results.json`` (and so the README's tables, tests/test_docs.py) and the shipped
    variants' rows of ``results/crowd_variants.json`` are what the 500 committed cases of each model
    add up to; with the fast test above, CI guards that the shipped models still give the published
    numbers on its subset, and the slow test on all 500."""
    expected = json.loads(DATA.read_text())
    from crowd_sim.config import CrowdNavConfig

    dt = CrowdNavConfig().time_step  # both settings use the default time step
    for name, cases in expected.items():
        row = _published_row(name)
        n = len(cases["event"])
        assert n == 500
        for key, event in (("success_rate", "success"), ("collision_rate", "collision"), ("timeout_rate", "timeout")):
            assert cases["event"].count(event) / n == pytest.approx(row[key], abs=1e-12), f"{name}: {key}"
        times = [s * dt for s, e in zip(cases["steps"], cases["event"]) if e == "success"]
        assert sum(times) / len(times) == pytest.approx(row["nav_time"], abs=1e-9), f"{name}: nav_time"
        assert sum(cases["reward"]) / n == pytest.approx(row["reward"], abs=1e-9), f"{name}: reward"


@pytest.mark.slow
def test_shipped_models_all_500_cases_unchanged():
    _check(500)


if __name__ == "__main__":
    if "--write" not in sys.argv and "--add" not in sys.argv:
        sys.exit("usage: python tests/test_shipped_cases.py --write | --add NAME [NAME ...]")
    if "--add" in sys.argv:  # a newly shipped model's cases; the others' stay as committed
        table = json.loads(DATA.read_text())
        settings = dict(entries())
        for name in sys.argv[sys.argv.index("--add") + 1 :]:
            table[name] = outcomes(name, settings[name], 500)
    else:
        table = {name: outcomes(name, setting, 500) for name, setting in entries()}
    DATA.parent.mkdir(parents=True, exist_ok=True)
    DATA.write_text(json.dumps(table, separators=(",", ":")) + "\n")
    print(f"wrote {DATA} ({len(table)} models x 500 cases)")
