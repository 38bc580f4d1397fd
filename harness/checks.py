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


@dataclass
class Check:
    """One verdict: the contract's ``{"name", "passed", "value", "limit", "unit", "detail"}``."""

    name: str
    passed: bool
    value: float
    limit: float
    unit: str
    detail: str

    def to_dict(self) -> dict:
        d = asdict(self)
        d["passed"] = bool(d["passed"])
        d["value"] = float(d["value"])
        d["limit"] = float(d["limit"])
        return d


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
    """Scale of the energy that moved (J): ``max |W_in| + W_damp + W_fric + max |E - E(0)|``."""
    E = stored_energy(result, prefix)
    return float(np.max(np.abs(_field(result, "W_in", prefix))) + _field(result, "W_damp", prefix)[-1]
                 + _field(result, "W_fric", prefix)[-1] + np.max(np.abs(E - E[0])))


def check_energy_conservation(result, limit: float = 1e-7, prefix: str = "",
                              name: str = "energy conservation") -> Check:
    """Max relative drift ``|E(t) - E(0)| / E(0)`` of a run with no damping, friction or input."""
    E = stored_energy(result, prefix)
    drift = float(np.max(np.abs(E - E[0])) / abs(E[0])) if E[0] != 0 else float("inf")
    return Check(name, bool(drift <= limit), drift, limit, "1",
                 f"E(0) = {E[0]:.6g} J over {result['time'][-1]:.3g} s")


def check_energy_balance(result, limit: float = 1e-6, prefix: str = "",
                         name: str = "plant energy balance") -> Check:
    """Max ``|ledger residual|`` relative to the energy throughput."""
    r = ledger_residual(result, prefix)
    scale = energy_throughput(result, prefix)
    value = float(np.max(np.abs(r)) / scale) if scale > 0 else float("inf")
    k = int(np.argmax(np.abs(r)))
    return Check(name, bool(value <= limit), value, limit, "1",
                 f"max |residual| {abs(r[k]):.3g} J at t = {result['time'][k]:.4g} s; throughput {scale:.4g} J")


def check_passivity(result, prefix: str = "", rel_tol: float = 1e-6,
                    name: str = "plant passivity") -> Check:
    """Supplied work never below the change of stored energy: ``min_t (W_in - (E - E(0)))``.

    The margin equals the dissipated energy ``W_damp + W_fric``; round-off of the
    integration (``rel_tol`` of the throughput) is allowed below zero.
    """
    E = stored_energy(result, prefix)
    margin = _field(result, "W_in", prefix) - (E - E[0])
    tol = rel_tol * energy_throughput(result, prefix)
    m = float(np.min(margin))
    dissipated = float(_field(result, "W_damp", prefix)[-1] + _field(result, "W_fric", prefix)[-1])
    return Check(name, bool(m >= -tol), m, -tol, "J",
                 f"final margin {margin[-1]:.6g} J = dissipated {dissipated:.6g} J")


def observed_orders(n_segments, errors) -> np.ndarray:
    """Convergence orders between successive segment counts: ``log(e_k/e_k+1) / log(N_k+1/N_k)``."""
    n, e = np.asarray(n_segments, float), np.asarray(errors, float)
    return np.log(e[:-1] / e[1:]) / np.log(n[1:] / n[:-1])


def check_order(n_segments, errors, min_order: float, name: str, last: int = 2) -> Check:
    """The observed order over the ``last`` finest refinements is at least ``min_order``."""
    orders = observed_orders(n_segments, errors)
    value = float(np.min(orders[-last:]))
    return Check(name, bool(value >= min_order), value, min_order, "1",
                 "orders " + ", ".join(f"{o:.3f}" for o in orders) + " for N = "
                 + ", ".join(str(int(n)) for n in n_segments))
