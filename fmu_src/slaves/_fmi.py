"""The shared FMI glue of the flexarm slaves, independent of the FMI version.

:class:`ModelSlave` is everything a flexarm slave needs from FMI that does not
depend on the FMI version; the slave classes (:mod:`.flexible_arm`,
:mod:`.energy_controller`) build on it, and one adapter per version binds it to
a tool: :class:`fmu_src.slaves._fmi2.Fmi2Adapter` (pythonfmu, FMI 2.0) and
:class:`fmu_src.slaves._fmi3.Fmi3Adapter` (pythonfmu3, FMI 3.0). A built FMU's
class is ``class FlexibleArm(FlexibleArmModel, Fmi2Adapter)`` (or the FMI 3.0
twin), so both versions run the same slave code. Nothing here imports pythonfmu
or pythonfmu3. What it adds:

* array variables registered from numpy arrays, with units and descriptions
  (FMI 2.0: one scalar per element, ``L[1]``, ``phi[2,3]``; FMI 3.0: one array
  variable ``phi`` of dimensions ``n_links x n_segments``), and one buffer that
  serves every get/set of Reals with a numpy gather or scatter (:mod:`._variables`);
* no Python exception ever leaves a callback. pythonfmu turns one into
  fmi2Fatal and frees the Python instance, after which a further call on it can
  crash the host. Here every callback that pythonfmu calls catches what it
  raises and logs it with status fmi2Error; a step that fails returns ``False``
  (fmi2Discard) with the state left as it was before the step (:mod:`._guard`);
* the FMI phases the slave can check itself: ``doStep`` only after
  initialization and before ``terminate``, finite and positive steps that end at a
  finite time after their start, fixed
  parameters only before initialization ends, FMU states checked before any of
  them is restored (another topology's, or damaged ones, are refused);
* work-arounds of the tools' own memory errors (:mod:`._workarounds`).

The FMU's binary (``harness/engine/native/fmi2_guard.c``, in front of pythonfmu's)
turns a Python-side error logged during a call into that call's fmi2Error, and
enforces the whole FMI 2.0 state machine and the value references before a call
reaches Python. The checks here keep an FMU built without it (pythonfmu's own
binary, when no C compiler was found) from crashing: there, errors are only
logged, since pythonfmu 0.7.0 ignores the return value of most callbacks.
"""
from __future__ import annotations

import json
import math
import traceback

import numpy as np

from ._guard import Status, _never_raises, _none, _reported
from ._variables import Variables, index_names
from ._workarounds import keep_module_dict, pin_scipy_uarray_error

#: What is imported from here: the slave classes' base and default experiment, and (by the
#: harness and the generated slave modules) index_names and keep_module_dict.
__all__ = ["DefaultExperiment", "MIN_RELATIVE_STEP", "ModelSlave", "PHASES", "Status", "index_names",
           "keep_module_dict"]


class DefaultExperiment:
    """A model's default experiment (the attributes pythonfmu and pythonfmu3 read)."""

    def __init__(self, start_time=None, stop_time=None, step_size=None, tolerance=None):
        self.start_time, self.stop_time, self.step_size, self.tolerance = start_time, stop_time, step_size, tolerance


#: The phases of an instance the slave keeps track of (the FMI 2.0 states it needs).
PHASES = ("instantiated", "initialization", "step", "terminated")
#: Smallest communication step, relative to max(1 s, |t|) (as fmu_src.plant.MIN_RELATIVE_STEP).
MIN_RELATIVE_STEP = 1e-12


class ModelSlave(Variables):
    """Base of the flexarm slaves: array variables and units (:class:`~._variables.Variables`),
    guarded calls, the FMI phases and FMU states (no FMI version).

    The adapter that follows it in a slave's bases provides ``register_variable``, ``vars``,
    ``log`` (pythonfmu's or pythonfmu3's) and these (not defined here, so that the adapter's
    come first):

    * ``_register_real(name, causality, unit, description, shape)``: register the FMI
      variable(s) of the Real array ``name`` (backing array ``self._arrays[name]``) and return
      ``[(value reference, flat indices into the array)]``;
    * ``_register_attribute(name, kind, description)``: register the fixed Integer (``kind``
      int) or String parameter stored in attribute ``name``;
    * ``_super_get_real`` / ``_super_set_real``: the tool's own per-variable get and set of Reals;
    * ``_error_mark()`` and ``_report(mark)``: what a phase callback returns (:func:`_reported`).
    """

    author = "flexarm"
    license = "MIT"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        pin_scipy_uarray_error()
        self.failed_message: str | None = None
        # Until initialization ends, outputs follow the parameters and inputs set so far:
        # a setter marks the model dirty and the next output read re-initializes it. So a
        # master that exchanges values in initialization mode (libcosim does) reads outputs
        # consistent with what it set.
        self._initializing = True
        self._dirty = False
        self.phase = "instantiated"
        self.start_time = 0.0
        self._start_time_given = False  # by setup_experiment (an FMI 3.0 binary may not call it)
        self._awaiting_first_step = False

    def model_time(self) -> float:
        """The model's time (s): the end of the last step, or the start time (subclasses)."""
        return self.start_time

    # ------------------------------------------------------------ guarding
    def fail(self, message: str) -> None:
        """Log ``message`` with status fmi2Error and mark the instance failed."""
        self.failed_message = message
        self.log(message, Status.error)

    @_reported
    @_never_raises(_none)
    def setup_experiment(self, start_time: float, stop_time=None, tolerance=None):
        if not math.isfinite(start_time):
            raise ValueError(f"startTime = {start_time!r} is not finite")
        self.start_time = float(start_time)
        self._start_time_given = True
        if self._initializing:
            self._dirty = True

    @_reported
    @_never_raises(_none)
    def enter_initialization_mode(self):
        self.phase = "initialization"

    @_reported
    @_never_raises(_none)
    def exit_initialization_mode(self):
        self._dirty = False
        try:
            self.initialize()
        except Exception as exc:  # noqa: BLE001 - nothing may escape into pythonfmu
            self.fail(f"initialization refused: {exc}")
        self._initializing = False
        self.phase = "step"
        self._awaiting_first_step = True

    @_never_raises(_none)
    def terminate(self):
        self.phase = "terminated"

    @_never_raises(lambda self, *args: False)
    def do_step(self, current_time: float, step_size: float) -> bool:
        if self.phase != "step":
            why = ("terminated" if self.phase == "terminated"
                   else "not initialized (initialization mode must be exited first)")
            self.log(f"doStep refused: the instance is {why}", Status.error)
            return False
        if self.failed_message is not None:
            self.log(f"doStep refused at t = {current_time:.9g} s: {self.failed_message}",
                     Status.error)
            return False
        t, h = current_time, step_size
        if self._awaiting_first_step:
            self._awaiting_first_step = False
            if (getattr(self, "START_TIME_FROM_FIRST_STEP", False) and not self._start_time_given
                    and math.isfinite(t) and t != self.start_time):
                # the adapter's tool did not tell the start time: the model starts where the first step does
                self.start_time = float(t)
                try:
                    self.initialize()
                except Exception as exc:  # noqa: BLE001
                    self.fail(f"initialization at the start time t = {t!r} s refused: {exc}")
                    return self.do_step(current_time, step_size)
        if not (math.isfinite(t) and math.isfinite(h) and h > 0):
            self.log(f"doStep refused: currentCommunicationPoint = {t!r} s and communicationStepSize = {h!r} s "
                     "must be finite, with the step > 0", Status.error)
            return False
        if not (math.isfinite(t + h) and t + h > t):  # 1e308 + 1e308: the step would end at inf
            self.log(f"doStep refused: the step's end, currentCommunicationPoint + communicationStepSize = "
                     f"{t!r} + {h!r} s, is not a finite time after its start", Status.error)
            return False
        if h < MIN_RELATIVE_STEP * max(1.0, abs(t)):
            # A step too short for double precision to resolve at this time (a host's last step
            # to a stop time its sum of steps missed by round-off, 5e-18 s at t = 0.01 s): the
            # state moves by less than its round-off, so it stays as it is and only time goes on.
            return True
        try:
            self.step(current_time, step_size)
            return True
        except (ValueError, ArithmeticError) as exc:  # bad input, integration failure
            self.log(f"doStep at t = {current_time:.9g} s, h = {step_size:g} s failed: {exc}",
                     Status.error)
            return False
        except Exception as exc:  # noqa: BLE001 - a bug: say where
            self.log(f"doStep at t = {current_time:.9g} s, h = {step_size:g} s failed: {exc!r}\n"
                     f"{traceback.format_exc()}", Status.error)
            return False

    def initialize(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def step(self, current_time: float, step_size: float) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    # ---------------------------------------------------------------- state
    @_never_raises(lambda self: {"invalid": "the state could not be taken"})
    def _get_fmu_state(self):
        """Everything a rollback needs: every variable's value, the String and
        Integer parameters, the phase, and the model's internal state (:meth:`model_state`).
        Plain lists and floats, so pythonfmu's JSON serialization is exact."""
        return {
            "arrays": {k: v.tolist() for k, v in self._arrays.items()},
            "attributes": {k: getattr(self, k) for k in self._scalar_attributes},
            "failed_message": self.failed_message,
            "phase": self.phase,
            "start_time": self.start_time,
            "model": self.model_state(),
        }

    @_reported
    @_never_raises(_none)
    def _set_fmu_state(self, state):
        """Restore a state of :meth:`_get_fmu_state`, after checking all of it: a state of
        another topology or model, or a damaged one, is refused and changes nothing."""
        arrays = self._checked_state(state)
        for k, v in arrays.items():
            self._arrays[k][...] = v
        for k, v in state["attributes"].items():
            setattr(self, k, v)
        self.failed_message = state["failed_message"]
        self.phase = state["phase"]
        self.start_time = float(state["start_time"])
        self._initializing = self.phase in ("instantiated", "initialization")
        self._dirty = False
        self._awaiting_first_step = False
        self.restore_model_state(state["model"])

    def _checked_state(self, state) -> dict:
        """The arrays of ``state`` (reshaped); ``ValueError`` saying what does not fit this FMU."""
        if not isinstance(state, dict) or "invalid" in state:
            raise ValueError(f"not an FMU state of this FMU: {state.get('invalid') if isinstance(state, dict) else type(state).__name__}")
        keys = {"arrays", "attributes", "failed_message", "phase", "start_time", "model"}
        if set(state) != keys:
            raise ValueError(f"not an FMU state of this FMU (its keys are {sorted(state)})")
        if not isinstance(state["arrays"], dict) or set(state["arrays"]) != set(self._arrays):
            raise ValueError("the FMU state's variables are not this FMU's")
        arrays = {}
        for k, v in state["arrays"].items():
            a = np.asarray(v, dtype=float)
            if a.shape != self._arrays[k].shape:
                raise ValueError(f"the FMU state's {k} has shape {a.shape}, this FMU's {self._arrays[k].shape} "
                                 "(another topology)")
            arrays[k] = a
        attrs = state["attributes"]
        if not isinstance(attrs, dict) or set(attrs) != set(self._scalar_attributes) or not all(
                type(attrs[k]) is type(getattr(self, k)) for k in attrs):
            raise ValueError("the FMU state's Integer and String parameters are not this FMU's")
        if state["phase"] not in PHASES or not (state["failed_message"] is None or isinstance(state["failed_message"], str)):
            raise ValueError("the FMU state's phase is damaged")
        if not (isinstance(state["start_time"], (int, float)) and math.isfinite(state["start_time"])):
            raise ValueError("the FMU state's start time is damaged")
        self.check_model_state(state["model"])
        return arrays

    @staticmethod
    def _fmu_state_to_bytes(state) -> bytes:
        try:
            return json.dumps(state).encode("utf-8")
        except Exception as exc:  # noqa: BLE001 - a staticmethod cannot log: the state says why
            return json.dumps({"invalid": f"the state could not be serialized: {exc}"}).encode("utf-8")

    @staticmethod
    def _fmu_state_from_bytes(data: bytes):
        try:
            return json.loads(data.decode("utf-8"))
        except Exception as exc:  # noqa: BLE001 - refused when the state is set
            return {"invalid": f"the serialized state is not readable: {exc}"}

    def model_state(self):
        """The model's internal state as JSON-ready values (subclasses)."""
        return None

    def check_model_state(self, state) -> None:
        """Raise ``ValueError`` if ``state`` is not a :meth:`model_state` of this model (subclasses)."""

    def restore_model_state(self, state) -> None:
        """Inverse of :meth:`model_state` (subclasses)."""
