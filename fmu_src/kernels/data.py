"""The model and the held inputs as the kernels take them: tuples of contiguous float arrays
(and a few scalars), of lengths that grow no faster than the chain.

The state layout is the plant's (:mod:`fmu_src.plant`):
``y = [q, dq, tau_f, W_in, W_damp, W_fric, W_if_ref, W_if_damp, I_if]``.
"""
from __future__ import annotations

import numpy as np


def tip_weights(model) -> np.ndarray:
    """The weight ``w_i`` of the last spring in the tip frame of link ``i``,
    ``psi_i = beta_iN + w_i (beta_iN - beta_i,N-1)`` (``alpha_i`` for ``beta_i,N-1`` on a
    one-bar link), read off the model's tip frame (``psi_i = W_i z``, ``W`` its
    ``tip_frame_rows``): minus the coefficient of that angle. 0 for the paper's tip frame rigid
    with the last bar, :data:`fmu_src.model.TIP_EXTRAPOLATION` for second-order links of
    N >= 2 bars, 1 for one bar (``psi = 2 beta_1 - alpha``)."""
    n, N = model.n_links, model.n_segments
    W = model.tip_frame_rows
    return np.array([0.0 - W[i, n + i * N + N - 2 if N >= 2 else i] for i in range(n)])


def model_data(model, params):
    """Constants of one :class:`~fmu_src.model.ArmModel` as the kernels take them (a tuple).

    The kernels see the arm as a serial chain of ``n_q`` bodies in the order
    ``hub_1, bar_11 .. bar_1N, hub_2, ...``, each on a hinge relative to the one before: the
    hub's joint angle ``chi_i = theta_i + w_(i-1) phi_(i-1)N`` (the rotor turns with the tip
    frame of the link before it), a bar's joint angle its spring angle ``phi_ij``. Bars carry
    the point mass at their far end (hubs' and payload's masses included), hubs their rotor
    inertia, the last bar the payload's inertia when the tip frame is rigid with it; with the
    second-order tip frame the payload's inertia is a rank-one term (``payload_sm``). All
    arrays are of length n_q, n_bars or n_links: nothing here grows faster than the chain."""
    f = lambda a: np.ascontiguousarray(np.asarray(a, float))  # noqa: E731
    n, N = model.n_links, model.n_segments
    nb = n + n * N
    w = tip_weights(model)
    mass, rot, length = np.zeros(nb), np.zeros(nb), np.zeros(nb)
    mu = model.point_mass
    for i in range(n):
        h = i * (N + 1)
        rot[h] = params.J_hub[i]
        for j in range(N):
            k = h + 1 + j
            length[k] = params.eta[i]
            mass[k] = mu[i * N + j + 1]
    payload_sm = 0.0
    if params.discretization == "paper":
        rot[nb - 1] += params.J_payload
    else:
        payload_sm = float(params.J_payload)
    return (int(n), int(N), f(w), f(mass), f(rot), f(length), f(model.spring_b), f(model.spring_c),
            f(model.bar_length), np.ascontiguousarray(model.tip_point - 1, dtype=np.int64), float(params.gravity),
            f(params.tau_S), f(params.tau_C), f(params.v_s), f(params.k_f), payload_sm, f(model._lS))


def input_data(inputs, n_links):
    """Held :class:`~fmu_src.plant.PlantInputs` as the kernels take them (a tuple)."""
    f = lambda a: np.ascontiguousarray(np.asarray(a, float))  # noqa: E731
    itf = inputs.interface
    z2 = np.zeros((n_links, 2))
    if itf is not None and itf.active():
        on, K, C, t0, a0, v0, acc = True, f(itf.K), f(itf.C), float(itf.t0), f(itf.a0), f(itf.v0), f(itf.acc)
        if itf.offset is not None and itf.h_offset > 0.0:
            off, t_off, h_off = f(itf.offset), float(itf.t_offset), float(itf.h_offset)
            voff = z2 if itf.voffset is None else f(itf.voffset)
        else:
            off, t_off, h_off, voff = z2, 0.0, 0.0, z2
    else:
        z = np.zeros(n_links)
        on, K, C, t0, a0, v0, acc, off, t_off, h_off, voff = False, z, z, 0.0, z2, z2, z2, z2, 0.0, 0.0, z2
    return (f(inputs.tau), f(np.ravel(inputs.M)), f(inputs.F_tip), on, K, C, t0, a0, v0, acc, off, t_off, h_off,
            voff)
