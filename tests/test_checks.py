"""Each check passes on a good result and fails on a corrupted one."""
import json

import numpy as np
import pytest

from harness.verification import checks as ck
from harness.cli import main


def synthetic(n=200, leak=0.0, active=0.0):
    """A ledger that balances exactly: E falls by what damping took, W_in = 0."""
    t = np.linspace(0, 1, n)
    dtype = np.dtype([(k, float) for k in ("time", "E_kin", "E_el", "E_fric", "E_grav", "W_in",
                                           "W_damp", "W_fric")])
    r = np.zeros(n, dtype)
    r["time"] = t
    W_damp = 0.1 * t
    r["W_damp"] = W_damp
    r["E_kin"] = 0.5 - W_damp + leak * t + active * t  # an active element: energy from nowhere
    r["E_el"] = 0.2
    return r


def test_energy_balance_fails_on_a_leak():
    assert ck.check_energy_balance(synthetic()).passed
    assert not ck.check_energy_balance(synthetic(leak=1e-4)).passed


def test_dissipation_sign_fails_on_a_negative_damper_that_the_ledger_balances():
    good = ck.check_dissipation_sign(synthetic())
    assert good.passed and good.kind == "consistency" and good.relation == "<="
    r = synthetic()
    r["W_damp"] = -r["W_damp"]                   # a negative damper, booked consistently:
    r["E_kin"] = 0.5 - r["W_damp"]
    assert ck.check_energy_balance(r).passed     # the ledger closes
    assert not ck.check_dissipation_sign(r).passed
    none = synthetic()
    none["W_damp"] = 0.0
    na = ck.check_dissipation_sign(none)         # nothing dissipated: not applicable, never passed
    assert na.relation == "n/a" and na.passed is None and not na.failed
    assert na.to_dict()["passed"] is None


def test_a_check_needs_a_known_relation_and_kind():
    with pytest.raises(ValueError, match="relation"):
        ck.Check("x", True, 1.0, 1.0, "m", "", "<", "independent")
    with pytest.raises(ValueError, match="kind"):
        ck.Check("x", True, 1.0, 1.0, "m", "", "<=", "self")


def test_conservation_fails_on_drift():
    r = synthetic()
    r["W_damp"] = 0
    r["E_kin"] = 0.5
    assert ck.check_energy_conservation(r).passed
    r["E_kin"] += 1e-5 * r["time"]
    assert not ck.check_energy_conservation(r).passed


def test_order_fails_on_wrong_order():
    N = np.array([4, 8, 16, 32])
    assert ck.check_order(N, 1.0 / N ** 2, 1.9, "second").passed
    assert not ck.check_order(N, 1.0 / N, 1.9, "first is not second").passed
    assert abs(ck.observed_orders(N, 3.0 / N)[0] - 1.0) < 1e-12


def test_verify_quick_writes_report_and_summary(tmp_path):
    rc = main(["verify", "--quick", "--quiet", "--out", str(tmp_path)])
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert rc == (0 if summary["passed"] else 1)
    assert summary["passed"], [c for c in summary["checks"] if not c["passed"]]
    for c in summary["checks"]:
        assert set(c) == {"name", "passed", "value", "limit", "unit", "detail", "relation", "kind"}
        assert c["relation"] in ck.RELATIONS and c["kind"] in ck.KINDS and c["unit"] != "1", c
        assert (c["passed"] is None) == (c["relation"] == "n/a"), c
    kinds = {c["kind"] for c in summary["checks"]}
    assert kinds == {"independent", "consistency", "data"}
    page = (tmp_path / "report.html").read_text()
    assert "data:image/png;base64," in page and "PASS" in page


def closed_loop(n=300, created=0.0, dissipated=0.05, active_controller=0.0, W_ref=0.0):
    """A closed-loop ledger: U_c hands energy to the arm, which dissipates some of it.

    ``created`` J appear from the coupling (W_in exceeds what the controller gave);
    ``active_controller`` J reach the arm beyond U_c(0) - U_c with a frozen reference.
    """
    t = np.linspace(0, 1, n)
    names = ("time", "plant.E_kin", "plant.E_el", "plant.E_fric", "plant.E_grav", "plant.W_in", "plant.W_damp",
             "plant.W_fric", "controller.U_c", "controller.W_ref", "controller.W_cdamp")
    r = np.zeros(n, np.dtype([(k, float) for k in names]))
    r["time"] = t
    given = 0.5 * t                              # what the controller hands over (J)
    r["controller.U_c"] = 1.0 - given + W_ref * t
    r["controller.W_ref"] = W_ref * t
    r["plant.W_in"] = given + created * t + active_controller * t
    r["plant.W_damp"] = dissipated * t
    r["plant.E_kin"] = r["plant.W_in"] - r["plant.W_damp"]
    return r


def test_system_balance_and_coupling_energy_fail_on_created_energy():
    good = closed_loop()
    assert ck.check_system_balance(good).passed
    assert np.allclose(ck.coupling_energy(good), 0.0)
    bad = closed_loop(created=1e-3)
    assert not ck.check_system_balance(bad).passed
    assert ck.coupling_energy(bad)[-1] == pytest.approx(1e-3)


def test_passivity_observer_fails_when_the_coupling_outruns_dissipation():
    assert ck.check_cosim_passivity(closed_loop(created=0.04, dissipated=0.05)).passed
    bad = closed_loop(created=0.06, dissipated=0.05)
    check = ck.check_cosim_passivity(bad)
    # the value is the observer relative to the dissipated energy: (0.05 - 0.06) / 0.05
    assert not check.passed and check.value == pytest.approx(-0.2, rel=1e-6)
    good = ck.check_cosim_passivity(closed_loop(created=0.0, dissipated=0.05))
    assert good.passed and good.value == pytest.approx(1.0, rel=1e-9)  # nothing created: observer = dissipated
    na = ck.check_cosim_passivity(closed_loop(created=0.0, dissipated=0.0))
    assert na.relation == "n/a" and na.passed is None  # nothing dissipated: nothing to measure


def test_controller_passivity_fails_on_an_active_controller_or_a_moving_reference():
    good = ck.check_controller_passivity(closed_loop())
    assert good.passed and good.value == pytest.approx(0.0, abs=1e-9)  # a lossless law: no margin
    assert not ck.check_controller_passivity(closed_loop(active_controller=0.01)).passed
    assert not ck.check_controller_passivity(closed_loop(W_ref=0.1)).passed


def test_positive_real_fails_on_a_non_positive_real_system():
    w = np.logspace(-2, 2, 200)
    s = 1j * w
    assert ck.check_positive_real(w, (1 / (s + 1))[:, None, None]).passed
    assert not ck.check_positive_real(w, ((s - 1) / (s + 1))[:, None, None]).passed
    # A 2x2 with an active coupling: Hermitian part indefinite.
    G = np.zeros((w.size, 2, 2), complex)
    G[:, 0, 0] = G[:, 1, 1] = 1 / (s + 1)
    G[:, 0, 1] = 3.0
    assert not ck.check_positive_real(w, G).passed


def test_a_section_that_raises_becomes_a_failed_check_and_the_rest_goes_on():
    from harness.verify import run_section

    def diverging():
        raise RuntimeError("closed-loop integration diverged at t = 0.0017 s\nsecond line")

    checks = []
    assert run_section(checks, "controller passivity", diverging) is None
    assert run_section(checks, "fine", lambda x: x + 1, 1) == 2
    assert len(checks) == 1
    c = checks[0].to_dict()
    assert c["name"] == "controller passivity: ran to completion" and c["passed"] is False
    assert c["detail"] == "RuntimeError: closed-loop integration diverged at t = 0.0017 s\nsecond line"  # whole


def test_richardson_finds_the_order_and_the_limit_of_a_known_sequence():
    N = np.array([4, 8, 16, 32, 64])
    second = 1.5 + 0.3 / N ** 2 + 0.05 / N ** 3
    r = ck.richardson(N, second)
    assert r["orders"][-1] == pytest.approx(2.0, abs=0.05)
    assert r["limit"] == pytest.approx(1.5, abs=1e-6)
    assert abs(r["errors"][-1]) < 1e-4
    # a first-order sequence reads as first order (what the closed-loop check refuses below 1.5) ...
    first = ck.richardson(N, 1.5 + 0.3 / N)
    assert first["orders"][-1] == pytest.approx(1.0, abs=1e-9) and first["limit"] == pytest.approx(1.5, abs=1e-12)
    # ... and counts that do not double are refused
    with pytest.raises(ValueError, match="must double"):
        ck.richardson([4, 8, 12], [1.0, 2.0, 3.0])
