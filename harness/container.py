"""The closed loop as one co-simulation FMU: ``FlexibleArmClosedLoop_<tag>.fmu``.

For tools that import one FMU per block (Simulink's FMU block, a test bench), the plant and the
controller FMUs go into one FMI 2.0 co-simulation FMU built by fmu-manipulation-toolbox's FMU
Container: its own binary steps the two embedded FMUs with a fixed internal step, one after the
other in the system's order (Gauss-Seidel) or both from the values of the step's start (Jacobi),
exchanging the system's connections (:func:`harness.build.system_connections`) in between, as
flexarm's master does.

The container's variables are those of ``results.csv``: every Real output of both FMUs as
``plant.<name>`` and ``controller.<name>`` (outputs), and their parameters as ``plant.<name>``
and ``controller.<name>`` (parameters, started at the values the container was built with).
"""
from __future__ import annotations

import logging
import os
import shutil
import tempfile
from pathlib import Path

from fmu_src.parameters import ParameterError

#: The container's name, after the topology tag (``FlexibleArmClosedLoop_2x4.fmu``).
CONTAINER_MODEL = "FlexibleArmClosedLoop"
#: The coupling schemes of flexarm's master a container can run: name -> (system kind, base scheme).
CONTAINER_SCHEMES = {"gauss-seidel": ("torque", "gauss-seidel"), "jacobi": ("torque", "jacobi"),
                     "interface-gauss-seidel": ("interface", "gauss-seidel"),
                     "interface-jacobi": ("interface", "jacobi")}


class ContainerError(RuntimeError):
    """fmu-manipulation-toolbox could not build the container (the message has its log)."""


class _Collect(logging.Handler):
    def __init__(self):
        super().__init__(logging.DEBUG)
        self.lines = []

    def emit(self, record):
        self.lines.append(f"{record.levelname}: {record.getMessage()}")


def _quiet_toolbox():
    """Collect fmu-manipulation-toolbox's log instead of printing it: it reports, at ERROR level,
    what a container of these FMUs is meant to leave out (the FMI 2.0 array aggregates ``phi``,
    ``L``, ... that it cannot expose as such; their elements are exposed) and outputs nothing
    reads; a failed build puts the log in its :class:`ContainerError`."""
    log = logging.getLogger("fmu_manipulation_toolbox")
    handler = _Collect()
    saved = (log.handlers[:], log.propagate, log.level)
    log.handlers[:] = [handler]
    log.propagate = False
    log.setLevel(logging.DEBUG)

    def restore():
        log.handlers[:], log.propagate, level = saved[0], saved[1], saved[2]
        log.setLevel(level)
    return handler, restore


def build_container(plant_fmu, controller_fmu, n_links: int, n_segments: int, path, coupling: str = "gauss-seidel",
                    step: float = 1e-4, plant_parameters=None, controller_parameters=None) -> Path:
    """Write the closed loop of ``plant_fmu`` and ``controller_fmu`` (FMI 2.0) as one co-simulation
    FMU at ``path``.

    Parameters
    ----------
    coupling : str
        One of :data:`CONTAINER_SCHEMES` (as ``flexarm simulate --coupling``).
    step : float
        The container's internal communication step (s); a host's step must be a whole multiple.
    plant_parameters, controller_parameters : dict, optional
        Start values of the embedded FMUs' parameters (FMI 2.0 names, ``phi0[1,1]``), exposed as
        the container's parameters ``plant.<name>`` and ``controller.<name>`` with these starts.
    """
    from fmpy import read_model_description
    from fmu_manipulation_toolbox.assembly import AssemblyNode

    from harness.build import system_connections
    from harness.fmu_binaries import keep_only_platform
    from harness.engine.native import FMI_PLATFORM

    if coupling not in CONTAINER_SCHEMES:
        raise ParameterError("coupling", coupling, f"must be one of {', '.join(CONTAINER_SCHEMES)}")
    if not (isinstance(step, (int, float)) and 0 < float(step) < float("inf")):
        raise ParameterError("step", step, "must be > 0 and finite")
    kind, scheme = CONTAINER_SCHEMES[coupling]
    path = Path(path)
    order = ("plant", "controller") if kind == "torque" else ("controller", "plant")
    sources = {"plant": Path(plant_fmu), "controller": Path(controller_fmu)}
    starts = {"plant": dict(plant_parameters or {}), "controller": dict(controller_parameters or {})}
    handler, restore = _quiet_toolbox()
    try:
        with tempfile.TemporaryDirectory(prefix="flexarm_container_") as tmp:
            work = Path(tmp)
            files = {name: sources[name].name for name in order}
            if len(set(files.values())) != 2:
                raise ParameterError("controller_fmu", str(controller_fmu), "must be another file than the plant's")
            for name in order:
                shutil.copyfile(sources[name], work / files[name])
            node = AssemblyNode(path.name, step_size=float(step), sequential=(scheme == "gauss-seidel"),
                                auto_link=False, auto_input=False, auto_output=False, auto_parameter=False)
            for name in order:
                node.add_fmu(files[name])
            for c in system_connections(n_links, n_segments, kind):
                node.add_link(files[c.start_element], c.start_connector, files[c.end_element], c.end_connector)
            for name in order:
                md = read_model_description(str(sources[name]))
                known = set()
                for v in md.modelVariables:
                    if v.causality == "output" and v.type == "Real":
                        node.add_output(files[name], v.name, f"{name}.{v.name}")
                    elif v.causality == "parameter" and v.type != "String":  # no String ports in a container
                        node.add_input(f"{name}.{v.name}", files[name], v.name)
                        known.add(v.name)
                for pname, value in starts[name].items():
                    if pname not in known:
                        if md.modelVariables and any(v.name == pname and v.type == "String" for v in md.modelVariables):
                            node.add_start_value(files[name], pname, str(value))
                            continue
                        raise ParameterError(f"{name}_parameters", pname, f"is no parameter of {sources[name].name}")
                    node.add_start_value(files[name], pname, _start_text(value))
            node.make_fmu(work)
            built = work / path.name
            if not built.is_file():
                raise ContainerError(f"{path.name}: fmu-manipulation-toolbox wrote no container:\n"
                                     + "\n".join(handler.lines[-40:]))
            if FMI_PLATFORM is not None:
                keep_only_platform(built, FMI_PLATFORM)  # the embedded FMUs run only where their guard does
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp_out = path.with_name(path.name + ".tmp")
            shutil.copyfile(built, tmp_out)
            os.replace(tmp_out, path)
    except ParameterError:
        raise
    except Exception as exc:  # noqa: BLE001 - the toolbox raises many kinds; say what it logged
        if isinstance(exc, ContainerError):
            raise
        raise ContainerError(f"{path.name}: fmu-manipulation-toolbox failed: {exc}\n"
                             + "\n".join(handler.lines[-40:])) from exc
    finally:
        restore()
    return path


def _start_text(value) -> str:
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    return str(value)


def container_name(tag: str) -> str:
    """``FlexibleArmClosedLoop_<tag>.fmu``."""
    return f"{CONTAINER_MODEL}_{tag}.fmu"

