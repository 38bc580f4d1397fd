"""The tables of docs/controllers.md from the folders of ``flexarm compare`` runs.

    python benchmarks/compare_tables.py DIR [DIR ...]

For each folder (one scenario): the tuned gains, then per size the nominal plant's metrics of every
law, and the robustness summary over the mismatched plants (how many cases ran stably, the range of
RMS tip error and residual vibration over those, and the cases where the law went unstable or
failed). Markdown on stdout.
"""
from __future__ import annotations

import csv
import json
import math
import sys
from pathlib import Path


def _f(v, digits=3):
    if v in ("", None):
        return "-"
    x = float(v)
    if not math.isfinite(x):
        return "-"
    return f"{x:.{digits}g}"


def _gains(g: dict) -> str:
    out = []
    for k, v in g.items():
        out.append(f"{k} " + ("[" + ", ".join(_f(x) for x in v) + "]" if isinstance(v, list) else _f(v)))
    return ", ".join(out)


def tables(folder: Path) -> str:
    path = folder / "comparison.csv"
    if not path.is_file():  # a study cut short: the cases that finished
        path = folder / "comparison.partial.csv"
    rows = list(csv.DictReader(open(path)))
    order = ["energy", "energy-joints", "pd", "pd-zvd", "computed-torque", "composite"]
    rank = lambda c: order.index(c) if c in order else len(order)  # noqa: E731
    rows.sort(key=lambda r: (int(r["segments"]), rank(r["controller"])))
    gains = json.loads((folder / "gains.json").read_text())
    scenario = rows[0]["scenario"] if rows else folder.name
    lines = [f"### {scenario}" + (" (cut short: the cases that finished)" if path.name.endswith("partial.csv") else ""),
             ""]
    tuning = {}
    if (folder / "tuning.csv").is_file():
        for r in csv.DictReader(open(folder / "tuning.csv")):
            key = f"{r['controller']}/{r['segments']}"
            tuning.setdefault(key, []).append(r["status"])
    lines += ["| law / bars | tuned gains | stable tuning runs |", "|---|---|---|"]
    for key, g in sorted(gains["gains"].items(), key=lambda kv: (int(kv[0].split("/")[1]), rank(kv[0].split("/")[0]))):
        st = tuning.get(key, [])
        note = " (none stable: defaults)" if key in gains.get("no_stable_candidate", []) else ""
        count = f"{sum(s == 'ok' for s in st)} of {len(st)}" if st else "-"
        lines.append(f"| {key} | {_gains(g)}{note} | {count} |")
    sizes = sorted({int(r["segments"]) for r in rows})
    for n in sizes:
        lines += ["", f"2x{n}, nominal plant:", "",
                  "| law | status | RMS tip error (m) | peak tip error (m) | residual vibration (m) | settling (s) | "
                  "peak torque (N m) | effort (N^2 m^2 s) | positive work (J) | passive |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            if int(r["segments"]) == n and r["case"] == "nominal" and r["status"] != "ok":
                # the metrics of a run that did not finish describe its start only: not shown
                lines.append(f"| {r['controller']} | {r['status']}: {r['message'][:90]} |" + " |" * 8)
            elif int(r["segments"]) == n and r["case"] == "nominal":
                passive = {"true": "yes", "false": "no", "": "n/a"}[r["passive"]]
                lines.append(f"| {r['controller']} | {r['status']} | {_f(r['rms_tip_error_m'])} | "
                             f"{_f(r['max_tip_error_m'])} | {_f(r['residual_vibration_m'])} | {_f(r['settling_time_s'])} | "
                             f"{_f(r['peak_torque_Nm'])} | {_f(r['control_effort_N2m2s'])} | "
                             f"{_f(r['actuator_work_J'])} | {passive} |")
        laws = list(dict.fromkeys(r["controller"] for r in rows))
        if not any(int(r["segments"]) == n and r["case"] != "nominal" for r in rows):
            lines += ["", f"2x{n}, mismatched plants: no case finished."]
            continue
        lines += ["", f"2x{n}, mismatched plants (payload x EI grid and friction off):", "",
                  "| law | stable | RMS tip error (m) | residual vibration (m) | unstable or failed at |",
                  "|---|---|---|---|---|"]
        for c in laws:
            mine = [r for r in rows if int(r["segments"]) == n and r["controller"] == c and r["case"] != "nominal"]
            if not mine:
                continue
            ok = [r for r in mine if r["status"] == "ok"]
            bad = [r["case"] for r in mine if r["status"] != "ok"]
            rng = lambda k: (f"{_f(min(float(r[k]) for r in ok))} .. {_f(max(float(r[k]) for r in ok))}"  # noqa: E731
                             if ok else "-")
            where = "none" if not bad else ("all" if len(bad) == len(mine) else "; ".join(bad))
            lines.append(f"| {c} | {len(ok)} of {len(mine)} | {rng('rms_tip_error_m')} | "
                         f"{rng('residual_vibration_m')} | {where} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    folders = [Path(a) for a in (argv if argv is not None else sys.argv[1:])]
    if not folders:
        print(__doc__, file=sys.stderr)
        return 2
    for f in folders:
        print(tables(f))
    return 0


if __name__ == "__main__":
    sys.exit(main())
