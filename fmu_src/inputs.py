"""The plant's inputs, held over a communication step: joint torques, lumped moments, a tip
force (:class:`PlantInputs`) and, from a controller made of virtual springs, the interface
springs with their anchors' path (:class:`InterfaceSprings`), which the plant integrates
itself (:mod:`fmu_src.plant`)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def _floats(a) -> list:
    """The values of a small array (or sequence, or scalar) as a flat list of Python floats."""
    if type(a) is np.ndarray and a.dtype == np.float64:  # the common case, cheapest
        return a.ravel().tolist()
    return np.ravel(np.asarray(a, float)).tolist()


@dataclass
class InterfaceSprings:
    """Spring-dampers between every link tip and a moving anchor, integrated inside the plant.

    This is how a controller made of virtual springs (like the paper's) can hand
    its interface stiffness ``K`` (N/m) and damping ``C`` (N s/m) across instead of
    torques held over a step: the plant then integrates the stiff element with its
    own error control. The anchor is given by its state at time ``t0`` (s) and
    moves with constant acceleration about it: ``a(t) = a0 + v0 (t - t0) +
    acc (t - t0)^2 / 2``. Shapes: ``K``, ``C`` (n_links,); ``a0``, ``v0``, ``acc``
    (n_links, 2), global frame, SI.

    ``offset`` (n_links, 2) m and ``voffset`` (n_links, 2) m/s, blended out over
    ``[t_offset, t_offset + h_offset]`` by cubic Hermite weights, are added to that
    path. The plant sets them (see :meth:`PlantSimulator.advance`) so that the anchor
    starts each step where the previous step left it, at the velocity it had there,
    and ends the step on the sampled path with the sampled velocity. A path
    re-sampled every step would jump by the sampling error (``O(h^3)``), and each jump
    would change the springs' energy by work that nobody did; a path joined in
    position only (a linear fade) would turn at every step, and those kinks, one per
    communication step, shake the chain's fast modes (at 1e-2 s steps on 16 bars: 5 %
    of the root spring's largest angle).
    """

    K: np.ndarray
    C: np.ndarray
    t0: float
    a0: np.ndarray
    v0: np.ndarray
    acc: np.ndarray
    offset: np.ndarray | None = None
    t_offset: float = 0.0
    h_offset: float = 0.0
    voffset: np.ndarray | None = None

    def _sampled_path(self, t):
        d = t - self.t0
        return self.a0 + self.v0 * d + 0.5 * self.acc * d * d, self.v0 + self.acc * d

    def anchor(self, t):
        """Anchor positions (m) and velocities (m/s) at ``t`` (s), each (n_links, 2)."""
        a, da = self._sampled_path(t)
        if self.offset is not None and self.h_offset > 0.0:
            h = self.h_offset
            s = (t - self.t_offset) / h
            # Hermite basis: h00 = 1 - 3 s^2 + 2 s^3 carries the position offset, h10 = s (1 - s)^2
            # the velocity offset; both vanish with their slopes at s = 1
            a = a + self.offset * (1.0 - s * s * (3.0 - 2.0 * s))
            da = da + self.offset * (6.0 * s * (s - 1.0) / h)
            if self.voffset is not None:
                a = a + self.voffset * (h * s * (1.0 - s) ** 2)
                da = da + self.voffset * ((1.0 - s) * (1.0 - 3.0 * s))
        return a, da

    def continued_from(self, previous: "InterfaceSprings", t: float, h: float) -> "InterfaceSprings":
        """These springs over the step ``[t, t + h]`` (s), with the anchor path starting
        where ``previous``'s is at ``t``, at its velocity there (the offsets fade out by
        ``t + h``)."""
        (pa, pv), (sa, sv) = previous.anchor(t), self._sampled_path(t)
        # the constructor, not dataclasses.replace: this runs every step, and replace costs more
        return InterfaceSprings(self.K, self.C, self.t0, self.a0, self.v0, self.acc, pa - sa, float(t), float(h),
                                pv - sv)

    def to_dict(self) -> dict:
        """Plain lists and floats (JSON-ready, exact), for an FMU state."""
        d = {k: np.asarray(getattr(self, k), float).tolist() for k in ("K", "C", "a0", "v0", "acc")}
        d.update(t0=float(self.t0), t_offset=float(self.t_offset), h_offset=float(self.h_offset),
                 offset=None if self.offset is None else np.asarray(self.offset, float).tolist(),
                 voffset=None if self.voffset is None else np.asarray(self.voffset, float).tolist())
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "InterfaceSprings":
        arr = lambda k: None if d[k] is None else np.array(d[k], float)  # noqa: E731
        return cls(arr("K"), arr("C"), d["t0"], arr("a0"), arr("v0"), arr("acc"), arr("offset"),
                   d["t_offset"], d["h_offset"],
                   None if d.get("voffset") is None else np.array(d["voffset"], float))

    def active(self) -> bool:
        return bool(np.asarray(self.K).any() or np.asarray(self.C).any())

    def check_finite(self) -> None:
        for name, arr in (("K_if", self.K), ("C_if", self.C), ("x_if/y_if", self.a0), ("vx_if/vy_if", self.v0),
                          ("ax_if/ay_if", self.acc), ("t_if", np.array([self.t0]))):
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"input {name} is not finite")
        for name, arr in (("K_if", self.K), ("C_if", self.C)):
            if np.any(np.asarray(arr) < 0):
                raise ValueError(f"input {name} = {np.asarray(arr).tolist()} must be >= 0 (a passive element)")


@dataclass
class PlantInputs:
    """Inputs held over a step: joint torques ``tau`` (N m, (n_links,)), lumped
    moments ``M`` (N m, (n_links, n_segments)), tip force ``F_tip`` (N, (2,))."""

    tau: np.ndarray
    M: np.ndarray
    F_tip: np.ndarray = field(default_factory=lambda: np.zeros(2))
    interface: InterfaceSprings | None = None

    @classmethod
    def zeros(cls, n_links: int, n_segments: int) -> "PlantInputs":
        return cls(np.zeros(n_links), np.zeros((n_links, n_segments)), np.zeros(2))

    def check_finite(self) -> None:
        """Raise ``ValueError`` naming the first NaN/inf input (contract spelling)."""
        itf = self.interface
        # The common case in one sum: finite (a sum of finite values that overflows falls
        # through to the checks below, which then pass). Summed as Python floats: for
        # arrays this small that is several times cheaper than numpy reductions.
        arrays = [self.tau, self.M, self.F_tip]
        if itf is not None:
            arrays += [itf.K, itf.C, itf.a0, itf.v0, itf.acc, [itf.t0]]
        total = sum([sum(_floats(a)) for a in arrays])
        if math.isfinite(total) and (itf is None or (min(_floats(itf.K)) >= 0.0 and min(_floats(itf.C)) >= 0.0)):
            return
        for name, arr in (("tau", self.tau), ("M", self.M)):
            a = np.asarray(arr, float)
            if np.isfinite(a).all():  # the common case, cheap
                continue
            bad = np.argwhere(~np.isfinite(a))
            if bad.size:
                idx = ",".join(str(int(k) + 1) for k in bad[0])
                raise ValueError(f"input {name}[{idx}] = {float(a[tuple(bad[0])])!r} is not finite")
        for k, name in enumerate(("F_tip_x", "F_tip_y")):
            v = float(self.F_tip[k])
            if not np.isfinite(v):
                raise ValueError(f"input {name} = {v!r} is not finite")
        if self.interface is not None:
            self.interface.check_finite()
