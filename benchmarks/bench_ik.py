"""IK retargeting speed: time per call of IKRetargeter (mink + daqp) on the shipped arms.

    python benchmarks/bench_ik.py --out runs/bench_ik.json [--calls 2000]

Streams a smooth wrist path (a 0.15 m figure-eight at 1 Hz, 200 Hz samples) through
``retarget`` (warm start, a few iterations per call) and also times cold solves
(first call after a reset). "warm" is wall time per call; "warm_cpu" is the
thread's CPU time, which stays meaningful on shared, loaded cores. Prints a
table and writes the numbers as JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import time
from pathlib import Path

import mink
import mujoco
import numpy as np

from robots.config import RobotConfig, load_robot_config
from robots.retarget_ik import IKRetargeter
from sim.mujoco_arm import MujocoArm


def so101_ik_config() -> RobotConfig:
    """The SO-101 sim arm, switched to IK retargeting (its YAML uses the joint map)."""
    cfg = load_robot_config("sim_so101")
    r = dataclasses.replace(cfg.retarget, mode="ik", workspace_scale=0.5, workspace_center=[0.3, 0.0, 0.2],
                            workspace_min=[0.15, -0.2, 0.05], workspace_max=[0.4, 0.2, 0.35])
    return dataclasses.replace(cfg, retarget=r)


def wrist_path(cfg: RobotConfig, n: int, rate: float = 200.0) -> list[dict[str, np.ndarray]]:
    shoulder = np.array([0.0, -0.18, 0.0])
    neutral = np.array(cfg.retarget.neutral_offset)
    out = []
    for k in range(n):
        ph = 2 * np.pi * k / rate
        wrist = shoulder + neutral + 0.15 * np.array([0.3 * np.sin(2 * ph), np.sin(ph), 0.5 * np.sin(2 * ph)])
        out.append({"shoulder": shoulder, "elbow": shoulder + [0.0, 0.0, -0.28], "wrist": wrist})
    return out


def stats(us: np.ndarray) -> dict[str, float]:
    return {"p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99)),
            "mean_us": float(us.mean()), "max_us": float(us.max()), "n": int(us.size)}


def bench(cfg: RobotConfig, calls: int, cold: int) -> dict[str, object]:
    ik = IKRetargeter(cfg)
    arm = MujocoArm(cfg.model)
    path = wrist_path(cfg, calls)
    ik.retarget(path[0])  # the cold first call is timed separately below
    warm, warm_cpu, errors = [], [], []
    for kp in path:
        c0, t0 = time.thread_time(), time.perf_counter()
        q = ik.retarget(kp)
        warm.append(time.perf_counter() - t0)
        warm_cpu.append(time.thread_time() - c0)  # excludes time the OS ran someone else (shared cores)
        errors.append(np.linalg.norm(arm.fk(q) - ik.last_target))
    rng = np.random.default_rng(0)
    lo, hi = np.array(cfg.retarget.workspace_min), np.array(cfg.retarget.workspace_max)
    cold_t = []
    for _ in range(cold):
        ik.reset()
        target = rng.uniform(lo, hi)
        t0 = time.perf_counter()
        ik.solve(target)
        cold_t.append(time.perf_counter() - t0)
    return {
        "robot": cfg.name, "model": cfg.model, "iterations_per_call": ik.iterations,
        "cold_iterations": ik.cold_iterations,
        "warm": stats(np.array(warm) * 1e6), "warm_cpu": stats(np.array(warm_cpu) * 1e6),
        "cold": stats(np.array(cold_t) * 1e6),
        "tracking_error_mm": {"p50": float(np.percentile(errors, 50) * 1e3),
                              "p99": float(np.percentile(errors, 99) * 1e3)},
    }


def _loadavg() -> float | None:
    try:
        return float(Path("/proc/loadavg").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="JSON file to write")
    ap.add_argument("--calls", type=int, default=2000, help="warm calls per robot")
    ap.add_argument("--cold", type=int, default=50, help="cold solves per robot")
    args = ap.parse_args()
    rows = [bench(load_robot_config("sim"), args.calls, args.cold), bench(so101_ik_config(), args.calls, args.cold)]
    print(f"{'robot':<10} {'mode':<9} {'iters':>5} {'p50 us':>8} {'p99 us':>8} {'max us':>8} {'err p50 mm':>10} {'err p99 mm':>10}")
    for r in rows:
        for mode in ("warm", "warm_cpu", "cold"):
            s = r[mode]
            iters = r["cold_iterations"] if mode == "cold" else r["iterations_per_call"]
            err = r["tracking_error_mm"] if mode == "warm" else {"p50": float("nan"), "p99": float("nan")}
            print(f"{r['robot']:<10} {mode:<9} {iters:>5} {s['p50_us']:>8.0f} {s['p99_us']:>8.0f} {s['max_us']:>8.0f} "
                  f"{err['p50']:>10.3f} {err['p99']:>10.3f}")
    result = {
        "benchmark": "ik_retarget", "results": rows, "loadavg_1min": _loadavg(),
        "env": {"python": platform.python_version(), "machine": platform.machine(), "mujoco": mujoco.__version__,
                "mink": getattr(mink, "__version__", "unknown"), "numpy": np.__version__},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
