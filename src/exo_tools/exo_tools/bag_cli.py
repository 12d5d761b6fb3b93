"""``exo record`` and ``exo play``: rosbag2-compatible MCAP bags.

* ``exo record [--topics T ...] [--namespace NS ...] --out DIR [--seconds S]``:
  record (raw) into a new bag directory until Ctrl-C / SIGTERM or ``--seconds``;
  prints what was written and dropped per topic.
* ``exo play DIR [--rate R] [--loop] [--topics T ...] [--clock [HZ]] [--delay S]``:
  republish a bag with its timing (and ``/clock``).

A bad bag or output directory exits with status 2 and one line on stderr naming
the file; problems of a damaged bag that is still partly readable are warnings.
Wire in with ``bag_cli.register(subparsers)``.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any

from exo_bag import DEFAULT_CHUNK_SIZE, DEFAULT_FLUSH_PERIOD, BagError

EXIT_INVALID = 2


def _one_line(text: str) -> str:
    return " ".join(text.split())


def _positive(kind: type) -> Any:
    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not value > 0:
            raise argparse.ArgumentTypeError(f"must be positive: {text!r}")
        return value
    return parse


def _record(args: argparse.Namespace) -> int:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from .record import run_record

    try:
        stats = run_record(args.out, topics=args.topics, namespaces=args.namespace,
                           seconds=args.seconds, chunk_size=args.chunk_size,
                           flush_period=args.flush_period, compression=args.compression,
                           depth=args.depth)
    except BagError as exc:
        print("exo record: " + _one_line(str(exc)), file=sys.stderr)
        return EXIT_INVALID
    print(stats.format())
    return 0


def _play(args: argparse.Namespace) -> int:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from .play import run_play

    def warn(problem: BagError) -> None:
        print("exo play: warning: " + _one_line(str(problem)), file=sys.stderr)

    try:
        stats = run_play(args.bag, rate=args.rate, loop=args.loop, topics=args.topics,
                         clock_hz=args.clock, delay=args.delay, strict=args.strict,
                         on_problem=warn)
    except BagError as exc:
        print("exo play: " + _one_line(str(exc)), file=sys.stderr)
        return EXIT_INVALID
    print(stats.format())
    return 0


def register(subparsers: Any) -> None:
    """Add the ``record`` and ``play`` subcommands to ``exo``'s subparsers."""
    from .play import DEFAULT_CLOCK_HZ
    from .record import DEFAULT_DEPTH

    record = subparsers.add_parser("record", help="record topics into a rosbag2 MCAP bag")
    record.add_argument("--out", "-o", required=True, help="bag directory to create (new)")
    record.add_argument("--topics", nargs="+", default=[], metavar="TOPIC",
                        help="topics to record (default: all, or those under --namespace)")
    record.add_argument("--namespace", action="append", default=[], metavar="NS",
                        help="record every topic under NS (repeatable, e.g. right, left)")
    record.add_argument("--seconds", type=_positive(float), default=None,
                        help="stop after this long (default: Ctrl-C / SIGTERM)")
    record.add_argument("--chunk-size", type=_positive(int), default=DEFAULT_CHUNK_SIZE,
                        help=f"MCAP chunk size [bytes] (default {DEFAULT_CHUNK_SIZE})")
    record.add_argument("--flush-period", type=_positive(float), default=DEFAULT_FLUSH_PERIOD,
                        help="close a chunk at least this often [s]: what a kill can lose "
                             f"(default {DEFAULT_FLUSH_PERIOD})")
    record.add_argument("--compression", choices=("none", "zstd", "lz4"), default="none",
                        help="chunk compression (default none, as rosbag2)")
    record.add_argument("--depth", type=_positive(int), default=DEFAULT_DEPTH,
                        help=f"DDS history depth per topic (default {DEFAULT_DEPTH})")
    record.set_defaults(func=_record)

    play = subparsers.add_parser("play", help="replay a bag with its timing")
    play.add_argument("bag", help="bag directory (or .mcap file)")
    play.add_argument("--rate", type=_positive(float), default=1.0,
                      help="speed factor (default 1)")
    play.add_argument("--loop", action="store_true", help="start again at the end")
    play.add_argument("--topics", nargs="+", default=None, metavar="TOPIC",
                      help="only these topics")
    play.add_argument("--clock", type=_positive(float), nargs="?", const=DEFAULT_CLOCK_HZ,
                      default=None, metavar="HZ",
                      help=f"publish /clock at HZ (default {DEFAULT_CLOCK_HZ:g} when given)")
    play.add_argument("--delay", type=float, default=0.0,
                      help="wait this long [s] before the first message (discovery)")
    play.add_argument("--strict", action="store_true",
                      help="stop at the first problem of a damaged bag")
    play.set_defaults(func=_play)
