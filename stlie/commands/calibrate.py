"""Record the servo offsets and directions of a Dynamixel or Feetech arm to YAML.

With torque off you move the arm to the config's home pose, then nudge every joint in its
positive direction; the offsets and signs are written to ``--out`` (default: the config's
``backend.calibration`` or ~/.config/stlie/calibration/<robot>.yaml).

Example::

    teleop calibrate --robot so101 --port /dev/ttyACM0
"""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", required=True, help="robot name (a dynamixel or feetech config) or YAML path")
    p.add_argument("--port", help="serial port (default: the config's backend.port)")
    p.add_argument("--out", help="calibration YAML to write")


def main(args: argparse.Namespace) -> int:
    from robots.calibration import calibrate

    overrides = {"port": args.port} if args.port else {}
    path = calibrate(args.robot, out=args.out, **overrides)
    print(f"wrote {path}")
    return 0
