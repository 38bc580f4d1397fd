"""flexarm compare end to end on a small case, its metrics against closed forms, and the controller
options of build, simulate and sweep."""
import csv
import json
import math

import numpy as np
import pytest

from fmu_src.parameters import ParameterError
from harness import compare
from harness.cli import main


def _synthetic(t, x, y, tau, dtheta, x_des, y_des):
    return {"time": t, "plant.x_tip[2]": x, "plant.y_tip[2]": y, "controller.x_des[2]": x_des,
            "controller.y_des[2]": y_des, "controller.tau[1]": tau[0], "controller.tau[2]": tau[1],
            "plant.dtheta[1]": dtheta[0], "plant.dtheta[2]": dtheta[1]}


def test_metrics_match_closed_forms():
    """A tip on a decaying oscillation about the final point: ``d = A exp(-a t) |cos w t|``; constant
    torques and speeds."""
    t = np.linspace(0.0, 3.0, 300001)
    A, a, w = 0.01, 2.0, 40.0
    x = 1.0 + A * np.exp(-a * t) * np.cos(w * t)
    y = np.zeros_like(t)
    tau = (np.full_like(t, 2.0), np.full_like(t, -3.0))
    dth = (np.full_like(t, 0.5), np.full_like(t, 0.5))
    m = compare.metrics(_synthetic(t, x, y, tau, dth, np.ones_like(t), np.zeros_like(t)), T_task=1.0)
    # rms: int A^2 e^{-2at} cos^2 = A^2/2 int e^{-2at} (1 + cos 2wt)
    T = 3.0
    I = 0.5 * A ** 2 * ((1 - math.exp(-2 * a * T)) / (2 * a)
                        + (2 * a * (1 - math.exp(-2 * a * T))) / (4 * a ** 2 + 4 * w ** 2))
    assert m["rms_tip_error_m"] == pytest.approx(math.sqrt(I / T), rel=1e-4)
    assert m["max_tip_error_m"] == pytest.approx(A, rel=1e-9)
    # the first peak after T_task: tan(w t) = -a/w, at t = (k pi - atan(a/w))/w
    k = math.ceil((1.0 * w + math.atan(a / w)) / math.pi)
    tp = (k * math.pi - math.atan(a / w)) / w
    assert m["residual_vibration_m"] == pytest.approx(A * math.exp(-a * tp) * math.cos(math.atan(a / w)), rel=1e-6)
    # the envelope crosses 1 mm at ln(10)/a; the last peak above it is at most a half period earlier
    t_band = math.log(A / 1e-3) / a
    assert t_band - math.pi / w - 1e-3 <= m["settling_time_s"] <= t_band + 1e-3
    assert m["peak_torque_Nm"] == 3.0
    assert m["control_effort_N2m2s"] == pytest.approx(13.0 * T, rel=1e-12)
    assert m["actuator_work_J"] == pytest.approx(1.0 * T, rel=1e-12)  # only tau[1] dtheta[1] > 0


def test_tuning_draws_are_seeded_and_the_budget_is_the_same_for_every_law():
    for name in ("energy", "pd", "computed-torque", "composite", "pd-zvd"):
        a, b = compare.candidates(name, 5, seed=3), compare.candidates(name, 5, seed=3)
        assert a == b and len(a) == 5
        assert a[0] == compare.default_gains(name)
        for g in a[1:]:
            for k, (lo, hi) in compare.gain_ranges(name).items():
                v = g[k][0] if isinstance(g[k], list) else g[k]
                assert lo <= v <= hi
    assert compare.candidates("pd", 5, seed=3) != compare.candidates("pd", 5, seed=4)


@pytest.mark.parametrize("name", ["energy", "pd", "composite"])
def test_the_second_round_draws_about_the_first_rounds_winner(name):
    """Each gain within a quarter of its log range of the winner's (the box shifted inside the range
    at its edges), seeded; over the whole range when the first round had no stable candidate."""
    ranges = compare.gain_ranges(name)
    for where in (0.5, 0.0, 1.0):  # the middle of each range, its low and its high end
        centre = {k: math.exp(math.log(lo) + where * (math.log(hi) - math.log(lo))) for k, (lo, hi) in ranges.items()}
        default = compare.default_gains(name)
        centre = {k: [v, v * default[k][1] / default[k][0]] if isinstance(default[k], list) else v
                  for k, v in centre.items()}
        draws = compare.refined_candidates(name, centre, 6, seed=1)
        assert draws == compare.refined_candidates(name, centre, 6, seed=1) and len(draws) == 6
        for g in draws:
            for k, (lo, hi) in ranges.items():
                v = g[k][0] if isinstance(g[k], list) else g[k]
                c = centre[k][0] if isinstance(centre[k], list) else centre[k]
                width = math.log(hi) - math.log(lo)
                assert lo * (1 - 1e-12) <= v <= hi * (1 + 1e-12)
                assert abs(math.log(v / c)) <= 0.5 * width + 1e-9  # shifted at an edge: at most half the range
                if where == 0.5:
                    assert abs(math.log(v / c)) <= 0.25 * width + 1e-9
                if isinstance(g[k], list):
                    assert g[k][1] / g[k][0] == pytest.approx(default[k][1] / default[k][0])
    spread = compare.refined_candidates(name, None, 8, seed=1)
    k0, (lo, hi) = next(iter(ranges.items()))
    values = [g[k0][0] if isinstance(g[k0], list) else g[k0] for g in spread]
    assert min(values) < math.exp(math.log(lo) + 0.25 * (math.log(hi) - math.log(lo))) < max(values)


@pytest.mark.parametrize("item", ["EI=1:2", "L=0.5:1:3", "EI=2:1:3", "EI=a:1:3", "nope=1:2:3"])
def test_bad_mismatch_is_refused(item):
    with pytest.raises(ParameterError):
        compare.parse_mismatch([item])


def test_cases_are_nominal_then_the_grid():
    cases = compare.mismatch_cases(compare.parse_mismatch(["m_payload=0.5:2:2", "EI=0.7:1.3:3"]))
    names = [c for c, _ in cases]
    assert names[0] == "nominal" and len(names) == 1 + 6 - 0 and "m_payload=x0.5,EI=x0.7" in names


def test_one_at_a_time_cases_come_after_the_grid_without_the_nominal_twice():
    cases = compare.mismatch_cases(compare.parse_mismatch(["m_payload=0.5:2:2", "EI=0.7:1.3:3"]),
                                   compare.parse_mismatch(["k_f=0:1:2"]))
    names = [c for c, _ in cases]
    # 1 nominal + 6 grid points + friction off (friction on is the nominal plant, not run twice)
    assert names == ["nominal"] + [f"m_payload=x{p:g},EI=x{e:g}" for p in (0.5, 2) for e in (0.7, 1, 1.3)] + ["k_f=x0"]
    assert dict(cases)["k_f=x0"] == {"k_f": 0.0}
    assert dict(cases)["m_payload=x2,EI=x1"] == {"m_payload": 2.0, "EI": 1.0}


def test_sizes_name_their_discretization():
    assert compare.parse_sizes(["4", "16:second-order"]) == [(4, "paper"), (16, "second-order")]
    assert compare.parse_sizes([2], "second-order") == [(2, "second-order")]
    for bad in (["4", "4:second-order"], ["16:cubic"], ["x"]):
        with pytest.raises(ParameterError, match="--segments"):
            compare.parse_sizes(bad)


def test_interface_coupling_is_refused_for_a_law_without_virtual_springs(tmp_path, capsys):
    code = main(["simulate", "straight", "--controller", "pd", "--coupling", "interface-gauss-seidel",
                 "--out", str(tmp_path), "--quiet"])
    assert code == 2
    assert "coupling" in capsys.readouterr().err


def test_compare_end_to_end_small(tmp_path):
    """Two controllers, two mismatch points, a budget of two runs each, 2x2 bars, a 0.3 s move: about
    10 runs of 1.3 s simulated at 1e-3 s on two local workers (about a minute on a loaded 2-core
    machine: the cluster's start and each worker's FMU builds are most of it), then one rerun from its
    gains.json."""
    out = tmp_path / "cmp"
    code = main(["compare", "rest", "--out", str(out), "--controllers", "energy,computed-torque",
                 "--mismatch", "m_payload=0.5:2:2", "--segments", "2", "--budget", "2", "--step", "1e-3",
                 "--T-task", "0.3"])
    assert code == 0
    rows = list(csv.DictReader(open(out / "comparison.csv")))
    assert list(rows[0]) == list(compare.COLUMNS)
    assert [(r["controller"], r["case"]) for r in rows] == [
        (c, k) for c in ("energy", "computed-torque") for k in ("nominal", "m_payload=x0.5", "m_payload=x2")]
    for r in rows:
        assert r["status"] in ("ok", "unstable", "failed")
        if r["status"] == "ok":
            assert float(r["rms_tip_error_m"]) > 0 and float(r["peak_torque_Nm"]) > 0
    assert rows[0]["passive"] in ("true", "false") and rows[3]["passive"] == ""
    gains = json.loads((out / "gains.json").read_text())
    assert set(gains["gains"]) == {"energy/2", "computed-torque/2"} and gains["budget"] == 2
    tuning = list(csv.DictReader(open(out / "tuning.csv")))
    assert len(tuning) == 4 and [r["round"] for r in tuning] == ["1", "2", "1", "2"]
    md = (out / "comparison.md").read_text()
    assert "Nominal plant, 2x2" in md and "Mismatched plants" in md
    assert (out / "nominal_2x2.png").is_file() and (out / "robustness_rms_tip_error_m_2x2.png").is_file()
    # the nominal runs are kept, and the figures are drawn again from the folder alone
    assert sorted(p.name for p in (out / "nominal_runs").iterdir()) == ["computed-torque_2x2.csv", "energy_2x2.csv"]
    from harness.compare_figures import figures_from_folder
    for p in (out / "nominal_2x2.png", out / "robustness_rms_tip_error_m_2x2.png"):
        p.unlink()
    drawn = figures_from_folder(out)
    assert {p.name for p in drawn} >= {"nominal_2x2.png", "robustness_rms_tip_error_m_2x2.png"}
    assert all(p.stat().st_size > 10000 for p in drawn)
    # rerun without tuning, from gains.json: the same co-simulation, the same numbers
    again = tmp_path / "again"
    assert main(["compare", "rest", "--out", str(again), "--controllers", "energy", "--segments", "2",
                 "--step", "1e-3", "--T-task", "0.3", "--gains", str(out / "gains.json"), "--no-figures"]) == 0
    assert not (again / "tuning.csv").exists()
    rerun = list(csv.DictReader(open(again / "comparison.csv")))
    assert rerun == [rows[0]]
    # the payload changes the plant, not the controllers' model: the runs differ
    ct = {r["case"]: r for r in rows if r["controller"] == "computed-torque" and r["status"] == "ok"}
    if len(ct) == 3:
        assert ct["nominal"]["rms_tip_error_m"] != ct["m_payload=x2"]["rms_tip_error_m"]


def test_controller_is_a_sweep_option():
    from harness.sweep import SpecError, parse_spec

    spec = parse_spec('scenario = "rest"\n[fixed]\ncoupling = "gauss-seidel"\nstep = 1e-3\n'
                      '[grid]\ncontroller = ["pd", "computed-torque", "energy"]\n')
    assert [r["controller"] for r in spec.runs] == ["pd", "computed-torque", "energy"]
    with pytest.raises(SpecError, match="controller"):
        parse_spec('scenario = "rest"\n[grid]\ncontroller = ["pd", "lqr"]\n')
    with pytest.raises(SpecError, match="coupling"):
        parse_spec('scenario = "rest"\n[fixed]\ncoupling = "interface-jacobi"\n[grid]\ncontroller = ["pd"]\n')


def test_every_law_is_judged_by_the_same_monitor_in_the_study():
    """The study's runs ask for the divergence monitor, whatever the law; a monitor flexarm does not
    have is refused, naming it."""
    from harness.scenarios import make_scenario

    for c in ("energy", "pd", "computed-torque"):
        gains = compare.default_gains(c)
        st = compare.run_settings(c, gains, 2, 1e-3, 0.3, 1.3, 0.0, {}, {})
        assert st["monitor"] == "divergence"
    assert make_scenario("rest", monitor="divergence").monitor == "divergence"
    with pytest.raises(ParameterError, match="monitor"):
        make_scenario("rest", monitor="ledger")


def test_the_divergence_monitor_lets_the_energy_law_run_until_it_diverges(tmp_path):
    """Half the payload and stiff virtual springs at 1e-3 s: the coupling creates energy from 0.05 s
    on and the energy monitor stops the run there; judged as the study judges every law, it runs on
    until a spring angle passes 90 degrees (it does diverge: the instability is real)."""
    from harness.engine.master import CoSimulationUnstable
    from harness.scenarios import run_scenario

    kw = dict(step=1e-3, Kc=4.3e4, Cc=415.0, m_payload=0.05, stop_time=0.3, figures=False, tolerance=1e-6,
              output_interval=2e-3)
    stops = {}
    for monitor in ("coupling", "divergence"):
        with pytest.raises(CoSimulationUnstable) as exc:
            run_scenario("straight", tmp_path / monitor, monitor=monitor, **kw)
        stops[monitor] = float(str(exc.value).split("at t = ")[1].split(" s")[0]), str(exc.value)
    assert "created" in stops["coupling"][1] and "spring angle" in stops["divergence"][1]
    assert stops["coupling"][0] < stops["divergence"][0]
