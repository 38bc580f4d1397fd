"""``flexarm compare``: its options and command (kept apart from :mod:`harness.cli`)."""
from __future__ import annotations

import os
import sys


def _cmd_compare(args) -> int:
    from harness.cli import UsageError, _output_folder
    from harness.compare import run_compare

    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers {args.workers}: must be >= 1")
    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    segments = [s.strip() for item in (args.segments or ["4"]) for s in str(item).split(",") if s.strip()]
    out = _output_folder(args.out)
    try:
        res = run_compare(args.scenario, out, controllers=controllers, mismatch=args.mismatch, segments=segments,
                          scheduler=args.scheduler, workers=args.workers or min(2, os.cpu_count() or 1),
                          budget=args.budget, seed=args.seed, step=args.step, tau_max=args.tau_max,
                          gains=args.gains, T_task=args.T_task, figures=not args.no_figures,
                          discretization=args.discretization, also=args.also, tolerance=args.tolerance)
    except KeyboardInterrupt:
        print(f"flexarm: interrupted; the comparison in {out} is not finished (gains.json, if written, holds "
              "the tuning)", file=sys.stderr)
        return 130
    bad = [r for r in res["rows"] if r["status"] != "ok"]
    print(f"compare {args.scenario}: {len(res['rows'])} rows ({len(bad)} not ok) from {res['runs']} runs in "
          f"{res['wall_s']:.0f} s; table in {out / 'comparison.csv'}, report in {out / 'comparison.md'}")
    return 0


def add_compare_parser(sub) -> None:
    from harness.choices import (COMPARE_BUDGET as DEFAULT_BUDGET, COMPARE_CONTROLLERS as DEFAULT_CONTROLLERS,
                                 COMPARE_STEP as DEFAULT_STEP, COMPARE_TOLERANCE, DISCRETIZATIONS, SCENARIOS)

    p = sub.add_parser("compare", help="the energy-based law against PD, computed torque, composite control "
                                       "and input shaping, tuned alike (see docs/controllers.md)",
                       description="Tune every controller with the same budget on the nominal plant, run the "
                                   "tuned laws on the nominal and on mismatched plants, and write "
                                   "DIR/comparison.csv, DIR/comparison.md, DIR/gains.json and figures.")
    p.add_argument("scenario", choices=sorted(SCENARIOS),
                   help="the task every law tracks: straight (eq. 18), loop (eq. 19) or rest (the straight line "
                        "in 1 s, then at rest)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output folder: comparison.csv, comparison.md, gains.json, tuning.csv, figures")
    p.add_argument("--controllers", default=",".join(DEFAULT_CONTROLLERS),
                   help=f"comma-separated (default {','.join(DEFAULT_CONTROLLERS)})")
    p.add_argument("--mismatch", action="append", metavar="NAME=LOW:HIGH:N",
                   help="factors on a plant parameter the controllers do not know (repeatable; e.g. "
                        "m_payload=0.5:2:5, EI=0.7:1.3:5, k_f=0:1:2 for friction off/on; default: the nominal plant only)")
    p.add_argument("--also", action="append", metavar="NAME=LOW:HIGH:N",
                   help="factors on a plant parameter varied alone, beside the --mismatch grid, the other "
                        "parameters nominal (repeatable; e.g. k_f=0:1:2: friction off and on; default: none)")
    p.add_argument("--segments", action="append", metavar="N[:DISCRETIZATION]",
                   help="bars per link, optionally with the spring discretization of that size (repeatable; "
                        "e.g. --segments 4 --segments 16:second-order; default 4)")
    p.add_argument("--discretization", choices=DISCRETIZATIONS, default="paper",
                   help="spring stiffness of the bar chain of the sizes that name none, as for build (default: paper)")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None, help="a running Dask scheduler (default: a local cluster)")
    p.add_argument("--workers", type=int, default=None, metavar="N", help="local workers (default 2)")
    p.add_argument("--budget", type=int, default=DEFAULT_BUDGET, help=f"tuning runs per law (default {DEFAULT_BUDGET})")
    p.add_argument("--seed", type=int, default=0, help="seed of the tuning's draws (default 0)")
    p.add_argument("--step", type=float, default=DEFAULT_STEP,
                   help=f"communication step of every law, s (default {DEFAULT_STEP:g})")
    p.add_argument("--tolerance", type=float, default=COMPARE_TOLERANCE,
                   help=f"relative tolerance of the plant's integrator in every run (default {COMPARE_TOLERANCE:g})")
    p.add_argument("--tau-max", dest="tau_max", type=float, default=0.0,
                   help="actuator limit of every joint and law, N m (default 0: none)")
    p.add_argument("--T-task", dest="T_task", type=float, default=None, help="move time, s (default the scenario's)")
    p.add_argument("--gains", metavar="GAINS.json", default=None,
                   help="skip the tuning: the gains.json of an earlier compare (default: tune)")
    p.add_argument("--no-figures", action="store_true", help="write no figures (default: figures written)")
    p.set_defaults(func=_cmd_compare)
