"""What a run is measured against: the checks and the independent references.

``checks`` are small functions over a results array, each returning a verdict; ``elastica``,
``convergence``, ``linear``, ``dissipation`` and ``mujoco_chain`` are references computed without
the co-simulation (closed forms, an exact elastica, a linearization, MuJoCo); ``plant_run``
drives the plant FMU alone. ``flexarm verify`` (:mod:`harness.verify`, its sections in
:mod:`harness.verify_sections`) runs them on the scenarios; nothing here imports the scenarios,
the builds or the command line, only :mod:`harness.engine`.
"""
