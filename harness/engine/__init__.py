"""The co-simulation engine: any FMU, any SSP system; it knows nothing about arms.

``package`` checks a package from anyone before anything of it is used, ``fmu_instance`` runs
one FMI 2.0 or 3.0 instance, ``ssp`` reads and writes SSP 1.0 systems, ``master`` co-simulates
them (Jacobi, Gauss-Seidel), ``libcosim_engine`` runs the same system in libcosim, ``native``
compiles the FMI guard (``native/*.c``; the FMI standard's headers in ``native/fmi-standard/``).
Nothing here imports from the rest of :mod:`harness`; the fuzzers that attack an FMU's FMI
interface are test tools, in :mod:`harness.testing`.
"""
