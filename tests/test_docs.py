"""Every command that README.md and docs/ show is run.

A fenced block marked ```` ```sh run ```` is run here, each line a command (the comment after
two spaces and ``#`` dropped), in a temporary folder holding the repository's ``examples/``,
shortened where it is long: co-simulations stop after 0.05 s, ``flexarm verify`` runs
``--quick``. ``flexarm sweep`` commands are run by tests/test_sweep.py (the sweep guide's
blocks, plain ```` ```sh ````, with the cluster on this machine); a plain block elsewhere must
be listed in :data:`RUN_ELSEWHERE` with what runs it.
"""
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
ENV = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
#: Plain ```sh blocks that this test does not run, by (file, first command), and what runs them.
RUN_ELSEWHERE = {
    ("README.md", "pip install -e '.[test]' && flexarm verify"): ".ci/run (the install) and tests/test_checks.py",
    ("README.md", "python -m pytest -q"): ".ci/run",
    ("docs/sweep.md", "flexarm sweep examples/sweeps/payload_gain.toml --out payload"): "tests/test_sweep.py",
    ("docs/sweep.md", "dask scheduler --port 8786"): "tests/test_sweep.py",
    ("docs/cli.md", "flexarm build --links 2 --segments 4 --out fmus"): "tests/test_cosim_cli.py",
    ("docs/interop.md", "OMSimulator FlexibleArmSystem_2x4_interface.ssp --stopTime=0.5 --resultFile=result.csv"):
        "tests/test_foreign_hosts.py (OMSimulator from ../shared/hosts/)",
    ("docs/interop.md", "flexarm build --links 2 --segments 4 --container --out fmus"): "tests/test_container.py",
}
SHORT = "0.05"  # s


def blocks():
    """``[(file, info, [command lines])]`` of every ```sh block."""
    out = []
    for path in DOCS:
        for info, body in re.findall(r"^```(sh[^\n]*)\n(.*?)^```", path.read_text(), re.S | re.M):
            lines = [re.split(r"\s#(?:\s|$)", ln)[0].strip() for ln in body.splitlines()]
            out.append((str(path.relative_to(ROOT)), info.strip(), [ln for ln in lines if ln]))
    return out


def shortened(cmd: list) -> list:
    """The command as this test runs it: short co-simulations, a quick verification."""
    cmd = list(cmd)
    if cmd[:2] in (["flexarm", "simulate"], ["flexarm", "cosim"]):
        if "--stop-time" in cmd:
            cmd[cmd.index("--stop-time") + 1] = SHORT
        else:
            cmd += ["--stop-time", SHORT]
        if cmd[1] == "simulate":
            cmd.append("--quiet")
    if cmd[:2] == ["flexarm", "verify"] and "--quick" not in cmd:
        cmd.append("--quick")
    if cmd[0] == "flexarm":
        cmd = [sys.executable, "-m", "harness.cli", *cmd[1:]]
    elif cmd[0] == "fmpy":
        cmd = [sys.executable, "-m", "fmpy.cli", *cmd[1:]]
    return cmd


def test_every_shell_block_is_run_here_or_by_a_named_test():
    found = blocks()
    assert len(found) >= 8, found
    for path, info, lines in found:
        if info == "sh run":
            continue
        assert info == "sh", (path, info)
        assert (path, lines[0]) in RUN_ELSEWHERE, f"{path}: a shell block that nothing runs: {lines}"


RUNNABLE = [(path, line) for path, info, lines in blocks() if info == "sh run" for line in lines]


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    d = tmp_path_factory.mktemp("docs")
    shutil.copytree(ROOT / "examples", d / "examples")
    return d


@pytest.mark.parametrize("path, line", RUNNABLE, ids=[f"{p}:{ln[:60]}" for p, ln in RUNNABLE])
def test_the_command_runs(path, line, workdir):
    cmd = shlex.split(line)
    if cmd[:2] == ["flexarm", "sweep"]:  # run in full by tests/test_sweep.py from the sweep guide
        assert line in (ROOT / "docs" / "sweep.md").read_text(), f"{path}: {line} is not in docs/sweep.md"
        return
    res = subprocess.run(shortened(cmd), cwd=workdir, env=ENV, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, f"{path}: {line}\n{res.stdout[-2000:]}\n{res.stderr[-2000:]}"
