"""The README's and docs/'s snippets run as written (each in a fresh interpreter).

Every ```python block of README.md and docs/*.md runs, unless the line before its fence says
``<!-- doctest: skip (reason) -->``. A block may shrink its work for CI with
``<!-- doctest: sub OLD => NEW; OLD2 => NEW2 -->`` (plain text replacements, e.g. fewer training
steps); a ```bash block runs only when it carries such a directive (``<!-- doctest: run -->``
runs it unchanged). Commands named ``sb3-crowd``/``python`` resolve to this interpreter's venv.
"""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FILES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^```(\w+)\s*$")
DIRECTIVE = re.compile(r"<!--\s*doctest:\s*(.*?)\s*-->")


def snippets():
    """(file, line, language, code) of every block that is to run."""
    found = []
    for path in FILES:
        lines = path.read_text().splitlines()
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
            code = "\n".join(lines[i + 1:j])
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
            found.append(pytest.param(path, lang, code, id=f"{path.name}:{start + 1}"))
    return found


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
    """gymnasium, SB3, rl-zoo3 and PettingZoo each have at least one snippet that runs."""
    code = "\n".join(p.values[2] for p in snippets())
    for needle in ("gym.make(", "DVL(", "sb3_crowd.zoo", "parallel_env("):
        assert needle in code, f"no tested snippet uses {needle}"
