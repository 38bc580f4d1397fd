"""The FMUs and the systems in tools nobody on the project wrote: fmusim (the Modelica
Association's Reference-FMUs simulator, FMI 2.0 and 3.0), the FMU Compliance Checker and
OMSimulator, prebuilt for this machine in ``../shared/hosts/`` beside the repository (the
environment variable ``FLEXARM_HOSTS`` names another folder). Each run is compared with fmpy or
with flexarm's master, to 1e-9 of each variable's scale, ``max(1, max |x|)``.

A host that is missing fails its test with a message naming it: these tests say whether the
FMUs run in other tools, so a silent skip would claim what was not tried. Short runs (0.01 to
0.02 s): each host starts the FMUs' Python once, a few seconds per test; the torque systems in
OMSimulator take longer (up to about 20 s on a loaded machine: 2000 steps of 5e-6 s, the step at
which that scheme is passive, in both OMSimulator and flexarm's master).
"""
import csv
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

HOSTS_ENV = "FLEXARM_HOSTS"
ROOT = Path(__file__).resolve().parents[1]


def hosts_dir() -> Path:
    """``$FLEXARM_HOSTS``, else ``shared/hosts`` beside the repository."""
    return Path(os.environ.get(HOSTS_ENV) or ROOT.parent / "shared" / "hosts")


def host(name: str) -> Path:
    """The executable of the foreign host ``name``; the test fails, naming it, if it is missing."""
    path = hosts_dir() / name
    if not (path.is_file() and os.access(path, os.X_OK)):
        pytest.fail(f"foreign host {name} is missing: no executable {path} (the prebuilt hosts are in "
                    f"../shared/hosts/ beside the repository, or in the folder ${HOSTS_ENV} names)", pytrace=False)
    return path


def run_host(args, cwd, timeout=300) -> subprocess.CompletedProcess:
    res = subprocess.run([str(a) for a in args], capture_output=True, text=True, cwd=cwd, timeout=timeout)
    assert res.returncode == 0, f"{Path(args[0]).name} exited with {res.returncode}:\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}"
    return res


def read_csv(path):
    """``(names, rows)`` of a host's CSV result; a cell of several space-separated numbers (an FMI 3.0
    array in fmusim) is kept as a list."""
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        names = [h.strip().strip('"') for h in next(reader)]
        rows = [[[float(x) for x in cell.split()] for cell in row] for row in reader if row]
    return names, rows


def column(names, rows, name, last_per_time=False):
    """The values of column ``name`` (each row flattened), shape (rows, elements)."""
    j = names.index(name)
    out = np.array([row[j] for row in rows], float)
    if last_per_time:  # OMSimulator writes a communication point twice: keep its last row
        t = np.array([row[0][0] for row in rows])
        out = out[np.r_[t[1:] != t[:-1], True]]
    return out


def assert_close(a, b, what, tol=1e-9, worst=None):
    """``a`` equals ``b`` to ``tol`` times ``max(1, max |b|)``; ``worst`` (a list) collects
    ``(relative difference, what)``."""
    a, b = np.asarray(a, float).reshape(len(b), -1), np.asarray(b, float).reshape(len(b), -1)
    assert a.shape == b.shape, (what, a.shape, b.shape)
    scale = max(1.0, float(np.max(np.abs(b))))
    err = float(np.max(np.abs(a - b)))
    assert err <= tol * scale, f"{what}: differs by {err:.3g} (scale {scale:.3g})"
    if worst is not None:
        worst.append((err / scale, what))
    return err / scale


def report(worst, rows):
    """Print the largest difference (seen with ``pytest -s``)."""
    err, what = max(worst)
    print(f"\n{len(worst)} variables x {rows} rows; largest relative difference {err:.2g} ({what})")


def fmpy_run(fmu, folder, start, stop, dt, inputs=None):
    """fmpy's own fixed-step co-simulation of ``fmu`` (extracted into ``folder``, kept: the FMUs
    of one process share the first model library they load)."""
    import fmpy

    unzip = fmpy.extract(str(fmu), unzipdir=str(folder))
    return fmpy.simulate_fmu(unzip, start_values=start, stop_time=stop, output_interval=dt, input=inputs,
                             fmi_type="CoSimulation")


def test_a_missing_host_fails_naming_it(monkeypatch, tmp_path):
    monkeypatch.setenv(HOSTS_ENV, str(tmp_path / "nowhere"))
    with pytest.raises(pytest.fail.Exception, match=r"foreign host fmusim is missing: no executable .*nowhere/fmusim"):
        host("fmusim")


def test_the_fmus_declare_what_is_true_of_them(system_2x4, system_2x4_fmi3):
    """No execution tool (they carry their model and load their runtime: PyFMI refuses an FMU that
    claims to need one), no direct feedthrough (no algebraic loop for OMSimulator), and no binary
    but the guarded one for this platform."""
    import zipfile
    from xml.etree import ElementTree

    from harness.engine.fmi3_binary import FMI3_PLATFORM
    from harness.engine.native import FMI_PLATFORM

    for fmus, platform in ((system_2x4, FMI_PLATFORM), (system_2x4_fmi3, FMI3_PLATFORM)):
        for which in [k for k in ("plant", "controller", "system_plant", "system_controller") if k in fmus]:
            with zipfile.ZipFile(fmus[which]) as z:
                root = ElementTree.fromstring(z.read("modelDescription.xml"))
                binaries = {n.split("/")[1] for n in z.namelist() if n.startswith("binaries/") and not n.endswith("/")}
            assert root.find("CoSimulation").get("needsExecutionTool") == "false", fmus[which].name
            assert binaries == {platform}, (fmus[which].name, binaries)
    root = ElementTree.fromstring(zipfile.ZipFile(system_2x4["plant"]).read("modelDescription.xml"))
    names = [sv.get("name") for sv in root.find("ModelVariables")]
    deps = {names[int(u.get("index")) - 1]: u.get("dependencies") for u in root.find("ModelStructure/Outputs")}
    assert deps["theta[1]"] == deps["phi[2,4]"] == "" and deps["U_if"] is None
    initial = {names[int(u.get("index")) - 1]: u.get("dependencies")
               for u in root.find("ModelStructure/InitialUnknowns")}
    assert initial["theta[1]"] and all(root.find("ModelVariables")[int(k) - 1].get("causality") == "parameter"
                                       for k in initial["theta[1]"].split())
    assert initial["E_kin"] is None  # depends on everything set, inputs included


def test_a_system_carries_a_string_parameter_only_off_its_default(system_2x4, tmp_path):
    """OMSimulator takes no String connector or binding: the .ssp has no String connector, and a String
    binding only where the value is not the FMU's default (which a host then needs to take)."""
    import zipfile

    from harness.build import write_system
    from harness.engine.ssp import read_ssp

    for value in ("auto", "RADAU5"):
        ssp = write_system(system_2x4["plant"], system_2x4["controller"], 2, 4, tmp_path / f"{value}.ssp",
                           {"integrator": value, "phi0[1,1]": 0.01})
        ssd = zipfile.ZipFile(ssp).read("SystemStructure.ssd").decode()
        assert "<ssc:String" not in ssd and 'type="org.openmodelica"' in ssd and 'stepSize="5e-06"' in ssd
        params = read_ssp(ssp, tmp_path / value).parameters["plant"]
        assert params.get("integrator") == (None if value == "auto" else value) and params["phi0[1,1]"] == 0.01


# ---------------------------------------------------------------- fmusim
PLANT_START = {"phi0[1,1]": 0.05, "phi0[2,3]": -0.03, "dtheta0[1]": 0.4}
CONTROLLER_START = {"theta_hold[1]": 0.1, "theta_hold[2]": -0.2, "Cc[1]": 5.0}
T, DT = 0.02, 1e-3


def _did_something(ref, which):
    """The run compared is not at rest: the plant moved, the controller pulled (N m)."""
    if which == "plant":
        assert np.ptp(ref["theta[1]" if "theta[1]" in ref.dtype.names else "theta"]) > 1e-6
    else:
        assert np.max(np.abs(ref["tau[1]" if "tau[1]" in ref.dtype.names else "tau"])) > 1.0


def _fmusim(fmu, start, out, cwd):
    args = [host("fmusim"), "--interface-type", "cs"]
    for k, v in start.items():
        args += ["--start-value", k, v if isinstance(v, str) else repr(v)]
    run_host(args + ["--stop-time", repr(T), "--output-interval", repr(DT), "--output-file", out, fmu], cwd)
    return read_csv(out)


@pytest.mark.parametrize("which", ["plant", "controller"])
def test_fmusim_runs_the_fmi2_fmus_as_fmpy(system_2x4, tmp_path, which):
    start = PLANT_START if which == "plant" else CONTROLLER_START
    names, rows = _fmusim(system_2x4[which], start, tmp_path / "fmusim.csv", tmp_path)
    ref = fmpy_run(system_2x4[which], tmp_path / "fmpy", start, T, DT)
    assert len(rows) == len(ref) == round(T / DT) + 1
    _did_something(ref, which)
    worst = []
    for name in ref.dtype.names:
        assert_close(column(names, rows, name), ref[name], f"fmusim {which} {name}", worst=worst)
    report(worst, len(ref))


def _fmi3_start(start):
    """FMI 2.0 start values ``phi0[1,1]`` as FMI 3.0 arrays (fmusim: space-separated; fmpy: arrays)."""
    shapes = {"phi0": (2, 4), "dtheta0": (2,), "theta_hold": (2,), "Cc": (2,)}
    defaults = {"Cc": 0.0}
    arrays = {}
    for k, v in start.items():
        name, idx = k[:-1].split("[")
        a = arrays.setdefault(name, np.full(shapes[name], defaults.get(name, 0.0)))
        a[tuple(int(i) - 1 for i in idx.split(","))] = v
    return arrays


@pytest.mark.parametrize("which", ["plant", "controller"])
def test_fmusim_runs_the_fmi3_twins_as_fmpy(system_2x4_fmi3, tmp_path, which):
    start = _fmi3_start(PLANT_START if which == "plant" else CONTROLLER_START)
    names, rows = _fmusim(system_2x4_fmi3[which], {k: " ".join(repr(float(x)) for x in v.ravel()) for k, v in start.items()},
                          tmp_path / "fmusim.csv", tmp_path)
    ref = fmpy_run(system_2x4_fmi3[which], tmp_path / "fmpy", {k: v.ravel() for k, v in start.items()}, T, DT)
    assert len(rows) == len(ref) == round(T / DT) + 1
    _did_something(ref, which)
    worst = []
    for name in ref.dtype.names:
        assert_close(column(names, rows, name), ref[name], f"fmusim FMI 3.0 {which} {name}", worst=worst)
    report(worst, len(ref))


# ---------------------------------------------------------------- FMU Compliance Checker
@pytest.mark.parametrize("which", ["plant", "controller"])
def test_the_compliance_checker_finds_nothing_and_runs_them_as_fmpy(system_2x4, tmp_path, which):
    """The checker (FMI 2.0) has no start values: its inputs (constant, from a CSV) drive the run."""
    inputs = ({"tau[1]": 0.3, "tau[2]": -0.1, "F_tip_y": 0.1} if which == "plant"
              else {"theta[1]": 0.05, "theta[2]": -0.1, "phi[1,1]": 0.02, "dtheta[2]": 0.3})
    (tmp_path / "in.csv").write_text(",".join(f'"{k}"' for k in ["time", *inputs]) + "\n"
                                     + "".join(f"{t}," + ",".join(map(repr, inputs.values())) + "\n" for t in (0, 1)))
    res = run_host([host("fmuCheck.linux64"), "-h", repr(DT), "-s", repr(T), "-n", "0", "-i", "in.csv",
                    "-o", "out.csv", "-e", "check.log", system_2x4[which]], tmp_path)
    log = (tmp_path / "check.log").read_text()
    assert "0 Warning(s)" in log and "0 Error(s)" in log, log[-2000:]
    names, rows = read_csv(tmp_path / "out.csv")
    signal = np.array([(0.0, *inputs.values()), (1.0, *inputs.values())],
                      dtype=[("time", float)] + [(k, float) for k in inputs])
    ref = fmpy_run(system_2x4[which], tmp_path / "fmpy", {}, T, DT, inputs=signal)
    assert len(rows) == len(ref), res.stdout[-500:]
    _did_something(ref, which)
    worst = []
    for name in ref.dtype.names:
        assert_close(column(names, rows, name), ref[name], f"checker {which} {name}", worst=worst)
    report(worst, len(ref))


# ---------------------------------------------------------------- OMSimulator
@pytest.mark.parametrize("fmi, kind, step", [(2, "torque", 5e-6), (2, "interface", 1e-3), (3, "torque", 5e-6),
                                             (3, "interface", 1e-3)])
def test_omsimulator_runs_the_system_as_flexarm_cosim(request, tmp_path, fmi, kind, step):
    """The .ssp as flexarm writes it (OMSimulator's annotation proposes the step), in OMSimulator's
    fixed-step master against flexarm's Jacobi master at the same step, 0.01 s of the straight scenario
    from a deflected root spring. FMI 3.0: the systems' twins with scalar elements; OMSimulator
    (v3.0.0-114) takes every FMI 3.0 initial unknown to depend on every input, finds an algebraic
    loop at initialization and, for the torque system, needs its fixed-point loop solver (its default
    wants directional derivatives, which these FMUs do not provide)."""
    from harness.build import write_system
    from harness.engine.master import cosimulate
    from harness.scenarios import make_scenario

    fmus = request.getfixturevalue("system_2x4" if fmi == 2 else "system_2x4_fmi3")
    members = (fmus["plant"], fmus["controller"]) if fmi == 2 else (fmus["system_plant"], fmus["system_controller"])
    sc = make_scenario("straight")
    p = sc.fmu_parameters()
    ssp = write_system(*members, 2, 4, tmp_path / f"{kind}.ssp",
                       {**p["plant"], "phi0[1,1]": 0.02}, p["controller"], sc.stop_time, kind, step_size=step)
    stop = 0.01
    options = ["--algLoopSolver=fixedpoint"] if (fmi, kind) == (3, "torque") else []
    res = run_host([host("OMSimulator"), ssp.name, f"--stopTime={stop}", "--resultFile=oms.csv", *options], tmp_path)
    assert "0 errors" in res.stdout, res.stdout[-3000:]
    names, rows = read_csv(tmp_path / "oms.csv")
    ref = cosimulate(ssp, stop, step, coupling="jacobi")
    assert np.ptp(ref["plant.phi[1,1]"]) > 1e-4
    oms = {n.split(".", 2)[-1]: n for n in names[1:]}  # model.system.element.variable
    checked, worst = 0, []
    for name in ref.dtype.names[1:]:
        values = column(names, rows, oms[name], last_per_time=True)
        # flexarm's master initializes the elements in the system's order and records the
        # controller's outputs at t = 0 before it has read the plant (the interface system lists
        # the controller first); OMSimulator initializes in the order of the dependencies.
        first = 1 if kind == "interface" and name.startswith("controller.") else 0
        assert_close(values[first:], ref[name][first:], f"OMSimulator FMI {fmi} {kind} {name}", worst=worst)
        checked += 1
    assert checked == len(ref.dtype.names) - 1
    report(worst, len(ref))
