"""Control-loop benchmark: period jitter, prediction latency and the compute each tick adds.

    python benchmarks/bench_runtime.py --duration 20 --out runs/bench/runtime.json

Runs the demo session (sim UR5e, bundled motion over the emulated link at 200 ms) for each
method and reports the loop period p50/p99 against the nominal 5 ms at 200 Hz, the
prediction latency, and the per-tick compute (sample, retarget, safety, command). Target:
period p99 within 1 ms of nominal. Run it on an idle machine.
"""

from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--rate", type=float, default=200.0)
    ap.add_argument("--methods", default="sthrn,none")
    ap.add_argument("--compare", action="store_true", help="also run the uncompensated twin arm in each session")
    ap.add_argument("--out", default="runs/bench/runtime.json")
    args = ap.parse_args()
    from stlie.runtime.session import RunOptions, Session

    from stlie.runtime.control_loop import run_loop

    # The floor: the same loop with nothing in it shows what the machine itself does.
    empty = run_loop(lambda now: None, args.rate, args.duration).summary()
    rows = [{"method": "(empty loop)", **empty, "predict_p50_ms": 0.0, "predict_p99_ms": 0.0, "ee_rms_mm": None}]
    for method in args.methods.split(","):
        s = Session(RunOptions(method=method, duration=args.duration, rate_hz=args.rate, compare=args.compare, progress=False)).run()
        name = "compensated" if method != "none" else "none"
        loop, pred = s["loop"], s[name]
        rows.append({"method": method, **loop, "predict_p50_ms": pred["predict_p50_ms"], "predict_p99_ms": pred["predict_p99_ms"],
                     "ee_rms_mm": pred.get("ee_rms_mm")})
    print(f"{'method':>18} {'period p50':>10} {'p99':>8} {'|dev| p99':>9} {'compute p50':>11} {'p99':>7} {'overruns':>8} {'predict p50':>11} {'p99':>7}")
    for r in rows:
        print(f"{r['method']:>18} {r['period_p50_ms']:10.3f} {r['period_p99_ms']:8.3f} {r['abs_dev_p99_ms']:9.3f} {r['compute_p50_ms']:11.3f} "
              f"{r['compute_p99_ms']:7.3f} {r['overruns']:8d} {r['predict_p50_ms']:11.3f} {r['predict_p99_ms']:7.3f}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"machine": platform.processor() or platform.machine(), "rate_hz": args.rate, "results": rows}, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
