"""Run the live compensator: operator link -> predictor -> retargeting -> safety -> robot.

With no other argument it runs the bundled demo: generated operator motion streams over an
emulated UDP link (200 ms +- 20 ms), the shipped ST-HRN checkpoint compensates, the
simulated UR5e follows, and a second sim arm runs the same stream uncompensated.

Examples::

    teleop run --robot sim
    teleop run --robot sim --latency 0.5 --method constant_velocity --duration 20
    teleop run --robot sim --source ../shared/data/human_assembly_arm/Task1/Human1/trial1.txt.gz
    teleop run --robot ur5e --host 127.0.0.2            # a UR5e (or `teleop emulate ur`)
    teleop run --robot sim --listen 9000                 # frames from `teleop operator`
"""

from __future__ import annotations

import argparse
import json
import sys


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="sim", help="robot name (configs/robots/<name>.yaml) or a YAML path")
    p.add_argument("--host", help="robot address (UR)")
    p.add_argument("--port", help="serial port of a Dynamixel/Feetech arm (or an emulator's pty)")
    from stlie.models.registry import DEFAULT_METHOD, METHODS

    p.add_argument("--method", default=DEFAULT_METHOD, choices=list(METHODS),
                   help=f"forecaster (default {DEFAULT_METHOD}); 'none' = no compensation, 'oracle' = the recording's true future (demo runs only)")
    p.add_argument("--checkpoint", help="checkpoint of the learned method (default: its bundled one)")
    p.add_argument("--latency", type=float, default=0.2, help="emulated one-way latency, s (demo mode)")
    p.add_argument("--jitter", type=float, default=0.01, help="std of the emulated latency, s (i.i.d. normal, clipped at 0)")
    p.add_argument("--loss", type=float, default=0.0, help="emulated packet loss probability")
    p.add_argument("--source", help="operator recording (.npz, assembly .txt[.gz], CMU .txt[.gz]); default: bundled motion")
    p.add_argument("--source-rate", type=float, default=30.0, help="frame rate of an assembly recording (not stated upstream)")
    p.add_argument("--duration", type=float, default=30.0, help="seconds to run")
    p.add_argument("--log", help="write a per-tick CSV log here")
    p.add_argument("--listen", type=int, help="receive operator frames on this UDP port instead of the demo")
    p.add_argument("--bind", default="127.0.0.1", help="address --listen binds (default loopback; 0.0.0.0 for every interface)")
    p.add_argument("--allow-insecure-remote", action="store_true", help="permit --insecure on a non-loopback --bind (anyone on the network can move the arm)")
    p.add_argument("--insecure", action="store_true", help="unauthenticated link (both ends must say so)")
    p.add_argument("--no-compare", action="store_true", help="do not run the uncompensated twin arm")
    p.add_argument("--rate", type=float, help="control loop rate override, Hz")
    p.add_argument("--view", action="store_true", help="open the MuJoCo viewer (needs a display)")
    p.add_argument("--json", help="write the summary as JSON here")
    p.add_argument("--operator", metavar="FILE.yaml", help="operator calibration from teleop calibrate-operator (neutral pose, scale, arm)")
    p.add_argument("--record", metavar="FILE.mp4", help="write an MP4 of the arms side by side (demo: with the ideal pose); needs the video extra")
    p.add_argument("--rerun", metavar="FILE.rrd|spawn|URL", help="stream the operator skeleton, forecast, arms and errors to rerun "
                   "(save a .rrd, spawn a viewer, or a viewer's URL); needs the rerun extra")
    p.add_argument("--seed", type=int, default=0, help="seed of the emulated link's jitter and loss")
    p.add_argument("--lenient", action="store_true", help="exit 0 even when the summary lists problems (never tracked, too short, overloaded)")


def main(args: argparse.Namespace) -> int:
    from stlie.runtime.session import RunOptions, Session
    from stlie.runtime.summary import format_summary

    opts = RunOptions(robot=args.robot, method=args.method, checkpoint=args.checkpoint, latency=args.latency, jitter=args.jitter,
                      loss=args.loss, source=args.source, source_rate=args.source_rate, duration=args.duration, log=args.log,
                      listen=args.listen, bind=args.bind, allow_insecure_remote=args.allow_insecure_remote, host=args.host, port=args.port,
                      insecure=args.insecure, compare=not args.no_compare, view=args.view, seed=args.seed, rate_hz=args.rate,
                      strict=not args.lenient, record=args.record, operator=args.operator,
                      rerun=args.rerun)
    session = Session(opts)
    print(f"teleop run: robot {session.cfg.name} ({session.cfg.type}), method {opts.method}, "
          + (f"source {session.rec.name}, emulated latency {opts.latency * 1000:.0f} ms" if session.demo else f"listening on UDP {opts.bind}:{opts.listen}"))
    try:
        summary = session.run()
    finally:  # a fault still leaves its summary (the log is flushed by the session itself)
        summary = getattr(session, "summary", None)
        if summary is not None:
            print(format_summary(summary))
            _write_json(args.json, summary)
    return 1 if summary["problems"] else 0


def _write_json(path: str | None, summary: dict) -> None:
    if not path:
        return
    try:
        with open(path, "w") as fh:
            json.dump(summary, fh, indent=1, default=str)
    except OSError as exc:
        print(f"warning: could not write the summary to {path}: {exc.strerror or exc}", file=sys.stderr)
