"""Each check passes on a good result and fails on a corrupted one."""
import json

import numpy as np

from harness import checks as ck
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


def test_passivity_fails_on_an_active_element():
    assert ck.check_passivity(synthetic()).passed
    assert not ck.check_passivity(synthetic(active=0.2)).passed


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
        assert set(c) == {"name", "passed", "value", "limit", "unit", "detail"}
    page = (tmp_path / "report.html").read_text()
    assert "data:image/png;base64," in page and "PASS" in page
