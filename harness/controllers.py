"""The controllers flexarm builds and compares, by their command-line names.

``energy`` is the paper's energy-based law (``EnergyController``); the others are the comparators
of :mod:`fmu_src.joint_control`, each its own FMU with the same interface. A shaped variant
(``pd-zv``, ``pd-zvd``, ``computed-torque-zvd``, ...) is the same FMU with its ``shaping``
parameter set. What each law senses and knows:

======================  ==========================  =============================================
name                    sensors                     model knowledge
======================  ==========================  =============================================
``energy``              joint and spring angles     link lengths (tip kinematics)
                        and rates (tip positions)
``pd``                  joint angles and rates      link lengths (rigid inverse kinematics)
``computed-torque``     joint angles and rates      the rigid arm: link masses, hubs, payload
``composite``           joint and spring angles     the flexible arm: also the springs'
                        and rates                   stiffness and damping
======================  ==========================  =============================================
"""
from __future__ import annotations

from dataclasses import dataclass

from fmu_src.parameters import ParameterError


@dataclass(frozen=True)
class ControllerSpec:
    """A controller: its FMU model, the slave module, the ``shaping`` it runs with, its tuned gains,
    the law it is a variant of (``base``), FMU parameters it fixes, and its systems' name suffix."""

    name: str
    model: str
    module: str
    shaping: int = 0
    gains: tuple = ()
    base: str = ""
    fixed: tuple = ()
    suffix: str = ""

    @property
    def energy(self) -> bool:
        return self.model == "EnergyController"

    @property
    def interface(self) -> bool:
        """Whether its virtual springs can be handed across (the interface systems): the paper's law
        only, whose springs act on the whole arm as the plant integrates them."""
        return self.name == "energy"

    @property
    def storage(self) -> bool:
        """Whether the law reports a storage function (virtual springs), so that the passivity
        observer of the closed loop applies: the energy-based law and joint PD."""
        return self.model in ("EnergyController", "JointPD")


_BASE = {
    "energy": ("EnergyController", "energy_controller", ("Kc", "Cc")),
    "pd": ("JointPD", "joint_controllers", ("Kp", "Kd")),
    "computed-torque": ("ComputedTorque", "joint_controllers", ("Kp", "Kd")),
    "composite": ("CompositeControl", "joint_controllers", ("Kp", "Kd", "fast_gain")),
}
_SHAPED = {"zv": 1, "zvd": 2}

#: Every name: the base laws, the shaped variants of the joint-space ones, and ``energy-joints``,
#: the energy-based law through the joint torques alone (``moments`` = 0: the comparators' actuators).
CONTROLLERS = {}
for _name, (_model, _module, _gains) in _BASE.items():
    CONTROLLERS[_name] = ControllerSpec(_name, _model, _module, 0, _gains, _name,
                                        (("moments", 1),) if _model == "EnergyController" else (("shaping", 0),))
    if _model != "EnergyController":
        for _suffix, _kind in _SHAPED.items():
            CONTROLLERS[f"{_name}-{_suffix}"] = ControllerSpec(f"{_name}-{_suffix}", _model, _module, _kind, _gains,
                                                               _name, (("shaping", _kind),), "_" + _suffix.upper())
CONTROLLERS["energy-joints"] = ControllerSpec("energy-joints", "EnergyController", "energy_controller", 0,
                                              ("Kc", "Cc"), "energy-joints", (("moments", 0),), "_joints")

def controller_spec(name: str) -> ControllerSpec:
    """The :class:`ControllerSpec` of a command-line name, or ParameterError naming ``controller``."""
    try:
        return CONTROLLERS[name]
    except (KeyError, TypeError):
        raise ParameterError("controller", name, f"must be one of {', '.join(CONTROLLERS)}") from None


def check_coupling(name: str, coupling: str) -> None:
    """Refuse an interface coupling for a law without virtual springs (every law but ``energy``):
    with it the plant would integrate the energy-based law's springs itself and the controller's
    torques would never reach the arm."""
    if not controller_spec(name).interface and coupling.startswith("interface"):
        raise ParameterError("coupling", coupling, f"hands virtual springs across, which the {name} controller "
                             "does not have; use gauss-seidel or jacobi (the torque system)")


def build_controller_fmu(name: str, n_links: int = 2, n_segments: int = 4, discretization: str = "paper",
                         out_dir=".", fmi_version: int = 2):
    """Build the controller FMU of ``name`` (``<Model>_<tag>[_fmi3].fmu``) into ``out_dir``."""
    from harness.build import _build_model

    spec = controller_spec(name)
    return _build_model(spec.model, spec.module, n_links, n_segments, discretization, out_dir, fmi_version)


def controller_parameters(name: str, nominal, Kc: float, Cc: float, gains: dict | None = None) -> dict:
    """The controller FMU's start values of ``name`` (beyond the trajectory's and ``L[i]``): for
    ``energy`` ``Kc[i]``, ``Cc[i]``; for the others ``shaping`` and the nominal model they assume
    (from the :class:`ArmParameters` ``nominal``); then ``gains`` (FMU names, ``Kp[1]``, or a whole
    array by its name, ``Kp``), each checked against the FMU's parameters."""
    from fmu_src.slaves.joint_controllers import NOMINAL

    spec = controller_spec(name)
    n = nominal.n_links
    out = {}
    if spec.energy:
        allowed = {"Kc", "Cc", "tau_max"}
        out.update(dict(spec.fixed))
        for i in range(n):
            out[f"Kc[{i + 1}]"], out[f"Cc[{i + 1}]"] = float(Kc), float(Cc)
    else:
        allowed = {"Kp", "Kd", "tau_max", "shaping", "shaping_modes"} | set(NOMINAL[spec.model])
        if spec.model == "CompositeControl":
            allowed.add("fast_gain")
        out.update(dict(spec.fixed))
        for pname in NOMINAL[spec.model]:
            v = getattr(nominal, pname)
            if getattr(v, "shape", ()) == (n,):
                out.update({f"{pname}[{i + 1}]": float(v[i]) for i in range(n)})
            else:
                out[pname] = float(v)
    for key, value in (gains or {}).items():
        base = key.split("[", 1)[0]
        if base not in allowed:
            raise ParameterError(key, value, f"is not a parameter of the {name} controller "
                                 f"({', '.join(sorted(allowed))})")
        if base in ("shaping", "shaping_modes", "moments"):
            out[key] = int(value)
        elif "[" in key:
            out[key] = float(value)
        elif isinstance(value, (list, tuple)):
            if len(value) != n:
                raise ParameterError(key, value, f"must have {n} values, one per joint")
            out.update({f"{key}[{i + 1}]": float(v) for i, v in enumerate(value)})
        elif base in ("fast_gain",) or base in ("m_payload", "J_payload", "gravity"):
            out[key] = float(value)
        else:
            out.update({f"{key}[{i + 1}]": float(value) for i in range(n)})
    for key, value in out.items():
        if isinstance(value, float) and not (value == value and abs(value) != float("inf")):
            raise ParameterError(key, value, "must be finite")
    return out


def law_monitor(max_angle: float = 0.5 * 3.141592653589793, max_speed: float = 1e3):
    """A :func:`harness.engine.master.cosimulate` monitor for a law without a storage function: it
    stops a run that diverges (a spring angle past ``max_angle`` rad, a folded bar chain, or a joint
    faster than ``max_speed`` rad/s). The energy-based law's :func:`harness.scenarios.energy_monitor`
    judges the coupling by the law's ledger, which these laws do not keep."""
    def monitor(t, row):
        worst = max(abs(v) for k, v in row.items() if k.startswith("plant.phi["))
        if not worst <= max_angle:
            return f"a spring angle reached {worst * 57.29577951308232:.1f} deg (the loop is unstable)"
        fastest = max(abs(v) for k, v in row.items() if k.startswith("plant.dtheta["))
        if not fastest <= max_speed:
            return f"a joint reached {fastest:.4g} rad/s (the loop is unstable)"
        return None
    return monitor
