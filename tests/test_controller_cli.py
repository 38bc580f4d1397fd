"""Every comparator as a user reaches it: ``flexarm build --controller NAME`` writes its FMU and an
SSP 1.0 system that validates, ``flexarm simulate SCENARIO --controller NAME`` runs it closed loop
on the plant and says so in summary.json, and a sweep run with ``controller`` set runs it.

Runs of 0.05 s at 1e-3 s on 2x2 bars; the FMUs are built once into one folder and reused (about
20 s in all on a loaded 2-core machine: most of it the four FMU builds)."""
import json

import pytest
from fmpy.ssp.ssd import read_ssd

from harness.cli import main

LAWS = {"pd": "JointPD", "pd-zvd": "JointPD", "computed-torque": "ComputedTorque", "composite": "CompositeControl"}


@pytest.fixture(scope="module")
def build_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("controller_fmus")


@pytest.fixture(scope="module")
def systems(tmp_path_factory):
    from harness.scenarios import PreparedSystems

    return PreparedSystems(tmp_path_factory.mktemp("sweep_systems"))


@pytest.mark.parametrize("name", list(LAWS))
def test_build_simulate_and_sweep_run_each_controller(name, build_dir, systems, tmp_path):
    assert main(["build", "--controller", name, "--segments", "2", "--out", str(build_dir)]) == 0
    model = LAWS[name]
    suffix = "_ZVD" if name.endswith("-zvd") else ""
    assert (build_dir / f"{model}_2x2.fmu").is_file()
    ssp = build_dir / f"FlexibleArmSystem_2x2_{model}{suffix}.ssp"
    ssd = read_ssd(str(ssp), validate=True)  # raises on a schema violation
    assert {c.name for c in ssd.system.elements} == {"plant", "controller"}
    assert any(c.endConnector == "tau[2]" for c in ssd.system.connections)

    out = tmp_path / "sim"
    assert main(["simulate", "rest", "--controller", name, "--segments", "2", "--step", "1e-3", "--stop-time", "0.05",
                 "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["controller"] == name and summary["stop_time"] == pytest.approx(0.05)
    header = (out / "results.csv").read_text().splitlines()[0].split(",")
    assert "controller.tau[1]" in header and "controller.theta_ref[2]" in header

    from harness.sweep import execute_run

    res = execute_run("rest", {"controller": name, "segments": 2, "step": 1e-3, "stop_time": 0.05,
                               "coupling": "gauss-seidel"}, systems, tmp_path, keep=True)
    assert res["row"]["status"] == "ok", res["row"]
    assert json.loads(res["files"]["summary.json"])["controller"] == name
