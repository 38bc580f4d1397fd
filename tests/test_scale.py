"""Many segments: the integrator ``auto`` picks, the BDF5 history in the FMU state, and a
freshly built FMU's first step in a new process (its kernels compiled at build time)."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fmu_src import kernels
from fmu_src.parameters import ArmParameters
from fmu_src.plant import (AUTO_EXPLICIT_RTOL, AUTO_EXPLICIT_STEP, AUTO_FRICTION_STEP, InterfaceSprings, PlantInputs,
                           PlantSimulator, choose_method, highest_rate)

BENCH = Path(__file__).resolve().parent.parent / "benchmarks"
needs_numba = pytest.mark.skipif(not kernels.AVAILABLE, reason="numba not available")


@pytest.mark.parametrize("n, N, disc", [(1, 3, "paper"), (2, 6, "second-order")])
def test_highest_rate_is_the_largest_eigenvalue_of_the_right_hand_sides_jacobian(n, N, disc):
    """Against a finite-difference Jacobian of the plant's own right-hand side (the q, dq block:
    at rest, friction adds no term there), so the linear algebra in ``highest_rate`` is checked
    against the dynamics the integrators see."""
    p = ArmParameters(n_links=n, n_segments=N, discretization=disc)
    sim = PlantSimulator(p, method="DOPRI5")
    sim.reset(theta0=np.linspace(0.3, -0.5, n))
    u = PlantInputs.zeros(n, N)
    nq = sim.n_q
    y0 = sim.y.copy()
    A = np.zeros((2 * nq, 2 * nq))
    for j in range(2 * nq):
        e = np.zeros_like(y0)
        e[j] = 1e-7
        A[:, j] = ((sim.rhs(0.0, y0 + e, u) - sim.rhs(0.0, y0 - e, u)) / 2e-7)[:2 * nq]
    expected = np.abs(np.linalg.eigvals(A)).max()
    assert highest_rate(sim.model, sim.q) == pytest.approx(expected, rel=1e-5)


@needs_numba
def test_auto_is_explicit_for_few_segments_and_bdf5_for_many():
    methods = {}
    for N in (4, 8, 16):
        sim = PlantSimulator(ArmParameters(n_links=2, n_segments=N, discretization="second-order"))
        assert sim.method is None and sim.requested_method == "auto"
        sim.advance(5e-5)  # the torque coupling's step
        methods[N] = sim.method
        sim.reset()
        assert sim.method is None  # chosen again at the next first step
    assert methods == {4: "DOPRI5", 8: "BDF5", 16: "BDF5"}
    # With the friction on, a communication step longer than a sliding friction state lets
    # DOPRI5 take goes to BDF5; without friction the chain alone decides.
    for k_f, expected in ((1000.0, "BDF5"), (0.0, "DOPRI5")):
        sim = PlantSimulator(ArmParameters(n_links=2, n_segments=4, discretization="second-order", k_f=[k_f, k_f]))
        sim.advance(1e-3)
        assert sim.method == expected, (k_f, sim.method)
    m4 = PlantSimulator(ArmParameters(n_links=2, n_segments=4)).model
    assert choose_method(m4, np.zeros(m4.n_q), True, step=AUTO_FRICTION_STEP) == "DOPRI5"
    assert choose_method(m4, np.zeros(m4.n_q), True, step=1.01 * AUTO_FRICTION_STEP) == "BDF5"
    assert choose_method(m4, np.zeros(m4.n_q), True) == "DOPRI5"  # step not known
    # The rule: an explicit step limit of 3.3 / |lambda|_max against AUTO_EXPLICIT_STEP.
    p4 = PlantSimulator(ArmParameters(n_links=2, n_segments=4)).model
    assert 3.3 / highest_rate(p4, np.zeros(p4.n_q)) > AUTO_EXPLICIT_STEP
    # Stiff interface springs at the tips make the same chain stiff.
    q = np.zeros(p4.n_q)
    assert choose_method(p4, q, True, np.full(2, 4e5), np.full(2, 1e3)) == "DOPRI5"  # the loop scenario's
    assert choose_method(p4, q, True, np.full(2, 4e5), np.full(2, 1e4)) == "BDF5"
    assert choose_method(p4, q, False, np.full(2, 4e5), np.full(2, 1e4)) == "LSODA"


@needs_numba
def test_auto_is_implicit_at_loose_tolerances_where_friction_sets_the_explicit_step():
    """Looser than AUTO_EXPLICIT_RTOL, DOPRI5's step is held by a sliding joint's friction state
    (relaxing at k_f |dtheta| / tau_L): loosening the tolerance buys it nothing, BDF5 a lot."""
    p = ArmParameters(n_links=2, n_segments=4, discretization="second-order")
    m = PlantSimulator(p).model
    q = np.zeros(m.n_q)
    assert choose_method(m, q, True, rtol=1e-8) == "DOPRI5"
    assert choose_method(m, q, True, rtol=AUTO_EXPLICIT_RTOL) == "BDF5"
    assert choose_method(m, q, False, rtol=AUTO_EXPLICIT_RTOL) == "LSODA"
    work = {}
    for method in ("auto", "DOPRI5"):
        sim = PlantSimulator(p, rtol=1e-5, atol=1e-7, method=method)
        sim.reset(dtheta0=[1.0, -1.5])  # the hubs sliding
        for _ in range(300):
            sim.advance(1e-3)
        work[method] = (sim.method, int(sim.stats[kernels.STATS.index("rhs")]))
    assert work["auto"][0] == "BDF5", work
    assert work["auto"][1] < 0.5 * work["DOPRI5"][1], work


@needs_numba
def test_auto_sees_the_interface_springs_of_the_first_step():
    p = ArmParameters(n_links=2, n_segments=4)
    itf = InterfaceSprings(np.full(2, 4e5), np.full(2, 1e4), 0.0, np.array([[0.5, 0.0], [1.0, 0.0]]),
                           np.zeros((2, 2)), np.zeros((2, 2)))
    sim = PlantSimulator(p)
    sim.advance(1e-3, PlantInputs(np.zeros(2), np.zeros((2, 4)), np.zeros(2), itf))
    assert sim.method == "BDF5"


@needs_numba
def test_bdf5_history_in_the_fmu_state_is_checked_before_anything_is_restored():
    from fmu_src.slaves.flexible_arm import FlexibleArmSlave

    class Arm2x4(FlexibleArmSlave):
        N_LINKS, N_SEGMENTS = 2, 4

    a = Arm2x4(instance_name="a")
    a.integrator = "BDF5"
    a.setup_experiment(0.0)
    a.enter_initialization_mode()
    a.exit_initialization_mode()
    for k in range(5):
        assert a.do_step(k * 1e-3, 1e-3)
    state = a._get_fmu_state()
    assert state["model"]["method"] == "BDF5" and state["model"]["history"][0] == 1.0
    before = json.dumps(state)
    for damage in ({1: 7.0}, {2: -1e-3}, {7: float("nan")}):
        bad = json.loads(before)
        for i, v in damage.items():
            bad["model"]["history"][i] = v
        a._set_fmu_state(bad)
        assert "integrator history" in a.log_queue[-1].msg, a.log_queue[-1].msg
        assert json.dumps(a._get_fmu_state()) == before
    bad = json.loads(before)
    bad["model"]["history"] = bad["model"]["history"][:-1]
    a._set_fmu_state(bad)
    assert "integrator history has" in a.log_queue[-1].msg
    # the state itself continues exactly
    y = []
    for restore in (False, True):
        if restore:
            a._set_fmu_state(json.loads(before))
        for k in range(5, 10):
            assert a.do_step(k * 1e-3, 1e-3)
        y.append(a.plant.y.copy())
    np.testing.assert_array_equal(y[0], y[1])


@needs_numba
@pytest.mark.parametrize("integrator", [None, "RADAU5"])
def test_a_fresh_fmus_first_step_in_a_new_process_is_fast(fmu_dir, integrator):
    """``flexarm build`` compiles the kernels into the cache the FMU's own copy loads from: a
    host's first fmi2DoStep loads machine code (without the cache it compiles, about 20 s)."""
    from harness.build import build_plant

    fmu = build_plant(2, 16, "second-order", fmu_dir)  # integrator auto: BDF5
    cmd = [sys.executable, str(BENCH / "first_step.py"), str(fmu), "--json", "--steps", "20"]
    if integrator:
        cmd += ["--integrator", integrator]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env={**os.environ})
    assert res.returncode == 0, res.stderr
    r = json.loads(res.stdout.strip().splitlines()[-1])
    assert r["first_step_s"] < 2.0, r


@needs_numba
def test_a_fresh_fmu_runs_its_cached_kernels_in_a_host_without_flexarm(plant_2x4):
    """numba's cached machine code names the module it was compiled in and imports it when it
    loads the code: the build compiles the FMU's own embedded copy (``fmu_src_<hash>``), so a
    host in which ``fmu_src`` cannot be imported at all (``-S``: not even the project's own
    install; only this interpreter's packages) instantiates the FMU and loads its kernels from
    the cache (a cache written by ``fmu_src`` itself made instantiation fail there: "No module
    named 'fmu_src'")."""
    packages = [p for p in sys.path if p and os.path.isdir(p) and not os.path.isdir(os.path.join(p, "fmu_src"))]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(packages)}
    probe = ("import sys, json, runpy\n"
             "try:\n    import fmu_src\nexcept ImportError:\n    pass\nelse:\n    sys.exit('fmu_src is importable')\n"
             f"sys.path.insert(0, {str(BENCH)!r})\n"
             "from first_step import first_step\n"
             "print(json.dumps(first_step(sys.argv[1], None, 20)))\n")
    res = subprocess.run([sys.executable, "-S", "-c", probe, str(plant_2x4)], capture_output=True, text=True,
                         timeout=120, env=env, cwd=os.path.dirname(str(plant_2x4)))
    assert res.returncode == 0, res.stderr[-2000:]
    r = json.loads(res.stdout.strip().splitlines()[-1])
    assert r["first_step_s"] < 2.0, r


def test_the_auto_choice_runs_its_eigenvalue_problem_on_one_blas_thread(monkeypatch):
    """A multi-threaded LAPACK whose second thread waits for a core the host keeps busy took
    1.7 s for the 64-bar problem (13 ms on one thread): the plant asks for one."""
    threadpoolctl = pytest.importorskip("threadpoolctl")
    seen = []
    eigvals = np.linalg.eigvals

    def spy(a):
        seen.append({d["num_threads"] for d in threadpoolctl.threadpool_info() if d["user_api"] == "blas"})
        return eigvals(a)

    monkeypatch.setattr(np.linalg, "eigvals", spy)
    p = ArmParameters(n_links=2, n_segments=8)
    assert highest_rate(PlantSimulator(p).model, np.zeros(2 * 9)) > 0
    assert seen and seen[0] == {1}, seen


def test_the_plants_first_step_leaves_the_hosts_environment_alone():
    """The auto choice's BLAS limit (threadpoolctl, which sets KMP_DUPLICATE_LIB_OK when it is
    imported) must not change the host's environment variables: in a fresh process."""
    code = ("import os; before = dict(os.environ)\n"
            "from fmu_src.parameters import ArmParameters\n"
            "from fmu_src.plant import PlantSimulator\n"
            "PlantSimulator(ArmParameters(n_links=2, n_segments=8)).advance(1e-3)\n"
            "changed = {k for k in set(before) | set(os.environ) if before.get(k) != os.environ.get(k)}\n"
            "print(sorted(changed))\n")
    env = {k: v for k, v in os.environ.items() if k != "KMP_DUPLICATE_LIB_OK"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", out.stdout


def _released(N, method, rtol, friction=True):
    """A 2 x N second-order arm whose link 1 is released from 0.02 rad at every spring."""
    kw = {} if friction else {"k_f": [0.0, 0.0]}
    p = ArmParameters(n_links=2, n_segments=N, discretization="second-order", **kw)
    sim = PlantSimulator(p, rtol=rtol, atol=rtol * 1e-2, method=method, max_steps=200_000)
    phi0 = np.zeros((2, N))
    phi0[0] = 0.02
    sim.reset(phi0=phi0)
    return sim


@needs_numba
def test_bdf5_starts_on_a_finely_divided_chain_released_from_a_large_bend():
    """At 2 x 256 bars released from 0.02 rad per spring (5 rad along the link), the initial step
    guess made for explicit methods follows the stiffest modes' second derivative and fell below
    the smallest step: BDF5 refused the first step. It must start, and agree with DOPRI5 at 1e-10
    (explicit, its steps about 3e-8 s on this chain) over the first 2e-5 s. A few seconds."""
    h = 2e-5
    sims = {m: _released(256, m, 1e-8 if m == "BDF5" else 1e-10) for m in ("BDF5", "DOPRI5")}
    y0 = sims["DOPRI5"].y.copy()
    for sim in sims.values():
        sim.advance(h)
    a, b = sims["BDF5"], sims["DOPRI5"]
    assert a.stats[kernels.STATS.index("steps")] > 0
    assert np.abs(b.y - y0)[b.n_q:2 * b.n_q].max() > 1.0  # it has moved: the comparison says something
    np.testing.assert_allclose(a.y[:2 * a.n_q], b.y[:2 * b.n_q], rtol=0, atol=1e-6 * np.abs(b.y[:2 * b.n_q]).max())


@needs_numba
def test_bdf5_takes_one_newton_iteration_per_step_where_the_last_steps_contracted_fast():
    """On a large-bend release with the hubs sliding (2 x 16, friction on, 20 ms), Newton's first
    correction is judged by the rate the steps before showed: at most 1.8 right-hand sides per
    step (2.3 when every step took at least two iterations), at the same accuracy: the last tip
    within 1e-6 of its swing from RADAU5 at 1e-11."""
    sim, ref = _released(16, "BDF5", 1e-8), _released(16, "RADAU5", 1e-11)
    tip0 = sim.model.tip_positions(sim.q)[-1]
    err, swing = 0.0, 0.0
    for _ in range(20):
        sim.advance(1e-3)
        ref.advance(1e-3)
        t_ref = ref.model.tip_positions(ref.q)[-1]
        err = max(err, np.linalg.norm(sim.model.tip_positions(sim.q)[-1] - t_ref))
        swing = max(swing, np.linalg.norm(t_ref - tip0))
    st = dict(zip(kernels.STATS, sim.stats.tolist()))
    assert st["rhs"] / st["steps"] < 1.8, st
    assert err < 1e-6 * swing, (err, swing)
