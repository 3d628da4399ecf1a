"""Stream an operator to the robot over the authenticated UDP link: a recording, or any tracker's live frames.

The robot side is ``teleop run --listen PORT``. Both ends need the same key in
``$STLIE_LINK_KEY`` (16 bytes or more), or ``--insecure`` on both. A tracker program (VR,
mocap, webcam, in any language) writes one frame per line, JSON or CSV, to this command's
stdin (``--input -``) or to a local UDP port (``--input udp:127.0.0.1:9100``); the format is
in docs/operator-protocol.md.

Examples::

    STLIE_LINK_KEY=... teleop operator --to 127.0.0.1:9000                 # the bundled motion
    STLIE_LINK_KEY=... teleop operator --source take.npz --to 10.0.0.5:9000 --loop
    my_tracker | teleop operator --input - --to 10.0.0.5:9000              # JSON lines on stdin
    teleop operator --input udp:127.0.0.1:9100 --up -y --scale 0.001 --to 10.0.0.5:9000
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np


def _address(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise argparse.ArgumentTypeError(f"'{text}' is not HOST:PORT (for example 127.0.0.1:9000)")
    return host, int(port)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--to", type=_address, required=True, help="robot HOST:PORT (teleop run --listen PORT)")
    p.add_argument("--source", help="recording (.npz, assembly .txt[.gz], CMU .txt[.gz]); default: the bundled motion")
    p.add_argument("--source-rate", type=float, default=30.0, help="frame rate of an assembly recording")
    p.add_argument("--loop", action="store_true", help="repeat the recording until interrupted")
    p.add_argument("--insecure", action="store_true", help="send unauthenticated frames (the receiver must say --insecure too)")
    p.add_argument("--input", help="live frames from a tracker: '-' (JSON lines or CSV on stdin) or udp:127.0.0.1:PORT (one frame per datagram)")
    p.add_argument("--up", default="z", choices=["z", "y", "-y"], help="--input: the tracker's up axis (-y: camera frames, y down)")
    p.add_argument("--scale", type=float, default=1.0, help="--input: multiply coordinates by this to get metres (0.001 for mm)")


def _stream_input(args) -> int:
    from stlie.link import OperatorLink
    from stlie.link.tracker_input import InputProblems, frames, open_input

    if not args.scale > 0:
        from stlie.errors import ConfigError

        raise ConfigError(f"--scale {args.scale}: must be a positive factor to metres")
    lines = open_input(args.input)
    problems = InputProblems()
    sent = 0
    with OperatorLink(args.to, insecure=args.insecure, skeleton="arm", kind="keypoints") as link:
        print(f"streaming frames from {args.input} to {args.to[0]}:{args.to[1]}", file=sys.stderr)
        try:
            for t, kp, grip in frames(lines, up=args.up, scale=args.scale, problems=problems):
                # the grip travels as a seventh row [left, right, 0] (stlie.runtime.plausibility)
                data = kp if grip is None else np.vstack([kp, [grip[0], grip[1], 0.0]])
                link.send_frame(data.astype("float32"), t)
                sent += 1
                if sent % 100 == 0:
                    sys.stderr.write(f"\r  sent {sent} frames  ")
        except KeyboardInterrupt:
            pass
        print(f"\ndone: {sent} frames sent, {sum(problems.counts.values())} lines skipped {problems.counts or ''}; {link.stats()}", file=sys.stderr)
    return 0


def main(args: argparse.Namespace) -> int:
    from stlie.link import OperatorLink
    from stlie.runtime.sources import load_source

    if args.input:
        if args.source:
            from stlie.errors import ConfigError

            raise ConfigError("--input and --source: choose one (live frames from a tracker, or a recording)")
        return _stream_input(args)

    rec = load_source(args.source, args.source_rate)
    # the recordings are arm keypoints (ARM_KEYPOINTS order): say so, so a robot expecting "arm" takes them
    with OperatorLink(args.to, insecure=args.insecure, skeleton="arm", kind="keypoints") as link:
        print(f"streaming {rec.name}: {len(rec.times)} frames over {rec.duration_s:.1f} s to {args.to[0]}:{args.to[1]}")
        while True:
            start = time.monotonic()
            for k, (t, kp) in enumerate(zip(rec.times, rec.keypoints)):
                wait = start + t - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                link.send_frame(kp.astype("float32"))
                if k % 50 == 0:
                    sys.stderr.write(f"\r  {t:6.1f}/{rec.duration_s:.1f} s  sent {k + 1} frames  ")
            sys.stderr.write("\n")
            if not args.loop:
                break
        print(f"done: {link.stats()}")
    return 0
