"""The command line and sweeps under faults: SIGTERM handled like Ctrl-C (results kept,
summary.json marked, temporary files removed, exit 143); one sweep at a time per output folder,
and runs.csv never holding a key twice; a full disk (a real small tmpfs) reported as a failed
write naming the file (exit 4), files written whole, a run recorded only once its files are, and
resume rerunning what is incomplete; a sweep too large for the limit refused at once with its
count and an estimated time."""
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from harness.cli import main
from harness.sweep import SpecError, _check_out, parse_spec, read_runs

ROOT = Path(__file__).resolve().parent.parent
FLEXARM = [sys.executable, "-m", "harness.cli"]


def _env(tmp):
    tmpdir = tmp / "tmpdir"
    tmpdir.mkdir(exist_ok=True)
    return tmpdir, {**os.environ, "TMPDIR": str(tmpdir),
                    "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}


def _wait_for(predicate, timeout=300, what="the condition"):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if predicate():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def _leftovers(tmpdir):
    """What a run left in its TMPDIR (Dask's own scratch space aside)."""
    return sorted(p.name for p in tmpdir.iterdir() if not p.name.startswith("dask-scratch-space"))


# ------------------------------------------------------------------ 10: SIGTERM
def _terminate_when(proc, predicate, what):
    try:
        _wait_for(lambda: predicate() or proc.poll() is not None, what=what)
        assert proc.poll() is None, f"the run ended before {what}: {proc.communicate()[1][-2000:]}"
        proc.send_signal(signal.SIGTERM)
        return proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()


def _rows(csv_path):
    return csv_path.exists() and csv_path.stat().st_size > 20000


def _terminated_with_results_kept(proc, out):
    """SIGTERM once ``out/results.csv`` grows; the run must end with 143, one line, and a
    summary.json marked interrupted by SIGTERM, which is returned."""
    _, stderr = _terminate_when(proc, lambda: _rows(out / "results.csv"), "results.csv to grow")
    assert proc.returncode == 143, stderr
    assert "terminated (SIGTERM) at t = " in stderr and "Traceback" not in stderr, stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed"] and summary["interrupted"] and summary["signal"] == "SIGTERM", summary
    return summary


def test_sigterm_stops_simulate_like_ctrl_c(tmp_path):
    tmpdir, env = _env(tmp_path)
    out = tmp_path / "loop"
    proc = subprocess.Popen(FLEXARM + ["simulate", "loop", "--out", str(out), "--quiet"], env=env, cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    summary = _terminated_with_results_kept(proc, out)
    rows = (out / "results.csv").read_text().splitlines()
    assert float(rows[-1].split(",")[0]) == pytest.approx(summary["failed_at_s"], abs=1e-3)
    assert _leftovers(tmpdir) == []


def test_sigusr1_prints_where_every_thread_is_and_the_run_goes_on(tmp_path):
    """``kill -USR1`` on a running command: every thread's stack on stderr (where a run that does
    not end is waiting), and the run is not disturbed: SIGTERM then stops it as usual."""
    tmpdir, env = _env(tmp_path)
    out = tmp_path / "loop"
    proc = subprocess.Popen(FLEXARM + ["simulate", "loop", "--out", str(out), "--quiet"], env=env, cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for(lambda: (out / "results.csv").exists() or proc.poll() is not None, what="results.csv")
        proc.send_signal(signal.SIGUSR1)
        time.sleep(1.0)
    finally:
        if proc.poll() is not None:
            pytest.fail(f"the run ended on SIGUSR1: {proc.communicate()[1][-2000:]}")
    _, stderr = _terminate_when(proc, lambda: _rows(out / "results.csv"), "results.csv to grow")
    assert ("Current thread" in stderr or "Thread 0x" in stderr) and 'File "' in stderr, stderr[-3000:]
    assert "harness/engine/master.py" in stderr, stderr[-3000:]  # the main thread, in the master's loop
    assert proc.returncode == 143 and "terminated (SIGTERM) at t = " in stderr, stderr[-3000:]


def test_sigterm_stops_cosim_like_ctrl_c(system_2x4, tmp_path):
    tmpdir, env = _env(tmp_path)
    out = tmp_path / "cosim"
    proc = subprocess.Popen(FLEXARM + ["cosim", str(system_2x4["ssp"]), "--stop-time", "2", "--step", "5e-5",
                                       "--out", str(out), "--quiet"], env=env, cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _terminated_with_results_kept(proc, out)
    assert _leftovers(tmpdir) == []


SLOW_SWEEP = ('scenario = "straight"\n[fixed]\ncoupling = "interface-gauss-seidel"\n'
              '[grid]\nstep = [1e-2, 5e-5]\n')


def test_a_second_sweep_on_the_same_out_is_refused_and_sigterm_stops_the_first(tmp_path):
    """Sweep A runs (one fast run, then a slow one); sweep B on the same --out is refused with one
    line naming A; SIGTERM to A: exit 143, the finished row kept, nothing left in TMPDIR."""
    tmpdir, env = _env(tmp_path)
    spec = tmp_path / "slow.toml"
    spec.write_text(SLOW_SWEEP)
    out = tmp_path / "sweep"
    a = subprocess.Popen(FLEXARM + ["sweep", str(spec), "--out", str(out), "--workers", "1", "--quiet"], env=env,
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        runs = out / "runs.csv"
        _wait_for(lambda: (runs.exists() and len(read_runs(runs)[1]) >= 1) or a.poll() is not None,
                  what="the first run's row")
        assert a.poll() is None, a.communicate()[1][-2000:]
        b = subprocess.run(FLEXARM + ["sweep", str(spec), "--out", str(out), "--workers", "1", "--quiet"], env=env,
                           cwd=ROOT, capture_output=True, text=True, timeout=300)
        lines = b.stderr.strip().splitlines()
        assert b.returncode == 2 and len(lines) == 1, b.stderr
        assert f"in use by another flexarm sweep (pid {a.pid} on " in lines[0], b.stderr
        a.send_signal(signal.SIGTERM)
        _, stderr = a.communicate(timeout=180)
    finally:
        if a.poll() is None:
            a.kill()
    assert a.returncode == 143, stderr
    assert "terminated" in stderr and "Traceback" not in stderr, stderr
    header, rows = read_runs(out / "runs.csv")
    assert len(rows) == 1 and rows[0]["status"] == "ok" and len({r["run"] for r in rows}) == len(rows)
    assert _leftovers(tmpdir) == []


def test_resume_keeps_one_row_per_key_and_drops_a_row_cut_short(tmp_path):
    spec = parse_spec('scenario = "straight"\n[fixed]\ncoupling = "interface-gauss-seidel"\nstep = 1e-2\n'
                      '[grid]\nKc = [1e5, 2e5]\n')
    out = tmp_path / "out"
    out.mkdir()
    _check_out(spec, out)  # sweep.json and spec.toml, as a first sweep writes them
    keys = [spec.key(r) for r in spec.runs]
    from harness.sweep import columns
    with open(out / "runs.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(columns(spec))
        for key, status in ((keys[0], "failed"), (keys[0], "ok"), (keys[1], "ok")):
            w.writerow([key, 1e5, status] + [""] * (len(columns(spec)) - 3))
    text = (out / "runs.csv").read_text()
    (out / "runs.csv").write_text(text[:-5])  # the last row cut short, as a full disk leaves it
    rows, done = _check_out(spec, out)
    assert done == {keys[0]} and [r["status"] for r in rows] == ["ok"]
    header, again = read_runs(out / "runs.csv")
    assert [r["run"] for r in again] == [keys[0]] and (out / "runs.csv").read_text().endswith("\n")


def test_resume_with_keep_runs_reruns_a_run_whose_files_are_not_whole(tmp_path):
    spec = parse_spec('scenario = "straight"\n[fixed]\ncoupling = "interface-gauss-seidel"\nstep = 1e-2\n'
                      '[grid]\nKc = [1e5, 2e5]\n')
    out = tmp_path / "out"
    out.mkdir()
    _check_out(spec, out)
    keys = [spec.key(r) for r in spec.runs]
    from harness.sweep import columns
    with open(out / "runs.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(columns(spec))
        for key in keys:
            w.writerow([key, 1e5, "ok"] + [""] * (len(columns(spec)) - 3))
    for key, summary in zip(keys, ("", '{"failed": false}')):  # the first: a 0-byte summary.json
        d = out / "runs" / key
        d.mkdir(parents=True)
        (d / "summary.json").write_text(summary)
        (d / "results.csv").write_text("time\n0.0\n")
    rows, done = _check_out(spec, out, keep_runs=True)
    assert done == {keys[1]}
    assert _check_out(spec, out, keep_runs=False)[1] == {keys[1]}  # the row is gone from runs.csv too


# ------------------------------------------------------------------ 12: a full disk
@pytest.fixture
def small_disk(tmp_path):
    """A tmpfs of 256 KiB at ``tmp_path/disk`` (root only); resized with ``resize(bytes)``."""
    disk = tmp_path / "disk"
    disk.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(disk)], capture_output=True,
                       text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here (needs root and mount): {r.stderr.strip()}")

    def resize(size):
        subprocess.run(["mount", "-o", f"remount,size={size}", str(disk)], check=True)

    try:
        yield disk, resize
    finally:
        subprocess.run(["umount", "-l", str(disk)], capture_output=True)


def test_a_full_disk_during_cosim_is_a_failed_write_naming_the_file(system_2x4, small_disk, capsys):
    disk, _ = small_disk
    out = disk / "run"
    code = main(["cosim", str(system_2x4["ssp"]), "--stop-time", "0.1", "--step", "1e-4", "--out", str(out),
                 "--quiet"])
    err = capsys.readouterr().err
    assert code == 4, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0] == (f"flexarm: error: cannot write {out / 'results.csv'}: the disk is full "
                        "(No space left on device)"), err
    assert not [p.name for p in out.iterdir() if p.name.endswith(".part")]  # no temporary file left


def test_a_full_disk_during_a_sweep_keeps_runs_whole_and_resume_completes(small_disk, tmp_path):
    disk, resize = small_disk
    spec = tmp_path / "four.toml"
    spec.write_text('scenario = "straight"\n[fixed]\ncoupling = "interface-gauss-seidel"\nstep = 1e-2\n'
                    '[grid]\nKc = [1e5, 2e5, 3e5, 4e5]\n')
    out = disk / "sweep"
    _, env = _env(tmp_path)
    resize("700k")  # about one run's results.csv (~0.6 MB) and not two
    args = FLEXARM + ["sweep", str(spec), "--out", str(out), "--workers", "1", "--keep-runs", "--quiet"]
    r = subprocess.run(args, env=env, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 4, r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith(f"flexarm: error: cannot write {out}") and "the disk is full" in last, r.stderr
    assert "Traceback" not in r.stderr
    header, rows = read_runs(out / "runs.csv")
    assert len(rows) < 4
    for row in rows:  # a row only for a run whose files are whole
        for name in ("results.csv", "summary.json"):
            assert (out / "runs" / row["run"] / name).stat().st_size > 0
    assert not list(out.rglob("*.part"))
    resize("16m")
    r = subprocess.run(args, env=env, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    header, rows = read_runs(out / "runs.csv")
    assert len(rows) == 4 and len({row["run"] for row in rows}) == 4 and {row["status"] for row in rows} == {"ok"}
    for row in rows:
        json.loads((out / "runs" / row["run"] / "summary.json").read_text())


# ------------------------------------------------------------------ 13: a sweep too large
def test_a_sweep_of_a_million_runs_is_refused_at_once_with_count_and_time():
    values = ", ".join(str(1e5 + k) for k in range(1000))
    text = f'scenario = "straight"\n[grid]\nKc = [{values}]\nCc = [{", ".join(str(float(k)) for k in range(1000))}]\n'
    t0 = time.perf_counter()
    with pytest.raises(SpecError) as err:
        parse_spec(text, label="million.toml", workers=2)
    assert time.perf_counter() - t0 < 10  # seconds (it validated for more than 180 s before)
    message = str(err.value)
    assert message.startswith("million.toml: 1000000 runs, more than the limit of 10000 (about ") and \
        "days on 2 workers" in message and "--max-runs" in message, message


def test_the_run_limit_counts_grid_and_sample_and_can_be_raised():
    text = ('scenario = "straight"\n[fixed]\ncoupling = "interface-gauss-seidel"\nstep = 1e-2\n'
            '[grid]\nKc = [1e5, 2e5, 3e5]\n[sample]\nn = 4\nEI = [5.0, 8.0]\n')
    with pytest.raises(SpecError, match="12 runs, more than the limit of 11"):
        parse_spec(text, max_runs=11)
    assert len(parse_spec(text, max_runs=12).runs) == 12
