"""`flexarm sweep`: the spec checked before anything runs, the rows equal to single `flexarm
simulate` runs, unstable runs recorded, resuming without rerunning, a run that crashes its process
recorded as failed while the sweep goes on, and the sweep guide's commands (docs/sweep.md) (local and on a Dask
cluster started from the command line)."""
import csv
import json
import math
import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from harness.verification import checks as ck
from harness.cli import main
from harness.engine.master import read_results
from harness.sweep import METRICS, load_spec, parse_spec, run_key

ROOT = Path(__file__).resolve().parent.parent
FLEXARM = [sys.executable, "-m", "harness.cli"]
ENV = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}


def sweep(args, env=None, timeout=300):
    return subprocess.run(FLEXARM + ["sweep", *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT,
                          env=env or ENV)


def rows_of(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


# ------------------------------------------------------------------ bad specs
BAD = {
    "unknown top-level key": ('scenario = "straight"\nstepp = 1\n[grid]\nKc = [1e5]\n', "unknown key 'stepp'"),
    "unknown option": ('scenario = "straight"\n[fixed]\nfoo = 1\n[grid]\nKc = [1e5]\n', "[fixed] unknown key 'foo'"),
    "unknown grid key": ('scenario = "straight"\n[grid]\nKcc = [1e5]\n', "[grid] unknown key 'Kcc'"),
    "gain out of range": ('scenario = "straight"\n[grid]\nKc = [4e5, -1.0]\n', "Kc = -1.0"),
    "plant parameter out of range": ('scenario = "loop"\n[grid]\nEI = [6.0, -1.0]\n', "EI[1] = -1.0"),
    "fixed value out of range": ('scenario = "loop"\n[fixed]\nCc = -5.0\n[grid]\nKc = [1e5]\n', "Cc = -5.0"),
    "empty list": ('scenario = "straight"\n[grid]\nKc = []\n', "[grid] Kc = []"),
    "empty grid": ('scenario = "straight"\n[grid]\n', "[grid] is empty"),
    "nothing varies": ('scenario = "straight"\n[fixed]\nKc = 1e5\n', "nothing varies"),
    "unknown scheme": ('scenario = "straight"\n[grid]\ncoupling = ["gauss-seidel", "magic"]\n', "coupling = 'magic'"),
    "step not dividing the run": ('scenario = "straight"\n[grid]\nstep = [1e-2, 0.3]\n',
                                  "is not a whole number of communication steps"),
    "a string for a number": ('scenario = "straight"\n[grid]\nKc = ["big"]\n', "Kc = 'big': must be a number"),
    "no scenario": ('[grid]\nKc = [1e5]\n', "scenario = (missing)"),
    "sampled range reversed": ('scenario = "straight"\n[sample]\nn = 4\nKc = [1e6, 1e5]\n', "[sample] Kc = [1e+06, 100000]"),
    "sample without n": ('scenario = "straight"\n[sample]\nKc = [1e5, 1e6]\n', "[sample] n = (missing)"),
    "sampled range out of range": ('scenario = "straight"\n[sample]\nn = 3\nm_payload = [-1.0, 1.0]\n', "m_payload = -1.0"),
    "not TOML": ('scenario = "straight\n', "not valid TOML"),
}


def test_bad_specs_get_one_line_naming_key_and_value_before_anything_runs(tmp_path, capsys):
    failures = []
    for case, (text, expected) in BAD.items():
        spec = tmp_path / "bad.toml"
        spec.write_text(text)
        out = tmp_path / "never"
        code = main(["sweep", str(spec), "--out", str(out), "--quiet"])
        err = capsys.readouterr().err
        lines = [ln for ln in err.splitlines() if ln.strip()]
        if not (code == 2 and len(lines) == 1 and lines[0].startswith("flexarm: error: bad.toml: ")
                and expected in lines[0] and not out.exists()):
            failures.append(f"{case}: exit {code}, out created {out.exists()}: {err!r}")
    assert not failures, "\n".join(failures)
    # and as a command: exit code 2, one line, no traceback
    spec = tmp_path / "bad.toml"
    spec.write_text(BAD["gain out of range"][0])
    r = sweep([str(spec), "--out", str(tmp_path / "never")])
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [r.stderr.strip()] and "Kc = -1.0" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "never").exists()


def test_grid_and_sample_expand_as_documented():
    spec = parse_spec('scenario = "loop"\n[fixed]\nstep = 1e-2\ncoupling = "interface-jacobi"\n'
                      '[grid]\nKc = [1e5, 4e5]\nCc = [0.0, 10.0, 1e3]\n'
                      '[sample]\nn = 5\nseed = 3\nm_payload = [0.05, 0.5]\nEI = {min = 4.0, max = 9.0, log = true}\n')
    assert spec.varied == ["Kc", "Cc", "m_payload", "EI"]
    assert len(spec.runs) == 2 * 3 * 5
    assert {(r["Kc"], r["Cc"]) for r in spec.runs} == {(k, c) for k in (1e5, 4e5) for c in (0.0, 10.0, 1e3)}
    m = sorted({r["m_payload"] for r in spec.runs})
    assert len(m) == 5 and all(0.05 <= v <= 0.5 for v in m)
    # a Latin hypercube: one point in each fifth of each range (log for EI)
    assert sorted(int((v - 0.05) / 0.09) for v in m) == [0, 1, 2, 3, 4]
    e = sorted({r["EI"] for r in spec.runs})
    assert sorted(int(math.log(v / 4.0) / (math.log(9.0 / 4.0) / 5)) for v in e) == [0, 1, 2, 3, 4]
    again = parse_spec(spec.source)  # seeded: the same points, so the same keys (resume)
    assert [spec.key(r) for r in spec.runs] == [again.key(r) for r in again.runs]
    other = parse_spec(spec.source.replace("seed = 3", "seed = 4"))
    assert {r["m_payload"] for r in other.runs} != set(m)
    assert run_key("loop", {"Kc": 4e5}) == run_key("loop", {"Kc": 400000}) != run_key("loop", {"Kc": 4.1e5})


# ------------------------------------------------------------------ a sweep against single runs
GRID = """scenario = "straight"
[fixed]
step = 1e-2
[grid]
coupling = ["interface-gauss-seidel", "jacobi"]
Kc = [2e5, 4e5]
"""


def _metrics_of(csv_path):
    """The sweep's metrics recomputed from a results.csv of `flexarm simulate`, with the checks."""
    r = read_results(csv_path)
    tip = max(float(np.max(np.hypot(r[f"plant.x_tip[{i}]"] - r[f"controller.x_des[{i}]"],
                                    r[f"plant.y_tip[{i}]"] - r[f"controller.y_des[{i}]"]))) for i in (1, 2))
    # the torque that acted on the arm: the interface springs' in an interface system
    src = "plant.tau_if" if "interface" in str(csv_path) else "controller.tau"
    torque = max(float(np.max(np.abs(r[f"{src}[{i}]"]))) for i in (1, 2))
    return {"max_abs_phi_11_deg": math.degrees(float(np.max(np.abs(r["plant.phi[1,1]"])))), "max_tip_error_m": tip,
            "peak_joint_torque_Nm": torque,
            "coupling_energy_J": float(ck.coupling_energy(r)[-1]),
            "passivity_min_J": float(np.min(ck.passivity_observer(r))), "end_time_s": float(r["time"][-1])}


def _as_from_a_terminal():
    """In the child before it starts: Ctrl-C handled as a command started at a terminal has it (the
    default action, not blocked), whatever this test process inherited: a shell without job control
    starts a background job with SIGINT ignored, and every child inherits that (the sweep then
    rightly ignores Ctrl-C)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def test_a_grid_sweep_equals_single_runs_records_unstable_runs_and_resumes(tmp_path, capsys):
    spec_path = tmp_path / "grid.toml"
    spec_path.write_text(GRID)
    out = tmp_path / "sweep"
    # Ctrl-C while one run hangs (the test hook): the three runs that finished are kept
    env = {**ENV, "FLEXARM_SWEEP_FAULT": json.dumps({"hang": {"coupling": "jacobi", "Kc": 4e5}})}
    proc = subprocess.Popen(FLEXARM + ["sweep", str(spec_path), "--out", str(out), "--workers", "2", "--keep-runs"],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=_as_from_a_terminal)
    deadline = time.time() + 120
    while time.time() < deadline and not ((out / "runs.csv").exists() and len(rows_of(out / "runs.csv")) >= 3):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGINT)  # as Ctrl-C at a terminal: the whole process group
    try:
        stdout, stderr = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:  # say where it waits: every thread's stack (kill -USR1), then stop it
        proc.send_signal(signal.SIGUSR1)
        time.sleep(3)
        os.killpg(proc.pid, signal.SIGKILL)
        stdout, stderr = proc.communicate()
        pytest.fail(f"the sweep did not stop within 120 s of Ctrl-C; its threads:\n{stderr[-20000:]}")
    assert proc.returncode == 130 and "flexarm: interrupted; the runs that finished are in" in stderr, stderr
    assert "Traceback" not in stderr and len(rows_of(out / "runs.csv")) == 3
    # the same command again runs the one left
    r = sweep([str(spec_path), "--out", str(out), "--workers", "2", "--keep-runs"])
    assert r.returncode == 0, r.stderr
    assert "ran 1 of 4 runs (3 recorded before); 2 ok, 2 unstable" in r.stdout, r.stdout
    rows = rows_of(out / "runs.csv")
    assert [c for c in rows[0]][:4] == ["run", "coupling", "Kc", "status"] and all(m in rows[0] for m in METRICS)
    spec = load_spec(spec_path)
    assert {row["run"] for row in rows} == {spec.key(run) for run in spec.runs} and len(rows) == 4

    for row in rows:
        single = tmp_path / f"single_{row['coupling']}_{row['Kc']}"
        code = main(["simulate", "straight", "--coupling", row["coupling"], "--Kc", row["Kc"], "--step", "1e-2",
                     "--out", str(single), "--quiet"])
        capsys.readouterr()
        summary = json.loads((single / "summary.json").read_text())
        expected = _metrics_of(single / "results.csv")
        if row["coupling"] == "jacobi":  # plain Jacobi at 1e-2 s: the monitor stops it within 0.1 s
            assert code == 3 and summary["failed"] and row["status"] == "unstable", row
            assert "co-simulation unstable at t = " in row["message"] and row["passive"] == "false"
            assert float(row["end_time_s"]) == pytest.approx(summary["failed_at_s"]) and summary["failed_at_s"] < 0.1
        else:
            assert code == 0 and row["status"] == "ok" and row["message"] == "" and row["passive"] == "true", row
            assert float(row["end_time_s"]) == 2.0
            assert float(row["max_abs_phi_11_deg"]) == pytest.approx(summary["max_abs_phi_deg"]["phi[1,1]"], abs=1e-9)
            assert float(row["coupling_energy_J"]) == pytest.approx(summary["coupling_energy_J"], abs=1e-9)
        for name, value in expected.items():
            assert float(row[name]) == pytest.approx(value, rel=1e-9, abs=1e-12), (row["coupling"], row["Kc"], name)
        assert float(row["run_time_s"]) > 0
        # --keep-runs: the run's results, as `flexarm simulate` wrote them
        kept = out / "runs" / row["run"] / "results.csv"
        assert kept.read_text() == (single / "results.csv").read_text()

    # a sweep killed while it wrote a row: three rows recorded, the fourth cut short
    lines = (out / "runs.csv").read_text().splitlines(keepends=True)
    (out / "runs.csv").write_text("".join(lines[:4]) + lines[4][:25])
    r = sweep([str(spec_path), "--out", str(out), "--workers", "2", "--quiet"])
    assert r.returncode == 0 and "ran 1 of 4 runs (3 recorded before)" in r.stdout, r.stdout + r.stderr
    again = rows_of(out / "runs.csv")
    assert len(again) == 4 and {a["run"] for a in again} == {row["run"] for row in rows}
    by_key = {row["run"]: row for row in rows}
    for a in again:  # the run redone gives the same numbers
        for m in ("max_abs_phi_11_deg", "coupling_energy_J", "passivity_min_J", "status"):
            assert a[m] == by_key[a["run"]][m]
    # everything recorded: nothing runs, no cluster starts
    before = (out / "runs.csv").read_bytes()
    t0 = time.perf_counter()
    r = sweep([str(spec_path), "--out", str(out), "--workers", "2", "--quiet"])
    assert r.returncode == 0 and "ran 0 of 4 runs (4 recorded before)" in r.stdout, r.stdout + r.stderr
    assert (out / "runs.csv").read_bytes() == before
    assert time.perf_counter() - t0 < 15
    # another spec into the same folder is refused, not mixed in
    other = tmp_path / "other.toml"
    other.write_text(GRID.replace("step = 1e-2", "step = 1e-2\nCc = 10.0"))
    r = sweep([str(other), "--out", str(out), "--quiet"])
    assert r.returncode == 2 and "holds runs of another sweep" in r.stderr


def test_a_run_that_crashes_or_hangs_is_recorded_and_the_sweep_completes(tmp_path):
    """The run with Kc = 3e5 calls os.abort() in its process (a real SIGABRT), the one with 5e5
    hangs past the spec's timeout; the other runs, before and after them, finish on the same
    two workers."""
    spec = tmp_path / "crash.toml"
    spec.write_text('scenario = "straight"\ntimeout = 5\n[fixed]\nstep = 1e-2\ncoupling = "interface-jacobi"\n'
                    "[grid]\nKc = [1e5, 3e5, 5e5, 2e5, 4e5, 6e5]\n")
    out = tmp_path / "sweep"
    env = {**ENV, "FLEXARM_SWEEP_FAULT": json.dumps({"abort": {"Kc": 3e5}, "hang": {"Kc": 5e5}})}
    r = sweep([str(spec), "--out", str(out), "--workers", "2"], env=env)
    assert r.returncode == 0, r.stderr
    assert "4 ok, 0 unstable, 1 failed, 1 timeout" in r.stdout, r.stdout
    rows = {float(row["Kc"]): row for row in rows_of(out / "runs.csv")}
    assert rows[3e5]["status"] == "failed" and "SIGABRT" in rows[3e5]["message"], rows[3e5]
    assert rows[5e5]["status"] == "timeout" and "no result after 5 s" in rows[5e5]["message"], rows[5e5]
    assert float(rows[5e5]["run_time_s"]) == pytest.approx(5.0, abs=1.0)
    assert rows[3e5]["max_abs_phi_11_deg"] == "" and rows[5e5]["passive"] == ""  # nothing made up
    for kc in (1e5, 2e5, 4e5, 6e5):
        assert rows[kc]["status"] == "ok" and rows[kc]["passive"] == "true", rows[kc]
    # the workers survived: at most the two started ran everything (a worker that died would be replaced)
    assert len({row["worker"] for row in rows.values()}) <= 2


# ------------------------------------------------------------------ the sweep guide
def _readme_section():
    """The sweep guide, docs/sweep.md (the README's sweep command is one of its commands)."""
    return (ROOT / "docs" / "sweep.md").read_text()


def _commands(section):
    blocks = re.findall(r"```sh\n(.*?)```", section, re.S)
    cmds = []
    for block in blocks:
        for line in block.splitlines():
            line = line.split("  #")[0].strip()
            if line:
                cmds.append(shlex.split(line))
    return cmds


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_readme_sweep_commands_run_and_the_stability_map_is_as_described(tmp_path):
    """Every command of the sweep guide, the cluster ones on this machine: the
    scheduler on 127.0.0.1 at a free port, its ``scheduler-host`` replaced by it."""
    cmds = _commands(_readme_section())
    assert [c[:2] for c in cmds] == [["flexarm", "sweep"], ["flexarm", "sweep"], ["dask", "scheduler"],
                                     ["dask", "worker"], ["flexarm", "sweep"]], cmds
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = []

    def fix(cmd):
        cmd = [a.replace("tcp://scheduler-host:8786", address) for a in cmd]
        if "--out" in cmd:
            i = cmd.index("--out") + 1
            cmd[i] = str(tmp_path / cmd[i])
        return cmd

    try:
        for cmd in cmds:
            cmd = fix(cmd)
            if cmd[0] == "dask":
                if cmd[1] == "scheduler":
                    cmd += ["--host", "127.0.0.1", "--port", str(port), "--no-dashboard"]
                else:
                    cmd += ["--no-dashboard"]
                procs.append(subprocess.Popen([sys.executable, "-m", "dask", *cmd[1:]],
                                              cwd=ROOT, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
                continue
            if "--scheduler" in cmd:
                from dask.distributed import Client
                with Client(address, timeout="60s") as c:  # the workers have joined
                    c.wait_for_workers(2, timeout=60)
            r = sweep(cmd[2:] + ["--quiet"], timeout=400)
            assert r.returncode == 0, (cmd, r.stderr)
            assert "0 failed, 0 timeout" in r.stdout, r.stdout
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()

    # the map as the guide tells it
    stab = rows_of(tmp_path / "stability" / "runs.csv")
    assert len(stab) == 60 and (tmp_path / "stability" / "stability_map.png").stat().st_size > 10000
    passive = {(r["coupling"], float(r["step"]), float(r["Kc"])) for r in stab
               if r["status"] == "ok" and r["passive"] == "true"}
    for scheme in ("interface-gauss-seidel", "interface-jacobi"):
        assert sum(1 for p in passive if p[0] == scheme) == 15
    assert {(h, kc) for s, h, kc in passive if s == "gauss-seidel"} == {(5e-5, 1e5), (5e-5, 4e5), (1e-4, 1e5)}
    assert {(h, kc) for s, h, kc in passive if s == "jacobi"} == {(5e-5, 1e5)}
    assert all(r["status"] == "unstable" for r in stab if r["coupling"] in ("gauss-seidel", "jacobi")
               and (r["coupling"], float(r["step"]), float(r["Kc"])) not in passive)
    # the same sweep locally and on the cluster: the same numbers
    local, remote = (sorted(rows_of(tmp_path / d / "runs.csv"), key=lambda r: r["run"]) for d in ("payload", "payload_cluster"))
    assert [r["run"] for r in local] == [r["run"] for r in remote] and len(local) == 16
    for a, b in zip(local, remote):
        assert a["max_tip_error_m"] == b["max_tip_error_m"] and a["passivity_min_J"] == b["passivity_min_J"]
    assert (tmp_path / "payload" / "heat_map_max_tip_error_m.png").exists()
