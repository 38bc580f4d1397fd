"""Dynamic joint friction, paper eq. 12 (a Lund-Grenoble style model).

The friction torque ``tau_f`` is a state that acts on ``theta`` as ``-tau_f``::

    d tau_f/dt = k_f dtheta (1 - tau_f / tau_L(dtheta) sign(dtheta))
    tau_L(v)   = tau_C + (tau_S - tau_C) exp(-(v / v_s)^2)

Read as an element that stores ``tau_f^2 / (2 k_f)`` (the presliding spring)
and dissipates the rest, the power it takes from the joint, ``tau_f dtheta``,
splits exactly into ``d/dt (tau_f^2 / 2 k_f)`` and the dissipated power
``|dtheta| tau_f^2 / tau_L >= 0``. All arrays have shape (n_links,).
"""
from __future__ import annotations

import math

import numpy as np


def limit_torque(dtheta, tau_S, tau_C, v_s):
    """Stribeck limit torque ``tau_L(dtheta)`` (N m)."""
    return tau_C + (tau_S - tau_C) * np.exp(-(dtheta / v_s) ** 2)


def friction_rate(tau_f, dtheta, tau_S, tau_C, v_s, k_f):
    """``d tau_f / dt`` (N m/s) of eq. 12; zero where ``k_f = 0`` (friction off)."""
    tau_L = limit_torque(dtheta, tau_S, tau_C, v_s)
    # tau_L can be 0 only if tau_S = tau_C = 0: then there is no friction at all.
    ratio = np.divide(tau_f, tau_L, out=np.zeros_like(tau_f), where=tau_L > 0)
    return k_f * (dtheta - np.abs(dtheta) * ratio)


def friction_dissipation(tau_f, dtheta, tau_S, tau_C, v_s, k_f):
    """Power dissipated by friction (W), ``|dtheta| tau_f^2 / tau_L >= 0``, summed over joints."""
    tau_L = limit_torque(dtheta, tau_S, tau_C, v_s)
    on = (k_f > 0) & (tau_L > 0)
    return float(np.sum(np.where(on, np.abs(dtheta) * tau_f ** 2 / np.where(on, tau_L, 1.0), 0.0)))


def friction_energy(tau_f, k_f):
    """Energy stored in the friction states (J), ``sum tau_f^2 / (2 k_f)`` over joints with ``k_f > 0``."""
    # a scalar loop: it runs at every output, for a handful of joints
    return float(sum(tf * tf / (2.0 * kf) for tf, kf in zip(np.ravel(tau_f).tolist(), np.ravel(k_f).tolist())
                     if kf > 0))


def friction_terms(tau_f, dtheta, tau_S, tau_C, v_s, k_f):
    """``(d tau_f/dt (n_links,), dissipated power (W))`` in one pass: :func:`friction_rate`
    and :func:`friction_dissipation` sharing ``tau_L``. The integrator's hot path:
    a scalar loop, because a handful of joints is far cheaper in floats than in
    numpy calls."""
    n = len(tau_f)
    rate = np.empty(n)
    power = 0.0
    for i in range(n):
        v, tf, kf = float(dtheta[i]), float(tau_f[i]), float(k_f[i])
        tau_L = tau_C[i] + (tau_S[i] - tau_C[i]) * math.exp(-(v / v_s[i]) ** 2)
        if kf > 0.0 and tau_L > 0.0:
            ratio = tf / tau_L
            rate[i] = kf * (v - abs(v) * ratio)
            power += abs(v) * tf * ratio
        else:
            rate[i] = kf * v
    return rate, power
