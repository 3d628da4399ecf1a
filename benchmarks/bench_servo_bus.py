"""Bus time of one control cycle (sync read of position + velocity, sync write of goals) for 6 servos.

Each emulator runs in its own process (``python -m sim.dynamixel_bus`` / ``sim.feetech_bus``, wire
timing on), so the busy-polling SDK and the emulator do not fight over one GIL. The real SDKs are
driven through the project backends (``robots.backends.dynamixel`` / ``feetech``). Prints a table and
writes JSON to ``--out``.

    python benchmarks/bench_servo_bus.py --cycles 2000 --out servo_bus.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from robots.config import load_robot_config  # noqa: E402
from robots.registry import make_robot  # noqa: E402

CASES = [  # (label, emulator module, robot config, emulator models, backend overrides)
    ("dynamixel", "sim.dynamixel_bus", "koch", ["xl430-w250"] * 3 + ["xl330-m288"] * 3, {}),
    ("dynamixel fast-sync-read", "sim.dynamixel_bus", "koch", ["xl430-w250"] * 3 + ["xl330-m288"] * 3,
     {"fast_sync_read": True}),
    ("feetech", "sim.feetech_bus", "so101", ["sts3215"] * 6, {}),
]


def modelled_ms(family: str, baud: int, n: int, fast: bool, return_delay_us: float) -> float:
    """Wire time the emulator models for one back-to-back cycle (10 bits per byte + return delays)."""
    if family.startswith("dynamixel"):
        request, reply, write = 14 + n, (8 + n * (8 + 4) if fast else n * (11 + 8)), 14 + 5 * n
    else:
        request, reply, write = 8 + n, n * (6 + 4), 8 + 3 * n
    delays = 1 if fast else n  # a fast sync read is one status packet: one return delay
    return ((request + reply + write) * 10.0 / baud + delays * return_delay_us * 1e-6) * 1e3


def start_emulator(module: str, models: list[str], baud: int, return_delay: int, usb_latency_ms: float):
    cmd = [sys.executable, "-m", module, "--ids", *map(str, range(1, len(models) + 1)), "--models", *models,
           "--baud", str(baud), "--return-delay", str(return_delay), "--usb-latency-ms", str(usb_latency_ms)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    port = proc.stdout.readline().strip()
    if not port.startswith("/dev/"):
        proc.kill()
        raise SystemExit(f"emulator {module} did not start (got {port!r})")
    return proc, port


def run_case(label, module, robot, models, overrides, args) -> dict:
    proc, port = start_emulator(module, models, args.baud, args.return_delay_us // 2, args.usb_latency_ms)
    try:
        config = load_robot_config(robot)
        # retries only matter when a reply is late (a loaded machine); they do not change a normal cycle
        arm = make_robot(config, port=port, baudrate=args.baud, return_delay_us=args.return_delay_us, retries=3,
                         **overrides)
        cycle, read, write = [], [], []
        with arm:
            lo, hi = arm.lower_limits, arm.upper_limits
            mid, amp = (lo + hi) / 2, (hi - lo) * 0.1
            period = 1.0 / args.rate if args.rate else 0.0
            next_t = time.perf_counter()
            for k in range(args.warmup + args.cycles):
                t0 = time.perf_counter()
                arm.read_state()
                t1 = time.perf_counter()
                arm.command_positions(mid + amp * np.sin(2 * np.pi * k / 200.0))
                t2 = time.perf_counter()
                if k >= args.warmup:
                    cycle.append(t2 - t0), read.append(t1 - t0), write.append(t2 - t1)
                if period:
                    next_t += period
                    time.sleep(max(0.0, next_t - time.perf_counter()))
        c, r, w = (np.asarray(x) * 1e3 for x in (cycle, read, write))
        fast = overrides.get("fast_sync_read", False)
        return {"case": label, "servos": len(models), "baud": args.baud, "cycles": len(c),
                "p50_ms": float(np.percentile(c, 50)), "p99_ms": float(np.percentile(c, 99)),
                "mean_ms": float(c.mean()), "max_ms": float(c.max()),
                "read_p50_ms": float(np.percentile(r, 50)), "write_p50_ms": float(np.percentile(w, 50)),
                "modelled_wire_ms": modelled_ms(label, args.baud, len(models), fast, args.return_delay_us)}
    finally:
        proc.terminate()
        proc.wait(timeout=5)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cycles", type=int, default=2000)
    p.add_argument("--warmup", type=int, default=50)
    p.add_argument("--baud", type=int, default=1_000_000)
    p.add_argument("--return-delay-us", type=int, default=0, help="Return_Delay_Time the backend sets (us)")
    p.add_argument("--usb-latency-ms", type=float, default=0.0, help="emulated USB adapter latency per burst")
    p.add_argument("--rate", type=float, default=0.0, help="pace cycles at this rate (Hz); 0 = back to back")
    p.add_argument("--out", type=Path, default=Path("servo_bus_bench.json"))
    args = p.parse_args(argv)
    os.environ["STLIE_CALIBRATION_DIR"] = tempfile.mkdtemp(prefix="bench-cal-")  # nominal calibration only

    results = [run_case(*case, args) for case in CASES]
    head = (f"{'case':<26}{'p50 ms':>8}{'p99 ms':>8}{'mean':>8}{'max':>8}{'read p50':>10}{'write p50':>11}"
            f"{'wire model':>12}")
    print(f"one control cycle, 6 servos, {args.baud} baud, return delay {args.return_delay_us} us, "
          f"{args.cycles} cycles{f' at {args.rate:g} Hz' if args.rate else ' back to back'}")
    print(head)
    for r in results:
        print(f"{r['case']:<26}{r['p50_ms']:8.3f}{r['p99_ms']:8.3f}{r['mean_ms']:8.3f}{r['max_ms']:8.3f}"
              f"{r['read_p50_ms']:10.3f}{r['write_p50_ms']:11.3f}{r['modelled_wire_ms']:12.3f}")
    report = {"benchmark": "servo_bus_cycle", "settings": {k: (str(v) if isinstance(v, Path) else v)
                                                          for k, v in vars(args).items()},
              "machine": {"python": platform.python_version(), "platform": platform.platform(),
                          "cpus": os.cpu_count()}, "results": results}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
