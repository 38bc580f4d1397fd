"""Write ``fmi3_guard_forward.h``: the FMI 3.0 guard's generated wrappers, from the header prototypes.

    python harness/engine/native/gen_fmi3_forward.py

Every function typedef'd in ``fmi3FunctionTypes.h`` gets a wrapper in the generated file, except
those that ``fmi3_guard.c`` writes itself (:data:`HAND_WRITTEN`: the version, instantiation (which
loads Python first), freeing an instance, entering initialization and stepping (which check their
arguments), and the FMU state functions). Every other function takes the instance first, and is
either

* forwarded (:data:`FORWARDED`): ``fmi3Error`` unless the instance is live and in one of the
  function's states, or an argument pythonfmu3 would dereference is NULL; else the call goes to
  pythonfmu3's library, and its status moves the state machine (``fmi3_guard.c``, ``finish``); or
* refused (:data:`UNSUPPORTED`): ``fmi3Error`` with a log line saying why (event mode, clocks,
  model exchange, ... which the twins do not have), without reaching pythonfmu3.

A function in none of these tables stops this script: say what it is first.
``tests/test_fmi3_guard.py`` checks that the committed file is what this script writes.
"""
from __future__ import annotations

import re
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
HEADER = HERE / "fmi-standard" / "fmi3FunctionTypes.h"
OUTPUT = HERE / "fmi3_guard_forward.h"
#: Written in fmi3_guard.c.
HAND_WRITTEN = {"fmi3GetVersion", "fmi3InstantiateCoSimulation", "fmi3InstantiateModelExchange",
                "fmi3InstantiateScheduledExecution", "fmi3FreeInstance", "fmi3EnterInitializationMode",
                "fmi3DoStep", "fmi3GetFMUState", "fmi3SetFMUState", "fmi3FreeFMUState",
                "fmi3SerializedFMUStateSize", "fmi3SerializeFMUState", "fmi3DeserializeFMUState"}

#: The types pythonfmu3 has variables of (its library implements their get and set).
TYPES = ("Float64", "Int32", "Int64", "UInt64", "Boolean", "String")
_ARRAY_CHECKS = (("nValueReferences > 0 && !valueReferences", "valueReferences is NULL"),
                 ("nValues > 0 && !values", "values is NULL"))
#: ``{name: (states allowed, state after fmi3OK / fmi3Warning, state after fmi3Error, [(refused if, why)])}``
#: (a state of 0: as it was). The masks of FMI 3.0's co-simulation state machine (the getters
#: also in the error state, which stands for Terminated after an error).
FORWARDED = {
    "fmi3SetDebugLogging": ("ST_LIVE", "0", "0", [("nCategories > 0 && !categories", "categories is NULL"),
                                                  ("has_null(categories, nCategories)", "a category is NULL"),
                                                  ("not_utf8(categories, nCategories, MAX_TEXT)",
                                                   "a category is not UTF-8 text")]),
    "fmi3ExitInitializationMode": ("ST_INIT", "ST_STEP", "ST_ERROR", []),
    "fmi3Terminate": ("ST_STEP", "ST_TERMINATED", "ST_ERROR", []),
    "fmi3Reset": ("ST_LIVE", "ST_INSTANTIATED", "ST_ERROR", []),
    **{f"fmi3Get{t}": ("GETTABLE", "0", "0", list(_ARRAY_CHECKS)) for t in TYPES},
    **{f"fmi3Set{t}": ("SETTABLE", "0", "0", list(_ARRAY_CHECKS) + (
        [("not_utf8(values, nValues, MAX_STRING)", "a value is not UTF-8 text of at most 65536 bytes")]
        if t == "String" else [])) for t in TYPES},
}

_NO_TYPE = "pythonfmu3 FMUs have no {} variables"
#: ``{name: why it is refused}``: what the twins do not support.
UNSUPPORTED = {
    **{f"fmi3{op}{t}": _NO_TYPE.format(t) for op in ("Get", "Set")
       for t in ("Float32", "Int8", "UInt8", "Int16", "UInt16", "UInt32", "Binary")},
    **{name: "this FMU has no event mode (hasEventMode is false)"
       for name in ("fmi3EnterEventMode", "fmi3EnterStepMode", "fmi3UpdateDiscreteStates", "fmi3EvaluateDiscreteStates")},
    **{name: "this FMU has no clocks"
       for name in ("fmi3GetClock", "fmi3SetClock", "fmi3GetIntervalDecimal", "fmi3GetIntervalFraction",
                    "fmi3GetShiftDecimal", "fmi3GetShiftFraction", "fmi3SetIntervalDecimal",
                    "fmi3SetIntervalFraction", "fmi3SetShiftDecimal", "fmi3SetShiftFraction",
                    "fmi3ActivateModelPartition")},
    **{name: "this FMU has no structural parameters"
       for name in ("fmi3EnterConfigurationMode", "fmi3ExitConfigurationMode")},
    **{name: "a model-exchange function: this FMU supports co-simulation only"
       for name in ("fmi3EnterContinuousTimeMode", "fmi3CompletedIntegratorStep", "fmi3SetTime",
                    "fmi3SetContinuousStates", "fmi3GetContinuousStateDerivatives", "fmi3GetEventIndicators",
                    "fmi3GetContinuousStates", "fmi3GetNominalsOfContinuousStates",
                    "fmi3GetNumberOfEventIndicators", "fmi3GetNumberOfContinuousStates")},
    "fmi3GetDirectionalDerivative": "providesDirectionalDerivative is false",
    "fmi3GetAdjointDerivative": "providesAdjointDerivative is false",
    "fmi3GetOutputDerivatives": "maxOutputDerivativeOrder is 0",
    "fmi3GetNumberOfVariableDependencies": "this FMU provides no variable dependencies",
    "fmi3GetVariableDependencies": "this FMU provides no variable dependencies",
}


def prototypes(text: str) -> list:
    """``[(return type, name, [(declaration, parameter name)])]`` of the header's ``...TYPE`` typedefs."""
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    out = []
    for ret, name, params in re.findall(r"typedef\s+([\w\s\*]+?)\s*\b(fmi3\w+)TYPE\s*\(([^;]*?)\)\s*;", text):
        args = []
        for p in params.split(","):
            p = " ".join(p.split())
            if not p or p == "void":
                continue
            m = re.search(r"(\w+)\s*(\[\s*\])?$", p)
            args.append((p, m.group(1)))
        out.append((" ".join(ret.split()), name, args))
    return out


def wrapper(ret: str, name: str, args: list) -> str:
    if not (args and args[0][0] == "fmi3Instance instance" and ret == "fmi3Status"):
        raise ValueError(f"{name} does not take an instance first: write it in fmi3_guard.c (HAND_WRITTEN)")
    decl = ", ".join(d for d, _ in args)
    head = [f"FMI3_Export fmi3Status {name}({decl}) {{"]
    if name in UNSUPPORTED:
        unused = "".join(f"(void){n}; " for _, n in args[1:]).rstrip()
        body = [f'    BEGIN("{name}", ST_LIVE)'] + ([f"    {unused}"] if unused else []) + \
            [f'    guard_log(I, fmi3Error, "%s is not supported: {UNSUPPORTED[name]}", fn_);', "    return fmi3Error;"]
    elif name in FORWARDED:
        mask, on_ok, on_error, checks = FORWARDED[name]
        call = ", ".join(["I->inner"] + [n for _, n in args[1:]])
        head.insert(0, f"INNER_SLOT({name})")
        body = [f"    {name}TYPE *f = INNER({name});", f'    BEGIN("{name}", {mask})']
        body += [f'    if ({cond}) return refuse(I, fn_, "{why}");' for cond, why in checks]
        body += ["    if (!f) return fmi3Error;", "    I->last_error[0] = 0;",
                 f"    return finish(I, fn_, f({call}), {on_ok}, {on_error});"]
    else:
        raise ValueError(f"{name} is in neither FORWARDED, UNSUPPORTED nor HAND_WRITTEN: say what the guard does")
    return "\n".join(head + body + ["}"])


def generate() -> str:
    protos = [p for p in prototypes(HEADER.read_text()) if p[1] not in HAND_WRITTEN]
    head = ("/* Generated by gen_fmi3_forward.py from fmi3FunctionTypes.h: do not edit. Included by fmi3_guard.c,\n"
            " * which defines INNER_SLOT(), INNER(), BEGIN(), the states ST_* and their masks, refuse(),\n"
            " * guard_log(), has_null(), not_utf8() and finish(). */\n")
    return head + "\n\n".join(wrapper(*p) for p in protos) + "\n"


if __name__ == "__main__":
    OUTPUT.write_text(generate())
    print(f"wrote {OUTPUT}", file=sys.stderr)
