"""``exo``: the project's command line.

Subcommands:

* ``exo tune PARAMS_FILE [--json]``: what the fusion filter does with the
  file's sensor set (feasibility, covariances, gains, contributions,
  ``dynamics_error``). An infeasible set or a bad file exits with status 2
  and a one-line reason on stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

EXIT_INVALID = 2


def _tune(args: argparse.Namespace) -> int:
    from exo_fusion.params import load_config, near_misses, read_parameter_file
    from exo_fusion.sensors import FusionError
    from exo_fusion.tune import format_report, tune_report

    try:
        for name, suggestion in near_misses(read_parameter_file(args.params)).items():
            print(f"exo tune: warning: {args.params}: unknown parameter {name!r} "
                  f"(did you mean {suggestion!r}?)", file=sys.stderr)
        report = tune_report(load_config(args.params))
    except FusionError as exc:
        print("exo tune: " + " ".join(str(exc).split()), file=sys.stderr)  # one line
        return EXIT_INVALID
    if args.json:
        print(json.dumps(report))
    else:
        print(format_report(report, args.params))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="exo", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    tune = sub.add_parser("tune", help="report the fusion filter of a parameter file")
    tune.add_argument("params", help="ROS 2 parameter file (e.g. config/config_b.yaml)")
    tune.add_argument("--json", action="store_true", help="print one JSON object")
    tune.set_defaults(func=_tune)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    raise SystemExit(main())
