"""Input shaping (Singer and Seering): ZV and ZVD shapers and the modes they are designed on.

A shaper is a train of impulses ``(A_k, t_k)``, ``sum A_k = 1``, convolved with a reference:
``r_s(t) = sum_k A_k r(t - t_k)``. For a mode of natural frequency ``omega`` (rad/s) and damping
ratio ``zeta``, with ``K = exp(-zeta pi / sqrt(1 - zeta^2))`` and the damped half period
``T/2 = pi / (omega sqrt(1 - zeta^2))``:

* ZV:  ``A = [1, K] / (1 + K)``, ``t = [0, T/2]``: the residual vibration of that mode is zero;
* ZVD: ``A = [1, 2K, K^2] / (1 + K)^2``, ``t = [0, T/2, T]``: zero, and zero slope with respect
  to the frequency (robust to modelling error).

Shapers for several modes are convolved. The modes come from the arm's own linearization at a
pose at rest (:func:`closed_loop_modes`): the Lagrangian's mass, stiffness and damping matrices
(:class:`fmu_src.model.ArmModel`) with the joint servo's stiffness and damping added on the
joints, friction left out (the joints slide during a move).
"""
from __future__ import annotations

import math

import numpy as np

from .model import ArmModel

#: ``shaping`` parameter values.
NONE, ZV, ZVD = 0, 1, 2
SHAPINGS = {NONE: "none", ZV: "ZV", ZVD: "ZVD"}


def shaper(kind: int, omega: float, zeta: float):
    """Impulse amplitudes and times ``(A (k,), t (k,) s)`` of a ZV (1) or ZVD (2) shaper for one mode
    of natural frequency ``omega`` (rad/s, > 0) and damping ratio ``zeta`` (0 <= zeta < 1);
    kind 0 is the identity ``([1], [0])``."""
    if kind == NONE:
        return np.ones(1), np.zeros(1)
    if kind not in SHAPINGS:
        raise ValueError(f"invalid parameter shaping = {kind!r}: must be 0 (none), 1 (ZV) or 2 (ZVD)")
    if not (math.isfinite(omega) and omega > 0 and math.isfinite(zeta) and 0 <= zeta < 1):
        raise ValueError(f"a shaper needs a mode with omega > 0 and 0 <= zeta < 1, not omega = {omega!r}, "
                         f"zeta = {zeta!r}")
    root = math.sqrt(1.0 - zeta * zeta)
    K = math.exp(-zeta * math.pi / root)
    half = math.pi / (omega * root)
    if kind == ZV:
        return np.array([1.0, K]) / (1.0 + K), np.array([0.0, half])
    return np.array([1.0, 2.0 * K, K * K]) / (1.0 + K) ** 2, np.array([0.0, half, 2.0 * half])


def convolve(a, b):
    """The shaper of two shapers in series, ``(A, t)``, impulses at equal times merged."""
    A = np.outer(a[0], b[0]).ravel()
    t = np.add.outer(a[1], b[1]).ravel()
    order = np.argsort(t, kind="stable")
    A, t = A[order], t[order]
    keep_A, keep_t = [A[0]], [t[0]]
    for Ak, tk in zip(A[1:], t[1:]):
        if abs(tk - keep_t[-1]) <= 1e-12 * max(1.0, abs(tk)):
            keep_A[-1] += Ak
        else:
            keep_A.append(Ak)
            keep_t.append(tk)
    return np.array(keep_A), np.array(keep_t)


def closed_loop_modes(model: ArmModel, theta0, K_joint, C_joint, count: int | None = None):
    """The vibration modes of the arm at rest at joint angles ``theta0`` (rad, (n_links,)), its links
    straight, with a joint servo of stiffness ``K_joint`` (N m/rad) and damping ``C_joint``
    (N m s/rad) ((n_links, n_links) matrices, or per-joint vectors).

    Returns ``(omega (m,) rad/s, zeta (m,))`` of the underdamped modes, lowest frequency first
    (``count`` of them if given): ``omega = |lambda|``, ``zeta = -Re(lambda) / |lambda|`` of the
    eigenvalues ``lambda`` of ``M ddq + (C + E C_j E^T) dq + (K + E K_j E^T) q = 0``.
    """
    n, nq = model.n_links, model.n_q
    q0 = model.coordinates_from(theta0, np.zeros((n, model.n_segments)))
    Kj = np.diag(K_joint) if np.ndim(K_joint) == 1 else np.asarray(K_joint, float)
    Cj = np.diag(C_joint) if np.ndim(C_joint) == 1 else np.asarray(C_joint, float)
    M = model.mass_matrix(q0)
    K = model.stiffness_matrix(q0)
    C = model.damping_matrix()
    K[:n, :n] += Kj
    C[:n, :n] += Cj
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((nq, nq)), np.eye(nq)], [-Minv @ K, -Minv @ C]])
    lam = np.linalg.eigvals(A)
    lam = lam[lam.imag > 1e-9 * np.abs(lam).max()]
    omega = np.abs(lam)
    zeta = -lam.real / omega
    order = np.argsort(omega)
    omega, zeta = omega[order], zeta[order]
    keep = zeta < 1.0
    omega, zeta = omega[keep], zeta[keep]
    return (omega, zeta) if count is None else (omega[:count], zeta[:count])


def mode_shaper(kind: int, omegas, zetas):
    """The convolved shaper ``(A, t)`` of ``kind`` for every mode ``(omegas[k], zetas[k])``."""
    out = (np.ones(1), np.zeros(1))
    if kind == NONE:
        return out
    for w, z in zip(omegas, zetas):
        out = convolve(out, shaper(kind, float(w), float(z)))
    return out
