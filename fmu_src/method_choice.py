"""Which integrator ``method="auto"`` takes (:func:`choose_method`): DOPRI5 while the chain's
highest rate lets an explicit method take long enough steps at a tight tolerance and, with the
joint friction on, the communication steps are no longer than such a step; else BDF5, decided
when the first step is taken (:class:`fmu_src.plant.PlantSimulator`)."""
from __future__ import annotations

import numpy as np

from .model import ArmModel

#: ``auto`` takes DOPRI5 while its stability limit, about ``3.3 / |lambda|_max``, is at least
#: this long (s), BDF5 otherwise. Measured (2 links, tolerance 1e-8): plant alone in free
#: vibration, sliding or not, DOPRI5 is 1.5 times faster than BDF5 at 4 segments per link
#: (|lambda|_max = 650 1/s, limit 5e-3 s), they break even at 8 (1.1e4 1/s, 3e-4 s), BDF5 is
#: 7 times faster at 16 (9.7e4 1/s); in the straight scenario's closed loop (interface springs,
#: 1e-2 s steps) the 2 s take about as long with either at 4 (limit 2.4e-3 s; 0.17 to 0.19 s,
#: though BDF5's share, 370 to 385 us per step, is 1.4 times smaller than DOPRI5's) and BDF5 is
#: 2.4 times faster at 8 (3e-4 s).
AUTO_EXPLICIT_STEP = 5e-4
#: ``auto`` takes DOPRI5 only at relative tolerances tighter than this. At looser ones its step
#: is no longer set by accuracy but by the stability of a sliding joint's friction state, and
#: loosening the tolerance buys nothing. Measured at 2 x 4 bars (1e-3 s steps, 1 s; the
#: straight scenario's closed loop at 1e-2 s for 2 s), DOPRI5 against BDF5: at 1e-8, free
#: vibration 0.028 against 0.037 s, hubs sliding 0.029 against 0.025 s, closed loop 511 against
#: 376 us per step; at 1e-7, 0.022 against 0.029, 0.047 against 0.024, 338 against 268 us; at
#: 1e-5, 0.020 against 0.022, 0.045 against 0.020, 389 against 191 us.
AUTO_EXPLICIT_RTOL = 1e-7
#: With the joint friction on, ``auto`` takes DOPRI5 only for communication steps up to
#: :data:`AUTO_EXPLICIT_STEP`. While a hub slides, its friction state relaxes at
#: ``k_f |dtheta| / tau_L`` (1e4 1/s at 1 rad/s with the paper's data), which holds DOPRI5 at
#: about 2e-4 s whatever the chain; a communication step of a few such steps (torque coupling
#: at 5e-5 s, where the inputs jump at every step and BDF5's history is of little use) is
#: DOPRI5's, a longer one BDF5's. Measured on the straight scenario, 2 x 4, second-order, 2 s
#: (``benchmarks/bench_cosim.py --integrator``, plant integration per macro step, two
#: alternating pairs of runs): interface-gauss-seidel at 1e-2 s, BDF5 451 and 480 us against
#: DOPRI5's 716 and 787; at 1e-3 s, 99 and 125 against 153 and 154; gauss-seidel at 5e-5 s,
#: 98 and 118 against 31 and 41. The plant alone at 1e-3 s (released from 0.02 and 0.005 rad
#: per spring of link 1, or the small bend of both) costs the same with either, BDF5 at 0.87
#: to 1.05 times DOPRI5.
AUTO_FRICTION_STEP = AUTO_EXPLICIT_STEP
#: Above this many coordinates ``auto`` takes BDF5 without computing eigenvalues: such a
#: chain is always stiff (about 200 bars in all).
AUTO_DENSE_LIMIT = 200


def highest_rate(model: ArmModel, q, tip_K=None, tip_C=None) -> float:
    """The largest ``|lambda|`` (1/s) of the chain linearized at rest about ``q``:
    eigenvalues of ``[[0, I], [-M^-1 K, -M^-1 C]]`` with the springs' stiffness and
    Rayleigh damping, plus spring-dampers ``tip_K`` (N/m), ``tip_C`` (N s/m) (n_links,)
    at the link tips if given (the interface springs). What limits an explicit step."""
    M = model.mass_matrix(q)
    K = model.stiffness_matrix(q)
    C = model.damping_matrix()
    if tip_K is not None or tip_C is not None:
        J = model.tip_jacobians(q)  # (n, 2, n_q)
        for i in range(model.n_links):
            JJ = J[i].T @ J[i]
            K = K + (0.0 if tip_K is None else float(tip_K[i])) * JJ
            C = C + (0.0 if tip_C is None else float(tip_C[i])) * JJ
    nq = model.n_q
    with _one_blas_thread():
        Minv = np.linalg.inv(M)
        A = np.zeros((2 * nq, 2 * nq))
        A[:nq, nq:] = np.eye(nq)
        A[nq:, :nq] = -Minv @ K
        A[nq:, nq:] = -Minv @ C
        return float(np.abs(np.linalg.eigvals(A)).max())


def _one_blas_thread():
    """A context in which BLAS/LAPACK run on one thread (threadpoolctl, when installed).

    These matrices are small (at most 2 x 200 rows), and a multi-threaded LAPACK whose
    second thread waits for a core the host keeps busy is up to a hundred times slower
    (measured: the 64-bar eigenvalue problem in 13 ms on one thread, 1.7 s on two with the
    other core loaded)."""
    import os

    had = "KMP_DUPLICATE_LIB_OK" in os.environ
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # an environment without it: BLAS's own threading
        import contextlib
        return contextlib.nullcontext()
    finally:
        if not had:  # threadpoolctl sets it when imported: a guest leaves the host's environment alone
            os.environ.pop("KMP_DUPLICATE_LIB_OK", None)
    return threadpool_limits(1, user_api="blas")


def choose_method(model: ArmModel, q, compiled: bool, tip_K=None, tip_C=None, rtol: float = 1e-8,
                  step=None) -> str:
    """What ``method="auto"`` integrates with at relative tolerance ``rtol`` and communication
    steps of ``step`` seconds (None: not known): ``DOPRI5`` for a chain whose highest rate
    (:func:`highest_rate`) lets an explicit method take steps of at least
    :data:`AUTO_EXPLICIT_STEP`, at tolerances tighter than :data:`AUTO_EXPLICIT_RTOL`, and, if
    a joint's friction is on, for steps of at most :data:`AUTO_FRICTION_STEP`; else ``BDF5``
    (``LSODA`` without numba)."""
    friction = bool(np.any(np.asarray(model.params.k_f) > 0))
    if (rtol < AUTO_EXPLICIT_RTOL and model.n_q <= AUTO_DENSE_LIMIT
            and not (friction and step is not None and step > AUTO_FRICTION_STEP)
            and 3.3 / highest_rate(model, q, tip_K, tip_C) >= AUTO_EXPLICIT_STEP):
        return "DOPRI5"
    return "BDF5" if compiled else "LSODA"
