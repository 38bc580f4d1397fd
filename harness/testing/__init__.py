"""Test tools: what tests and benchmarks use to attack an FMU, never what runs a co-simulation.

``fmi_fuzz`` fuzzes an FMI 2.0 FMU's binary interface (random and misused call sequences, raw
``ctypes`` calls as a C host would make them, each sequence in a child process of its own) and
``fmi3_fuzz`` does the same for FMI 3.0. An FMU passes when no sequence crashes or hangs its host
and no call answers OK with a value that is not finite. They use :mod:`harness.engine` (to read and
extract an FMU); the engine never uses them. Run by ``tests/test_fmi_fuzz.py``,
``tests/test_fmi3_fuzz.py`` and ``benchmarks/fuzz_fmi.py``.
"""
