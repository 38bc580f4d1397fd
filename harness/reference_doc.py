"""docs/reference.md, written from what the tool itself declares.

The FMU variables come from the model descriptions of built FMUs (both FMI versions, read with
fmpy), the command line from :func:`harness.cli.make_parser`, so the reference says what the
FMUs and the commands are, not what someone remembered. The output files are described by hand
(:data:`OUTPUT_FILES`); tests/test_docs.py holds those of ``flexarm simulate`` to what a run
writes.

``python -m harness.reference_doc`` builds the 2x4 FMUs of both FMI versions into a temporary
folder (or reads those in ``--fmus DIR``) and writes ``docs/reference.md`` (``--check``: only
says whether it is up to date, exit code 1 if not).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
REFERENCE = ROOT / "docs" / "reference.md"
#: The topology whose FMUs the reference lists (the paper's): arrays have these sizes there.
TOPOLOGY = (2, 4, "paper")

#: What each command writes, by hand: ``(command, [(file, what it holds)])``.
OUTPUT_FILES = [
    ("flexarm build", [
        ("`FlexibleArm_<n>x<N>.fmu`", "the plant FMU (FMI 2.0; `_fmi3` before `.fmu` for the FMI 3.0 twin)"),
        ("`EnergyController_<n>x<N>.fmu`", "the controller FMU"),
        ("`FlexibleArmSystem_<n>x<N>.ssp`", "the closed loop with torques exchanged (`controller.tau` -> "
                                            "`plant.tau`, `controller.M` -> `plant.M`), with the FMUs' defaults: "
                                            "the controller holds the pose the arm starts in (`trajectory` = 0, "
                                            "`theta_hold` = `theta0` = 0), so nothing moves until parameters are "
                                            "set (`flexarm simulate` writes the scenario's own systems into "
                                            "`fmus/`)"),
        ("`FlexibleArmSystem_<n>x<N>_interface.ssp`", "the same closed loop with the virtual springs handed across "
                                                      "(`K_if`, `C_if` and the anchors' state), the plant's "
                                                      "`tau_if`, `M_if` the torques they applied"),
    ]),
    ("flexarm simulate", [
        ("`results.csv`", "`time`, then every output of both FMUs as `plant.<variable>` and "
                          "`controller.<variable>`, every output interval"),
        ("`summary.json`", "the run's settings; `max_abs_phi_deg` (deg, per spring), `max_tip_error_m` and "
                           "`rms_tip_error_m` (m, per link), `peak_joint_torque_Nm` and `peak_lumped_moment_Nm` "
                           "(N m: the torques that acted on the arm, `controller.tau` / `controller.M` with "
                           "torques exchanged, `plant.tau_if` / `plant.M_if` in an interface system), "
                           "`friction_work_J`, `coupling_energy_J` and `max_abs_coupling_energy_J` (J), "
                           "`passivity_min_J` (J) and `passive`, `run_time_s` (s), `failed` (with `error` "
                           "and `failed_at_s` when it did), `figures`"),
        ("`arm_poses.png`", "stroboscopic poses of the arm and the tip paths against the desired ones"),
        ("`joint_angles.png`, `spring_angles.png`", "`theta_i` and `phi_ij` (deg) over time"),
        ("`joint_torques.png`, `lumped_moments.png`", "the joint torques and lumped moments that acted on the "
                                                      "arm (N m) over time, as in `summary.json`"),
        ("`friction.png`", "friction torque against joint speed, per joint"),
        ("`fmus/`", "the two FMUs and the system `.ssp` of the run's coupling with the scenario's parameters "
                    "(`FlexibleArmSystem_2x4.ssp` or `FlexibleArmSystem_2x4_interface.ssp`)"),
    ]),
    ("flexarm cosim", [
        ("`results.csv`", "`time`, then every Real output of every element as `ELEMENT.VARIABLE`"),
        ("`summary.json`", "the system, its elements, the settings, `steps`, `rows`, `run_time_s`, the last "
                           "value of every column, `failed`"),
    ]),
    ("flexarm sweep", [
        ("`runs.csv`", "one row per run: `run` (its key), the varied names, `status`, `message`, "
                       "`max_abs_phi_11_deg`, `max_tip_error_m`, `peak_joint_torque_Nm`, `coupling_energy_J`, "
                       "`passivity_min_J`, `run_time_s`, `passive`, `end_time_s`, `worker` (see "
                       "[sweeps](sweep.md))"),
        ("`spec.toml`, `sweep.json`", "the spec as run, and the sweep's counts and timings"),
        ("`heat_map_<metric>.png`, `stability_map.png`", "the figures over the varied names"),
        ("`runs/<run>/`", "with `--keep-runs`: each run's `results.csv` and `summary.json`"),
    ]),
    ("flexarm verify", [
        ("`report.html`", "every check with its value and limit, the figures, the study tables"),
        ("`summary.json`", "`passed`, every check (`name`, `passed`, `value`, `limit`, `unit`, `detail`), "
                           "the studies"),
        ("`*.png`", "the figures of the checks"),
    ]),
]


# ------------------------------------------------------------------ the FMU variables
def _base(name: str) -> tuple[str, str]:
    """``("phi", "[i,j]")`` for ``phi[2,3]``, ``("E_kin", "")`` for a scalar."""
    if "[" not in name:
        return name, ""
    base, index = name[:-1].split("[", 1)
    return base, "[" + ",".join("ij"[:len(index.split(","))]) + "]"


def _number(text: str) -> str:
    """A start value as the reference prints it (``4e+05`` -> ``400000``, ``0.0`` -> ``0``)."""
    try:
        return f"{float(text):.12g}"
    except ValueError:
        return text


def variable_rows(fmi2_md, fmi3_md) -> list[dict]:
    """One row per variable (an array once) of a model, from its FMI 2.0 and FMI 3.0 model
    descriptions (fmpy's ``read_model_description``): ``name`` (``phi[i,j]``), ``causality``,
    ``variability``, ``types`` (``Real / Float64``), ``unit``, ``start`` (the distinct start
    values, in element order) and ``description`` (FMI 2.0's, without its element suffix)."""
    rows, by_base = [], {}
    for v in fmi2_md.modelVariables:
        if v.causality == "independent":
            continue
        base, index = _base(v.name)
        if base not in by_base:
            desc = v.description or ""
            if index and desc.endswith(f", {v.name}"):
                desc = desc[: -len(f", {v.name}")]
            by_base[base] = row = {"name": base + index, "base": base, "causality": v.causality,
                                   "variability": v.variability, "types": [v.type], "unit": v.unit or "",
                                   "starts": [], "description": desc}
            rows.append(row)
        if v.start is not None:
            by_base[base]["starts"].append(_number(v.start))
    three = {v.name: v for v in fmi3_md.modelVariables if v.causality != "independent"}
    if set(three) != set(by_base):
        raise ValueError(f"{fmi2_md.modelName}: the FMI 2.0 and 3.0 variables differ: "
                         f"{sorted(set(three) ^ set(by_base))}")
    for row in rows:
        v = three[row["base"]]
        starts = [] if v.start is None else [_number(x) for x in str(v.start).split()] if v.type != "String" else [v.start]
        if (v.causality, v.unit or "", starts) != (row["causality"], row["unit"], row["starts"]):
            raise ValueError(f"{fmi2_md.modelName}: {row['name']} differs between FMI 2.0 and 3.0")
        row["types"].append(v.type)
    for row in rows:
        distinct = list(dict.fromkeys(row["starts"]))
        row["start"] = "" if not distinct else distinct[0] if len(distinct) == 1 else ", ".join(row["starts"])
    return rows


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def variables_markdown(fmi2_md, fmi3_md) -> str:
    """The variable table of one model, grouped by causality."""
    rows = variable_rows(fmi2_md, fmi3_md)
    out = []
    for causality in ("parameter", "input", "output"):
        these = [r for r in rows if r["causality"] == causality]
        if not these:
            continue
        out += [f"**{causality.capitalize()}s**", "",
                "| variable | type (FMI 2.0 / 3.0) | unit | default | description |",
                "| --- | --- | --- | --- | --- |"]
        for r in these:
            start = f"`{r['start']}`" if r["start"] != "" else ""
            out.append(f"| `{r['name']}` | {' / '.join(r['types'])} | {_cell(r['unit'])} | {start} | "
                       f"{_cell(r['description'])} |")
        out.append("")
    return "\n".join(out)


# ------------------------------------------------------------------ the command line
def _default(action) -> str:
    if action.default is None or action.default is argparse.SUPPRESS or action.default is False:
        return ""
    if action.required:
        return ""
    return f"`{action.default}`"


def _value(action) -> str:
    if action.nargs == 0:
        return ""
    if action.choices:
        return " \\| ".join(f"`{c}`" for c in action.choices)
    return f"`{action.metavar or action.dest.upper()}`"


def cli_markdown(parser: argparse.ArgumentParser | None = None) -> str:
    """Every command with its arguments and options, from the parser's own declarations."""
    if parser is None:
        from harness.cli import make_parser
        parser = make_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = {a.dest: a.help for a in sub._choices_actions}
    out = []
    for name, p in sub.choices.items():
        out += [f"### `flexarm {name}`", "", _cell(p.description or helps.get(name) or ""), "",
                "| argument or option | value | default | what it does |", "| --- | --- | --- | --- |"]
        for a in p._actions:
            if isinstance(a, argparse._HelpAction):
                continue
            what = _cell((a.help or "") % {"default": a.default} if a.help and "%(" in a.help else a.help or "")
            if a.required and a.option_strings and "(required)" not in what:
                what = (what + " (required)").strip()
            names = ", ".join(f"`{o}`" for o in a.option_strings) or f"`{a.metavar or a.dest}` (positional)"
            out.append(f"| {names} | {_value(a)} | {_default(a)} | {what} |")
        out.append("")
    return "\n".join(out)


# ------------------------------------------------------------------ the whole page
def render(fmus: dict) -> str:
    """docs/reference.md from ``fmus``: ``{("plant" | "controller", 2 | 3): path of the .fmu}``."""
    from fmpy import read_model_description

    md = {k: read_model_description(str(v)) for k, v in fmus.items()}
    n, N, disc = TOPOLOGY
    parts = [
        "# Reference",
        "",
        "Every FMU variable, every command and option, every file the commands write. Generated by",
        "`python -m harness.reference_doc` from the FMUs' model descriptions and the command line's",
        "own declarations (tests/test_docs.py fails when this page and the tool disagree); edit",
        "`harness/reference_doc.py`, not this page.",
        "",
        "## FMU variables",
        "",
        f"As built by `flexarm build` for {n} links of {N} bars (`--discretization {disc}`): `i` is the",
        "link (1 to n_links), `j` the spring of a link (1 to n_segments). FMI 2.0 lists one scalar per",
        "element (`phi[2,3]`), FMI 3.0 one array variable (`phi`, dimensions n_links x n_segments,",
        "values in row-major order). Units are SI (`N.m` is N m, `1` dimensionless). A default that",
        "differs between elements is given element by element.",
        "",
    ]
    for key, title in (("plant", "Plant"), ("controller", "Controller")):
        m2 = md[(key, 2)]
        exp = m2.defaultExperiment
        parts += [f"### {title}: `{m2.modelName}`", "", _cell(m2.description or ""), "",
                  f"Default experiment: start {exp.startTime} s, stop {exp.stopTime} s, step {exp.stepSize} s.",
                  "", variables_markdown(m2, md[(key, 3)])]
    parts += ["## Command line", "",
              "Exit codes of every command: 0 success, 1 checks failed (`verify`), 2 bad input or a refused "
              "package, 3 simulation failed or unstable, 130 interrupted (results kept).", "",
              cli_markdown(), "## Output files", ""]
    for command, files in OUTPUT_FILES:
        parts += [f"### `{command}`", "", "| file | what it holds |", "| --- | --- |"]
        parts += [f"| {f} | {_cell(w)} |" for f, w in files]
        parts.append("")
    return "\n".join(parts).rstrip() + "\n"


def built_fmus(folder) -> dict:
    """The 2x4 FMUs of both FMI versions in ``folder`` (built there when missing)."""
    from harness.build import build_system

    folder = Path(folder)
    out = {}
    for version in (2, 3):
        paths = build_system(*TOPOLOGY, folder, reuse=True, fmi_version=version)
        out[("plant", version)], out[("controller", version)] = paths["plant"], paths["controller"]
    return out


def main(argv=None) -> int:
    import tempfile

    ap = argparse.ArgumentParser(prog="python -m harness.reference_doc", description=__doc__.splitlines()[0])
    ap.add_argument("--fmus", default=None, help="folder with (or for) the 2x4 FMUs of both FMI versions "
                                                 "(default: a temporary folder)")
    ap.add_argument("--check", action="store_true", help="only compare with docs/reference.md (exit 1 if it differs)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        text = render(built_fmus(args.fmus or tmp))
    if args.check:
        same = REFERENCE.exists() and REFERENCE.read_text() == text
        print(f"{REFERENCE}: {'up to date' if same else 'out of date'}")
        return 0 if same else 1
    REFERENCE.write_text(text)
    print(REFERENCE)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
