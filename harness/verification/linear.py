"""The plant linearized about a configuration at rest, as a python-control state-space system.

At rest (``dq = 0``, no input, no gravity) every configuration with straight
links is an equilibrium, and the linearization is exact in closed form:

    M(q0) ddq + C dq + K q + E tau_f = E tau + D^T M_in
    d tau_f/dt = k_f E^T dq            (eq. 12 at zero speed: the presliding spring)

with ``K = D^T diag(b cos phi0) D`` (Hessian of the spring energy), ``C = D^T
diag(c) D`` (Rayleigh), ``E`` the joint selector. (The velocity terms are
quadratic in ``dq`` and vanish to first order.) Inputs ``u = [tau, M]``,
outputs the conjugate velocities ``y = [dtheta, dphi] = B^T dq``: a collocated
system, positive real if the plant is passive.
"""
from __future__ import annotations

import control
import numpy as np

from fmu_src.model import ArmModel
from fmu_src.parameters import ArmParameters


def linearize(params: ArmParameters, theta0=None, phi0=None):
    """Linear model about ``(theta0, phi0)`` at rest: ``(A, B, C, D)`` for ``x = [q, dq, tau_f]``.

    Shapes: ``A`` (2 n_q + n, 2 n_q + n); ``B`` (., n + n N); ``C`` (n + n N, .); ``D`` zeros.
    Units: SI (rad, rad/s, N m).
    """
    if params.gravity != 0.0:
        raise ValueError("linearize: gravity must be 0 (otherwise a pose at rest is not an equilibrium)")
    m = ArmModel(params)
    n, nq = m.n_links, m.n_q
    theta0 = np.zeros(n) if theta0 is None else np.asarray(theta0, float)
    phi0 = np.zeros((n, params.n_segments)) if phi0 is None else np.asarray(phi0, float)
    q0 = m.coordinates_from(theta0, phi0)
    Mq = m.mass_matrix(q0)
    K = m.stiffness_matrix(q0)
    Cd = m.damping_matrix()
    E = np.zeros((nq, n))
    E[np.arange(n), np.arange(n)] = 1.0
    Bq = np.hstack([E, m.D.T])                      # generalized forces of u = [tau, M]
    Minv = np.linalg.inv(Mq)
    nx = 2 * nq + n
    A = np.zeros((nx, nx))
    A[:nq, nq:2 * nq] = np.eye(nq)
    A[nq:2 * nq, :nq] = -Minv @ K
    A[nq:2 * nq, nq:2 * nq] = -Minv @ Cd
    A[nq:2 * nq, 2 * nq:] = -Minv @ E
    A[2 * nq:, nq:2 * nq] = np.asarray(params.k_f, float)[:, None] * E.T
    B = np.zeros((nx, Bq.shape[1]))
    B[nq:2 * nq] = Minv @ Bq
    C = np.zeros((Bq.shape[1], nx))
    C[:, nq:2 * nq] = Bq.T                          # collocated: y = Bq^T dq = [dtheta, dphi]
    return A, B, C, np.zeros((Bq.shape[1], Bq.shape[1]))


def linearize_code(params: ArmParameters, theta0=None, phi0=None, rel_step: float = 1e-6):
    """The same linear model as :func:`linearize`, but taken from the code the plant FMU runs: its
    right-hand side (the compiled one where numba is, else the numpy twin) differentiated by
    central differences about ``(theta0, phi0)`` at rest, in the state ``x = [q, dq, tau_f]`` and
    the inputs ``u = [tau, M]``; outputs the conjugate rates ``[dtheta, dphi]``. Unlike the
    closed form, which is positive real by the construction of its symmetric matrices, this one
    is only if the integrated dynamics are passive."""
    from fmu_src import kernels
    from fmu_src.plant import PlantInputs, PlantSimulator

    n, N = params.n_links, params.n_segments
    sim = PlantSimulator(params, method="DOPRI5")
    theta0 = np.zeros(n) if theta0 is None else np.asarray(theta0, float)
    phi0 = np.zeros((n, N)) if phi0 is None else np.asarray(phi0, float)
    sim.reset(theta0=theta0, phi0=phi0)
    nq = sim.n_q
    nx, nu = 2 * nq + n, n + n * N
    y0 = sim.y.copy()

    def f(x, u):
        y = y0.copy()
        y[:nx] = x
        inputs = PlantInputs(u[:n], u[n:].reshape(n, N))
        if sim.compiled:
            out = np.empty_like(y)
            if not kernels.rhs(0.0, y, out, sim._md, kernels.input_data(inputs, n)):
                raise ValueError("the mass matrix is not positive definite at the linearization point")
        else:
            out = sim.rhs(0.0, y, inputs)
        return out[:nx]

    x0, u0 = y0[:nx].copy(), np.zeros(nu)

    def jac(fun, z0):
        cols = []
        for j in range(z0.size):
            h = rel_step * max(1.0, abs(z0[j]))
            e = np.zeros(z0.size)
            e[j] = h
            cols.append((fun(z0 + e) - fun(z0 - e)) / (2 * h))
        return np.column_stack(cols)

    A = jac(lambda x: f(x, u0), x0)
    B = jac(lambda u: f(x0, u), u0)
    C = np.zeros((nu, nx))
    C[:n, nq:nq + n] = np.eye(n)                       # dtheta
    C[n:, nq:2 * nq] = np.column_stack([sim.model.spring_angles(e).ravel() for e in np.eye(nq)])  # dphi
    return A, B, C, np.zeros((nu, nu))


def collocated_system(params: ArmParameters, theta0=None, phi0=None, from_code: bool = False) -> control.StateSpace:
    """The linearized plant as a :class:`control.StateSpace` from ``[tau, M]`` to ``[dtheta, dphi]``:
    the closed form (:func:`linearize`), or ``from_code`` the plant's own dynamics (:func:`linearize_code`)."""
    return control.ss(*(linearize_code if from_code else linearize)(params, theta0, phi0))


def frequency_response(sys: control.StateSpace, omega) -> np.ndarray:
    """``G(j omega)``, shape (len(omega), outputs, inputs)."""
    G = sys(1j * np.asarray(omega, float))
    return np.moveaxis(np.asarray(G), -1, 0)


def modes(sys: control.StateSpace, count: int = 6):
    """The lightest-damped oscillatory modes: natural frequencies (Hz) and damping ratios, sorted by frequency."""
    wn, zeta, poles = sys.damp() if hasattr(sys, "damp") else control.damp(sys, doprint=False)
    osc = np.abs(np.imag(poles)) > 1e-9
    pairs = sorted({(round(float(w), 9), round(float(z), 12)) for w, z in zip(wn[osc], zeta[osc])})
    return [(w / (2 * np.pi), z) for w, z in pairs[:count]]
