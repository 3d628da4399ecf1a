"""servoJ command rate against the UR controller emulator, through the real ur_rtde client.

    python benchmarks/bench_ur.py [--seconds 3] [--model ur5e] [--out runs/bench/bench_ur.json]

The emulator (``python -m sim.ur_controller``) runs in its own process on a free 127.0.0.N.
Three loops, each ``--seconds`` long:

- ``backend paced``: ``URRobot.read_state`` + ``command_positions`` at the config's control rate
  (500 Hz UR5e, 125 Hz UR5), the way the teleop loop drives it;
- ``backend unpaced``: the same pair back to back, as fast as the worker round trips allow;
- ``ur_rtde direct``: ``servoJ`` with ``initPeriod``/``waitPeriod`` in this process, no worker,
  the reference for what the worker process costs.

For each: commands/s seen by the client and by the emulator (servoJ packages that reached the
controller), the command period p50/p99/max, and the call time p50/p99 (read + command for the
backend, servoJ alone for direct). Prints a table and writes the numbers as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from robots.backends.ur import URRobot  # noqa: E402
from robots.config import load_robot_config  # noqa: E402
from sim.ur_controller import URControllerProcess  # noqa: E402


def _pace(deadline: float) -> None:
    """Sleep until shortly before ``deadline``, then spin the last 0.3 ms (sleep alone overshoots)."""
    rest = deadline - time.perf_counter()
    if rest > 0.0003:
        time.sleep(rest - 0.0003)
    while time.perf_counter() < deadline:
        pass


def _summary(sends: list[float], calls: list[float], seconds: float, emu_packets: int) -> dict[str, float]:
    period = np.diff(sends) * 1e3
    return {
        "commands": len(sends), "commands_per_s": len(sends) / seconds,
        "controller_servoj_per_s": emu_packets / seconds,
        "period_p50_ms": float(np.percentile(period, 50)), "period_p99_ms": float(np.percentile(period, 99)),
        "period_max_ms": float(period.max()),
        "call_p50_us": float(np.percentile(calls, 50) * 1e6), "call_p99_us": float(np.percentile(calls, 99) * 1e6),
    }


def bench_backend(cfg, emu: URControllerProcess, seconds: float, paced: bool) -> dict[str, float]:
    # The emulator is no real-time controller: on shared cores it stalls for tens of ms (the
    # max gap is reported), so a looser staleness limit than the config's keeps that from ending a run.
    with URRobot(cfg, host=emu.host, stale_after_s=0.5 if paced else 1.0) as robot:
        q0 = robot.read_state().position
        dt, amp = 1.0 / robot.frequency, 0.2
        sends, calls = [], []
        start_packets = emu.status()["servoj_packets"]
        t0 = time.perf_counter()
        k = 0
        while time.perf_counter() - t0 < seconds:
            t = k * dt  # a 0.5 Hz sine on the wrist: every step well inside safety.max_step
            q = q0.copy()
            q[5] += amp * np.sin(np.pi * t)
            c0 = time.perf_counter()
            robot.read_state()
            robot.command_positions(q)
            c1 = time.perf_counter()
            sends.append(c1)
            calls.append(c1 - c0)
            k += 1
            if paced:
                _pace(t0 + k * dt)
        elapsed = time.perf_counter() - t0
        status = emu.status()
        packets = status["servoj_packets"] - start_packets
    return {**_summary(sends, calls, elapsed, packets), "emulator_max_cycle_gap_ms": status["max_cycle_gap_ms"]}


def bench_direct(emu: URControllerProcess, seconds: float, frequency: float) -> dict[str, float]:
    import rtde_control
    import rtde_receive

    r = rtde_receive.RTDEReceiveInterface(emu.host, frequency)
    c = rtde_control.RTDEControlInterface(emu.host, frequency)
    try:
        q0, dt = r.getActualQ(), 1.0 / frequency
        sends, calls = [], []
        start_packets = emu.status()["servoj_packets"]
        t0 = time.perf_counter()
        k = 0
        while time.perf_counter() - t0 < seconds:
            q = list(q0)
            q[5] += 0.2 * np.sin(np.pi * k * dt)
            period = c.initPeriod()
            c0 = time.perf_counter()
            c.servoJ(q, 0.5, 0.5, dt, 0.1, 300.0)
            c1 = time.perf_counter()
            sends.append(c1)
            calls.append(c1 - c0)
            c.waitPeriod(period)
            k += 1
        elapsed = time.perf_counter() - t0
        packets = emu.status()["servoj_packets"] - start_packets
        c.servoStop()
        c.stopScript()
    finally:
        c.disconnect()
        r.disconnect()
    return _summary(sends, calls, elapsed, packets)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="length of each loop (s)")
    ap.add_argument("--model", default="ur5e", choices=["ur5e", "ur5"], help="robot config and emulator model")
    ap.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    args = ap.parse_args(argv)
    cfg = load_robot_config(args.model)
    results: dict[str, dict[str, float]] = {}
    with URControllerProcess(model=args.model) as emu:
        results["backend paced"] = bench_backend(cfg, emu, args.seconds, paced=True)
        results["backend unpaced"] = bench_backend(cfg, emu, args.seconds, paced=False)
        results["ur_rtde direct"] = bench_direct(emu, args.seconds, cfg.control_rate_hz)
    print(f"servoJ against sim/ur_controller.py ({args.model}, controller {cfg.control_rate_hz:g} Hz), "
          f"{args.seconds:g} s per loop, {os.cpu_count()} CPUs")
    head = f"{'loop':<17}{'cmd/s':>8}{'ctrl/s':>8}{'period p50':>12}{'p99':>8}{'max':>8}{'call p50':>11}{'p99':>9}"
    print(head)
    print("-" * len(head))
    for name, r in results.items():
        print(f"{name:<17}{r['commands_per_s']:>8.0f}{r['controller_servoj_per_s']:>8.0f}"
              f"{r['period_p50_ms']:>10.3f}ms{r['period_p99_ms']:>6.2f}ms{r['period_max_ms']:>6.1f}ms"
              f"{r['call_p50_us']:>9.0f}us{r['call_p99_us']:>7.0f}us")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        meta = {"model": args.model, "control_rate_hz": cfg.control_rate_hz, "seconds": args.seconds,
                "python": platform.python_version(), "cpus": os.cpu_count(), "machine": platform.machine()}
        args.out.write_text(json.dumps({"meta": meta, "results": results}, indent=2))
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
