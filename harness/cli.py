"""The ``flexarm`` command line: a thin layer over the harness API."""
from __future__ import annotations

import argparse
import sys

from fmu_src.parameters import DISCRETIZATIONS, ParameterError


def _cmd_build(args) -> int:
    from harness.build import build_plant

    path = build_plant(args.links, args.segments, args.discretization, args.out)
    print(path)
    return 0


def _cmd_verify(args) -> int:
    from harness.verify import run_verification

    summary = run_verification(out_dir=args.out, quick=args.quick, progress=not args.quiet)
    return 0 if summary["passed"] else 1


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="flexarm", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    b = sub.add_parser("build", help="build the FMUs of one topology")
    b.add_argument("--links", type=int, default=2, help="number of links (default 2)")
    b.add_argument("--segments", type=int, default=4, help="bars per link (default 4)")
    b.add_argument("--discretization", choices=DISCRETIZATIONS, default="paper")
    b.add_argument("--out", default=".", help="output folder (default .)")
    b.set_defaults(func=_cmd_build)

    v = sub.add_parser("verify", help="run the verification checks and write the report")
    v.add_argument("--out", default="verification", help="output folder (default ./verification)")
    v.add_argument("--quick", action="store_true", help="shorter runs (what the test suite uses)")
    v.add_argument("--quiet", action="store_true", help="no progress display")
    v.set_defaults(func=_cmd_verify)
    return parser


def main(argv=None) -> int:
    args = make_parser().parse_args(argv)
    try:
        return args.func(args)
    except ParameterError as exc:
        print(f"flexarm: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
