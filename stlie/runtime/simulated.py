"""The live loop's own code driven by a simulated clock: a demo run that does not depend on the machine.

:class:`SimulatedSession` is a :class:`~stlie.runtime.session.Session` whose clock is a
number it advances itself. The recording's frames go through a model of the network (delay,
jitter, loss, as ``sim.link_emulator`` applies them), arrive at the history at their arrival
time (``Session.receive``, the live link's own entry), and each arrival runs the predictor
once, as the live predictor thread does on every new frame; then every control period runs
the session's own tick (``Session._tick``: sampling, retargeting, safety) and the MuJoCo arm
follows on the simulated clock. Scoring, the per-tick log and the summary are the session's.
What it leaves out: UDP and authentication (the link has its own tests), the clock-offset
estimator (the latency is the configured one, as a converged estimate would give) and the
predictor's compute time (its forecast is ready at the arrival instant; measured 1-3 ms in
the live loop, a tenth of a 50 Hz frame interval).

Any robot config with a MuJoCo model can be simulated, hardware ones included; a UR arm's
servoJ smoothing (a first-order filter of ``backend.lookahead_time``) is applied to its
commands, as its controller does.

Several methods can run side by side on one received stream (``methods``), plus the floor
arm (``floor=True``): the same arm driven by the recording itself at zero latency.
Deterministic for a seed, and faster than real time.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence

import numpy as np

from robots.backends.sim import SimRobot
from stlie.runtime.control_loop import LoopTiming
from stlie.features import arm_lie_to_torso_keypoints
from stlie.runtime.pipeline import FixedRunner, recording_trajectory
from stlie.errors import PoseError
from stlie.runtime.session import RunOptions, Session


def link_arrivals(capture_t: np.ndarray, delay: float, jitter: float, loss: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Arrival times of frames sent at ``capture_t`` over a link with normal jitter (clipped at 0) and i.i.d. loss.

    Returns (arrival times, kept mask). Reordering follows from the jitter, as on the emulator.
    The noise depends on the seed only, so runs at different delays see the same frames in the same order.
    """
    rng = np.random.default_rng(seed)
    d = np.maximum(delay + jitter * rng.standard_normal(len(capture_t)), 0.0)
    kept = rng.random(len(capture_t)) >= loss
    return capture_t + d, kept


class CachedForecaster:
    """A forecaster memoised per input window: runs of one recording and seed at other latencies share its work.

    The link noise depends on the seed only, so those runs see the same windows; only the
    horizon differs. Valid because every registered method's ``h``-frame forecast is the first
    ``h`` frames of a longer one (``tests/test_sweep.py`` checks it); a request longer than
    the stored forecast recomputes and replaces it. A window is keyed by a digest of its
    values, so a store can be filled in another process (:func:`precompute_forecasts`) and
    handed over.
    """

    def __init__(self, forecaster, store: dict):
        self.forecaster = forecaster
        self.store = store
        self.name, self.min_window, self.max_horizon = forecaster.name, forecaster.min_window, forecaster.max_horizon
        self.predictor = getattr(forecaster, "predictor", forecaster)
        self._served: tuple | None = None  #: (frames returned last, their store key)

    def forecast(self, kp: np.ndarray, horizon: int, t_last: float | None = None):
        key = (self.name, kp.shape, hashlib.sha1(np.ascontiguousarray(kp)).digest(),
               t_last if getattr(self.predictor, "needs_time", False) else None)
        got = self.store.get(key)
        if got is None or not self._covers(got, horizon):
            # At the longest horizon asked so far: runs at longer latencies, stepped in lockstep with
            # this one, ask for this window later and then find it.
            self.expect(horizon)
            longest = self.store[("longest", self.name)]
            got = self.store[key] = self.forecaster.forecast(kp, min(longest, self.max_horizon), t_last)
            self.store.pop(("keypoints",) + key, None)
        frames, lengths, fell_back, failed = got
        out = frames if frames is None else frames[: horizon + 1]
        self._served = (out, key)
        return out, lengths, fell_back, failed

    def expect(self, horizon: int) -> None:
        """Compute every forecast at least ``horizon`` frames long: runs at longer latencies, in lockstep, then reuse it.

        Only a hint: a request longer still recomputes (the stored forecast must cover it).
        """
        key = ("longest", self.name)
        self.store[key] = max(int(horizon), self.store.get(key, 0))

    def expect_reach(self, runner, reach_s: float) -> None:
        """:meth:`expect` the horizon ``runner`` asks for when its newest frame is ``reach_s`` old (latency, jitter, age)."""
        self.expect(min(math.ceil((reach_s + runner.lead_s + runner.margin_s) * runner.rate), self.max_horizon))

    def keypoints(self, frames: np.ndarray, lengths: np.ndarray) -> np.ndarray:
        """Torso keypoints of ``frames``; for the forecast just served, converted once per stored forecast and sliced."""
        if self._served is None or frames is not self._served[0]:
            return arm_lie_to_torso_keypoints(frames, lengths)
        key = ("keypoints",) + self._served[1]
        kp = self.store.get(key)
        if kp is None:
            full, full_lengths = self.store[self._served[1]][:2]
            kp = self.store[key] = arm_lie_to_torso_keypoints(full, full_lengths)
        return kp[: len(frames)]

    def _covers(self, got: tuple, horizon: int) -> bool:
        frames, _, fell_back, failed = got
        if frames is None or fell_back or failed or getattr(self.predictor, "holds", False):
            return True  # a held frame: the same at every horizon
        return len(frames) >= horizon + 1

    def restart(self) -> None:
        self.forecaster.restart()

    def close(self) -> None:
        self.forecaster.close()


class SimulatedTiming(LoopTiming):
    """A simulated loop's timing: every tick on its deadline, taking no time (only the count is news)."""

    def record(self, start: float, compute_s: float) -> None:
        self.ticks += 1

    def summary(self) -> dict[str, float]:
        if not self.ticks:
            return {}
        p = 1000.0 / self.rate_hz
        return {"nominal_ms": p, "period_p50_ms": p, "period_p99_ms": p, "period_max_ms": p, "jitter_std_ms": 0.0, "abs_dev_p99_ms": 0.0,
                "compute_p50_ms": 0.0, "compute_p99_ms": 0.0, "compute_max_ms": 0.0, "overruns": 0, "ticks": self.ticks}


class SimulatedSession(Session):
    """``Session.run`` on a simulated clock (demo mode only: it needs the recording).

    Args:
        opts: as for the live run (``listen`` must be unset).
        methods: pipelines to run side by side, each named by its method; default: the live
            run's ``compensated`` (opts.method) and, with ``opts.compare``, its ``none`` twin.
        floor: add the ``floor`` pipeline (the recording itself at zero latency).
        reference: a prebuilt :class:`~stlie.runtime.scoring.Reference` for this recording and robot.
        forecast_cache: a dict shared by runs of the same recording and seed at other latencies.
        floor_ee: end effector of a floor run at a tick time (from a floor run's ``scorer.kept``), scored against.
        keep_ee: keep every tick's end effectors (``self.scorer.kept``).
        record_joints: keep every pipeline's joints at 30 fps (``self.recorder``), for a video.
    """

    def __init__(self, opts: RunOptions, methods: Sequence[str] | None = None, floor: bool = False, reference=None,
                 forecast_cache: dict | None = None, floor_ee=None, keep_ee: bool = False, record_joints: bool = False):
        if opts.listen is not None:
            raise ValueError("a simulated run plays a recording; it cannot listen for a remote operator")
        opts.predictor_process = False  # forecasts are computed at their frame's arrival instant, in this process
        opts.progress = False
        super().__init__(opts)
        self.now = 0.0
        self.history.clock = lambda: self.now
        self.methods = list(methods) if methods is not None else None
        self.floor = floor
        self._reference = reference
        self.forecast_cache = forecast_cache
        self.floor_ee = floor_ee
        self.keep_ee = keep_ee
        self.record_joints = record_joints  #: keep joints at 30 fps (``self.recorder``), for a video

    def _robot(self) -> SimRobot:
        if not self.cfg.model:
            from stlie.errors import ConfigError

            raise ConfigError(f"robot '{self.cfg.name}' has no MuJoCo model to simulate; use a robot config with `model:`")
        tau = float(self.cfg.backend.get("lookahead_time", 0.0)) if self.cfg.type == "ur" else 0.0
        return SimRobot(self.cfg, clock=lambda: self.now, response_tau=tau)

    def _make_robots(self):
        if self.methods is not None:
            return [(m, m, self._robot()) for m in self.methods]
        robots = [("compensated" if self.opts.method != "none" else "none", self.opts.method, self._robot())]
        if self.opts.compare and self.opts.method != "none":
            robots.append(("none", "none", self._robot()))
        return robots

    def _pipeline(self, name, method, robot):
        p = super()._pipeline(name, method, robot)
        p.runner.clock = lambda: self.now
        if self.forecast_cache is not None:
            p.runner.forecaster = CachedForecaster(p.runner.forecaster, self.forecast_cache)
        return p

    def _floor_pipeline(self, robot):
        p = super()._pipeline("floor", "none", robot)
        p.runner = FixedRunner(recording_trajectory(self.rec, self.start))
        return p

    def set_now(self, t: float) -> None:
        self.now = t

    def build(self) -> list:
        """Robots, pipelines and scorer for a run (``Session.setup``); returns the robots :func:`drive` steps."""
        robots = self._make_robots()
        self.start = 0.5 + self.opts.preroll_s  # as the live run: half a second, then the pre-roll
        extra = []
        if self.floor:
            robot = self._robot()
            robots.append(("floor", "floor", robot))
            extra.append(self._floor_pipeline(robot))
        self.setup([r for r in robots if r[0] != "floor"], extra, floor_ee=self.floor_ee, keep_ee=self.keep_ee)
        self.timing = SimulatedTiming(self.rate)
        return [r for _, _, r in robots]

    def run(self) -> dict:
        robots = self.build()
        try:
            drive(self, robots, self.set_now)
        finally:
            self.summary["clock"] = "simulated"
        return self.summary


def run_together(sessions: Sequence[SimulatedSession], on_tick=None, on_built=None) -> list[dict]:
    """Run several simulated sessions of one robot and clock in lockstep, every arm under one safety layer.

    The same runs as each session's own :meth:`~SimulatedSession.run` (each arm's safety
    arithmetic is its own; ``tests/test_sweep.py`` checks the summaries and logs agree, for
    sessions of different durations too), but the layer's per-tick cost, most of it fixed, is
    paid once for all of them: a sweep runs every latency of a source this way. A session that
    ends first is summarised then; its arms stay in the layer, untargeted, until the last one
    ends. ``on_tick(tick)`` is called every 256 ticks (progress),
    ``on_built(sessions)`` once they are built (pipelines and scorers exist), before the first tick.
    Each tick the sessions are drained in order, so a later one may score against an earlier one's.
    """
    from robots.safety import SafetyLayer

    if not sessions:
        return []
    rate, cfg = sessions[0].rate, sessions[0].cfg
    if any(s.rate != rate or s.cfg.name != cfg.name for s in sessions):
        raise ValueError("sessions run together must drive the same robot at the same control rate")
    runs = [(s, s.build(), s.set_now) for s in sessions]
    if on_built is not None:
        on_built(list(sessions))
    pipes = [p for s in sessions for p in s.pipelines]
    layer = SafetyLayer(cfg, 1.0 / rate, ee_position=[p.ee for p in pipes], arms=len(pipes), ee_reach=sessions[0].ee_reach())
    first = 0
    for s in sessions:
        s.join_safety(layer, first)
        first += len(s.pipelines)
    try:
        drive_together(runs, layer, on_tick)
    finally:
        for s in sessions:
            s.summary["clock"] = "simulated"
    return [s.summary for s in sessions]


def drive(session: Session, robots: list, set_now) -> dict:
    """Play ``session``'s recording on a simulated clock through its own receive, predictor steps and tick.

    ``session`` is set up (``Session.setup``) and its clocks read the time ``set_now`` sets; its
    robots must follow that clock (sim robots on it, or stepping one control period per command).
    The summary is written on every exit path, as the live run does.
    """
    return drive_together([(session, robots, set_now)], None)[0]


class _Feed:
    """A session's recording as frames over the link model: what arrives by each tick."""

    def __init__(self, session: Session):
        opts, rec = session.opts, session.rec
        step = float(np.median(np.diff(rec.times))) if len(rec.times) > 1 else 0.02
        pre = np.arange(-opts.preroll_s, 0.0, step) if opts.preroll_s > 0 else np.zeros(0)
        times = np.concatenate([pre, rec.times])
        poses = np.concatenate([np.repeat(rec.keypoints[:1], len(pre), axis=0), rec.keypoints])
        keep = times <= opts.duration + 1e-9
        self.capture = session.start + times[keep]
        self.poses = poses[keep]
        self.arrival, kept = link_arrivals(self.capture, opts.latency, opts.jitter, opts.loss, opts.seed)
        self.order = [i for i in np.argsort(self.arrival, kind="stable") if kept[i]]
        self.k = 0

    def deliver(self, session: Session, now: float, set_now) -> None:
        """Every frame that has arrived by ``now`` into the session; the predictors run at each arrival."""
        order, arrival = self.order, self.arrival
        while self.k < len(order) and arrival[order[self.k]] <= now:
            i = order[self.k]
            self.k += 1
            if session.receive(float(self.capture[i]), self.poses[i], float(arrival[i])):
                set_now(float(arrival[i]))  # the predictor runs at the frame's arrival
                for p in session.pipelines:
                    p.runner.step()
                set_now(now)


def precompute_forecasts(session: SimulatedSession, reach_s: float, share: int = 0, shares: int = 1, ahead_s: float = 0.0,
                         on_frame=None) -> dict:
    """Fill ``session``'s forecast cache (``forecast_cache``) without driving an arm; returns the cache.

    The session's recording goes through its link model into its history, as :func:`drive` plays
    it, and every method forecasts each ``shares``-th window received (from the ``share``-th) at
    the horizon a run ``reach_s`` behind asks for, frames and keypoints, as a run's requests would
    store them. Runs at other latencies with the same seed find them there (a window they see
    differently, e.g. reordered at a delay where the jitter is clipped at zero, is computed when
    asked), so the processes a sweep splits one source over compute each forecast once between
    them instead of each computing all of them. ``ahead_s``: how much earlier than this session's
    link the fastest run's delivers every frame (what arrives here after that run's end plus
    ``ahead_s`` no run sees). ``on_frame(fraction)`` is told the share played, now and then.
    """
    if session.forecast_cache is None:
        raise ValueError("precompute_forecasts needs a session with a forecast_cache to fill")
    session.start = 0.5 + session.opts.preroll_s  # as build() sets it
    session.pipelines = [session._pipeline(m, m, None) for m in session.methods]
    runners = [p.runner for p in session.pipelines]
    for r in runners:
        r.forecaster.expect_reach(r, reach_s)
    feed = _Feed(session)
    until = session.start + session.opts.duration + 2.0 / session.rate + ahead_s  # a run's last tick comes one period after its duration
    received = 0
    for n, i in enumerate(feed.order):
        if feed.arrival[i] > until:
            break
        session.set_now(float(feed.arrival[i]))  # the history refuses frames stamped after its clock
        if not session.receive(float(feed.capture[i]), feed.poses[i], float(feed.arrival[i])):
            continue
        received += 1
        if (received - 1) % shares != share:
            continue
        for r in runners:
            try:
                t_last, kp = session.history.window(r.max_window)
            except PoseError:
                break  # too few frames yet
            c = r.forecaster
            frames, lengths, _, _ = c.forecast(kp, min(c.store[("longest", c.name)], c.max_horizon), t_last)
            if frames is not None:
                c.keypoints(frames, lengths)
        if on_frame is not None and n % 256 == 0:
            on_frame(n / len(feed.order))
    return session.forecast_cache


def drive_together(runs: list, layer, on_tick=None) -> list[dict]:
    """:func:`drive` for several (session, robots, set_now) on one clock grid, stepped tick by tick together.

    With ``layer`` None there is one session and its own ``_tick`` runs. Otherwise every
    session's arms are in ``layer`` (``Session.join_safety``, in ``runs`` order) and it is stepped
    once a tick for all; a session that ends (a fault) leaves its arms there without targets.
    """
    from robots.robot import group as robot_group

    sessions = [r[0] for r in runs]
    dt = 1.0 / sessions[0].rate
    feeds = [_Feed(s) for s in sessions]
    # While every session runs, all their arms are commanded as one group (one limit check and
    # servo-filter step a tick for all, not one per session); once one has ended, each commands its own.
    everyone = robot_group([p.robot for s in sessions for p in s.pipelines]) if layer is not None else None
    spans = []
    first = 0
    for s in sessions:
        spans.append(slice(first, first + len(s.pipelines)))
        first += len(s.pipelines)
    active = list(range(len(runs)))
    finished: set[int] = set()
    last_q = [None] * len(runs)
    try:
        for _, robots, _ in runs:
            for robot in robots:
                robot.connect()
        tick = 0
        while active:
            now = tick * dt
            if layer is None:
                s, _, set_now = runs[0]
                set_now(now)
                feeds[0].deliver(s, now, set_now)
                s.timing.record(now, 0.0)
                if not s._tick(now):
                    active = []
            else:
                parts = {}
                for j in active:
                    s, _, set_now = runs[j]
                    set_now(now)
                    feeds[j].deliver(s, now, set_now)
                    s.timing.record(now, 0.0)
                    parts[j] = s._tick_targets(now)
                targets, ages, current = [], [], []
                for j in range(len(runs)):
                    n = spans[j].stop - spans[j].start
                    if j in parts:
                        i, t, age = parts[j]
                        last_q[j] = sessions[j].ring.q[i]
                        targets += t
                        ages += [age] * n
                    else:  # ended: its arms wait for the others, untargeted
                        targets += [None] * n
                        ages += [1e9] * n
                    current.append(last_q[j])
                cmds = layer.step_arms(targets, now, np.asarray(ages), np.concatenate(current))
                codes = layer.state_codes
                together = len(active) == len(runs)
                if together:
                    everyone.command(cmds)
                for j in list(active):
                    i, t, _ = parts[j]
                    if not sessions[j]._tick_commands(i, t, cmds[spans[j]], codes[spans[j]], commanded=together):
                        active.remove(j)
                        _finish(sessions[j])  # now: its arms stay in the layer, whose events are no longer its own
                        finished.add(j)
            if tick % 256 == 0:
                for s in sessions:
                    s.consumer.drain()
                if on_tick is not None:
                    on_tick(tick)
            tick += 1
    except BaseException as exc:
        for j, s in enumerate(sessions):
            if j not in finished:
                s.fault = s.fault or f"{type(exc).__name__}: {exc}"
        raise
    finally:
        for _, robots, _ in runs:
            for robot in robots:
                robot.disconnect()
        for j, s in enumerate(sessions):
            if j not in finished:
                _finish(s)
    return [s.summary for s in sessions]


def _finish(session: Session) -> None:
    """A run's end: the ticks drained into its scorer and log, its summary, its video."""
    session.consumer.close()
    session.summary = session._summary(session.timing)
    session._render()
