"""The README, docs/ and results/README.md: snippets run, numbers match their results files, links resolve.

Snippets: every ```python block of README.md and docs/*.md runs (each in a fresh interpreter),
unless the line before its fence says ``<!-- doctest: skip (reason) -->``. A block may shrink its
work for CI with ``<!-- doctest: sub OLD => NEW; OLD2 => NEW2 -->`` (plain text replacements,
e.g. fewer training steps); a ```bash block runs only when it carries such a directive
(``<!-- doctest: run -->`` runs it unchanged). Commands named ``sb3-crowd``/``python`` resolve to
this interpreter's venv.

Numbers: the README's tables are the rows of the results tables they cite, those rows are what
``results/results.json`` and the paper give, and each number the README or results/README.md
states in prose is checked against the file it comes from (generically: every decimal of a
section is found in the files that section names; specifically: the claims that were once wrong).
"""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
RESULTS = ROOT / "results"
DOCS = sorted((ROOT / "docs").glob("*.md"))
FILES = [README, *DOCS]
FENCE = re.compile(r"^```(\w+)\s*$")
DIRECTIVE = re.compile(r"<!--\s*doctest:\s*(.*?)\s*-->")
#: The README is a front page.
README_MAX_BYTES = 15_000
#: The name of the private settings page that the repository must not cite (written split, so this
#: file does not mention it).
PRIVATE_PAGE = "SPEC" + ".md"
LABELS = {"orca": "ORCA", "cadrl": "CADRL", "lstm_rl": "LSTM-RL", "sarl": "SARL", "lm_sarl": "LM-SARL"}
METHOD_BY_LABEL = {v: k for k, v in LABELS.items()}
HEADER_KEYS = {
    "success": "success_rate",
    "collision": "collision_rate",
    "time (s)": "nav_time",
    "discomfort": "discomfort_freq",
    "reward": "reward",
}


# -- helpers ------------------------------------------------------------------------------------
def read(path: Path) -> str:
    return path.read_text(encoding="utf-8")


def load_json(name: str):
    return json.loads(read(RESULTS / name))


def without_code(text: str) -> str:
    """The text with fenced code blocks and HTML comments removed."""
    text = re.sub(r"<!--.*?-->", "", text, flags=re.S)
    return re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)


def sections(text: str, level: int = 2) -> dict:
    """``{heading: body}`` of the ``##`` sections of a markdown text."""
    parts = re.split(rf"^{'#' * level} (.+)$", text, flags=re.M)
    return {parts[i].strip(): parts[i + 1] for i in range(1, len(parts), 2)}


def section(text: str, prefix: str) -> str:
    found = [body for head, body in sections(text).items() if head.startswith(prefix)]
    assert len(found) == 1, f"expected one section starting with {prefix!r}, found {len(found)}"
    return found[0]


def tables(text: str) -> list:
    """Every markdown table of ``text`` as a list of its lines (header, rule, rows)."""
    found, current = [], []
    for line in text.splitlines():
        if line.startswith("|"):
            current.append(line.rstrip())
        elif current:
            found.append(current)
            current = []
    if current:
        found.append(current)
    return found


def cells(row: str) -> list:
    return [c.strip() for c in row.strip().strip("|").split("|")]


def decimals(text: str) -> list:
    """The decimal numbers written in ``text``: ``(string, value, digits)``, sign dropped."""
    return [(m, float(m), len(m.split(".")[1])) for m in re.findall(r"(?<![\w.])\d+\.\d+(?![\d.])", text)]


def numbers_in(paths) -> list:
    values = []
    for p in paths:
        values += [float(x) for x in re.findall(r"\d+\.\d+(?:[eE][-+]?\d+)?", read(p))]
    return values


def found(value: float, digits: int, pool) -> bool:
    return any(abs(round(abs(x), digits) - value) < 10 ** -(digits + 3) for x in pool)


def fmt_steps(n: int) -> str:
    return f"{n:,}"


# -- snippets -----------------------------------------------------------------------------------
def snippets():
    """(file, line, language, code) of every block that is to run."""
    found_ = []
    for path in FILES:
        lines = read(path).splitlines()
        i = 0
        while i < len(lines):
            m = FENCE.match(lines[i])
            if not m:
                i += 1
                continue
            lang, start = m.group(1), i
            j = i + 1
            while j < len(lines) and not lines[j].startswith("```"):
                j += 1
            code = "\n".join(lines[i + 1 : j])
            d = DIRECTIVE.search(lines[i - 1]) if i > 0 else None
            directive = d.group(1) if d else None
            i = j + 1
            if directive and directive.startswith("skip"):
                continue
            if lang == "bash" and directive is None:
                continue
            if lang not in ("python", "bash"):
                continue
            if directive and directive.startswith("sub"):
                for pair in directive[3:].split(";"):
                    old, new = (s.strip() for s in pair.split("=>"))
                    assert old in code, f"{path.name}:{start + 1}: doctest sub target {old!r} not in the block"
                    code = code.replace(old, new)
            found_.append(pytest.param(path, lang, code, id=f"{path.name}:{start + 1}"))
    return found_


@pytest.mark.parametrize("path,lang,code", snippets())
def test_snippet_runs(path, lang, code, tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg", OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    bindir = str(Path(sys.executable).parent)
    env["PATH"] = bindir + os.pathsep + env.get("PATH", "")
    if lang == "python":
        cmd = [sys.executable, "-c", code]
    else:
        cmd = ["bash", "-euo", "pipefail", "-c", code]
    result = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, f"{path.name} snippet failed:\n{code}\n--- stderr ---\n{result.stderr[-3000:]}"


def test_every_interface_has_a_tested_snippet():
    """gymnasium, SB3 (DVL and PPO with a crowd extractor), rl-zoo3 and PettingZoo each have a snippet that runs."""
    code = "\n".join(p.values[2] for p in snippets())
    for needle in (
        "gym.make(",
        "DVL(",
        "PPO(",
        "features_extractor_class=SARLExtractor",
        "sb3_crowd.zoo",
        "parallel_env(",
    ):
        assert needle in code, f"no tested snippet uses {needle}"
    readme = "\n".join(p.values[2] for p in snippets() if p.values[0] == README)
    for needle in ("gym.make(", "DVL(", "PPO(", "features_extractor_class=SARLExtractor"):
        assert needle in readme, f"the README's quickstart does not use {needle}"


# -- the front page -----------------------------------------------------------------------------
def test_readme_is_a_front_page():
    size = len(README.read_bytes())
    assert size <= README_MAX_BYTES, f"README.md is {size} bytes (at most {README_MAX_BYTES}); move detail to docs/"


def test_readme_gives_the_two_commands_ci_runs():
    text = read(README)
    main = (
        "bash .ci/setup && .venv/bin/sb3-crowd train --algo dvl --policy sarl --env CrowdNav/CircleCrossing-v0 "
        "--out runs/sarl && .venv/bin/sb3-crowd eval --model runs/sarl/model.zip --env CrowdNav/CircleCrossing-v0 "
        "--episodes 500"
    )
    assert main in text
    assert "\nbash .ci/run\n" in text
    run = read(ROOT / ".ci" / "run")
    assert "bash .ci/setup" in run and "pytest" in run


def test_readme_lists_every_env_id():
    import crowd_sim

    text = read(README)
    for env_id in crowd_sim.ENV_IDS:
        assert f"`{env_id}`" in text, env_id


def test_no_file_cites_the_private_settings_page():
    """The settings page of the repository is docs/settings.md; nothing cites the private one.

    Fails until every code citation is replaced by docs/settings.md (with its section names)."""
    try:
        listed = subprocess.run(
            ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.split()
        paths = [ROOT / p for p in listed]
    except (OSError, subprocess.CalledProcessError):
        skip = {".git", ".venv", "runs", "logs"}
        paths = [p for p in ROOT.rglob("*") if not (set(p.relative_to(ROOT).parts) & skip)]
    paths = [p for p in paths if p.suffix in (".py", ".md", ".yml", ".yaml", ".toml") and p.is_file()]
    assert len(paths) > 50
    offenders = [
        f"{p.relative_to(ROOT)}:{i}"
        for p in paths
        for i, line in enumerate(read(p).splitlines(), 1)
        if PRIVATE_PAGE in line
    ]
    assert not offenders, f"{len(offenders)} lines cite {PRIVATE_PAGE} (cite docs/settings.md): {offenders}"


# -- links --------------------------------------------------------------------------------------
def slug(heading: str) -> str:
    """GitHub's anchor of a heading."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower().replace("`", ""))
    return text.replace(" ", "-")


LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


@pytest.mark.parametrize(
    "path", [README, *DOCS, RESULTS / "README.md", ROOT / "CHANGELOG.md"], ids=lambda p: str(p.relative_to(ROOT))
)
def test_relative_links_resolve(path):
    for target in LINK.findall(without_code(read(path))):
        if re.match(r"[a-z]+:", target):
            continue
        file_part, _, anchor = target.partition("#")
        dest = (path.parent / file_part).resolve() if file_part else path
        assert dest.exists(), f"{path.name}: broken link {target}"
        if anchor and dest.suffix == ".md":
            heads = re.findall(r"^#+ (.+)$", read(dest), flags=re.M)
            assert anchor in {slug(h) for h in heads}, f"{path.name}: no heading #{anchor} in {dest.name}"


def test_readme_shows_one_existing_png():
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", read(README))
    assert len(images) == 1 and images[0].startswith("results/figures/") and images[0].endswith(".png")
    assert (ROOT / images[0]).is_file()


def test_every_results_file_is_described_in_results_readme():
    """Each file or folder of results/ appears in results/README.md's "Files" table, and each path there exists."""
    table = section(read(RESULTS / "README.md"), "Files")
    named = set()
    for row in tables(table)[0][2:]:
        for token in re.findall(r"`([^`]+)`", cells(row)[0]):
            first, *exts = token.split("/.")  # "sarl_visible.md/.json": both files
            stem = first.rsplit(".", 1)[0]
            for name in [first, *(f"{stem}.{e}" for e in exts)]:
                pattern = name.replace("<setting>", "*").replace("<variant>", "*")
                assert list(RESULTS.glob(pattern.rstrip("/"))), f"results/README.md names {name}, which does not exist"
                named.update(q.relative_to(RESULTS).parts[0] for q in RESULTS.glob(pattern.rstrip("/")))
    for p in RESULTS.iterdir():
        if p.name != "README.md":
            assert p.name in named, f"results/{p.name} is not described in results/README.md"


# -- the paper's tables: README = results tables = results.json + the paper ----------------------
def readme_result_tables():
    body = section(read(README), "Results")
    return [t for t in tables(body) if cells(t[0])[0] == "method"]


@pytest.mark.parametrize("setting", ["invisible", "visible"])
def test_readme_tables_are_the_results_tables(setting):
    source = read(RESULTS / f"table_{setting}.md")
    body = section(read(README), "Results")
    assert f"results/table_{setting}.md" in body
    src_tables = [t for t in tables(source) if cells(t[0])[0] == "method"]
    assert len(src_tables) == 1
    ours = [t for t in readme_result_tables() if t[0] == src_tables[0][0]]
    assert len(ours) == 1, f"the README has no copy of results/table_{setting}.md's table"
    assert ours[0] == src_tables[0], f"README's {setting} table differs from results/table_{setting}.md"
    command = re.search(r"Command: `([^`]+)`", source).group(1)
    assert command.replace(" --episodes 500", "") in body, "the README does not give the table's command"


@pytest.mark.parametrize("setting", ["invisible", "visible"])
def test_results_tables_are_results_json_and_the_paper(setting):
    """Each cell of results/table_<setting>.md: results.json's number (paper's number, difference)."""
    from sb3_crowd.reproduce import paper_row, within_tolerance

    data = load_json("results.json")[setting]
    (table,) = [t for t in tables(read(RESULTS / f"table_{setting}.md")) if cells(t[0])[0] == "method"]
    header = cells(table[0])
    for row in table[2:]:
        c = cells(row)
        method = METHOD_BY_LABEL[c[0]]
        paper = paper_row(setting, method)
        for head, cell in zip(header[1:], c[1:]):
            key = HEADER_KEYS.get(head)
            if key is None:
                continue
            m = re.fullmatch(r"(-?\d+\.\d+) \((-?\d+\.\d+), ([-+]\d+\.\d+)\)", cell)
            assert m, (setting, method, head, cell)
            digits = len(m.group(1).split(".")[1])
            assert float(m.group(1)) == pytest.approx(round(data[method][key], digits), abs=1e-9), (method, key)
            assert float(m.group(2)) == pytest.approx(paper[key], abs=1e-9), (method, key)
        ok = within_tolerance(data[method], paper)
        failing = [k for k, v in ok.items() if not v]
        expected = "yes" if not failing else "no: " + ", ".join(failing)
        assert c[header.index("within tolerance")] == expected, (setting, method)


def learned_below_paper():
    from sb3_crowd.reproduce import paper_row

    data = load_json("results.json")
    return {
        (LABELS[m], s, round(row["success_rate"], 3))
        for s in ("invisible", "visible")
        for m, row in data[s].items()
        if m != "orca" and row["success_rate"] < paper_row(s, m)["success_rate"]
    }


@pytest.mark.parametrize("path", [README, RESULTS / "README.md"], ids=["README", "results/README"])
def test_success_against_the_paper_as_measured(path):
    """ "Below it" lists exactly the learned methods under the paper's success rate, with their rates."""
    text = " ".join(without_code(read(path)).split())
    assert "Every learned method beats" not in text
    m = re.search(r"Below it, within the tolerance: (.*?), each against the paper's 1\.00", text)
    assert m, f"{path.name}: no 'Below it' sentence"
    named = {
        (who, setting, float(v))
        for who, setting, v in re.findall(
            r"(LM-SARL|LSTM-RL|CADRL|SARL) (invisible|visible) \((\d\.\d{3})\)", m.group(1)
        )
    }
    assert named == learned_below_paper()
    from sb3_crowd.reproduce import paper_row

    data = load_json("results.json")
    for who, setting, _ in named:  # "each against the paper's 1.00", and within the tolerance
        method = METHOD_BY_LABEL[who]
        assert paper_row(setting, method)["success_rate"] == 1.0
        assert data[setting][method]["success_rate"] >= 1.0 - 0.03
    above = re.search(r"Success at or above the paper's: (.*?)\. Below it", text)
    assert above, f"{path.name}: no 'Success at or above the paper's: ...' sentence"
    claimed = set()
    for chunk in above.group(1).split(", "):  # "CADRL and LSTM-RL in both settings", "SARL visible"
        m = re.fullmatch(r"(.+?) (in both settings|invisible|visible)", chunk)
        assert m, f"{path.name}: cannot read {chunk!r}"
        where = ("invisible", "visible") if m.group(2) == "in both settings" else (m.group(2),)
        claimed |= {(who, setting) for who in m.group(1).split(" and ") for setting in where}
    assert claimed == {(LABELS[m], s) for s in ("invisible", "visible") for m in data[s] if m != "orca"} - {
        (w, s) for w, s, _ in named
    }


def test_reward_ordering_claim():
    data = load_json("results.json")

    def holds(s):
        r = {m: data[s][m]["reward"] for m in data[s]}
        return min(r["sarl"], r["lm_sarl"]) > r["lstm_rl"] > r["cadrl"]

    phrase = {
        (True, True): "holds in both settings",
        (False, True): "holds in the visible setting, not in the invisible one",
        (True, False): "holds in the invisible setting, not in the visible one",
        (False, False): "holds in neither setting",
    }[holds("invisible"), holds("visible")]
    text = " ".join(read(README).split())
    assert phrase in text, f"the README should say the paper's reward ordering {phrase}"


def test_readme_prose_numbers_are_in_the_tables_it_cites():
    """Every decimal in the README's results section (prose and tables) is in its results tables or the paper."""
    from sb3_crowd import paper

    body = without_code(section(read(README), "Results"))
    pool = numbers_in([RESULTS / "table_invisible.md", RESULTS / "table_visible.md"])
    pool += [v for t in (paper.TABLE_INVISIBLE, paper.TABLE_VISIBLE) for row in t.values() for v in row.values()]
    for text, value, digits in decimals(body):
        assert found(value, digits, pool), f"README results number {text} is in neither results table nor the paper"


def test_quickstart_orca_numbers():
    comment = re.search(r'm\["reward"\]\)\s*#\s*([\d.\s]+)$', read(README), flags=re.M).group(1).split()
    orca = load_json("orca_invisible.json")
    keys = ("success_rate", "collision_rate", "nav_time", "reward")
    assert len(comment) == 4
    for text, key in zip(comment, keys):
        digits = len(text.split(".")[1])
        assert float(text) == round(orca[key], digits), key


# -- results/README.md and docs: prose numbers and the once-wrong claims ---------------------------
def files_named(text: str) -> list:
    """The results files a results/README.md section names (a folder: all files in it)."""
    paths = []
    for md, folder in set(re.findall(r"`([\w./-]+\.(?:md|json|csv))`|`([\w-]+/)`", text)):
        p = RESULTS / (md or folder)
        if p.is_dir():
            paths += [q for q in p.rglob("*") if q.suffix in (".md", ".json", ".csv")]
        elif p.is_file():
            paths.append(p)
    paths += [p.with_suffix(".json") for p in paths if p.with_suffix(".json").is_file()]
    return sorted(set(paths))


#: Numbers of results/README.md computed from its files rather than copied (differences, ratios):
#: each is checked by its own test below.
DERIVED = {"2.75", "3.56", "0.008", "0.004", "0.03", "0.34"}
RESULTS_SECTIONS = [h for h in sections(read(RESULTS / "README.md")) if h != "Files"]


@pytest.mark.parametrize("heading", RESULTS_SECTIONS)
def test_results_readme_numbers_are_in_the_files_each_section_names(heading):
    from sb3_crowd import paper

    body = sections(read(RESULTS / "README.md"))[heading]
    sources = files_named(heading + "\n" + body)
    assert sources, f"section {heading!r} names no results file"
    pool = numbers_in(sources)
    pool += [v for t in (paper.TABLE_INVISIBLE, paper.TABLE_VISIBLE) for row in t.values() for v in row.values()]
    pool += [
        v
        for row in load_json("results.json").values()
        for m in row.values()
        for v in m.values()
        if isinstance(v, float)
    ]
    pool += numbers_in([ROOT / "docs" / "settings.md"])  # the authors' code's own numbers are quoted there
    for text, value, digits in decimals(without_code(body)):
        if text in DERIVED:
            continue
        assert found(value, digits, pool), (
            f"results/README.md {heading!r}: {text} is not in {[p.name for p in sources]}"
        )


def test_seed_15_validation_claim():
    """The run ended with a model val scored higher than the one that met the line, and it collides more."""
    study = load_json("sarl_invisible.json")
    seed = next(s for s in study["seeds"] if s["seed"] == 15)
    hist = seed["history"]
    final = next(h for h in hist if h["snapshot"] == seed["final_model"])
    met = next(c for c in seed["checked"] if c["wall_clock"] == seed["time_to_quality"])
    early = next(h for h in hist if h["timesteps"] == met["timesteps"])
    text = " ".join(read(RESULTS / "README.md").split())
    claim = (
        f"The final one ({fmt_steps(final['timesteps'])} steps) scored higher on val on both counts (success "
        f"{final['success_rate']:.3f} and reward {final['reward']:.4f}, against {early['success_rate']:.3f} and "
        f"{early['reward']:.4f} at {fmt_steps(early['timesteps'])} steps), and on the test cases it collides in "
        f"{round(seed['final']['collision_rate'] * 500)} of 500."
    )
    assert claim in text
    assert final["success_rate"] > early["success_rate"] and final["reward"] > early["reward"]
    assert "Val scored the two alike" not in text
    line = (
        f"Seed 15's model from {fmt_steps(met['timesteps'])} steps meets it ({met['success_rate']:.3f} / "
        f"{met['collision_rate']:.3f} / {met['nav_time']:.2f} / {met['reward']:.3f} on the test cases)"
    )
    assert line in text


def test_earlier_recipe_misses_claim():
    """docs/training.md names every column on which seeds 2 and 6 (earlier recipe) missed the SARL line."""
    targets = load_json("sarl_invisible.json")["targets"]
    names = {"success_rate": "success", "collision_rate": "collision", "nav_time": "time", "reward": "reward"}
    rows = {}
    for row in tables(read(RESULTS / "recipe_exploration.md"))[0][2:]:
        c = cells(row)
        if c[0].startswith("buffer 100k, ε → 0.1"):
            rows[int(c[1])] = [float(x) for x in c[3].split(" / ")]
    assert set(rows) == {2, 6}
    text = " ".join(read(ROOT / "docs" / "training.md").split())
    for seed, values in rows.items():
        metrics = dict(zip(("success_rate", "collision_rate", "nav_time", "reward"), values))
        missed = [
            names[k] for k, (op, bound) in targets.items() if (metrics[k] < bound if op == ">=" else metrics[k] > bound)
        ]
        words = missed[0] if len(missed) == 1 else ", ".join(missed[:-1]) + " and " + missed[-1]
        shown = f"{values[0]:.3f} / {values[1]:.3f} / {values[2]:.2f} s / {values[3]:.3f}"
        assert f"seed {seed} on {words} ({shown})" in text, (seed, words, shown)


@pytest.mark.parametrize(
    "setting, tag", [("invisible", ""), ("visible", ""), ("visible", "_v2"), ("visible", "_v4_timing")]
)
def test_reliability_claim(setting, tag):
    """results/README.md's count of fresh seeds whose final model meets the line, and their time to
    quality, are what the reliability study's JSON holds (each study's own section)."""
    import statistics

    from sb3_crowd.paper import SARL_LINE, line_misses

    study = load_json(f"sarl_{setting}_reliability{tag}.json")
    seeds = study["seeds"]
    met = sum(not line_misses(s["final"], SARL_LINE[setting]) for s in seeds)
    assert met == sum(bool(s["final_meets"]) for s in seeds)
    ttq = [s["time_to_quality"] if s["time_to_quality"] is not None else float("inf") for s in seeds]
    title = f"`sarl_{setting}_reliability{tag}.md`"
    (body,) = [b for t, b in sections(read(RESULTS / "README.md")).items() if title in t]
    text = " ".join(body.split())
    assert f"the final model met the line on {met} of {len(seeds)} fresh seeds" in text
    worst = f" {max(ttq):.0f} s" if max(ttq) != float("inf") else ": not reached by every seed"
    assert f"time to quality: median {statistics.median(ttq):.0f} s, worst{worst}" in text


def test_the_equal_budget_claims_are_the_sb3_algorithms_json():
    """results/README.md's equal-budget bullets: each method's mean ± std success, time and reward
    over its seeds, and PPO's and DVL's env steps per second, are those of sb3_algorithms.json."""
    import statistics

    def spread(values, digits):
        mean = f"{statistics.mean(values):.{digits}f}"
        return mean if len(values) == 1 else f"{mean} ± {statistics.stdev(values):.{digits}f}"

    summary = {row["algo"]: row for row in load_json("sb3_algorithms.json")["summary"] if row["budget"] == 300}
    body = " ".join(section(read(RESULTS / "README.md"), "Standard SB3 algorithms with the SARL extractor").split())
    for algo, label in (("dvl", "DVL+SARL"), ("ppo", "PPO+SARL")):
        row = summary[algo]
        claim = (
            f"{label} ({len(row['seeds'])} seeds): {spread(row['success_rate'], 3)} success, "
            f"{spread(row['nav_time'], 2)} s, reward {spread(row['reward'], 4)}"
        )
        assert claim in body, claim
    for algo, label in (("a2c", "A2C+SARL"), ("dqn", "DQN+SARL")):
        row = summary[algo]
        assert f"{label} (1 seed): {spread(row['success_rate'], 3)}, {spread(row['nav_time'], 2)}" in body, algo
    ppo, dvl = (spread([round(v) for v in summary[a]["steps_per_s"]], 0) for a in ("ppo", "dvl"))
    assert f"({ppo} against {dvl})" in body


def test_results_readme_cross_human_model_table_matches_its_json():
    """The cross-human-model table of results/README.md: success (reward) of each row's json row."""
    doc = load_json("cross_human_model.json")
    body = section(read(RESULTS / "README.md"), "Obstacles and social-force humans")
    (table,) = [t for t in tables(body) if cells(t[0])[:2] == ["setting", "trained on"]]
    seen = 0
    for row in table[2:]:
        setting, trained, *tested = cells(row)
        trained = "ORCA" if trained.startswith("ORCA") else trained
        rows = dict((label, m) for label, m in doc[setting]["rows"])
        for on, cell in zip(("ORCA", "social force"), tested):
            m = rows[f"trained on {trained}, tested on {on}"]
            s, r = re.fullmatch(r"(\d\.\d{3}) \((-?\d\.\d{4})\)", cell).groups()
            assert (float(s), float(r)) == (round(m["success_rate"], 3), round(m["reward"], 4)), (setting, trained, on)
            seen += 1
    assert seen == 8


def test_results_readme_tables_match_their_json():
    """The seeds table, the SARL study table and the variants table of results/README.md."""
    text = read(RESULTS / "README.md")
    # variants: success (reward) per method
    variants = load_json("variants/results_variants.json")
    names = {'`lookahead="linear"`': "linear", "10 humans": "humans10", "20 humans": "humans20"}
    (vt,) = [t for t in tables(section(text, "Beyond the paper")) if cells(t[0])[0] == "setting"]
    methods = [METHOD_BY_LABEL[h] for h in cells(vt[0])[2:]]
    for row in vt[2:]:
        c = cells(row)
        for method, cell in zip(methods, c[2:]):
            got = variants[c[0]][names[c[1]]][method]
            s, r = re.fullmatch(r"(\d\.\d{3}) \(([−-]?\d\.\d{3})\)", cell).groups()
            assert float(s) == round(got["success_rate"], 3) and float(r.replace("−", "-")) == round(got["reward"], 3)
    # three seeds: mean ± std from results/table_rows/results.csv
    import csv
    import statistics

    (st,) = [t for t in tables(section(text, "Every row with today's recipe")) if cells(t[0])[0] == "setting"]
    methods = [METHOD_BY_LABEL[h] for h in cells(st[0])[1:]]
    with open(RESULTS / "table_rows" / "results.csv") as f:
        recs = [r for r in csv.DictReader(f)]
    for row in st[2:]:
        c = cells(row)
        setting, metric = c[0].split(", ")
        key, digits = {
            "success": ("success_rate", 3),
            "time (s)": ("nav_time", 2),
            "discomfort": ("discomfort_freq", 3),
            "reward": ("reward", 3),
        }[metric]
        for method, cell in zip(methods, c[1:]):
            vals = [float(r[key]) for r in recs if r["method"] == method and r["setting"] == setting]
            assert len(vals) == 3, (setting, method)
            mean, sd = (float(x) for x in cell.split(" ± "))
            assert mean == round(statistics.fmean(vals), digits), (setting, method, key)
            assert sd == round(statistics.pstdev(vals), digits), (setting, method, key)
    # the SARL study: per seed, the imitation-only, final and linear models
    study = {s["seed"]: s for s in load_json("sarl_invisible.json")["seeds"]}
    (tt,) = [t for t in tables(section(text, "SARL with the current recipe")) if cells(t[0])[0] == "seed"]
    for row in tt[2:]:
        c = cells(row)
        s = study[int(c[0])]
        for cell, model in zip(c[1:4], ("il_only", "final", "final_linear")):
            shown = [float(x) for x in cell.split(" / ")]
            m = s[model]
            want = [
                round(m["success_rate"], 3),
                round(m["collision_rate"], 3),
                round(m["nav_time"], 2),
                round(m["reward"], 3),
            ]
            assert shown == want, (c[0], model)
        assert c[4].startswith("yes") == s["final_meets"]
        assert int(c[5]) == round(s["time_to_quality"]) and int(c[6]) == round(s["wall_clock"])


# -- docs/settings.md against the code ------------------------------------------------------------
def test_settings_page_defaults_are_the_config_defaults():
    """Every numeric `field=value` of docs/settings.md (outside "Deep V-learning") is CrowdNavConfig's default."""
    from crowd_sim.config import CrowdNavConfig

    default = CrowdNavConfig()
    text = read(ROOT / "docs" / "settings.md")
    body = "\n".join(b for h, b in sections(text).items() if h != "Deep V-learning")
    body = re.sub(r"```.*?```", "", body, flags=re.S)  # examples are code, not the page's settings
    seen = set()
    for token in re.findall(r"`([^`]+)`", body):
        for part in token.split(", "):
            m = re.fullmatch(r"(\w+)=(-?\d+(?:\.\d+)?)", part.strip())
            if m and hasattr(default, m.group(1)):
                assert getattr(default, m.group(1)) == pytest.approx(float(m.group(2))), m.group(0)
                seen.add(m.group(1))
    assert {
        "time_step",
        "time_limit",
        "human_radius",
        "robot_radius",
        "human_v_pref",
        "robot_v_pref",
        "orca_neighbor_dist",
        "orca_max_neighbors",
        "orca_time_horizon",
        "orca_radius_margin",
        "success_reward",
        "collision_penalty",
        "discomfort_dist",
        "discomfort_penalty_factor",
        "speed_samples",
        "rotation_samples",
        "circle_radius",
        "square_width",
    } <= seen


def test_settings_page_paper_recipe_is_dvl_paper_yml():
    import yaml

    recipe = yaml.safe_load(read(ROOT / "zoo_configs" / "dvl_paper.yml"))["CrowdNav/CircleCrossing-v0"]
    body = sections(read(ROOT / "docs" / "settings.md"))["Deep V-learning"]
    seen = set()
    for token in re.findall(r"`([^`]+)`", body):
        for part in token.split(", "):
            m = re.fullmatch(r"(\w+)=(.+)", part.strip())
            if m and m.group(1) in recipe:
                value = m.group(2).strip('"')
                want = recipe[m.group(1)]
                assert (
                    (float(value) == pytest.approx(float(want))) if isinstance(want, (int, float)) else value == want
                ), m.group(0)
                seen.add(m.group(1))
    assert {
        "il_episodes",
        "il_epochs",
        "il_learning_rate",
        "learning_rate",
        "batch_size",
        "buffer_size",
        "exploration_initial_eps",
        "exploration_final_eps",
        "exploration_fraction",
        "optimizer",
        "target_update_interval",
        "n_timesteps",
    } <= seen


def test_settings_page_paper_tables_are_sb3_crowd_paper():
    from sb3_crowd import paper

    body = sections(read(ROOT / "docs" / "settings.md"))["The paper's tables"]
    found_tables = [t for t in tables(body) if cells(t[0])[0] == "method"]
    assert len(found_tables) == 2
    for table, ref in zip(found_tables, (paper.TABLE_INVISIBLE, paper.TABLE_VISIBLE)):
        header = cells(table[0])
        for row in table[2:]:
            c = cells(row)
            want = ref[METHOD_BY_LABEL[c[0]]]
            for head, cell in zip(header[1:], c[1:]):
                assert float(cell) == want[HEADER_KEYS[head]], (c[0], head)


def test_settings_page_check_values_are_what_the_sampler_draws():
    import numpy as np

    from crowd_sim.config import CrowdNavConfig
    from crowd_sim.scenarios import reference_rng, sample_humans

    body = sections(read(ROOT / "docs" / "settings.md"))["Reference cases"]
    (table,) = [t for t in tables(body) if cells(t[0])[0] == "case"]
    assert len(table) == 5
    for row in table[2:]:
        c = cells(row)
        split, case = c[0].split()
        shown = [tuple(float(v.replace("−", "-")) for v in p.split(", ")) for p in re.findall(r"\(([^)]+)\)", c[1])]
        humans = sample_humans(reference_rng(split, int(case)), CrowdNavConfig())
        np.testing.assert_allclose(np.array(shown), humans.position, atol=5e-5)


def test_settings_page_split_seeds_are_the_config_offsets():
    from crowd_sim.config import SPLIT_SEED_OFFSET

    body = sections(read(ROOT / "docs" / "settings.md"))["Reference cases"]
    for split, offset in SPLIT_SEED_OFFSET.items():
        want = f"`numpy.random.RandomState({offset} + k)`" if offset else "`numpy.random.RandomState(k)`"
        assert f"| `{split}` | {want} |" in body, split


def test_results_readme_derived_numbers():
    """The differences results/README.md computes: linear lookahead spreads and what RL adds."""
    text = " ".join(read(RESULTS / "README.md").split())
    seeds = load_json("sarl_invisible.json")["seeds"]
    linear = max(abs(round(s["final_linear"]["success_rate"], 3) - round(s["final"]["success_rate"], 3)) for s in seeds)
    assert f"within ±{linear:.3f} success of the true-lookahead numbers" in text
    gains = [s["final"]["reward"] - s["il_only"]["reward"] for s in seeds]
    assert f"adds +{min(gains):.2f} to +{max(gains):.2f} reward" in text
    base = load_json("results.json")
    variants = load_json("variants/results_variants.json")
    spread = max(
        abs(round(variants[s]["linear"][m]["success_rate"], 3) - round(base[s][m]["success_rate"], 3))
        for s in base
        for m in base[s]
    )
    assert f"every method is within ±{spread:.3f} success of its true-lookahead row" in text


@pytest.mark.parametrize("path", [README, *DOCS, RESULTS / "README.md"], ids=lambda p: str(p.relative_to(ROOT)))
def test_named_code_exists(path):
    """Every `crowd_sim.…` / `sb3_crowd.…` name the page gives is importable, and not deprecated."""
    import importlib
    import warnings

    for ref in sorted(set(re.findall(r"`((?:crowd_sim|sb3_crowd)(?:\.\w+)+)", read(path)))):
        parts = ref.split(".")
        for i in range(len(parts), 0, -1):
            try:
                obj = importlib.import_module(".".join(parts[:i]))
            except ImportError:
                continue
            rest = parts[i:]
            break
        with warnings.catch_warnings():
            warnings.simplefilter("error", DeprecationWarning)
            for attr in rest:
                assert hasattr(obj, attr), f"{path.name}: `{ref}` does not exist"
                obj = getattr(obj, attr)
