"""The sections of ``flexarm verify``, one module per family of checks.

Each function runs one section: it takes the FMUs or the worker processes' results it needs, appends
its :class:`harness.verification.checks.Check` verdicts to ``checks`` and returns what the report
shows of it (mostly a study, with its figure as PNG bytes under ``"figure"``). Every limit sits
beside the check it bounds, with the reason for its value (the physics, the method's error, or a
measured regression bound).
:mod:`harness.verify` runs the sections in order and writes the report.

- :mod:`~harness.verify_sections.energy`: the plant FMU's energy ledger, conservation, the sign
  of the dissipation;
- :mod:`~harness.verify_sections.passivity`: the linearized plant positive real, the controller
  passive with a frozen reference, the passivity observer's largest passive step;
- :mod:`~harness.verify_sections.convergence`: the bar chain's convergence to the elastica,
  buckling and frequencies, and the closed loop as the segments grow;
- :mod:`~harness.verify_sections.references`: the plant and controller FMUs against references
  written without the model (closed forms, the bar chain's own equations, the paper's law, MuJoCo);
- :mod:`~harness.verify_sections.coupling`: the paper's scenarios through the FMUs against the
  monolithic reference and the paper, the coupling's energy against the step, the coupling schemes.

The references and the check functions themselves live in :mod:`harness.verification`, usable on
any run; the co-simulations run in worker processes are :mod:`harness.verify_jobs`.
"""
