"""Convergence as the bars per link grow: the bar chain's statics, buckling load and frequencies
against exact references, with the observed order each discretization must reach (section 5 of
``flexarm verify``; the stored references checked too), and the closed loop's quantities against
their Richardson limit (section 9, full runs)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from harness.plotting import THREE_PANELS, counts_axis, figure_png
from harness.report import CLOSED_LOOP_QUANTITIES
from harness.verification import checks as ck

#: The closed loop as the segments grow (the straight scenario, interface scheme at 1e-3 s).
CLOSED_LOOP_SEGMENTS = (4, 8, 16, 32, 64)

def convergence_to_references(Ns, checks):
    from harness.verification.convergence import buckling_study, elastica_study, frequency_study
    from harness.verification.elastica import PUBLISHED, reference_tables

    table, figs = {}, {}
    studies = {}
    for disc, min_order in (("paper", 0.9), ("second-order", 1.9)):
        el = elastica_study(disc, Ns)
        bk = buckling_study(disc, Ns)
        fr = frequency_study(disc, tuple(N for N in Ns if N >= 4))
        ft = frequency_study(disc, tuple(N for N in Ns if N >= 4), tip_mass=0.1, tip_inertia=0.005)
        studies[disc] = (el, bk, fr, ft)
        for q in ("deflection", "rotation", "shortening"):
            orders = [float(ck.observed_orders(el["n_segments"], e)[-1]) for e in el[q]]
            worst = int(np.argmin(orders))
            checks.append(ck.Check(f"{disc}: elastica tip {q}, order (P L^2/EI = 0.5..10)",
                                   bool(min(orders) >= min_order), min(orders), min_order, "order (error ~ N^-p)",
                                   "finest-pair orders " + ", ".join(f"{o:.3f}" for o in orders)
                                   + f" for P L^2/EI = {', '.join(f'{a:g}' for a in el['alphas'])}; "
                                   f"worst at {el['alphas'][worst]:g}; error at N = {Ns[-1]}: "
                                   f"{el[q][worst, -1]:.3g}", ">=", "independent"))
            table[f"{disc} elastica {q}"] = {"orders": orders, "errors_finest": el[q][:, -1].tolist()}
        checks.append(ck.check_order(bk["n_segments"], bk["error"], min_order,
                                     name=f"{disc}: buckling load against Euler's, order", last=1))
        table[f"{disc} buckling"] = {"load_N": bk["load"].tolist(), "euler_N": bk["exact"]}
        for label, st in (("bare link", fr), ("tip mass 0.1 kg + inertia 0.005 kg m^2", ft)):
            orders = [float(ck.observed_orders(st["n_segments"], e)[-1]) for e in st["error"]]
            checks.append(ck.Check(f"{disc}: first three frequencies, {label}, order",
                                   bool(min(orders) >= min_order), min(orders), min_order, "order (error ~ N^-p)",
                                   "finest-pair orders " + ", ".join(f"{o:.3f}" for o in orders)
                                   + "; exact " + ", ".join(f"{w:.4g}" for w in st["exact"]) + " rad/s", ">=",
                                   "independent"))
            table[f"{disc} frequencies {label}"] = {"orders": orders, "exact_rad_s": st["exact"].tolist()}
    # The stored references against a fresh computation, the BVP and print.
    stored = json.loads((Path(__file__).parents[2] / "reference_data" / "elastica_references.json").read_text())
    fresh = reference_tables()
    diff = max(abs(a[k] - b[k]) for a, b in zip(stored["cantilever_tip_load"]["rows"], fresh["cantilever_tip_load"]["rows"])
               for k in ("deflection", "shortening", "rotation"))
    bvp = max(r["bvp_max_difference"] for r in fresh["cantilever_tip_load"]["rows"])
    pub = max(abs(r[k] - r["published"][k]) for r in fresh["cantilever_tip_load"]["rows"] if "published" in r
              for k in ("deflection", "shortening"))
    worst = max(diff, bvp, pub - 5e-6 if pub > 5e-6 else 0.0)
    # no model is involved: this checks the stored reference data (and the two ways of computing
    # the elastica), so it cannot catch a model error; the model is checked against them above
    checks.append(ck.Check("reference data (no model): stored elastica = computed, elliptic = BVP, = Mattiasson "
                           "(5 digits)", bool(diff < 1e-12 and bvp < 1e-9 and pub <= 5e-6), worst, 1e-9,
                           "relative to L", f"stored vs computed {diff:.2g}; elliptic vs BVP {bvp:.2g}; vs published "
                           f"{pub:.2g} (P L^2/EI = {', '.join(f'{a:g}' for a in PUBLISHED)})", "<=", "data"))
    figs["convergence_elastica"] = elastica_figure(studies)
    figs["convergence_dynamics"] = dynamics_figure(studies)
    return {"table": table, "figures": figs}


def closed_loop_convergence(futures, S, checks):
    """The straight scenario with N bars per link, both discretizations: each quantity's observed
    order and its distance from the limit extrapolated from the second-order chain (Richardson,
    N = 16, 32, 64); the paper's discretization is reported against that limit."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    Ns = S["cl_Ns"]
    runs = {(disc, N): futures[("closed-loop", disc, N)].result() for disc in ("second-order", "paper") for N in Ns}
    failed = [f"{d} N = {N}: {r['status']}" for (d, N), r in runs.items() if r["status"] != "ok"]
    checks.append(ck.Check("closed loop as the segments grow: every run completes (straight, interface-gauss-seidel, 1e-3 s)",
                           not failed, float(len(failed)), 0.0, "runs failed", "; ".join(failed) or
                           f"{len(runs)} runs; wall " + ", ".join(f"{runs[('second-order', N)]['wall_s']:.1f}"
                                                                  for N in Ns) + " s (second-order)", "<=",
                           "consistency"))
    table = {"n_segments": list(Ns), "quantities": {}}
    fig, axes = plt.subplots(1, len(CLOSED_LOOP_QUANTITIES), figsize=(4.2 * len(CLOSED_LOOP_QUANTITIES), 3.4))
    for ax, (key, (label, unit)) in zip(axes, CLOSED_LOOP_QUANTITIES.items()):
        entry = {}
        for disc in ("second-order", "paper"):
            values = [runs[(disc, N)][key] for N in Ns]
            r = ck.richardson(Ns, values)
            entry[disc] = {"values": values, "orders": r["orders"].tolist(), "limit": r["limit"]}
        limit = entry["second-order"]["limit"]
        order = float(entry["second-order"]["orders"][-1])
        paper = entry["paper"]["values"]
        # The check is on the second-order chain; the paper's discretization is reported against
        # its limit (its values need not be in their asymptotic range yet).
        checks.append(ck.Check(
            f"closed loop, second-order: {label}, observed order (N = {Ns[-3]}, {Ns[-2]}, {Ns[-1]})",
            bool(order >= 1.5), order, 1.5, "order (error ~ N^-p)",
            "orders " + ", ".join(f"{o:.2f}" for o in entry["second-order"]["orders"]) + "; values "
            + ", ".join(f"{v:.6g}" for v in entry["second-order"]["values"]) + f" {unit}; limit {limit:.6g} {unit}; "
            f"paper's discretization at N = {Ns[0]}: {paper[0] / limit - 1:+.2%} from the limit, at N = {Ns[-1]}: "
            f"{paper[-1] / limit - 1:+.2%}", ">=", "consistency"))
        for disc, style in (("second-order", "o-"), ("paper", "s--")):
            err = np.abs(np.asarray(entry[disc]["values"]) - limit) / abs(limit)
            ax.loglog(Ns, np.maximum(err, 1e-16), style, label=disc)
            entry[disc]["relative_error_to_limit"] = err.tolist()
        ax.set_xlabel("bars per link N")
        counts_axis(ax, Ns)
        ax.set_title(label, fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        table["quantities"][key] = entry
    axes[0].set_ylabel("|value - limit| / |limit|")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    table["figure"] = figure_png(fig)
    return table


def elastica_figure(studies):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 3, figsize=(THREE_PANELS, 4))
    ylabels = {"deflection": "|error| / L", "rotation": "|error| (rad)", "shortening": "|error| / L"}
    for ax, q in zip(axes, ("deflection", "rotation", "shortening")):
        for disc, style in (("paper", "-"), ("second-order", "--")):
            el = studies[disc][0]
            for a_i, alpha in enumerate(el["alphas"]):
                ax.loglog(el["n_segments"], np.maximum(el[q][a_i], 1e-16), style, marker="o", ms=3,
                          label=f"{disc}, {alpha:g}")
        ax.set(title=f"elastica: tip {q} error", xlabel="bars per link N", ylabel=ylabels[q])
        counts_axis(ax, studies["paper"][0]["n_segments"])
        ax.legend(fontsize=6, ncol=2, title="P L^2/EI", title_fontsize=6)
    fig.tight_layout()
    return figure_png(fig)


def dynamics_figure(studies):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 3, figsize=(THREE_PANELS, 4))
    for disc, style in (("paper", "-"), ("second-order", "--")):
        _, bk, fr, ft = studies[disc]
        axes[0].loglog(bk["n_segments"], bk["error"], style, marker="o", label=disc)
        for k in range(3):
            axes[1].loglog(fr["n_segments"], fr["error"][k], style, marker="o", ms=3, label=f"{disc}, mode {k + 1}")
            axes[2].loglog(ft["n_segments"], ft["error"][k], style, marker="o", ms=3, label=f"{disc}, mode {k + 1}")
    axes[0].set(title="buckling load vs Euler", xlabel="bars per link N", ylabel="relative error")
    axes[1].set(title="frequencies, bare link", xlabel="bars per link N", ylabel="relative error")
    axes[2].set(title="frequencies, tip mass + inertia", xlabel="bars per link N", ylabel="relative error")
    for ax, st in zip(axes, (bk, fr, ft)):
        counts_axis(ax, st["n_segments"])
        ax.legend(fontsize=6)
    fig.tight_layout()
    return figure_png(fig)
