"""One compensator run: operator -> link -> history -> predictor -> retarget -> safety -> robot.

Demo mode (no ``listen`` port): the operator source plays in this process over the emulated
link (real UDP through ``sim.link_emulator``), so the true operator pose is known and the
summary can say how far the robot is from where it should be. With ``compare`` (default on
the sim) a second sim arm runs the same received stream with ``none`` (no compensation):
the same run, replayed without compensation, on identical input.

Live mode (``listen`` port): frames come from a remote ``teleop operator``; the summary
reports timing, latency and link statistics.
"""

from __future__ import annotations

import math
import os
import secrets
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np

from robots.config import RobotConfig, load_robot_config
from robots.registry import make_robot
from robots.robot import group as robot_group
from robots.retarget import make_retargeter
from robots.safety import SafetyLayer, SafetyState
from stlie.errors import ConfigError
from stlie.features import keypoints_to_arm_lie
from stlie.models.registry import DEFAULT_METHOD, get_method, make_predictor
from stlie.runtime.control_loop import LoopTiming, run_loop
from stlie.runtime.history import HistoryBuffer
from stlie.runtime.demo_operator import play_operator
from stlie.runtime.pipeline import Pipeline
from stlie.runtime.predictor_runner import PredictorRunner, RemotePredictor
from stlie.runtime.progress import start_progress
from stlie.runtime.scoring import Reference, Scorer
from stlie.runtime.sources import load_source
from stlie.runtime.ticklog import STATE_CODE, STATES, TickConsumer, TickRing

TRACKING_CODE = STATE_CODE[SafetyState.TRACKING]

#: A demo run whose scored span is shorter than this says so and fails: too few samples to read.
MIN_SCORED_S = 5.0
#: A run whose loop missed more than this share of its ticks says its numbers are not real-time ones.
MAX_OVERRUN_SHARE = 0.1


@dataclass
class RunOptions:
    robot: str = "sim"
    method: str = DEFAULT_METHOD
    checkpoint: str | None = None
    latency: float = 0.2  #: s, emulated one-way delay
    jitter: float = 0.01  #: s, std of the emulated delay
    loss: float = 0.0
    source: str | None = None
    source_rate: float = 30.0
    duration: float = 30.0
    log: str | None = None
    listen: int | None = None
    bind: str = "127.0.0.1"  #: address --listen binds (loopback unless told otherwise)
    allow_insecure_remote: bool = False  #: permit --insecure on a non-loopback bind
    host: str | None = None
    port: str | None = None  #: serial port override for servo arms
    insecure: bool = False
    key: str | None = None
    compare: bool = True
    view: bool = False
    seed: int = 0
    rate_hz: float | None = None  #: control rate override
    warmup_s: float = 1.0  #: excluded from the summary after the arm first tracks (the pre-roll usually covers it)
    #: The operator holds the recording's first pose this long before it starts moving, so the
    #: arm has started up and the predictor's window is full when the motion begins (a real
    #: operator also starts from rest); scoring covers the motion only.
    preroll_s: float = 2.0
    progress: bool = True
    realtime_sim: bool = True
    predictor_process: bool = True  #: run the model in its own process (keeps the GIL free for the loop)
    #: fade-out time constant of the step between consecutive forecasts; 0 (default) switches at
    #: once: any fade delays the newest observation too (measured: 10 ms cost 4-5% of end-effector
    #: error on the bundled motion and on a CMU take, on the simulated clock)
    smooth_s: float = 0.0
    strict: bool = True  #: a run that never tracked, scored too little or overran heavily reports problems (exit 1)
    record: str | None = None  #: write an MP4 of the arms (and, in a demo, the ideal pose) here at the end
    operator: str | None = None  #: operator calibration YAML (teleop calibrate-operator) applied to the retargeting
    rerun: str | None = None  #: stream the run to rerun: FILE.rrd, 'spawn' or a viewer's URL (stlie.runtime.rerun_log)


class Session:
    def __init__(self, opts: RunOptions):
        self.opts = opts
        self.method = get_method(opts.method)  # an unknown name fails here, before anything starts
        self.cfg: RobotConfig = load_robot_config(opts.robot)
        if opts.host:
            self.cfg.backend["host"] = opts.host
        if opts.port:
            self.cfg.backend["port"] = opts.port
        if opts.operator:
            from robots.operator_calibration import OperatorCalibration
            from stlie.config import load_dataclass

            load_dataclass(OperatorCalibration, opts.operator).apply(self.cfg)
        self.rate = opts.rate_hz or self.cfg.control_rate_hz
        self.demo = opts.listen is None
        if self.method.needs_truth and not self.demo:
            raise ConfigError(f"method '{self.method.name}' forecasts with the recording's true future; it works in demo runs only (no --listen)")
        self.rec = load_source(opts.source, opts.source_rate) if self.demo else None
        self.notes: list[str] = []
        if self.demo and opts.duration > self.rec.duration_s:
            self.notes.append(f"--duration {opts.duration:g} s cut to the recording's {self.rec.duration_s:.1f} s")
            opts.duration = self.rec.duration_s
        self.history = HistoryBuffer(rate_hz=25.0, clock=time.monotonic)  # the clock refuses frames stamped in the future
        self.last_arrival: float | None = None
        self.grip = np.ones(2)  #: left, right hand: closed (the grippers' former fixed pose) until a frame says otherwise
        self.link = None
        self.world_stats: dict = {}
        self.start: float | None = None
        self.pipelines: list[Pipeline] = []
        self._reference: Reference | None = None
        self.key = self._key()  # checked before any model loads
        if opts.record:
            from stlie.evaluation.arm_video import check_video

            check_video()  # no encoder or no offscreen GL: said now, not after the run
        if opts.rerun:
            from stlie.runtime.rerun_log import check_target

            check_target(opts.rerun)  # a missing rerun-sdk or a bad target is said now, not after the run
        self._fk = None
        if self.cfg.model:  # the consumer thread's own FK: the arms' scratch data belongs to the control loop
            from robots.description import ForwardKinematics

            self._fk = ForwardKinematics(self.cfg.model, self.cfg.joint_names, self.cfg.retarget.ee_site)
        if opts.listen and opts.insecure and not opts.allow_insecure_remote and not opts.bind.startswith("127.") and opts.bind not in ("localhost", "::1"):
            raise ConfigError(f"--insecure with --bind {opts.bind}: anyone on that network could move the arm; bind 127.0.0.1, "
                              "use a key (STLIE_LINK_KEY), or pass --allow-insecure-remote if you mean it")

    # --- wiring -------------------------------------------------------------------------
    def _key(self) -> str | None:
        if self.opts.insecure:
            return None
        key = self.opts.key or os.environ.get("STLIE_LINK_KEY")
        if key is None and self.demo:
            key = secrets.token_hex(16)  # both ends live in this process: a fresh key per run
        from stlie.link import check_link_key

        check_link_key(key)  # a missing or short key fails here, before any model loads
        return key

    def _on_link_problem(self, message: str) -> None:
        """Authentication trouble, reported live (the link rate-limits it to once a second)."""
        if not self.opts.progress:
            return
        sys.stderr.write(("\n" if sys.stderr.isatty() else "") + f"link: {message}\n")
        sys.stderr.flush()

    def _on_frame(self, ev) -> None:
        if self.receive(ev.t_capture, np.asarray(ev.data), ev.t_arrival):
            for p in self.pipelines:
                p.runner.notify()

    def receive(self, t_capture: float, keypoints: np.ndarray, t_arrival: float) -> bool:
        """An operator frame reached the robot: into the history (False: refused, e.g. older than the newest).

        A seventh row is the grip ``[left, right, 0]`` (0 open .. 1 closed): held, the newest value
        drives the gripper joints.
        """
        grip = None
        if np.shape(keypoints) == (7, 3):
            grip, keypoints = np.asarray(keypoints, dtype=float)[6, :2], np.asarray(keypoints)[:6]
        if not self.history.add(t_capture, keypoints):
            return False
        if grip is not None and np.all(np.isfinite(grip)):
            self.grip = np.clip(grip, 0.0, 1.0)
        self.last_arrival = t_arrival
        return True

    def _truth_frames(self, t_last: float, horizon: int, rate_hz: float) -> np.ndarray:
        """The oracle's forecast: the recording's arm_lie frames at t_last + k / rate, k = 1..horizon."""
        times = t_last + np.arange(1, horizon + 1) / rate_hz - (self.start or 0.0)
        kp = self.rec.at_many(times)
        return keypoints_to_arm_lie(kp)[0]

    def _pipeline(self, name: str, method: str, robot) -> Pipeline:
        spec = get_method(method)
        checkpoint = self.opts.checkpoint if spec.learned else None
        if not spec.in_process and self.opts.predictor_process:
            predictor = RemotePredictor(method, "arm_lie", checkpoint)
        elif spec.needs_truth:
            predictor = make_predictor(method, "arm_lie", truth=self._truth_frames)
        else:
            predictor = make_predictor(method, "arm_lie", checkpoint=checkpoint)
        runner = PredictorRunner(predictor, self.history, self.cfg.actuation_lead_s, lambda: self.link.latency() if self.link else self.opts.latency)
        fk = getattr(getattr(robot, "arm", None), "fk", None)
        if fk is None and self.cfg.model:  # hardware: the robot's description gives the end effector
            from robots.description import ForwardKinematics

            fk = ForwardKinematics(self.cfg.model, self.cfg.joint_names, self.cfg.retarget.ee_site)
        hand = 0 if self.cfg.retarget.arm == "left" else 1
        # safety: set by setup(), one view per arm of the session's shared layer
        return Pipeline(name, runner, robot, make_retargeter(self.cfg), None, self.cfg.retarget.arm, self.cfg.actuation_lead_s, fk,
                        smooth_s=self.opts.smooth_s, grip=lambda: float(self.grip[hand]))

    def _make_robots(self):
        main = make_robot(self.cfg, **({"realtime": self.opts.realtime_sim, "viewer": self.opts.view} if self.cfg.type == "sim" else {}))
        robots = [("compensated" if self.opts.method != "none" else "none", self.opts.method, main)]
        if self.opts.compare and self.demo and self.opts.method != "none" and self.cfg.type == "sim":
            robots.append(("none", "none", make_robot(self.cfg, realtime=self.opts.realtime_sim)))
        return robots

    def setup(self, robots, extra: list[Pipeline] = (), **score) -> TickConsumer:
        """Pipelines for ``robots`` (name, method, robot) plus ``extra``, the tick ring, the scorer and the tick consumer."""
        self.pipelines = [self._pipeline(name, method, robot) for name, method, robot in robots] + list(extra)
        # One safety layer for every arm: each keeps its own state, the arithmetic runs once a tick.
        # The workspace box needs each arm's end effector.
        self.safety = SafetyLayer(self.cfg, 1.0 / self.rate, ee_position=[p.ee for p in self.pipelines], arms=len(self.pipelines),
                                  ee_reach=self.ee_reach())
        for k, p in enumerate(self.pipelines):
            p.safety = self.safety.arm(k)
        self.arms = robot_group([p.robot for p in self.pipelines])  #: read and commanded together every tick
        self.ring = TickRing([p.name for p in self.pipelines], len(self.cfg.joint_names), capacity=int(self.rate * 10) + 64)
        self.scorer = self._scorer(**score) if self.demo else None
        self.consumer = TickConsumer(self.ring, self._consume_ticks(), self.opts.log, self._log_header, self._log_row)
        self.timing = LoopTiming(self.rate)
        self._nan_rows = (np.full(len(self.cfg.joint_names), np.nan), np.full(3, np.nan))
        self.fault = None
        return self.consumer

    def ee_reach(self):
        """Per joint, how far the pipelines' end effector (the description's FK) moves per radian at most; None without a model."""
        if not self.cfg.model:
            return None
        from robots.description import load_model, reach_bounds

        return reach_bounds(load_model(self.cfg.model), self.cfg.joint_names, self.cfg.retarget.ee_site)

    def join_safety(self, layer: SafetyLayer, first: int) -> None:
        """Have ``layer``, shared with sessions stepped in lockstep, guard this session's arms as its arms ``first``...

        Whoever drives the sessions then steps ``layer`` once a tick between ``_tick_targets`` and
        ``_tick_commands`` (``stlie.runtime.simulated.drive_together``); ``_tick`` alone no longer can.
        """
        self.safety = layer
        for k, p in enumerate(self.pipelines):
            p.safety = layer.arm(first + k)

    # --- run ----------------------------------------------------------------------------
    def run(self) -> dict:
        """Run until the duration passes or a fault stops it; the summary (and log) are written on every exit path."""
        import multiprocessing as mp

        from stlie.link import RobotLink

        opts = self.opts
        key = self.key
        robots = self._make_robots()
        self.setup(robots).start()
        stop = threading.Event()
        operator_side = op_conn = None
        monitor = None
        switch = sys.getswitchinterval()
        # The predictor thread holds the GIL between torch ops; switch threads every 1 ms
        # (default 5 ms) so the control loop is never kept waiting a whole period.
        sys.setswitchinterval(0.001)
        host = opts.bind if opts.listen else "127.0.0.1"
        self.link = RobotLink(opts.listen or 0, host=host, key=key, insecure=opts.insecure, fallback_latency_s=opts.latency,
                              on_frame=self._on_frame, allow_insecure_remote=opts.allow_insecure_remote,
                              expect_skeleton="arm", expect_kind="keypoints", on_problem=self._on_link_problem)
        try:
            for _, _, robot in robots:
                robot.connect()
            for p in self.pipelines:
                p.runner.start()
            if self.demo:
                # The operator and the emulated network run in a process of their own, as they
                # would on another machine; CLOCK_MONOTONIC is shared, so `start` means the same there.
                ctx = mp.get_context("spawn")
                op_conn, child = ctx.Pipe()
                operator_side = ctx.Process(target=play_operator, daemon=True, name="operator", args=(
                    child, opts.source, opts.source_rate, self.link.address, key, opts.insecure,
                    opts.latency, opts.jitter, opts.loss, opts.seed, opts.preroll_s))
                operator_side.start()
                if not op_conn.poll(60.0):
                    raise ConfigError("the operator process did not start within 60 s")
                op_conn.recv()
                # Timed from here, not from the spawn: on a loaded machine starting a process takes seconds.
                self.start = start = time.monotonic() + 0.5 + opts.preroll_s
                op_conn.send(start)
            else:
                self.start = start = time.monotonic()
            monitor = self._start_monitor(stop, start)
            self.timing = run_loop(self._tick, self.rate, None if self.demo else opts.duration, stop)
        except BaseException as exc:
            self.fault = self.fault or f"{type(exc).__name__}: {exc}"
            raise
        finally:
            sys.setswitchinterval(switch)
            stop.set()
            if monitor is not None:
                monitor.join(timeout=1.0)
            for p in self.pipelines:
                p.runner.stop()
            if operator_side is not None:
                try:
                    op_conn.send("stop")
                    if op_conn.poll(5.0):
                        self.world_stats = op_conn.recv()
                except (OSError, EOFError):
                    pass
                operator_side.join(timeout=5.0)
                if operator_side.is_alive():
                    operator_side.kill()
            self.link.close()
            for _, _, robot in robots:
                try:
                    robot.disconnect()
                except Exception as exc:  # keep disconnecting the others
                    print(f"warning: disconnect failed: {exc}", file=sys.stderr)
            self.consumer.close()
            rerun_problem = self.rerun_log.close() if self.rerun_log is not None else None
            self.summary = self._summary(self.timing)
            if rerun_problem:
                self.summary["notes"].append(rerun_problem)
            self._render()
        return self.summary

    def _consume_ticks(self):
        """What reads the finished ticks besides the log: the scorer and, with ``record``, the joint recorder."""
        self.recorder = None
        if self.opts.record or getattr(self, "record_joints", False):
            from stlie.evaluation.arm_video import JointRecorder

            ref = self.scorer.reference if self.scorer is not None else None
            self.recorder = JointRecorder([p.name for p in self.pipelines], ref)
        self.rerun_log = None
        if self.opts.rerun:
            from stlie.runtime.rerun_log import RerunLog, open_stream

            sc = self.scorer
            self.rerun_log = RerunLog(open_stream(self.opts.rerun), [p.name for p in self.pipelines], self.cfg.retarget.arm,
                                      self._fk.chain if self._fk is not None else None, lambda: self.start, self.history,
                                      sc.reference if sc is not None else None, sc.true_wrist if sc is not None else None,
                                      forecasts=lambda: {p.name: p.runner.latest for p in self.pipelines})
        parts = [c for c in (self.scorer, self.recorder, self.rerun_log) if c is not None]
        if not parts:
            return None

        def consume(ring, idx):
            for c in parts:
                c(ring, idx)

        return consume

    def _render(self) -> None:
        if not self.opts.record or self.recorder is None or not self.recorder.t:
            return
        from stlie.evaluation.arm_video import render_arms

        try:
            path = render_arms(self.cfg.model, self.cfg.joint_names, np.asarray(self.recorder.t), self.recorder.tracks(), self.opts.record)
            self.summary["video"] = path
        except Exception as exc:  # noqa: BLE001 - a failed video must not lose the run's summary
            self.summary["notes"].append(f"video {self.opts.record} not written: {exc}")

    def _tick(self, now: float) -> bool:
        """One control period for every pipeline, recorded in the ring; False ends the run."""
        i, targets, age = self._tick_targets(now)
        cmds = self.safety.step_arms(targets, now, age, self.ring.q[i])
        return self._tick_commands(i, targets, cmds, self.safety.state_codes)

    def _tick_targets(self, now: float) -> tuple[int, list, float]:
        """A tick's first half: every pipeline's target and its robot's measured joints (ring slot, targets, data age)."""
        ring = self.ring
        age = (now - self.last_arrival) if self.last_arrival is not None else 1e9
        i = ring.slot()
        ring.t[i] = now
        ring.latency[i] = self.link.latency() if self.link is not None else self.opts.latency
        targets = []
        for p in self.pipelines:
            p.last_sample = None
            targets.append(p.target(now))
        self.arms.read_positions(ring.q[i])
        return i, targets, age

    def _tick_commands(self, i: int, targets: list, cmds: np.ndarray, codes: np.ndarray, commanded: bool = False) -> bool:
        """A tick's second half: the safety layer's commands (and states) to the robots and the ring; False ends the run.

        ``commanded``: the caller has already sent ``cmds`` to this session's robots (a lockstep
        driver commanding every session's arms as one group).
        """
        ring = self.ring
        ring.state[i] = codes  # list(SafetyState) order, as STATE_CODE
        ring.cmd[i] = cmds
        tracking = (codes == TRACKING_CODE).tolist()
        nan_q, nan_w = self._nan_rows
        sampled, wrists = [], []
        if not commanded:
            self.arms.command(cmds)
        for k, p in enumerate(self.pipelines):
            p.tracking_ticks += tracking[k]
            s = p.last_sample
            sampled.append(math.nan if s is None else s[0])
            wrists.append(nan_w if s is None else s[1])
            if p.runner.failed and self.fault is None:
                self.fault = f"the {p.name} predictor failed: {p.runner.failed}"
        # One row write each (not one per pipeline): this runs every tick.
        ring.target[i] = [nan_q if t is None else t for t in targets]
        ring.t_sample[i] = sampled
        ring.wrist[i] = wrists
        ring.commit()
        if self.fault is not None:
            return False
        return not (self.demo and ring.t[i] - self.start > self.opts.duration)

    def reference(self) -> Reference:
        """IK of every recording frame up to the run's duration (built once; a sweep hands one in through ``opts``)."""
        if self._reference is None:
            rec = self.rec
            keep = rec.times <= self.opts.duration + 0.5
            keep[: 2] = True
            clip = type(rec)(rec.name, rec.times[keep], rec.keypoints[keep])
            self._reference = Reference(clip, make_retargeter(self.cfg), self.cfg.retarget.arm)
        return self._reference

    def _scorer(self, **kw) -> Scorer:
        ref = self.reference()

        def joints(t: float):
            return None if self.start is None else ref.joints(t - self.start)

        def true_wrist(t: float):
            return None if self.start is None else ref.wrist(t - self.start)

        return Scorer(self.ring, joints, self._fk, true_wrist, self.opts.warmup_s, dt=1.0 / self.rate, **kw)

    def _start_monitor(self, stop: threading.Event, start: float) -> threading.Thread | None:
        return start_progress(self, stop, start) if self.opts.progress else None

    # --- results ------------------------------------------------------------------------
    def _summary(self, timing: LoopTiming) -> dict:
        n = min(self.ring.written, self.ring.capacity)
        lat = self.ring.latency[:n] if n else np.zeros(0)
        out: dict = {"robot": self.cfg.name, "method": self.opts.method, "control_rate_hz": self.rate,
                     "loop": timing.summary(), "link": self.link.stats() if self.link else {},
                     "latency_estimate_ms": float(np.median(lat) * 1000) if n else None, "notes": list(self.notes),
                     "fault": self.fault}
        if self.demo:
            out.update({"source": self.rec.name, "emulated_latency_ms": self.opts.latency * 1000, "jitter_ms": self.opts.jitter * 1000,
                        "loss": self.opts.loss, "duration_s": self.opts.duration})
        if self.consumer.overwritten:
            out["notes"].append(f"{self.consumer.overwritten} ticks were not scored (the scorer fell behind)")
        if self.consumer.log_error:
            out["notes"].append(self.consumer.log_error)
        for p in self.pipelines:
            r = p.runner
            pred = np.asarray(r.predict_s) * 1000
            entry = {"predict_p50_ms": float(np.percentile(pred, 50)) if len(pred) else None,
                     "predict_p99_ms": float(np.percentile(pred, 99)) if len(pred) else None,
                     "predictions": r.predictions, "fallbacks": r.fallbacks, "forecast_errors": r.errors,
                     "predictor_restarts": r.restarts, "horizon_frames_p50": float(np.median(r.horizons)) if r.horizons else None,
                     "sampled_beyond_prediction": p.beyond, "safety": dict(p.safety.counters), "state": p.safety.state.value,
                     "tracking_ticks": p.tracking_ticks}
            if self.scorer is not None:
                entry.update(self.scorer.summary(p.name, self.rate))
            out[p.name] = entry
        if out.get("compensated", {}).get("ee_rms_mm") and out.get("none", {}).get("ee_rms_mm"):
            out["ee_rms_reduction_pct"] = 100.0 * (1 - out["compensated"]["ee_rms_mm"] / out["none"]["ee_rms_mm"])
        out["problems"] = self._problems(out)
        return out

    def _problems(self, out: dict) -> list[str]:
        """What makes this run's numbers unreadable or its arm untrustworthy (the command exits 1 on any)."""
        problems = []
        if self.fault:
            problems.append(f"the run stopped on a fault: {self.fault}")
        for p in self.pipelines:
            e = out[p.name]
            if self.ring.written and not p.tracking_ticks:
                problems.append(f"the {p.name} arm never tracked the operator (state stayed {e['state']}); check the link and the operator stream")
            elif self.demo and e.get("scored_s", 0.0) < MIN_SCORED_S:
                problems.append(f"the {p.name} arm has only {e.get('scored_s', 0.0):.1f} s of scored tracking (need {MIN_SCORED_S:g} s): "
                                "use a longer recording or --duration")
        loop = out.get("loop") or {}
        if loop.get("ticks") and loop.get("overruns", 0) > MAX_OVERRUN_SHARE * (loop["ticks"] + loop["overruns"]):
            problems.append(f"the control loop missed {loop['overruns']} of {loop['ticks'] + loop['overruns']} ticks "
                            f"({self.rate:.0f} Hz asked): the machine is too loaded for real-time numbers")
        if self.link is not None and self.link.auth_problem():
            problems.append(f"link: {self.link.auth_problem()}")
        return problems if self.opts.strict else []

    def _log_header(self) -> list[str]:
        n = len(self.cfg.joint_names)
        head = ["t", "latency_est_s"] + [f"ref_q{j}" for j in range(n)] + ["true_wrist_x", "true_wrist_y", "true_wrist_z"]
        for p in self.pipelines:
            head += [f"{p.name}_state"] + [f"{p.name}_{k}{j}" for k in ("target", "cmd", "q") for j in range(n)]
            head += [f"{p.name}_sample_t"] + [f"{p.name}_forecast_wrist_{a}" for a in "xyz"] + [f"{p.name}_ee_{a}" for a in "xyz"]
        return head

    def _log_row(self, ring: TickRing, i: int) -> list:
        n = ring.n
        fmt = lambda a: ["" if not np.isfinite(v) else f"{v:.6f}" for v in np.atleast_1d(a)]  # noqa: E731
        ref = self.scorer.ref[i] if self.scorer is not None else np.full(n, np.nan)
        true_w = None
        if self.scorer is not None:
            ts = ring.t_sample[i, 0]
            true_w = self.scorer.true_wrist(ts) if np.isfinite(ts) else None
        row = [f"{ring.t[i]:.6f}", f"{ring.latency[i]:.4f}"] + fmt(ref) + fmt(true_w if true_w is not None else np.full(3, np.nan))
        for k, p in enumerate(self.pipelines):
            ee = self._fk(ring.q[i, k]) if self._fk is not None else np.full(3, np.nan)
            row += [STATES[ring.state[i, k]].value] + fmt(ring.target[i, k]) + fmt(ring.cmd[i, k]) + fmt(ring.q[i, k])
            row += fmt(ring.t_sample[i, k]) + fmt(ring.wrist[i, k]) + fmt(ee)
        return row
