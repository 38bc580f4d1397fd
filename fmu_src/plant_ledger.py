"""What a plant's state is worth: its energy ledger (stored energies and the work integrals
carried in the state), the interface springs' energy and average torques, and the contract's
outputs. :class:`PlantLedger` is a part of :class:`fmu_src.plant.PlantSimulator`, whose state
(``y``, ``t``, ``model``, ``params``, ...) it reads."""
from __future__ import annotations

import numpy as np

from . import kernels as _kernels
from .friction import friction_energy


class PlantLedger:
    """The energy ledger and the outputs of a :class:`~fmu_src.plant.PlantSimulator`'s state.

    Reads the simulator's ``y``, ``t``, ``q``, ``dq``, ``tau_f``, ``model``, ``params``,
    ``compiled`` (and the kernels' model data ``_md``), ``inputs``, ``anchor_path``,
    ``interface_average`` and ``E0``; changes nothing."""

    def stored_energy(self, ledger: dict | None = None) -> float:
        """``E_kin + E_el + E_fric + E_grav`` (J) at the current state (or of a given ledger)."""
        led = self.energy_ledger() if ledger is None else ledger
        return led["E_kin"] + led["E_el"] + led["E_fric"] + led["E_grav"]

    def _energies_and_tips(self):
        """``(E_kin, E_el, E_grav, tips (n_links, 2))`` at the current state."""
        m, q = self.model, self.q
        if self.compiled:
            tips = np.empty((self.params.n_links, 2))
            E_kin, E_el, E_grav = _kernels.ledger_terms(self.y, self._md, tips)
            return E_kin, E_el, E_grav, tips
        return m.kinetic_energy(q, self.dq), m.elastic_energy(q), m.gravity_energy(q), m.tip_positions(q)

    def tips_and_ledger(self):
        """``(tips (n_links, 2) m, energy_ledger())`` at the current state, in one pass."""
        terms = self._energies_and_tips()
        return terms[3], self.energy_ledger(terms)

    def energy_ledger(self, _terms=None) -> dict:
        """The contract's ledger at the current state (J)."""
        p = self.params
        E_kin, E_el, E_grav, tips = self._energies_and_tips() if _terms is None else _terms
        w = self.y[self._i_w:]
        return {
            "E_kin": E_kin,
            "E_el": E_el,
            "E_fric": friction_energy(self.tau_f, p.k_f),
            "E_grav": E_grav,
            "W_in": float(w[0]),
            "W_damp": float(w[1]),
            "W_fric": float(w[2]),
            "U_if": self.interface_energy(tips),
            "W_if_ref": float(w[3]),
            "W_if_damp": float(w[4]),
        }

    def interface_energy(self, tips=None) -> float:
        """Energy in the interface springs (J) at the current state and time: with the
        anchors where the last step left them (where the next one starts), or, before
        the first step, where the inputs put them."""
        itf = self.anchor_path if self.anchor_path is not None else self.inputs.interface
        if itf is None or not itf.active():
            return 0.0
        pos = self.model.tip_positions(self.q) if tips is None else tips
        a, _ = itf.anchor(self.t)
        d = pos - a
        return 0.5 * float(itf.K @ (d * d).sum(axis=1))

    def ledger_residual(self) -> float:
        """``E(t) - E(0) - (W_in - W_damp - W_fric)`` (J); zero up to the tolerance."""
        led = self.energy_ledger()
        return self.stored_energy(led) - self.E0 - (led["W_in"] - led["W_damp"] - led["W_fric"])

    # ---------------------------------------------------------------- outputs
    def interface_torques(self):
        """``(tau_if (n_links,), M_if (n_links, n_segments))`` (N m): the joint torques and lumped
        moments the interface springs applied, averaged over the last step (impulse / step);
        zero before the first step and without interface springs.

        They are the inputs ``tau`` and ``M`` that would do the same work on the arm as the
        springs' tip forces (``sum_i J_i^T f_i``, mapped as the controller maps its law:
        ``M_ij = sum_{k>=j} Q_Phi_ik``)."""
        n, N = self.params.n_links, self.params.n_segments
        if not self.interface_average.any():  # no interface springs acted (the common case: no map needed)
            return np.zeros(n), np.zeros((n, N))
        Qz = np.zeros(self.n_q)
        Qz[n:] = self.interface_average
        Q = self.model.T.T @ Qz
        Q_Phi = Q[n:].reshape(n, N)
        return Q[:n].copy(), np.cumsum(Q_Phi[:, ::-1], axis=1)[:, ::-1].copy()

    def outputs(self) -> dict:
        """Every contract output at the current state, as arrays (SI units)."""
        m, p = self.model, self.params
        n = p.n_links
        q, dq = self.q, self.dq
        tips, ledger = self.tips_and_ledger()
        out = {
            "theta": q[:n].copy(),
            "dtheta": dq[:n].copy(),
            "phi": m.spring_angles(q),
            "dphi": m.spring_angles(dq),
            "x_tip": tips[:, 0],
            "y_tip": tips[:, 1],
            "tau_f": self.tau_f.copy(),
        }
        out["tau_if"], out["M_if"] = self.interface_torques()
        out.update(ledger)
        return out
