"""Link benchmark: codec cost and loopback latency, printed as a table and written as JSON.

    python benchmarks/bench_link.py [--frames 2000] [--out runs/bench/bench_link.json]

Measures: encode and decode time of a 17-keypoint authenticated frame; one-way latency
operator send -> RobotLink delivery over loopback (p50/p99); and the same through the link
emulator set to 50 ms, comparing the estimator's smoothed latency with the configured delay.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from sim.link_emulator import LinkEmulator  # noqa: E402
from stlie.link import OperatorLink, RobotLink, decode, encode_frame  # noqa: E402

KEY = os.environ.get("STLIE_LINK_KEY", "benchmark-key-0123456789")


def codec(n: int) -> dict[str, float]:
    pose = np.random.default_rng(0).normal(size=(17, 3))
    key = KEY.encode()
    t0 = time.perf_counter()
    for i in range(n):
        packet = encode_frame(i, 1.0, "h36m", "keypoints", pose, key=key, session=1)
    t1 = time.perf_counter()
    for _ in range(n):
        decode(packet, key=key)
    t2 = time.perf_counter()
    return {"packet_bytes": len(packet), "encode_us": (t1 - t0) / n * 1e6, "decode_us": (t2 - t1) / n * 1e6}


def loopback(n: int, delay: float | None) -> dict[str, float]:
    pose = np.zeros((17, 3))
    lat: list[float] = []
    # one process, so both ends share time.monotonic and arrival - t_operator is the true latency
    with RobotLink(key=KEY, ping_interval_s=0.05, queue_size=1,
                   on_frame=lambda ev: lat.append(ev.t_arrival - ev.t_operator)) as robot:
        emu = LinkEmulator(robot.address, delay=delay) if delay is not None else None
        try:
            with OperatorLink(emu.address if emu else robot.address, key=KEY) as op:
                for _ in range(n):
                    op.send_frame(pose)
                    time.sleep(0.002)
                time.sleep((delay or 0.0) + 0.1)
                est = robot.latency()
        finally:
            if emu is not None:
                emu.close()
    a = np.array(lat)
    return {"frames": len(a), "p50_ms": float(np.percentile(a, 50) * 1e3), "p99_ms": float(np.percentile(a, 99) * 1e3),
            "estimate_ms": est * 1e3}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--out", default="runs/bench/bench_link.json")
    args = ap.parse_args()
    results = {"codec": codec(args.frames * 5),
               "loopback": loopback(args.frames, None),
               "emulated_50ms": loopback(args.frames // 4, 0.05)}
    print(f"{'measurement':28s} {'value':>10s}")
    for group, values in results.items():
        for k, v in values.items():
            print(f"{group + '.' + k:28s} {v:10.3f}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
