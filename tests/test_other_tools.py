"""The FMUs beyond our own master: fmpy standalone, libcosim, a native C host, FMU state rollback."""
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from harness.build import build_controller, build_plant
from harness.engine.fmu_instance import FMUInstance
from harness.engine.master import cosimulate
from harness.scenarios import make_scenario

HERE = Path(__file__).parent
MEAS = ([f"theta[{i}]" for i in (1, 2)] + [f"dtheta[{i}]" for i in (1, 2)]
        + [f"phi[{i},{j}]" for i in (1, 2) for j in range(1, 5)] + [f"dphi[{i},{j}]" for i in (1, 2) for j in range(1, 5)])
ACTS = [f"tau[{i}]" for i in (1, 2)] + [f"M[{i},{j}]" for i in (1, 2) for j in range(1, 5)]


@pytest.mark.parametrize("n, N, disc", [(3, 3, "paper"), (2, 8, "second-order")])
def test_both_fmus_validate_for_more_topologies(tmp_path, n, N, disc):
    for build in (build_plant, build_controller):
        path = build(n, N, disc, tmp_path)
        assert validate_fmu(str(path)) == [], path.name
        md = read_model_description(str(path))
        assert md.defaultExperiment is not None and float(md.defaultExperiment.stopTime) > 0
        assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
        assert all(v.description for v in md.modelVariables)
        with zipfile.ZipFile(path) as z:  # for `pythonfmu deploy`
            req = z.read("resources/requirements.txt").decode()
        assert "numpy" in req and "scipy" in req


def test_controller_simulates_standalone_holding_a_pose(system_2x4, tmp_path):
    out = tmp_path / "hold.csv"
    res = subprocess.run([sys.executable, "-m", "fmpy.cli", "simulate", str(system_2x4["controller"]),
                          "--start-values", "theta_hold[1]", "0.1", "--stop-time", "0.01",
                          "--output-interval", "1e-3", "--output-file", str(out)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    lines = out.read_text().splitlines()
    header = [h.strip('"') for h in lines[0].split('","')]
    last = [float(x) for x in lines[-1].split(",")[: len(header)]] if "," in lines[-1] else None
    i = header.index("tau[1]")
    # Inputs are zero (arm stretched on X0), the held pose is at theta_1 = 0.1 rad: the joint torque
    # pulls link 1 towards it, and the potential is Kc/2 |p - x_des|^2 of both tips.
    assert last[i] > 0
    assert last[header.index("U_c")] > 0


def test_fmu_state_rollback_is_bit_identical(system_2x4):
    params = make_scenario("loop").fmu_parameters()
    with FMUInstance(system_2x4["plant"], "plant") as pl, FMUInstance(system_2x4["controller"], "controller") as ct:
        pl.initialize(params["plant"])
        ct.enter_initialization(params["controller"])
        ct.set(dict(zip(MEAS, pl.get(MEAS))))
        ct.exit_initialization()
        pl.set(dict(zip(ACTS, ct.get(ACTS))))
        watch = MEAS + ["E_kin", "E_fric", "W_in", "W_damp", "W_fric", "tau_f[1]"]

        def run(n, h=5e-5):
            rows = []
            for _ in range(n):
                pl.do_step(h)
                ct.set(dict(zip(MEAS, pl.get(MEAS))))
                ct.do_step(h)
                pl.set(dict(zip(ACTS, ct.get(ACTS))))
                rows.append(np.concatenate([pl.get(watch), ct.get(ACTS + ["W_ref", "W_cdamp", "U_c"])]))
            return np.array(rows)

        run(100)
        saved = pl.get_state(), ct.get_state()
        blob = pl.serialize_state(saved[0]), ct.serialize_state(saved[1])
        first = run(150)
        pl.set_state(saved[0])
        ct.set_state(saved[1])
        again = run(150)
        assert np.array_equal(first, again)  # bit for bit, integrator state, ledger and friction included
        pl.set_state(pl.deserialize_state(blob[0]))
        ct.set_state(ct.deserialize_state(blob[1]))
        assert pl.time == pytest.approx(100 * 5e-5)
        assert np.array_equal(first, run(150))


def test_libcosim_runs_the_ssp_unchanged_and_matches_the_jacobi_master(tmp_path):
    from harness.build import build_system
    from harness.engine.libcosim_engine import cosimulate_libcosim

    sc = make_scenario("loop")
    params = sc.fmu_parameters()
    ssp = build_system(2, 4, "paper", tmp_path, plant_parameters=params["plant"],
                       controller_parameters=params["controller"], stop_time=sc.stop_time)["ssp"]
    T, h = 0.02, 2.5e-5
    a = cosimulate_libcosim(ssp, T, h, output_interval=1e-3)
    b = cosimulate(ssp, T, h, coupling="jacobi", output_interval=1e-3)[1:]  # libcosim has no t = 0 row
    np.testing.assert_allclose(a["time"], b["time"], atol=1e-15)
    assert set(a.dtype.names) == set(b.dtype.names)
    assert abs(a["plant.theta[1]"][-1] - a["plant.theta[1]"][0]) > 0  # it moved
    for c in a.dtype.names:
        scale = max(1.0, float(np.max(np.abs(b[c]))))
        assert np.max(np.abs(a[c] - b[c])) <= 1e-9 * scale, c


def test_simulate_cli_with_the_libcosim_engine(tmp_path):
    import json

    from harness.cli import main

    out = tmp_path / "lc"
    assert main(["simulate", "straight", "--engine", "libcosim", "--step", "2.5e-5", "--stop-time", "0.005",
                 "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["engine"] == "libcosim" and summary["coupling"] == "jacobi"
    assert (out / "results.csv").read_text().startswith("time,")


def test_native_c_host_matches_the_python_host(plant_2x4, tmp_path):
    """A C host that dlopens the FMU's binary with RTLD_LOCAL, with neither LD_PRELOAD nor
    PYTHONPATH (as OpenModelica, Dymola or Simulink load an FMU): the FMU loads its Python
    itself, matches the Python host to 1e-12, refuses calls made in the wrong state with
    fmi2Error, and survives being freed twice. Never skipped: the C compiler is the project's
    own (ziglang), and a missing one fails here."""
    from harness.engine.native import compile_c

    exe = compile_c([HERE / "native_host" / "fmi2_host.c"], tmp_path / "fmi2_host")
    unzip = tmp_path / "fmu"
    with zipfile.ZipFile(plant_2x4) as z:
        z.extractall(unzip)
    md = read_model_description(str(plant_2x4))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    start = {"phi0[1,1]": 0.05, "phi0[2,3]": -0.03, "dtheta0[1]": 0.4, "c[2]": 0.0}
    watch = ["theta[1]", "theta[2]", "phi[1,1]", "dphi[2,4]", "x_tip[2]", "E_kin", "E_el", "W_damp", "W_fric"]
    args = [str(exe), str(unzip / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"), md.guid,
            (unzip / "resources").as_uri(), "50", "1e-3", "--probe"]
    for k, v in start.items():
        args += ["--set", str(vr[k]), repr(v)]
    for k in watch:
        args += ["--get", str(vr[k])]
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONPATH", "PYTHONHOME")}
    res = subprocess.run(args, capture_output=True, text=True, env=env, timeout=120, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.split()
    probe = [int(x) for x in lines[0].split(",")[1:]]
    assert probe == [3, 3, 3, 3], (probe, res.stderr)  # fmi2Error each, and the run went on
    for text in ("fmi2DoStep is not allowed in instantiated", "value reference 999999 is not a variable",
                 "phi0[1,1] = nan is not finite", "phi0[1,1] is a fixed parameter"):
        assert text in res.stderr, res.stderr
    native = np.array([[float(x) for x in line.split(",")] for line in lines[1:]])
    with FMUInstance(plant_2x4, "python") as fmu:
        fmu.initialize(start)
        rows = [np.concatenate([[0.0], fmu.get(watch)])]
        for k in range(50):
            fmu.time = k * 1e-3  # the same communication points as the C host (t = k h)
            fmu.do_step(1e-3)
            rows.append(np.concatenate([[(k + 1) * 1e-3], fmu.get(watch)]))
    python = np.array(rows)
    assert native.shape == python.shape
    np.testing.assert_allclose(native, python, rtol=1e-12, atol=1e-15)


def test_libcosim_runs_the_interface_system_at_a_coarse_step(tmp_path):
    """A plain tool at 1e-3 s: libcosim's Jacobi on the interface system matches our Jacobi master."""
    from harness.build import build_system
    from harness.engine.libcosim_engine import cosimulate_libcosim

    sc = make_scenario("straight")
    params = sc.fmu_parameters()
    ssp = build_system(2, 4, "paper", tmp_path, plant_parameters=params["plant"],
                       controller_parameters=params["controller"], stop_time=sc.stop_time, kind="interface")["ssp"]
    a = cosimulate_libcosim(ssp, 0.3, 1e-3, output_interval=1e-3)
    b = cosimulate(ssp, 0.3, 1e-3, coupling="jacobi", output_interval=1e-3)[1:]
    # (U_if is left out: it is evaluated with the anchors as set when it is read, and libcosim's
    # observer reads before the new anchors arrive, our master after.)
    for c in ("plant.theta[1]", "plant.phi[1,1]", "plant.x_tip[2]", "plant.W_if_ref", "plant.W_in"):
        scale = max(1e-12, float(np.max(np.abs(b[c]))))
        assert np.max(np.abs(a[c] - b[c])) <= 1e-9 * scale, c


def _fmi3_native_run(folder, exe, steps, h, start, inputs, watch, probe=False, env_extra=None):
    """Run the FMI 3.0 twin extracted in ``folder`` in the C host ``exe`` (a child process with a clean
    environment: no LD_PRELOAD, no PYTHONPATH, no virtual environment, plus ``env_extra``);
    ``(completed process, rows)``."""
    from xml.etree import ElementTree

    root = ElementTree.parse(folder / "modelDescription.xml").getroot()
    vr = {v.get("name"): v.get("valueReference") for v in root.find("ModelVariables")}
    ident = root.find("CoSimulation").get("modelIdentifier")
    args = [str(exe), str(folder / "binaries" / "x86_64-linux" / f"{ident}.so"), root.get("instantiationToken"),
            str(folder / "resources"), str(steps), repr(h)]
    for option, values in (("--set", start), ("--input", inputs)):
        for name, v in values.items():
            args += [option, vr[name], ",".join(repr(float(x)) for x in np.ravel(v))]
    for name, n in watch.items():
        args += ["--get", vr[name], str(n)]
    if probe:
        args.append("--probe")
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("PYTHON", "LD_", "VIRTUAL_ENV", "CONDA", "FLEXARM_PYTHON"))}
    env.update(env_extra or {})
    res = subprocess.run(args, capture_output=True, text=True, env=env, timeout=120, cwd=folder)
    rows = [line for line in res.stdout.split() if not line.startswith("probe,")]
    return res, np.array([[float(x) for x in line.split(",")] for line in rows])


FMI3_START = {"phi0": [0.05, 0, 0, 0, 0, 0, -0.03, 0], "dtheta0": [0.4, 0.0], "c": [0.15, 0.0]}
FMI3_INPUTS = {"tau": [0.3, -0.1], "F_tip_y": [0.1]}
FMI3_WATCH = {"time": 1, "theta": 2, "phi": 8, "dphi": 8, "x_tip": 2, "E_kin": 1, "E_el": 1, "W_in": 1,
              "W_damp": 1, "W_fric": 1}


def test_native_c_host_runs_the_fmi3_twin_as_fmpy_does(fmi3_fuzz_targets, tmp_path):
    """A C host that dlopens the FMI 3.0 plant's binary with RTLD_LOCAL, in a process without
    Python, LD_PRELOAD or PYTHONPATH: the guard loads the Python the FMU was built with, the
    trajectory (inputs set at every step) matches fmpy's to 1e-12, calls made in the wrong state
    are refused with fmi3Error, and freeing the instance twice is harmless. A Python that cannot be loaded
    makes fmi3InstantiateCoSimulation answer NULL, saying why through logMessage."""
    from fmpy.fmi3 import FMU3Slave
    from xml.etree import ElementTree

    from harness.engine.native import compile_c

    folder = fmi3_fuzz_targets["plant"][0]
    exe = compile_c([HERE / "native_host" / "fmi3_host.c"], tmp_path / "fmi3_host")
    steps, h = 50, 1e-3
    res, _ = _fmi3_native_run(folder, exe, 2, h, {}, {}, {"time": 1},
                              env_extra={"FLEXARM_PYTHON": "/nonexistent/bin/python3"})
    assert res.returncode == 1 and "fmi3InstantiateCoSimulation failed" in res.stderr, res.stderr
    assert "fmi3InstantiateCoSimulation: FLEXARM_PYTHON=/nonexistent/bin/python3" in res.stderr, res.stderr
    res, native = _fmi3_native_run(folder, exe, steps, h, FMI3_START, FMI3_INPUTS, FMI3_WATCH, probe=True)
    assert res.returncode == 0, res.stderr[-3000:]
    probe = [int(x) for x in next(ln for ln in res.stdout.split() if ln.startswith("probe,")).split(",")[1:]]
    assert probe == [3, 3, 3, 3], (probe, res.stderr)  # fmi3Error each (the state machine), and the run went on
    for text in ("fmi3DoStep is not allowed in instantiated", "fmi3ExitInitializationMode is not allowed in instantiated",
                 "fmi3EnterInitializationMode is not allowed in initialization mode",
                 "fmi3SetFloat64 is not allowed in terminated"):
        assert text in res.stderr, res.stderr
    root = ElementTree.parse(folder / "modelDescription.xml").getroot()
    vr = {v.get("name"): int(v.get("valueReference")) for v in root.find("ModelVariables")}
    fmu = FMU3Slave(guid=root.get("instantiationToken"), unzipDirectory=str(folder), modelIdentifier="FlexibleArm",
                    instanceName="fmpy")
    fmu.instantiate()
    try:
        fmu.enterInitializationMode(startTime=0.0, stopTime=steps * h)
        fmu.setFloat64([vr[n] for n in FMI3_START], [float(x) for v in FMI3_START.values() for x in v])
        fmu.exitInitializationMode()
        watch = ([vr[n] for n in FMI3_WATCH], sum(FMI3_WATCH.values()))
        rows = [[0.0] + list(fmu.getFloat64(watch[0], nValues=watch[1]))]
        for k in range(steps):
            fmu.setFloat64([vr[n] for n in FMI3_INPUTS], [float(x) for v in FMI3_INPUTS.values() for x in v])
            fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
            rows.append([(k + 1) * h] + list(fmu.getFloat64(watch[0], nValues=watch[1])))
        fmu.terminate()
    finally:
        fmu.freeInstance()
    python = np.array(rows)
    assert native.shape == python.shape == (steps + 1, 1 + sum(FMI3_WATCH.values()))
    assert np.ptp(native[:, 2]) > 1e-3 and abs(native[-1, -3]) > 1e-6  # theta[1] moved, the inputs did work
    np.testing.assert_allclose(native, python, rtol=1e-12, atol=1e-15)
