"""The verification report: figures as PNG, the HTML page and the JSON summary of ``flexarm verify``.

Kept apart from the checks (:mod:`harness.verify` and its sections, :mod:`harness.verify_sections`),
which only produce verdicts, studies and matplotlib figures; this module turns them into what a
reader sees: one row per check with its criterion spelled out (value, relation, limit, a unit in
words), each figure with a title and a caption saying what a good result looks like, and every
study as a table.
"""
from __future__ import annotations

import base64
import html
import math
import platform
import re
import time

import numpy as np


#: The quantities of the closed-loop convergence study with a continuum limit, and their units.
CLOSED_LOOP_QUANTITIES = {"tip_deflection_m": ("elastic tip deflection of link 1", "m"),
                          "root_moment_Nm": ("root bending moment of link 1", "N m"),
                          "tip_error_m": ("tip tracking error of link 2", "m")}

#: Every figure of the report: key (the PNG's file name without ``.png``) -> (title, caption).
#: The caption says what the figure shows and what a good result looks like.
FIGURES = {
    "plant_energy": (
        "Plant FMU: energy in free vibration and under inputs",
        "Left: relative drift of the stored energy of the undamped, unforced 2x4 plant; right: the residual "
        "of its energy ledger E - E0 - (W_in - W_damp - W_fric) under random and chirp inputs. Good: both "
        "flat near zero (drift below 1e-7, residual below 1e-6 of the energy that moved)."),
    "convergence_elastica": (
        "Convergence to the exact elastica",
        "Error of the cantilever's tip deflection, rotation and shortening against the exact elastica under "
        "five tip loads, as the bars per link grow (solid: the paper's discretization, dashed: second-order). "
        "Good: straight lines of slope -1 (paper) and -2 (second-order) on these log axes."),
    "convergence_dynamics": (
        "Convergence of the buckling load and the natural frequencies",
        "Relative error of the buckling load against Euler's and of the first three natural frequencies "
        "(bare link; with a tip mass and inertia) against the Euler-Bernoulli beam, as the bars per link grow. "
        "Good: slope -1 for the paper's discretization (solid), -2 for the second-order one (dashed)."),
    "positive_real": (
        "Linearized plant: collocated frequency response",
        "Left: two diagonal entries of the collocated transfer matrix of the plant linearized from the FMU's "
        "right-hand side; right: the smallest eigenvalue of G + G^H, scaled by the largest |G|. "
        "Good: the eigenvalue never below zero at any frequency (a passive plant)."),
    "fmu_spectrum": (
        "Plant FMU 1x8: spectrum of a free vibration",
        "Spectrum of the tip's free vibration of one held link started from the bar chain's first mode shape; "
        "the dotted lines are the chain's first three natural frequencies. "
        "Good: a single peak, on the first dotted line."),
    "dissipation": (
        "Plant FMU: dissipation against closed forms",
        "Left: damping ratio of each mode of a 1x4 link, FMU (markers) against the closed form of Rayleigh "
        "damping (line); middle: friction torque at constant joint speed against the Stribeck curve; right: "
        "the presliding loop under a small sine torque against the scalar friction ODE. "
        "Good: every marker and the dashed curve on the grey closed form."),
    "independent_engine": (
        "The same chain in another engine (MuJoCo)",
        "Left: the first spring angle of the 2x4 plant FMU and of MuJoCo's multibody model of the same chain "
        "under the same joint torques, spring moments and tip force; right: their difference. "
        "Good: the two curves on top of each other, the difference below 1e-4 of the amplitude."),
    "scenarios": (
        "The paper's scenarios: energy created by the coupling",
        "The energy the Gauss-Seidel exchange created (W_in - W_ctrl) and the passivity observer of the "
        "co-simulated system over the straight and loop scenarios at the default step. "
        "Good: the created energy small against the energy that crossed, the observer never below zero."),
    "coupling_energy": (
        "Coupling energy against the communication step",
        "Left: the energy created by the coupling over the first part of the straight scenario, one curve "
        "per step h; right: its final magnitude against h on log axes. "
        "Good: the energy shrinks with the step, at least at first order (slope about 1 on the right)."),
    "closed_loop_convergence": (
        "The closed loop as the bars per link grow",
        "Relative distance of three quantities of the straight scenario (interface scheme, 1e-3 s) from their "
        "limit extrapolated from the second-order chain, against the bars per link. "
        "Good: the second-order chain falling at slope -2, the paper's at slope -1 or better."),
    "passivity_observer": (
        "Passivity observer against the communication step",
        "The Hannaford-Ryu passivity observer of the co-simulated system holding a pose, one curve per "
        "communication step, Gauss-Seidel (left) and Jacobi (right). "
        "Good: at and below the largest passive step the curve stays at or above zero; above it, it goes negative."),
}

#: A check's relation between its value and its limit, as printed.
RELATIONS = {"<=": "&le;", ">=": "&ge;", "within": "within &plusmn;", "n/a": "n/a"}
#: What a check's ``kind`` means to a reader.
KINDS = {"independent": "independent reference", "consistency": "consistency"}


# ----------------------------------------------------------------------------- numbers and words
def _num(x, digits: int = 4) -> str:
    """A number as a person reads it: ``digits`` significant digits, exponent only when needed."""
    if x is None:
        return "n/a"
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    x = float(x)
    if not math.isfinite(x):
        return "n/a" if math.isnan(x) else ("+inf" if x > 0 else "-inf")
    if x == 0:
        return "0"
    if 1e-3 <= abs(x) < 1e5:
        return f"{x:.{digits}g}"
    mant, exp = f"{x:.{digits - 1}e}".split("e")
    mant = mant.rstrip("0").rstrip(".")
    return f"{mant}e{int(exp)}"


def unit_text(check: dict) -> str:
    """The unit of a check in words: a dimensionless value says what it is (an order, a ratio),
    a count what it counts, never the bare "1"."""
    unit = (check.get("unit") or "").strip()
    name = check.get("name", "").lower()
    if unit in ("1", "-", ""):
        if check.get("relation") == "n/a" or not _finite(check.get("value")):
            return "none (nothing measured)"
        if re.search(r"(?<![-\w])order\b", name):
            return "convergence order"
        return "relative"
    if unit == "runs":
        return "runs that did not complete"
    return unit


def _finite(x) -> bool:
    try:
        return x is not None and math.isfinite(float(x))
    except (TypeError, ValueError):
        return False


def relation_of(check: dict) -> tuple[str, bool]:
    """``(relation, stated)``: the check's own ``relation`` (``"<="``, ``">="``, ``"within"``,
    ``"n/a"``), or, for a record without one, the relation its value, limit and verdict imply
    (``stated`` False): no finite value is "n/a"; a passed check is ``value <= limit`` or
    ``value >= limit`` as the numbers stand (on a tie ``>=`` for a run that completes, the time it
    reached, else ``<=``); a failed one ``>=`` for a negative limit or an order (those are lower
    bounds), else ``<=``."""
    rel = check.get("relation")
    if rel:
        return str(rel), True
    value, limit = check.get("value"), check.get("limit")
    if not (_finite(value) and _finite(limit)):
        return "n/a", False
    value, limit = float(value), float(limit)
    if check.get("passed"):
        if value == limit:  # a run that reached its stop time: the time recorded is a lower bound
            return (">=" if "complete" in check.get("name", "").lower() else "<="), False
        return ("<=" if value < limit else ">="), False
    lower = limit < 0 or "order" in check.get("name", "").lower()
    return (">=" if lower else "<="), False


def verdict_of(check: dict) -> str:
    """PASS, FAIL, or N/A (a check with nothing to measure, relation "n/a", that did not pass)."""
    if check.get("passed"):
        return "PASS"
    return "N/A" if check.get("relation") == "n/a" else "FAIL"


def _label(key) -> str:
    """A study's key as a column or row heading: words, the unit in parentheses."""
    key = str(key)
    for suffix, unit in (("_rad_s", "rad/s"), ("_Nm", "N m"), ("_deg", "deg"), ("_J", "J"), ("_m", "m"),
                         ("_s", "s"), ("_N", "N"), ("_Hz", "Hz"), ("_rad", "rad")):
        if key.endswith(suffix) and len(key) > len(suffix):
            return f"{key[: -len(suffix)].replace('_', ' ')} ({unit})"
    return key.replace("_", " ")


# ----------------------------------------------------------------------------- the checks
def _checks_html(checks) -> str:
    kinds = any(c.get("kind") for c in checks)
    head = ("<tr><th>check</th>" + ("<th>kind</th>" if kinds else "") + "<th>verdict</th><th>value</th>"
            "<th>relation</th><th>limit</th><th>unit</th><th>detail</th></tr>")
    rows, inferred = [], False
    for c in checks:
        rel, stated = relation_of(c)
        inferred |= not stated
        verdict = verdict_of(c)
        color = {"PASS": "#1a7f37", "FAIL": "#cf222e", "N/A": "#9a6700"}[verdict]
        rel_cell = RELATIONS.get(rel, html.escape(rel)) + ("" if stated else "<sup>*</sup>")
        kind = html.escape(KINDS.get(c.get("kind"), c.get("kind") or "")) if kinds else None
        rows.append(f"<tr class='check' data-relation='{html.escape(rel)}'><td class='text'>{html.escape(c['name'])}</td>"
                    + (f"<td>{kind}</td>" if kinds else "")
                    + f"<td class='verdict' style='color:{color}'>{verdict}</td>"
                    f"<td class='num'>{_num(c.get('value'))}</td><td class='rel'>{rel_cell}</td>"
                    f"<td class='num'>{_num(c.get('limit'))}</td><td>{html.escape(unit_text(c))}</td>"
                    f"<td class='text'>{html.escape(str(c.get('detail', '')))}</td></tr>")
    note = ("<p class='note'><sup>*</sup> relation inferred from the value, the limit and the verdict: the check "
            "record does not state it.</p>" if inferred else "")
    return f"<table class='checks'>{head}{''.join(rows)}</table>{note}"


def _counts(checks) -> str:
    v = [verdict_of(c) for c in checks]
    parts = [f"{v.count('PASS')} passed", f"{v.count('FAIL')} failed"]
    if v.count("N/A"):
        parts.append(f"{v.count('N/A')} not applicable")
    return ", ".join(parts) + f" of {len(v)} checks"


# ----------------------------------------------------------------------------- the studies
def _schemes_html(study) -> str:
    """Per scheme the largest passive step, the error, the observer and the speed."""
    head = ("<tr><th>scheme</th><th>largest passive step (s)</th><th>scenario</th><th>step (s)</th><th>result</th>"
            "<th>max |phi_11| error (relative)</th><th>max tip distance (m)</th>"
            "<th>coupling energy / energy crossed</th><th>min passivity observer (J)</th>"
            "<th>min observer / dissipated</th><th>simulated (s)</th><th>wall, stepping (s)</th>"
            "<th>wall, with start-up (s)</th><th>simulated s per stepping wall s</th></tr>")
    out = []
    for r in study["rows"]:
        info = study["largest_passive_step"].get(r["scheme"], {})
        lp = _num(info.get("largest_passive_step_s"))
        if "largest_accurate_step_s" in info:
            lp += f" (accurate to {_num(info['largest_accurate_step_s'])})"
        stepping = r.get("stepping_wall_s")
        speed = r["simulated_s"] / stepping if _finite(stepping) and stepping > 0 else None
        if "min_observer_over_dissipated" in r:
            observer_J, ratio = r["min_passivity_observer_J"], r["min_observer_over_dissipated"]
        else:  # a summary written before the two were told apart held the ratio under the J key
            observer_J, ratio = None, r.get("min_passivity_observer_J")
        out.append(f"<tr><td>{r['scheme']}</td><td>{lp}</td><td>{r['scenario']}</td><td>{_num(r['step_s'])}</td>"
                   f"<td class='text'>{html.escape(r['status'])}</td><td>{r['phi11_error']:+.2e}</td>"
                   f"<td>{_num(r['tip_distance_m'], 3)}</td><td>{_num(r['coupling_energy_over_crossed'], 3)}</td>"
                   f"<td>{_num(observer_J, 3)}</td><td>{_num(ratio, 6)}</td><td>{_num(r['simulated_s'])}</td>"
                   f"<td>{_num(stepping, 3)}</td><td>{_num(r['wall_s'], 3)}</td><td>{_num(speed, 3)}</td></tr>")
    return ("<h2>Coupling schemes against the monolithic reference</h2><p>The straight scenario at every step, "
            "the loop at 1e-3 s. A run the energy monitor stopped shows why in the result column and is "
            "measured up to where it stopped. The passivity observer is in joules (it starts at 0 J, so its "
            "minimum is at most 0 J); beside it, its minimum relative to the energy dissipated so far (1 for a "
            "coupling that creates no energy, below 0 once it created more than the system dissipated). "
            "The stepping wall time is the time spent in the co-simulation steps (doStep, exchange, "
            "recording); with start-up it also counts loading and initializing the FMUs. Wall times are "
            "of a machine shared with other work: compare them within this table.</p>"
            f"<table>{head}{''.join(out)}</table>")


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
    return ("<h2>The closed loop as the segments grow</h2><p>Straight scenario, interface-gauss-seidel at "
            "1e-3 s, plant tolerance 1e-8; the Rayleigh damping of each spring scaled as one Kelvin-Voigt "
            "beam's (the paper's c times N/4). Each value with its relative distance from the limit "
            "extrapolated from the second-order chain.</p>"
            f"<table>{head}{''.join(out)}</table>")


#: Studies with a table of their own above; the others are drawn by :func:`table_html`.
OWN_TABLES = ("schemes", "closed_loop_convergence")
#: Headings of the studies drawn by :func:`table_html`.
STUDY_TITLES = {
    "convergence": "Convergence to exact references: orders and finest errors",
    "linear_plant": "Linearized plant: configuration and modes",
    "plant_fmu_static_dynamic": "Statics and free vibration through the plant FMU",
    "dissipation": "Dissipation against closed forms",
    "independent_engine": "The same chain in MuJoCo",
    "scenarios": "The paper's scenarios through the FMUs",
    "coupling_energy": "Coupling energy against the communication step",
    "passivity_observer": "Passivity observer scans (pose held)",
}


def _scalar(x) -> bool:
    return x is None or isinstance(x, (str, int, float, bool, np.generic))


def table_html(x) -> str:
    """Any study (nested dicts and lists of numbers and strings, as in summary.json) as HTML.

    A scalar is a formatted number or text; a list of scalars one comma-separated cell; a list of
    dicts a table with one row each and a column per key; a list of lists a table with one row
    each; a dict whose values are all dicts of scalars one table (a row per key, a column per inner
    key); any other dict a two-column table of headings and values, its values drawn the same way."""
    if isinstance(x, str):
        return f"<span class='text'>{html.escape(x)}</span>"
    if _scalar(x):
        return _num(x)
    if isinstance(x, (list, tuple)):
        if not x:
            return "(none)"
        if all(_scalar(v) for v in x):
            return ", ".join(table_html(v) for v in x)
        if all(isinstance(v, dict) for v in x):
            return _records_table(x)
        if all(isinstance(v, (list, tuple)) for v in x):
            rows = "".join("<tr>" + "".join(f"<td>{table_html(c)}</td>" for c in v) + "</tr>" for v in x)
            return f"<table class='study'>{rows}</table>"
        return "<table class='study'>" + "".join(f"<tr><td>{table_html(v)}</td></tr>" for v in x) + "</table>"
    if isinstance(x, dict):
        if not x:
            return "(none)"
        if all(isinstance(v, dict) and v and all(_scalar(c) or (isinstance(c, (list, tuple)) and all(map(_scalar, c)))
                                                  for c in v.values()) for v in x.values()):
            cols = list(dict.fromkeys(k for v in x.values() for k in v))
            head = "<tr><th></th>" + "".join(f"<th>{html.escape(_label(k))}</th>" for k in cols) + "</tr>"
            rows = "".join(f"<tr><th>{html.escape(_label(k))}</th>"
                           + "".join(f"<td>{table_html(v[c]) if c in v else ''}</td>" for c in cols) + "</tr>"
                           for k, v in x.items())
            return f"<table class='study'>{head}{rows}</table>"
        rows = "".join(f"<tr><th>{html.escape(_label(k))}</th><td>{table_html(v)}</td></tr>" for k, v in x.items())
        return f"<table class='study'>{rows}</table>"
    return html.escape(str(x))


def _flat(record: dict) -> dict:
    """A record with its dict values of scalars spread into ``"key: inner key"`` columns."""
    out = {}
    for k, v in record.items():
        if isinstance(v, dict) and v and all(_scalar(c) for c in v.values()):
            out.update({f"{_label(k)}: {_label(c)}": cv for c, cv in v.items()})
        else:
            out[k] = v
    return out


def _records_table(records) -> str:
    records = [_flat(r) for r in records]
    cols = list(dict.fromkeys(k for r in records for k in r))
    head = "<tr>" + "".join(f"<th>{html.escape(_label(k))}</th>" for k in cols) + "</tr>"
    rows = "".join("<tr>" + "".join(f"<td>{table_html(r[c]) if c in r else ''}</td>" for c in cols) + "</tr>"
                   for r in records)
    return f"<table class='study'>{head}{rows}</table>"


def _studies_html(studies) -> str:
    out = []
    for key, study in studies.items():
        if key in OWN_TABLES:
            continue
        out.append(f"<h3>{html.escape(STUDY_TITLES.get(key, _label(key)))}</h3>{table_html(study)}")
    return "<h2>Study tables</h2>" + "".join(out) if out else ""


# ----------------------------------------------------------------------------- figures
def _figures_html(figures) -> str:
    out = []
    for key, png in figures.items():
        title, caption = FIGURES.get(key, (_label(key), None))
        cap = f"<figcaption>{html.escape(caption)}</figcaption>" if caption else ""
        out.append(f"<figure id='fig-{html.escape(key)}'><h3>{html.escape(title)}</h3>"
                   f"<img alt='{html.escape(title)}' src='data:image/png;base64,{base64.b64encode(png).decode()}'/>"
                   f"{cap}</figure>")
    return "<h2>Figures</h2>" + "".join(out) if out else ""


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
    if isinstance(x, np.bool_):
        return bool(x)
    return x


CSS = """body{font-family:sans-serif;margin:1.5em;max-width:1360px}
table{border-collapse:collapse;margin:0.5em 0 1em 0}
td,th{border:1px solid #ccc;padding:3px 6px;text-align:left;vertical-align:top}
td.text,span.text{overflow-wrap:anywhere}
th{background:#f6f8fa}
table.checks{width:100%}
table.checks td.verdict{font-weight:bold}
td.num{white-space:nowrap;text-align:right}
td.rel{white-space:nowrap;text-align:center}
table.study table.study{margin:0}
figure{margin:1em 0 2em 0}
figure img{max-width:100%;height:auto;display:block}
figcaption{color:#444;max-width:1100px;margin-top:0.3em}
p.note{color:#555;font-size:90%}"""


def _html(summary, figures, quick):
    """The self-contained HTML page of a verification: the checks, the study tables, the figures."""
    checks = summary["checks"]
    verdict = "all checks passed" if summary["passed"] else "SOME CHECKS FAILED"
    studies = summary.get("studies", {})
    tables = _schemes_html(studies["schemes"]) if "schemes" in studies else ""
    if "closed_loop_convergence" in studies:
        tables += _closed_loop_html(studies["closed_loop_convergence"])
    return f"""<!DOCTYPE html><html><head><meta charset="utf-8"><title>flexarm verification</title>
<style>{CSS}</style></head><body>
<h1>flexarm verification: {verdict}</h1>
<p>Paper's Section 4 data, 2 links x 4 segments through the FMUs{' (quick mode: short runs, small segment counts)' if quick else ''};
Python {platform.python_version()}, numpy {np.__version__}, {time.strftime('%Y-%m-%d %H:%M:%S')}. {_counts(checks)}.</p>
<p>Each check passes when its value stands in the relation shown to its limit: &le; an upper bound, &ge; a lower
bound, within &plusmn; the limit around zero; n/a where there was nothing to measure.</p>
<h2>Checks</h2>
{_checks_html(checks)}{tables}{_figures_html(figures)}{_studies_html(studies)}</body></html>"""
