"""The closed loop as one co-simulation FMU (``FlexibleArmClosedLoop_2x4.fmu``, fmu-manipulation-toolbox's
container): the same numbers as ``flexarm simulate`` with the same scheme and step, to 1e-9 of each
variable's scale, in fmpy and in fmusim (from ``../shared/hosts/``; a missing fmusim fails the test).
Short runs: the straight scenario's first 0.02 s (0.004 s at the torque scheme's 2e-5 s)."""
import csv

import numpy as np
import pytest

from harness.scenarios import make_scenario

from test_foreign_hosts import assert_close, host, read_csv, report, run_host


def _simulate(system_2x4, tmp_path, coupling, step, stop):
    """``flexarm simulate straight`` (its API, on copies of the session's FMUs): ``(names, rows)``."""
    import shutil

    from harness.scenarios import run_scenario

    fmus = tmp_path / "fmus"
    fmus.mkdir()
    for which in ("plant", "controller"):
        shutil.copy(system_2x4[which], fmus)
    out = tmp_path / f"simulate_{coupling}"
    run_scenario("straight", out, step=step, coupling=coupling, output_interval=step, build_dir=fmus,
                 figures=False, stop_time=stop)
    with open(out / "results.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array([[float(x) for x in row] for row in rows[1:]])


def _container(system_2x4, tmp_path, coupling, step, capfd):
    from harness.container import build_container

    p = make_scenario("straight").fmu_parameters()
    path = build_container(system_2x4["plant"], system_2x4["controller"], 2, 4,
                           tmp_path / "FlexibleArmClosedLoop_2x4.fmu", coupling, step, p["plant"], p["controller"])
    printed = capfd.readouterr()
    # the toolbox's log (array aggregates it does not expose, outputs nothing reads) is not the user's
    assert "aggregate" not in printed.err + printed.out and "not connected" not in printed.err + printed.out
    return path


@pytest.mark.parametrize("coupling, step, stop", [("interface-gauss-seidel", 1e-3, 0.02), ("jacobi", 2e-5, 0.004)])
def test_the_container_in_fmpy_runs_as_flexarm_simulate(system_2x4, tmp_path, capfd, coupling, step, stop):
    import fmpy

    path = _container(system_2x4, tmp_path, coupling, step, capfd)
    md = fmpy.read_model_description(str(path))
    assert md.coSimulation.modelIdentifier == "FlexibleArmClosedLoop_2x4"
    params = {v.name: v.start for v in md.modelVariables if v.causality == "parameter"}
    assert params["controller.trajectory"] == "1" and "plant.phi0[2,4]" in params  # the scenario, settable
    unzip = fmpy.extract(str(path), unzipdir=str(tmp_path / "container"))
    result = fmpy.simulate_fmu(unzip, stop_time=stop, output_interval=step)
    names, ref = _simulate(system_2x4, tmp_path, coupling, step, stop)
    assert len(result) == len(ref) and np.max(np.abs(ref[:, names.index("controller.tau[1]")])) > 0.1  # N m: pulling
    worst = []
    for j, name in enumerate(names[1:], 1):
        assert_close(result[name], ref[:, j], f"container in fmpy {name}", worst=worst)
    assert len(worst) == len(names) - 1
    report(worst, len(ref))


def test_the_container_in_fmusim_runs_as_flexarm_simulate(system_2x4, tmp_path, capfd):
    coupling, step, stop = "interface-gauss-seidel", 1e-3, 0.02
    path = _container(system_2x4, tmp_path, coupling, step, capfd)
    run_host([host("fmusim"), "--interface-type", "cs", "--stop-time", repr(stop), "--output-interval", repr(step),
              "--output-file", "fmusim.csv", path], tmp_path)
    hnames, rows = read_csv(tmp_path / "fmusim.csv")
    names, ref = _simulate(system_2x4, tmp_path, coupling, step, stop)
    assert len(rows) == len(ref)
    worst = []
    for j, name in enumerate(names[1:], 1):
        values = np.array([row[hnames.index(name)] for row in rows], float)
        assert_close(values, ref[:, j], f"container in fmusim {name}", worst=worst)
    assert len(worst) == len(names) - 1
    report(worst, len(ref))


def test_bad_container_settings_are_refused(system_2x4, tmp_path):
    from fmu_src.parameters import ParameterError
    from harness.container import build_container

    with pytest.raises(ParameterError, match="coupling"):
        build_container(system_2x4["plant"], system_2x4["controller"], 2, 4, tmp_path / "x.fmu", "euler", 1e-3)
    with pytest.raises(ParameterError, match="step"):
        build_container(system_2x4["plant"], system_2x4["controller"], 2, 4, tmp_path / "x.fmu", "jacobi", float("nan"))
    with pytest.raises(ParameterError, match="nope"):
        build_container(system_2x4["plant"], system_2x4["controller"], 2, 4, tmp_path / "x.fmu", "jacobi", 1e-3,
                        {"nope": 1.0})
    assert not (tmp_path / "x.fmu").exists()


def test_the_container_in_omsimulator_runs_as_flexarm_simulate(system_2x4, tmp_path, capfd):
    """OMSimulator imports it as one FMU; its CSV carries 12 significant digits."""
    coupling, step, stop = "interface-gauss-seidel", 1e-3, 0.02
    path = _container(system_2x4, tmp_path, coupling, step, capfd)
    run_host([host("OMSimulator"), path, f"--stopTime={stop}", f"--stepSize={step}", "--resultFile=oms.csv"],
             tmp_path)
    hnames, rows = read_csv(tmp_path / "oms.csv")
    t = np.array([row[0][0] for row in rows])
    rows = [row for row, last in zip(rows, np.r_[t[1:] != t[:-1], True]) if last]  # a point written twice
    names, ref = _simulate(system_2x4, tmp_path, coupling, step, stop)
    assert len(rows) == len(ref)
    worst = []
    for j, name in enumerate(names[1:], 1):
        k = hnames.index(name)
        assert_close(np.array([row[k] for row in rows], float), ref[:, j], f"container in OMSimulator {name}",
                     worst=worst)
    assert len(worst) == len(names) - 1
    report(worst, len(ref))


def test_flexarm_build_container_writes_it_and_prints_only_the_files(tmp_path, capfd):
    """The command (a 1 x 2 arm, to be quick): the FMUs, the systems and the container, one path a
    line, none of the toolbox's messages; a container of FMI 3.0 FMUs is refused before anything is built."""
    import fmpy

    from harness.cli import main

    assert main(["build", "--links", "1", "--segments", "2", "--container", "--coupling", "jacobi",
                 "--container-step", "1e-5", "--out", str(tmp_path / "a")]) == 0
    printed = capfd.readouterr()
    lines = printed.out.split()
    assert lines[-1] == str(tmp_path / "a" / "FlexibleArmClosedLoop_1x2.fmu") and len(lines) == 5, printed.out
    assert printed.err == "", printed.err
    md = fmpy.read_model_description(lines[-1])
    assert md.defaultExperiment.stepSize == "1e-05"
    assert {"plant.theta[1]", "controller.tau[1]", "plant.phi0[1,2]"} <= {v.name for v in md.modelVariables}
    assert main(["build", "--fmi-version", "3", "--container", "--out", str(tmp_path / "b")]) == 2
    assert "--container" in capfd.readouterr().err and not (tmp_path / "b").exists()
