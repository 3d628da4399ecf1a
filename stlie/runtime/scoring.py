"""Streaming scores of a demo run: how far each arm is from where the true operator motion puts it.

For every tick after the arm first tracks (plus a warm-up; errors on every tick at ~100 Hz, so a
500 Hz arm is scored on every fifth), per pipeline:

* end-effector error: FK of the measured joints against FK of the joints the *true* operator
  pose retargets to at that instant (what a user feels: robot space, same arm, same limits);
* joint error against the same reference;
* forecast error: the forecast's wrist (operator torso frame) at the instant the tick sampled
  it, against the true wrist at that instant, so forecasting and tracking separate;
* optionally the end-effector distance to the floor arm (the same arm driven by the true pose
  at zero latency) at the same tick;
* jerk of the command (third difference of consecutive tracking commands, rad/s^3);
* per-window RMS (``window_s``), so a run states a 95% interval, not only a mean.

Sums and histograms only (0.5 mm bins), so memory stays fixed however long the run (the
window sums grow by one pair per ``window_s`` seconds).

The reference (``Reference``) is retargeted once per recording frame and interpolated in joint
space, not solved by IK every tick: 1.3 ms per solve at 500 Hz would cost more than the run.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from robots.safety import SafetyState
from stlie.runtime.sources import interp_row
from stlie.runtime.ticklog import STATE_CODE, TickRing

BIN_MM = 0.5
BINS = 8000  #: up to 4 m
TRACKING = STATE_CODE[SafetyState.TRACKING]


def _norm(v: np.ndarray) -> float:
    """Euclidean norm of a vector: what np.linalg.norm computes (sqrt of the dot), without its overhead per call."""
    return math.sqrt(v @ v)


@dataclass
class ErrorStat:
    n: int = 0
    sum_sq: float = 0.0
    hist: np.ndarray = field(default_factory=lambda: np.zeros(BINS, dtype=np.int64))

    def add(self, mm: np.ndarray) -> None:
        mm = np.asarray(mm, dtype=float)
        mm = mm[np.isfinite(mm)]
        if not len(mm):
            return
        self.n += len(mm)
        self.sum_sq += float((mm**2).sum())
        np.add.at(self.hist, np.minimum((mm / BIN_MM).astype(int), BINS - 1), 1)

    def add1(self, mm: float) -> None:
        """One finite value (the per-tick path: no array round trip)."""
        if mm == mm and mm != float("inf"):
            self.n += 1
            self.sum_sq += mm * mm
            self.hist[min(int(mm / BIN_MM), BINS - 1)] += 1

    @property
    def rms(self) -> float | None:
        return float(np.sqrt(self.sum_sq / self.n)) if self.n else None

    def percentile(self, p: float) -> float | None:
        if not self.n:
            return None
        k = int(np.searchsorted(np.cumsum(self.hist), p / 100.0 * self.n))
        return (k + 0.5) * BIN_MM


class Reference:
    """Where the true operator motion puts the arm: IK of every recording frame, interpolated in joint space.

    Times are recording seconds (0 = its first frame); outside the recording there is no reference.
    """

    def __init__(self, rec, retargeter, side: str, max_solves: int = 20):
        from stlie.runtime.pipeline import torso_keypoints
        from stlie.runtime.trajectory import SIDES, side_keypoints

        self.times = np.asarray(rec.times, dtype=float)
        self.duration = float(self.times[-1] - self.times[0])
        kp = np.stack([torso_keypoints(w) for w in rec.keypoints])
        self.wrists = kp[:, SIDES[side][2]]
        joints = []
        for frame in kp:
            q = retargeter.retarget(side_keypoints(frame, side), side)
            tol = getattr(retargeter, "tolerance", None)
            for _ in range(max_solves if tol is not None else 0):  # converge: the reference must not lag
                if not getattr(retargeter, "last_error", 0.0) > tol:
                    break
                q = retargeter.retarget(side_keypoints(frame, side), side)
            joints.append(q)
        self.q = np.asarray(joints)

    def _lerp(self, values: np.ndarray, t: float) -> np.ndarray | None:
        if not 0.0 <= t <= self.duration:
            return None
        return interp_row(self.times, values, t)

    def joints(self, t: float) -> np.ndarray | None:
        return self._lerp(self.q, t)

    def wrist(self, t: float) -> np.ndarray | None:
        """True wrist (operator torso frame) at recording time t."""
        return self._lerp(self.wrists, t)


@dataclass
class PipelineScore:
    ee: ErrorStat = field(default_factory=ErrorStat)
    forecast: ErrorStat = field(default_factory=ErrorStat)
    vs_floor: ErrorStat = field(default_factory=ErrorStat)
    joint_sum_sq: float = 0.0
    joint_n: int = 0
    jerk_sum_sq: float = 0.0
    jerk_n: int = 0
    windows: dict = field(default_factory=dict)  #: window index -> [sum of squared ee mm, count]
    first_tracking: float | None = None
    first_scored: float | None = None
    last_scored: float | None = None
    tracking_ticks: int = 0
    ticks: int = 0


def interval95(values) -> float | None:
    """Half-width of the normal 95% interval of the mean of ``values`` (None below two values)."""
    v = np.asarray([x for x in values if x is not None], dtype=float)
    return float(1.96 * v.std(ddof=1) / np.sqrt(len(v))) if len(v) >= 2 else None


class Scorer:
    def __init__(self, ring: TickRing, reference: Callable[[float], np.ndarray | None], fk: Callable | None,
                 true_wrist: Callable[[float], np.ndarray | None], warmup_s: float, dt: float | None = None,
                 floor_ee: Callable[[float], np.ndarray | None] | None = None, window_s: float = 2.0, keep_ee: bool = False,
                 score_hz: float = 100.0):
        self.ring = ring
        self.reference = reference
        self.fk = fk
        self.true_wrist = true_wrist
        self.warmup_s = warmup_s
        self.dt = dt
        self.floor_ee = floor_ee
        self.window_s = window_s
        #: errors are scored every ``stride``-th tick (~score_hz); counts and jerk use every tick
        self.stride = max(1, int(round(1.0 / (dt * score_hz)))) if dt else 1
        self._seen = 0
        self._carry: tuple | None = None
        self.scores = {name: PipelineScore() for name in ring.names}
        self.ref = np.full((ring.capacity, ring.n), np.nan)  #: reference joints per slot, for the log
        #: with keep_ee, every tick's (time, reference ee, ee per pipeline), for plots and the floor lookup
        self.kept: list | None = [] if keep_ee else None

    def _jerk(self, ring: TickRing, idx: np.ndarray) -> None:
        """Jerk of the command over every run of four consecutive tracking ticks (vectorised over the batch)."""
        cmd, tracking = ring.cmd[idx], ring.state[idx] == TRACKING  # (B, P, n), (B, P)
        if self._carry is not None:
            cmd, tracking = np.concatenate([self._carry[0], cmd]), np.concatenate([self._carry[1], tracking])
        self._carry = (cmd[-3:], tracking[-3:])
        if len(cmd) < 4:
            return
        j = (cmd[3:] - 3 * cmd[2:-1] + 3 * cmd[1:-2] - cmd[:-3]) / self.dt**3
        ok = tracking[3:] & tracking[2:-1] & tracking[1:-2] & tracking[:-3]
        for p, name in enumerate(ring.names):
            s = self.scores[name]
            jp = j[ok[:, p], p]
            s.jerk_sum_sq += float((jp**2).sum())
            s.jerk_n += jp.size

    def __call__(self, ring: TickRing, idx: np.ndarray) -> None:
        if self.dt:
            self._jerk(ring, idx)
        states = ring.state[idx]
        for p, name in enumerate(ring.names):
            s = self.scores[name]
            tr = np.flatnonzero(states[:, p] == TRACKING)
            s.ticks += len(idx)
            s.tracking_ticks += len(tr)
            if s.first_tracking is None and len(tr):
                s.first_tracking = float(ring.t[idx[tr[0]]])
        first = self._seen
        self._seen += len(idx)
        for i in idx[(np.arange(first, first + len(idx)) % self.stride) == 0]:  # scored at ~score_hz
            t = float(ring.t[i])
            q_ref = self.reference(t)
            self.ref[i] = np.nan if q_ref is None else q_ref
            ref_ee = self.fk(q_ref) if (q_ref is not None and self.fk is not None) else None
            floor = self.floor_ee(t) if self.floor_ee is not None else None
            ees = np.full((len(ring.names), 3), np.nan)  #: this tick's end effectors, for ``kept``
            truth = (math.nan, None)  #: (sampled instant, true wrist there): pipelines with one lead sample one instant
            for p, name in enumerate(ring.names):
                s = self.scores[name]
                ee = self.fk(ring.q[i, p]) if self.fk is not None else None
                if ee is not None:
                    ees[p] = ee
                if ring.state[i, p] != TRACKING or q_ref is None or s.first_tracking is None or t < s.first_tracking + self.warmup_s:
                    continue
                s.first_scored = t if s.first_scored is None else s.first_scored
                s.last_scored = t
                d = ring.q[i, p] - q_ref
                s.joint_sum_sq += float(d @ d)
                s.joint_n += len(d)
                if ref_ee is not None:
                    mm = _norm(ee - ref_ee) * 1000.0
                    s.ee.add1(mm)
                    w = s.windows.setdefault(int(t // self.window_s), [0.0, 0])
                    w[0] += mm * mm
                    w[1] += 1
                if floor is not None and ee is not None:
                    s.vs_floor.add1(_norm(ee - floor) * 1000.0)
                ts = float(ring.t_sample[i, p])
                if math.isfinite(ts):
                    if ts != truth[0]:
                        truth = (ts, self.true_wrist(ts))
                    w = truth[1]
                    if w is not None:
                        s.forecast.add1(_norm(ring.wrist[i, p] - w) * 1000.0)
            if self.kept is not None:
                self.kept.append((t, ref_ee, ees))

    def window_rms(self, name: str, min_share: float = 0.5) -> list[float]:
        """RMS end-effector error (mm) of each scored window at least ``min_share`` full."""
        s = self.scores[name]
        full = max((n for _, n in s.windows.values()), default=0)
        return [float(np.sqrt(q / n)) for q, n in s.windows.values() if n >= min_share * full and n > 0]

    def summary(self, name: str, rate_hz: float) -> dict:
        s = self.scores[name]
        out: dict = {"tracking_ticks": s.tracking_ticks, "ticks": s.ticks,
                     "first_tracking_s": None if s.first_tracking is None else float(s.first_tracking)}
        if s.joint_n == 0:
            return {**out, "ee_rms_mm": None, "samples": 0, "scored_s": 0.0}
        out.update({"joint_rms_rad": float(np.sqrt(s.joint_sum_sq / s.joint_n)), "samples": s.joint_n // self.ring.n,
                    "scored_s": float(s.last_scored - s.first_scored + 1.0 / rate_hz)})
        windows = self.window_rms(name)
        out.update({"ee_rms_mm": s.ee.rms, "ee_p95_mm": s.ee.percentile(95), "ee_rms_ci95_mm": interval95(windows),
                    "ee_window_rms_mm": windows, "window_s": self.window_s})
        out.update({"forecast_wrist_rms_mm": s.forecast.rms, "forecast_wrist_p95_mm": s.forecast.percentile(95)})
        out["jerk_rms"] = float(np.sqrt(s.jerk_sum_sq / s.jerk_n)) if s.jerk_n else None  # rad/s^3
        if s.vs_floor.n:
            out.update({"ee_vs_floor_rms_mm": s.vs_floor.rms, "ee_vs_floor_p95_mm": s.vs_floor.percentile(95)})
        return out
