"""Figures of ``flexarm compare``: tip paths over the desired path, tip error and torques against
time (nominal plant), and the robustness maps over the mismatch grid."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def comparison_figures(rows, traces, grid, out_dir) -> list:
    """Write the figures into ``out_dir``; ``traces[(controller, segments)]`` the nominal runs'
    columns, ``grid`` the mismatch factors by parameter. Returns the paths."""
    plt = _plt()
    out = Path(out_dir)
    paths = []
    for n in sorted({k[1] for k in traces}):
        runs = [(c, r) for (c, m), r in traces.items() if m == n]
        fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
        first = runs[0][1]
        ax[0].plot(first["controller.x_des[2]"], first["controller.y_des[2]"], "k--", lw=2, label="desired")
        for c, r in runs:
            ax[0].plot(r["plant.x_tip[2]"], r["plant.y_tip[2]"], lw=1, label=c)
            e = np.hypot(r["plant.x_tip[2]"] - r["controller.x_des[2]"], r["plant.y_tip[2]"] - r["controller.y_des[2]"])
            ax[1].semilogy(r["time"], np.maximum(e, 1e-9), lw=1, label=c)
            ax[2].plot(r["time"], r["controller.tau[1]"], lw=1, label=f"{c} tau[1]")
        ax[0].set(xlabel="x (m)", ylabel="y (m)", title=f"end-effector path, 2x{n}", aspect="equal")
        ax[1].set(xlabel="t (s)", ylabel="tip error (m)", title="tip error")
        ax[2].set(xlabel="t (s)", ylabel="tau[1] (N m)", title="shoulder torque")
        for a in ax:
            a.grid(alpha=0.3)
        ax[0].legend(fontsize=7)
        fig.tight_layout()
        p = out / f"nominal_2x{n}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    names = list(grid)
    if names:
        for metric in ("rms_tip_error_m", "residual_vibration_m"):
            for n in sorted({r["segments"] for r in rows}):
                ctrls = list(dict.fromkeys(r["controller"] for r in rows if r["segments"] == n))
                fig, axes = plt.subplots(1, len(ctrls), figsize=(3.6 * len(ctrls), 3.3), squeeze=False)
                for ax, c in zip(axes[0], ctrls):
                    _map(ax, [r for r in rows if r["segments"] == n and r["controller"] == c], grid, names, metric)
                    ax.set_title(c, fontsize=9)
                fig.suptitle(f"{metric} on mismatched plants, 2x{n} (x: unstable or failed)", fontsize=10)
                fig.tight_layout()
                p = out / f"robustness_{metric}_2x{n}.png"
                fig.savefig(p, dpi=110)
                plt.close(fig)
                paths.append(p)
    return paths


def _factor(case, name):
    if case == "nominal":
        return 1.0
    for part in case.split(","):
        k, _, v = part.partition("=x")
        if k == name:
            return float(v)
    return 1.0


def _map(ax, rows, grid, names, metric):
    x = names[0]
    y = names[1] if len(names) > 1 else None
    xs = sorted(set(grid[x]) | {1.0})
    ys = sorted(set(grid[y]) | {1.0}) if y else [1.0]
    Z = np.full((len(ys), len(xs)), math.nan)
    bad = []
    # the grid's cases only: a parameter varied alone beside it (friction off) has no cell here
    rows = [r for r in rows if r["case"] == "nominal"
            or all(part.partition("=x")[0] in names for part in r["case"].split(","))]
    for r in rows:
        fx, fy = _factor(r["case"], x), (_factor(r["case"], y) if y else 1.0)
        i = int(np.argmin([abs(v - fy) for v in ys]))
        j = int(np.argmin([abs(v - fx) for v in xs]))
        if r["status"] == "ok" and metric in r:
            Z[i, j] = r[metric]
        else:
            bad.append((j, i))
    im = ax.imshow(np.log10(Z), origin="lower", aspect="auto", cmap="viridis")
    for j, i in bad:
        ax.text(j, i, "x", ha="center", va="center", color="red", fontsize=12)
    ax.set_xticks(range(len(xs)), [f"{v:.2g}" for v in xs], fontsize=7)
    ax.set_yticks(range(len(ys)), [f"{v:.2g}" for v in ys], fontsize=7)
    ax.set_xlabel(f"{x} factor", fontsize=8)
    if y:
        ax.set_ylabel(f"{y} factor", fontsize=8)
    ax.figure.colorbar(im, ax=ax, label="log10 m")
