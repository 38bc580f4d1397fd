"""The harness's imports flow one way: the top (commands, builds, scenarios, sweeps, verify) uses
``harness.verification`` and ``harness.engine``, the verification uses the engine, the engine
uses neither, nor the model library ``fmu_src`` (it knows nothing about arms). The test tools
(``harness.testing``) use the engine and nothing of ours uses them; a sweep knows nothing of the
verification; inside ``harness.sweep`` and ``harness.verify_sections`` each module uses only the
few rooms beside it listed here; and no module is longer than a reader holds in mind."""
import ast
from pathlib import Path

import pytest

HARNESS = Path(__file__).resolve().parent.parent / "harness"
#: A module's floor: a module may import its own floor and those below it.
FLOORS = {"harness.engine": 0, "harness.verification": 1}
TOP = 2


def module_name(path: Path) -> str:
    parts = path.relative_to(HARNESS.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def floor(name: str) -> int:
    return next((f for room, f in FLOORS.items() if name == room or name.startswith(room + ".")), TOP)


def imports(path: Path):
    """``[(line, absolute module)]`` of every import in ``path``, function-level ones included."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module
            out.append((node.lineno, mod))
            out += [(node.lineno, f"{mod}.{a.name}") for a in node.names]  # from harness import checks
    return out


MODULES = sorted(HARNESS.rglob("*.py"))


def test_the_rooms_exist():
    names = {module_name(p) for p in MODULES}
    assert {"harness.engine.master", "harness.verification.checks", "harness.cli"} <= names
    assert {f"harness.sweep.{m}" for m in SWEEP} <= names
    assert {f"harness.verify_sections.{m}" for m in SECTIONS} <= names
    assert {"harness.testing.fmi_fuzz", "harness.testing.fmi3_fuzz"} <= names


@pytest.mark.parametrize("path", MODULES, ids=[module_name(p) for p in MODULES])
def test_no_import_goes_up(path):
    here = floor(module_name(path))
    known = {module_name(p) for p in MODULES}
    upward = [(line, mod) for line, mod in imports(path)
              if mod in known and mod != "harness" and floor(mod) > here]
    assert not upward, f"{module_name(path)} (floor {here}) imports from above: {upward}"
    if here == 0:
        arms = [(line, mod) for line, mod in imports(path) if mod.split(".")[0] == "fmu_src"]
        assert not arms, f"{module_name(path)}: the engine imports the model library: {arms}"


# ---------------------------------------------------------------- the model library, fmu_src
FMU_SRC = HARNESS.parent / "fmu_src"
FMU_MODULES = sorted(FMU_SRC.rglob("*.py"))
#: What the compiled kernels may import besides each other: numerical code only (numpy, numba,
#: math), and the standard library's os and hashlib for where their machine code is cached,
#: time for the clock where numba is not. No FMI, no harness, not the rest of the model library:
#: the kernels are the floor everything else stands on.
KERNEL_IMPORTS = {"__future__", "numpy", "numba", "math", "os", "hashlib", "time"}
#: The FMI libraries: only the FMU slaves (fmu_src.slaves) adapt the physics to them.
FMI_LIBRARIES = {"pythonfmu", "pythonfmu3", "fmpy"}


def test_the_kernels_import_only_numerics_and_each_other():
    kernels = [p for p in FMU_MODULES if module_name(p).startswith("fmu_src.kernels")]
    assert len(kernels) >= 8, kernels  # dynamics, ledger, control law, one module per integrator, ...
    for path in kernels:
        bad = [(line, mod) for line, mod in imports(path)
               if not (mod.split(".")[0] in KERNEL_IMPORTS or mod == "fmu_src.kernels"
                       or mod.startswith("fmu_src.kernels."))]
        assert not bad, f"{module_name(path)} imports beyond numpy, numba and the kernels: {bad}"


@pytest.mark.parametrize("path", FMU_MODULES, ids=[module_name(p) for p in FMU_MODULES])
def test_the_model_library_knows_nothing_of_the_harness_and_its_physics_nothing_of_fmi(path):
    name = module_name(path)
    found = imports(path)
    harness = [(line, mod) for line, mod in found if mod.split(".")[0] == "harness"]
    assert not harness, f"{name} imports the harness: {harness}"
    if not name.startswith("fmu_src.slaves"):
        fmi = [(line, mod) for line, mod in found
               if mod.split(".")[0] in FMI_LIBRARIES or mod.startswith("fmu_src.slaves")]
        assert not fmi, f"{name} (physics) imports FMI or the FMU slaves: {fmi}"


def ours(path):
    """``[(line, module)]`` of the imports of ``path`` that name a module of the harness."""
    known = {module_name(p) for p in MODULES}
    return [(line, mod) for line, mod in imports(path) if mod in known and mod != "harness"]


def room(mod: str, package: str) -> str | None:
    """The module of ``package`` that ``mod`` is or is in (``harness.sweep.spec.run_key`` -> ``spec``)."""
    if not mod.startswith(package + "."):
        return None
    return mod[len(package) + 1:].split(".")[0]


@pytest.mark.parametrize("path", MODULES, ids=[module_name(p) for p in MODULES])
def test_nothing_of_ours_uses_the_test_tools(path):
    name = module_name(path)
    if name == "harness.testing" or name.startswith("harness.testing."):
        return
    used = [(line, mod) for line, mod in ours(path) if mod == "harness.testing" or mod.startswith("harness.testing.")]
    assert not used, f"{name} imports a test tool (harness.testing is for tests and benchmarks): {used}"


#: What ``flexarm verify`` is made of: a sweep imports none of it (it runs scenarios, not checks).
VERIFICATION = ("harness.verification", "harness.verify", "harness.verify_sections", "harness.verify_jobs",
                "harness.report")
#: The sweep's modules and those of the sweep each may import: the spec and the store stand alone,
#: the runner needs only the spec, the figures read the store, the engine composes them.
SWEEP = {"spec": set(), "store": {"spec"}, "runner": {"spec"}, "figures": {"spec", "store"},
         "engine": {"spec", "store", "runner", "figures"}}
#: The families of checks of ``flexarm verify`` and the other families each may import: only the
#: linearized plant's passivity section, which also compares its poles with MuJoCo's (a reference).
SECTIONS = {"energy": set(), "passivity": {"references"}, "convergence": set(), "references": set(),
            "coupling": set()}


def _in(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


SWEEP_MODULES = [p for p in MODULES if _in(module_name(p), "harness.sweep")]
SECTION_MODULES = [p for p in MODULES if _in(module_name(p), "harness.verify_sections")]


@pytest.mark.parametrize("path", SWEEP_MODULES, ids=[module_name(p) for p in SWEEP_MODULES])
def test_a_sweep_knows_nothing_of_the_verification_and_its_rooms_stay_apart(path):
    name = module_name(path)
    used = [(line, mod) for line, mod in ours(path) if any(_in(mod, v) for v in VERIFICATION)]
    assert not used, f"{name} imports the verification: {used}"
    here = room(name, "harness.sweep")
    if here is None:  # the package's __init__: the public API, from every room
        return
    assert here in SWEEP, f"{name}: a new room of the sweep; say in SWEEP what it may import"
    other = [(line, mod) for line, mod in ours(path)
             if (r := room(mod, "harness.sweep")) is not None and r != here and r not in SWEEP[here]]
    assert not other, f"{name} may import {sorted(SWEEP[here]) or 'no other room of the sweep'}, not {other}"


@pytest.mark.parametrize("path", SECTION_MODULES, ids=[module_name(p) for p in SECTION_MODULES])
def test_each_family_of_checks_stands_alone(path):
    name = module_name(path)
    up = [(line, mod) for line, mod in ours(path) if mod in ("harness.verify", "harness.cli")
          or mod.startswith(("harness.verify.", "harness.cli."))]
    assert not up, f"{name} imports the command that runs it: {up}"
    here = room(name, "harness.verify_sections")
    if here is None:
        return
    assert here in SECTIONS, f"{name}: a new family of checks; say in SECTIONS what it may import"
    other = [(line, mod) for line, mod in ours(path)
             if (r := room(mod, "harness.verify_sections")) is not None and r != here and r not in SECTIONS[here]]
    assert not other, f"{name} may import {sorted(SECTIONS[here]) or 'no other family'}, not {other}"


#: The most lines of a module of ours (harness and fmu_src): about what a reader holds in mind at once.
MAX_LINES = 500
#: Longer modules, each with the reason it stays whole.
LONG_MODULES = {
    "harness/testing/fmi_fuzz.py": "the FMI 2.0 fuzzer: drawing a call sequence and replaying it in the child "
                                   "(one ctypes prototype and one branch per fmi2 function, ~270 lines) read "
                                   "together; the child processes and the campaign (~160 lines, shared with "
                                   "fmi3_fuzz) could be a module of their own",
}


def test_no_module_is_longer_than_a_reader_holds_in_mind():
    root = HARNESS.parent
    long = {p.relative_to(root).as_posix(): len(p.read_text().splitlines()) for p in MODULES + FMU_MODULES}
    long = {p: n for p, n in long.items() if n > MAX_LINES}
    unlisted = {p: n for p, n in long.items() if p not in LONG_MODULES}
    assert not unlisted, (f"modules over {MAX_LINES} lines: {unlisted}; split them along a seam, or list one in "
                          "LONG_MODULES with the reason it stays whole")
    stale = sorted(set(LONG_MODULES) - set(long))
    assert not stale, f"LONG_MODULES lists modules no longer over {MAX_LINES} lines (or gone): {stale}"
