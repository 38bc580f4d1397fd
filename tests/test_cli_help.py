"""The command line's help and start-up: ``flexarm --help`` says what the tool does, in plain text;
every option says what it does, its unit and its default; ``--help`` imports none of the heavy
libraries (numba, scipy, numpy, fmpy, dask, mujoco, matplotlib); and bad input is refused before
anything is written (no ``--out`` folder, no FMU built)."""
import argparse
import json
import subprocess
import sys
import time

import pytest

from harness import choices
from harness.cli import main, make_parser

HEAVY = ("numba", "scipy", "numpy", "fmpy", "dask", "distributed", "mujoco", "matplotlib", "pythonfmu",
         "libcosimpy", "fmu_src")


def test_the_choices_shown_are_those_of_the_modules_that_own_them():
    from fmu_src.parameters import DISCRETIZATIONS
    from fmu_src.plant import METHODS
    from harness import scenarios
    from harness.engine.master import COUPLINGS

    assert choices.DISCRETIZATIONS == DISCRETIZATIONS and choices.METHODS == METHODS
    assert choices.COUPLINGS == COUPLINGS and set(choices.SCHEMES) == set(scenarios.SCHEMES)
    assert choices.DEFAULT_STEP == scenarios.DEFAULT_STEP
    assert choices.DEFAULT_OUTPUT_INTERVAL == scenarios.DEFAULT_OUTPUT_INTERVAL
    assert set(choices.SCENARIOS) == set(scenarios.SCENARIOS)
    for name, defaults in choices.SCENARIOS.items():
        for field, value in defaults.items():
            assert getattr(scenarios.SCENARIOS[name], field) == value, (name, field)


def _subparsers(parser):
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices


def test_the_controller_and_compare_choices_are_those_of_the_modules_that_own_them():
    from harness import choices, compare, controllers

    assert choices.CONTROLLERS == tuple(controllers.CONTROLLERS)
    assert choices.COMPARE_CONTROLLERS == compare.DEFAULT_CONTROLLERS
    assert (choices.COMPARE_BUDGET, choices.COMPARE_STEP, choices.COMPARE_TOLERANCE) == (
        compare.DEFAULT_BUDGET, compare.DEFAULT_STEP, compare.DEFAULT_TOLERANCE)


def test_the_top_help_says_what_the_tool_does_without_markup(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    assert "``" not in text and ":func:" not in text and ":mod:" not in text
    for words in ("co-simulation", "flexible", "FMU", "SSP", "Exit codes", "143"):
        assert words in text, words
    for command in ("build", "simulate", "sweep", "cosim", "verify"):
        assert f"    {command} " in text, command


#: Options whose value has a physical unit, and the unit their help must name.
UNITS = {("simulate", "--Kc"): "N/m", ("simulate", "--Cc"): "N s/m", ("simulate", "--step"): " s",
         ("simulate", "--T-task"): " s", ("simulate", "--stop-time"): " s", ("simulate", "--output-interval"): " s",
         ("cosim", "--step"): " s", ("cosim", "--stop-time"): " s", ("cosim", "--output-interval"): " s"}


def test_every_option_says_what_it_does_its_unit_and_its_default():
    missing = []
    for command, sub in _subparsers(make_parser()).items():
        for action in sub._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            name = action.option_strings[-1] if action.option_strings else action.dest
            text = action.help or ""
            if len(text) < 15:
                missing.append(f"{command} {name}: no help")
                continue
            if action.option_strings and not action.required and "default" not in text:
                missing.append(f"{command} {name}: no default in {text!r}")
            if action.required and "required" not in text and action.option_strings and command == "cosim" \
                    and name == "--step":
                missing.append(f"{command} {name}: does not say it is required")
            unit = UNITS.get((command, name))
            if unit and unit not in text:
                missing.append(f"{command} {name}: no unit {unit!r} in {text!r}")
    assert not missing, "\n".join(missing)
    help_of = {a.option_strings[-1]: a.help for a in _subparsers(make_parser())["simulate"]._actions
               if a.option_strings}
    assert "straight: 4e5" in help_of["--Kc"] and "1000" in help_of["--Cc"]  # the scenarios' own defaults
    assert _subparsers(make_parser())["build"]._option_string_actions["--discretization"].help


def test_help_imports_none_of_the_heavy_libraries():
    """What ``flexarm --help`` and ``flexarm simulate --help`` import, in a fresh process."""
    code = ("import sys\nfrom harness.cli import main\n"
            "for argv in (['--help'], ['simulate', '--help'], ['sweep', '--help'], ['cosim', '--help']):\n"
            "    try:\n        main(argv)\n    except SystemExit:\n        pass\n"
            f"print('HEAVY', sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r})))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("HEAVY"))
    assert line == "HEAVY []", line


# ------------------------------------------------------------------ bad input before anything is written
def _cases(tmp):
    return {
        "step not dividing the run": ["simulate", "straight", "--step", "0.3"],
        "bad output interval": ["simulate", "straight", "--step", "1e-3", "--output-interval", "1.5e-3"],
        "negative gain": ["simulate", "loop", "--Kc", "-1"],
        "NaN gain": ["simulate", "loop", "--Cc", "nan"],
        "unknown parameter": ["simulate", "loop", "--set", "foo=1"],
        "bad parameter value": ["simulate", "loop", "--set", "EI=-1"],
        "huge topology": ["simulate", "straight", "--segments", "100000"],
        "build, no segments": ["build", "--segments", "0"],
        "cosim, no such package": ["cosim", str(tmp / "missing.ssp"), "--step", "1e-3"],
        "cosim, not a package": ["cosim", str(tmp / "plain.txt"), "--step", "1e-3"],
        "sweep, bad spec": ["sweep", str(tmp / "bad.toml")],
        "sweep, too many runs": ["sweep", str(tmp / "many.toml"), "--max-runs", "3"],
    }


def test_bad_input_is_refused_before_the_out_folder_is_made_or_anything_built(tmp_path, capsys):
    (tmp_path / "plain.txt").write_text("not a package")
    (tmp_path / "bad.toml").write_text('scenario = "straight"\n[grid]\nKc = [-1.0]\n')
    (tmp_path / "many.toml").write_text('scenario = "straight"\n[grid]\nKc = [1e5, 2e5]\nCc = [0.0, 1.0]\n')
    failures = []
    for case, args in _cases(tmp_path).items():
        out = tmp_path / f"out_{abs(hash(case))}"
        t0 = time.perf_counter()
        code = main(args + ["--out", str(out)] + (["--quiet"] if args[0] != "build" else []))
        err = capsys.readouterr().err
        spent = time.perf_counter() - t0
        if code != 2 or not err.startswith("flexarm: error:") or len(err.strip().splitlines()) != 1:
            failures.append(f"{case}: exit {code}: {err}")
        if out.exists():
            failures.append(f"{case}: {out} was made: {sorted(p.name for p in out.rglob('*'))}")
        if spent > 30:  # seconds; building three FMUs first took far longer
            failures.append(f"{case}: took {spent:.1f} s to refuse")
    assert not failures, "\n".join(failures)


def test_a_good_cosim_still_writes_its_out_folder(system_2x4, tmp_path, capsys):
    out = tmp_path / "deep" / "cosim"
    code = main(["cosim", str(system_2x4["ssp"]), "--stop-time", "2e-3", "--step", "1e-3", "--out", str(out),
                 "--quiet"])
    assert code == 0, capsys.readouterr().err
    assert json.loads((out / "summary.json").read_text())["rows"] == 3
