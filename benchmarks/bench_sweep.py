"""Benchmark: `teleop sweep` speed. One minute of motion, 21 latencies (0-1000 ms), 3 methods, UR5e at 500 Hz.

Target (issue 11): at most 2 minutes on the 2-core build machine. Prints a table and writes
JSON; the oracle and the floor arm run in every sweep on top of the methods asked for.

    python benchmarks/bench_sweep.py --out runs/bench/sweep.json
    python benchmarks/bench_sweep.py --latencies 0:1000:100 --robot sim --workers 1
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path


def reference_work_s(repeats: int = 3) -> float:
    """Seconds for fixed work of the sweep's kinds, none of it this project's code (best of ``repeats``):
    small NumPy operations and Python calls, and 10,000 physics steps of the UR5e model.

    The build machine's speed drifts by 2x within minutes; this row, timed before and after the
    sweep, says which kind of hour a wall time came from: compare it between runs.
    """
    import mujoco
    import numpy as np

    from robots.description import load_model

    model = load_model("ur5e")
    data = mujoco.MjData(model)
    a, b = np.random.default_rng(0).normal(size=(2, 6))
    best = float("inf")
    for _ in range(repeats):
        mujoco.mj_resetData(model, data)
        t = time.perf_counter()
        for i in range(10_000):
            c = np.minimum(np.maximum(a - b, -1.0), 1.0)
            _ = float(np.add.reduce(c * c)) + max(1.0, 2.0)
            data.ctrl[:] = 0.3 * math.sin(i * 1e-3)
            mujoco.mj_step(model, data)
        best = min(best, time.perf_counter() - t)
    return best


def _cpu_s() -> float:
    """CPU seconds of this process and its finished children (the sweep's workers, once the pool is closed)."""
    import resource

    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="ur5e")
    ap.add_argument("--latencies", default="0:1000:50")
    ap.add_argument("--methods", default="none,constant_velocity,dctmlp")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="runs/bench/sweep.json")
    ap.add_argument("--report", help="also write the sweep's report here")
    ap.add_argument("--checkpoint", help="checkpoint of the learned method (default: the bundled one), e.g. to time an earlier model on the same machine")
    args = ap.parse_args()
    from stlie.evaluation.robot_sweep import SweepSpec, machine, parse_latencies, run_sweep

    spec = SweepSpec(latencies_ms=parse_latencies(args.latencies), methods=args.methods.split(","), robot=args.robot,
                     duration_s=args.duration, workers=args.workers, checkpoint=args.checkpoint)
    ref_before = reference_work_s()
    cpu0 = _cpu_s()
    t0 = time.perf_counter()
    results = run_sweep(spec, progress=sys.stderr.isatty())
    wall = time.perf_counter() - t0
    cpu = _cpu_s() - cpu0
    ref_after = reference_work_s()
    if args.report:
        from stlie.evaluation.sweep_report import write_report

        write_report(results, Path(args.report))
    pipelines = len(results["methods"])
    row = {"robot": args.robot, "control_rate_hz": results["control_rate_hz"], "motion_s": args.duration, "latencies": len(spec.latencies_ms),
           "methods_asked": len(spec.methods), "pipelines_per_run": pipelines, "workers": args.workers, "wall_s": round(wall, 1),
           "cpu_s": round(cpu, 1),
           "target_s": 120.0, "simulated_arm_s_per_wall_s": round(args.duration * len(spec.latencies_ms) * pipelines / wall, 1),
           "reference_work_s": round((ref_before + ref_after) / 2, 3), "machine": machine()}
    print("| " + " | ".join(row) + " |")
    print("|" + "---|" * len(row))
    print("| " + " | ".join(str(v) for v in row.values()) + " |")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(row, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
