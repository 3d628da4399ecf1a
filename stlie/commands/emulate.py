"""Start a hardware emulator so the stack can be tried without hardware.

Examples::

    teleop emulate ur --host 127.0.0.2            # then: teleop run --robot ur5e --host 127.0.0.2
    teleop emulate feetech --ids 1 2 3 4 5 6      # prints the pty; teleop run --robot so101 ... with backend.port
    teleop emulate dynamixel --ids 1 2 3 4 5 6 --models xl430 xl430 xl430 xl330 xl330 xl330

Everything after the emulator's name goes to it unchanged (``teleop emulate ur --help``).
"""

from __future__ import annotations

import argparse

_EMULATORS = {"ur": "sim.ur_controller", "dynamixel": "sim.dynamixel_bus", "feetech": "sim.feetech_bus"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("device", choices=sorted(_EMULATORS), help="which emulator")
    p.add_argument("rest", nargs=argparse.REMAINDER, help="its own options")


def main(args: argparse.Namespace) -> int:
    import importlib

    mod = importlib.import_module(_EMULATORS[args.device])
    return int(mod.main(args.rest) or 0)
