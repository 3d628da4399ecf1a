"""Record the operator's neutral pose and arm length, and save the operator-to-robot mapping as YAML.

Stand still in the neutral pose (elbow at 90 degrees, forearm pointing forward, hand relaxed)
while frames are recorded; the result (neutral offset, workspace scale, arm) is applied by
``teleop run --operator FILE``. Frames come from a tracker (``--input -`` or
``--input udp:127.0.0.1:PORT``, the format of docs/operator-protocol.md) or a recording
(``--source``, its first ``--seconds``).

Examples::

    my_tracker | teleop calibrate-operator --input - --out operator.yaml
    teleop calibrate-operator --source take.npz --seconds 2 --out operator.yaml
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--input", help="'-' (JSON lines or CSV on stdin) or udp:127.0.0.1:PORT")
    p.add_argument("--source", help="a recording instead of a live tracker (its first --seconds)")
    p.add_argument("--source-rate", type=float, default=30.0, help="frame rate of an assembly recording")
    p.add_argument("--up", default="z", choices=["z", "y", "-y"], help="--input: the tracker's up axis")
    p.add_argument("--scale", type=float, default=1.0, help="--input: factor to metres (0.001 for mm)")
    p.add_argument("--side", default="right", choices=["left", "right"], help="the arm that drives the robot")
    p.add_argument("--seconds", type=float, default=3.0, help="how long to record the still pose")
    p.add_argument("--countdown", type=float, default=3.0, help="--input: seconds to get into the pose before recording")
    p.add_argument("--out", default="operator.yaml", help="where to write the calibration")


def _live(args) -> tuple[list[np.ndarray], str]:
    from stlie.link.tracker_input import frames, open_input

    stream = frames(open_input(args.input), up=args.up, scale=args.scale)
    print(f"get into the neutral pose (elbow at 90 degrees, forearm forward); recording in {args.countdown:g} s", file=sys.stderr)
    begin = time.monotonic() + args.countdown
    got = []
    for t, kp, _grip in stream:
        if t < begin:
            continue
        got.append(kp)
        if t - begin >= args.seconds:
            break
    return got, f"tracker {args.input}"


def main(args: argparse.Namespace) -> int:
    from robots.operator_calibration import calibrate, to_yaml
    from stlie.errors import ConfigError
    from stlie.runtime.pipeline import torso_keypoints

    if bool(args.input) == bool(args.source):
        raise ConfigError("give --input (a live tracker) or --source (a recording)")
    if args.source:
        from stlie.runtime.sources import load_source

        rec = load_source(args.source, args.source_rate)
        world, source = list(rec.keypoints[rec.times - rec.times[0] <= args.seconds]), f"{rec.name}, first {args.seconds:g} s"
    else:
        world, source = _live(args)
    cal = calibrate(np.stack([torso_keypoints(w) for w in world]) if world else np.zeros((0, 6, 3)), args.side, source)
    Path(args.out).write_text(to_yaml(cal))
    print(f"{cal.frames} frames: {args.side} arm {cal.arm_length_m:.3f} m, neutral wrist - shoulder {cal.neutral_offset} m, "
          f"workspace scale {cal.workspace_scale:.3f}; wrote {args.out} (use: teleop run --operator {args.out})")
    return 0
