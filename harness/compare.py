"""``flexarm compare``: the energy-based law against its comparators, tuned alike, on the same plants.

The study, for one scenario and each number of bars per link asked for:

1. **Tuning** on the nominal plant: every controller gets the same budget of closed-loop runs in
   two rounds, seeded: the law's default and a Latin hypercube in the log of the ranges of
   :data:`GAIN_RANGES` (half the budget, rounded up), then a hypercube in a box about the first
   round's winner (:func:`refined_candidates`); it keeps the candidate of least :func:`cost` (RMS
   tip error plus residual vibration, m; a run that fails or goes unstable costs infinity). The
   winners go to ``DIR/gains.json``; ``gains=`` (``--gains FILE``) skips the tuning and runs with those.
2. **Robustness**: the tuned controllers on plants that differ from their nominal model, the
   grid of ``--mismatch NAME=LOW:HIGH:N`` factors on plant parameters (``m_payload=0.5:2:5`` is
   -50 % .. +100 % payload; ``EI=0.7:1.3:5``; ``k_f=0:1:2`` friction off and on), the
   controllers keeping their nominal model.

Fairness, enforced here: every law runs in the same torque system, at the same communication
step, with the same actuator limit ``tau_max`` and the same stop time, and is judged unstable by
the same monitor (divergence: a spring angle past 90 degrees or a joint past 1e3 rad/s; the
energy-based law's passivity is reported, not used to stop it); the tuning budget, seed and cost
are the same for all. Every run is a ``flexarm simulate`` run through the FMUs on the same
Dask engine (and guarded runner) as ``flexarm sweep``.

Writes ``DIR/comparison.csv`` (:data:`COLUMNS`, one row per controller and case),
``DIR/tuning.csv`` (every candidate), ``DIR/gains.json``, ``DIR/comparison.md``, the figures,
``DIR/nominal_runs/<controller>_2x<N>.csv`` (each law's run on the nominal plant, the figures'
traces) and ``DIR/study.json`` (the settings the figures need: ``python -m harness.compare_figures DIR``
draws them again).
"""
from __future__ import annotations

import csv
import io
import itertools
import json
import math
import time
from pathlib import Path

import numpy as np

from fmu_src.parameters import LINK_PARAMETERS, SCALAR_PARAMETERS, ParameterError
# the tuning draws, part of this module's API
from harness.compare_tuning import (GAIN_RANGES, candidates, default_gains, gain_ranges,  # noqa: F401
                                    refined_candidates)

#: Columns of comparison.csv (the contract's, then the case's settings).
COLUMNS = ("controller", "case", "status", "rms_tip_error_m", "max_tip_error_m", "residual_vibration_m",
           "settling_time_s", "peak_torque_Nm", "control_effort_N2m2s", "actuator_work_J", "passive",
           "segments", "scenario", "message")
#: Defaults of the study.
DEFAULT_CONTROLLERS = ("energy", "pd", "pd-zvd", "computed-torque", "composite")
DEFAULT_BUDGET = 12
DEFAULT_STEP = 1e-3
#: The plant's relative tolerance in the study: at 2x16 half the CPU time of the scenarios' 1e-8, with
#: the same RMS tip error to 1e-5 relative (computed torque and the energy-based law, straight path).
DEFAULT_TOLERANCE = 1e-6
#: How long the runs go on after the move (s): the window of the residual vibration.
SETTLE_WINDOW = 1.0
#: The settling band (m).
SETTLE_BAND = 1e-3
#: Recording interval of the study's runs (s; a whole number of steps, the step itself if larger): the
#: metrics are taken at these points, the monitors judge stability there.
OUTPUT_INTERVAL = 2e-3


def parse_mismatch(items) -> dict:
    """``["m_payload=0.5:2:5", ...]`` -> ``{"m_payload": [0.5, ..., 2.0]}`` (factors on the plant's value)."""
    out = {}
    for item in items or []:
        name, eq, spec = str(item).partition("=")
        parts = spec.split(":")
        if not eq or len(parts) != 3:
            raise ParameterError("--mismatch", item, "must be NAME=LOW:HIGH:N")
        name = name.strip()
        if name not in LINK_PARAMETERS and name not in SCALAR_PARAMETERS or name in ("L", "gravity"):
            raise ParameterError("--mismatch", item, "NAME must be a plant parameter other than L and gravity")
        try:
            low, high, n = float(parts[0]), float(parts[1]), int(parts[2])
        except ValueError:
            raise ParameterError("--mismatch", item, "LOW and HIGH must be numbers and N an integer") from None
        if not (math.isfinite(low) and math.isfinite(high) and 0 <= low <= high and n >= 1):
            raise ParameterError("--mismatch", item, "needs 0 <= LOW <= HIGH (factors) and N >= 1")
        out[name] = list(np.linspace(low, high, n)) if n > 1 else [low]
    return out


def mismatch_cases(grid: dict, also: dict | None = None) -> list:
    """``[(case name, {parameter: factor})]``: ``nominal`` first, then every point of the grid, then
    the one-at-a-time cases of ``also`` (each parameter varied alone, the others nominal: friction
    off, ``k_f=0:1:2``, beside the payload x stiffness grid). A case at the nominal plant is not repeated."""
    cases = [("nominal", {})]
    seen = {()}
    names = list(grid)
    points = [dict(zip(names, point)) for point in itertools.product(*(grid[n] for n in names))] if names else []
    for name, factors in (also or {}).items():
        points += [{name: f} for f in factors]
    for factors in points:
        key = tuple(sorted((n, round(f, 12)) for n, f in factors.items() if abs(f - 1.0) >= 1e-12))
        if key in seen:
            continue
        seen.add(key)
        cases.append((",".join(f"{n}=x{f:.3g}" for n, f in factors.items()), factors))
    return cases


def parse_sizes(items, discretization: str = "paper") -> list:
    """``["4", "16:second-order"]`` -> ``[(4, "paper"), (16, "second-order")]``: bars per link and the
    spring discretization of each size (``discretization`` where an item names none)."""
    from harness.choices import DISCRETIZATIONS

    out = []
    for item in items:
        if isinstance(item, (tuple, list)):
            n, disc = item
        else:
            text, _, disc = str(item).partition(":")
            disc = disc.strip() or discretization
            try:
                n = int(text)
            except ValueError:
                raise ParameterError("--segments", item, "must be N or N:DISCRETIZATION, N an integer") from None
        if disc not in DISCRETIZATIONS:
            raise ParameterError("--segments", item, f"the discretization must be one of {', '.join(DISCRETIZATIONS)}")
        if any(m == int(n) for m, _ in out):
            raise ParameterError("--segments", item, "names a number of bars twice")
        out.append((int(n), disc))
    return out


# ------------------------------------------------------------------ metrics
def read_results(data: bytes):
    """A results.csv (bytes) as a dict of float arrays by column."""
    rows = list(csv.reader(io.StringIO(data.decode())))
    head, body = rows[0], np.array(rows[1:], dtype=float).reshape(-1, len(rows[0]))
    return {h: body[:, i] for i, h in enumerate(head)}


def metrics(r: dict, T_task: float) -> dict:
    """The comparison's metrics of one run (``r`` the columns of its results.csv).

    End-effector tip error against the task's desired path (``controller.x_des[2]``, the same for
    every law): RMS and peak over the run; residual vibration: the largest distance of the tip from
    the path's final point after ``T_task``; settling time: when the tip last left the 1 mm band
    around that point (empty if it never entered it for good); the torques applied to the arm:
    peak ``|tau_i|``, effort ``int sum tau_i^2 dt`` and positive work ``int sum max(tau_i dtheta_i, 0) dt``.
    """
    t = r["time"]
    ex = r["plant.x_tip[2]"] - r["controller.x_des[2]"]
    ey = r["plant.y_tip[2]"] - r["controller.y_des[2]"]
    e = np.hypot(ex, ey)
    xf, yf = r["controller.x_des[2]"][-1], r["controller.y_des[2]"][-1]
    d = np.hypot(r["plant.x_tip[2]"] - xf, r["plant.y_tip[2]"] - yf)
    after = t >= T_task - 1e-12
    outside = np.flatnonzero(d > SETTLE_BAND)
    if outside.size == 0:
        settling = 0.0
    elif outside[-1] == t.size - 1:
        settling = math.nan
    else:
        settling = float(t[outside[-1] + 1])
    tau = np.column_stack([r["controller.tau[1]"], r["controller.tau[2]"]])
    dth = np.column_stack([r["plant.dtheta[1]"], r["plant.dtheta[2]"]])
    trap = lambda y: float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))  # noqa: E731
    return {"rms_tip_error_m": float(np.sqrt(trap(e ** 2) / max(t[-1] - t[0], 1e-300))),
            "max_tip_error_m": float(e.max()),
            "residual_vibration_m": float(d[after].max()) if after.any() else math.nan,
            "settling_time_s": settling, "peak_torque_Nm": float(np.abs(tau).max()),
            "control_effort_N2m2s": trap(np.sum(tau ** 2, axis=1)),
            "actuator_work_J": trap(np.sum(np.maximum(tau * dth, 0.0), axis=1))}


def cost(m: dict | None) -> float:
    """The tuning cost (m): RMS tip error plus residual vibration; infinity for a failed run."""
    if not m or m.get("status") != "ok":
        return math.inf
    c = m["rms_tip_error_m"] + m["residual_vibration_m"]
    return c if math.isfinite(c) else math.inf


# ------------------------------------------------------------------ runs
def run_settings(controller: str, gains: dict, segments: int, step: float, T_task: float, stop_time: float,
                 tau_max: float, factors: dict, base_plant: dict, discretization: str = "paper",
                 output_interval: float | None = None, tolerance: float | None = None) -> dict:
    """The ``flexarm simulate`` settings of one run: the plant is the nominal one scaled by
    ``factors``; the controller keeps the nominal model."""
    from fmu_src.parameters import ArmParameters

    nominal = ArmParameters(n_links=2, n_segments=segments, discretization=discretization, **base_plant)
    plant = dict(base_plant)
    for name, f in factors.items():
        v = getattr(nominal, name)
        plant[name] = (v * f).tolist() if isinstance(v, np.ndarray) else float(v) * f
    g = dict(gains)
    st = {"controller": controller, "segments": int(segments), "discretization": discretization,
          "step": float(step), "T_task": float(T_task),
          "stop_time": float(stop_time),
          "coupling": "gauss-seidel", "monitor": "divergence", **plant}
    if output_interval is not None:
        st["output_interval"] = float(output_interval)
    if tolerance is not None:
        st["tolerance"] = float(tolerance)
    if "Kc" in g:  # the energy-based law's gains are scenario options
        st["Kc"], st["Cc"] = float(g.pop("Kc")), float(g.pop("Cc"))
    if tau_max > 0:
        g["tau_max"] = float(tau_max)
    st["gains"] = g
    st["nominal"] = {name: (getattr(nominal, name).tolist() if isinstance(getattr(nominal, name), np.ndarray)
                            else float(getattr(nominal, name))) for name in factors}
    return st


def _evaluate(client, scenario, jobs, timeout, each=None):
    """Run ``jobs`` ``[(tag, settings)]`` on the cluster, in their order as far as the workers allow
    (earlier jobs have the higher priority); ``{tag: (row, files)}`` as they finish, each also handed
    to ``each(tag, result)`` when it does."""
    from dask.distributed import as_completed

    from harness.sweep.runner import run_on_worker

    futures = {client.submit(run_on_worker, scenario, st, timeout, True, pure=False, priority=-k): tag
               for k, (tag, st) in enumerate(jobs)}
    out = {}
    for f in as_completed(futures):
        tag = futures[f]
        try:
            res = f.result()
        except Exception as exc:  # the task was lost (its worker died)
            res = {"row": {"status": "failed", "message": f"{type(exc).__name__}: {exc}"}, "files": {}}
        out[tag] = res
        if each is not None:
            each(tag, res)
    return out


def _row_metrics(res, T_task, controller):
    row = dict(res["row"])
    m = {"status": row.get("status", "failed"), "message": row.get("message", "")}
    data = res.get("files", {}).get("results.csv")
    if data:
        try:
            r = read_results(data)
            if r["time"].size > 1:
                m.update(metrics(r, T_task))
        except (ValueError, KeyError, IndexError) as exc:
            m["message"] = (m["message"] + f"; metrics: {exc}").strip("; ")
    from harness.controllers import controller_spec
    m["passive"] = row.get("passive") if controller_spec(controller).storage else None
    return m, data


def run_compare(scenario: str, out_dir, controllers=DEFAULT_CONTROLLERS, mismatch=None, segments=(4,),
                scheduler=None, workers=None, budget: int = DEFAULT_BUDGET, seed: int = 0, step: float = DEFAULT_STEP,
                tau_max: float = 0.0, gains=None, T_task=None, timeout: float = 1800.0, figures: bool = True,
                progress: bool = False, discretization: str = "paper", also=None,
                output_interval: float = OUTPUT_INTERVAL, tolerance: float = DEFAULT_TOLERANCE) -> dict:
    """Run the study (see the module docstring); returns ``{"rows", "gains", "wall_s", ...}``."""
    from harness.controllers import check_coupling, controller_spec
    from harness.scenarios import make_scenario
    from harness.sweep.engine import _start_client
    from harness.sweep.runner import _shutdown_worker_runners

    t0 = time.perf_counter()
    controllers = list(controllers)
    if not controllers:
        raise ParameterError("--controllers", "", "needs at least one controller")
    for c in controllers:
        controller_spec(c)
        check_coupling(c, "gauss-seidel")
    if isinstance(budget, bool) or int(budget) != budget or budget < 1:
        raise ParameterError("--budget", budget, "must be an integer >= 1")
    if not (math.isfinite(step) and step > 0):
        raise ParameterError("--step", step, "must be > 0 and finite")
    if not (isinstance(tolerance, (int, float)) and math.isfinite(tolerance) and 0 < tolerance < 1):
        raise ParameterError("--tolerance", tolerance, "must be in (0, 1)")
    if not (math.isfinite(tau_max) and tau_max >= 0):
        raise ParameterError("--tau-max", tau_max, "must be >= 0 and finite (0: no limit)")
    sizes = parse_sizes(segments, discretization)
    segments = [n for n, _ in sizes]
    disc_of = dict(sizes)
    base = make_scenario(scenario, **({} if T_task is None else {"T_task": T_task}))
    T = base.T_task
    stop = T + SETTLE_WINDOW
    from harness.scenarios import output_interval_for
    interval = max(1, round(output_interval / step)) * step if output_interval >= step else output_interval_for(step)
    for n, disc in sizes:
        make_scenario(scenario, n_segments=n, T_task=T, stop_time=stop, discretization=disc)
    grid = mismatch if isinstance(mismatch, dict) else parse_mismatch(mismatch)
    also = also if isinstance(also, dict) else parse_mismatch(also)
    cases = mismatch_cases(grid, also)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tuned = {} if gains is None else _load_gains(gains)
    client, cluster = _start_client(scheduler, workers)
    tuning_rows, rows, traces = [], [], {}
    try:
        # 1. tuning on the nominal plant, every law with the same budget, in two rounds: the defaults
        # and a hypercube over the whole ranges, then a hypercube about each law's best so far
        best = {}
        first = (budget + 1) // 2
        for round_ in (1, 2):
            jobs = []
            for n in segments:
                for c in controllers:
                    if f"{c}/{n}" in tuned:
                        continue
                    if round_ == 1:
                        draws = candidates(c, first, seed)
                    else:
                        J0, g0, _ = best.get((c, n), (math.inf, None, None))
                        draws = refined_candidates(c, g0 if math.isfinite(J0) else None, budget - first, seed + 1)
                    base_k = 0 if round_ == 1 else first
                    for k, g in enumerate(draws):
                        jobs.append(((c, n, base_k + k, json.dumps(g)), run_settings(
                            c, g, n, step, T, stop, tau_max, {}, {}, disc_of[n], interval, tolerance)))
            if not jobs:
                continue
            done = _evaluate(client, scenario, jobs, timeout)
            for (c, n, k, gj), res in sorted(done.items(), key=lambda kv: (kv[0][0], kv[0][1], kv[0][2])):
                m, _ = _row_metrics(res, T, c)
                J = cost(m)
                tuning_rows.append({"controller": c, "segments": n, "candidate": k, "round": round_, **json.loads(gj),
                                    "status": m["status"], "cost_m": J, "message": m.get("message", "")})
                if (c, n) not in best or J < best[(c, n)][0]:
                    # the winner's run is the nominal case: the same settings, run once
                    best[(c, n)] = (J, json.loads(gj), res)
        untuned = []
        nominal_runs = {}
        for (c, n), (J, g, res) in best.items():
            tuned[f"{c}/{n}"] = g
            nominal_runs[(c, n, "nominal")] = res
            if not math.isfinite(J):  # every candidate failed: the law runs with its defaults, and says so
                untuned.append(f"{c}/{n}")
        if tuning_rows:  # now, so that the tuning is kept if the rest of the study is cut short
            tuning_rows.sort(key=lambda r: (controllers.index(r["controller"]), r["segments"], r["candidate"]))
            fixed = ["controller", "segments", "candidate", "round"]
            keys = fixed + sorted({k for r in tuning_rows for k in r} - set(fixed) - {"status", "cost_m", "message"}) \
                + ["status", "cost_m", "message"]
            _write_csv(out / "tuning.csv", keys, tuning_rows)
        (out / "gains.json").write_text(json.dumps({"scenario": scenario, "budget": budget, "seed": seed,
                                                    "step": step, "tau_max": tau_max, "gains": tuned,
                                                    "no_stable_candidate": untuned}, indent=2))
        # 2. the tuned laws on every case
        # case by case (the nominal plant first, every law and size), so that a study cut short has
        # whole cases; each row goes into comparison.partial.csv as its run ends
        jobs = []
        for case, factors in cases:
            for n in segments:
                for c in controllers:
                    if (c, n, case) in nominal_runs:
                        continue
                    jobs.append(((c, n, case), run_settings(c, tuned[f"{c}/{n}"], n, step, T, stop, tau_max, factors, {},
                                                       disc_of[n], interval, tolerance)))
        evaluated = len(jobs)
        partial = out / "comparison.partial.csv"

        def each(tag, res):
            c, n, case = tag
            m, data = _row_metrics(res, T, c)
            rows.append({"controller": c, "case": case, "segments": n, "scenario": scenario, **m})
            if case == "nominal" and data:
                traces[(c, n)] = read_results(data)
                # kept, so that the figures can be drawn again from DIR (harness.compare_figures)
                (out / "nominal_runs").mkdir(exist_ok=True)
                (out / "nominal_runs" / f"{c}_2x{n}.csv").write_bytes(data)
            _write_csv(partial, COLUMNS, rows)

        for tag, res in nominal_runs.items():
            each(tag, res)
        _evaluate(client, scenario, jobs, timeout, each)
        try:
            client.run(_shutdown_worker_runners)
        except Exception:  # noqa: BLE001 - the cluster may be gone
            pass
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    order = {c: i for i, c in enumerate(controllers)}
    corder = {name: i for i, (name, _) in enumerate(cases)}
    rows.sort(key=lambda r: (r["segments"], order[r["controller"]], corder[r["case"]]))
    _write_csv(out / "comparison.csv", COLUMNS, rows)
    (out / "comparison.partial.csv").unlink(missing_ok=True)
    wall = time.perf_counter() - t0
    paths = []
    if figures:
        from harness.compare_figures import comparison_figures
        paths = comparison_figures(rows, traces, grid, out)
    (out / "study.json").write_text(json.dumps({"scenario": scenario, "mismatch": grid, "also": also,
                                                 "controllers": controllers, "segments": segments}, indent=2))
    summary = {"scenario": scenario, "controllers": controllers, "segments": segments,
               "discretization": ", ".join(f"2x{n} {d}" for n, d in sizes), "output_interval": interval,
               "no_stable_candidate": untuned,
               "cases": [c for c, _ in cases],
               "budget": budget, "seed": seed, "step": step, "tolerance": tolerance, "tau_max": tau_max, "T_task": T, "stop_time": stop,
               "runs": evaluated + len(tuning_rows), "wall_s": wall, "gains": tuned, "figures": [str(p) for p in paths]}
    (out / "comparison.md").write_text(report(summary, rows))
    return {**summary, "rows": rows}


def _load_gains(path) -> dict:
    try:
        data = json.loads(Path(path).read_text())
        return dict(data["gains"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ParameterError("--gains", str(path), f"is not a gains.json of flexarm compare ({exc})") from None


def _fmt(v):
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def _write_csv(path, columns, rows):
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(columns)
        for r in rows:
            w.writerow([_fmt(r.get(c)) for c in columns])


def report(summary: dict, rows: list) -> str:
    """``comparison.md``: the settings, the tuned gains, the nominal table and the robustness."""
    lines = [f"# flexarm compare {summary['scenario']}", "",
             f"Controllers {', '.join(summary['controllers'])}; {', '.join(f'2x{n}' for n in summary['segments'])} "
             f"bars ({summary['discretization']}); torque coupling (Gauss-Seidel) at {summary['step']:g} s for every law, plant tolerance {summary['tolerance']:g}; actuator limit "
             f"{summary['tau_max'] or 'none'}; move {summary['T_task']:g} s, run to {summary['stop_time']:g} s, recorded every "
             f"{summary['output_interval']:g} s; "
             f"tuning budget {summary['budget']} runs per law (seed {summary['seed']}); {summary['runs']} runs in "
             f"{summary['wall_s']:.0f} s.", "", "## Tuned gains", ""]
    for key, g in summary["gains"].items():
        note = " (no candidate ran stably: the law's defaults)" if key in summary["no_stable_candidate"] else ""
        lines.append(f"- `{key}`: " + ", ".join(f"{k} = {_fmt(v)}" for k, v in g.items()) + note)
    metrics_cols = ("rms_tip_error_m", "max_tip_error_m", "residual_vibration_m", "settling_time_s",
                    "peak_torque_Nm", "control_effort_N2m2s", "actuator_work_J", "passive")
    for n in summary["segments"]:
        lines += ["", f"## Nominal plant, 2x{n}", "", "| controller | status | " + " | ".join(metrics_cols) + " |",
                  "|" + "---|" * (len(metrics_cols) + 2)]
        for r in rows:
            if r["segments"] == n and r["case"] == "nominal":
                lines.append(f"| {r['controller']} | {r['status']} | " + " | ".join(_fmt(r.get(c)) for c in metrics_cols)
                             + " |")
        nominal = {r["controller"]: r for r in rows if r["segments"] == n and r["case"] == "nominal"}
        ok = {c: r for c, r in nominal.items() if r["status"] == "ok" and "rms_tip_error_m" in r}
        if ok:
            best_rms = min(ok, key=lambda c: ok[c]["rms_tip_error_m"])
            best_res = min(ok, key=lambda c: ok[c]["residual_vibration_m"])
            lines += ["", f"Least RMS tip error: **{best_rms}** ({ok[best_rms]['rms_tip_error_m']:.3g} m); least "
                          f"residual vibration: **{best_res}** ({ok[best_res]['residual_vibration_m']:.3g} m)."]
        robust = [r for r in rows if r["segments"] == n and r["case"] != "nominal"]
        if robust:
            lines += ["", f"## Mismatched plants, 2x{n}", "", "| controller | case | status | rms_tip_error_m | "
                      "residual_vibration_m |", "|---|---|---|---|---|"]
            for r in robust:
                lines.append(f"| {r['controller']} | {r['case']} | {r['status']} | {_fmt(r.get('rms_tip_error_m'))} | "
                             f"{_fmt(r.get('residual_vibration_m'))} |")
    if summary["figures"]:
        lines += ["", "## Figures", ""] + [f"![{Path(p).stem}]({Path(p).name})" for p in summary["figures"]]
    return "\n".join(lines) + "\n"
