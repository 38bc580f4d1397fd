"""The plant's right-hand side in O(N), its DOPRI5, RADAU5 and BDF5 step integrators, its
energy ledger's terms and the controller's law, compiled with numba.

Here the equations are plain loops over the chain (the articulated-body recursion: no mass
matrix is formed, each right-hand side costs O(N)), compiled once into the cache of
:func:`cache_dir`, and a whole communication step is one call. The implicit methods'
Newton matrix ``M + h g C + (h g)^2 K`` is factored by the same recursion, with the
friction and the payload's inertia as low-rank updates. Without numba (``AVAILABLE``
false) or with ``FLEXARM_COMPILED=0`` in the environment the plant and the controller use
their numpy twins.

One module per concern, each importing only numpy, numba, the standard library and the
modules below it:

- :mod:`.runtime`: numba or not, the content-addressed cache, the kernels' clock, the
  status codes and work counters;
- :mod:`.data`: the model and the held inputs as the kernels take them (tuples);
- :mod:`.chain`: the chain's kinematics and the articulated-body recursion;
- :mod:`.dynamics`: the plant's right-hand side;
- :mod:`.ledger`, :mod:`.control_law`: the stored energies, the controller's law;
- :mod:`.newton`: the structured Newton matrix of the implicit methods;
- :mod:`.dopri5`, :mod:`.radau5`, :mod:`.bdf5`: the integrators, a communication step per call.

The model is passed as the tuple made by :func:`model_data`, the held inputs as the tuple
made by :func:`input_data`; the state layout is the plant's
(``y = [q, dq, tau_f, W_in, W_damp, W_fric, W_if_ref, W_if_damp, I_if]``).
"""
from .runtime import (AVAILABLE, NOT_FINITE, NOT_POSITIVE_DEFINITE, OK, STATS, STEP_UNDERFLOW, TIME_LIMIT,
                      WORK_LIMIT, cache_dir, monotonic)
from .data import input_data, model_data, tip_weights
from .dynamics import rhs, workspace
from .ledger import ledger_terms
from .control_law import control_forces
from .newton import newton_workspace
from .dopri5 import DP_A, DP_B, DP_C, DP_E, dopri5_advance
from .radau5 import radau5_advance
from .bdf5 import BDF_HEADER, bdf5_advance, bdf_carry_problem, bdf_carry_size

__all__ = ["AVAILABLE", "BDF_HEADER", "DP_A", "DP_B", "DP_C", "DP_E", "NOT_FINITE", "NOT_POSITIVE_DEFINITE", "OK",
           "STATS", "STEP_UNDERFLOW", "TIME_LIMIT", "WORK_LIMIT", "bdf5_advance", "bdf_carry_problem",
           "bdf_carry_size", "cache_dir", "control_forces", "dopri5_advance", "input_data", "ledger_terms",
           "model_data", "monotonic", "newton_workspace", "radau5_advance", "rhs", "tip_weights", "workspace"]
