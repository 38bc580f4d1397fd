"""Compile every numba kernel the FMUs run (:mod:`fmu_src.kernels`) into their cache, by running
each once: the three integrators with and without interface springs, the ledger and the
control law, on a small arm (each kernel is compiled for the argument types it is called with,
which do not depend on the arm's size).

``flexarm build`` calls :func:`compile_kernels` of the FMU's own embedded copy
(``fmu_src_<hash>``), so that the machine code is cached under the name the FMU imports its
kernels by (see :func:`fmu_src.kernels.cache_dir`): the first step in a host then loads it
instead of compiling for tens of seconds.
"""
from __future__ import annotations

import numpy as np

from . import kernels
from .controller import EnergyController
from .parameters import ArmParameters
from .plant import InterfaceSprings, PlantInputs, PlantSimulator
from .trajectory import STRAIGHT, Trajectory


def compile_kernels() -> bool:
    """Run every kernel once (compiling it, or loading it from the cache); False if numba is
    not available."""
    if not kernels.AVAILABLE:
        return False
    p = ArmParameters(n_links=2, n_segments=2)
    springs = InterfaceSprings(K=np.full(2, 1e3), C=np.full(2, 1.0), t0=0.0, a0=np.zeros((2, 2)),
                               v0=np.zeros((2, 2)), acc=np.zeros((2, 2)))
    for method in ("DOPRI5", "BDF5", "RADAU5"):
        sim = PlantSimulator(p, method=method)
        sim.advance(1e-3)
        sim.advance(1e-3, PlantInputs(np.zeros(2), np.zeros((2, 2)), np.zeros(2), springs))
        sim.stored_energy()
    law = EnergyController(PlantSimulator(p).model, 4e5, 0.0, Trajectory(STRAIGHT, p.L, T_task=2.0))
    law.actions(np.zeros(2), np.zeros(2), np.zeros((2, 2)), np.zeros((2, 2)), 0.0)
    return True
