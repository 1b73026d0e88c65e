"""``sb3-crowd report``: one HTML page that compares policies on the reference cases.

    sb3-crowd report --model sarl-invisible --model orca --env CrowdNav/CircleCrossing-v0 --out report

Each ``--model`` (a model path, a shipped model name, ``orca`` for the ORCA baseline, optionally
``LABEL=SPEC``) is evaluated with :func:`sb3_crowd.evaluation.evaluate` on the same cases. Written
to ``out``:

- ``index.html``: one self-contained page (inline style and script, nothing fetched from the
  network) that shows the PNGs beside it: the table of every :data:`~sb3_crowd.evaluation.REPORT_KEYS`
  metric per model with its 95% interval, each metric's distribution per model, the outcome of
  every case per model as a grid, the worst cases' trajectories and one animation;
- ``distribution_<key>.png``: a share of episodes as a bar with its Wilson interval, any other
  metric as a box plot of its per-episode values (mean: diamond, its bootstrap interval: bar);
- ``outcomes.png``: one cell per case and model, coloured by how the episode ended;
- ``worst_case<k>.png``: every model on case ``k``, side by side, for the ``worst`` worst cases of
  each model (collisions first, then timeouts, each by lowest discounted return);
- ``animation.gif``: the first model's worst case (time, paths, attention where the model has it).

After the page loads, a script records on ``<body>`` how many of its images loaded
(``data-images-loaded`` of ``data-images-total``, each ``<img>`` gets ``data-loaded``), which
``tests/test_report.py`` reads from a headless browser.
"""

from __future__ import annotations

import html
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Union

import numpy as np

from sb3_crowd import evaluation
from sb3_crowd.evaluation import METRICS, REPORT_KEYS, Episodes, evaluate, interval_kind, intervals

#: The page's file name in ``out``.
PAGE = "index.html"
#: How an episode ended: its colour in the outcome grid, and its order among the worst cases.
OUTCOME_COLORS = {"success": "#3a9d5d", "timeout": "#f2a541", "collision": "#d1495b"}
_SEVERITY = {"collision": 0, "timeout": 1, "success": 2}


@dataclass
class ModelRun:
    """One ``--model`` of the report: its spec, label, metrics (with records) and intervals."""

    spec: str
    label: str
    policy: Any  # a visualize.PolicySpec
    metrics: Dict[str, Any]
    intervals: Dict[str, Optional[List[float]]]

    @property
    def episodes(self) -> Episodes:
        return Episodes.of(self.metrics)


def worst_cases(metrics: Dict[str, Any], k: int) -> List[int]:
    """The ``k`` worst cases of an evaluation: collisions, then timeouts, then successes, each in
    order of discounted return (lowest first; ties by case number)."""
    ep = Episodes.of(metrics)
    order = sorted(
        range(len(ep)), key=lambda i: (_SEVERITY.get(str(ep.event[i]), 0), ep.discounted_reward[i], ep.case[i])
    )
    return [int(ep.case[i]) for i in order[: max(0, int(k))]]


def make_report(
    models: Sequence[str],
    env: str = "CrowdNav/CircleCrossing-v0",
    out: Union[str, Path] = "report",
    episodes: int = 500,
    *,
    split: str = "test",
    first_case: int = 0,
    worst: int = 3,
    animation: bool = True,
    safety_space: float = 0.0,
    progress: bool = True,
    command: Optional[str] = None,
    **overrides: Any,
) -> Dict[str, Any]:
    """Evaluate every model of ``models`` on the same cases and write the report to ``out``.

    ``overrides``: env config fields for every model (``human_num=10``); ORCA also gets
    ``action_type="velocity"``. Returns ``{"page": path of index.html, "images": [file names],
    "runs": [ModelRun, ...]}``. Checks the env and the numbers before loading any model.
    """
    from crowd_sim.env import env_config
    from sb3_crowd.visualize import resolve_policy

    if not models:
        raise ValueError("give at least one --model")
    if int(episodes) < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if int(worst) < 0:
        raise ValueError(f"worst must be >= 0, got {worst}")
    env_config(env, **overrides)  # unknown env id or field: fail before loading models
    specs = [resolve_policy(m, safety_space) for m in models]
    labels = [s.label for s in specs]
    if len(set(labels)) != len(labels):
        raise ValueError(f"two models have the same label ({labels}); name them with LABEL=SPEC")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = []
    for spec_text, spec in zip(models, specs):
        if progress:
            print(f"evaluating {spec.label} on {episodes} {split} cases of {env}", file=sys.stderr, flush=True)
        m = evaluate(
            spec.policy,
            env,
            int(episodes),
            split=split,
            first_case=int(first_case),
            progress=progress,
            **{**spec.overrides, **overrides},
        )
        runs.append(ModelRun(str(spec_text), spec.label, spec, m, intervals(m, REPORT_KEYS)))

    images: List[str] = []
    dist = [k for k in REPORT_KEYS if METRICS[k].per_episode or METRICS[k].measure]
    for key in dist:
        images.append(_plot_distribution(runs, key, out))
    images.append(_plot_outcomes(runs, out))
    worst_figs = _plot_worst(runs, env, split, int(worst), out, overrides)
    images += [w["file"] for w in worst_figs]
    anim = None
    if animation:
        anim = _animate(runs[0], worst_figs, env, split, out, overrides)
        images.append(anim["file"])
    page = out / PAGE
    page.write_text(
        _page(runs, env, split, int(first_case), int(episodes), dist, worst_figs, anim, command), encoding="utf-8"
    )
    return {"page": str(page), "images": images, "runs": runs}


# -- figures ---------------------------------------------------------------------------------------
_MODEL_COLORS = ("#3b75af", "#c44e52", "#55a868", "#8172b2", "#ccb974", "#64b5cd")


def _horizontal() -> Dict[str, Any]:
    """boxplot's keyword for horizontal boxes (``vert`` is deprecated from matplotlib 3.10)."""
    import matplotlib

    major, minor = (int(x) for x in matplotlib.__version__.split(".")[:2])
    return {"orientation": "horizontal"} if (major, minor) >= (3, 10) else {"vert": False}


def _color(i: int) -> str:
    return _MODEL_COLORS[i % len(_MODEL_COLORS)]


def _save(fig, path: Path) -> str:
    fig.savefig(path, dpi=100, bbox_inches="tight")
    return path.name


def _plot_distribution(runs: Sequence[ModelRun], key: str, out: Path) -> str:
    """``distribution_<key>.png``: a share as bars with Wilson intervals, else box plots per model."""
    from sb3_crowd.visualize import new_figure

    metric = METRICS[key]
    n = len(runs)
    fig = new_figure(4.4, 0.9 + 0.42 * n, dpi=100)
    ax = fig.add_subplot(1, 1, 1)
    y = np.arange(n)[::-1]
    if interval_kind(metric) == "wilson":
        for i, r in enumerate(runs):
            value = r.metrics[key] or 0.0
            ci = r.intervals.get(f"{key}_ci")
            err = None if ci is None else [[value - ci[0]], [ci[1] - value]]
            ax.barh(y[i], value, color=_color(i), height=0.6, xerr=err, capsize=3)
            ax.text(min(value, 1.0), y[i], f" {metric.format(value)}", va="center", fontsize=8)
        ax.set_xlim(0, 1.15)
        ax.set_xlabel(f"{metric.header}: share of episodes, 95% Wilson interval", fontsize=8)
    else:
        data = []
        for r in runs:
            v = metric.episode_values(r.episodes)
            data.append(v[np.isfinite(v)])
        parts = ax.boxplot(
            [d if len(d) else [np.nan] for d in data],
            positions=y,
            **_horizontal(),
            widths=0.55,
            patch_artist=True,
            showfliers=True,
            flierprops=dict(markersize=2, alpha=0.4),
        )
        for i, box in enumerate(parts["boxes"]):
            box.set_facecolor(_color(i))
            box.set_alpha(0.35)
        for i, r in enumerate(runs):
            value, ci = r.metrics[key], r.intervals.get(f"{key}_ci")
            if value is None:
                continue
            ax.plot([value], [y[i]], marker="D", color=_color(i), markersize=5, zorder=3)
            if ci is not None:
                ax.plot(ci, [y[i] + 0.36] * 2, color=_color(i), linewidth=3, solid_capstyle="butt")
        ax.set_xlabel(f"{metric.header}: per episode (diamond: mean, bar: its 95% interval)", fontsize=8)
    ax.set_yticks(y, [r.label for r in runs], fontsize=8)
    ax.set_ylim(-0.7, n - 0.3)
    ax.tick_params(axis="x", labelsize=7)
    ax.grid(axis="x", alpha=0.3)
    ax.set_title(f"{metric.label} ({key})", fontsize=9)
    return _save(fig, out / f"distribution_{key}.png")


def _plot_outcomes(runs: Sequence[ModelRun], out: Path) -> str:
    """``outcomes.png``: each model's cases as a grid of cells coloured by outcome."""
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    from sb3_crowd.visualize import new_figure

    names = list(OUTCOME_COLORS)
    n_cases = len(runs[0].episodes)
    cols = min(25, n_cases)
    rows = int(np.ceil(n_cases / cols))
    fig = new_figure(max(3.0, 0.22 * cols + 1.2), len(runs) * (0.22 * rows + 0.7) + 0.5, dpi=100)
    axes = fig.subplots(len(runs), 1, squeeze=False)[:, 0]
    cmap = ListedColormap(["#ffffff", *OUTCOME_COLORS.values()])
    for ax, r in zip(axes, runs):
        ep = r.episodes
        codes = np.array([names.index(str(e)) + 1 if str(e) in names else 0 for e in ep.event], dtype=float)
        grid = np.zeros(rows * cols)
        grid[:n_cases] = codes
        ax.imshow(grid.reshape(rows, cols), cmap=cmap, vmin=0, vmax=len(names), aspect="equal")
        ax.set_xticks(np.arange(-0.5, cols, 1), minor=True)
        ax.set_yticks(np.arange(-0.5, rows, 1), minor=True)
        ax.grid(which="minor", color="white", linewidth=0.6)
        ax.tick_params(which="minor", length=0)
        ax.set_xticks([])
        first = int(ep.case[0])
        ticks = np.arange(rows)[:: max(1, rows // 5)]
        ax.set_yticks(ticks, [f"case {first + t * cols}" for t in ticks], fontsize=7)
        counts = ", ".join(f"{int(np.sum(ep.event == e))} {e}" for e in names)
        ax.set_title(f"{r.label}: {counts}", fontsize=9, loc="left")
    handles = [Patch(color=c, label=e) for e, c in OUTCOME_COLORS.items()]
    fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=8, frameon=False)
    return _save(fig, out / "outcomes.png")


def _plot_worst(
    runs: Sequence[ModelRun], env: str, split: str, worst: int, out: Path, overrides: Dict[str, Any]
) -> List[Dict[str, Any]]:
    """``worst_case<k>.png`` for each model's ``worst`` worst cases: every model on the case."""
    from sb3_crowd.visualize import run_episode, save_comparison

    figs: List[Dict[str, Any]] = []
    seen: Dict[int, Dict[str, Any]] = {}
    for r in runs:
        for case in worst_cases(r.metrics, worst):
            if case in seen:
                seen[case]["worst_for"].append(r.label)
                continue
            traces = [run_episode(o.policy, env, case, split, **overrides) for o in runs]
            name = f"worst_case{case}.png"
            save_comparison(traces, out / name)
            seen[case] = dict(file=name, case=case, worst_for=[r.label], traces=traces)
            figs.append(seen[case])
    return figs


def _animate(
    run: ModelRun, worst: Sequence[Dict[str, Any]], env: str, split: str, out: Path, overrides: Dict[str, Any]
) -> Dict[str, Any]:
    """``animation.gif``: ``run``'s worst case (its trace from the worst-case figures when drawn)."""
    from sb3_crowd.visualize import run_episode, save_animation

    case = worst_cases(run.metrics, 1)[0]
    drawn = [w["traces"][0] for w in worst if w["case"] == case]  # traces[0] is the first model's
    trace = drawn[0] if drawn else run_episode(run.policy, env, case, split, **overrides)
    save_animation(trace, out / "animation.gif")
    return dict(file="animation.gif", case=case, label=run.label, event=trace.event)


# -- the page -------------------------------------------------------------------------------------
_STYLE = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 1.5rem auto;
       max-width: 1180px; padding: 0 1rem; color: #1d2330; }
h1 { font-size: 1.5rem; margin-bottom: 0.2rem; } h2 { font-size: 1.15rem; margin-top: 2rem;
     border-bottom: 1px solid #d8dce3; padding-bottom: 0.2rem; }
.meta { color: #5b6473; font-size: 0.85rem; } code { background: #f1f3f6; padding: 0 0.25rem; }
table { border-collapse: collapse; font-size: 0.85rem; margin: 0.5rem 0; }
th, td { border: 1px solid #d8dce3; padding: 0.25rem 0.55rem; text-align: right; }
th:first-child, td:first-child { text-align: left; } thead th { background: #eef1f5; }
td.best { font-weight: 700; } .ci { color: #5b6473; font-size: 0.78rem; } .dir { color: #8a93a2; }
.grid { display: grid; grid-template-columns: repeat(auto-fill, minmax(330px, 1fr)); gap: 0.8rem; }
figure { margin: 0; } figure img { max-width: 100%; height: auto; border: 1px solid #eceff3; }
figcaption { font-size: 0.8rem; color: #5b6473; } .cases { font-size: 0.8rem; word-break: break-word; }
"""

# After every image has loaded or failed (the load event), record the count on <body>.
_SCRIPT = """
window.addEventListener("load", function () {
  var images = Array.prototype.slice.call(document.images), loaded = 0;
  images.forEach(function (img) {
    var ok = img.complete && img.naturalWidth > 0;
    img.setAttribute("data-loaded", ok ? "1" : "0");
    if (ok) { loaded += 1; }
  });
  document.body.setAttribute("data-images-total", String(images.length));
  document.body.setAttribute("data-images-loaded", String(loaded));
  document.body.setAttribute("data-ready", "1");
});
"""


def _e(text: Any) -> str:
    return html.escape(str(text), quote=True)


def _best(values: List[Optional[float]], better: Optional[str]) -> Optional[int]:
    have = [(v, i) for i, v in enumerate(values) if v is not None]
    if better is None or len(have) < 2 or len({v for v, _ in have}) == 1:
        return None
    return (max if better == "higher" else min)(have)[1]


def _metrics_table(runs: Sequence[ModelRun]) -> str:
    head = "".join(f"<th>{_e(r.label)}</th>" for r in runs)
    lines = [
        '<table id="metrics-table">',
        f"<thead><tr><th>metric</th><th>better</th>{head}</tr></thead>",
        "<tbody>",
    ]
    for key in REPORT_KEYS:
        m = METRICS[key]
        values = [r.metrics[key] for r in runs]
        best = _best(values, m.better)
        cells = []
        for i, (r, v) in enumerate(zip(runs, values)):
            ci = r.intervals.get(f"{key}_ci")
            text = _e(m.format(v))
            if f"{key}_ci" in r.intervals:
                text += f' <span class="ci">{_e(evaluation.format_interval(m, ci))}</span>'
            cells.append(f"<td{' class=best' if i == best else ''}>{text}</td>")
        direction = {"higher": "↑", "lower": "↓"}.get(m.better, "")
        lines.append(
            f'<tr data-key="{_e(key)}"><td title="{_e(m.doc)}">{_e(m.header)} <code>{_e(key)}</code></td>'
            f'<td class="dir">{direction}</td>{"".join(cells)}</tr>'
        )
    lines += ["</tbody>", "</table>"]
    return "\n".join(lines)


def _case_list(cases: Sequence[int]) -> str:
    return ", ".join(str(c) for c in cases) if len(cases) else "none"


def _outcome_text(runs: Sequence[ModelRun]) -> str:
    parts = []
    for r in runs:
        ep = r.episodes
        for event in ("collision", "timeout"):
            cases = [int(c) for c, e in zip(ep.case, ep.event) if e == event]
            parts.append(f"<p class=cases><b>{_e(r.label)}</b>, {event} ({len(cases)}): {_case_list(cases)}</p>")
    if len(runs) > 1:
        events = np.array([r.episodes.event for r in runs])
        differ = [int(c) for c, col in zip(runs[0].episodes.case, events.T) if len(set(col)) > 1]
        parts.append(
            f"<p class=cases><b>cases whose outcome differs between models</b> ({len(differ)}): {_case_list(differ)}</p>"
        )
    return "\n".join(parts)


def _figure(src: str, caption: str, alt: str) -> str:
    return f'<figure><img src="{_e(src)}" alt="{_e(alt)}"><figcaption>{caption}</figcaption></figure>'


def _page(
    runs: Sequence[ModelRun],
    env: str,
    split: str,
    first_case: int,
    episodes: int,
    dist: Sequence[str],
    worst: Sequence[Dict[str, Any]],
    anim: Optional[Dict[str, Any]],
    command: Optional[str],
) -> str:
    from sb3_crowd import __version__

    names = " vs ".join(r.label for r in runs)
    cases = f"{split} cases {first_case}..{first_case + episodes - 1}"
    body = [
        f"<h1>{_e(names)}</h1>",
        f'<p class="meta">{_e(env)}, {_e(cases)} ({episodes} episodes per model), sb3-crowd {_e(__version__)}'
        + (f"; command: <code>{_e(command)}</code>" if command else "")
        + "</p>",
        '<h2 id="metrics">Metrics</h2>',
        '<p class="meta">Each cell: the metric over the episodes, then its 95% interval over the episodes '
        "(Wilson for shares of episodes, BCa bootstrap for means; fixed seed). Bold: the better model. "
        "Hover a metric for its definition; all of them: docs/evaluation.md.</p>",
        _metrics_table(runs),
        '<h2 id="distributions">Distributions per episode</h2>',
        '<div class="grid">',
        *(_figure(f"distribution_{k}.png", _e(METRICS[k].doc), f"distribution of {k}") for k in dist),
        "</div>",
        '<h2 id="outcomes">Outcome of every case</h2>',
        _figure("outcomes.png", "One cell per case, left to right and top to bottom.", "outcome grid"),
        _outcome_text(runs),
    ]
    if worst:
        body += ['<h2 id="worst">Worst cases</h2>', '<div class="grid">']
        for w in worst:
            ends = "; ".join(f"{_e(t.label)}: {_e(t.event)} at {t.duration:.2f} s" for t in w["traces"])
            caption = f"case {w['case']}, among the worst of {_e(', '.join(w['worst_for']))} ({ends})"
            body.append(_figure(w["file"], caption, f"trajectories of case {w['case']}"))
        body.append("</div>")
    if anim:
        body += [
            '<h2 id="animation">Animation</h2>',
            _figure(
                anim["file"],
                f"{_e(anim['label'])} on case {anim['case']} ({_e(anim['event'])}), real time",
                f"animation of case {anim['case']}",
            ),
        ]
    return (
        "<!DOCTYPE html>\n"
        '<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        f"<title>sb3-crowd report: {_e(names)}</title>\n<style>{_STYLE}</style>\n"
        f"<script>{_SCRIPT}</script>\n</head>\n"
        '<body data-ready="0">\n' + "\n".join(body) + "\n</body>\n</html>\n"
    )
