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
