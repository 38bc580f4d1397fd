"""The energy ledger's stored terms in one compiled pass, O(n_q): the equations of
:meth:`fmu_src.model.ArmModel.kinetic_energy`, ``elastic_energy``, ``gravity_energy`` and
``tip_positions`` (the tests hold them equal to round-off), evaluated at every step of the
plant for its energy balance."""
from __future__ import annotations

import math

import numpy as np

from .chain import absolute_angles, joint_angles
from .runtime import njit


@njit(cache=True, error_model="numpy")
def ledger_terms(y, md, tips):
    """``(E_kin, E_el, E_grav)`` (J) at the state ``y``, and the link tips (m) into ``tips``
    (n_links, 2): ``ArmModel.kinetic_energy``, ``elastic_energy``, ``gravity_energy`` and
    ``tip_positions`` in one pass, O(n_q): the kinetic energy from the velocities of the
    chain's point masses and the rates of its bodies (:func:`model_data`)."""
    (n, N, w, mass, rot, length, spring_b, spring_c, bar_length, tip_last, gravity, tau_S, tau_C, v_s, k_f,
     payload_sm, lS) = md
    nb = n + n * N
    B = n * N
    gam = np.empty(nb)
    dgam = np.empty(nb)
    joint_angles(md, y, gam, dgam)
    E_kin = 0.0
    E_el = 0.0
    E_grav = 0.0
    A = 0.0
    Om = 0.0
    vx = 0.0
    vy = 0.0
    for k in range(nb):
        A += gam[k]
        Om += dgam[k]
        ca = math.cos(A)
        sa = math.sin(A)
        lk = length[k]
        vx -= lk * sa * Om
        vy += lk * ca * Om
        E_kin += mass[k] * (vx * vx + vy * vy) + rot[k] * Om * Om
    if payload_sm != 0.0:  # psi_n = beta_nN + w phi_nN
        dpsi = Om + w[n - 1] * dgam[nb - 1]
        E_kin += payload_sm * dpsi * dpsi
    for i in range(n):
        h = i * (N + 1)
        for j in range(N):
            E_el += spring_b[i * N + j] * (1.0 - math.cos(gam[h + 1 + j]))
    z = np.empty(nb)
    dz = np.empty(nb)
    absolute_angles(md, y, z, dz)
    px = 0.0
    py = 0.0
    i = 0
    for m in range(B):
        c = math.cos(z[n + m])
        s = math.sin(z[n + m])
        if gravity != 0.0:
            E_grav += gravity * lS[m] * s
        px += bar_length[m] * c
        py += bar_length[m] * s
        if i < n and m == tip_last[i]:
            tips[i, 0] = px
            tips[i, 1] = py
            i += 1
    return 0.5 * E_kin, E_el, E_grav
