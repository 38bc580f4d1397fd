"""Run the plant FMU on its own and record every output as a numpy structured array.

A one-FMU driver (the two-FMU master belongs to ``harness/engine/master.py``): the
inputs come from a function of time, held over each communication step.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from harness.engine.fmu_instance import FMUInstance


def output_names(fmu: FMUInstance) -> list[str]:
    """Names of the FMU's outputs, in model-description order."""
    return [v.name for v in fmu.md.modelVariables if v.causality == "output"]


def run_plant(fmu_path, start_values: dict | None = None, stop_time: float = 1.0, step: float = 1e-3,
              inputs: Callable[[float], dict] | None = None, name: str = "plant") -> np.ndarray:
    """Simulate the plant FMU from 0 to ``stop_time`` with communication step ``step`` (s).

    Parameters
    ----------
    fmu_path : path of a ``FlexibleArm`` FMU
    start_values : dict, parameter and initial-state values by FMU name
    inputs : callable ``t -> {name: value}``, evaluated at the start of each step and held

    Returns
    -------
    ndarray
        Structured array, field ``time`` (s) then every output by its FMU name, one row per
        communication point including t = 0. On an FMU failure the exception raised carries
        the rows recorded so far as ``exc.result``.
    """
    n_steps = int(round(stop_time / step))
    with FMUInstance(fmu_path, name) as fmu:
        names = output_names(fmu)
        dtype = np.dtype([("time", float)] + [(n, float) for n in names])
        out = np.zeros(n_steps + 1, dtype)
        fmu.initialize(start_values or {}, stop_time=stop_time)
        row = 0
        try:
            for k in range(n_steps + 1):
                t = k * step
                values = fmu.get(names)
                out[k] = (t, *values)
                row = k + 1
                if k == n_steps:
                    break
                if inputs is not None:
                    fmu.set(inputs(t))
                fmu.do_step(step)
        except Exception as exc:
            exc.result = out[:row]
            raise
    return out


def piecewise_random_inputs(n_links: int, n_segments: int, hold: float = 0.05, seed: int = 0,
                            tau_rms: float = 0.5, M_rms: float = 0.05, F_rms: float = 0.5):
    """Random piecewise-constant inputs, new values every ``hold`` seconds (a fixed seed)."""
    rng = np.random.default_rng(seed)
    cache: dict[int, dict] = {}

    def inputs(t: float) -> dict:
        k = int(t / hold + 1e-9)
        if k not in cache:
            u = {f"tau[{i}]": rng.normal(0, tau_rms) for i in range(1, n_links + 1)}
            u.update({f"M[{i},{j}]": rng.normal(0, M_rms) for i in range(1, n_links + 1)
                      for j in range(1, n_segments + 1)})
            u.update({"F_tip_x": rng.normal(0, F_rms), "F_tip_y": rng.normal(0, F_rms)})
            cache[k] = u
        return cache[k]
    return inputs


def chirp_inputs(n_links: int, amplitude: float = 0.3, f0: float = 0.5, f1: float = 40.0,
                 duration: float = 2.0):
    """Linear chirp joint torques from ``f0`` to ``f1`` Hz over ``duration`` s (N m)."""
    def inputs(t: float) -> dict:
        f = f0 + (f1 - f0) * t / (2 * duration)
        s = amplitude * np.sin(2 * np.pi * f * t)
        return {f"tau[{i}]": s * (-1) ** i for i in range(1, n_links + 1)}
    return inputs
