"""Physical parameters of the arm, validated, with the paper's Section 4 defaults.

The names and defaults are the public contract (``shared/docs/contract.md``):
per-link arrays ``L``, ``EI``, ``m_link``, ``c``, ``m_hub``, ``J_hub``,
``tau_S``, ``tau_C``, ``v_s``, ``k_f`` of shape ``(n_links,)``; scalars
``m_payload``, ``J_payload``, ``gravity``. Errors name the parameter with the
contract's 1-based FMU spelling (``EI[2]``) and its value.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

#: The two bar-chain discretizations. ``paper``: every spring ``EI/eta`` and the
#: tip frame rigid with the last bar (exactly the paper's model, first order in
#: ``1/n_segments``). ``second-order``: root spring ``2 EI/eta`` and the tip frame
#: turning with the slope extrapolated to the link tip (see :mod:`fmu_src.model`).
DISCRETIZATIONS = ("paper", "second-order")

#: Per-link parameters: name -> (default, unit, description, rule).
#: rule: "positive" (> 0), "nonnegative" (>= 0).
LINK_PARAMETERS = {
    "L": (0.5, "m", "length of link i", "positive"),
    "EI": (6.6667, "N.m2", "bending stiffness of link i (b = EI/eta per spring)", "positive"),
    "m_link": (0.3924, "kg", "mass of link i, lumped at the bar ends", "positive"),
    "c": (0.15, "N.m.s", "Rayleigh damping of every spring of link i", "nonnegative"),
    "m_hub": (1.0, "kg", "mass of hub i (at joint i)", "nonnegative"),
    "J_hub": (0.1, "kg.m2", "moment of inertia of hub i (turns with rotor i)", "positive"),
    "tau_S": (0.2, "N.m", "static friction torque of joint i", "nonnegative"),
    "tau_C": (0.1, "N.m", "Coulomb friction torque of joint i", "nonnegative"),
    "v_s": (0.1, "rad/s", "Stribeck velocity of joint i", "positive"),
    "k_f": (1000.0, "N.m/rad", "friction stiffness of joint i (0 switches friction off)", "nonnegative"),
}

#: Scalar parameters: name -> (default, unit, description, rule); rule "any" allows any finite value.
SCALAR_PARAMETERS = {
    "m_payload": (0.1, "kg", "payload mass at the tip of the last link", "nonnegative"),
    "J_payload": (0.005, "kg.m2", "payload moment of inertia (turns with the tip frame)", "nonnegative"),
    "gravity": (0.0, "m/s2", "gravitational acceleration along -Y0", "any"),
}


class ParameterError(ValueError):
    """An invalid parameter; ``name`` is the contract spelling, ``value`` the offending value."""

    def __init__(self, name: str, value, reason: str):
        self.name = name
        self.value = value
        self.reason = reason
        super().__init__(f"invalid parameter {name} = {value!r}: {reason}")


@dataclass
class ArmParameters:
    """Parameters of a planar arm of ``n_links`` Hencky bar-chain links.

    Parameters
    ----------
    n_links : int
        Number of links, >= 1.
    n_segments : int
        Rigid bars per link, >= 1 (the paper uses 4).
    discretization : {"paper", "second-order"}
        How the continuous beam is lumped (see :data:`DISCRETIZATIONS`).
    L, EI, m_link, c, m_hub, J_hub, tau_S, tau_C, v_s, k_f : array_like, shape (n_links,)
        Per-link data in SI units (see :data:`LINK_PARAMETERS`); a scalar is broadcast.
        ``None`` takes the paper's value.
    m_payload, J_payload, gravity : float
        Payload mass (kg) and inertia (kg m^2); gravity (m/s^2) along -Y0.

    Raises
    ------
    ParameterError
        On the first invalid entry, naming it (``EI[2]``) and its value.
    """

    n_links: int = 2
    n_segments: int = 4
    discretization: str = "paper"
    L: np.ndarray = None
    EI: np.ndarray = None
    m_link: np.ndarray = None
    c: np.ndarray = None
    m_hub: np.ndarray = None
    J_hub: np.ndarray = None
    tau_S: np.ndarray = None
    tau_C: np.ndarray = None
    v_s: np.ndarray = None
    k_f: np.ndarray = None
    m_payload: float = SCALAR_PARAMETERS["m_payload"][0]
    J_payload: float = SCALAR_PARAMETERS["J_payload"][0]
    gravity: float = SCALAR_PARAMETERS["gravity"][0]

    def __post_init__(self):
        for name, value in (("n_links", self.n_links), ("n_segments", self.n_segments)):
            if isinstance(value, bool) or not float(value).is_integer() or int(value) < 1:
                raise ParameterError(name, value, "must be an integer >= 1")
        self.n_links = int(self.n_links)
        self.n_segments = int(self.n_segments)
        if self.discretization not in DISCRETIZATIONS:
            raise ParameterError("discretization", self.discretization,
                                 f"must be one of {', '.join(DISCRETIZATIONS)}")
        n = self.n_links
        for name, (default, _unit, _desc, _rule) in LINK_PARAMETERS.items():
            value = getattr(self, name)
            if value is None:
                arr = np.full(n, default, dtype=float)
            else:
                try:
                    arr = np.array(value, dtype=float)
                except (TypeError, ValueError):
                    raise ParameterError(name, value, "must be numeric") from None
                if arr.ndim == 0:
                    arr = np.full(n, float(arr))
                if arr.shape != (n,):
                    raise ParameterError(name, value, f"must have shape ({n},) for n_links = {n}")
            setattr(self, name, arr)
        for name in SCALAR_PARAMETERS:
            value = getattr(self, name)
            try:
                setattr(self, name, float(value))
            except (TypeError, ValueError):
                raise ParameterError(name, value, "must be numeric") from None
        self.validate()

    # ------------------------------------------------------------------ checks
    def validate(self) -> None:
        """Check every value; raise :class:`ParameterError` on the first bad one.

        Refused: NaN/inf anywhere; non-positive ``L``, ``EI``, ``m_link``, ``v_s``;
        negative masses, inertias, damping or friction constants; ``J_hub[i] = 0``,
        which leaves rotor ``i`` (a coordinate of its own between the joint and the
        root spring) without inertia; ``tau_C > tau_S``.
        """
        for name, (_d, _u, _desc, rule) in LINK_PARAMETERS.items():
            arr = getattr(self, name)
            for i, v in enumerate(arr):
                _check(f"{name}[{i + 1}]", v, rule)
        for name, (_d, _u, _desc, rule) in SCALAR_PARAMETERS.items():
            _check(name, getattr(self, name), rule)
        for i in range(self.n_links):
            if self.tau_C[i] > self.tau_S[i]:
                raise ParameterError(f"tau_C[{i + 1}]", float(self.tau_C[i]),
                                     f"Coulomb torque must not exceed the static torque tau_S[{i + 1}] = "
                                     f"{self.tau_S[i]:g}")

    # ---------------------------------------------------------------- derived
    @property
    def n_springs(self) -> int:
        """Springs (and bars) per link: ``n_segments``."""
        return self.n_segments

    @property
    def n_bars(self) -> int:
        """Bars in the whole arm, ``n_links * n_segments``."""
        return self.n_links * self.n_segments

    @property
    def eta(self) -> np.ndarray:
        """Bar length of each link, ``L / n_segments`` (m), shape (n_links,)."""
        return self.L / self.n_segments

    def spring_stiffness(self) -> np.ndarray:
        """Spring constants ``b_ij`` (N m), shape (n_links, n_segments).

        ``paper``: every spring ``EI/eta`` (paper eq. 9). ``second-order``: the root
        spring ``phi_i1`` stands for only half a bar of beam (from the clamp to the
        middle of bar 1), so it gets ``2 EI/eta``; the others ``EI/eta``.
        """
        b = np.repeat((self.EI / self.eta)[:, None], self.n_segments, axis=1)
        if self.discretization == "second-order":
            b[:, 0] *= 2.0
        return b

    def spring_damping(self) -> np.ndarray:
        """Rayleigh damping ``c_ij`` (N m s) of every spring, shape (n_links, n_segments).

        ``paper``: ``c[i]`` on every spring (paper eq. 11). ``second-order``: the root spring
        gets ``2 c[i]``, as its stiffness gets ``2 EI/eta``: it stands for half a bar, and the
        damping stays proportional to the stiffness spring by spring (with ``c`` scaled like
        ``1/eta`` the chain is then one Kelvin-Voigt beam, and converges to it at second order;
        a root spring with ``c`` alone would leave a first-order error in the damped motion).
        """
        c = np.repeat(self.c[:, None], self.n_segments, axis=1)
        if self.discretization == "second-order":
            c[:, 0] *= 2.0
        return c

    def replace(self, **changes) -> "ArmParameters":
        """A validated copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """Plain-Python dict (lists for arrays), JSON-serializable."""
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.tolist() if isinstance(v, np.ndarray) else v
        return out


def _check(name: str, value: float, rule: str) -> None:
    v = float(value)
    if not math.isfinite(v):
        raise ParameterError(name, v, "must be finite")
    if rule == "positive" and not v > 0.0:
        raise ParameterError(name, v, "must be > 0")
    if rule == "nonnegative" and v < 0.0:
        raise ParameterError(name, v, "must be >= 0")
