"""The verification report as a reader sees it: rendered in headless Chromium at 1400 px, every
check with its relation, value, limit and a unit in words, every figure with a caption, the
studies as tables (no JSON dumps), and the sweep heat maps on one colour scale per quantity.

The page is built by :func:`harness.report._html` from real parts that are cheap to make: the
convergence figures of the bar chain at a few segment counts (the widest figures of the report),
a summary whose studies are those of a ``flexarm verify --quick`` run
(``tests/data/verify_quick_summary.json``), and check records carrying every relation and kind.
"""
import json
import os
import re
import shutil
import subprocess
import tempfile
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from harness import report
from harness.plotting import tidy_log_axes

DATA = Path(__file__).parent / "data"
ROOT = Path(__file__).resolve().parent.parent

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--hide-scrollbars"]


def _find_chromium():
    return next((shutil.which(n) for n in ("chromium", "chromium-browser") if shutil.which(n)), None)


@pytest.fixture(scope="module")
def chromium():
    """Debian's headless Chromium; installed with apt-get when missing and we are root."""
    exe = _find_chromium()
    if exe is None and hasattr(os, "geteuid") and os.geteuid() == 0 and shutil.which("apt-get"):
        env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
        for cmd in (["apt-get", "install", "-y", "-q", "chromium"], ["apt-get", "update", "-q"],
                    ["apt-get", "install", "-y", "-q", "chromium"]):
            subprocess.run(cmd, env=env, capture_output=True, timeout=900)
            exe = _find_chromium()
            if exe:
                break
    if exe is None:
        pytest.skip("headless Chromium is not installed and cannot be installed here (needs root and "
                    "apt-get): install Debian's 'chromium' package to run the report's rendering test")
    return exe


def run_chromium(exe, args, timeout=180):
    with tempfile.TemporaryDirectory(prefix="flexarm_chromium_") as profile:
        return subprocess.run([exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", *args],
                              capture_output=True, text=True, timeout=timeout)


MEASURE = """<script>window.addEventListener('load', function () {
  var d = document.documentElement, out = document.createElement('div');
  out.id = 'flexarm-measured';
  out.setAttribute('data-scroll-width', d.scrollWidth);
  out.setAttribute('data-scroll-height', d.scrollHeight);
  var wide = [];
  document.querySelectorAll('img, table').forEach(function (e) {
    var r = e.getBoundingClientRect();
    if (r.right > 1400) wide.push(e.tagName + ' ' + Math.round(r.right));
  });
  out.setAttribute('data-too-wide', wide.join('; '));
  document.body.appendChild(out);
});</script>"""


def measure(exe, page: str, tmp_path) -> dict:
    """Load ``page`` in a 1400 px wide window; the page's scroll width and height (px) and what
    sticks out past 1400 px, measured in the page after it loaded."""
    path = tmp_path / "measured.html"
    path.write_text(page.replace("</body>", MEASURE + "</body>"))
    p = run_chromium(exe, ["--window-size=1400,1000", "--virtual-time-budget=20000", "--dump-dom",
                           path.as_uri()])
    m = re.search(r'id="flexarm-measured" data-scroll-width="(\d+)" data-scroll-height="(\d+)" '
                  r'data-too-wide="([^"]*)"', p.stdout)
    assert m, f"Chromium did not measure the page: rc {p.returncode}, {p.stderr[-2000:]}"
    return {"scroll_width": int(m[1]), "scroll_height": int(m[2]), "too_wide": m[3]}


class Page(HTMLParser):
    """What the tests look for in the report: check rows and their cells, figures, captions, <pre>."""

    def __init__(self, text):
        super().__init__()
        self.rows, self.figures, self.pre, self.stack, self.headers = [], [], 0, [], []
        self._row = self._cell = self._fig = None
        self._in_h = False
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "pre":
            self.pre += 1
        if tag == "tr" and a.get("class") == "check":
            self._row = {"relation": a.get("data-relation"), "cells": []}
        if tag == "td" and self._row is not None:
            self._cell = []
        if tag == "figure":
            self._fig = {"img": 0, "caption": "", "title": ""}
        if self._fig is not None and tag == "img":
            self._fig["img"] += 1
        self.stack.append(tag)

    def handle_endtag(self, tag):
        if tag == "td" and self._row is not None and self._cell is not None:
            self._row["cells"].append("".join(self._cell).strip())
            self._cell = None
        if tag == "tr" and self._row is not None:
            self.rows.append(self._row)
            self._row = None
        if tag == "figure" and self._fig is not None:
            self.figures.append(self._fig)
            self._fig = None
        if self.stack:
            self.stack.pop()

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)
        if self._fig is not None and self.stack:
            if self.stack[-1] == "figcaption":
                self._fig["caption"] += data
            elif self.stack[-1] in ("h2", "h3"):
                self._fig["title"] += data


# ----------------------------------------------------------------------------- the parts
def synthetic_checks():
    """One check of each relation and kind as the checks state them, a failed one with a long
    detail, a not-applicable one, and a record without relation or kind (an older summary)."""
    long = ("co-simulation unstable at t = 0.022 s (coupling gauss-seidel, step 0.001 s): the coupling created "
            "0.04287 J of energy (limit 0.02 J), more than the system dissipated; " * 3).strip()
    return [
        {"name": "plant FMU: energy conservation", "passed": True, "value": 1.35e-10, "limit": 1e-7, "unit": "1",
         "detail": "E(0) = 0.44 J over 0.3 s", "relation": "<=", "kind": "consistency"},
        {"name": "paper: elastica tip deflection, order", "passed": True, "value": 0.99, "limit": 0.9, "unit": "1",
         "detail": "finest-pair orders 1.006, 0.993", "relation": ">=", "kind": "independent"},
        {"name": "straight: max |phi_11| against the paper's", "passed": False, "value": -0.31, "limit": 0.25,
         "unit": "1", "detail": long, "relation": "within", "kind": "independent"},
        {"name": "closed loop: every run completes", "passed": False, "value": 0.0, "limit": 0.0, "unit": "runs",
         "detail": "", "relation": "n/a", "kind": "consistency"},
        {"name": "plant FMU: passivity (chirp)", "passed": True, "value": 1.0, "limit": -1e-6, "unit": "1",
         "detail": "margin / dissipated"},
        {"name": "plant FMU energy: ran to completion", "passed": False, "value": float("nan"),
         "limit": float("nan"), "unit": "", "detail": "RuntimeError: " + "x" * 300},
    ]


def real_figures():
    """The report's widest figure, the three panels of the convergence to the elastica, from the
    bar chain at N = 2, 4, 8 (the studies take a fraction of a second; drawing and rendering the
    figure a few seconds, the most of this module's time)."""
    from harness.verification.convergence import elastica_study
    from harness.verify_sections.convergence import elastica_figure

    studies = {d: (elastica_study(d, (2, 4, 8)),) for d in ("paper", "second-order")}
    return {"convergence_elastica": elastica_figure(studies)}


def stored_summary():
    return json.loads((DATA / "verify_quick_summary.json").read_text())


def figure_keys_of_verify():
    """Every figure key :mod:`harness.verify` and its sections (:mod:`harness.verify_sections`) file
    their figures under, read from their source."""
    src = "\n".join(p.read_text() for p in [ROOT / "harness" / "verify.py",
                                            *sorted((ROOT / "harness" / "verify_sections").glob("*.py"))])
    keys = set(re.findall(r'figure_name="(\w+)"', src)) | set(re.findall(r'fig(?:ure)?s\["(\w+)"\]', src))
    keys |= set(re.findall(r'figs\["(\w+)"\]', src))
    return keys


@pytest.fixture(scope="module")
def figures():
    return real_figures()


@pytest.fixture(scope="module")
def page(figures):
    summary = stored_summary()
    summary["checks"] = summary["checks"] + synthetic_checks()
    summary["passed"] = False
    return report._html(summary, figures, quick=True)


# ----------------------------------------------------------------------------- the tests
def test_every_figure_verify_draws_has_a_title_and_a_caption():
    keys = figure_keys_of_verify()
    assert {"plant_energy", "scenarios", "passivity_observer", "convergence_elastica"} <= keys
    missing = sorted(keys - set(report.FIGURES))
    assert not missing, f"figures without a title and caption in harness.report.FIGURES: {missing}"
    for key, (title, caption) in report.FIGURES.items():
        assert title and ".png" not in title and "_" not in title.split()[0], key
        assert len(caption) > 60 and "Good:" in caption, f"{key}: the caption says what a good result is"


def test_each_check_row_states_relation_value_limit_and_a_unit_in_words(page):
    p = Page(page)
    checks = stored_summary()["checks"] + synthetic_checks()
    assert len(p.rows) == len(checks)
    for row, c in zip(p.rows, checks):
        assert row["relation"] in ("<=", ">=", "within", "n/a"), row
        name, verdict, value, rel, limit, unit, detail = ([row["cells"][0]] + row["cells"][2:]
                                                          if len(row["cells"]) == 8 else row["cells"])
        assert unit not in ("1", ""), f"{name}: unit {unit!r}"
        assert detail == c["detail"], f"{name}: the detail is not shown in full"
        assert verdict in ("PASS", "FAIL", "N/A")
    by_name = {r["cells"][0]: r for r in p.rows}
    assert by_name["plant FMU: energy conservation"]["relation"] == "<="
    assert by_name["paper: elastica tip deflection, order"]["relation"] == ">="
    within = by_name["straight: max |phi_11| against the paper's"]
    assert within["relation"] == "within" and "FAIL" in within["cells"] and "independent reference" in within["cells"]
    na = by_name["closed loop: every run completes"]
    assert na["relation"] == "n/a" and "N/A" in na["cells"] and "PASS" not in na["cells"]
    # a record without a relation gets one from its numbers, marked as inferred
    assert by_name["plant FMU: passivity (chirp)"]["relation"] == ">="
    assert by_name["plant FMU energy: ran to completion"]["relation"] == "n/a"
    assert "FAIL" in by_name["plant FMU energy: ran to completion"]["cells"]


def test_relation_fallback_and_units():
    assert report.relation_of({"value": 1.3e-10, "limit": 1e-7, "passed": True}) == ("<=", False)
    assert report.relation_of({"value": 1.0, "limit": -1e-6, "passed": True}) == (">=", False)
    assert report.relation_of({"value": -0.5, "limit": -1e-6, "passed": False}) == (">=", False)
    assert report.relation_of({"value": 0.5, "limit": 1e-6, "passed": False}) == ("<=", False)
    assert report.relation_of({"name": "straight: co-simulation completes", "value": 2.0, "limit": 2.0,
                               "passed": True}) == (">=", False)
    assert report.relation_of({"value": 0.5, "limit": 1e-6, "passed": False, "relation": "within"}) == ("within", True)
    assert report.unit_text({"name": "paper: buckling load, order", "unit": "1", "value": 1.0}) == "convergence order"
    assert report.unit_text({"name": "plant FMU (1x4, second-order): Rayleigh damping", "unit": "1",
                             "value": 1e-9}) == "relative"
    assert report.unit_text({"name": "runs", "unit": "runs", "value": 0.0}) == "runs that did not complete"
    assert report.unit_text({"name": "x", "unit": "m", "value": 1.0}) == "m"


def test_studies_are_tables_not_json_dumps(page):
    assert "<pre" not in page
    assert '{"' not in page and "&quot;: " not in page, "a JSON dump is left in the page"
    studies = stored_summary()["studies"]
    for key in studies:
        if key not in report.OWN_TABLES:
            assert report.STUDY_TITLES[key] in page.replace("&#x27;", "'"), key
    # a nested study: a list of records becomes one table with a column per key
    t = report.table_html({"rows": [{"step_s": 1e-3, "passive": True, "status": "ok"},
                                    {"step_s": 2e-3, "passive": False, "status": "unstable"}],
                           "largest_passive_step_s": 1e-3, "orders": [0.99871, 1.0021]})
    assert "<th>step (s)</th>" in t and "<th>passive</th>" in t and "unstable" in t
    assert "0.9987, 1.002" in t and "<th>largest passive step (s)</th><td>0.001</td>" in t
    assert report._num(1.2345678e-10) == "1.235e-10" and report._num(0) == "0" and report._num(None) == "n/a"


def test_scheme_table_columns_mean_what_their_headers_say():
    study = {"rows": [{"scenario": "straight", "scheme": "interface-gauss-seidel", "step_s": 1e-2, "status": "ok",
                       "passive": True, "phi11_error": 1e-6, "tip_distance_m": 1e-7,
                       "coupling_energy_over_crossed": 3e-11, "min_passivity_observer_J": 0.0,
                       "min_observer_over_dissipated": 1.0000000002, "wall_s": 4.0, "stepping_wall_s": 0.2,
                       "simulated_s": 2.0}],
             "largest_passive_step": {"interface-gauss-seidel": {"largest_passive_step_s": 0.1}}}
    t = report._schemes_html(study)
    head = re.findall(r"<th>(.*?)</th>", t)
    cells = re.findall(r"<td[^>]*>(.*?)</td>", t)
    col = dict(zip(head, cells))
    assert col["min passivity observer (J)"] == "0"
    assert col["simulated s per stepping wall s"] == "10"  # 2 s simulated in 0.2 s of steps
    assert col["min observer / dissipated"] == "1"
    # a long result is shown in full
    study["rows"][0]["status"] = "co-simulation unstable at t = 0.022 s (coupling gauss-seidel) " * 4
    assert study["rows"][0]["status"].strip() in report._schemes_html(study)


def test_log_axes_have_no_overlapping_minor_labels():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4, 3))
    ax.loglog([4, 8, 16, 32, 64], [1e-2, 3e-3, 8e-4, 2e-4, 5e-5])
    ax2 = fig.add_subplot(2, 2, 4)
    ax2.loglog([2.5e-5, 5e-5], [1e-3, 4e-3])  # less than one decade: matplotlib labels every minor tick
    fig.canvas.draw()
    assert any(t.get_text() for t in ax2.xaxis.get_ticklabels(minor=True))  # what is being fixed
    tidy_log_axes(fig)
    fig.canvas.draw()
    for a in (ax, ax2):
        for axis in (a.xaxis, a.yaxis):
            assert not any(t.get_text() for t in axis.get_ticklabels(minor=True))
    lo, hi = ax2.get_xlim()
    assert sum(1 for v in ax2.get_xticks() if lo <= v <= hi) >= 1  # a narrow axis keeps a label
    plt.close(fig)


def test_the_page_fits_1400_px_in_chromium_with_captions_and_relations(page, chromium, tmp_path):
    m = measure(chromium, page, tmp_path)
    assert m["scroll_width"] <= 1400 and not m["too_wide"], m
    p = Page(page)
    assert len(p.figures) == 1
    for f in p.figures:
        assert f["img"] == 1 and len(f["caption"]) > 40 and f["title"] and ".png" not in f["title"], f
    assert all(r["relation"] for r in p.rows)
    # the studies no longer dominate the page (a JSON dump made it about 28,000 px)
    assert m["scroll_height"] < 20000, m


def test_the_width_measurement_fails_on_a_page_too_wide(chromium, figures, tmp_path):
    """The planted error: images without max-width and a wide table overflow the page."""
    wide = report._html({"passed": True, "checks": synthetic_checks()[:1], "studies": {}},
                        figures, quick=True).replace("max-width:100%", "max-width:none")
    m = measure(chromium, wide.replace("figure img{", "figure img{width:1500px;"), tmp_path)
    assert m["scroll_width"] > 1400 and "IMG" in m["too_wide"], m


# ----------------------------------------------------------------------------- sweep heat maps
def test_sweep_heat_maps_share_one_colour_scale_and_label_units(tmp_path):
    import matplotlib
    matplotlib.use("Agg")
    from harness import sweep

    spec = sweep.parse_spec('scenario = "straight"\n[grid]\ncoupling = ["gauss-seidel", "interface-jacobi"]\n'
                            'step = [1e-3, 1e-2]\nKc = [1e5, 4e5]\n')
    rng = np.random.default_rng(1)
    header = sweep.columns(spec)
    rows = []
    for run in spec.runs:
        big = run["coupling"] == "gauss-seidel"
        row = {"run": spec.key(run), **run, "status": "ok", "message": "",
               "max_abs_phi_11_deg": (10.0 if big else 1.0) * rng.uniform(1, 2),
               "max_tip_error_m": (1e-2 if big else 1e-6) * rng.uniform(1, 2), "coupling_energy_J": 0.0,
               "passivity_min_J": 0.0, "peak_joint_torque_Nm": 1.0, "run_time_s": 1.0, "passive": "true", "end_time_s": 1.0, "worker": "w"}
        rows.append([sweep._cell(row[h]) for h in header])
    import csv
    with open(tmp_path / "runs.csv", "w", newline="") as fh:
        csv.writer(fh).writerows([header, *rows])
    for metric in ("max_abs_phi_11_deg", "max_tip_error_m"):
        fig = sweep.heat_map_figure(spec, tmp_path, metric, "step", "Kc")
        images = [im for ax in fig.axes for im in ax.get_images()]
        assert len(images) == 2
        norms = {(im.norm.vmin, im.norm.vmax) for im in images}
        assert len(norms) == 1, f"{metric}: each panel has its own colour scale {norms}"
        panels = [ax for ax in fig.axes if ax.get_images()]
        assert all(ax.get_xlabel() == "communication step (s)" and ax.get_ylabel() == "Kc (N/m)" for ax in panels)
        colorbars = [ax for ax in fig.axes if not ax.get_images() and ax.get_label() == "<colorbar>"]
        assert len(colorbars) == 1
        assert sweep.METRIC_LABELS[metric] in colorbars[0].get_ylabel()
        texts = [t for ax in panels for t in ax.texts]
        assert len(texts) == 8 and all(t.get_fontsize() >= 8 for t in texts)
        import matplotlib.pyplot as plt
        plt.close(fig)
