"""`sb3-crowd report`: the HTML page, its figures, and the page in a real headless browser."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import pytest

from sb3_crowd.evaluation import METRICS, REPORT_KEYS, EpisodeRecord, summarize
from sb3_crowd.report import PAGE, make_report, worst_cases

INVISIBLE = "CrowdNav/CircleCrossing-v0"
#: Chromium (Debian's package `chromium`, installed best effort by .ci/setup) or Chrome.
BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


class _Page(HTMLParser):
    """The images, links and metric-table rows of a page."""

    def __init__(self):
        super().__init__()
        self.images, self.urls, self.rows, self.headers = [], [], [], []
        self.body = {}
        self._in_table = False
        self._in_head = False
        self._cell = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.images.append(a)
        for key in ("src", "href"):
            if key in a:
                self.urls.append(a[key])
        if tag == "body":
            self.body = a
        if tag == "table" and a.get("id") == "metrics-table":
            self._in_table = True
        if self._in_table and tag == "thead":
            self._in_head = True
        if self._in_table and tag == "tr" and "data-key" in a:
            self.rows.append(a["data-key"])
        if self._in_head and tag == "th":
            self._cell = ""

    def handle_data(self, data):
        if self._cell is not None:
            self._cell += data

    def handle_endtag(self, tag):
        if tag == "th" and self._cell is not None:
            self.headers.append(self._cell.strip())
            self._cell = None
        if tag == "thead":
            self._in_head = False
        if tag == "table":
            self._in_table = False


def parse(text: str) -> _Page:
    p = _Page()
    p.feed(text)
    return p


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    import torch as th

    out = tmp_path_factory.mktemp("report")
    threads = th.get_num_threads()
    th.set_num_threads(1)  # one-observation forwards: more threads only contend on a shared machine
    try:
        result = make_report(["sarl-invisible", "orca"], INVISIBLE, out, episodes=3, worst=1, progress=False)
    finally:
        th.set_num_threads(threads)
    return out, result


def test_report_writes_the_page_and_every_figure(report):
    out, result = report
    assert result["page"] == str(out / PAGE)
    page = parse((out / PAGE).read_text())
    srcs = [img["src"] for img in page.images]
    assert srcs == result["images"] and len(srcs) == len(set(srcs))
    for src in srcs:
        assert (out / src).stat().st_size > 1000, src
    per_episode = [k for k in REPORT_KEYS if METRICS[k].per_episode or METRICS[k].measure]
    assert {f"distribution_{k}.png" for k in per_episode} <= set(srcs)
    assert "outcomes.png" in srcs and "animation.gif" in srcs
    assert any(re.fullmatch(r"worst_case\d+\.png", s) for s in srcs)


def test_report_table_has_every_metric_with_its_interval(report):
    out, result = report
    text = (out / PAGE).read_text()
    page = parse(text)
    assert page.rows == list(REPORT_KEYS)
    assert page.headers == ["metric", "better", "sarl-invisible", "ORCA"]
    sarl = result["runs"][0]
    ci = sarl.intervals["success_rate_ci"]
    assert f"[{ci[0]:.3f}, {ci[1]:.3f}]" in text
    assert sarl.metrics["episodes"] == 3


def test_report_page_is_self_contained(report):
    out, _ = report
    page = parse((out / PAGE).read_text())
    for url in page.urls:
        assert not re.match(r"[a-z]+:", url), url  # nothing fetched from the network
        assert "/" not in url and (out / url).is_file(), url


def test_worst_cases_order():
    recs = [
        EpisodeRecord(0, "success", 10.0, 40, 0.30, 0, 0.3, 8.0),
        EpisodeRecord(1, "timeout", 25.0, 100, 0.0, 0, 0.3, 8.0),
        EpisodeRecord(2, "collision", 5.0, 20, -0.10, 0, -0.1, 4.0),
        EpisodeRecord(3, "collision", 2.0, 8, -0.20, 0, -0.1, 2.0),
        EpisodeRecord(4, "success", 12.0, 48, 0.25, 0, 0.3, 9.0),
    ]
    m = summarize(recs)
    assert worst_cases(m, 10) == [3, 2, 1, 4, 0]
    assert worst_cases(m, 2) == [3, 2] and worst_cases(m, 0) == []


def test_cli_report_orca(tmp_path, capsys):
    from sb3_crowd.cli import main

    out = tmp_path / "r"
    argv = ["report", "--model", "orca", "--episodes", "2", "--worst", "0", "--out", str(out)]
    assert main(argv + ["--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "| ORCA |" in printed and "95% intervals: success [" in printed and "index.html" in printed
    text = (out / PAGE).read_text()
    assert "sb3-crowd report --model orca --env CrowdNav/CircleCrossing-v0" in text
    assert "worst_case" not in text and (out / "animation.gif").is_file()  # the worst case, animated anyway


def test_cli_report_user_errors(tmp_path, capsys):
    from sb3_crowd.cli import main

    out = str(tmp_path / "r")
    assert main(["report", "--model", "orca", "--model", "orca", "--out", out, "--episodes", "2"]) == 2
    assert "LABEL=SPEC" in capsys.readouterr().err
    assert main(["report", "--model", "orca", "--env", "CrowdNav/Nope-v0", "--out", out]) == 2
    assert "CrowdNav/Nope-v0" in capsys.readouterr().err
    assert main(["report", "--model", "no/such/model.zip", "--out", out]) == 2
    assert main(["report", "--model", "orca", "--worst", "-1", "--out", out]) == 2
    with pytest.raises(SystemExit):
        main(["report", "--out", out])  # --model is required


# -- a real browser --------------------------------------------------------------------------------
def _browser():
    for name in BROWSERS:
        path = shutil.which(name)
        if path:
            return path
    return None


def _dump_dom(page: Path, profile: Path) -> str:
    """The page's DOM after its load event, from a headless browser (no network, fresh profile)."""
    browser = _browser()
    cmd = [
        browser,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        f"--user-data-dir={profile}",
        "--virtual-time-budget=10000",  # run the page's load handler before dumping
        "--dump-dom",
        page.resolve().as_uri(),
    ]
    env = dict(os.environ, HOME=str(profile))
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=180, env=env)
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


@pytest.mark.skipif(_browser() is None, reason="no Chromium installed (Debian: apt-get install chromium)")
def test_report_in_a_headless_browser(report, tmp_path):
    out, result = report
    dom = _dump_dom(out / PAGE, tmp_path / "profile")
    page = parse(dom)
    assert page.body.get("data-ready") == "1", "the page's load handler did not run"
    n = len(result["images"])
    assert n > 20
    assert page.body.get("data-images-total") == str(n)
    assert page.body.get("data-images-loaded") == str(n), "some images did not load"
    assert all(img.get("data-loaded") == "1" for img in page.images)
    assert page.rows == list(REPORT_KEYS)  # the table, as the browser parsed it


@pytest.mark.skipif(_browser() is None, reason="no Chromium installed (Debian: apt-get install chromium)")
def test_headless_browser_notices_a_missing_image(report, tmp_path):
    out, result = report
    broken = tmp_path / "broken"
    shutil.copytree(out, broken)
    (broken / "outcomes.png").unlink()
    page = parse(_dump_dom(broken / PAGE, tmp_path / "profile"))
    n = len(result["images"])
    assert page.body.get("data-images-loaded") == str(n - 1)
    missing = [img["src"] for img in page.images if img.get("data-loaded") == "0"]
    assert missing == ["outcomes.png"]
