"""The paper's Section 4 results, through the FMUs: both scenarios in full (the interface scheme at
1e-3 s, accurate to 1e-6 of max |phi_11| against the monolithic reference, which makes this
cheap), against what the paper reports: max |phi_11| about 1.2 deg (straight) and 0.8 deg (loop),
within the +/-25 % that 'about' allows, and a negligible tracking error."""
import pytest

from harness.scenarios import run_scenario

PAPER = {"straight": 1.2, "loop": 0.8}


@pytest.mark.parametrize("name", ["straight", "loop"])
def test_the_papers_scenario_gives_the_papers_deformation(tmp_path, name):
    s = run_scenario(name, tmp_path / name, step=1e-3, coupling="interface-gauss-seidel", figures=False)
    assert s["failed"] is False and s["stop_time"] == pytest.approx({"straight": 2.0, "loop": 4.0}[name])
    phi = s["max_abs_phi_deg"]["phi[1,1]"]
    assert abs(phi / PAPER[name] - 1) <= 0.25, phi
    assert max(s["max_tip_error_m"].values()) < 1e-4  # "negligible" (tens of micrometres)
    assert abs(s["coupling_energy_J"]) < 1e-6
