"""Every ``.ssp`` the project writes validates against the SSP 1.0 schemas (fmpy's ``read_ssd``
with ``validate=True``): the torque and interface systems of several topologies and
discretizations, with the FMUs' defaults and with a scenario's parameters and stop time."""
import pytest
from fmpy.ssp.ssd import read_ssd

from harness.build import build_system, write_system
from harness.scenarios import make_scenario
from harness.engine.ssp import read_ssp


def _valid(ssp):
    ssd = read_ssd(str(ssp), validate=True)  # raises on a schema violation
    assert ssd.system.elements and ssd.system.connections
    return ssd


@pytest.mark.parametrize("kind", ["torque", "interface"])
def test_the_default_systems_validate(system_2x4, fmu_dir, kind):
    ssp = build_system(2, 4, "paper", fmu_dir, reuse=True, kind=kind)["ssp"]
    ssd = _valid(ssp)
    assert [e.name for e in ssd.system.elements] == (["plant", "controller"] if kind == "torque"
                                                      else ["controller", "plant"])


@pytest.mark.parametrize("scenario", ["straight", "loop"])
@pytest.mark.parametrize("kind", ["torque", "interface"])
def test_the_scenario_systems_validate(system_2x4, tmp_path, scenario, kind):
    """What ``flexarm simulate`` writes: every parameter (Real, Integer, String) and a default experiment."""
    sc = make_scenario(scenario)
    p = sc.fmu_parameters()
    ssp = write_system(system_2x4["plant"], system_2x4["controller"], 2, 4, tmp_path / f"{scenario}_{kind}.ssp",
                       p["plant"], p["controller"], sc.stop_time, kind)
    _valid(ssp)
    assert read_ssp(ssp, tmp_path / "x").stop_time == sc.stop_time  # (fmpy's reader skips the experiment)


@pytest.mark.parametrize("topology", [(1, 6, "paper"), (3, 2, "second-order")])
def test_other_topologies_validate(tmp_path, topology):
    for kind in ("torque", "interface"):
        _valid(build_system(*topology, tmp_path, reuse=True, kind=kind)["ssp"])


@pytest.mark.parametrize("kind", ["torque", "interface"])
def test_the_fmi3_systems_validate(tmp_path, kind):
    """The FMI 3.0 twins' systems: SSP 1.0 has no arrays, so they name array elements like FMI 2.0."""
    _valid(build_system(2, 4, "paper", tmp_path, kind=kind, fmi_version=3)["ssp"])
