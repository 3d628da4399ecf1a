"""The ``teleop`` command line: thin over the library; each subcommand imports its module lazily.

Examples::

    teleop run --robot sim                      # the bundled demo, end to end
    teleop run --robot ur5e --host 127.0.0.2    # a UR arm (or its emulator)
    teleop train configs/models/arm_sthrn.yaml  # train (resumes from its last checkpoint)
    teleop eval --protocol h36m --checkpoint runs/h36m/best.pt
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from stlie import __version__
from stlie.errors import TeleopError

#: subcommand -> (module, function that adds arguments, function that runs); imported on use.
_COMMANDS: dict[str, tuple[str, str]] = {}


def register(name: str, module: str, help_text: str) -> None:
    _COMMANDS[name] = (module, help_text)


register("train", "stlie.commands.train", "train a predictor from a YAML config (checkpoints and resumes)")
register("eval", "stlie.commands.evaluate", "evaluate predictors (Human3.6M protocol, or a held-out split)")
register("run", "stlie.commands.run", "run the live compensator: operator link -> predictor -> robot")
register("operator", "stlie.commands.operator", "stream an operator (a recording or a live tracker) to the robot over UDP")
register("sweep", "stlie.commands.sweep", "latency sweep in robot space: error against latency per method, a report with figures")
register("calibrate", "stlie.commands.calibrate", "record servo offsets and directions of a Dynamixel/Feetech arm to YAML")
register("calibrate-operator", "stlie.commands.calibrate_operator", "record the operator's neutral pose and arm length: the operator-to-robot mapping, as YAML")
register("emulate", "stlie.commands.emulate", "start a hardware emulator (dynamixel, feetech, ur) for trying the stack")


def _available() -> dict[str, tuple[str, str]]:
    import importlib.util

    return {n: v for n, v in _COMMANDS.items() if importlib.util.find_spec(v[0]) is not None}


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, Callable]]:
    import importlib

    parser = argparse.ArgumentParser(prog="teleop", description="Latency-compensated robot teleoperation: the operator's arms forecast in the Lie algebra (DCT-MLP by default, ST-HRN, baselines).")
    parser.add_argument("--version", action="version", version=f"stlie-teleop {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    runners: dict[str, Callable] = {}
    for name, (module, help_text) in _available().items():
        mod = importlib.import_module(module)
        p = sub.add_parser(name, help=help_text, description=(mod.__doc__ or help_text).strip().splitlines()[0])
        mod.add_arguments(p)
        runners[name] = mod.main
    return parser, runners


def main(argv: list[str] | None = None) -> int:
    parser, runners = build_parser()
    args = parser.parse_args(argv)
    if not args.command:
        parser.print_help()
        return 0
    try:
        return int(runners[args.command](args) or 0)
    except TeleopError as exc:
        print(f"teleop {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"teleop {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
