"""The `pushpick` command line: the composition root of the project.

Each area registers its subcommands in its own module (``control``, ``meso``,
``perception``, ``pick``, ``service``) so that no module imports heavy libraries before
its command runs: ``pushpick --help`` stays fast.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from server.cli import band, bus, control, meso, perception, pick, plant_bench, report, service
from server.cli._common import CliError, Groups, OneLineParser, add_log_format

AREAS = (control, plant_bench, band, meso, perception, pick, bus, service, report)


def build_parser() -> OneLineParser:
    """The ``pushpick`` argument parser with every command group registered."""
    parser = OneLineParser(
        prog="pushpick",
        description=(
            "pushpick: pushing MPC, 6D pose, grasping and meso-scale planning, as an operator "
            "service (FastAPI orchestrator, Zenoh workers, viser dashboard) and as experiments "
            "that write metrics.json and figures."
        ),
    )
    add_log_format(parser, top=True)
    top = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    groups = Groups(top)
    groups.group("sim", "run a seed experiment in simulation (writes metrics.json + PNG figures)")
    groups.group("meso", "meso-scale peg-in-slot planning under uncertainty (seed 000)")
    groups.group("bench", "measure speed; prints one JSON object of medians")
    groups.group("validate", "compare the models against real recordings")
    for area in AREAS:
        area.register(groups)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``pushpick`` command line; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(handler(args) or 0)
    except CliError as exc:
        print(f"pushpick: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("pushpick: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
