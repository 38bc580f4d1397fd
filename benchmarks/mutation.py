"""Mutation score: does the verification catch physics errors that keep the energy books balanced?

    python benchmarks/mutation.py [--only NAME ...] [--no-verify | --no-tests] [--timeout 1800] [--logs DIR]
                                  [--cold-cache]

Each mutation changes the physics in a copy of the project's tracked files (every copy of the law
in question: the numpy model and the compiled kernels alike, so that no test comparing the two
catches it for free), checks that the copy is what gets imported (``fmu_src`` and ``harness`` are
loaded from the copy, which also goes into the FMUs the tests build), then runs the test suite,
``python -m pytest -q -x``, and ``flexarm verify --quick`` on it. Prints, per mutation, whether
each caught it and the first test or the checks that failed. The unmutated copy runs first and
must pass both. Exit code 1 if a mutation survives the test suite or verify. A run that takes longer
than ``--timeout`` is killed with every process it started and counts as not passed (see its log:
a timeout is not a caught error). Each run's wall and processor seconds and the load average are
printed; with ``--logs`` each run's output is kept.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: name -> [(file, text, replacement)]; each text must occur exactly once in its file.
MUTATIONS = {
    "Rayleigh damping x 2": [
        ("fmu_src/model.py", "self.spring_c = p.spring_damping().ravel()", "self.spring_c = 2.0 * p.spring_damping().ravel()")],
    "Stribeck exponent exp(-|v/v_s|)": [
        ("fmu_src/friction.py", "return tau_C + (tau_S - tau_C) * np.exp(-(dtheta / v_s) ** 2)",
         "return tau_C + (tau_S - tau_C) * np.exp(-np.abs(dtheta / v_s))"),
        ("fmu_src/friction.py", "tau_L = tau_C[i] + (tau_S[i] - tau_C[i]) * math.exp(-(v / v_s[i]) ** 2)",
         "tau_L = tau_C[i] + (tau_S[i] - tau_C[i]) * math.exp(-abs(v / v_s[i]))"),
        ("fmu_src/kernels/dynamics.py", "tau_L = tau_C[i] + (tau_S[i] - tau_C[i]) * math.exp(-(v / v_s[i]) ** 2)",
         "tau_L = tau_C[i] + (tau_S[i] - tau_C[i]) * math.exp(-abs(v / v_s[i]))"),
        # and the implicit integrators' Jacobian of it
        ("fmu_src/kernels/newton.py", "e = math.exp(-(v / v_s[i]) ** 2)", "e = math.exp(-abs(v / v_s[i]))"),
        ("fmu_src/kernels/newton.py", "dtau_L = (tau_S[i] - tau_C[i]) * e * (-2.0 * v / (v_s[i] * v_s[i]))",
         "dtau_L = (tau_S[i] - tau_C[i]) * e * (-math.copysign(1.0, v) / v_s[i])")],
    "friction acting with the wrong sign": [
        ("fmu_src/plant.py", "u.F_tip, -tau_f, f)", "u.F_tip, tau_f, f)"),
        ("fmu_src/kernels/dynamics.py", "joint = tau[i] - y[2 * nq + i]", "joint = tau[i] + y[2 * nq + i]")],
    "friction stiffness k_f x 10": [
        ("fmu_src/parameters.py", "        self.validate()\n\n    # ------------------------------------------------------------------ checks",
         "        self.validate()\n        self.k_f = 10.0 * self.k_f\n\n    # ---------------------------------------------------------- checks")],
    "spring stiffness x 1.02": [
        ("fmu_src/parameters.py", "            b[:, 0] *= 2.0\n        return b", "            b[:, 0] *= 2.0\n        return 1.02 * b")],
    "second-order root spring 1.5 b instead of 2 b": [
        ("fmu_src/parameters.py", "            b[:, 0] *= 2.0\n        return b", "            b[:, 0] *= 1.5\n        return b")],
    "tip-frame weight w = 1/2 (linear slope extrapolation)": [
        ("fmu_src/model.py", "TIP_EXTRAPOLATION = float(np.sqrt(1.5) - 1.0)", "TIP_EXTRAPOLATION = 0.5")],
    "end points lumped with a full share of the link mass": [
        ("fmu_src/model.py", "w[0] = w[-1] = 0.5", "w[0] = w[-1] = 1.0")],
    "payload inertia x 2": [
        ("fmu_src/model.py", "Mc += p.J_payload * np.outer(w, w)", "Mc += 2.0 * p.J_payload * np.outer(w, w)"),
        ("fmu_src/kernels/data.py", "rot[nb - 1] += params.J_payload", "rot[nb - 1] += 2.0 * params.J_payload"),
        ("fmu_src/kernels/data.py", "payload_sm = float(params.J_payload)", "payload_sm = 2.0 * float(params.J_payload)")],
    "gravity along +Y0": [
        ("fmu_src/model.py", "Qz[self.n_links:] = -g * self._lS * np.cos(beta)", "Qz[self.n_links:] = g * self._lS * np.cos(beta)"),
        ("fmu_src/model.py", "return float(g * self._lS @ np.sin(beta))", "return float(-g * self._lS @ np.sin(beta))"),
        ("fmu_src/model.py", "rhs[n:] -= g * self._lS * c", "rhs[n:] += g * self._lS * c"),
        ("fmu_src/kernels/chain.py", "fy = ext[k, 1] - m * gravity", "fy = ext[k, 1] + m * gravity"),
        ("fmu_src/kernels/ledger.py", "E_grav += gravity * lS[m] * s", "E_grav -= gravity * lS[m] * s")],
    "control damper with the wrong sign": [
        ("fmu_src/controller.py", "f = -self.Kc[:, None] * e - self.Cc[:, None] * v", "f = -self.Kc[:, None] * e + self.Cc[:, None] * v"),
        ("fmu_src/kernels/control_law.py", "f[i, 0] = -Kc[i] * ex - Cc[i] * rx", "f[i, 0] = -Kc[i] * ex + Cc[i] * rx"),
        ("fmu_src/kernels/control_law.py", "f[i, 1] = -Kc[i] * ey - Cc[i] * ry", "f[i, 1] = -Kc[i] * ey + Cc[i] * ry")],
    "Kc x 1.05 inside the control law only": [
        ("fmu_src/controller.py", "return 0.5 * float(self.Kc @ np.sum(e * e, axis=1))",
         "return 0.5 * 1.05 * float(self.Kc @ np.sum(e * e, axis=1))"),
        ("fmu_src/controller.py", "f = -self.Kc[:, None] * e - self.Cc[:, None] * v", "f = -1.05 * self.Kc[:, None] * e - self.Cc[:, None] * v"),
        ("fmu_src/controller.py", "U_c=0.5 * float(self.Kc @ np.sum(e * e, axis=1)),", "U_c=0.5 * 1.05 * float(self.Kc @ np.sum(e * e, axis=1)),"),
        ("fmu_src/controller.py", "self.Kc, self.Cc, Q, M, f)", "1.05 * self.Kc, self.Cc, Q, M, f)")],
    "motion law of eq. 17 replaced by the 7th-order one": [
        ("fmu_src/trajectory.py", "_S = np.polynomial.Polynomial([0, 0, 0, 0, 0, 126, -420, 540, -315, 70])",
         "_S = np.polynomial.Polynomial([0, 0, 0, 0, 35, -84, 70, -20])"),
        ("fmu_src/trajectory.py", "s = x4 * x * (126.0 + x * (-420.0 + x * (540.0 + x * (-315.0 + x * 70.0))))",
         "s = x4 * (35.0 + x * (-84.0 + x * (70.0 - 20.0 * x)))"),
        ("fmu_src/trajectory.py", "ds = x4 * (630.0 + x * (-2520.0 + x * (3780.0 + x * (-2520.0 + x * 630.0))))",
         "ds = x * x * x * (140.0 + x * (-420.0 + x * (420.0 - 140.0 * x)))"),
        ("fmu_src/trajectory.py", "d2s = x ** 3 * (2520.0 + x * (-12600.0 + x * (22680.0 + x * (-17640.0 + x * 5040.0))))",
         "d2s = x ** 2 * (420.0 + x * (-1680.0 + x * (2100.0 - 840.0 * x)))")],
    # ---- per-link parameters: link 2's value read from link 1 (every copy reads the one source)
    "link 2's Rayleigh damping c read from link 1": [
        ("fmu_src/parameters.py", "c = np.repeat(self.c[:, None], self.n_segments, axis=1)",
         "c = np.repeat(np.full_like(self.c, self.c[0])[:, None], self.n_segments, axis=1)")],
    "link 2's EI read from link 1": [
        ("fmu_src/parameters.py", "b = np.repeat((self.EI / self.eta)[:, None], self.n_segments, axis=1)",
         "b = np.repeat((self.EI[0] / self.eta)[:, None], self.n_segments, axis=1)")],
    "link 2's m_link read from link 1": [
        ("fmu_src/model.py", "mu[i * N:(i + 1) * N + 1] += p.m_link[i] / N * w", "mu[i * N:(i + 1) * N + 1] += p.m_link[0] / N * w")],
    "hub 2's m_hub read from hub 1": [
        ("fmu_src/model.py", "mu[i * N] += p.m_hub[i]", "mu[i * N] += p.m_hub[0]")],
    "hub 2's J_hub read from hub 1": [
        ("fmu_src/model.py", "Mc[np.arange(n), np.arange(n)] = p.J_hub", "Mc[np.arange(n), np.arange(n)] = p.J_hub[0]"),
        ("fmu_src/kernels/data.py", "rot[h] = params.J_hub[i]", "rot[h] = params.J_hub[0]")],
    # ---- the controller and the trajectory, the books balanced (U_c, the powers and the interface
    # springs all take the changed gains; the monolithic reference shares them)
    "control damper gain Cc x 1.1 (books balanced)": [
        ("fmu_src/controller.py", 'self.Cc = self._check("Cc", Cc, n, strict=False)',
         'self.Cc = 1.1 * self._check("Cc", Cc, n, strict=False)')],
    "virtual stiffness Kc x 1.1 (books balanced)": [
        ("fmu_src/controller.py", 'self.Kc = self._check("Kc", Kc, n, strict=True)',
         'self.Kc = 1.1 * self._check("Kc", Kc, n, strict=True)')],
    "link 2's Kc read from link 1 (books balanced)": [
        ("fmu_src/controller.py", 'self.Kc = self._check("Kc", Kc, n, strict=True)',
         'self.Kc = np.full(n, self._check("Kc", Kc, n, strict=True)[0])')],
    "motion law's time scaled by 1.01": [
        ("fmu_src/trajectory.py", "        self.theta_hold = th\n",
         "        self.theta_hold = th\n        self.T_task = self.T_task / 1.01\n")],
    # ---- friction levels, in every copy of eq. 12 (numpy, the scalar loop, the compiled right-hand
    # side and its Jacobian)
    "Coulomb level tau_C x 0.9": [
        ("fmu_src/friction.py", "return tau_C + (tau_S - tau_C) * np.exp(-(dtheta / v_s) ** 2)",
         "return 0.9 * tau_C + (tau_S - 0.9 * tau_C) * np.exp(-(dtheta / v_s) ** 2)"),
        ("fmu_src/friction.py", "tau_L = tau_C[i] + (tau_S[i] - tau_C[i]) * math.exp(-(v / v_s[i]) ** 2)",
         "tau_L = 0.9 * tau_C[i] + (tau_S[i] - 0.9 * tau_C[i]) * math.exp(-(v / v_s[i]) ** 2)"),
        ("fmu_src/kernels/dynamics.py", "tau_L = tau_C[i] + (tau_S[i] - tau_C[i]) * math.exp(-(v / v_s[i]) ** 2)",
         "tau_L = 0.9 * tau_C[i] + (tau_S[i] - 0.9 * tau_C[i]) * math.exp(-(v / v_s[i]) ** 2)"),
        ("fmu_src/kernels/newton.py", "tau_L = tau_C[i] + (tau_S[i] - tau_C[i]) * e\n",
         "tau_L = 0.9 * tau_C[i] + (tau_S[i] - 0.9 * tau_C[i]) * e\n"),
        ("fmu_src/kernels/newton.py", "dtau_L = (tau_S[i] - tau_C[i]) * e * (", "dtau_L = (tau_S[i] - 0.9 * tau_C[i]) * e * (")],
    "static level tau_S x 1.1": [
        ("fmu_src/friction.py", "return tau_C + (tau_S - tau_C) * np.exp(-(dtheta / v_s) ** 2)",
         "return tau_C + (1.1 * tau_S - tau_C) * np.exp(-(dtheta / v_s) ** 2)"),
        ("fmu_src/friction.py", "tau_L = tau_C[i] + (tau_S[i] - tau_C[i]) * math.exp(-(v / v_s[i]) ** 2)",
         "tau_L = tau_C[i] + (1.1 * tau_S[i] - tau_C[i]) * math.exp(-(v / v_s[i]) ** 2)"),
        ("fmu_src/kernels/dynamics.py", "tau_L = tau_C[i] + (tau_S[i] - tau_C[i]) * math.exp(-(v / v_s[i]) ** 2)",
         "tau_L = tau_C[i] + (1.1 * tau_S[i] - tau_C[i]) * math.exp(-(v / v_s[i]) ** 2)"),
        ("fmu_src/kernels/newton.py", "tau_L = tau_C[i] + (tau_S[i] - tau_C[i]) * e\n",
         "tau_L = tau_C[i] + (1.1 * tau_S[i] - tau_C[i]) * e\n"),
        ("fmu_src/kernels/newton.py", "dtau_L = (tau_S[i] - tau_C[i]) * e * (", "dtau_L = (1.1 * tau_S[i] - tau_C[i]) * e * (")],
    # ---- inertia placement
    "hub mass placed at the first bar's end instead of the joint": [
        ("fmu_src/model.py", "mu[i * N] += p.m_hub[i]", "mu[i * N + 1] += p.m_hub[i]")],
    "payload mass placed one bar inboard of the tip": [
        ("fmu_src/model.py", "mu[B] += p.m_payload", "mu[B - 1] += p.m_payload")],
}

#: Sign errors in the comparators' laws (``--comparators``): ``flexarm verify`` checks the plant and the
#: energy-based law, so these run against :data:`COMPARATOR_TESTS` only, the laws' closed-form checks.
COMPARATOR_MUTATIONS = {
    "joint PD damping with the wrong sign": [
        ("fmu_src/joint_control.py", "return self.Kp * (ref[0] - theta) + self.Kd * (ref[1] - dtheta)",
         "return self.Kp * (ref[0] - theta) + self.Kd * (dtheta - ref[1])")],
    "joint PD stiffness with the wrong sign": [
        ("fmu_src/joint_control.py", "return self.Kp * (ref[0] - theta) + self.Kd * (ref[1] - dtheta)",
         "return self.Kp * (theta - ref[0]) + self.Kd * (ref[1] - dtheta)")],
    "computed torque's position feedback with the wrong sign": [
        ("fmu_src/joint_control.py", "a = ref[2] + self.Kd * (ref[1] - dtheta) + self.Kp * (ref[0] - theta)",
         "a = ref[2] + self.Kd * (ref[1] - dtheta) + self.Kp * (theta - ref[0])")],
    "computed torque's feed-forward acceleration with the wrong sign": [
        ("fmu_src/joint_control.py", "a = ref[2] + self.Kd * (ref[1] - dtheta) + self.Kp * (ref[0] - theta)",
         "a = -ref[2] + self.Kd * (ref[1] - dtheta) + self.Kp * (ref[0] - theta)")],
    "composite fast stabilizer with the wrong sign": [
        ("fmu_src/joint_control.py", "self.K1 @ (z_s - z)", "self.K1 @ (z - z_s)")],
    "composite slow-manifold spring torques with the wrong sign": [
        ("fmu_src/joint_control.py", "return -cols[n:] @ acc - nt[n:]", "return cols[n:] @ acc - nt[n:]")],
    "ZV shaper's second impulse with the wrong sign": [
        ("fmu_src/shaping.py", "return np.array([1.0, K]) / (1.0 + K), np.array([0.0, half])",
         "return np.array([1.0, -K]) / (1.0 - K), np.array([0.0, half])")],
    "ZVD shaper's middle impulse with the wrong sign": [
        ("fmu_src/shaping.py", "return np.array([1.0, 2.0 * K, K * K]) / (1.0 + K) ** 2",
         "return np.array([1.0, -2.0 * K, K * K]) / (1.0 - K) ** 2")],
}


def tracked_copy(dest: Path) -> Path:
    """The project's files (tracked, and new ones not ignored; as in the working tree) copied to ``dest``."""
    files = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                           capture_output=True, text=True, check=True).stdout
    for rel in filter(None, files.split("\0")):
        src = ROOT / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)
    return dest


def mutate(copy: Path, edits) -> None:
    for rel, old, new in edits:
        path = copy / rel
        text = path.read_text()
        n = text.count(old)
        if n != 1:
            raise SystemExit(f"mutation text occurs {n} times in {rel} (must be once): {old!r}")
        path.write_text(text.replace(old, new))


def env_for(copy: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(copy), PYTHONDONTWRITEBYTECODE="1")
    env.pop("FLEXARM_COMPILED", None)
    return env


def imported_from(copy: Path, env) -> None:
    """Fail unless ``fmu_src`` and ``harness`` are imported from the copy."""
    probe = "import fmu_src, harness, json; print(json.dumps([fmu_src.__file__, harness.__file__]))"
    out = subprocess.run([sys.executable, "-c", probe], cwd=copy, env=env, capture_output=True, text=True, check=True)
    for path in json.loads(out.stdout):
        if not Path(path).resolve().is_relative_to(copy.resolve()):
            raise SystemExit(f"the copy is not what gets imported: {path}")


#: The processor time (s) of the last :func:`run_group` and its waited-for descendants.
LAST_CPU_S = [0.0]


def run_group(cmd, cwd, env, timeout: float, log: Path | None = None):
    """``(returncode, stdout, stderr)`` of ``cmd`` in its own process group, or ``None`` when it ran
    longer than ``timeout`` seconds; then the whole group is killed (a verification's worker processes
    and the FMUs' would otherwise go on computing, and writing into the copy). Both outputs go to
    ``log`` if given."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
        rc = proc.returncode
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        rc = None
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    # the processor time of the run and of the processes it waited for: on a shared machine the
    # wall time says more about the others' load than about the run
    LAST_CPU_S[0] = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if log is not None:
        log.parent.mkdir(parents=True, exist_ok=True)
        log.write_text(f"$ {' '.join(map(str, cmd))}\n# exit {'timed out after %g s' % timeout if rc is None else rc}"
                       f"; processor time {LAST_CPU_S[0]:.1f} s\n# stdout\n{out}\n# stderr\n{err}\n")
    return None if rc is None else (rc, out, err)


def run_tests(copy: Path, env, timeout: float, log: Path | None = None) -> tuple[bool, str, float]:
    """``(passed, first failure, seconds)`` of ``python -m pytest -q -x`` in the copy."""
    t0 = time.perf_counter()
    r = run_group([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider"], copy, env, timeout, log)
    if r is None:
        return False, f"timed out after {timeout:g} s", time.perf_counter() - t0
    rc, out, _ = r
    failed = re.findall(r"^(?:FAILED|ERROR) (\S+)", out, re.M)
    lines = out.strip().splitlines() or ["(no output)"]
    return rc == 0, (failed[0] if failed else lines[-1][:200]), time.perf_counter() - t0


#: The tests written against independent references (closed forms, MuJoCo, sympy, the paper's
#: law from scratch, the paper's results): ``--focused`` says which of them catch a mutation.
COMPARATOR_TESTS = ["tests/test_joint_control.py", "tests/test_controller_fmus.py"]

FOCUSED = ["tests/test_dissipation.py", "tests/test_mujoco.py", "tests/test_controller_reference.py",
           "tests/test_equations_symbolic.py", "tests/test_discretization.py", "tests/test_trajectory.py",
           "tests/test_paper_scenarios.py", "tests/test_linear.py", "tests/test_controller.py",
           "tests/test_friction.py", "tests/test_references.py"]


def run_focused(copy: Path, env, timeout: float) -> list:
    """The tests of :data:`FOCUSED` that fail in the copy (all of them run)."""
    r = run_group([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *FOCUSED], copy, env, timeout)
    if r is None:
        return ["timed out"]
    return re.findall(r"^(?:FAILED|ERROR) (\S+)", r[1], re.M)


def run_verify(copy: Path, env, timeout: float, log: Path | None = None) -> tuple[bool, list, float]:
    """``(passed, failed checks, seconds)`` of ``flexarm verify --quick`` in the copy (its progress,
    the time of each section, goes to ``log``)."""
    t0 = time.perf_counter()
    out = copy / "verify_out"
    if run_group([sys.executable, "-m", "harness.cli", "verify", "--quick", "--out", str(out)], copy, env, timeout,
                 log) is None:
        return False, ["timed out"], time.perf_counter() - t0
    try:
        summary = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        return False, ["no summary.json (verify crashed)"], time.perf_counter() - t0
    failed = [c["name"] for c in summary["checks"] if c["passed"] is False]  # None: not applicable
    return summary["passed"], failed, time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", help="names (or parts of names) of the mutations to run")
    ap.add_argument("--no-verify", action="store_true", help="the test suite only")
    ap.add_argument("--no-tests", action="store_true", help="flexarm verify --quick only")
    ap.add_argument("--timeout", type=float, default=1800.0, help="per run, s")
    ap.add_argument("--skip-baseline", action="store_true")
    ap.add_argument("--logs", type=Path, help="folder for each run's output (pytest's, verify's progress)")
    ap.add_argument("--cold-cache", action="store_true",
                    help="each run with an empty numba cache (NUMBA_CACHE_DIR), as a developer's first run of an error "
                         "never compiled before: every kernel compiles from scratch")
    ap.add_argument("--focused", action="store_true",
                    help="also run the tests against independent references without -x, and list those that fail")
    ap.add_argument("--comparators", action="store_true",
                    help="the comparators' sign errors (COMPARATOR_MUTATIONS) against COMPARATOR_TESTS only")
    args = ap.parse_args()
    if args.comparators:
        return run_comparators(args)
    if args.logs:
        args.logs.mkdir(parents=True, exist_ok=True)
    chosen = {k: v for k, v in MUTATIONS.items() if not args.only or any(o in k for o in args.only)}
    rows = []
    runs = ([("(none: the project as it is)", [])] if not args.skip_baseline else []) + list(chosen.items())
    for name, edits in runs:
        slug = re.sub(r"[^A-Za-z0-9]+", "_", name).strip("_")[:60]
        log = (lambda kind: args.logs / f"{slug}.{kind}.log") if args.logs else (lambda kind: None)  # noqa: E731
        load = os.getloadavg()[0]
        with tempfile.TemporaryDirectory(prefix="flexarm_mutant_", ignore_cleanup_errors=True) as tmp:
            copy = tracked_copy(Path(tmp) / "project")
            mutate(copy, edits)
            env = env_for(copy)
            if args.cold_cache:
                env["NUMBA_CACHE_DIR"] = str(Path(tmp) / "numba_cache")
            imported_from(copy, env)
            t_ok, t_first, t_s = (True, "", 0.0) if args.no_tests else run_tests(copy, env, args.timeout, log("pytest"))
            t_cpu = 0.0 if args.no_tests else LAST_CPU_S[0]
            v_ok, v_failed, v_s = (True, [], 0.0) if args.no_verify else run_verify(copy, env, args.timeout,
                                                                                   log("verify"))
            v_cpu = 0.0 if args.no_verify else LAST_CPU_S[0]
            focused = run_focused(copy, env, args.timeout) if args.focused else None
        # a run that timed out says nothing either way: it counts as not caught
        t_to, v_to = t_first.startswith("timed out"), v_failed == ["timed out"]
        rows.append({"mutation": name, "tests_pass": t_ok, "tests_timed_out": t_to, "verify_timed_out": v_to, "first_failure": "" if t_ok else t_first,
                     "verify_pass": v_ok, "verify_failed": v_failed, "tests_s": t_s, "verify_s": v_s,
                     "focused_failures": focused, "load_start": load, "load_end": os.getloadavg()[0],
                     "tests_cpu_s": t_cpu, "verify_cpu_s": v_cpu})
        r = rows[-1]
        if args.logs:
            with open(args.logs / "rows.jsonl", "a") as f:
                f.write(json.dumps(r) + "\n")
        def mark(ok, baseline, timed_out):
            if timed_out:
                return "TIMED OUT"
            return ("passes" if ok else "FAILS") if baseline else ("not caught" if ok else "caught")
        base = not edits
        print(("" if args.no_tests else f"{name}: tests {mark(t_ok, base, t_to)} ({t_s:.0f} s)"
               f"{'' if t_ok else ': ' + r['first_failure']}; ") + (f"{name}: " if args.no_tests else "")
              + ("" if args.no_verify else f"verify --quick {mark(v_ok, base, v_to)} ({v_s:.0f} s)"
                 + ("" if v_ok else f": {len(v_failed)} checks: " + " | ".join(v_failed[:4])))
              + ("" if focused is None else f"; independent-reference tests failing: {', '.join(focused) or 'none'}")
              + f" [load {r['load_start']:.1f} -> {r['load_end']:.1f}; processor s: tests {t_cpu:.0f}, verify {v_cpu:.0f}]",
              flush=True)
    print()
    print("| mutation | caught by `pytest -q -x` (first failing test) | caught by `flexarm verify --quick` "
          "(failed checks: the first) | verify s |")
    print("| --- | --- | --- | --- |")
    survivors = 0
    for r in rows:
        if r["mutation"].startswith("(none"):
            print(f"| {r['mutation']} | {'not run' if args.no_tests else 'all pass' if r['tests_pass'] else 'FAILS: ' + r['first_failure']} | "
                  f"{'all pass' if r['verify_pass'] else 'FAILS: ' + str(len(r['verify_failed']))} | {r['verify_s']:.0f} |")
            continue
        tsurv = not args.no_tests and (r["tests_pass"] or r["tests_timed_out"])
        survivors += tsurv
        vsurv = not args.no_verify and (r["verify_pass"] or r["verify_timed_out"])
        print(f"| {r['mutation']} | {'not run' if args.no_tests else 'NOT CAUGHT' + (' (timed out)' if r['tests_timed_out'] else '') if tsurv else 'yes: ' + r['first_failure']} | "
              + ("not run" if args.no_verify else ("NOT CAUGHT" + (" (timed out)" if r["verify_timed_out"] else "") if vsurv else
                                                  f"yes, {len(r['verify_failed'])}: {r['verify_failed'][0]}"))
              + f" | {r['verify_s']:.0f} |")
    mutants = [r for r in rows if not r["mutation"].startswith("(none")]
    if not args.no_tests:
        print(f"\nmutation score (test suite): {len(mutants) - survivors} of {len(mutants)} caught")
    v_survivors = 0 if args.no_verify else sum(r["verify_pass"] or r["verify_timed_out"] for r in mutants)
    if not args.no_verify:
        print(f"mutation score (flexarm verify --quick): {len(mutants) - v_survivors} of {len(mutants)} caught")
    return 1 if survivors or v_survivors else 0


def run_comparators(args) -> int:
    """Each of :data:`COMPARATOR_MUTATIONS` against :data:`COMPARATOR_TESTS`; 1 if one survives."""
    survivors = 0
    chosen = {k: v for k, v in COMPARATOR_MUTATIONS.items() if not args.only or any(o in k for o in args.only)}
    for name, edits in [("(none: the project as it is)", [])] + list(chosen.items()):
        with tempfile.TemporaryDirectory(prefix="flexarm_mutant_") as tmp:
            copy = tracked_copy(Path(tmp) / "project")
            mutate(copy, edits)
            env = env_for(copy)
            imported_from(copy, env)
            r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *COMPARATOR_TESTS],
                               cwd=copy, env=env, capture_output=True, text=True, timeout=args.timeout)
        failed = re.findall(r"^(?:FAILED|ERROR) (\S+)", r.stdout, re.M)
        if not edits:
            print(f"{name}: tests {'pass' if r.returncode == 0 else 'FAIL: ' + ', '.join(failed)}", flush=True)
            survivors += r.returncode != 0
            continue
        survivors += r.returncode == 0
        print(f"{name}: {'caught by ' + failed[0] if r.returncode else 'NOT CAUGHT'}", flush=True)
    return 1 if survivors else 0


if __name__ == "__main__":
    sys.exit(main())
