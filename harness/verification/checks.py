"""Verification checks: small functions over results, each returning a :class:`Check`.

A result is a numpy structured array with a ``time`` field and the plant's
ledger fields (``E_kin``, ``E_el``, ``E_fric``, ``E_grav``, ``W_in``,
``W_damp``, ``W_fric``), optionally prefixed (``plant.E_kin``). Every check
can fail: the tests feed each a corrupted result.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

STORED = ("E_kin", "E_el", "E_fric", "E_grav")


#: How a check's value is compared with its limit: ``"<="`` (value <= limit), ``">="``
#: (value >= limit), ``"within"`` (|value| <= limit), ``"n/a"`` (there was nothing to measure:
#: not applicable, reported as such and never as passed).
RELATIONS = ("<=", ">=", "within", "n/a")
#: What a check compares with: ``"independent"`` (a reference written without the model: closed
#: forms, the exact elastica, another engine, the paper's law or results), ``"consistency"``
#: (the code against itself: its own ledgers, its own monolithic reference, a property every
#: internally consistent law has), ``"data"`` (stored data, no model involved).
KINDS = ("independent", "consistency", "data")


@dataclass
class Check:
    """One verdict: the contract's ``{"name", "passed", "value", "limit", "unit", "detail"}`` plus
    ``relation`` (one of :data:`RELATIONS`) and ``kind`` (one of :data:`KINDS`).

    A check with ``relation = "n/a"`` had nothing to measure: its ``passed`` is None in
    :meth:`to_dict` (``null`` in JSON), which counts as neither passed nor failed."""

    name: str
    passed: bool
    value: float
    limit: float
    unit: str
    detail: str
    relation: str
    kind: str

    def __post_init__(self):
        if self.relation not in RELATIONS:
            raise ValueError(f"invalid relation = {self.relation!r} of check {self.name!r}: one of {RELATIONS}")
        if self.kind not in KINDS:
            raise ValueError(f"invalid kind = {self.kind!r} of check {self.name!r}: one of {KINDS}")
        if self.relation == "n/a":
            self.passed = None

    @property
    def applicable(self) -> bool:
        return self.relation != "n/a"

    @property
    def failed(self) -> bool:
        """Applicable and not passed (an n/a check never fails, and never passes)."""
        return self.applicable and not self.passed

    def to_dict(self) -> dict:
        d = asdict(self)
        d["passed"] = None if not self.applicable else bool(d["passed"])
        d["value"] = float(d["value"])
        d["limit"] = float(d["limit"])
        return d


def not_applicable(name: str, kind: str, unit: str, detail: str, limit: float = float("nan")) -> Check:
    """A check that had nothing to measure (``relation = "n/a"``, ``passed`` None)."""
    return Check(name, None, float("nan"), limit, unit, detail, "n/a", kind)


def _field(result, name, prefix):
    return np.asarray(result[prefix + name], float)


def stored_energy(result, prefix: str = "") -> np.ndarray:
    """``E_kin + E_el + E_fric + E_grav`` (J) per row."""
    return sum(_field(result, n, prefix) for n in STORED)


def ledger_residual(result, prefix: str = "") -> np.ndarray:
    """``E(t) - E(0) - (W_in - W_damp - W_fric)`` (J) per row: zero for an exact ledger."""
    E = stored_energy(result, prefix)
    W = _field(result, "W_in", prefix) - _field(result, "W_damp", prefix) - _field(result, "W_fric", prefix)
    return E - E[0] - W


def energy_throughput(result, prefix: str = "") -> float:
    """Scale of the energy that moved (J): ``max |W_in| + |W_damp| + |W_fric| + max |E - E(0)|``."""
    E = stored_energy(result, prefix)
    # |.| of the dissipated energies: a wrong-signed damper must not shrink the scale to nothing
    return float(np.max(np.abs(_field(result, "W_in", prefix))) + abs(_field(result, "W_damp", prefix)[-1])
                 + abs(_field(result, "W_fric", prefix)[-1]) + np.max(np.abs(E - E[0])))


def check_energy_conservation(result, limit: float = 1e-7, prefix: str = "",
                              name: str = "energy conservation") -> Check:
    """Max relative drift ``|E(t) - E(0)| / E(0)`` of a run with no damping, friction or input."""
    E = stored_energy(result, prefix)
    drift = float(np.max(np.abs(E - E[0])) / abs(E[0])) if E[0] != 0 else float("inf")
    return Check(name, bool(drift <= limit), drift, limit, "relative to E(0)",
                 f"E(0) = {E[0]:.6g} J over {result['time'][-1]:.3g} s", "<=", "consistency")


def check_energy_balance(result, limit: float = 1e-6, prefix: str = "",
                         name: str = "plant energy balance") -> Check:
    """Max ``|ledger residual|`` relative to the energy throughput."""
    r = ledger_residual(result, prefix)
    scale = energy_throughput(result, prefix)
    value = float(np.max(np.abs(r)) / scale) if scale > 0 else float("inf")
    k = int(np.argmax(np.abs(r)))
    return Check(name, bool(value <= limit), value, limit, "relative to the energy throughput",
                 f"max |residual| {abs(r[k]):.3g} J at t = {result['time'][k]:.4g} s; throughput {scale:.4g} J",
                 "<=", "consistency")


def _relative_margin(result, margin, reference, tol):
    """``min_{t > 0} margin / reference`` over the rows where ``reference`` (the energy dissipated
    or released so far) is above 100 ``tol``: at t = 0 both are 0 by construction, and just after
    it their ratio is round-off. Returns ``(value, row)``, or ``(None, last row)`` if there is no
    such row: nothing was dissipated, so there is nothing to measure (the caller reports the
    check as not applicable)."""
    t = np.asarray(result["time"], float)
    rows = np.flatnonzero((t > t[0]) & (np.abs(reference) > 100 * tol))
    if rows.size == 0:
        return None, t.size - 1
    ratio = margin[rows] / np.abs(reference[rows])
    k = int(np.argmin(ratio))
    return float(ratio[k]), int(rows[k])


def check_dissipation_sign(result, prefix: str = "", rel_tol: float = 1e-9,
                           name: str = "plant: dissipated energy never decreases") -> Check:
    """The structure's and the friction's dissipated energies ``W_damp`` and ``W_fric`` never
    decrease: the Rayleigh damper and the friction joint only take energy out.

    Unlike the ledger (:func:`check_energy_balance`), which a negative damper closes as well as a
    positive one, this fails on a dissipation with the wrong sign however consistently it is
    booked. The value is the largest decrease of either over one output interval relative to the
    final dissipated energy (``rel_tol`` of it allowed for the integrator's round-off); not
    applicable if nothing was dissipated."""
    W = {k: _field(result, k, prefix) for k in ("W_damp", "W_fric")}
    total = float(abs(W["W_damp"][-1]) + abs(W["W_fric"][-1]))
    if total <= 0.0:
        return not_applicable(name, "consistency", "relative to the dissipated energy",
                              "nothing was dissipated (W_damp = W_fric = 0)", rel_tol)
    drops = {k: float(max(0.0, -np.min(np.diff(w)))) if w.size > 1 else 0.0 for k, w in W.items()}
    value = max(drops.values()) / total
    return Check(name, bool(value <= rel_tol and W["W_damp"][-1] >= 0 and W["W_fric"][-1] >= 0), value, rel_tol,
                 "relative to the dissipated energy",
                 f"W_damp {W['W_damp'][-1]:.6g} J, W_fric {W['W_fric'][-1]:.6g} J at the end; largest decrease "
                 f"over one interval: W_damp {drops['W_damp']:.3g} J, W_fric {drops['W_fric']:.3g} J", "<=", "consistency")


def observed_orders(n_segments, errors) -> np.ndarray:
    """Convergence orders between successive segment counts: ``log(e_k/e_k+1) / log(N_k+1/N_k)``."""
    n, e = np.asarray(n_segments, float), np.asarray(errors, float)
    return np.log(e[:-1] / e[1:]) / np.log(n[1:] / n[:-1])


def richardson(n_segments, values) -> dict:
    """The limit of a quantity computed at segment counts that double, from its finest three.

    ``values[k]`` at ``n_segments[k]`` (each twice the one before). With ``d_k = v_k+1 - v_k``,
    the observed orders are ``log2(d_k / d_k+1)`` (one per triple), and the limit is
    ``v_last + d_last / (2^p - 1)`` with ``p`` the finest order. Returns ``{"limit", "orders",
    "errors"}`` (``errors``: each value's distance from the limit). Raises ``ValueError`` unless
    the counts double and there are at least three."""
    n, v = np.asarray(n_segments, float), np.asarray(values, float)
    if n.size < 3 or not np.allclose(n[1:] / n[:-1], 2.0):
        raise ValueError(f"richardson: the segment counts must double, at least three: {n_segments!r}")
    d = np.diff(v)
    with np.errstate(divide="ignore", invalid="ignore"):
        orders = np.log2(np.abs(d[:-1] / d[1:]))
    p = orders[-1]
    limit = v[-1] + d[-1] / (2.0 ** p - 1.0) if np.isfinite(p) and p > 0 else v[-1]
    return {"limit": float(limit), "orders": orders, "errors": v - limit}


def check_order(n_segments, errors, min_order: float, name: str, last: int = 2) -> Check:
    """The observed order over the ``last`` finest refinements is at least ``min_order``."""
    orders = observed_orders(n_segments, errors)
    value = float(np.min(orders[-last:]))
    return Check(name, bool(value >= min_order), value, min_order, "order (error ~ N^-p)",
                 "orders " + ", ".join(f"{o:.3f}" for o in orders) + " for N = "
                 + ", ".join(str(int(n)) for n in n_segments), ">=", "independent")


# ------------------------------------------------------------------ the closed loop
# A closed-loop result has the plant's ledger under ``plant.`` and the
# controller's under ``controller.`` (``U_c``, ``W_ref``, ``W_cdamp``).

def virtual_potential(result, Kc) -> np.ndarray:
    """``U_c`` (J) recomputed from the plant's recorded tips and the desired points:
    ``sum_i Kc_i/2 |p_i - x_des_i|^2``, the virtual springs' energy at the plant's state
    (with Jacobi coupling the controller's own ``U_c`` output lags the plant by a step)."""
    Kc = np.atleast_1d(np.asarray(Kc, float))
    n = 1
    while f"plant.x_tip[{n + 1}]" in result.dtype.names:
        n += 1
    Kc = np.broadcast_to(Kc, (n,))
    return sum(0.5 * Kc[i - 1] * ((_field(result, f"x_tip[{i}]", "plant.") - _field(result, f"x_des[{i}]", "controller.")) ** 2
                                  + (_field(result, f"y_tip[{i}]", "plant.") - _field(result, f"y_des[{i}]", "controller.")) ** 2)
               for i in range(1, n + 1))


def uses_interface_springs(result) -> bool:
    """Whether the plant integrated the virtual springs itself (the ``interface`` systems)."""
    names = result.dtype.names
    return ("plant.W_if_ref" in names and bool(np.any(_field(result, "W_if_ref", "plant.") != 0)
                                                 or np.any(_field(result, "U_if", "plant.") != 0)))


def applied_torque(result, name: str) -> np.ndarray:
    """The joint torque or lumped moment ``name`` (``"tau[1]"``, ``"M[2,3]"``) that acted on the
    arm (N m) per row: the controller's output in a torque system (held over the step that
    follows it), the plant's ``tau_if`` / ``M_if`` in an ``interface`` system
    (:func:`uses_interface_springs`: what the plant's interface springs applied, averaged over
    the step before the row). There the controller's ``tau`` and ``M`` are its law evaluated
    against the plant's state at its sample, connected to nothing: no torque ever took them."""
    base, _, index = name.partition("[")
    if base not in ("tau", "M"):
        raise ValueError(f"applied_torque: name = {name!r} must be tau[i] or M[i,j]")
    if uses_interface_springs(result):
        return _field(result, f"{base}_if[{index}", "plant.")
    return _field(result, name, "controller.")


def interface_ledger_residual(result) -> np.ndarray:
    """For an ``interface`` system (J) per row: ``(E + U_if) - (E + U_if)(0) -
    (W_if_ref - W_damp - W_fric - W_if_damp)``. The springs are inside the plant's
    step; what is left is the plant integrator's error plus the energy the anchors'
    sampled state (constant acceleration over a step, renewed every step) created."""
    E = stored_energy(result, "plant.") + _field(result, "U_if", "plant.")
    flows = (_field(result, "W_if_ref", "plant.") - _field(result, "W_damp", "plant.")
             - _field(result, "W_fric", "plant.") - _field(result, "W_if_damp", "plant."))
    return E - E[0] - flows


def coupling_energy(result, Kc=None) -> np.ndarray:
    """Energy the coupling created (J) per row: ``W_in - W_ctrl``.

    ``W_in`` is the work the plant received (integrated exactly inside the plant);
    ``W_ctrl = W_ref - W_cdamp - (U_c - U_c(0))`` is the work the controller
    delivered by its own account. They are equal for a continuous loop; the
    difference is what the exchange (hold, delay, sampling) created (> 0) or
    destroyed (< 0). Equivalently, the residual of the system ledger
    ``(E + U_c) - (E + U_c)(0) - (W_ref - W_damp - W_fric - W_cdamp)``.

    With ``Kc`` (N/m, per link) ``U_c`` is taken at the plant's recorded state
    (:func:`virtual_potential`) instead of the controller's output, which with
    Jacobi coupling was computed from the plant's state one step earlier. That is
    the consistent choice when ``W_ref`` and ``W_cdamp`` vanish (a held pose, no
    control damping); with a moving reference keep the controller's own account
    (``Kc=None``), whose ``W_ref`` and ``U_c`` are both taken on its inputs.

    For an ``interface`` system (:func:`uses_interface_springs`) this is
    :func:`interface_ledger_residual`.
    """
    if uses_interface_springs(result):
        return interface_ledger_residual(result)
    U = _field(result, "U_c", "controller.") if Kc is None else virtual_potential(result, Kc)
    W_ctrl = _field(result, "W_ref", "controller.") - _field(result, "W_cdamp", "controller.") - (U - U[0])
    return _field(result, "W_in", "plant.") - W_ctrl


def interface_throughput(result) -> float:
    """Energy that crossed the interface (J): the total variation of the plant's ``W_in``
    (for an ``interface`` system, of the anchors' work ``W_if_ref``)."""
    W = _field(result, "W_if_ref" if uses_interface_springs(result) else "W_in", "plant.")
    return float(np.sum(np.abs(np.diff(W))))


def check_system_balance(result, limit: float = 1e-6, name: str = "closed loop: system energy balance") -> Check:
    """``max |coupling energy|`` relative to the interface throughput (a continuous loop closes it)."""
    r = coupling_energy(result)
    scale = interface_throughput(result) + abs(_field(result, "W_damp", "plant.")[-1])
    value = float(np.max(np.abs(r)) / scale) if scale > 0 else float("inf")
    return Check(name, bool(value <= limit), value, limit, "relative to the interface throughput",
                 f"max |W_in - W_ctrl| {np.max(np.abs(r)):.3g} J; throughput {scale:.4g} J", "<=", "consistency")


def passivity_observer(result, Kc=None) -> np.ndarray:
    """Hannaford-Ryu passivity observer of the coupled system (J) per row.

    The closed loop's only external port is the moving reference (work
    ``W_ref``); everything else is stored (``E + U_c``) or dissipated (structure,
    friction, control damper). The observer is the energy the system has
    absorbed beyond what it stores, ``W_ref - ((E + U_c) - (E + U_c)(0))``: it equals
    the dissipated energy minus the energy the coupling created
    (:func:`coupling_energy`, ``Kc`` as there). The coupled system is passive while it
    stays >= 0.
    """
    damper = "plant.W_if_damp" if uses_interface_springs(result) else "controller.W_cdamp"
    dissipated = (_field(result, "W_damp", "plant.") + _field(result, "W_fric", "plant.")
                  + np.asarray(result[damper], float))
    return dissipated - coupling_energy(result, Kc)


def check_cosim_passivity(result, rel_tol: float = 1e-6, Kc=None,
                          name: str = "co-simulation: passivity observer") -> Check:
    """The passivity observer relative to the energy dissipated so far, its minimum over t > 0:
    1 for a coupling that creates no energy, below 0 once the coupling has created more than the
    system dissipated (not passive: fails; ``rel_tol`` of the interface throughput allowed)."""
    po = passivity_observer(result, Kc)
    created = coupling_energy(result, Kc)
    dissipated = po + created
    tol = rel_tol * interface_throughput(result)
    value, k = _relative_margin(result, po, dissipated, tol)
    detail = (f"observer min {np.min(po):.3g} J, final {po[-1]:.4g} J (dissipated {dissipated[-1]:.4g} J, created "
              f"by the coupling {created[-1]:.4g} J)")
    if value is None:
        return not_applicable(name, "consistency", "relative to the dissipated energy",
                              "nothing dissipated above the round-off: " + detail, -rel_tol)
    return Check(name, bool(np.min(po) >= -tol and value >= -rel_tol), value, -rel_tol,
                 "relative to the dissipated energy",
                 f"observer / dissipated, minimum at t = {result['time'][k]:.4g} s; " + detail, ">=", "consistency")


def check_controller_passivity(result, rel_tol: float = 1e-6,
                               name: str = "controller: passive with a frozen reference") -> Check:
    """With the reference frozen (``W_ref = 0``) the arm never receives more than ``U_c(0) - U_c(t)``.

    The value is ``min_{t > 0} ((U_c(0) - U_c) - W_in) / (U_c(0) - U_c)``: the share of the
    energy the virtual spring gave up that the control damper took (0 without damping, in (0, 1]
    with); below 0 the law delivered energy it did not have (fails)."""
    W_ref = _field(result, "W_ref", "controller.")
    U = _field(result, "U_c", "controller.")
    released = U[0] - U
    margin = released - _field(result, "W_in", "plant.")
    tol = rel_tol * max(float(np.max(U)), 1e-300)
    value, k = _relative_margin(result, margin, released, tol)
    detail = (f"U_c(0) = {U[0]:.4g} J; final margin {margin[-1]:.4g} J = W_cdamp "
              f"{_field(result, 'W_cdamp', 'controller.')[-1]:.4g} J"
              + ("" if np.all(W_ref == 0.0) else "; the reference is not frozen (W_ref != 0)"))
    if value is None:
        if not np.all(W_ref == 0.0):
            return Check(name, False, float("nan"), -rel_tol, "relative to the released energy", detail, ">=",
                         "consistency")
        return not_applicable(name, "consistency", "relative to the released energy",
                              "the virtual spring released nothing above the round-off: " + detail, -rel_tol)
    ok = bool(np.all(W_ref == 0.0) and np.min(margin) >= -tol and value >= -rel_tol)
    return Check(name, ok, value, -rel_tol, "relative to the released energy",
                 f"margin / released, minimum at t = {result['time'][k]:.4g} s; " + detail, ">=", "consistency")


def check_positive_real(frequencies, G, rel_tol: float = 1e-9, name: str = "plant: positive real") -> Check:
    """A square transfer matrix is positive real on the grid: ``G(jw) + G(jw)^H >= 0``.

    ``G`` has shape (len(frequencies), m, m); the value is the smallest eigenvalue of
    the Hermitian part over the grid, scaled by the largest ``|G|``.
    """
    G = np.asarray(G)
    H = G + np.conj(np.transpose(G, (0, 2, 1)))
    lam = np.linalg.eigvalsh(H)[:, 0]
    scale = float(np.max(np.abs(G)))
    value = float(np.min(lam) / scale)
    k = int(np.argmin(lam))
    return Check(name, bool(value >= -rel_tol), value, -rel_tol, "relative to max |G|",
                 f"{len(frequencies)} frequencies {frequencies[0]:.3g}-{frequencies[-1]:.3g} rad/s; "
                 f"minimum at {frequencies[k]:.4g} rad/s", ">=", "consistency")
