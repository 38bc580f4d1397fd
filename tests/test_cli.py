"""The command line under faults: one-line errors and exit code 2 for bad input (never a Python
traceback), the recording interval following the step, Ctrl-C as an interruption (exit 130,
partial results kept), and the same instability monitor for both co-simulation engines."""
import json
import os
import signal
import subprocess
import sys
import time

import pytest

FLEXARM = [sys.executable, "-m", "harness.cli"]


def run(args, timeout=600, **kw):
    return subprocess.run(FLEXARM + args, capture_output=True, text=True, timeout=timeout, **kw)


def _bad_inputs(tmp):
    a_file = tmp / "a_file"
    a_file.write_text("x")
    return {
        "--out is a file": (["simulate", "straight", "--out", str(a_file)], "is a file, not a folder"),
        "--out below a file": (["simulate", "straight", "--out", str(a_file / "sub")], "cannot write there"),
        "--out not writable": (["simulate", "straight", "--out", "/proc/flexarm_results"], "cannot write there"),
        "build --out is a file": (["build", "--out", str(a_file)], "is a file, not a folder"),
        "verify --out is a file": (["verify", "--out", str(a_file)], "is a file, not a folder"),
        "huge topology": (["simulate", "straight", "--segments", "100000", "--out", str(tmp / "huge")],
                          "n_segments = 100000: is too large"),
        "huge build": (["build", "--segments", "100000", "--out", str(tmp / "hb")], "is too large"),
        "no segments": (["build", "--segments", "0", "--out", str(tmp / "zero")], "n_segments = 0"),
        "negative step": (["simulate", "straight", "--step=-1e-3", "--out", str(tmp / "s")], "step"),
        "NaN step": (["simulate", "straight", "--step", "nan", "--out", str(tmp / "s")], "step"),
        "step not dividing the run": (["simulate", "straight", "--step", "0.3", "--out", str(tmp / "s")],
                                      "is not a whole number of communication steps"),
        "bad output interval": (["simulate", "straight", "--step", "1e-3", "--output-interval", "1.5e-3",
                                 "--out", str(tmp / "s")], "output_interval"),
        "negative gain": (["simulate", "loop", "--Kc", "-1", "--out", str(tmp / "s")], "Kc = -1.0"),
        "NaN gain": (["simulate", "loop", "--Cc", "nan", "--out", str(tmp / "s")], "Cc = nan"),
        "unknown parameter": (["simulate", "loop", "--set", "foo=1", "--out", str(tmp / "s")], "foo"),
        "bad parameter value": (["simulate", "loop", "--set", "EI=-1", "--out", str(tmp / "s")], "EI[1] = -1.0"),
        "not a number": (["simulate", "loop", "--set", "EI=abc", "--out", str(tmp / "s")], "EI = 'abc'"),
        "no NAME=VALUE": (["simulate", "loop", "--set", "EI", "--out", str(tmp / "s")], "NAME=VALUE"),
    }


def test_bad_input_gets_one_line_and_exit_code_2_never_a_traceback(tmp_path, capsys):
    """Every case through ``harness.cli.main`` in this process (what ``python -m harness.cli`` runs
    and exits with; an exception that escaped it would fail here as the traceback the command
    prints), then one case of each command as a process of its own: the entry point itself."""
    from harness.cli import main

    failures = []
    for case, (args, text) in _bad_inputs(tmp_path).items():
        t0 = time.perf_counter()
        code = main(args + ["--quiet"] if args[0] != "build" else args)
        err = capsys.readouterr().err
        lines = [ln for ln in err.splitlines() if ln.strip()]
        ok = (code == 2 and "Traceback" not in err and lines and lines[-1].startswith("flexarm: error:")
              and text in err and time.perf_counter() - t0 < 60)
        if not ok:
            failures.append(f"{case}: exit {code}: {err[-500:]}")
    assert not failures, "\n".join(failures)
    cases = _bad_inputs(tmp_path)
    for case in ("NaN step", "no segments", "verify --out is a file"):
        args, text = cases[case]
        t0 = time.perf_counter()
        r = run(args + ["--quiet"] if args[0] != "build" else args, timeout=120)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert (r.returncode == 2 and "Traceback" not in r.stderr and lines and lines[-1].startswith("flexarm: error:")
                and text in r.stderr and time.perf_counter() - t0 < 60), f"{case}: exit {r.returncode}: {r.stderr[-500:]}"


def test_the_fast_run_of_the_readme_works_and_records_at_its_step(tmp_path):
    out = tmp_path / "fast"
    r = run(["simulate", "straight", "--coupling", "interface-gauss-seidel", "--step", "1e-2", "--out", str(out),
             "--quiet"])
    assert r.returncode == 0, r.stderr
    lines = (out / "results.csv").read_text().splitlines()
    assert len(lines) == 1 + 201  # t = 0, 0.01, ..., 2 s: the interval followed the step
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed"] is False and summary["max_abs_phi_deg"]["phi[1,1]"] > 0.5


def test_ctrl_c_interrupts_the_run_keeping_the_results(tmp_path):
    out = tmp_path / "loop"
    proc = subprocess.Popen(FLEXARM + ["simulate", "loop", "--out", str(out), "--quiet"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    csv = out / "results.csv"
    deadline = time.time() + 300
    while time.time() < deadline and not (csv.exists() and csv.stat().st_size > 20000):
        time.sleep(0.2)  # until the co-simulation is well under way
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert "interrupted at t = " in stderr and "Traceback" not in stderr, stderr
    rows = csv.read_text().splitlines()
    assert len(rows) > 10 and rows[0].startswith("time,")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed"] is True and summary["interrupted"] is True and 0 < summary["failed_at_s"] < 4.0
    last = float(rows[-1].split(",")[0])
    assert last == pytest.approx(summary["failed_at_s"], abs=1e-3)


@pytest.mark.parametrize("engine", ["fmpy", "libcosim"])
def test_both_engines_stop_an_unstable_coupling_within_seconds(tmp_path, engine):
    """Plain Jacobi at 1e-3 s with the paper's stiff springs: both engines stop it, with the
    same monitor, as soon as the coupling has created energy (it crawled for minutes in libcosim)."""
    out = tmp_path / engine
    t0 = time.perf_counter()
    r = run(["simulate", "straight", "--coupling", "jacobi", "--step", "1e-3", "--engine", engine, "--out", str(out),
             "--quiet"], timeout=300)
    assert r.returncode == 3, r.stderr
    assert "unstable" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert time.perf_counter() - t0 < 60
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed"] is True and summary["failed_at_s"] < 0.5


def test_a_large_topology_is_built_with_a_warning_naming_its_size(tmp_path):
    import warnings

    from harness.build import TopologyWarning, check_topology

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_topology(2, 300, "paper")
    assert any(issubclass(w.category, TopologyWarning) and "600 springs" in str(w.message) for w in caught)
    env = dict(os.environ)
    r = subprocess.run(FLEXARM + ["simulate", "straight", "--segments", "300", "--stop-time", "0.0",
                                  "--out", str(tmp_path / "s"), "--quiet"], capture_output=True, text=True,
                       timeout=120, env=env)
    assert "flexarm: warning: a large arm: 2 x 300 = 600 springs" in r.stderr and "Traceback" not in r.stderr
