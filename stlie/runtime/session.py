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

import csv
import os
import secrets
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from robots.config import RobotConfig, load_robot_config
from robots.registry import make_robot
from robots.retarget import make_retargeter
from robots.safety import SafetyLayer, SafetyState
from stlie.errors import ConfigError
from stlie.models.predictor import make_predictor
from stlie.representation import torso_frame
from stlie.runtime.control_loop import LoopTiming, run_loop
from stlie.runtime.history import HistoryBuffer
from stlie.runtime.predictor_runner import PredictorRunner, RemotePredictor
from stlie.runtime.sources import load_source
from stlie.features import arm_lie_to_torso_keypoints
from stlie.runtime.trajectory import geodesic_blend, side_keypoints
from stlie.skeleton import ARM, arm_keypoints_with_root


@dataclass
class RunOptions:
    robot: str = "sim"
    method: str = "sthrn"
    checkpoint: str | None = None
    latency: float = 0.2  #: s, emulated one-way delay
    jitter: float = 0.01  #: s, std of the emulated delay
    loss: float = 0.0
    source: str | None = None
    source_rate: float = 30.0
    duration: float = 30.0
    log: str | None = None
    listen: int | None = None
    host: str | None = None
    port: str | None = None  #: serial port override for servo arms
    insecure: bool = False
    key: str | None = None
    compare: bool = True
    view: bool = False
    seed: int = 0
    rate_hz: float | None = None  #: control rate override
    warmup_s: float = 2.0  #: excluded from the summary after the arm first tracks
    progress: bool = True
    realtime_sim: bool = True
    predictor_process: bool = True  #: run the model in its own process (keeps the GIL free for the loop)


@dataclass
class Pipeline:
    """One robot driven by one predictor: sample -> retarget -> safety -> command."""

    name: str
    runner: PredictorRunner
    robot: object
    retargeter: object
    safety: SafetyLayer
    side: str
    lead_s: float
    ee: object = None  #: q -> end-effector position, for the summary
    rows: list = field(default_factory=list)
    beyond: int = 0
    smooth_s: float = 0.03  #: time constant of the low-pass between consecutive forecasts
    _cache: tuple = (None, None)  #: (trajectory, target) when the trajectory is a single held frame
    _shown: np.ndarray | None = None  #: the filtered frame sent to the retargeter last tick
    _last_t: float | None = None

    def sample(self, now: float) -> np.ndarray | None:
        """Torso-frame keypoints the robot should be at when this tick's command lands.

        Each new forecast starts from a newer observation, so it differs a little (measured
        p99 15 mm at the wrist) from the last one at the same instant. A first-order low-pass
        on SO(3) with time constant ``smooth_s`` takes those steps out of the command instead of
        leaving them to the acceleration limit; sampling ``smooth_s`` further ahead cancels the
        filter's lag on a steady motion.
        """
        traj = self.runner.latest
        if traj is None:
            return None
        t = now + self.lead_s + self.smooth_s
        frame, beyond = traj.sample_frame(t)
        self.beyond += beyond
        if self._shown is None or self._last_t is None or self.smooth_s <= 0:
            self._shown = frame
        else:
            beta = 1.0 - np.exp(-max(now - self._last_t, 0.0) / self.smooth_s)
            self._shown = geodesic_blend(self._shown, frame, beta)
        self._last_t = now
        return arm_lie_to_torso_keypoints(self._shown, traj.lengths)

    def tick(self, now: float, data_age: float) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
        traj = self.runner.latest
        target = None
        if traj is not None and len(traj.frames) == 1 and self._cache[0] is traj:
            target = self._cache[1]  # a held pose retargets to the same joints: skip the IK
        elif traj is not None:
            kp = self.sample(now) if len(traj.frames) > 1 else traj.sample_keypoints(now)[0]
            target = self.retargeter.retarget(side_keypoints(kp, self.side), self.side)
            self._cache = (traj, target)
        current = self.robot.read_state().position
        cmd = self.safety.step(target, now, data_age, current)
        self.robot.command_positions(cmd)
        return target, cmd, current


def torso_keypoints(world_kp: np.ndarray) -> np.ndarray:
    """(6, 3) z-up world keypoints -> the same in the operator's torso frame."""
    pts = arm_keypoints_with_root(world_kp)
    return torso_frame(ARM, pts).to_local(pts)[1:]


def _operator_side(conn, source: str | None, source_rate: float, target: tuple, key: str | None, insecure: bool,
                   delay: float, jitter: float, loss: float, seed: int, start: float) -> None:
    """The operator's world, in its own process: the recording played over the emulated link."""
    from sim.link_emulator import LinkEmulator
    from stlie.link import OperatorLink

    rec = load_source(source, source_rate)
    emulator = LinkEmulator(target, delay=delay, jitter=jitter, loss=loss, seed=seed)
    operator = OperatorLink(emulator.address, key=key, insecure=insecure)
    conn.send("ready")
    try:
        for t, kp in zip(rec.times, rec.keypoints):
            wait = start + t - time.monotonic()
            if wait > 0 and conn.poll(wait):
                break  # told to stop
            operator.send_frame(kp.astype(np.float32), time.monotonic())
        conn.poll(None)  # keep answering pings until the robot side is done
    finally:
        conn.send({"emulator": emulator.stats(), "operator": operator.stats()})
        operator.close()
        emulator.close()


class Session:
    def __init__(self, opts: RunOptions):
        self.opts = opts
        self.cfg: RobotConfig = load_robot_config(opts.robot)
        if opts.host:
            self.cfg.backend["host"] = opts.host
        if opts.port:
            self.cfg.backend["port"] = opts.port
        self.rate = opts.rate_hz or self.cfg.control_rate_hz
        self.demo = opts.listen is None
        self.rec = load_source(opts.source, opts.source_rate) if self.demo else None
        if self.demo and opts.duration > self.rec.duration_s:
            opts.duration = self.rec.duration_s
        self.history = HistoryBuffer(rate_hz=25.0)
        self.last_arrival: float | None = None
        self.link = None
        self.latency_log: list[float] = []
        self.world_stats: dict = {}

    # --- wiring -------------------------------------------------------------------------
    def _key(self) -> str | None:
        if self.opts.insecure:
            return None
        key = self.opts.key or os.environ.get("STLIE_LINK_KEY")
        if key is None and self.demo:
            key = secrets.token_hex(16)  # both ends live in this process: a fresh key per run
        if key is None:
            raise ConfigError("no link key: set STLIE_LINK_KEY (the same on the operator side) or pass --insecure on both ends")
        return key

    def _on_frame(self, ev) -> None:
        if self.history.add(ev.t_capture, np.asarray(ev.data)):
            self.last_arrival = ev.t_arrival
            for p in self.pipelines:
                p.runner.notify()

    def _pipeline(self, name: str, method: str, robot) -> Pipeline:
        checkpoint = self.opts.checkpoint if method == "sthrn" else None
        if method == "sthrn" and self.opts.predictor_process:
            predictor = RemotePredictor(method, "arm_lie", checkpoint)
        else:
            predictor = make_predictor(method, "arm_lie", checkpoint=checkpoint)
        runner = PredictorRunner(predictor, self.history, self.cfg.actuation_lead_s, lambda: self.link.latency() if self.link else self.opts.latency)
        fk = getattr(getattr(robot, "arm", None), "fk", None)
        if fk is None and self.cfg.model:  # hardware: the robot's MuJoCo model gives the end effector
            from sim.mujoco_arm import MujocoArm

            fk = MujocoArm(self.cfg.model, ee_site=self.cfg.retarget.ee_site).fk
        return Pipeline(name, runner, robot, make_retargeter(self.cfg), SafetyLayer(self.cfg, 1.0 / self.rate), self.cfg.retarget.arm, self.cfg.actuation_lead_s, fk)

    def _make_robots(self):
        main = make_robot(self.cfg, **({"realtime": self.opts.realtime_sim, "viewer": self.opts.view} if self.cfg.type == "sim" else {}))
        robots = [("compensated" if self.opts.method != "none" else "none", self.opts.method, main)]
        if self.opts.compare and self.demo and self.opts.method != "none" and self.cfg.type == "sim":
            robots.append(("none", "none", make_robot(self.cfg, realtime=self.opts.realtime_sim)))
        return robots

    # --- run ----------------------------------------------------------------------------
    def run(self) -> dict:
        import multiprocessing as mp

        from stlie.link import RobotLink

        opts = self.opts
        key = self._key()
        robots = self._make_robots()
        self.pipelines = [self._pipeline(name, method, robot) for name, method, robot in robots]
        reference = make_retargeter(self.cfg) if self.demo else None
        ref_fk = self.pipelines[0].ee
        stop = threading.Event()
        operator_side = op_conn = None
        monitor = None
        timing = LoopTiming(self.rate)
        switch = sys.getswitchinterval()
        # The predictor thread holds the GIL between torch ops; switch threads every 1 ms
        # (default 5 ms) so the control loop is never kept waiting a whole period.
        sys.setswitchinterval(0.001)
        self.link = RobotLink(opts.listen or 0, host="0.0.0.0" if opts.listen else "127.0.0.1", key=key, insecure=opts.insecure,
                              fallback_latency_s=opts.latency, on_frame=self._on_frame)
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
                start = time.monotonic() + 3.0
                operator_side = ctx.Process(target=_operator_side, daemon=True, name="operator", args=(
                    child, opts.source, opts.source_rate, self.link.address, key, opts.insecure,
                    opts.latency, opts.jitter, opts.loss, opts.seed, start))
                operator_side.start()
                if not op_conn.poll(30.0):
                    raise ConfigError("the operator process did not start within 30 s")
                op_conn.recv()
            else:
                start = time.monotonic()
            monitor = self._start_monitor(stop, start)
            ref_rows: list = []

            def tick(now: float) -> bool:
                age = (now - self.last_arrival) if self.last_arrival is not None else 1e9
                ref_rows.append((now, None))
                for p in self.pipelines:
                    target, cmd, current = p.tick(now, age)
                    p.rows.append((now, cmd, current, p.safety.state, target))
                self.latency_log.append(self.link.latency())
                return not (self.demo and now - start > opts.duration)

            timing = run_loop(tick, self.rate, None if self.demo else opts.duration, stop)
        finally:
            sys.setswitchinterval(switch)
            stop.set()
            if monitor is not None:
                monitor.join(timeout=1.0)
            for p in self.pipelines:
                p.runner.stop()
            if operator_side is not None:
                op_conn.send("stop")
                if op_conn.poll(5.0):
                    self.world_stats = op_conn.recv()
                operator_side.join(timeout=5.0)
                if operator_side.is_alive():
                    operator_side.kill()
            self.link.close()
            for _, _, robot in robots:
                try:
                    robot.disconnect()
                except Exception as exc:  # keep disconnecting the others
                    print(f"warning: disconnect failed: {exc}", file=sys.stderr)
        if reference is not None:  # the true operator pose at every tick, retargeted after the run
            side = self.cfg.retarget.arm
            ref_rows = [(now, reference.retarget(side_keypoints(torso_keypoints(self.rec.at(now - start)), side), side) if now >= start else None)
                        for now, _ in ref_rows]
        summary = self._summary(timing, ref_rows, ref_fk)
        if opts.log:
            self._write_log(opts.log, ref_rows)
        return summary

    def _start_monitor(self, stop: threading.Event, start: float) -> threading.Thread | None:
        if not self.opts.progress:
            return None

        def show() -> None:
            while not stop.wait(0.5):
                el = time.monotonic() - start
                states = " ".join(f"{p.name}:{p.safety.state.value}" for p in self.pipelines)
                lat = self.link.latency() * 1000 if self.link else float("nan")
                sys.stderr.write(f"\r  {el:5.1f}/{self.opts.duration:.0f} s  latency {lat:5.0f} ms  frames {self.link.stats().get('accepted', 0):5d}  {states}   ")
                sys.stderr.flush()
            sys.stderr.write("\n")

        th = threading.Thread(target=show, name="progress", daemon=True)
        th.start()
        return th

    # --- results ------------------------------------------------------------------------
    def _summary(self, timing: LoopTiming, ref_rows: list, ref_fk) -> dict:
        out: dict = {"robot": self.cfg.name, "method": self.opts.method, "control_rate_hz": self.rate,
                     "loop": timing.summary(), "link": self.link.stats() if self.link else {},
                     "latency_estimate_ms": float(np.median(self.latency_log) * 1000) if self.latency_log else None}
        if self.demo:
            out.update({"source": self.rec.name, "emulated_latency_ms": self.opts.latency * 1000, "jitter_ms": self.opts.jitter * 1000, "loss": self.opts.loss})
        for p in self.pipelines:
            r = p.runner
            pred = np.asarray(r.predict_s) * 1000
            entry = {"predict_p50_ms": float(np.percentile(pred, 50)) if len(pred) else None,
                     "predict_p99_ms": float(np.percentile(pred, 99)) if len(pred) else None,
                     "predictions": len(pred), "fallbacks": r.fallbacks, "horizon_frames_p50": float(np.median(r.horizons)) if r.horizons else None,
                     "sampled_beyond_prediction": p.beyond, "safety": dict(p.safety.counters)}
            if self.demo and ref_rows:
                entry.update(self._errors(p, ref_rows, ref_fk))
            out[p.name] = entry
        if out.get("compensated", {}).get("ee_rms_mm") and out.get("none", {}).get("ee_rms_mm"):
            out["ee_rms_reduction_pct"] = 100.0 * (1 - out["compensated"]["ee_rms_mm"] / out["none"]["ee_rms_mm"])
        return out

    def _errors(self, p: Pipeline, ref_rows: list, ref_fk) -> dict:
        """Errors of the robot's actual pose against the pose the true operator motion asks for."""
        tracking = [i for i, row in enumerate(p.rows) if row[3] == SafetyState.TRACKING and ref_rows[i][1] is not None]
        if not tracking:
            return {"ee_rms_mm": None}
        t_first = p.rows[tracking[0]][0]
        idx = [i for i in tracking if p.rows[i][0] >= t_first + self.opts.warmup_s]
        if len(idx) < 10:
            return {"ee_rms_mm": None}
        q_act = np.array([p.rows[i][2] for i in idx])
        q_ref = np.array([ref_rows[i][1] for i in idx])
        jerr = q_act - q_ref
        res = {"joint_rms_rad": float(np.sqrt(np.mean(jerr**2))), "samples": len(idx)}
        if ref_fk is not None:
            e = np.linalg.norm(np.array([ref_fk(a) - ref_fk(b) for a, b in zip(q_act, q_ref)]), axis=1) * 1000
            res.update({"ee_rms_mm": float(np.sqrt(np.mean(e**2))), "ee_p95_mm": float(np.percentile(e, 95))})
        return res

    def _write_log(self, path: str, ref_rows: list) -> None:
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            n = len(self.cfg.joint_names)
            head = ["t", "latency_est_s"] + [f"ref_q{j}" for j in range(n)]
            for p in self.pipelines:
                head += [f"{p.name}_state"] + [f"{p.name}_{k}{j}" for k in ("target", "cmd", "q") for j in range(n)]
            w.writerow(head)
            for i, (t, q_ref) in enumerate(ref_rows):
                row = [f"{t:.6f}", f"{self.latency_log[i]:.4f}"] + (list(np.round(q_ref, 6)) if q_ref is not None else [""] * n)
                for p in self.pipelines:
                    _, cmd, cur, state, target = p.rows[i]
                    tgt = list(np.round(target, 6)) if target is not None else [""] * n
                    row += [state.value] + tgt + list(np.round(cmd, 6)) + list(np.round(cur, 6))
                w.writerow(row)


def format_summary(s: dict) -> str:
    lines = [f"== teleop run summary: robot {s['robot']}, method {s['method']} =="]
    if "source" in s:
        lines.append(f"source: {s['source']}; emulated link {s['emulated_latency_ms']:.0f} ms +- {s['jitter_ms']:.0f} ms jitter, loss {s['loss']:.1%}")
    if s.get("latency_estimate_ms") is not None:
        lines.append(f"estimated one-way latency: {s['latency_estimate_ms']:.0f} ms")
    for name in ("compensated", "none"):
        e = s.get(name)
        if not e:
            continue
        if e.get("ee_rms_mm") is not None:
            lines.append(f"{name:>12}: end-effector error RMS {e['ee_rms_mm']:6.1f} mm, p95 {e['ee_p95_mm']:6.1f} mm; joint RMS {np.degrees(e['joint_rms_rad']):5.2f} deg")
        if e.get("predict_p50_ms") is not None:
            lines.append(f"{'':>12}  prediction {e['predict_p50_ms']:.2f} ms p50, {e['predict_p99_ms']:.2f} ms p99 over {e['predictions']} frames")
    if "ee_rms_reduction_pct" in s:
        lines.append(f"compensation reduces end-effector RMS error by {s['ee_rms_reduction_pct']:.1f}%")
    loop = s.get("loop", {})
    if loop:
        lines.append(f"control loop {s['control_rate_hz']:.0f} Hz: period p50 {loop['period_p50_ms']:.3f} ms, p99 {loop['period_p99_ms']:.3f} ms, "
                     f"jitter std {loop['jitter_std_ms']:.3f} ms, compute p99 {loop['compute_p99_ms']:.2f} ms, overruns {loop['overruns']}")
    link = s.get("link", {})
    if link:
        dropped = {k: v for k, v in link.items() if k.startswith("drop_") and v}
        lines.append(f"link: {link.get('accepted', 0)} frames accepted, {link.get('dropped', 0)} dropped {dropped if dropped else ''}")
    return "\n".join(lines)
