"""The harness's imports flow one way: the top (commands, builds, scenarios, verify) uses
``harness.verification`` and ``harness.engine``, the verification uses the engine, the engine
uses neither, nor the model library ``fmu_src`` (it knows nothing about arms)."""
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

