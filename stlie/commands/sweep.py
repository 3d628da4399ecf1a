"""Latency sweep in robot space: error against latency for each method, as a report with figures.

Runs the live loop's own code on a simulated clock (link delay, jitter and loss, history,
predictor, sampling, retargeting, safety, the MuJoCo arm) for every source, latency and
method, and scores the arm against the true pose; see ``stlie.evaluation.robot_sweep``.
Writes <out>/results.json, report.md, report.html (self-contained) and the PNG figures.
Works without the dataset (the bundled generated motion); ``--forecast-only`` scores the
forecasts alone, without an arm (it needs the dataset unless --source is given).

Examples::

    teleop sweep --out reports/sweep
    teleop sweep --source ../shared/data/cmu_mocap_expmap/train/walking --latencies 0:1000:100 --robot ur5e --out reports/cmu
    teleop sweep --methods none,damped_velocity,dctmlp,sthrn --latencies 100,200,400 --workers 2 --out reports/quick
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--source", nargs="+", action="extend", help="recordings or folders of them (.npz, assembly or CMU .txt[.gz]); default: bundled motion")
    p.add_argument("--latencies", default="0:1000:100", help="one-way latencies in ms: start:stop:step (inclusive) or a comma list")
    p.add_argument("--methods", default="none,constant_velocity,dctmlp", help="comma-separated methods; 'none' and 'oracle' are always added")
    p.add_argument("--robot", default="sim", help="robot config with a MuJoCo model (sim, sim_so101, ur5e, so101, koch, ...) or a YAML path")
    p.add_argument("--jitter", type=float, default=0.01, help="std of the link delay, s")
    p.add_argument("--loss", type=float, default=0.0, help="packet loss probability")
    p.add_argument("--seed", type=int, default=0, help="seed of the link's jitter and loss")
    p.add_argument("--duration", type=float, default=60.0, help="at most this many seconds of each recording")
    p.add_argument("--workers", type=int, help="parallel processes over sources and latencies (default: one per CPU core this "
                                               "process may use, never more than there are lockstep groups to run)")
    p.add_argument("--checkpoint", help="checkpoint of the learned method of its kind (default: the bundled ones)")
    p.add_argument("--source-rate", type=float, default=30.0, help="frame rate of an assembly recording (not stated upstream)")
    p.add_argument("--video", action="store_true", help="also render an MP4 of the compensated, uncompensated and ideal arms side by side")
    p.add_argument("--out", default="reports/sweep", help="output folder")
    p.add_argument("--forecast-only", action="store_true", help="score the forecasts alone, without an arm (the old offline sweep)")
    p.add_argument("--lead", type=float, default=0.02, help="--forecast-only: robot actuation lead added to every latency, s")
    p.add_argument("--config", default="configs/models/arm_sthrn.yaml", help="--forecast-only without --source: training config whose validation split to use")
    p.add_argument("--data", help="--forecast-only: recorded-motion folder")


def available_cores() -> int:
    """CPU cores this process may run on (its affinity where the OS tells it, else the machine's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # macOS, Windows
        return max(1, os.cpu_count() or 1)


def main(args: argparse.Namespace) -> int:
    from stlie.errors import ConfigError
    from stlie.evaluation.robot_sweep import SweepSpec, expand_sources, parse_latencies, run_sweep
    from stlie.evaluation.sweep_report import headline, write_report
    from stlie.models.registry import parse_methods

    latencies = parse_latencies(args.latencies)  # every bad argument fails here, before any work
    methods = parse_methods(args.methods, allow_truth=True)
    if args.workers is None:
        args.workers = available_cores()
    if args.workers < 1:
        raise ConfigError(f"--workers {args.workers}: need at least 1")
    if args.forecast_only:
        from stlie.evaluation import forecast_sweep

        return forecast_sweep.run(args, methods, latencies)
    spec = SweepSpec(sources=expand_sources(args.source), latencies_ms=latencies, methods=methods, robot=args.robot, jitter_s=args.jitter,
                     loss=args.loss, seed=args.seed, duration_s=args.duration, source_rate=args.source_rate, checkpoint=args.checkpoint,
                     workers=args.workers)
    if args.video:
        from stlie.evaluation.arm_video import check_video

        check_video()  # no GL or no encoder: said before the sweep, not after
    results = run_sweep(spec)
    out = Path(args.out)
    files = write_report(results, out)
    if args.video:
        files.append(_video(results, spec, out / "arms.mp4"))
    header, rows = headline(results)
    print(" | ".join(header))
    for r in rows:
        print(" | ".join(r))
    for f in results.get("faults", []):
        print(f"fault: {f}")
    print(f"{results['elapsed_s']:.0f} s; wrote " + ", ".join(str(f) for f in files))
    return 1 if results.get("faults") else 0


def _video(results: dict, spec, path: Path) -> str:
    """The compensated arm, the uncompensated arm and the ideal pose side by side, at the hand-path figure's latency."""
    from robots.config import load_robot_config
    from stlie.evaluation.arm_video import render_arms
    from stlie.models.registry import DEFAULT_METHOD

    s = results["series"]
    q = s["video_q"]
    shown = [m for m in q if m not in ("ideal", "none", "oracle")]
    method = DEFAULT_METHOD if DEFAULT_METHOD in shown else (shown[0] if shown else "oracle")
    cfg = load_robot_config(spec.robot)
    tracks = {k: q[k] for k in ("ideal", "none", method) if k in q}
    labels = {method: f"{results['method_labels'].get(method, method)} (compensated, {s['latency_ms']:.0f} ms)"}
    return render_arms(cfg.model, cfg.joint_names, s["video_t"], tracks, path, labels=labels)
