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
    ("README.md", "python -m pytest -q -n 2 --dist loadgroup"): ".ci/run",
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


_RUN = [(path, line) for path, info, lines in blocks() if info == "sh run" for line in lines]
#: Each distinct command once, in the order the docs give them, with every file that shows it
#: (README.md and the guides repeat some: the same command in the same folder checks nothing more).
RUNNABLE = [(", ".join(dict.fromkeys(p for p, ln in _RUN if ln == line)), line)
            for line in dict.fromkeys(ln for _, ln in _RUN)]


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    d = tmp_path_factory.mktemp("docs")
    shutil.copytree(ROOT / "examples", d / "examples")
    return d


# The commands build on each other's files (a build, then a simulation of what it wrote) in one
# folder: with ``-n 2 --dist loadgroup`` (the README's command) they all run in one worker, in order.
@pytest.mark.xdist_group("docs_commands")
@pytest.mark.parametrize("path, line", RUNNABLE, ids=[f"{p}:{ln[:60]}" for p, ln in RUNNABLE])
def test_the_command_runs(path, line, workdir):
    cmd = shlex.split(line)
    if cmd[:2] == ["flexarm", "sweep"]:  # run in full by tests/test_sweep.py from the sweep guide
        assert line in (ROOT / "docs" / "sweep.md").read_text(), f"{path}: {line} is not in docs/sweep.md"
        return
    res = subprocess.run(shortened(cmd), cwd=workdir, env=ENV, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, f"{path}: {line}\n{res.stdout[-2000:]}\n{res.stderr[-2000:]}"


def test_ci_runs_the_readmes_test_command_after_installing_from_the_projects_files():
    """CI (`.ci/run`) is the README's set-up: the install from pyproject.toml, then exactly the
    README's test command (``python`` spelled ``python3``), whose plugins the test extra declares."""
    readme_block = next(lines for path, info, lines in blocks()
                        if path == "README.md" and lines[0].startswith("pip install -e"))
    test_command = next(ln for ln in readme_block if "pytest" in ln)
    ci = [ln.strip() for ln in (ROOT / ".ci" / "run").read_text().splitlines()
          if ln.strip() and not ln.lstrip().startswith("#")]
    assert ci[-1] == test_command.replace("python -m", "python3 -m", 1), (ci[-1], test_command)
    assert "python3 -m pip install --quiet -e '.[test]'" in ci
    if " -n " in test_command:  # pytest-xdist runs the suite on several cores
        tomllib = pytest.importorskip("tomllib")  # Python 3.11 and newer

        extra = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]["test"]
        assert any(req.startswith("pytest-xdist") for req in extra), extra


# ------------------------------------------------------------------ docs/reference.md
REFERENCE = ROOT / "docs" / "reference.md"


def _section(text: str, heading: str) -> str:
    """The part of ``text`` from the line ``heading`` to the next heading of the same level or above."""
    level = heading.split()[0]
    start = text.index(heading + "\n")
    rest = text[start + len(heading) + 1:]
    ends = [m.start() for m in re.finditer(rf"^#{{1,{len(level)}}} ", rest, re.M)]
    return rest[:ends[0]] if ends else rest


@pytest.fixture(scope="module")
def fmus_both_versions(system_2x4, system_2x4_fmi3):
    three = system_2x4_fmi3  # the session's FMI 3.0 twins, not a second build of them
    return {("plant", 2): system_2x4["plant"], ("controller", 2): system_2x4["controller"],
            ("plant", 3): three["plant"], ("controller", 3): three["controller"]}


def test_the_reference_is_what_the_built_fmus_and_the_parser_declare(fmus_both_versions):
    from harness.reference_doc import render

    expected = render(fmus_both_versions)
    assert REFERENCE.read_text() == expected, (
        "docs/reference.md disagrees with the FMUs' model descriptions or the command line: "
        "run `python -m harness.reference_doc`")


def test_the_reference_lists_every_variable_of_the_model_descriptions(fmus_both_versions):
    """Read directly from the model descriptions (not through the generator): every variable of
    both versions, with its unit and start value, is a row of the model's table."""
    from fmpy import read_model_description

    text = REFERENCE.read_text()
    for (kind, version), path in fmus_both_versions.items():
        md = read_model_description(str(path))
        table = _section(text, f"### {'Plant' if kind == 'plant' else 'Controller'}: `{md.modelName}`")
        rows = {m.group(1): m.group(0) for m in re.finditer(r"^\| `([A-Za-z_0-9]+)(?:\[[ij,]+\])?` \|.*$", table, re.M)}
        for v in md.modelVariables:
            if v.causality == "independent":
                continue
            base = v.name.split("[")[0]
            assert base in rows, f"{md.modelName} (FMI {version}): {v.name} is not in docs/reference.md"
            cells = [c.strip() for c in rows[base].strip("|").split(" | ")]
            assert cells[2] == (v.unit or ""), (v.name, cells)
            if v.start is not None and v.type != "String":
                assert float(str(v.start).split()[0]) in [float(x) for x in re.findall(r"[-+0-9.e]+", cells[3])], (v.name, cells)


def _help_options(command: str) -> set:
    res = subprocess.run([sys.executable, "-m", "harness.cli", command, "--help"], cwd=ROOT, env=ENV,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    return set(re.findall(r"(?<![\w-])(--[A-Za-z][\w-]*)", res.stdout)) - {"--help"}


@pytest.mark.parametrize("command", ["build", "simulate", "sweep", "cosim", "verify"])
def test_the_reference_lists_every_option_of_the_help(command):
    table = _section(REFERENCE.read_text(), f"### `flexarm {command}`")
    listed = {m for m in re.findall(r"^\| `(--[A-Za-z][\w-]*)`", table, re.M)}
    assert listed == _help_options(command), f"flexarm {command}: --help and docs/reference.md differ"


# ------------------------------------------------------------------ options named in the docs
def named_options():
    """``[(file, line number, command, option)]``: every ``--option`` the docs give a ``flexarm``
    command, in code blocks and inline code (``flexarm simulate ... --step 1e-2``), and the bare
    ```--option``` spans of a section whose heading names ``flexarm COMMAND`` (or, outside such
    a section, of a paragraph that names one)."""
    out = []
    for path in DOCS:
        in_block, section = False, None
        lines = path.read_text().splitlines()
        for k, line in enumerate(lines):
            if line.startswith("```"):
                in_block = not in_block
                continue
            if in_block:
                spans = [re.split(r"\s#(?:\s|$)", line)[0]]
            else:
                if line.startswith("#"):
                    m = re.search(r"`flexarm (\w+)", line)
                    section = m.group(1) if m else None
                spans = re.findall(r"`([^`]+)`", line)
            for span in spans:
                m = re.search(r"\bflexarm (\w+)\b(.*)", span)
                bare = not m
                if m:
                    command, rest = m.group(1), m.group(2)
                elif span.startswith("--") and not in_block:
                    command, rest = section, span
                    if command is None:  # the paragraph's command, if it names one
                        k0 = k
                        while k0 > 0 and lines[k0 - 1].strip():
                            k0 -= 1
                        named = re.findall(r"`flexarm (\w+)", " ".join(lines[k0:k + 1]))
                        command = named[-1] if named else None
                else:
                    continue
                k0 = k  # the paragraph, for an option of another tool
                while k0 > 0 and lines[k0 - 1].strip():
                    k0 -= 1
                k1 = k
                while k1 + 1 < len(lines) and lines[k1 + 1].strip():
                    k1 += 1
                for option in re.findall(r"(?<![\w-])(--[A-Za-z][\w-]*)", rest):
                    out.append((str(path.relative_to(ROOT)), k + 1, command, option, bare,
                                " ".join(lines[k0:k1 + 1])))
    return out


#: Options the docs give to other programs, by the word of the paragraph that names the program.
OTHER_PROGRAMS = {"--enable-shared": "libpython",  # CPython's configure: a shared libpython
                  "--nthreads": "worker",  # dask worker's
                  "--start-value": "fmusim",  # the Reference-FMUs' simulator
                  "--stepSize": "OMSimulator", "--algLoopSolver": "OMSimulator"}


def _other_program(option: str, paragraph: str) -> bool:
    """Whether ``paragraph`` names a program that takes ``option``: a script of benchmarks/ that
    declares it, or :data:`OTHER_PROGRAMS`."""
    if OTHER_PROGRAMS.get(option, "\0") in paragraph:
        return True
    for script in (ROOT / "benchmarks").glob("*.py"):
        if script.stem in paragraph and re.search(rf"add_argument\(\s*[\"']{option}[\"']", script.read_text()):
            return True
    return False


def test_every_option_the_docs_name_is_accepted_by_the_command_line():
    from harness.cli import make_parser

    parser = make_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    found = named_options()
    assert len(found) > 30, found
    bad = []
    for path, line, command, option, bare, paragraph in found:
        if bare and _other_program(option, paragraph):
            continue
        if command is None:
            if not any(option in p._option_string_actions for p in sub.choices.values()):
                bad.append(f"{path}:{line}: {option} is an option of no flexarm command (nor of a program "
                           "the paragraph names)")
        elif command not in sub.choices:
            bad.append(f"{path}:{line}: flexarm {command} is not a command")
        elif option not in sub.choices[command]._option_string_actions:
            bad.append(f"{path}:{line}: flexarm {command} has no option {option}")
    assert not bad, "\n".join(bad)


def test_the_sweep_guides_simulate_options_are_simulate_options():
    """docs/sweep.md lists the sweep keys that are `flexarm simulate` options; each is one."""
    from harness.cli import make_parser

    text = (ROOT / "docs" / "sweep.md").read_text()
    m = re.search(r"The options are those of `flexarm simulate` \(([^)]*)\)", text)
    assert m, "docs/sweep.md no longer lists the simulate options"
    names = re.findall(r"`(\w+)`", m.group(1))
    sub = next(a for a in make_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    accepted = sub.choices["simulate"]._option_string_actions
    assert len(names) >= 10 and all("--" + n.replace("_", "-") in accepted for n in names), \
        [n for n in names if "--" + n.replace("_", "-") not in accepted]


def test_the_reference_names_the_files_and_keys_a_simulate_run_writes(workdir):
    """The output files the reference lists for `flexarm simulate` are those a run writes, and
    the summary.json keys it names are the summary's (the settings aside)."""
    run = workdir / "straight"
    if not (run / "summary.json").exists():  # the README's run, unless only this test was selected
        cmd = shortened(["flexarm", "simulate", "straight", "--coupling", "interface-gauss-seidel", "--step", "1e-2",
                         "--out", "straight"])
        res = subprocess.run(cmd, cwd=workdir, env=ENV, capture_output=True, text=True, timeout=600)
        assert res.returncode == 0, res.stderr
    text = _section(_section(REFERENCE.read_text(), "## Output files"), "### `flexarm simulate`")
    rows = re.findall(r"^\| (.+?) \| (.+) \|$", text, re.M)[2:]  # past the header and its rule
    listed = {name.rstrip("/") for first, _ in rows for name in re.findall(r"`([^`]+)`", first)}
    assert listed == {p.name for p in run.iterdir()}
    import json

    summary = json.loads((run / "summary.json").read_text())
    described = dict(rows)["`summary.json`"]
    named = set(re.findall(r"`([A-Za-z_]+)`", described))
    assert named - {"error", "failed_at_s"} <= set(summary), named - set(summary)  # those two: failed runs only
    settings = {"scenario", "n_links", "n_segments", "discretization", "Kc", "Cc", "T_task", "elbow", "stop_time",
                "engine", "step", "coupling", "ssp", "tag", "controller"}
    assert set(summary) - settings <= named, set(summary) - settings - named
