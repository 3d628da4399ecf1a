"""Soak the live loop: a long demo run on the sim robot over a lossy, jittery, reordering link.

    python benchmarks/soak.py [--minutes 10] [--method none|dctmlp|...] [--latency 0.2] [--jitter 0.015]
                              [--loss 0.05] [--compare] [--out runs/bench/soak.json]

Generates ``--minutes`` of operator motion (stlie.data.generated_motion.generate, one seed, no loop seam)
into a temporary .npz and plays it through :class:`stlie.runtime.session.Session` in demo mode:
real UDP through the link emulator at the sim's 200 Hz. Reordering comes from the jitter: with a
50 Hz stream (20 ms apart) and normal jitter of std 15 ms, about one frame in six overtakes the
one before (RunOptions has no reordering setting; the frames the robot saw late are reported).

Reports deadline misses (loop overruns), the worst tick (longest period, longest compute), the
main process's memory growth (VmRSS sampled every ``--sample-s`` seconds; growth = last sample
minus the first one after ``--settle-s`` of the run), the safety layer's counters, predictor
restarts, rejected forecasts and the forecast and tracking errors. Prints a table; writes JSON.
Timing figures depend on the machine and its load: both are recorded.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from stlie.data.generated_motion import generate, save_npz  # noqa: E402
from stlie.runtime.session import RunOptions, Session  # noqa: E402


def rss_mb() -> float:
    """This process's resident set size (MB) from /proc/self/status, or ru_maxrss where there is no /proc."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # a peak, not the current size


class Sampler:
    """Samples RSS (and the arms' safety states) every ``period_s`` on its own thread, stamped in
    seconds since the run's start (Session.start, when the control loop's clock begins)."""

    def __init__(self, session: Session, period_s: float) -> None:
        self.session, self.period_s = session, period_s
        self.samples: list[tuple[float, float]] = []  #: (s since start, RSS MB); negative: before the loop
        self.states: list[tuple[float, dict[str, str]]] = []
        self._t0 = time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="soak-sampler", daemon=True)

    def __enter__(self) -> "Sampler":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._sample()

    def _sample(self) -> None:
        start = self.session.start
        t = time.monotonic() - (start if start is not None else self._t0 + 1e6)
        self.samples.append((t, rss_mb()))
        self.states.append((t, {p.name: p.safety.state.value for p in self.session.pipelines}))

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self._sample()


def memory_growth(samples: list[tuple[float, float]], settle_s: float) -> dict:
    """Growth = last RSS minus the first sample taken at or after ``settle_s`` into the run."""
    after = [(t, m) for t, m in samples if t >= settle_s]
    if len(after) < 2:
        return {"baseline_mb": None, "last_mb": samples[-1][1] if samples else None, "growth_mb": None,
                "growth_mb_per_hour": None, "note": f"no two samples after {settle_s:g} s: run longer or settle sooner"}
    (t0, m0), (t1, m1) = after[0], after[-1]
    return {"baseline_mb": m0, "baseline_at_s": t0, "last_mb": m1, "last_at_s": t1, "growth_mb": m1 - m0,
            "growth_mb_per_hour": (m1 - m0) / (t1 - t0) * 3600.0 if t1 > t0 else None,
            "peak_mb": max(m for _, m in samples)}


def soak(minutes: float = 10.0, method: str = "none", latency: float = 0.2, jitter: float = 0.015, loss: float = 0.05,
         compare: bool = False, seed: int = 0, sample_s: float = 5.0, settle_s: float = 60.0, progress: bool = True) -> dict:
    """Run the loop for ``minutes`` and return the soak report (see the module docstring)."""
    duration = minutes * 60.0
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        # a few seconds more motion than the run, so the duration is not cut to the recording
        source = save_npz(generate(duration + 5.0, seed=1000 + seed), Path(tmp) / "soak_motion.npz")
        opts = RunOptions(robot="sim", method=method, latency=latency, jitter=jitter, loss=loss, source=str(source),
                          duration=duration, compare=compare, seed=seed, progress=progress)
        session = Session(opts)
        wall = time.monotonic()
        with Sampler(session, sample_s) as sampler:
            summary = session.run()
        wall = time.monotonic() - wall
    link = summary.get("link", {})
    emulator = (session.world_stats or {}).get("emulator", {}).get("forward", {})
    arms = {}
    for p in session.pipelines:
        e = summary[p.name]
        ticks = max(summary["loop"].get("ticks", 0), 1)
        arms[p.name] = {
            "tracking_share": p.tracking_ticks / ticks, "scored_s": e.get("scored_s"), "final_state": e["state"],
            "safety": e["safety"], "state_changes": len(p.safety.events), "predictor_restarts": e["predictor_restarts"],
            "rejected_forecasts": e["forecast_errors"], "fallbacks": e["fallbacks"], "predictions": e["predictions"],
            "predict_p99_ms": e["predict_p99_ms"], "ee_rms_mm": e.get("ee_rms_mm"), "ee_p95_mm": e.get("ee_p95_mm"),
            "forecast_wrist_rms_mm": e.get("forecast_wrist_rms_mm"), "forecast_wrist_p95_mm": e.get("forecast_wrist_p95_mm")}
    loop = summary.get("loop", {})
    return {
        "config": {"minutes": minutes, "method": method, "latency_s": latency, "jitter_s": jitter, "loss": loss,
                   "compare": compare, "seed": seed, "rate_hz": summary["control_rate_hz"], "sample_s": sample_s,
                   "settle_s": settle_s},
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
                    "load_before": load_before, "load_after": os.getloadavg()},
        "wall_s": wall,
        "loop": {"ticks": loop.get("ticks"), "deadline_misses": loop.get("overruns"),
                 "miss_share": (loop.get("overruns", 0) / (loop.get("ticks", 0) + loop.get("overruns", 0))) if loop.get("ticks") else None,
                 "worst_period_ms": loop.get("period_max_ms"), "period_p99_ms": loop.get("period_p99_ms"),
                 "worst_compute_ms": loop.get("compute_max_ms"), "compute_p99_ms": loop.get("compute_p99_ms")},
        "memory": memory_growth(sampler.samples, settle_s),
        "rss_samples": sampler.samples,
        "link": {"accepted": link.get("accepted"), "dropped": link.get("dropped"), "late_accepted": link.get("late", 0),
                 "out_of_order_dropped": link.get("drop_out_of_order", 0),
                 "drops": {k[5:]: v for k, v in link.items() if k.startswith("drop_") and v},
                 "emulator_forward": emulator},
        "latency_estimate_ms": summary.get("latency_estimate_ms"),
        "arms": arms, "problems": summary.get("problems", []), "fault": summary.get("fault"), "notes": summary.get("notes", []),
    }


def table(r: dict) -> str:
    c, m, lp, mem, ln = r["config"], r["machine"], r["loop"], r["memory"], r["link"]
    fmt = lambda v, f="{:.1f}": "-" if v is None else f.format(v)  # noqa: E731
    em = ln["emulator_forward"]
    lines = [f"soak: {c['minutes']:g} min at {c['rate_hz']:.0f} Hz, method {c['method']}, link {c['latency_s'] * 1000:.0f} ms "
             f"+- {c['jitter_s'] * 1000:.0f} ms (normal), loss {c['loss']:.0%}; {m['cpus']} CPUs, load "
             f"{m['load_before'][0]:.1f} before / {m['load_after'][0]:.1f} after",
             f"{'item':44s} value",
             f"{'control ticks':44s} {lp['ticks']}",
             f"{'deadline misses (overruns)':44s} {lp['deadline_misses']} ({fmt(lp['miss_share'] and 100 * lp['miss_share'], '{:.2f}')}%)",
             f"{'worst tick: period / compute':44s} {fmt(lp['worst_period_ms'])} / {fmt(lp['worst_compute_ms'])} ms "
             f"(p99 {fmt(lp['period_p99_ms'], '{:.2f}')} / {fmt(lp['compute_p99_ms'], '{:.2f}')} ms)",
             f"{'main RSS after settle -> last':44s} {fmt(mem['baseline_mb'])} -> {fmt(mem['last_mb'])} MB "
             f"(growth {fmt(mem['growth_mb'], '{:+.2f}')} MB, {fmt(mem['growth_mb_per_hour'], '{:+.1f}')} MB/h)",
             f"{'operator frames / lost on the link':44s} {em.get('received', '-')} / {em.get('lost', '-')}",
             f"{'frames accepted / late (reordered)':44s} {ln['accepted']} / {ln['late_accepted']} "
             f"(+{ln['out_of_order_dropped']} too far out of order)",
             f"{'latency estimate (median)':44s} {fmt(r['latency_estimate_ms'], '{:.0f}')} ms"]
    for name, a in r["arms"].items():
        s = a["safety"]
        lines += [f"{name + ': tracking share / final state':44s} {100 * a['tracking_share']:.1f}% / {a['final_state']}",
                  f"{name + ': safety interventions':44s} " + ", ".join(f"{k} {v}" for k, v in s.items() if v) + (" (none)" if not any(s.values()) else ""),
                  f"{name + ': predictor restarts':44s} {a['predictor_restarts']}",
                  f"{name + ': rejected forecasts':44s} {a['rejected_forecasts']} (of {a['predictions']} predictions)",
                  f"{name + ': forecast wrist error':44s} RMS {fmt(a['forecast_wrist_rms_mm'])} mm, p95 {fmt(a['forecast_wrist_p95_mm'])} mm",
                  f"{name + ': end-effector error':44s} RMS {fmt(a['ee_rms_mm'])} mm, p95 {fmt(a['ee_p95_mm'])} mm"]
    lines += [f"PROBLEM: {p}" for p in r["problems"]] + [f"note: {n}" for n in r["notes"]]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--method", default="none", help="forecasting method (stlie.models.registry), e.g. none or dctmlp")
    ap.add_argument("--latency", type=float, default=0.2, help="emulated one-way delay, s")
    ap.add_argument("--jitter", type=float, default=0.015, help="std of the emulated delay, s (reorders frames 20 ms apart)")
    ap.add_argument("--loss", type=float, default=0.05)
    ap.add_argument("--compare", action="store_true", help="also run the uncompensated twin arm")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sample-s", type=float, default=5.0, help="RSS sampling period, s")
    ap.add_argument("--settle-s", type=float, default=60.0, help="memory growth is measured from this far into the run")
    ap.add_argument("--out", default="runs/bench/soak.json")
    args = ap.parse_args()
    r = soak(args.minutes, args.method, args.latency, args.jitter, args.loss, args.compare, args.seed, args.sample_s,
             args.settle_s, progress=True)
    print(table(r))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(r, indent=2, default=float))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
