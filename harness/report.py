"""The verification report: figures as PNG, the HTML page and the JSON summary of ``flexarm verify``.

Kept apart from the checks (:mod:`harness.verify`), which only produce verdicts, studies and
matplotlib figures; this module turns them into what a reader sees.
"""
from __future__ import annotations

import base64
import html
import io
import json
import math
import platform
import time

import numpy as np

from harness.verification import checks as ck

#: The quantities of the closed-loop convergence study with a continuum limit, and their units.
CLOSED_LOOP_QUANTITIES = {"tip_deflection_m": ("elastic tip deflection of link 1", "m"),
                          "root_moment_Nm": ("root bending moment of link 1", "N m"),
                          "tip_error_m": ("tip tracking error of link 2", "m")}


def _schemes_html(study) -> str:
    """Per scheme the largest passive step, the error and the wall time per step."""
    head = ("<tr><th>scheme</th><th>largest passive step (s)</th><th>scenario</th><th>step (s)</th><th>result</th>"
            "<th>max |phi_11| error</th><th>max tip distance (m)</th><th>coupling energy / crossed</th>"
            "<th>min observer (J)</th><th>wall (s)</th><th>x faster than real time</th></tr>")
    out = []
    for r in study["rows"]:
        info = study["largest_passive_step"].get(r["scheme"], {})
        lp = f"{info.get('largest_passive_step_s', float('nan')):g}"
        if "largest_accurate_step_s" in info:
            lp += f" (accurate to {info['largest_accurate_step_s']:g})"
        speed = r["simulated_s"] / r["wall_s"] if r["wall_s"] > 0 else float("nan")
        out.append(f"<tr><td>{r['scheme']}</td><td>{lp}</td><td>{r['scenario']}</td><td>{r['step_s']:g}</td>"
                   f"<td>{html.escape(r['status'][:40])}</td><td>{r['phi11_error']:+.2e}</td>"
                   f"<td>{r['tip_distance_m']:.2e}</td><td>{r['coupling_energy_over_crossed']:.2e}</td>"
                   f"<td>{r['min_passivity_observer_J']:.3g}</td><td>{r['wall_s']:.2f}</td><td>{speed:.2f}</td></tr>")
    return f"<h2>coupling schemes against the monolithic reference</h2><table>{head}{''.join(out)}</table>"


def _closed_loop_html(study) -> str:
    """Per quantity and discretization: the values at each N, their distance from the limit, the orders."""
    Ns = study["n_segments"]
    head = "<tr><th>quantity</th><th>discretization</th>" + "".join(f"<th>N = {N}</th>" for N in Ns) + \
           "<th>limit</th><th>observed orders</th></tr>"
    out = []
    for key, entry in study["quantities"].items():
        label, unit = CLOSED_LOOP_QUANTITIES[key]
        for disc, e in entry.items():
            cells = "".join(f"<td>{v:.6g} ({r:+.1e})</td>" for v, r in zip(e["values"], e["relative_error_to_limit"]))
            out.append(f"<tr><td>{html.escape(label)} ({unit})</td><td>{disc}</td>{cells}"
                       f"<td>{e['limit']:.6g}</td><td>{', '.join(f'{o:.2f}' for o in e['orders'])}</td></tr>")
    return ("<h2>the closed loop as the segments grow</h2><p>Straight scenario, interface-gauss-seidel at "
            "1e-3 s, plant tolerance 1e-8; the Rayleigh damping of each spring scaled as one Kelvin-Voigt "
            "beam's (the paper's c times N/4). Each value with its relative distance from the limit "
            "extrapolated from the second-order chain.</p>"
            f"<table>{head}{''.join(out)}</table>")


def _png(fig) -> bytes:
    import matplotlib.pyplot as plt
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def _plant_energy_figure(results):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
    r = results["free"]
    E = ck.stored_energy(r)
    axes[0].plot(r["time"], (E - E[0]) / E[0])
    axes[0].set(title="free vibration: relative energy drift", xlabel="t [s]", ylabel="(E - E0)/E0")
    for key in ("random", "chirp"):
        axes[1].plot(results[key]["time"], ck.ledger_residual(results[key]), label=key)
    axes[1].set(title="ledger residual E - E0 - (W_in - W_damp - W_fric)", xlabel="t [s]", ylabel="J")
    axes[1].legend()
    fig.tight_layout()
    return _png(fig)


def _elastica_figure(studies):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for ax, q in zip(axes, ("deflection", "rotation", "shortening")):
        for disc, style in (("paper", "-"), ("second-order", "--")):
            el = studies[disc][0]
            for a_i, alpha in enumerate(el["alphas"]):
                ax.loglog(el["n_segments"], np.maximum(el[q][a_i], 1e-16), style, marker="o", ms=3,
                          label=f"{disc}, {alpha:g}")
        ax.set(title=f"elastica: tip {q} error", xlabel="n_segments", ylabel="abs. error (/L or rad)")
        ax.legend(fontsize=6, ncol=2, title="P L^2/EI", title_fontsize=6)
    fig.tight_layout()
    return _png(fig)


def _dynamics_figure(studies):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for disc, style in (("paper", "-"), ("second-order", "--")):
        _, bk, fr, ft = studies[disc]
        axes[0].loglog(bk["n_segments"], bk["error"], style, marker="o", label=disc)
        for k in range(3):
            axes[1].loglog(fr["n_segments"], fr["error"][k], style, marker="o", ms=3, label=f"{disc}, mode {k + 1}")
            axes[2].loglog(ft["n_segments"], ft["error"][k], style, marker="o", ms=3, label=f"{disc}, mode {k + 1}")
    axes[0].set(title="buckling load vs Euler", xlabel="n_segments", ylabel="relative error")
    axes[1].set(title="frequencies, bare link", xlabel="n_segments", ylabel="relative error")
    axes[2].set(title="frequencies, tip mass + inertia", xlabel="n_segments", ylabel="relative error")
    for ax in axes:
        ax.legend(fontsize=6)
    fig.tight_layout()
    return _png(fig)


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    return x


def _html(summary, figures, quick):
    rows = []
    for c in summary["checks"]:
        color = "#1a7f37" if c["passed"] else "#cf222e"
        rows.append(f"<tr><td>{html.escape(c['name'])}</td><td style='color:{color};font-weight:bold'>"
                    f"{'PASS' if c['passed'] else 'FAIL'}</td><td>{c['value']:.4g}</td>"
                    f"<td>{c['limit']:.4g}</td><td>{html.escape(c['unit'])}</td>"
                    f"<td>{html.escape(c['detail'])}</td></tr>")
    imgs = "".join(f"<h2>{html.escape(k)}</h2><img src='data:image/png;base64,"
                   f"{base64.b64encode(v).decode()}'/>" for k, v in figures.items())
    verdict = "all checks passed" if summary["passed"] else "SOME CHECKS FAILED"
    studies = html.escape(json.dumps(summary.get("studies", {}), indent=1))
    schemes = _schemes_html(summary["studies"]["schemes"]) if "schemes" in summary.get("studies", {}) else ""
    if "closed_loop_convergence" in summary.get("studies", {}):
        schemes += _closed_loop_html(summary["studies"]["closed_loop_convergence"])
    return f"""<!DOCTYPE html><html><head><meta charset="utf-8"><title>flexarm verification</title>
<style>body{{font-family:sans-serif;margin:2em}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:4px 8px;text-align:left}}pre{{background:#f6f8fa;padding:1em}}</style></head><body>
<h1>flexarm verification: {verdict}</h1>
<p>Paper's Section 4 data, 2 links x 4 segments through the FMUs{' (quick mode: short runs, small segment counts)' if quick else ''};
Python {platform.python_version()}, numpy {np.__version__}, {time.strftime('%Y-%m-%d %H:%M:%S')}.</p>
<table><tr><th>check</th><th>verdict</th><th>value</th><th>limit</th><th>unit</th><th>detail</th></tr>
{''.join(rows)}</table>{schemes}{imgs}<h2>study tables</h2><pre>{studies}</pre></body></html>"""
