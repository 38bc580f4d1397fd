"""Figures of ``flexarm compare``: tip paths over the desired path, tip error and joint torques
against time (nominal plant), and the robustness maps over the mismatch grid.

    python -m harness.compare_figures DIR

draws them again from a study's folder (``comparison.csv``, ``study.json`` and ``nominal_runs/``).
"""
from __future__ import annotations

import csv
import json
import math
import sys
from pathlib import Path

import numpy as np


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def comparison_figures(rows, traces, grid, out_dir) -> list:
    """Write the figures into ``out_dir``; ``traces[(controller, segments)]`` the nominal runs'
    columns, ``grid`` the mismatch factors by parameter. A law whose nominal run failed or went
    unstable is left out of the time plots and named under them with its status (its torques
    before the stop would set the scale). The maps of one metric share one colour scale, so that
    the laws compare at a glance. Returns the paths."""
    plt = _plt()
    out = Path(out_dir)
    paths = []
    status = {(r["controller"], r["segments"]): r for r in rows if r["case"] == "nominal"}
    # one colour per law, in the study's order of the laws, in every figure
    laws = list(dict.fromkeys([r["controller"] for r in rows] + [c for c, _ in traces]))
    for n in sorted({k[1] for k in traces} | {k[1] for k in status}):
        runs = sorted(((c, r) for (c, m), r in traces.items() if m == n and status.get((c, m), {}).get("status", "ok") == "ok"),
                      key=lambda cr: laws.index(cr[0]))
        stopped = [f"{c}: {r['status']} ({r.get('message', '')[:70]})" for (c, m), r in status.items()
                   if m == n and r["status"] != "ok"]
        if not runs and not stopped:
            continue
        fig, ax = plt.subplots(1, 4, figsize=(19, 4.4))
        if runs:
            first = runs[0][1]
            ax[0].plot(first["controller.x_des[2]"], first["controller.y_des[2]"], "k--", lw=2, label="desired")
        for c, r in runs:
            color = f"C{laws.index(c) % 10}"
            ax[0].plot(r["plant.x_tip[2]"], r["plant.y_tip[2]"], lw=1, color=color, label=c)
            e = np.hypot(r["plant.x_tip[2]"] - r["controller.x_des[2]"], r["plant.y_tip[2]"] - r["controller.y_des[2]"])
            ax[1].semilogy(r["time"], np.maximum(e, 1e-9), lw=1, color=color, label=c)
            ax[2].plot(r["time"], r["controller.tau[1]"], lw=1, color=color, label=c)
            ax[3].plot(r["time"], r["controller.tau[2]"], lw=1, color=color, label=c)
        ax[0].set(xlabel="x (m)", ylabel="y (m)", title=f"end-effector path, 2x{n}", aspect="equal")
        ax[1].set(xlabel="t (s)", ylabel="tip error (m)", title="distance of the tip from the desired point")
        ax[2].set(xlabel="t (s)", ylabel="tau[1] (N m)", title="shoulder torque")
        ax[3].set(xlabel="t (s)", ylabel="tau[2] (N m)", title="elbow torque")
        for a in ax:
            a.grid(alpha=0.3)
        if runs:
            ax[0].legend(fontsize=7)
        if stopped:
            fig.text(0.01, 0.01, "not shown: " + "; ".join(stopped), fontsize=7, color="#b71c1c")
        fig.tight_layout(rect=(0, 0.05 if stopped else 0, 1, 1))
        p = out / f"nominal_2x{n}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    names = list(grid)
    if names:
        for metric in ("rms_tip_error_m", "residual_vibration_m"):
            for n in sorted({r["segments"] for r in rows}):
                mine = [r for r in rows if r["segments"] == n]
                ctrls = list(dict.fromkeys(r["controller"] for r in mine))
                values = [float(r[metric]) for r in mine if r["status"] == "ok" and _number(r.get(metric))]
                norm = None
                if values:
                    import matplotlib.colors as mcolors
                    lo, hi = math.log10(max(min(values), 1e-12)), math.log10(max(max(values), 1e-12))
                    norm = mcolors.Normalize(vmin=lo, vmax=hi if hi > lo else lo + 1e-3)
                fig, axes = plt.subplots(1, len(ctrls), figsize=(3.3 * len(ctrls) + 1.2, 3.4), squeeze=False)
                im = None
                for ax, c in zip(axes[0], ctrls):
                    im = _map(ax, [r for r in mine if r["controller"] == c], grid, names, metric, norm) or im
                    ax.set_title(c, fontsize=9)
                fig.suptitle(f"{metric} on mismatched plants, 2x{n}: log10 of m, one scale for all laws "
                             "(x: unstable or failed)", fontsize=10)
                fig.tight_layout(rect=(0, 0, 0.93, 1))
                if im is not None:
                    fig.colorbar(im, cax=fig.add_axes((0.945, 0.15, 0.012, 0.7)), label="log10 m")
                p = out / f"robustness_{metric}_2x{n}.png"
                fig.savefig(p, dpi=110)
                plt.close(fig)
                paths.append(p)
    return paths


def _number(v) -> bool:
    try:
        return math.isfinite(float(v))
    except (TypeError, ValueError):
        return False


def _factor(case, name):
    if case == "nominal":
        return 1.0
    for part in case.split(","):
        k, _, v = part.partition("=x")
        if k == name:
            return float(v)
    return 1.0


def _map(ax, rows, grid, names, metric, norm=None):
    x = names[0]
    y = names[1] if len(names) > 1 else None
    xs = sorted(grid[x])
    ys = sorted(grid[y]) if y else [1.0]
    Z = np.full((len(ys), len(xs)), math.nan)
    bad = []

    def cell(values, f):
        # the case names give the factors to 3 significant digits (``m_payload=x1.62``)
        k = int(np.argmin([abs(v - f) for v in values]))
        return k if abs(values[k] - f) <= 5e-3 * max(abs(values[k]), 1e-12) else None

    # the grid's cases only (the nominal plant where the grid holds it): a parameter varied alone
    # beside the grid (friction off) has no cell here
    rows = [r for r in rows if r["case"] == "nominal"
            or all(part.partition("=x")[0] in names for part in r["case"].split(","))]
    for r in rows:
        i = cell(ys, _factor(r["case"], y)) if y else 0
        j = cell(xs, _factor(r["case"], x))
        if i is None or j is None:
            continue
        if r["status"] == "ok" and _number(r.get(metric)):
            Z[i, j] = float(r[metric])
        else:
            bad.append((j, i))
    with np.errstate(divide="ignore", invalid="ignore"):
        im = ax.imshow(np.log10(Z), origin="lower", aspect="auto", cmap="viridis", norm=norm)
    for j, i in bad:
        ax.text(j, i, "x", ha="center", va="center", color="red", fontsize=12)
    ax.set_xticks(range(len(xs)), [f"{v:.3g}" for v in xs], fontsize=7)
    ax.set_yticks(range(len(ys)), [f"{v:.3g}" for v in ys], fontsize=7)
    ax.set_xlabel(f"{x} factor", fontsize=8)
    if y:
        ax.set_ylabel(f"{y} factor", fontsize=8)
    if norm is None:
        ax.figure.colorbar(im, ax=ax, label="log10 m")
        return None
    return im


def figures_from_folder(out_dir) -> list:
    """Draw the figures of a finished study again from its folder; returns the paths."""
    from harness.compare import read_results

    out = Path(out_dir)
    study = json.loads((out / "study.json").read_text())
    rows = []
    for r in csv.DictReader(open(out / "comparison.csv")):
        r["segments"] = int(r["segments"])
        rows.append(r)
    traces = {}
    for path in sorted((out / "nominal_runs").glob("*_2x*.csv")):
        c, _, n = path.stem.rpartition("_2x")
        traces[(c, int(n))] = read_results(path.read_bytes())
    return comparison_figures(rows, traces, {k: [float(v) for v in vs] for k, vs in study["mismatch"].items()}, out)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    for p in figures_from_folder(sys.argv[1]):
        print(p)
