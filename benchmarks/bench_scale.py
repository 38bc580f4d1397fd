"""Cost as the segments grow: the plant FMU alone, the closed loop, and MuJoCo on the same chain.

    python benchmarks/bench_scale.py [--part plant overhead release mujoco closed-loop] [--segments 4 16 64 256]
                                     [--json FILE]

* ``plant``: the plant FMU alone through fmpy with the FMU's defaults (integrator ``auto``,
  tolerance 1e-8), 2 links, second-order, damping and friction on, free vibration released
  from the linear cantilever's bend (tip rotation 5e-3 rad, hubs at rest), communication step
  1e-3 s, 1 s simulated; wall time per simulated second of the stepping (load and
  initialization excluded) and the growth exponent fitted over N >= 16.
* ``overhead`` (not in the default set): the plant FMU at rest, where there is nothing to
  integrate: what one communication step costs the FMU and its host (us per step).
* ``release``: the motions that make an arm highly flexible. The plant FMU with its defaults,
  2 links, second-order, link 1 released from a uniform bend of 0.02 rad per spring (0.32 rad
  at the tip of 16 bars, 1.28 at 64) and of 0.005 rad, link 2 straight, so that the hubs slide;
  friction on and off; beside them the small bend of ``plant`` (both links, tip rotation 5e-3
  rad, friction on) over the same time; communication step 1e-3 s, the first 0.2 s. For each
  case: the FMU's wall time per simulated second of the stepping, and for the release from 0.02
  rad per spring with the friction on, whether it meets its target (:data:`RELEASE_TARGETS`,
  s per simulated s on a quiet machine); the work of the same integration in the plant
  library (right-hand sides, steps, rejected steps, Newton iterations and failures, Jacobians
  and factorizations per simulated second: ``PlantSimulator.stats``); and its accuracy, the
  largest distance of the last tip from the same FMU run at tolerance ``--release-ref-tolerance``
  (1e-10) relative to the tip's swing (target 1e-3). That reference run must complete (no
  fmi2Discard); its wall time is reported too. ``--release-tolerance`` times the cases at
  another FMU tolerance (the targets are judged at the default only).
* ``mujoco``: the same chain in MuJoCo and in the plant library (paper discretization, the
  exact mapping of ``harness.verification.mujoco_chain``; friction off, Rayleigh damping on; a bend of
  1e-4 rad per spring at most, where MuJoCo's linear springs and the model's ``b sin(phi)``
  agree to 2e-9), free vibration for 1 s with inputs exchanged every 1e-3 s. Accuracy is the
  largest distance of the last link's tip from a tight reference (the plant library with
  RADAU5 at rtol 1e-12) over the run, relative to the tip's swing (its largest excursion).
  Each engine at its cheapest setting that meets the accuracy:
  MuJoCo RK4 at its largest stable step (the largest of 1e-3/k s that stays finite, warning-free
  and within 1e-2 of the swing over the first 0.1 s), ``implicitfast`` at the largest step
  that meets 1e-3 of the swing; the plant library with ``auto`` at the fastest tolerance (of
  1e-4 .. 1e-10) that meets 1e-3, and at the one that meets 1e-6. Ratios are MuJoCo's time
  over ours.
* ``closed-loop``: the straight scenario through both FMUs, interface-gauss-seidel at 1e-2 s,
  second-order; wall time per simulated second of the whole run (FMUs loaded, master, checks)
  and the distance from a tight run (interface-gauss-seidel at 1e-3 s, tolerance ``--ref-tolerance``):
  max ``|phi_11|`` (relative) and the tips (m).
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from fmu_src.model import ArmModel
from fmu_src.parameters import ArmParameters
from fmu_src.plant import IntegrationError, PlantInputs, PlantSimulator

COMM = 1e-3  # s


def bend(n_links: int, n_segments: int, tip_rotation: float) -> np.ndarray:
    """Spring angles of a linear cantilever under a tip load, scaled to ``tip_rotation`` (rad)
    at each link's tip: ``phi_j`` proportional to the bending moment at spring ``j``."""
    s = (np.arange(n_segments) + 0.5) / n_segments
    shape = (1.0 - s) / np.sum(1.0 - s)
    return np.tile(tip_rotation * shape, (n_links, 1))


def fit_exponent(N, t) -> float:
    """Slope of log t over log N (least squares)."""
    return float(np.polyfit(np.log(np.asarray(N, float)), np.log(np.asarray(t, float)), 1)[0])


# ------------------------------------------------------------------ plant FMU alone
def plant_fmu(segments, stop_time: float = 1.0, build_dir=None) -> list:
    from harness.build import build_plant
    from harness.engine.fmu_instance import FMUInstance

    rows = []
    with tempfile.TemporaryDirectory(prefix="flexarm_scale_") as tmp:
        for N in segments:
            fmu = build_plant(2, N, "second-order", build_dir or tmp)
            phi0 = bend(2, N, SMALL_BEND)
            start = {f"phi0[{i + 1},{j + 1}]": float(phi0[i, j]) for i in range(2) for j in range(N)}
            with FMUInstance(fmu, "scale") as f:
                f.initialize(start)
                steps = int(round(stop_time / COMM))
                t0 = time.perf_counter()
                for _ in range(steps):
                    f.do_step(COMM)
                wall = time.perf_counter() - t0
                E = f.get(["E_kin", "E_el"])
            rows.append({"N": N, "s_per_s": wall / stop_time, "E_kin_J": float(E[0]), "E_el_J": float(E[1])})
            print(f"plant FMU 2x{N:<4d} second-order, defaults: {wall / stop_time:8.3f} s per simulated s", flush=True)
    return rows


def step_overhead(segments, n_steps: int = 2000, build_dir=None) -> list:
    """What a communication step costs when there is nothing to integrate: the plant FMU at
    rest (straight, hubs still, no input), its defaults, ``do_step(1e-3)`` and a read of the
    last tip, as in ``release``; microseconds per step of wall time and of this thread's CPU
    time (the FMU runs in it; what other processes take from the core is not in it), and the
    integrator's steps per communication step (from the plant library, the same integration)."""
    from harness.build import build_plant
    from harness.engine.fmu_instance import FMUInstance

    rows = []
    with tempfile.TemporaryDirectory(prefix="flexarm_overhead_") as tmp:
        for N in segments:
            fmu = build_plant(2, N, "second-order", build_dir or tmp)
            with FMUInstance(fmu, "overhead") as f:
                f.initialize({})
                for _ in range(20):
                    f.do_step(COMM)
                t0, c0 = time.perf_counter(), time.thread_time()
                for _ in range(n_steps):
                    f.do_step(COMM)
                    f.get(["x_tip[2]", "y_tip[2]"])
                us = (time.perf_counter() - t0) / n_steps * 1e6
                cpu_us = (time.thread_time() - c0) / n_steps * 1e6
            sim = PlantSimulator(ArmParameters(n_links=2, n_segments=N, discretization="second-order"))
            sim.reset()
            for _ in range(200):
                sim.advance(COMM, PlantInputs.zeros(2, N))
            steps = float(sim.stats[1]) / 200
            rows.append({"N": N, "us_per_step": us, "cpu_us_per_step": cpu_us, "integrator_steps_per_step": steps})
            print(f"plant FMU 2x{N:<4d} at rest: {us:7.1f} us per communication step of {COMM:g} s "
                  f"({cpu_us:.1f} us of CPU; {us * 1e-6 / COMM:.3f} s per simulated s; {steps:.2f} integrator steps "
                  f"each, {sim.method})", flush=True)
    return rows


# ------------------------------------------------------------------ large bends, sliding hubs
#: The cases of ``release``: (label, rad per spring of link 1 or None for the small bend of
#: ``plant`` on both links, friction on).
RELEASE_CASES = (("0.02 rad/spring", 0.02, True), ("0.02 rad/spring", 0.02, False),
                 ("0.005 rad/spring", 0.005, True), ("small bend", None, True))
#: Wall time per simulated second (quiet machine) the release from 0.02 rad per spring with the
#: friction on is to stay within, by bars per link.
RELEASE_TARGETS = {16: 0.15, 64: 0.8, 256: 5.0}
#: The small bend: tip rotation (rad) of each link's linear cantilever shape (as ``plant``).
SMALL_BEND = 5e-3


def release_phi0(N: int, per_spring) -> np.ndarray:
    """Spring angles (2, N) of a release case: link 1 bent ``per_spring`` rad at every spring
    and link 2 straight, or (``per_spring`` None) both links in the small bend of ``plant``."""
    if per_spring is None:
        return bend(2, N, SMALL_BEND)
    phi0 = np.zeros((2, N))
    phi0[0] = per_spring
    return phi0


def release_start(N: int, per_spring, friction: bool) -> dict:
    """FMU start values of :func:`release_phi0`; ``k_f`` 0 switches the friction off."""
    phi0 = release_phi0(N, per_spring)
    start = {f"phi0[{i + 1},{j + 1}]": float(phi0[i, j]) for i in range(2) for j in range(N) if phi0[i, j] != 0.0}
    if not friction:
        start.update({"k_f[1]": 0.0, "k_f[2]": 0.0})
    return start


def _fmu_release(fmu, start: dict, stop_time: float, tolerance=None):
    """Step the plant FMU; returns (wall s of the stepping, last tips (k, 2), error message or None)."""
    from harness.engine.fmu_instance import FMUError, FMUInstance

    start = dict(start)
    if tolerance is not None:
        start["tolerance"] = float(tolerance)
    tips = []
    with FMUInstance(fmu, "release") as f:
        f.initialize(start)
        names = ["x_tip[2]", "y_tip[2]"]
        tips.append(f.get(names))
        steps = int(round(stop_time / COMM))
        t0 = time.perf_counter()
        try:
            for _ in range(steps):
                f.do_step(COMM)
                tips.append(f.get(names))
        except FMUError as exc:
            return time.perf_counter() - t0, np.array(tips), str(exc)
        return time.perf_counter() - t0, np.array(tips), None


def _library_release(N: int, per_spring, friction: bool, stop_time: float, tolerance=None) -> tuple:
    """The same integration in the plant library with the FMU's defaults (or its relative
    ``tolerance``, absolute = tolerance / 100, as the FMU): (method, counts per s)."""
    from fmu_src import kernels

    rtol = 1e-8 if tolerance is None else float(tolerance)
    kw = {} if friction else {"k_f": [0.0, 0.0]}
    params = ArmParameters(n_links=2, n_segments=N, discretization="second-order", **kw)
    sim = PlantSimulator(params, rtol=rtol, atol=rtol / 100, method="auto")
    sim.reset(phi0=release_phi0(N, per_spring))
    u = PlantInputs.zeros(2, N)
    try:
        for _ in range(int(round(stop_time / COMM))):
            sim.advance(COMM, u)
    except IntegrationError as exc:  # the counts up to the failure, and why
        return f"{sim.method} (failed: {exc})", {k: float(v) / stop_time for k, v in zip(kernels.STATS, sim.stats)}
    return sim.method, {k: float(v) / stop_time for k, v in zip(kernels.STATS, sim.stats)}


def release(segments, stop_time: float = 0.2, ref_tolerance: float = 1e-10, build_dir=None, tolerance=None) -> list:
    """The release cases; ``tolerance`` (None: the FMU's default) is the timed runs' FMU
    ``tolerance``. The targets are for the FMU's defaults: at another tolerance they are not judged."""
    from harness.build import build_plant

    rows = []
    with tempfile.TemporaryDirectory(prefix="flexarm_release_") as tmp:
        for N in segments:
            fmu = build_plant(2, N, "second-order", build_dir or tmp)
            _fmu_release(fmu, release_start(N, 0.0, True), 2 * COMM)  # loads the compiled kernels
            for label, per_spring, friction in RELEASE_CASES:
                start = release_start(N, per_spring, friction)
                wall, tips, failed = _fmu_release(fmu, start, stop_time, tolerance)
                method, counts = _library_release(N, per_spring, friction, stop_time, tolerance)
                ref_wall, ref, ref_failed = _fmu_release(fmu, start, stop_time, ref_tolerance)
                err = _error(tips, ref) if failed is None and ref_failed is None else float("nan")
                target = RELEASE_TARGETS.get(N) if (per_spring, friction) == (0.02, True) and tolerance is None \
                    else None
                row = {"N": N, "case": label, "bend_rad_per_spring": per_spring, "friction": friction,
                       "tolerance": tolerance,
                       "s_per_s": wall / stop_time, "target_s_per_s": target, "failed": failed, "method": method,
                       "counts_per_s": counts, "tip_error_rel_swing": err, "ref_tolerance": ref_tolerance,
                       "ref_s_per_s": ref_wall / stop_time, "ref_failed": ref_failed}
                rows.append(row)
                c = counts
                goal = "" if target is None else (f" (target {target:g}: "
                                                  f"{'met' if row['s_per_s'] <= target else 'NOT met'})")
                at = "" if tolerance is None else f" at tolerance {tolerance:g}"
                print(f"release 2x{N:<4d} {label}, friction {'on ' if friction else 'off'}{at}: "
                      f"{row['s_per_s']:7.3f} s per simulated s{goal} ({method}; per simulated s: {c['rhs']:.0f} rhs, "
                      f"{c['steps']:.0f} steps, {c['rejected']:.0f} rejected, {c['newton_iterations']:.0f} Newton "
                      f"iterations, {c['newton_failures']:.0f} failed, {c['jacobians']:.0f} Jacobians, "
                      f"{c['factorizations']:.0f} factorizations); "
                      f"tip {err:.1e} of its swing from tolerance {ref_tolerance:g} "
                      f"({row['ref_s_per_s']:.3f} s per simulated s{', FAILED: ' + ref_failed if ref_failed else ''})"
                      f"{'; FAILED: ' + failed if failed else ''}", flush=True)
    return rows


# ------------------------------------------------------------------ MuJoCo against the library
def _tips_from(params: ArmParameters, theta, phi) -> np.ndarray:
    """Last link's tip (k, 2) from joint angles (k, n) and spring angles (k, n, N)."""
    m = ArmModel(params)
    return np.array([m.tip_positions(m.coordinates_from(th, ph))[-1] for th, ph in zip(theta, phi)])


def _library_run(params, phi0, stop_time, method, rtol):
    sim = PlantSimulator(params, rtol=rtol, atol=rtol * 1e-2, method=method, max_steps=10_000_000)
    sim.reset(phi0=phi0)
    u = PlantInputs.zeros(params.n_links, params.n_segments)
    n = int(round(stop_time / COMM))
    m = sim.model
    tips = [m.tip_positions(sim.q)[-1]]
    t0 = time.perf_counter()
    for _ in range(n):
        sim.advance(COMM, u)
        tips.append(m.tip_positions(sim.q)[-1])
    return time.perf_counter() - t0, np.array(tips)


def _mujoco_run(params, phi0, stop_time, integrator, timestep):
    import mujoco

    from harness.verification.mujoco_chain import mjcf

    n, N = params.n_links, params.n_segments
    xml = mjcf(n, N, "paper", L=params.L, EI=params.EI, m_link=params.m_link, c=params.c, m_hub=params.m_hub,
               J_hub=params.J_hub, m_payload=params.m_payload, J_payload=params.J_payload, timestep=timestep,
               integrator=integrator)
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    idx_theta = [model.joint(f"theta_{i + 1}").dofadr[0] for i in range(n)]
    idx_phi = [[model.joint(f"phi_{i + 1}_{j + 1}").dofadr[0] for j in range(N)] for i in range(n)]
    for i in range(n):
        for j in range(N):
            data.qpos[idx_phi[i][j]] = phi0[i, j]
    mujoco.mj_forward(model, data)
    sub = int(round(COMM / timestep))
    steps = int(round(stop_time / COMM))
    theta, phi = [], []

    def record():
        theta.append([data.qpos[k] for k in idx_theta])
        phi.append([[data.qpos[k] for k in row] for row in idx_phi])

    record()
    t0 = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, data, nstep=sub)
        record()
    wall = time.perf_counter() - t0
    warned = any(data.warning[k].number for k in range(len(data.warning)))
    tips = _tips_from(params, np.array(theta), np.array(phi))
    return wall, tips, warned


def _error(tips, ref) -> float:
    swing = np.max(np.linalg.norm(ref - ref[0], axis=1))
    k = min(len(tips), len(ref))
    if not np.all(np.isfinite(tips)):
        return float("inf")
    return float(np.max(np.linalg.norm(tips[:k] - ref[:k], axis=1)) / swing)


def mujoco_comparison(segments, stop_time: float = 1.0) -> list:
    rows = []
    divisors = [1, 2, 4, 5, 8, 10, 16, 20, 25, 32, 40, 50, 64, 80, 100, 125, 160, 200, 250, 320, 400, 500, 640,
                800, 1000, 1250, 1600, 2000, 2500, 3200, 4000]
    for N in segments:
        params = ArmParameters(n_links=2, n_segments=N, discretization="paper", k_f=[0.0, 0.0])
        phi0 = bend(2, N, 1e-4 * N / 2)  # the largest spring angle stays about 1e-4 rad
        t_ref, ref = _library_run(params, phi0, stop_time, "RADAU5", 1e-12)
        row = {"N": N, "reference_s": t_ref}
        # MuJoCo RK4: the largest stable step, probed over 0.1 s
        for d in divisors:
            h = COMM / d
            _, tips, warned = _mujoco_run(params, phi0, 0.1, "RK4", h)
            if not warned and _error(tips, ref[:len(tips)]) < 1e-2:
                break
        wall, tips, warned = _mujoco_run(params, phi0, stop_time, "RK4", h)
        row.update(rk4_step=h, rk4_s=wall, rk4_error=_error(tips, ref), rk4_warned=warned)
        # implicitfast: the largest step within 1e-3 of the swing
        row["implicitfast_step"] = None
        for d in divisors:
            h = COMM / d
            wall, tips, warned = _mujoco_run(params, phi0, stop_time, "implicitfast", h)
            err = _error(tips, ref)
            if not warned and err <= 1e-3:
                row.update(implicitfast_step=h, implicitfast_s=wall, implicitfast_error=err)
                break
            if wall > 600:
                break
        # ours: the fastest tolerance that meets 1e-3, and the one that meets 1e-6 (a looser
        # tolerance is not always faster: its steps can be cut by failed Newton iterations)
        trials = []
        for rtol in (1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10):
            wall, tips = _library_run(params, phi0, stop_time, "auto", rtol)
            trials.append((wall, rtol, _error(tips, ref)))
        row["ours_trials"] = trials
        for target in (1e-3, 1e-6):
            ok = [t for t in trials if t[2] <= target]
            if ok:
                wall, rtol, err = min(ok)
                row.update({f"ours_{target:g}_rtol": rtol, f"ours_{target:g}_s": wall, f"ours_{target:g}_error": err})
        rows.append(row)
        fast = row.get("implicitfast_s")
        print(f"2x{N:<4d} RK4 {row['rk4_step']:.3g} s: {row['rk4_s']:.3f} s (error {row['rk4_error']:.1e}); "
              f"implicitfast {row['implicitfast_step'] or float('nan'):.3g} s: {fast or float('nan'):.3f} s; "
              f"ours at 1e-3: {row.get('ours_0.001_s', float('nan')):.3f} s (rtol {row.get('ours_0.001_rtol')}), "
              f"at 1e-6: {row.get('ours_1e-06_s', float('nan')):.3f} s (rtol {row.get('ours_1e-06_rtol')}); "
              f"implicitfast / ours {(fast or float('nan')) / row.get('ours_0.001_s', float('nan')):.1f}, "
              f"RK4 / ours(1e-6) {row['rk4_s'] / row.get('ours_1e-06_s', float('nan')):.1f}", flush=True)
    return rows


# ------------------------------------------------------------------ closed loop
def closed_loop(segments, stop_time: float = 2.0, ref_tolerance: float = 1e-9) -> list:
    from harness.engine.master import read_results
    from harness.scenarios import run_scenario

    rows = []
    with tempfile.TemporaryDirectory(prefix="flexarm_scale_cl_") as tmp:
        for N in segments:
            common = dict(coupling="interface-gauss-seidel", n_segments=N, discretization="second-order",
                          stop_time=stop_time, build_dir=Path(tmp) / "fmus", figures=False)
            # build and load once outside the timing
            run_scenario("straight", Path(tmp) / f"warm{N}", step=1e-2, **{**common, "stop_time": 0.02})
            s = run_scenario("straight", Path(tmp) / f"run{N}", step=1e-2, **common)
            ref = run_scenario("straight", Path(tmp) / f"ref{N}", step=1e-3, output_interval=1e-2,
                               tolerance=ref_tolerance, **common)
            a, b = read_results(Path(tmp) / f"run{N}" / "results.csv"), read_results(Path(tmp) / f"ref{N}" / "results.csv")
            dist = max(float(np.max(np.hypot(a[f"plant.x_tip[{i}]"] - b[f"plant.x_tip[{i}]"],
                                             a[f"plant.y_tip[{i}]"] - b[f"plant.y_tip[{i}]"]))) for i in (1, 2))
            phi, phi_ref = s["max_abs_phi_deg"]["phi[1,1]"], ref["max_abs_phi_deg"]["phi[1,1]"]
            row = {"N": N, "s_per_s": s["run_time_s"] / stop_time, "tip_distance_m": dist,
                   "phi_11_rel_error": (phi - phi_ref) / phi_ref, "max_abs_phi_11_deg": phi,
                   "max_tip_error_m": max(s["max_tip_error_m"].values())}
            rows.append(row)
            print(f"closed loop 2x{N:<3d} second-order, interface-gauss-seidel 1e-2 s: {row['s_per_s']:.3f} s per "
                  f"simulated s; tip {dist:.2e} m, |phi_11| {row['phi_11_rel_error']:+.1e} from the 1e-3 s run",
                  flush=True)
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", nargs="*", default=["plant", "release", "mujoco", "closed-loop"],
                    choices=["plant", "overhead", "release", "mujoco", "closed-loop"])
    ap.add_argument("--segments", nargs="*", type=int, default=None)
    ap.add_argument("--json", default=None, help="write the rows here")
    ap.add_argument("--ref-tolerance", type=float, default=1e-9,
                    help="plant tolerance of the closed loop's 1e-3 s reference run (default 1e-9)")
    ap.add_argument("--release-ref-tolerance", type=float, default=1e-10,
                    help="FMU tolerance of the release cases' reference run (default 1e-10)")
    ap.add_argument("--release-time", type=float, default=0.2, help="simulated s of each release case (0.2)")
    ap.add_argument("--release-tolerance", type=float, default=None,
                    help="FMU tolerance of the timed release runs (default: the FMU's own, 1e-8); the targets "
                         "are judged at the default only")
    args = ap.parse_args()
    out = {}
    if "plant" in args.part:
        seg = args.segments or [4, 8, 16, 32, 64, 128, 256]
        out["plant"] = plant_fmu(seg)
        big = [r for r in out["plant"] if r["N"] >= 16]
        if len(big) >= 2:
            k = fit_exponent([r["N"] for r in big], [r["s_per_s"] for r in big])
            out["plant_exponent"] = k
            print(f"plant FMU: growth exponent over N = {big[0]['N']}..{big[-1]['N']}: {k:.2f}")
    if "overhead" in args.part:
        out["overhead"] = step_overhead(args.segments or [4, 16, 64])
    if "release" in args.part:
        out["release"] = release(args.segments or [16, 64, 256], stop_time=args.release_time,
                                 ref_tolerance=args.release_ref_tolerance, tolerance=args.release_tolerance)
    if "mujoco" in args.part:
        out["mujoco"] = mujoco_comparison(args.segments or [4, 16, 32, 64])
    if "closed-loop" in args.part:
        out["closed_loop"] = closed_loop(args.segments or [4, 8, 16, 32, 64], ref_tolerance=args.ref_tolerance)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=float))


if __name__ == "__main__":
    main()
