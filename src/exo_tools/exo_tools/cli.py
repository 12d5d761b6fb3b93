"""``exo``: the project's command line.

Subcommands:

* ``exo tune PARAMS_FILE [--json]``: what the fusion filter does with the
  file's sensor set (feasibility, covariances, gains, contributions,
  ``dynamics_error``). An infeasible set or a bad file exits with status 2
  and a one-line reason on stderr.
* ``exo bringup PARAMS_FILE [--emulate] [--namespace NS] [--seconds S]``:
  one arm's whole graph in one process (with the device emulators).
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


def _bringup(args: argparse.Namespace) -> int:
    import os

    from exo_fusion.sensors import FusionError

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from exo_bringup.bringup import run

    try:
        return run(args.params, args.namespace, args.emulate, args.seconds)
    except FusionError as exc:
        print("exo bringup: " + " ".join(str(exc).split()), file=sys.stderr)
        return EXIT_INVALID


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="exo", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    tune = sub.add_parser("tune", help="report the fusion filter of a parameter file")
    tune.add_argument("params", help="ROS 2 parameter file (e.g. config/config_b.yaml)")
    tune.add_argument("--json", action="store_true", help="print one JSON object")
    tune.set_defaults(func=_tune)
    bringup = sub.add_parser("bringup", help="run one arm's graph in one process")
    bringup.add_argument("params", help="ROS 2 parameter file")
    bringup.add_argument("--emulate", action="store_true",
                         help="against the device emulators (no hardware)")
    bringup.add_argument("--namespace", default="right", help="arm namespace (default right)")
    bringup.add_argument("--seconds", type=float, default=None, help="stop after this long")
    bringup.set_defaults(func=_bringup)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    raise SystemExit(main())
