"""``flexarm cosim`` on a system that is not ours and on ours.

Not ours: two FMUs written here with pythonfmu (a sine source and an integrator with a gain),
packaged with the project's SSP writer. The integrator holds its input over each step, so each
coupling has an exact discrete answer computed here with numpy, and both converge to the closed
form ``x0 + k A (1 - cos w t) / w``. Ours: the straight scenario's ``.ssp`` written by
``flexarm simulate`` runs through ``flexarm cosim`` to the same numbers as ``flexarm simulate``.
"""
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from harness.engine.master import read_results
from harness.engine.ssp import Connection, SystemDescription, write_ssp

ROOT = Path(__file__).resolve().parents[1]
FLEXARM = [sys.executable, "-m", "harness.cli"]

# pythonfmu 0.7.0 releases a slave module's dict once too often per instantiation: one more
# reference per execution of the module keeps it alive (the same fix as the project's own slaves).
_KEEP = 'import sys\nsys.__dict__.setdefault("_test_slave_dicts", []).append(globals())\n'

SOURCE = _KEEP + textwrap.dedent('''
    import math
    from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real


    class SineSource(Fmi2Slave):
        """y(t) = A sin(w t)."""

        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.A, self.w, self.y = 1.0, 2.0, 0.0
            self.register_variable(Real("A", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))
            self.register_variable(Real("w", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))
            self.register_variable(Real("y", causality=Fmi2Causality.output, initial=Fmi2Initial.exact))

        def exit_initialization_mode(self):
            self.y = 0.0

        def do_step(self, current_time, step_size):
            self.y = self.A * math.sin(self.w * (current_time + step_size))
            return True
''')

INTEGRATOR = _KEEP + textwrap.dedent('''
    from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real


    class GainIntegrator(Fmi2Slave):
        """dx/dt = k u, u held over each step; refuses a step (discard) once |x| > x_max."""

        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.k, self.x0, self.x_max, self.u, self.x = 1.0, 0.0, 1e300, 0.0, 0.0
            for name in ("k", "x0", "x_max"):
                self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                            variability=Fmi2Variability.fixed))
            self.register_variable(Real("u", causality=Fmi2Causality.input))
            self.register_variable(Real("x", causality=Fmi2Causality.output, initial=Fmi2Initial.exact))

        def exit_initialization_mode(self):
            self.x = self.x0

        def do_step(self, current_time, step_size):
            if abs(self.x) > self.x_max:
                self.log(f"x = {self.x} beyond x_max = {self.x_max}")
                return False
            self.x += self.k * step_size * self.u
            return True
''')


def flexarm(*args, timeout=300):
    return subprocess.run(FLEXARM + [str(a) for a in args], capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT)


@pytest.fixture(scope="module")
def foreign_ssp(tmp_path_factory):
    """The two FMUs built with pythonfmu and their system (A = 1, w = 2; k = 3, x0 = 0.5)."""
    from pythonfmu.builder import FmuBuilder

    d = tmp_path_factory.mktemp("foreign")
    fmus = {}
    for name, text in (("SineSource", SOURCE), ("GainIntegrator", INTEGRATOR)):
        (d / f"{name}.py").write_text(text)
        fmus[name] = FmuBuilder.build_FMU(d / f"{name}.py", dest=d)
    system = SystemDescription("SineIntegral", {"source": fmus["SineSource"], "integrator": fmus["GainIntegrator"]},
                               parameters={"source": {"A": 1.0, "w": 2.0}, "integrator": {"k": 3.0, "x0": 0.5}},
                               connections=[Connection("source", "y", "integrator", "u")], stop_time=1.0)
    return write_ssp(system, d / "SineIntegral.ssp")


def expected(coupling, h, n, A=1.0, w=2.0, k=3.0, x0=0.5):
    """The integrator's output at t = m h, m = 0..n: Gauss-Seidel holds u(t + h) (the source has
    stepped first), Jacobi u(t)."""
    t = h * np.arange(n + 1)
    u = A * np.sin(w * t)
    held = u[1:] if coupling == "gauss-seidel" else u[:-1]
    return t, x0 + k * h * np.concatenate([[0.0], np.cumsum(held)])


@pytest.mark.parametrize("coupling", ["gauss-seidel", "jacobi"])
def test_a_foreign_system_gives_the_exact_discrete_answer_and_the_closed_form(foreign_ssp, tmp_path, coupling):
    h, T = 1e-3, 1.0
    out = tmp_path / coupling
    r = flexarm("cosim", foreign_ssp, "--stop-time", T, "--step", h, "--coupling", coupling,
                "--set", "source.A=2", "--set", "integrator.k=0.5", "--output-interval", 0.01, "--out", out)
    assert r.returncode == 0, r.stderr
    assert "t = 1.0000 / 1 s" in r.stderr  # the progress display
    res = read_results(out / "results.csv")
    assert list(res.dtype.names) == ["time", "source.y", "integrator.x"]
    t, x = expected(coupling, h, 1000, A=2.0, k=0.5)
    np.testing.assert_allclose(res["time"], t[::10], atol=1e-12)
    np.testing.assert_allclose(res["integrator.x"], x[::10], rtol=0, atol=1e-12)
    np.testing.assert_allclose(res["source.y"], 2.0 * np.sin(2.0 * t[::10]), rtol=0, atol=1e-12)
    exact = 0.5 + 0.5 * 2.0 * (1 - np.cos(2.0 * res["time"])) / 2.0
    err = np.abs(res["integrator.x"] - exact).max()
    assert 1e-4 < err < 0.5 * 2.0 * h * T * 2.0  # first order: k A h per unit time at most
    s = json.loads((out / "summary.json").read_text())
    assert s["failed"] is False and s["steps"] == 1000 and s["rows"] == 101 and s["coupling"] == coupling
    assert s["settings"] == {"source": {"A": 2.0}, "integrator": {"k": 0.5}}
    assert s["components"]["integrator"]["model"] == "GainIntegrator"
    assert s["final"]["integrator.x"] == pytest.approx(x[-1], abs=1e-12)


def test_bad_input_is_one_line_and_exit_2(foreign_ssp, tmp_path, capsys):
    """Every case through ``harness.cli.main`` in this process (what ``python -m harness.cli`` runs
    and exits with; an escaped exception fails here as the traceback the command would print),
    then one of them and the package that is not one as commands of their own."""
    from harness.cli import main

    cases = {
        "unknown element": (["--set", "sink.k=1"], "no element 'sink'"),
        "unknown variable": (["--set", "integrator.gain=1"], "has no variable 'gain'"),
        "an output": (["--set", "integrator.x=1"], "not a parameter or input"),
        "not a number": (["--set", "source.A=abc"], "'abc' is not a finite number"),
        "not finite": (["--set", "source.A=nan"], "is not a finite number"),
        "no =": (["--set", "source.A"], "must be ELEMENT.NAME=VALUE"),
        "bad step": (["--step", "x"], "--step x: not a number"),
        "negative stop time": (["--stop-time", "-1"], "must be > 0"),
        "step not dividing the run": (["--step", "0.3"], "not a whole number of communication steps"),
        "interval not a multiple": (["--output-interval", "0.0015"], "output_interval"),
    }
    failures = []
    for case, (extra, text) in cases.items():
        args = ["--stop-time", "1", "--step", "1e-3", "--quiet", "--out", tmp_path / "bad"] + extra
        try:
            code = main(["cosim", str(foreign_ssp), *map(str, args)])
        except SystemExit as exc:  # what the command would exit with (the parser's own errors)
            code = exc.code
        err = capsys.readouterr().err
        lines = [ln for ln in err.splitlines() if ln.strip()]
        if not (code == 2 and len(lines) == 1 and lines[0].startswith("flexarm: error:") and text in lines[0]):
            failures.append(f"{case}: exit {code}: {err[-300:]}")
    extra, text = cases["unknown variable"]
    r = flexarm("cosim", foreign_ssp, "--stop-time", "1", "--step", "1e-3", "--quiet", "--out", tmp_path / "bad",
                *extra, timeout=120)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    if not (r.returncode == 2 and len(lines) == 1 and lines[0].startswith("flexarm: error:") and text in lines[0]):
        failures.append(f"unknown variable, as a command: exit {r.returncode}: {r.stderr[-300:]}")
    # a package that is not one is refused by the package reader
    (tmp_path / "junk.ssp").write_text("not a zip")
    r = flexarm("cosim", tmp_path / "junk.ssp", "--step", "1e-3", "--out", tmp_path / "bad")
    if not (r.returncode == 2 and "junk.ssp: not a readable zip archive" in r.stderr):
        failures.append(f"junk package: exit {r.returncode}: {r.stderr[-300:]}")
    assert not failures, "\n".join(failures)
    assert not (tmp_path / "bad" / "results.csv").exists()


def test_a_failing_run_exits_3_with_its_results_kept(foreign_ssp, tmp_path):
    """The integrator refuses the step after x passes x_max (x = 0.5 + 1.5 (1 - cos 2t) passes 1
    near t = 0.42 s): exit code 3, the rows up to the last good point in results.csv."""
    out = tmp_path / "fail"
    r = flexarm("cosim", foreign_ssp, "--step", "1e-3", "--set", "integrator.x_max=1", "--quiet", "--out", out)
    assert r.returncode == 3, r.stderr
    assert "integrator: fmi2DoStep at t = 0.4" in r.stderr and "returned discard" in r.stderr
    assert "kept in" in r.stderr and "Traceback" not in r.stderr
    res = read_results(out / "results.csv")
    assert 0.4 < res["time"][-1] < 0.45 and res["integrator.x"][-1] > 1.0
    s = json.loads((out / "summary.json").read_text())
    assert s["failed"] is True and s["interrupted"] is False and 0.4 < s["failed_at_s"] < 0.45


def test_our_system_runs_the_same_as_flexarm_simulate(tmp_path):
    """The .ssp that ``flexarm simulate straight`` writes, run by ``flexarm cosim`` at the same step:
    the same numbers, column by column, as the scenario's run (the same master)."""
    T, h = "0.004", "5e-5"
    sim = tmp_path / "simulate"
    r = flexarm("simulate", "straight", "--stop-time", T, "--step", h, "--output-interval", "1e-3", "--quiet",
                "--out", sim)
    assert r.returncode == 0, r.stderr
    out = tmp_path / "cosim"
    r = flexarm("cosim", sim / "fmus" / "FlexibleArmSystem_2x4.ssp", "--stop-time", T, "--step", h,
                "--output-interval", "1e-3", "--quiet", "--out", out)
    assert r.returncode == 0, r.stderr
    a, b = read_results(sim / "results.csv"), read_results(out / "results.csv")
    assert a.dtype.names == b.dtype.names and a.size == b.size == 5
    worst = max(float(np.abs(a[c] - b[c]).max()) for c in a.dtype.names)
    assert worst == 0.0, worst
    assert abs(b["plant.phi[1,1]"]).max() > 0  # the arm moved


@pytest.fixture(scope="module")
def straight_twins(tmp_path_factory):
    """The straight scenario's system written with the FMI 2.0 FMUs and with their FMI 3.0 twins,
    each from t = 0 and from t = 0.5 s (the SSP's default experiment): ``{(version, start): .ssp}``."""
    pytest.importorskip("pythonfmu3")
    from harness.build import build_system, write_system
    from harness.scenarios import make_scenario
    from harness.engine.ssp import read_ssp

    d = tmp_path_factory.mktemp("twins")
    p = make_scenario("straight").fmu_parameters()
    out = {}
    for v in (2, 3):
        paths = build_system(2, 4, "paper", d, fmi_version=v)
        out[v, 0.0] = write_system(paths["plant"], paths["controller"], 2, 4, d / f"straight{v}.ssp",
                                   p["plant"], p["controller"], stop_time=2.0)
        system = read_ssp(out[v, 0.0], d / f"read{v}")
        system.start_time = 0.5
        out[v, 0.5] = write_ssp(system, d / f"straight{v}_from_0.5.ssp")
    return out


@pytest.mark.parametrize("start, coupling", [(0.0, "gauss-seidel"), (0.5, "jacobi")])
def test_an_fmi3_system_runs_as_its_fmi2_twin(straight_twins, tmp_path, start, coupling):
    """``flexarm cosim`` on the straight scenario's system of FMI 3.0 FMUs: the same columns and the
    same numbers (to 1e-12) as the system of FMI 2.0 FMUs, with ``--set`` of array elements by their
    FMI 2.0 names, and from a start time other than 0 (which the controller's outputs depend on)."""
    res = {}
    for v in (2, 3):
        out = tmp_path / f"fmi{v}"
        r = flexarm("cosim", straight_twins[v, start], "--stop-time", start + 0.004, "--step", "5e-5",
                    "--coupling", coupling, "--set", "controller.Kc[2]=3e5", "--set", "plant.theta0[2]=1.2",
                    "--set", "plant.integrator=DOPRI5", "--output-interval", "1e-3", "--quiet", "--out", out)
        assert r.returncode == 0, r.stderr
        res[v] = read_results(out / "results.csv")
        s = json.loads((out / "summary.json").read_text())
        assert s["components"]["plant"]["fmi_version"] == f"{v}.0" and s["start_time"] == start
        assert s["settings"] == {"controller": {"Kc[2]": 3e5}, "plant": {"theta0[2]": 1.2, "integrator": "DOPRI5"}}
    a, b = res[2], res[3]
    assert a.dtype.names == b.dtype.names and a.size == b.size == 5 and "plant.phi[2,4]" in a.dtype.names
    np.testing.assert_allclose(b["time"], start + 1e-3 * np.arange(5), rtol=0, atol=1e-12)
    worst = max(float(np.abs(a[c] - b[c]).max()) for c in a.dtype.names)
    assert worst <= 1e-12, worst
    assert abs(b["plant.phi[1,1]"]).max() > 0 and abs(b["controller.tau[2]"]).max() > 0  # the loop did something
    assert b["plant.theta[2]"][0] == 1.2 and b["controller.t_des"][0] == start


def test_the_foreign_system_validates_against_the_ssp_schemas(foreign_ssp):
    from fmpy.ssp.ssd import read_ssd

    ssd = read_ssd(str(foreign_ssp), validate=True)
    assert [e.name for e in ssd.system.elements] == ["source", "integrator"]


def test_the_documented_cosim_commands_run(tmp_path):
    """Every command of the ``flexarm cosim`` section of docs/cli.md, run as written in a fresh folder."""
    import re
    import shlex

    text = (ROOT / "docs" / "cli.md").read_text()
    start = text.index("## Any SSP system: `flexarm cosim`")
    section = text[start:text.find("\n## ", start + 10)]
    cmds = [shlex.split(line) for block in re.findall(r"```sh\n(.*?)```", section, re.S)
            for line in block.splitlines() if line.strip()]
    assert [c[:2] for c in cmds] == [["flexarm", "build"], ["flexarm", "cosim"]], cmds
    env = {**__import__("os").environ, "PYTHONPATH": str(ROOT)}
    for cmd in cmds:
        r = subprocess.run(FLEXARM + cmd[1:], capture_output=True, text=True, timeout=300, cwd=tmp_path, env=env)
        assert r.returncode == 0, (cmd, r.stderr)
    res = read_results(tmp_path / "cosim_run" / "results.csv")
    assert res.size == 11 and res["time"][-1] == pytest.approx(0.01)
    s = json.loads((tmp_path / "cosim_run" / "summary.json").read_text())
    assert s["settings"] == {"controller": {"Kc[1]": 2e5}} and s["steps"] == 200 and s["failed"] is False
