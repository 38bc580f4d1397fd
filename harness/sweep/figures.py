"""A sweep's figures, drawn from its ``runs.csv``: heat maps of a metric over two varied names
(:func:`heat_map`, one panel per value of the others, one colour scale for all panels) and, when
``step`` and ``Kc`` vary, the stability map of the coupling schemes (:func:`stability_map`).
:func:`sweep_figures` draws those a sweep draws at its end.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from fmu_src.parameters import LINK_PARAMETERS, SCALAR_PARAMETERS
from harness.sweep.spec import SweepSpec, _canonical, _is_number
from harness.sweep.store import _float, read_runs

def _rows_of(spec: SweepSpec, out: Path) -> list:
    """The rows of ``runs.csv`` that belong to ``spec``, with the varied values of the spec."""
    if not (out / "runs.csv").exists():
        return []
    _, rows = read_runs(out / "runs.csv")
    by_key = {spec.key(r): r for r in spec.runs}
    got = []
    for r in rows:
        if r.get("run") in by_key:
            got.append({**r, **by_key[r["run"]]})
    return got


def _numeric(name, rows) -> bool:
    return all(_is_number(r[name]) for r in rows)


#: What each metric of ``runs.csv`` is, with its unit: the colour bar's label of a heat map.
METRIC_LABELS = {"max_abs_phi_11_deg": "max |phi_11| (deg)", "max_tip_error_m": "max tip error (m)",
                 "coupling_energy_J": "energy created by the coupling (J)",
                 "passivity_min_J": "min passivity observer (J)", "run_time_s": "run time (s)"}
#: Metrics spanning decades: drawn on a logarithmic colour scale.
LOG_METRICS = ("max_tip_error_m", "run_time_s")
#: The units of the `flexarm simulate` options a spec may vary (plant parameters: their own).
OPTION_UNITS = {"step": "s", "stop_time": "s", "output_interval": "s", "Kc": "N/m", "Cc": "N s/m",
                "T_task": "s", "tolerance": "relative", "segments": "bars per link"}
#: Axis names of the options whose contract name says little on a plot.
OPTION_WORDS = {"step": "communication step", "stop_time": "stop time", "output_interval": "output interval",
                "T_task": "task time T_task", "segments": "segments"}


def axis_label(name: str) -> str:
    """A varied name with its unit, for an axis: ``"communication step (s)"``, ``"Kc (N/m)"``."""
    unit = OPTION_UNITS.get(name)
    if unit is None:
        known = {**LINK_PARAMETERS, **SCALAR_PARAMETERS}.get(name)
        unit = known[1].replace(".", " ").replace("m2", "m^2").replace("s2", "s^2") if known else None
    words = OPTION_WORDS.get(name, name)
    if name == "segments":
        return "bars per link"
    return f"{words} ({unit})" if unit else words


def short_number(v) -> str:
    """A number in few characters, to fit a heat map's cell or tick: 3 significant digits and an
    exponent without padding (``"2.13e-5"``, ``"0.001"``, ``"4e+5"`` as ``"4e5"``)."""
    text = f"{v:.3g}"
    if "e" in text:
        mant, exp = text.split("e")
        text = f"{mant}e{int(exp)}"
    return text


def _cells(ax, xs, ys, values, colors=None, labels=None, norm=None, cmap=None):
    """Draw a categorical grid of cells (x values x y values) on ``ax``: ``values[(x, y)]`` a
    category index into ``colors``, or a number coloured by ``cmap`` and ``norm`` (shared by
    every panel of a figure) and written in the cell (NaN: a grey cell, with ``labels[(x, y)]``)."""
    import matplotlib.colors as mcolors
    import numpy as np

    xi = {v: i for i, v in enumerate(xs)}
    yi = {v: i for i, v in enumerate(ys)}
    grid = np.full((len(ys), len(xs)), np.nan)
    for (x, y), v in values.items():
        grid[yi[y], xi[x]] = v
    if colors is not None:
        im = ax.imshow(grid, origin="lower", cmap=mcolors.ListedColormap(colors), vmin=-0.5,
                       vmax=len(colors) - 0.5, aspect="auto")
    else:
        im = ax.imshow(np.ma.masked_invalid(grid), origin="lower", cmap=cmap, norm=norm, aspect="auto")
        size = 8 if len(xs) <= 6 else 7
        for (x, y), v in values.items():
            if np.isfinite(v):
                r, g, b, _ = cmap(norm(v))
                dark = 0.299 * r + 0.587 * g + 0.114 * b < 0.5  # white on dark cells, black on light ones
                ax.text(xi[x], yi[y], short_number(v), ha="center", va="center", fontsize=size,
                        color="white" if dark else "black")
            else:
                ax.text(xi[x], yi[y], (labels or {}).get((x, y), ""), ha="center", va="center", fontsize=size,
                        color="black")
    ax.set_xticks(np.arange(len(xs) + 1) - 0.5, minor=True)
    ax.set_yticks(np.arange(len(ys) + 1) - 0.5, minor=True)
    ax.grid(which="minor", color="white", linewidth=1.5)
    ax.tick_params(which="minor", length=0)
    ax.set_xticks(range(len(xs)), [short_number(v) for v in xs], rotation=45 if len(xs) > 5 else 0)
    ax.set_yticks(range(len(ys)), [short_number(v) for v in ys])
    return im


def _scheme_order(key):
    """Sort key of panels: coupling schemes in the order of :data:`harness.scenarios.SCHEMES`."""
    from harness.scenarios import SCHEMES

    return [(list(SCHEMES).index(json.loads(v)) if o == "coupling" and json.loads(v) in SCHEMES else 99, v)
            for o, v in key]


def _panels(rows, x, y, others):
    """Rows grouped by the values of the other varied names (one panel each)."""
    groups = {}
    for r in rows:
        groups.setdefault(tuple((o, json.dumps(_canonical(r[o]))) for o in others), []).append(r)
    return groups


def _panel_title(key):
    return ", ".join(f"{o} = {json.loads(v) if not isinstance(json.loads(v), float) else format(json.loads(v), 'g')}"
                     for o, v in key) or "all runs"


#: Panels drawn at most per figure (one per value of the varied names other than x and y).
MAX_PANELS = 16


def heat_map_figure(spec: SweepSpec, out_dir, metric: str, x: str, y: str):
    """The figure of :func:`heat_map` (matplotlib), or None if there is nothing to draw.

    Every panel is coloured on one scale, the metric's range over all panels (logarithmic for
    :data:`LOG_METRICS`), with one colour bar for the figure, so that the same colour is the same
    value in every panel."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.colors as mcolors
    import matplotlib.pyplot as plt
    import numpy as np

    out = Path(out_dir)
    rows = _rows_of(spec, out)
    if not rows or not (_numeric(x, rows) and _numeric(y, rows)):
        return None
    others = [n for n in spec.varied if n not in (x, y)]
    groups = _panels(rows, x, y, others)
    if len(groups) > MAX_PANELS:
        return None

    # a run that did not finish has no value here (its metrics are those of the part recorded)
    def value(r):
        v = _float(r[metric])
        return v if r["status"] == "ok" and v is not None and math.isfinite(v) else float("nan")

    finite = np.array([v for v in map(value, rows) if math.isfinite(v)])
    log = metric in LOG_METRICS and finite.size > 0 and finite.min() > 0 and finite.max() > finite.min()
    lo, hi = (finite.min(), finite.max()) if finite.size else (0.0, 1.0)
    if hi == lo:
        lo, hi = lo - 0.5 * (abs(lo) or 1.0), hi + 0.5 * (abs(hi) or 1.0)
    norm = mcolors.LogNorm(vmin=lo, vmax=hi) if log else mcolors.Normalize(vmin=lo, vmax=hi)
    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="#d9d9d9")

    ncol = min(len(groups), 4)
    nrow = math.ceil(len(groups) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.4 * ncol + 1.0, 3.2 * nrow + 0.5), squeeze=False,
                             layout="constrained")
    mappable = None
    for ax, key in zip(axes.flat, sorted(groups, key=_scheme_order)):
        rs = groups[key]
        xs, ys = sorted({r[x] for r in rs}), sorted({r[y] for r in rs})
        if len(xs) * len(ys) <= len(rs):
            mappable = _cells(ax, xs, ys, {(r[x], r[y]): value(r) for r in rs},
                              labels={(r[x], r[y]): r["status"] for r in rs}, norm=norm, cmap=cmap)
        else:
            pts = [(r[x], r[y], value(r)) for r in rs if math.isfinite(value(r))]
            mappable = ax.scatter([p[0] for p in pts], [p[1] for p in pts], c=[p[2] for p in pts], s=40,
                                  cmap=cmap, norm=norm)
            for scale, name in ((ax.set_xscale, x), (ax.set_yscale, y)):
                v = [r[name] for r in rs]
                if min(v) > 0 and max(v) / min(v) > 20:
                    scale("log")
        ax.set(xlabel=axis_label(x), ylabel=axis_label(y), title=_panel_title(key))
    for ax in list(axes.flat)[len(groups):]:
        ax.set_visible(False)
    label = METRIC_LABELS.get(metric, metric)
    fig.colorbar(mappable, ax=[a for a in axes.flat[:len(groups)]], label=label, shrink=0.9, pad=0.02)
    fig.suptitle(f"{spec.scenario}: {label}" + (" (grey: run did not finish)" if any(
        not math.isfinite(value(r)) for r in rows) else ""), fontsize=10)
    return fig


def heat_map(spec: SweepSpec, out_dir, metric: str, x: str, y: str):
    """``heat_map_<metric>.png``: ``metric`` over the varied ``x`` and ``y``, one panel per value
    of the other varied names, one colour scale for all panels. A grid is drawn as cells with their
    values written in, sampled points as coloured dots; a run without the metric is left grey.
    Returns the path, or None if there is nothing to draw."""
    import matplotlib.pyplot as plt

    from harness.plotting import tidy_log_axes

    fig = heat_map_figure(spec, out_dir, metric, x, y)
    if fig is None:
        return None
    tidy_log_axes(fig)
    path = Path(out_dir) / f"heat_map_{metric}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


#: The stability map's categories: name, colour.
STABILITY = (("passive", "#4caf50"), ("stable, not passive", "#ffb300"), ("unstable", "#e53935"),
             ("failed or timeout", "#9e9e9e"))


def stability_category(row: dict) -> int:
    """Index into :data:`STABILITY` of a ``runs.csv`` row."""
    if row["status"] == "unstable":
        return 2
    if row["status"] != "ok":
        return 3
    return 0 if row.get("passive") == "true" else 1


def stability_map(spec: SweepSpec, out_dir):
    """``stability_map.png``: for each coupling scheme, passive / not passive / unstable over the
    communication step x ``Kc`` (needs both among the varied names). Returns the path or None."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    out = Path(out_dir)
    if "step" not in spec.varied or "Kc" not in spec.varied:
        return None
    rows = _rows_of(spec, out)
    if not rows:
        return None
    coupling = lambda r: r.get("coupling", spec.fixed.get("coupling", "gauss-seidel"))  # noqa: E731
    others = [n for n in spec.varied if n not in ("step", "Kc", "coupling")]
    groups = {}
    for r in rows:
        groups.setdefault((coupling(r),) + tuple(json.dumps(_canonical(r[o])) for o in others), []).append(r)
    if len(groups) > MAX_PANELS:
        return None
    from harness.scenarios import SCHEMES

    order = sorted(groups, key=lambda k: (list(SCHEMES).index(k[0]) if k[0] in SCHEMES else 99, k[1:]))
    ncol = min(len(order), 4)
    nrow = math.ceil(len(order) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.6 * ncol, 3.3 * nrow + 0.6), squeeze=False)
    for ax, k in zip(axes.flat, order):
        rs = groups[k]
        xs, ys = sorted({r["step"] for r in rs}), sorted({r["Kc"] for r in rs})
        _cells(ax, xs, ys, {(r["step"], r["Kc"]): stability_category(r) for r in rs}, colors=[c for _, c in STABILITY])
        extra = ", ".join(f"{o} = {json.loads(v):g}" for o, v in zip(others, k[1:]))
        ax.set(xlabel=axis_label("step"), ylabel=axis_label("Kc"), title=k[0] + (f"\n{extra}" if extra else ""))
    for ax in list(axes.flat)[len(order):]:
        ax.set_visible(False)
    fig.legend(handles=[Patch(color=c, label=n) for n, c in STABILITY], loc="lower center", ncol=4, fontsize=8)
    fig.suptitle(f"{spec.scenario}: stability of the coupling schemes", fontsize=10)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    path = out / "stability_map.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def sweep_figures(spec: SweepSpec, out_dir) -> list:
    """The figures of a sweep from its ``runs.csv``: heat maps of ``max_abs_phi_11_deg`` and
    ``max_tip_error_m`` over the first two numeric varied names, and :func:`stability_map`."""
    out = Path(out_dir)
    rows = _rows_of(spec, out)
    numeric = [n for n in spec.varied if rows and _numeric(n, rows)]
    paths = []
    if len(numeric) >= 2:
        for metric in ("max_abs_phi_11_deg", "max_tip_error_m"):
            paths.append(heat_map(spec, out, metric, numeric[0], numeric[1]))
    paths.append(stability_map(spec, out))
    return [p for p in paths if p is not None]
