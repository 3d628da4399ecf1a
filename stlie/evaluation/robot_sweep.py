"""Latency sweep in robot space: the live loop's own code on a simulated clock, per source, latency and method.

For every source: the scoring reference (IK of every recording frame) and the floor run (the
arm driven by the recording itself at zero latency, under the same limits); for every latency,
one :class:`~stlie.runtime.simulated.SimulatedSession` runs every method side by side on the
same received stream, scored against the reference and the floor arm. The floor and all the
latencies of a source run in lockstep (``run_together``: one safety step a tick for every arm),
in as many groups of latencies as it takes to keep the workers busy. Forecasts are shared
between the latencies of one source (same seed: same windows, only the horizon differs); a
source split over several groups has them computed first, a share by each worker, and handed
to every group.

Efficiency = (none - method) / (none - floor) on end-effector RMS: the share of the latency
error a method removes (1 = all of it, 0 = none, negative = it makes things worse).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stlie.errors import ConfigError, DataError

#: the summary keys a sweep reports per method, as lists over latencies
METRICS = ("ee_rms_mm", "ee_rms_ci95_mm", "ee_p95_mm", "efficiency", "joint_rms_rad", "jerk", "forecast_wrist_rms_mm",
           "ee_vs_floor_rms_mm", "scored_s")
#: results.json metric -> its key in a run's summary (efficiency is computed here, from the summaries)
SUMMARY_KEY = {**{m: m for m in METRICS if m != "efficiency"}, "jerk": "jerk_rms"}
RECORDING_SUFFIXES = (".npz", ".txt", ".txt.gz")


@dataclass
class SweepSpec:
    sources: list[str | None] = field(default_factory=lambda: [None])  #: files (None: the bundled motion)
    latencies_ms: list[float] = field(default_factory=lambda: [float(x) for x in range(0, 1001, 100)])
    methods: list[str] = field(default_factory=lambda: ["none", "constant_velocity", "dctmlp"])
    robot: str = "sim"
    jitter_s: float = 0.01
    loss: float = 0.0
    seed: int = 0
    duration_s: float = 60.0  #: at most this much of each recording
    source_rate: float = 30.0
    checkpoint: str | None = None
    workers: int = 1
    timeseries_latency_ms: float | None = None  #: latency of the hand-path figure (default: nearest 200 ms)


def parse_latencies(text: str) -> list[float]:
    """'start:stop:step' (inclusive, ms) or a comma list -> sorted unique latencies in ms."""
    text = str(text).strip()
    usage = f"--latencies {text!r}: give start:stop:step in ms (e.g. 0:1000:50) or a comma list (e.g. 50,100,200)"
    try:
        parts = [float(x) for x in (text.split(":") if ":" in text else text.split(",")) if x.strip()]
    except ValueError:
        raise ConfigError(usage) from None
    if ":" in text:
        if len(parts) != 3:
            raise ConfigError(usage)
        a, b, step = parts
        if step <= 0:
            raise ConfigError(f"--latencies {text}: the step must be positive")
        values = list(np.arange(a, b + step * 1e-6, step)) if b >= a else []
    else:
        values = parts
    if not values:
        raise ConfigError(f"--latencies {text!r} gives no latency; check start <= stop")
    if any(not np.isfinite(v) or v < 0 or v > 5000 for v in values):
        raise ConfigError(f"--latencies {text!r}: latencies must lie in 0..5000 ms")
    return sorted({round(float(v), 6) for v in values})


def expand_sources(items: list[str] | None) -> list[str | None]:
    """Files and folders (every recording inside, sorted) -> files; none -> the bundled motion."""
    if not items:
        return [None]
    out: list[str | None] = []
    for item in items:
        if item == "bundled":
            out.append(None)
            continue
        p = Path(item)
        if p.is_dir():
            found = sorted(f for f in p.rglob("*") if f.is_file() and f.name.endswith(RECORDING_SUFFIXES))
            if not found:
                raise DataError(f"--source {p}: the folder holds no recording (.npz, .txt, .txt.gz)")
            out += [str(f) for f in found]
        elif p.is_file():
            out.append(str(p))
        else:
            raise DataError(f"--source {p} does not exist; pass recording files or folders of them, or omit --source for the bundled motion")
    return out


def _options(spec: SweepSpec, source: str | None, latency_s: float, duration: float):
    from stlie.runtime.session import RunOptions

    return RunOptions(robot=spec.robot, method="none", checkpoint=spec.checkpoint, latency=latency_s, jitter=spec.jitter_s,
                      loss=spec.loss, source=source, source_rate=spec.source_rate, duration=duration, compare=False,
                      progress=False, seed=spec.seed, strict=False)


def floor_session(spec: SweepSpec, source: str | None):
    """The source's floor run, not yet run: zero latency, no jitter, the recording itself (its ``reference()`` scores every run)."""
    from stlie.runtime.simulated import SimulatedSession

    opts = _options(spec, source, 0.0, spec.duration_s)
    opts.jitter = 0.0
    return SimulatedSession(opts, methods=[], floor=True, keep_ee=True)


class FloorPath:
    """The floor arm's end effector at a scored tick, read from its scorer as the lockstep run fills it.

    Every session of a group scores on the same clock grid with the same stride, and the floor
    session is drained first each time, so the ticks asked for are already there.
    """

    def __init__(self, floor, rate_hz: float):
        self.kept = floor.scorer.kept
        self.rate = rate_hz
        self.at_tick: dict[int, np.ndarray] = {}
        self.read = 0

    def __call__(self, t: float):
        key = round(t * self.rate)
        while key not in self.at_tick and self.read < len(self.kept):
            tk, _, ees = self.kept[self.read]
            self.at_tick[round(tk * self.rate)] = ees[0]
            self.read += 1
        return self.at_tick.get(key)


_CACHE: dict = {}  #: per worker process: source index -> forecast store (kept for the source being worked on)
_PROGRESS = None  #: per worker process: a queue for (points done) progress, set by the pool's initializer


def run_points(spec: SweepSpec, methods: list[str], src: int, source: str | None, points: list[tuple[float, list[str]]],
               series_latency: float | None, forecasts: dict | None = None, progress=None) -> dict:
    """Each (latency, its methods) of ``points`` on one source, in lockstep with the source's floor arm.

    Returns ``{"name", "duration_s", "floor": the floor run's summary, "points": latency -> the
    methods' summaries}``. ``series_latency`` (one of them, run with every method, or None) also keeps
    its hand paths and joints for the figures. ``progress(points)`` is told the share of the points
    done, now and then. ``methods`` is the sweep's list, the order of the series' paths.
    ``forecasts``: the source's forecasts computed beforehand (:func:`forecast_share`), for these runs to find.
    """
    from stlie.runtime.simulated import SimulatedSession, run_together

    if src not in _CACHE:
        _CACHE.clear()
        _CACHE[src] = {}
    if forecasts:
        _CACHE[src].update(forecasts)
    floor = floor_session(spec, source)
    duration = floor.opts.duration  # cut to the recording
    reference = floor.reference()
    sessions = []
    latencies_ms = [lat for lat, _ in points]
    for lat, at in points:
        keep = lat == series_latency
        sessions.append(SimulatedSession(_options(spec, source, lat / 1000.0, duration), methods=at,
                                         reference=reference, forecast_cache=_CACHE[src], keep_ee=keep, record_joints=keep))
    ticks = (duration + floor.opts.preroll_s + 0.5) * floor.rate
    on_tick = None
    if progress is not None:
        weight = _weight(points, methods)

        def on_tick(tick: int) -> None:
            progress(weight * min(tick / ticks, 1.0))

    # Computed at the longest horizon any of them asks for from the first request on, each window's
    # forecast serves every latency (the shorter ones ask first in lockstep); a longer request still recomputes.
    reach_s = forecast_reach(spec, latencies_ms)

    def hook(sessions_built):  # the floor session's scorer exists once it is built
        path = FloorPath(floor, floor.rate)
        for s in sessions_built[1:]:
            s.scorer.floor_ee = path
            for p in s.pipelines:
                p.runner.forecaster.expect_reach(p.runner, reach_s)

    summaries = run_together([floor] + sessions, on_tick, on_built=hook)
    out = {"name": floor.rec.name, "duration_s": duration, "floor": summaries[0]["floor"], "points": {}}
    for lat, s, summary in zip(latencies_ms, sessions, summaries[1:]):
        point = out["points"][lat] = {"methods": {m: summary[m] for m in s.methods}, "fault": summary.get("fault")}
        if lat == series_latency:
            kept = s.scorer.kept
            point["series"] = {
                "t": np.array([k[0] for k in kept]),
                "ideal": np.stack([k[1] if k[1] is not None else np.full(3, np.nan) for k in kept]),
                "ee": {m: np.stack([k[2][i] for k in kept]) for i, m in enumerate(methods)},
                "video_t": np.asarray(s.recorder.t), "video_q": s.recorder.tracks()}
    return out


def forecast_reach(spec: SweepSpec, latencies_ms: list[float]) -> float:
    """How old (s) the newest frame is at most when a run at one of ``latencies_ms`` forecasts:
    the longest latency, 3 sigma of jitter, two frame intervals of age."""
    return max(latencies_ms) / 1000.0 + 3.0 * spec.jitter_s + 2.0 / spec.source_rate


def forecast_share(spec: SweepSpec, methods: list[str], source: str | None, share: int, shares: int, progress=None) -> dict:
    """Share ``share`` of ``shares`` of a source's forecasts, every method's, for the sweep's groups of that source to share.

    Played at the sweep's longest latency: where the jitter is never clipped at zero the arrival
    order, so every window, is the same at every latency.
    """
    from stlie.runtime.simulated import SimulatedSession, precompute_forecasts

    session = SimulatedSession(_options(spec, source, max(spec.latencies_ms) / 1000.0, spec.duration_s), methods=methods,
                               forecast_cache={})
    ahead = (max(spec.latencies_ms) - min(spec.latencies_ms)) / 1000.0
    return precompute_forecasts(session, forecast_reach(spec, spec.latencies_ms), share, shares, ahead, on_frame=progress)


def _weight(points: list[tuple[float, list[str]]], methods: list[str]) -> float:
    """How many whole (every method) latency points ``points`` make, for the progress bar."""
    return sum(len(at) for _, at in points) / len(methods)


#: the part of a source's progress its forecasts computed beforehand count for (about their share of the time)
_SHARE_PROGRESS = 0.1


def _task(args):
    """In a worker: ``fn(*fn_args, progress=...)``, its progress sent to the parent as (task id, ``scale`` * reported)."""
    task_id, fn, fn_args, scale = args
    report = None
    if _PROGRESS is not None:
        def report(done: float) -> None:
            _PROGRESS.put((task_id, scale * done))
    return fn(*fn_args, progress=report)


class _Runner:
    """Calls (fn, args, progress scale, progress when done) run on a worker pool (``pool``) or here, results in order.

    Call ``k`` of a run reports ``scale * done`` to ``advance(first + k, ...)`` as it goes, and its
    full share when it ends.
    """

    def __init__(self, advance):
        self.advance = advance
        self.pool = self.queue = None
        self.first = 0  #: the progress slot of the next run's first call

    def run(self, calls: list) -> list:
        ids = list(range(self.first, self.first + len(calls)))
        self.first += len(calls)
        if self.pool is None:
            out = []
            for k, (fn, args, scale, total) in zip(ids, calls):
                out.append(fn(*args, progress=lambda done, k=k, scale=scale: self.advance(k, scale * done)))
                self.advance(k, total)
            return out
        pending = {k: self.pool.apply_async(_task, ((k, fn, args, scale),)) for k, (fn, args, scale, _) in zip(ids, calls)}
        out = {}
        while pending:
            try:
                self.advance(*self.queue.get(timeout=0.2))
            except Exception:  # queue.Empty: nothing reported in the last 0.2 s
                pass
            for k in [k for k, r in pending.items() if r.ready()]:
                out[k] = pending.pop(k).get()
                self.advance(k, calls[k - ids[0]][3])
        return [out[k] for k in ids]


def sweep_groups(latencies: list[float], methods: list[str], groups: int, whole: float | None = None) -> list[list[tuple[float, list[str]]]]:
    """(latency, methods) points in ``groups`` lockstep groups with as equal a number of arms as can be.

    Whole latencies are dealt round the groups longest first (the longest horizons fill the
    forecast cache); those left over when they do not divide evenly (21 latencies on 2 workers:
    one) are split by method across the groups, so no worker drives more arms than another by a
    whole latency's worth (~5% of a sweep's time).
    ``whole`` (the time-series latency, whose figure needs every method in one run) is never split.
    """
    ordered = sorted(latencies, reverse=True)
    groups = max(1, min(groups, len(ordered)))
    full = len(ordered) // groups * groups
    if whole in ordered[full:] and full:  # trade it for a latency that is dealt whole
        i = ordered.index(whole)
        ordered[i], ordered[full - 1] = ordered[full - 1], ordered[i]
    out = [[(lat, list(methods)) for lat in ordered[g:full:groups]] for g in range(groups)]
    units = [(lat, m) for lat in ordered[full:] for m in methods]
    for g in range(groups):
        for lat, m in units[g * len(units) // groups:(g + 1) * len(units) // groups]:
            if out[g] and out[g][-1][0] == lat:
                out[g][-1][1].append(m)
            else:
                out[g].append((lat, [m]))
    return [g for g in out if g]


def _efficiency(none: float | None, method: float | None, floor: float | None) -> float | None:
    if none is None or method is None or floor is None or none - floor < 1.0:  # under 1 mm of latency error: nothing to remove
        return None
    return (none - method) / (none - floor)


def _combine(values: list, cis: list | None = None) -> tuple[float | None, float | None]:
    v = [x for x in values if x is not None]
    if len(v) != len(values) or not v:
        return None, None
    mean = float(np.mean(v))
    if cis is None or any(c is None for c in cis):
        return mean, None
    return mean, float(np.sqrt(np.sum(np.square(cis)))) / len(cis)


def run_sweep(spec: SweepSpec, progress: bool = True) -> dict:
    """Run the sweep; returns the results.json structure (plus ``series`` arrays for the figures)."""
    from stlie import __version__
    from stlie.models.registry import METHODS, parse_methods
    from stlie.runtime.sources import load_source

    methods = parse_methods(",".join(spec.methods), allow_truth=True)
    for required in ("none", "oracle"):  # efficiency needs none; every report shows the ceiling
        if required not in methods:
            methods = ([required] + methods) if required == "none" else methods + [required]
    from robots.config import load_robot_config

    cfg = load_robot_config(spec.robot)
    if not cfg.model:
        raise ConfigError(f"robot '{cfg.name}' has no MuJoCo model, so it cannot be simulated; pick a robot config with `model:`")
    names = []
    for source in spec.sources:  # unreadable data fails here, before any work
        rec = load_source(source, spec.source_rate)
        names.append(rec.name)
    if len(set(names)) != len(names):
        names = [f"{n} [{i + 1}]" for i, n in enumerate(names)]
    lat_series = spec.timeseries_latency_ms
    if lat_series is None:
        lat_series = min(spec.latencies_ms, key=lambda x: abs(x - 200.0))
    t0 = time.perf_counter()
    workers = max(1, int(spec.workers))
    prepared: dict[int, dict] = {}
    points: dict[tuple[int, float], dict] = {}
    # Lockstep groups: every latency of a source in one group with its floor arm (one safety step
    # a tick for all of them), split only as far as it takes to keep every worker busy.
    per_source = -(-workers // len(spec.sources))
    groups = [(i, s, g) for i, s in enumerate(spec.sources) for g in sweep_groups(spec.latencies_ms, methods, per_source, lat_series)]
    # A source split over several groups has its forecasts computed first, a share by each of as
    # many workers, and handed to every group of it: else each group would compute all of them.
    split = {i: n for i in range(len(spec.sources)) if (n := sum(g[0] == i for g in groups)) > 1}
    share_weight = {i: _SHARE_PROGRESS * len(spec.latencies_ms) / n for i, n in split.items()}
    shares = [(i, s, k, split[i]) for i, s in enumerate(spec.sources) if i in split for k in range(split[i])]
    share_calls = [(forecast_share, (spec, methods, s, k, n), share_weight[i], share_weight[i]) for i, s, k, n in shares]
    workers = min(workers, len(groups))  # a worker per lockstep group at most: more would only wait
    bar = _bar(len(spec.sources) * len(spec.latencies_ms), progress)
    shown = [0.0] * (len(share_calls) + len(groups))

    def advance(k: int, points_done: float) -> None:
        if points_done > shown[k]:
            shown[k] = points_done
            bar.show(sum(shown))

    pool = None
    try:
        runner = _Runner(advance)
        if workers > 1:
            import multiprocessing as mp

            ctx = mp.get_context("spawn")
            runner.queue = ctx.Queue()
            pool = runner.pool = ctx.Pool(workers, initializer=_worker_init, initargs=(runner.queue,))
        stores: dict[int, dict] = {}
        for (i, *_), store in zip(shares, runner.run(share_calls)):
            stores.setdefault(i, {}).update(store)
        rest = {i: 1.0 - _SHARE_PROGRESS if i in split else 1.0 for i in range(len(spec.sources))}  # of the source's progress
        group_calls = [(run_points, (spec, methods, i, s, group, lat_series if i == 0 else None, stores.get(i)), rest[i],
                        rest[i] * _weight(group, methods)) for i, s, group in groups]
        for (i, _, _), out in zip(groups, runner.run(group_calls)):
            prepared.setdefault(i, out)  # every group of a source runs the same floor: the first one's
            for lat, r in out["points"].items():  # a latency split between groups: its methods from each
                have = points.setdefault((i, lat), {"methods": {}, "fault": None})
                have["methods"].update(r["methods"])
                have["fault"] = have["fault"] or r.get("fault")
                if "series" in r:
                    have["series"] = r["series"]
    finally:
        bar.close()
        if pool is not None:
            pool.close()
            pool.join()
    elapsed = time.perf_counter() - t0
    lats = list(spec.latencies_ms)
    per_source: dict = {}
    faults = []
    for i, name in enumerate(names):
        floor = prepared[i]["floor"].get("ee_rms_mm")
        entry: dict = {"floor_ee_rms_mm": floor, "floor_ee_p95_mm": prepared[i]["floor"].get("ee_p95_mm"),
                       "duration_s": prepared[i]["duration_s"], "methods": {}}
        for m in methods:
            rows = [points[(i, lat)]["methods"][m] for lat in lats]
            e: dict = {k: [r.get(key) for r in rows] for k, key in SUMMARY_KEY.items()}
            none_rows = [points[(i, lat)]["methods"]["none"] for lat in lats]
            e["efficiency"] = [_efficiency(n.get("ee_rms_mm"), r.get("ee_rms_mm"), floor) for n, r in zip(none_rows, rows)]
            entry["methods"][m] = e
        per_source[name] = entry
        faults += [f"{name} at {lat:g} ms: {points[(i, lat)]['fault']}" for lat in lats if points[(i, lat)].get("fault")]
    agg: dict = {}
    floors = [per_source[n]["floor_ee_rms_mm"] for n in names]
    floor_mean = _combine(floors)[0]
    for m in methods:
        e: dict = {k: [] for k in METRICS}
        for j in range(len(lats)):
            col = [per_source[n]["methods"][m] for n in names]
            mean, ci = _combine([c["ee_rms_mm"][j] for c in col], [c["ee_rms_ci95_mm"][j] for c in col])
            e["ee_rms_mm"].append(mean)
            e["ee_rms_ci95_mm"].append(ci)
            for k in SUMMARY_KEY:
                if k not in ("ee_rms_mm", "ee_rms_ci95_mm"):
                    e[k].append(_combine([c[k][j] for c in col])[0])
        agg[m] = e
    for m in methods:
        agg[m]["efficiency"] = [_efficiency(n, v, floor_mean) for n, v in zip(agg["none"]["ee_rms_mm"], agg[m]["ee_rms_mm"])]
    series = None
    for (i, lat), r in points.items():
        if "series" in r:
            series = {"source": names[i], "latency_ms": lat, **r["series"]}
    return {
        "version": __version__, "robot": cfg.name, "control_rate_hz": cfg.control_rate_hz, "sources": names,
        "seed": spec.seed, "jitter_ms": spec.jitter_s * 1000.0, "loss": spec.loss, "latencies_ms": lats,
        "method_labels": {m: METHODS[m].label for m in methods}, "methods": agg, "floor_ee_rms_mm": floor_mean,
        "per_source": per_source, "faults": faults, "elapsed_s": elapsed, "workers": workers, "machine": machine(),
        "series": series,
    }


def _worker_init(queue=None) -> None:
    import torch

    global _PROGRESS
    _PROGRESS = queue
    torch.set_num_threads(1)


def machine() -> str:
    import platform

    return f"{platform.machine()}, {os.cpu_count()} CPUs, {platform.python_implementation()} {platform.python_version()}"


class _NoBar:
    def show(self, done: float) -> None:
        pass

    def close(self) -> None:
        pass


def _bar(total: int, show: bool):
    if not show:
        return _NoBar()
    from tqdm import tqdm

    class Bar(tqdm):
        def show(self, done: float) -> None:
            """Set the points done (a sum of shares: set, not added, so float round-off cannot pass the total)."""
            self.n = min(round(done, 2), self.total)
            self.refresh()

    return Bar(total=total, desc="sweep", unit="run")
