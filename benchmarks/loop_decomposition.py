"""Where the live loop's end-effector error comes from: the forecast itself, or the arm following it.

Runs the live loop's code on a simulated clock (``SimulatedSession``, as ``teleop sweep``) with
a per-tick log, then splits each method's end-effector error (against where the true pose puts
the same arm) into two parts, both in robot space:

- **target**: the end effector of the joint target the pipeline hands the safety layer, against
  the ideal at the instant it was sampled for (now + actuation lead): the forecast's error after
  retargeting, what a perfect arm would show;
- **tracking**: the arm's end effector against that target: what the arm's speed and
  acceleration limits (and the safety layer's approach) add.

Speeds are RMS over ticks of the target's and the arm's end-effector speed (m/s): a forecast
that jumps between successive forecasts shows as a target far faster than the true motion.

    python benchmarks/loop_decomposition.py --source $STLIE_DATA/cmu_mocap_expmap/train/directing_traffic/directing_traffic_4.txt.gz
    python benchmarks/loop_decomposition.py --latency 0.2 --methods none,dctmlp,oracle --out runs/bench/loop_decomposition.json
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import tempfile
from pathlib import Path

import numpy as np


def decompose(source: str | None, latency_s: float, methods: list[str], robot: str, duration_s: float, jitter_s: float,
              seed: int, checkpoint: str | None = None) -> list[dict]:
    from robots.safety import SafetyState
    from stlie.runtime.session import RunOptions
    from stlie.runtime.simulated import SimulatedSession

    with tempfile.TemporaryDirectory() as tmp:
        log = str(Path(tmp) / "ticks.csv")
        opts = RunOptions(robot=robot, method="none", latency=latency_s, jitter=jitter_s, loss=0.0, source=source,
                          duration=duration_s, compare=False, progress=False, seed=seed, strict=False, log=log,
                          checkpoint=checkpoint)
        session = SimulatedSession(opts, methods=methods)
        summary = session.run()
        with open(log, newline="") as fh:
            rows = list(csv.reader(fh))
    head, body = rows[0], rows[1:]
    col = {name: k for k, name in enumerate(head)}
    states = {name for name in head if name.endswith("_state")}
    numeric = [k for k, name in enumerate(head) if name not in states]
    data = np.full((len(body), len(head)), np.nan)
    data[:, numeric] = np.array([[float(r[k]) if r[k] else np.nan for k in numeric] for r in body])
    t = data[:, col["t"]]
    n = len(session.cfg.joint_names)
    fk, ref, dt = session._fk, session.scorer.reference, 1.0 / session.rate
    out = []
    for m in methods:
        s = summary[m]
        start = (s.get("first_tracking_s") or 0.0) + session.opts.warmup_s
        target = data[:, [col[f"{m}_target{j}"] for j in range(n)]]
        q = data[:, [col[f"{m}_q{j}"] for j in range(n)]]
        t_sample = data[:, col[f"{m}_sample_t"]]
        tracking = np.array([r[col[f"{m}_state"]] == SafetyState.TRACKING.value for r in body])
        keep = np.flatnonzero((t >= start) & tracking & np.isfinite(target).all(axis=1) & np.isfinite(t_sample))
        ee_t = np.array([fk(x) for x in target[keep]])
        ee_q = np.array([fk(x) for x in q[keep]])
        ideal_now, ideal_sample, ok = [], [], []
        for i in keep:
            a, b = ref(t[i]), ref(t_sample[i])
            ok.append(a is not None and b is not None)
            ideal_now.append(fk(a) if a is not None else np.full(3, np.nan))
            ideal_sample.append(fk(b) if b is not None else np.full(3, np.nan))
        ok = np.asarray(ok)
        ideal_now, ideal_sample = np.asarray(ideal_now)[ok], np.asarray(ideal_sample)[ok]
        rms = lambda d: float(np.sqrt(np.mean(np.sum(d * d, axis=1))) * 1000.0)  # noqa: E731  m -> mm
        contiguous = np.diff(keep) == 1
        speed = lambda p: float(np.sqrt(np.mean(np.sum(np.diff(p, axis=0)[contiguous] ** 2, axis=1))) / dt)  # noqa: E731
        out.append({"source": session.rec.name, "latency_ms": latency_s * 1000.0, "method": m, "ticks": int(ok.sum()),
                    "ee_rms_mm": rms(ee_q[ok] - ideal_now), "target_rms_mm": rms(ee_t[ok] - ideal_sample),
                    "tracking_rms_mm": rms(ee_q[ok] - ee_t[ok]), "target_speed_mps": speed(ee_t), "arm_speed_mps": speed(ee_q),
                    "summary_ee_rms_mm": s.get("ee_rms_mm")})
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", nargs="*", default=[None], help="recordings (default: the bundled motion)")
    ap.add_argument("--latency", type=float, default=0.2, help="one-way latency, s")
    ap.add_argument("--methods", default="none,dctmlp,oracle")
    ap.add_argument("--robot", default="sim")
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--jitter", type=float, default=0.01)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--checkpoint", help="checkpoint of the learned method (default: the bundled one)")
    ap.add_argument("--out", default="runs/bench/loop_decomposition.json")
    args = ap.parse_args()
    rows = []
    for source in args.source:
        rows += decompose(source, args.latency, args.methods.split(","), args.robot, args.duration, args.jitter, args.seed, args.checkpoint)
    keys = ["source", "latency_ms", "method", "ee_rms_mm", "target_rms_mm", "tracking_rms_mm", "target_speed_mps", "arm_speed_mps"]
    print("| " + " | ".join(keys) + " |")
    print("|" + "---|" * len(keys))
    for r in rows:
        print("| " + " | ".join(f"{r[k]:.1f}" if isinstance(r[k], float) and k.endswith("mm") else
                                 f"{r[k]:.2f}" if isinstance(r[k], float) else str(r[k]) for k in keys) + " |")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
