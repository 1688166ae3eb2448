"""``wpm``: the command-line tool.  Each subcommand lives in its own module under
``wheel_power_manager.cli`` exposing ``add_arguments(parser)`` and ``run(args) -> int``, so
the dispatcher stays small and a subcommand's imports (rclpy, matplotlib, ...) load only
when that subcommand runs."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from ..errors import WpmError

#: subcommand → (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "info": ("wheel_power_manager.cli.info", "show a vehicle config and its static loads"),
    "allocate": ("wheel_power_manager.cli.allocate", "solve torque-allocation problems (JSON)"),
    "sim": ("wheel_power_manager.cli.sim", "run a closed-loop simulation scenario"),
    "replay-can": ("wheel_power_manager.cli.replay_can", "decode a CAN log through a DBC map"),
    "demo": ("wheel_power_manager.cli.demo", "the ROS suite driving the simulator over CAN"),
    "replay": ("wheel_power_manager.cli.replay", "replay rosbags through the suite"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="wpm", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in SUBCOMMANDS.items():
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise
            continue  # not built yet in this checkout
        p = sub.add_parser(name, help=help_text, description=help_text)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args))
    except WpmError as exc:
        print(f"wpm {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
