"""``flexarm verify``: run the verification checks on the paper's defaults and report.

Checks run now (the plant; the controller, co-simulation and elastica studies
come with their issues):

* energy conservation of the plant FMU in free vibration (no damping, friction, input);
* the plant FMU's energy ledger with damping, friction, gravity and random
  piecewise-constant inputs (torques, moments, tip force);
* plant passivity under the random inputs and under a torque chirp;
* convergence order of the tip deflection, tip rotation and first frequency of
  the clamped link, for both discretizations, against Euler-Bernoulli.

Writes ``DIR/summary.json`` (contract format), ``DIR/report.html`` (self-contained)
and the figures as PNG files.
"""
from __future__ import annotations

import base64
import html
import io
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

from harness import checks as ck
from harness.build import build_plant
from harness.convergence import linear_study
from harness.plant_run import chirp_inputs, piecewise_random_inputs, run_plant


class _Progress:
    def __init__(self, enabled: bool, total: int):
        self.enabled, self.total, self.k, self.t0 = enabled, total, 0, time.perf_counter()

    def __call__(self, what: str):
        self.k += 1
        if self.enabled:
            print(f"[{self.k}/{self.total}] {what} ... ({time.perf_counter() - self.t0:.0f} s)",
                  file=sys.stderr, flush=True)


def run_verification(out_dir="verification", quick: bool = False, progress: bool = True) -> dict:
    """Run every check, write the report, return the summary dict (``{"passed", "checks"}``)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    step = _Progress(progress, 6)
    results, figures, all_checks = {}, {}, []
    T_free, T_forced = (0.3, 0.5) if quick else (1.0, 2.0)

    step("building FlexibleArm_2x4.fmu")
    fmu = build_plant(2, 4, "paper", out / "fmus")

    step(f"free vibration, {T_free:g} s, no damping or friction")
    start = {f"phi0[{i},{j}]": 0.04 * (-1) ** j for i in (1, 2) for j in range(1, 5)}
    start.update({"c[1]": 0.0, "c[2]": 0.0, "k_f[1]": 0.0, "k_f[2]": 0.0, "dtheta0[1]": 0.5,
                  "tolerance": 1e-10, "integrator": "DOP853"})
    results["free"] = run_plant(fmu, start, T_free, 1e-3)
    all_checks.append(ck.check_energy_conservation(results["free"], 1e-7,
                                                   name="plant FMU: energy conservation"))

    step(f"random inputs with damping, friction and gravity, {T_forced:g} s")
    sv = {"phi0[1,1]": 0.02, "tolerance": 1e-9, "gravity": 9.81}
    results["random"] = run_plant(fmu, sv, T_forced, 1e-3, piecewise_random_inputs(2, 4, seed=11))
    all_checks.append(ck.check_energy_balance(results["random"], 1e-6,
                                              name="plant FMU: energy balance (random inputs)"))
    all_checks.append(ck.check_passivity(results["random"], name="plant FMU: passivity (random inputs)"))

    step(f"torque chirp 0.5-40 Hz, {T_forced:g} s")
    results["chirp"] = run_plant(fmu, {"tolerance": 1e-9}, T_forced, 1e-3,
                                 chirp_inputs(2, duration=T_forced))
    all_checks.append(ck.check_energy_balance(results["chirp"], 1e-6,
                                              name="plant FMU: energy balance (chirp)"))
    all_checks.append(ck.check_passivity(results["chirp"], name="plant FMU: passivity (chirp)"))

    step("convergence of the clamped link against Euler-Bernoulli")
    Ns = (4, 8, 16, 32) if quick else (4, 8, 16, 32, 64, 128)
    studies = {d: linear_study(d, Ns) for d in ("paper", "second-order")}
    for d, min_order in (("paper", 0.9), ("second-order", 1.9)):
        s = studies[d]
        for q in ("deflection", "rotation", "frequency"):
            all_checks.append(ck.check_order(s["n_segments"], s[q], min_order,
                                             name=f"{d}: order of the tip {q}" if q != "frequency"
                                             else f"{d}: order of the first frequency"))

    step("writing the report")
    figures["energy"] = _energy_figure(results)
    figures["convergence"] = _convergence_figure(studies)
    for name, png in figures.items():
        (out / f"{name}.png").write_bytes(png)
    summary = {"passed": all(c.passed for c in all_checks), "checks": [c.to_dict() for c in all_checks]}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    (out / "report.html").write_text(_html(summary, figures, quick))
    if progress:
        n_fail = sum(not c.passed for c in all_checks)
        print(f"{len(all_checks) - n_fail}/{len(all_checks)} checks passed; report: {out / 'report.html'}",
              file=sys.stderr)
    return summary


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    return buf.getvalue()


def _energy_figure(results):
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
    png = _png(fig)
    plt.close(fig)
    return png


def _convergence_figure(studies):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for ax, q in zip(axes, ("deflection", "rotation", "frequency")):
        for d, s in studies.items():
            e = np.maximum(s[q], 1e-16)
            ax.loglog(s["n_segments"], e, "o-", label=d)
        N = studies["paper"]["n_segments"].astype(float)
        ax.loglog(N, 0.5 / N, "k:", lw=0.8, label="1/N")
        ax.loglog(N, 0.5 / N ** 2, "k--", lw=0.8, label="1/N^2")
        ax.set(title=f"tip {q}" if q != "frequency" else "first frequency", xlabel="n_segments",
               ylabel="relative error")
        ax.legend(fontsize=8)
    fig.tight_layout()
    png = _png(fig)
    plt.close(fig)
    return png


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
    return f"""<!DOCTYPE html><html><head><meta charset="utf-8"><title>flexarm verification</title>
<style>body{{font-family:sans-serif;margin:2em}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:4px 8px;text-align:left}}</style></head><body>
<h1>flexarm verification: {verdict}</h1>
<p>Paper's Section 4 data, 2 links x 4 segments through the plant FMU{' (quick mode)' if quick else ''};
Python {platform.python_version()}, numpy {np.__version__}, {time.strftime('%Y-%m-%d %H:%M:%S')}.</p>
<table><tr><th>check</th><th>verdict</th><th>value</th><th>limit</th><th>unit</th><th>detail</th></tr>
{''.join(rows)}</table>{imgs}</body></html>"""
