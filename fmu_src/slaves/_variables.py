"""The variables of a flexarm slave: Real arrays (and scalars), fixed Integer and String
parameters, declared with units and descriptions, and one buffer that serves every get and
set of Reals with a numpy gather or scatter; outputs computed lazily, when read.

FMI 2.0 registers one scalar per array element (``L[1]``, ``phi[2,3]``), FMI 3.0 one array
variable ``phi`` of dimensions ``n_links x n_segments``: the adapters (:mod:`._fmi2`,
:mod:`._fmi3`) register them, this module keeps their values.
"""
from __future__ import annotations

import math

import numpy as np

from ._guard import Status

#: SI units used by the slaves, as exponents of the FMI base units.
UNITS = {
    "1": {},
    "s": {"s": 1},
    "m": {"m": 1},
    "kg": {"kg": 1},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "N.m2": {"kg": 1, "m": 3, "s": -2},
    "N.m.s": {"kg": 1, "m": 2, "s": -1},
    "N.m/rad": {"kg": 1, "m": 2, "s": -2, "rad": -1},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "1/s": {"s": -1},
    "1/s2": {"s": -2},
    "N/m": {"kg": 1, "s": -2},
    "N.s/m": {"kg": 1, "s": -1},
    "kg.m2": {"kg": 1, "m": 2},
    "J": {"kg": 1, "m": 2, "s": -2},
    "W": {"kg": 1, "m": 2, "s": -3},
}


def index_names(name: str, shape: tuple) -> list[tuple[str, tuple]]:
    """FMI names and array indices of an array variable: ``L[1]``, ``phi[2,3]`` (1-based)."""
    if shape == ():
        return [(name, ())]
    out = []
    for idx in np.ndindex(*shape):
        out.append((f"{name}[{','.join(str(k + 1) for k in idx)}]", idx))
    return out


def _as_float(v) -> float:
    """``float(v)``, NaN for what is not a number (refused when initialization ends)."""
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


class Variables:
    """The declared variables of a slave and their exchange with the tool (part of
    :class:`fmu_src.slaves._fmi.ModelSlave`).

    Needs from the class it is part of: ``_register_real``, ``_register_attribute``,
    ``_super_get_real`` and ``_super_set_real`` (the adapter), ``vars`` and ``log`` (the
    tool's slave), ``initialize`` and ``refresh_outputs`` (the model), and the flags
    ``_initializing`` (until initialization ends, parameters may be set and outputs follow
    them) and ``_dirty`` (set here when a setter changed the model while initializing).
    """

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._units: dict[str, str] = {}
        self._arrays: dict[str, np.ndarray] = {}
        # Outputs are computed lazily: a step only marks them stale, and the
        # first read after it refreshes the read output's group (a master that
        # exchanges a few variables per step does not pay for the rest).
        # ``output_group`` maps a declared (array) output name to its group;
        # ungrouped outputs are group None. ``refresh_outputs(group)`` recomputes one group.
        self._stale: set = set()
        self.output_group: dict = {}
        self._scalar_attributes: list = []  # Integer and String parameters (attributes)
        # Fast getReal/setReal: every declared Real lives in one buffer (see _consolidate),
        # so a call is one numpy gather or scatter instead of a Python getter per variable.
        self._slots: dict = {}  # value reference -> (array name, flat index, is output)
        self._buffer = None
        self._plans: dict = {}
        self._fixed: set = set()  # names of the fixed parameters (arrays and attributes)

    # ---------------------------------------------------------- declaration
    def declare(self, name: str, causality: str, start, unit: str = "1", description: str = "",
                shape: tuple = ()) -> np.ndarray:
        """Register array (or scalar, ``shape=()``) Real variable ``name``.

        ``causality`` is ``"parameter"``, ``"input"`` or ``"output"``. Returns the
        backing array; writes from the host land in it, reads come from it.
        """
        arr = np.array(np.broadcast_to(np.asarray(start, float), shape), dtype=float)
        self._arrays[name] = arr
        if causality == "parameter":
            self._fixed.add(name)
        for vr, flat in self._register_real(name, causality, unit, description, shape):
            self._slots[vr] = (name, flat, causality == "output")
        self._buffer = None
        self._plans.clear()
        return arr

    def declare_string(self, name: str, start: str, description: str = "") -> None:
        """Register a fixed String parameter stored in attribute ``name``."""
        setattr(self, name, start)
        self._scalar_attributes.append(name)
        self._fixed.add(name)
        self._register_attribute(name, str, description)

    def declare_integer(self, name: str, start: int, description: str = "") -> None:
        """Register a fixed Integer parameter stored in attribute ``name``."""
        setattr(self, name, int(start))
        self._scalar_attributes.append(name)
        self._fixed.add(name)
        self._register_attribute(name, int, description)

    # ------------------------------------------------------ fast exchange
    def _consolidate(self) -> None:
        """Move every declared array into one buffer; the arrays become views of it
        (every use goes through ``self._arrays``, so nothing keeps the old ones)."""
        sizes = {name: a.size for name, a in self._arrays.items()}
        buf = np.empty(sum(sizes.values()))
        offset, start = 0, {}
        for name, a in self._arrays.items():
            start[name] = offset
            buf[offset:offset + a.size] = a.ravel()
            self._arrays[name] = buf[offset:offset + a.size].reshape(a.shape)
            offset += a.size
        self._buffer, self._start = buf, start
        self._plans.clear()

    def _plan(self, vrs):
        """``(buffer indices, output groups or None, first fixed parameter or None, first output
        or None)`` of a list of value references, or None if one of them is not a declared Real
        (pythonfmu's own loop handles that)."""
        key = tuple(vrs)
        plan = self._plans.get(key)
        if plan is None:
            if self._buffer is None:
                self._consolidate()
            if not all(vr in self._slots for vr in key):
                return None
            idx = np.concatenate([self._start[self._slots[vr][0]] + np.atleast_1d(self._slots[vr][1])
                                  for vr in key]).astype(np.intp) if key else np.zeros(0, np.intp)
            outputs = [self._slots[vr][0] for vr in key if self._slots[vr][2]]
            groups = frozenset(self.output_group.get(name) for name in outputs) if outputs else None
            fixed = next((self.vars[vr].name for vr in key if self._slots[vr][0] in self._fixed), None)
            output = next((self.vars[vr].name for vr in key if self._slots[vr][2]), None)
            plan = self._plans[key] = (idx, groups, fixed, output)
        return plan

    def _get_reals(self, vrs):
        """The values of Real value references ``vrs`` (all elements of an array variable)."""
        plan = self._plan(vrs)
        if plan is None:
            return self._super_get_real(vrs)
        idx, groups = plan[:2]
        if groups is not None:
            self._bring_outputs_up_to_date(groups)
        return self._buffer[idx].tolist()

    def _set_reals(self, vrs, values):
        """Set Real value references ``vrs`` (``values``: all elements of an array variable)."""
        plan = self._plan(vrs)
        if plan is None:
            return self._super_set_real(vrs, values)
        if plan[3] is not None:  # (the FMI 2.0 guard refuses this before it reaches Python)
            return self.log(f"{plan[3]} is an output: it cannot be set (nothing was set)", Status.error)
        if plan[2] is not None and not self._initializing:
            return self._refuse_fixed(plan[2])
        try:
            self._buffer[plan[0]] = values
        except (TypeError, ValueError):  # as the per-variable setters: store, refuse later
            bad = np.array([_as_float(v) for v in values]) if len(values) == plan[0].size else None
            if bad is None:
                raise ValueError(f"{len(values)} values for {plan[0].size} Reals (nothing was set)") from None
            self._buffer[plan[0]] = bad
        if self._initializing:
            self._dirty = True

    def _refuse_fixed(self, name: str) -> None:
        self.log(f"{name} is a fixed parameter: it can be set only until initialization mode ends "
                 "(nothing was set)", Status.error)

    def _attribute_setter(self, name, kind):
        def set_value(v):
            if not self._initializing:
                return self._refuse_fixed(name)
            try:
                setattr(self, name, kind(v))
            except (TypeError, ValueError):
                setattr(self, name, v)  # refused, by name, when initialization ends
            self._dirty = True
        return set_value

    def _getter(self, name, idx):
        """Getter of element ``idx`` of array ``name``, or (``idx`` None) of all of it as a list."""
        arrays = self._arrays
        if idx is None:
            return lambda: arrays[name].ravel().tolist()
        return lambda: float(arrays[name][idx])

    def _output_getter(self, name, idx):
        get = self._getter(name, idx)

        def get_value():
            self._bring_outputs_up_to_date((self.output_group.get(name),))
            return get()
        return get_value

    def _bring_outputs_up_to_date(self, groups) -> None:
        """Before outputs of ``groups`` are read: re-initialize if a setter changed the model
        while initializing, and recompute the stale groups among them. Never raises (a
        getter must not raise into pythonfmu)."""
        if self._dirty:
            self._dirty = False
            try:
                self.initialize()
            except Exception:  # noqa: BLE001 - reported when initialization ends
                pass
        if self._stale:
            for group in [g for g in groups if g in self._stale]:
                self._stale.discard(group)
                try:
                    self.refresh_outputs(group)
                except Exception as exc:  # noqa: BLE001
                    self.log(f"computing the outputs failed: {exc!r}", Status.error)

    def mark_outputs_stale(self) -> None:
        """The model's state changed: every output group must be recomputed when read."""
        self._stale = set(self.output_group.values()) | {None}

    def refresh_outputs(self, group) -> None:
        """Recompute the outputs of ``group`` from the model's state (called lazily)."""

    def _setter(self, name, idx):
        """Setter of element ``idx`` of array ``name``, or (``idx`` None) of all of it from a list."""
        arrays = self._arrays

        def set_value(v):
            # Only store: validation happens when initialization ends, so a
            # setter never raises into pythonfmu (which would be fmi2Fatal).
            if name in self._fixed and not self._initializing:
                return self._refuse_fixed(name)
            if idx is None:
                values = np.array([_as_float(x) for x in v]) if len(v) == arrays[name].size else None
                if values is None:
                    return self.log(f"{name}: {len(v)} values for {arrays[name].size} elements (nothing was set)",
                                    Status.error)
                arrays[name][...] = values.reshape(arrays[name].shape)
            else:
                arrays[name][idx] = _as_float(v)
            if self._initializing:
                self._dirty = True
        return set_value
    def value(self, name: str) -> np.ndarray:
        """The backing array of a declared variable."""
        return self._arrays[name]
