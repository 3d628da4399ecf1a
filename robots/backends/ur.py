"""Universal Robots UR5/UR5e over ur_rtde: state from RTDE, motion by servoJ at the controller rate.

The ur_rtde clients live in a worker process that this backend starts on ``connect``. ur_rtde can
block without a deadline: with a controller that stops sending (cable pulled, frozen controller)
``RTDEControlInterface.disconnect()`` joins a thread stuck in its reconnect handshake and never
returns. In a worker, every call has a deadline and a hung worker is killed, so a fault is always
a :class:`RobotError` within bounded time, never a hang. The worker ignores SIGINT, so on Ctrl-C
this process still asks it for servoStop, stopScript and disconnect; if this process dies, the
worker sees the pipe close and does the same on its own.

Faults are sticky: once the state is stale, the robot is protective-stopped, or the control script
stops, no further command is sent until a new ``connect``.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from multiprocessing.connection import Connection
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from robots.config import RobotConfig
from robots.robot import JointState, RobotBase
from stlie.config import from_dict
from stlie.errors import ConfigError, RobotError, SafetyError

DASHBOARD_PORT, RTDE_PORT, SCRIPT_PORT = 29999, 30004, 30003
ROBOT_RUNNING = 7
SAFETY_NAMES = {1: "NORMAL", 2: "REDUCED", 3: "PROTECTIVE_STOP", 4: "RECOVERY", 5: "SAFEGUARD_STOP",
                6: "SYSTEM_EMERGENCY_STOP", 7: "ROBOT_EMERGENCY_STOP", 8: "VIOLATION", 9: "FAULT",
                12: "AUTOMATIC_MODE_SAFEGUARD_STOP", 13: "SYSTEM_THREE_POSITION_ENABLING_STOP"}
ROBOT_MODE_NAMES = {-1: "NO_CONTROLLER", 0: "DISCONNECTED", 1: "CONFIRM_SAFETY", 2: "BOOTING", 3: "POWER_OFF",
                    4: "POWER_ON", 5: "IDLE", 6: "BACKDRIVE", 7: "RUNNING"}
LIMIT_TOLERANCE = 1e-9  #: rad a command may exceed a limit by (float round-off only)
#: servoJ's speed and acceleration arguments are unused by the controller (UR script manual).
SERVO_SPEED, SERVO_ACCELERATION = 0.5, 0.5


@dataclass
class URSettings:
    """``backend:`` keys of a UR robot YAML; each can also be passed to :class:`URRobot` as an override."""

    host: str = ""  #: controller IP or name
    lookahead_time: float = 0.1  #: s, servoJ smoothing (0.03-0.2); the arm lags a ramp by about this
    gain: float = 300.0  #: servoJ proportional gain (100-2000)
    rtde_frequency: float = 0.0  #: Hz, RTDE and servoJ rate; 0 = control_rate_hz
    stale_after_s: float = 0.1  #: RTDE timestamp frozen this long -> connection fault
    connect_timeout_s: float = 2.0  #: TCP reachability check per port
    command_timeout_s: float = 1.0  #: deadline for one call into the ur_rtde worker
    start_timeout_s: float = 30.0  #: worker start + ur_rtde connect (script upload) deadline
    watchdog_hz: float = 0.0  #: > 0: the controller stops the script when no call arrives for 1/watchdog_hz s
    check_remote_control: bool = True  #: e-Series: refuse when the pendant is in local control
    verbose: bool = False  #: let ur_rtde print to this terminal


class URRobot(RobotBase):
    """A UR arm through ur_rtde (``type: ur``); implements :class:`robots.robot.Robot`."""

    def __init__(self, config: RobotConfig, **overrides: Any) -> None:
        self.config = config
        data = dict(config.backend)
        data.update({k: v for k, v in overrides.items() if v is not None})
        s = self.settings = from_dict(URSettings, data, where=f"robot '{config.name}' backend")
        if not s.host:
            raise ConfigError(f"robot '{config.name}': no controller address; set backend.host in its YAML "
                              f"or pass host=... (for the emulator: python -m sim.ur_controller --host 127.0.0.2)")
        if not 0.03 <= s.lookahead_time <= 0.2:
            raise ConfigError(f"robot '{config.name}': backend.lookahead_time {s.lookahead_time} s is outside "
                              f"servoJ's range 0.03..0.2 s")
        if not 100 <= s.gain <= 2000:
            raise ConfigError(f"robot '{config.name}': backend.gain {s.gain} is outside servoJ's range 100..2000")
        self.frequency = float(s.rtde_frequency or config.control_rate_hz)
        if not 1.0 <= self.frequency <= 500.0:
            raise ConfigError(f"robot '{config.name}': RTDE frequency {self.frequency} Hz outside 1..500 "
                              f"(500 on e-Series, 125 on CB3)")
        if s.watchdog_hz < 0 or s.stale_after_s <= 0 or s.command_timeout_s <= 0:
            raise ConfigError(f"robot '{config.name}': backend.stale_after_s and command_timeout_s must be > 0, "
                              f"watchdog_hz >= 0")
        self._lower = np.asarray(config.lower_limits, dtype=float)
        self._upper = np.asarray(config.upper_limits, dtype=float)
        self.max_step = float(config.safety.max_step)
        self._in_recheck = False
        self._proc: Any = None
        self._conn: Any = None
        self._fault: str | None = None
        self._stuck = False  #: a call timed out: the worker is blocked inside ur_rtde
        self._last_cmd: np.ndarray | None = None
        self._last_ts, self._ts_changed = -1.0, 0.0
        self.controller: dict[str, Any] = {}  #: version and frequency reported on connect
        self.shutdown_steps: list[str] = []  #: what the last disconnect ran, e.g. ["servoStop", "stopScript"]

    # ------------------------------------------------------------------ Robot protocol
    @property
    def host(self) -> str:
        return self.settings.host

    @property
    def connected(self) -> bool:
        return self._proc is not None and self._fault is None

    def connect(self) -> None:
        """Check the ports, start the ur_rtde worker, upload the control script and check the robot can move."""
        if self._proc is not None:
            return
        _require_sdk()
        for port, what in ((DASHBOARD_PORT, "dashboard server"), (RTDE_PORT, "RTDE"), (SCRIPT_PORT, "script port")):
            _probe(self.host, port, what, self.settings.connect_timeout_s)
        self._fault, self._stuck, self._last_cmd, self._last_ts = None, False, None, -1.0
        try:
            self._proc, self._conn = _start_worker(self.host)
            self._conn.send((asdict(self.settings), self.frequency))
            self.controller = self._receive("connect", self.settings.start_timeout_s)
            self._check(self._call(("state",)))
        except BaseException:
            self.disconnect()
            raise

    def read_state(self) -> JointState:
        """Joint positions and velocities from RTDE; raises RobotError on stale data or a safety stop."""
        state = self._call(("state",))
        self._check(state)
        return JointState(np.array(state["q"]), np.array(state["qd"]), time.monotonic())

    def command_positions(self, q: np.ndarray) -> np.ndarray:
        """servoJ to ``q`` (rad). Out-of-limit, non-finite or too-large steps raise SafetyError, nothing sent."""
        q = self.check_command(q)
        state = self._call(("servoj", q.tolist()))
        if not state.pop("sent"):
            self._check(state)
            self._set_fault(f"ur_rtde refused servoJ: {state.get('error') or 'unknown reason'}")
        self._last_cmd = q
        self._check(state)
        return q.copy()

    def move_to(self, q: np.ndarray, speed: float = 0.5, acceleration: float = 1.0) -> None:
        """Blocking moveJ to ``q`` (e.g. home before teleoperation); ends servo mode first."""
        q = self.check_command(q, step_check=False)
        d = float(np.max(np.abs(q - np.asarray(self.read_state().position))))
        duration = 2 * np.sqrt(d / acceleration) if d < speed**2 / acceleration else d / speed + speed / acceleration
        state = self._call(("movej", q.tolist(), float(speed), float(acceleration)), duration + 5.0)
        if not state.pop("sent"):
            self._set_fault(f"moveJ failed: {state.get('error') or 'ur_rtde returned False'}")
        self._last_cmd = None
        self._check(state)

    def disconnect(self) -> None:
        """servoStop, stopScript, close RTDE; always, never raises, bounded in time. Safe to call twice."""
        proc, conn = self._proc, self._conn
        self._proc = self._conn = None
        if proc is None:
            return
        try:
            self.shutdown_steps = []
            if conn is not None and proc.poll() is None:
                conn.send(("close",))
                # servoStop + stopScript + disconnect take < 1 s; a worker stuck in ur_rtde gets 2 s
                deadline = time.monotonic() + (2.0 if self._stuck else self.settings.command_timeout_s + 6.0)
                while conn.poll(max(0.0, deadline - time.monotonic())):
                    reply = conn.recv()  # skip a late answer to a call that timed out
                    if "steps" in reply:
                        self.shutdown_steps = reply["steps"]
                        break
        except (OSError, EOFError):
            pass
        finally:
            try:
                proc.wait(timeout=3.0)
            except subprocess.TimeoutExpired:  # stuck in ur_rtde: the OS closes its sockets
                proc.kill()
                proc.wait()
                self.shutdown_steps.append("killed")
            if conn is not None:
                conn.close()

    def __del__(self) -> None:
        if getattr(self, "_proc", None) is not None:
            try:
                self.disconnect()
            except Exception:
                pass

    # ------------------------------------------------------------------ checks
    def check_command(self, q: np.ndarray, step_check: bool = True) -> np.ndarray:
        """The last line of defence: the safety layer must already have clamped ``q``."""
        if self._fault is not None:
            raise RobotError(self._fault)
        if self._proc is None:
            raise RobotError(f"robot '{self.config.name}' is not connected; call connect() (or use 'with')")
        q = np.asarray(q, dtype=float)
        n = len(self.config.joint_names)
        if q.shape != (n,):
            raise SafetyError(f"robot '{self.config.name}': command must have shape ({n},), got {q.shape}; nothing sent")
        if not np.all(np.isfinite(q)):
            raise SafetyError(f"robot '{self.config.name}': refusing non-finite command {q.tolist()}; nothing sent")
        over = np.flatnonzero((q < self._lower - LIMIT_TOLERANCE) | (q > self._upper + LIMIT_TOLERANCE))
        if over.size:
            i = int(over[0])
            raise SafetyError(f"robot '{self.config.name}': {self.joint_names[i]} = {q[i]:.4f} rad is outside its "
                              f"limits [{self._lower[i]:.4f}, {self._upper[i]:.4f}]; nothing sent")
        if step_check:
            ref = self._last_cmd if self._last_cmd is not None else self.read_state().position
            step = np.abs(q - ref)
            if float(step.max()) > self.max_step + LIMIT_TOLERANCE:
                i = int(step.argmax())
                raise SafetyError(f"robot '{self.config.name}': {self.joint_names[i]} would jump {step[i]:.4f} rad "
                                  f"in one command (safety.max_step {self.max_step}); ramp there first "
                                  f"(safety layer start-up, or URRobot.move_to); nothing sent")
        return q

    def _check(self, st: dict[str, Any]) -> None:
        """Turn a worker state report into a sticky fault when the arm cannot be commanded."""
        if self._fault is not None:
            raise RobotError(self._fault)
        frozen, waited = False, 0.0
        if not st["program_running"] and not self._in_recheck:
            # A safety stop halts the control script; the controller may report the script's end a
            # few RTDE packets before the safety status. Look again so the message names the cause.
            # A closed connection can also end the script first: then RTDE has stopped too (no new
            # timestamp while it should stream at hundreds of Hz), and the message names the link.
            self._in_recheck = True
            try:
                before, t0 = st["timestamp"], time.monotonic()
                for _ in range(6):  # 50 ms, and up to 0.3 s while nothing new arrives (a VM stall)
                    time.sleep(0.05)
                    st = self._call(("state",))
                    if st["timestamp"] != before or not st["rtde_connected"]:
                        break
                frozen, waited = st["timestamp"] == before, time.monotonic() - t0
            finally:
                self._in_recheck = False
        now, host = time.monotonic(), self.host
        if not st["rtde_connected"]:
            self._set_fault(f"lost the RTDE connection to the UR controller at {host}:{RTDE_PORT}; stopped "
                            f"commanding. Check the network cable and the controller, then reconnect")
        if st["timestamp"] != self._last_ts:
            self._last_ts, self._ts_changed = st["timestamp"], now
        if frozen or now - self._ts_changed > self.settings.stale_after_s:
            self._set_fault(f"RTDE state from {host}:{RTDE_PORT} is stale: the controller timestamp has not "
                            f"advanced for {max(now - self._ts_changed, waited):.2f} s (connection lost or controller frozen); "
                            f"stopped commanding. Check the network and the controller, then reconnect")
        mode = st["safety_mode"]
        if mode == 3 or st["safety_bits"] & 0b100:
            self._set_fault(f"UR robot at {host} is in a protective stop; it stopped and no command is sent. "
                            f"Find the cause (collision, limit, too-fast command), then unlock it on the teach "
                            f"pendant or with the dashboard command 'unlock protective stop' ({host}:"
                            f"{DASHBOARD_PORT}), and reconnect")
        if mode in (6, 7) or st["safety_bits"] & 0b11100000:
            self._set_fault(f"UR robot at {host} is emergency-stopped; release the emergency-stop button, power "
                            f"on and release the brakes on the pendant, then reconnect")
        if mode not in (1, 2):
            self._set_fault(f"UR robot at {host} is in safety mode {SAFETY_NAMES.get(mode, mode)}; clear it on the "
                            f"teach pendant (safeguard inputs, or restart safety), then reconnect")
        if st["robot_mode"] != ROBOT_RUNNING:
            self._set_fault(f"UR robot at {host} is in robot mode {ROBOT_MODE_NAMES.get(st['robot_mode'], '?')}, "
                            f"not RUNNING: power it on and release the brakes (pendant, or dashboard 'power on' "
                            f"then 'brake release'), then reconnect")
        if not st["program_running"]:
            self._set_fault(f"the ur_rtde control script is no longer running on {host} (stopped on the pendant, "
                            f"by the RTDE watchdog, or replaced by another program); reconnect to upload it again")

    def _set_fault(self, message: str) -> None:
        self._fault = f"robot '{self.config.name}': {message}"
        raise RobotError(self._fault)

    def _call(self, msg: tuple, timeout: float | None = None) -> dict[str, Any]:
        if self._fault is not None:
            raise RobotError(self._fault)
        if self._conn is None:
            raise RobotError(self._fault or f"robot '{self.config.name}' is not connected; call connect() first")
        try:
            self._conn.send(msg)
        except OSError:
            pass  # the worker is gone; _receive reports it
        return self._receive(msg[0], timeout)

    def _receive(self, what: str, timeout: float | None = None) -> dict[str, Any]:
        timeout = self.settings.command_timeout_s if timeout is None else timeout
        reply = None
        try:
            if self._conn.poll(timeout):
                reply = self._conn.recv()
        except (EOFError, OSError):
            code = self._proc.poll() if self._proc is not None else None
            self._set_fault(f"the ur_rtde worker for {self.host} exited (code {code}); set backend.verbose: true "
                            f"to see ur_rtde's own messages")
        if reply is None:
            self._stuck = True
            self._set_fault(f"no answer from ur_rtde within {timeout:.1f} s for '{what}' (controller {self.host} "
                            f"unresponsive); stopped commanding")
        if "fatal" in reply:
            self._set_fault(reply["fatal"])
        return reply


def _start_worker(host: str) -> tuple[subprocess.Popen, Connection]:
    """A fresh interpreter for the ur_rtde clients, joined to this one by a socket pair.

    Its own session keeps the terminal's Ctrl-C away from it: this process handles Ctrl-C and then
    asks the worker for servoStop/stopScript. (No multiprocessing spawn: that re-runs the user's
    main script in the child.)
    """
    ours, theirs = socket.socketpair()
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env = {**os.environ, "PYTHONPATH": root + os.pathsep + os.environ.get("PYTHONPATH", "")}
    code = "import sys; from robots.backends.ur import _worker_entry; _worker_entry(int(sys.argv[1]))"
    try:
        proc = subprocess.Popen([sys.executable, "-c", code, str(theirs.fileno())], pass_fds=(theirs.fileno(),),
                                env=env, start_new_session=True, stdin=subprocess.DEVNULL)
    finally:
        theirs.close()
    return proc, Connection(ours.detach())


def _require_sdk() -> None:
    try:
        import rtde_control  # noqa: F401  (imported here only to fail early and clearly)
        import rtde_receive  # noqa: F401
    except ImportError as exc:
        raise RobotError("the UR backend needs the ur_rtde package (modules rtde_control, rtde_receive): "
                         "pip install ur-rtde") from exc


def _probe(host: str, port: int, what: str, timeout: float) -> None:
    """A plain TCP connect, so an unreachable controller is named by host and port before ur_rtde tries."""
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except socket.timeout as exc:
        raise RobotError(f"UR controller at {host}:{port} ({what}) did not answer within {timeout:.1f} s: check "
                         f"backend.host, the network and that the robot is on") from exc
    except OSError as exc:
        raise RobotError(f"cannot connect to the UR controller at {host}:{port} ({what}): "
                         f"{exc.strerror or exc}. Check backend.host and that the controller (or "
                         f"python -m sim.ur_controller --host {host}) is running") from exc


# ---------------------------------------------------------------------- worker process
class _Worker:
    """The ur_rtde clients of one controller; runs in the worker process only."""

    def __init__(self, settings: dict[str, Any], frequency: float) -> None:
        import dashboard_client
        import rtde_control
        import rtde_receive

        self.s, self.host, self.frequency = settings, settings["host"], frequency
        self.c = self.r = None
        self.version = ""
        db = dashboard_client.DashboardClient(self.host)
        db.connect(int(settings["connect_timeout_s"] * 1000))
        try:
            self.version = db.polyscopeVersion()
            parts = [int(p) for p in self.version.split(".")[:2]]
            if settings["check_remote_control"] and parts >= [5, 6] and not db.isInRemoteControl():
                raise _Refused(f"UR robot at {self.host} is in local control, so it ignores remote programs: "
                               f"enable remote control on the teach pendant (Settings > System > Remote Control, "
                               f"then select Remote in the top-right corner of the pendant) and connect again")
        finally:
            db.disconnect()
        self.r = rtde_receive.RTDEReceiveInterface(self.host, frequency)
        st = self.state()  # a safety stop or a powered-off arm would make the script upload time out
        if st["safety_mode"] not in (1, 2) or st["robot_mode"] != ROBOT_RUNNING:
            raise _Refused(f"UR robot at {self.host} cannot move: robot mode "
                           f"{ROBOT_MODE_NAMES.get(st['robot_mode'], st['robot_mode'])}, safety mode "
                           f"{SAFETY_NAMES.get(st['safety_mode'], st['safety_mode'])}. Power it on, release the "
                           f"brakes and clear any stop on the pendant (or dashboard 'power on', 'brake release', "
                           f"'unlock protective stop'), then connect again")
        self.c = rtde_control.RTDEControlInterface(self.host, frequency)
        self.dt = 1.0 / frequency
        self.watchdog = settings["watchdog_hz"] > 0
        if self.watchdog and not self.c.setWatchdog(settings["watchdog_hz"]):
            self.c.stopScript()
            raise _Refused(f"the controller at {self.host} did not accept the RTDE watchdog "
                           f"({settings['watchdog_hz']} Hz); set backend.watchdog_hz: 0 to run without it")

    def hello(self) -> dict[str, Any]:
        return {"polyscope": self.version, "frequency": self.frequency}

    def state(self) -> dict[str, Any]:
        r, c = self.r, self.c
        return {"timestamp": r.getTimestamp(), "rtde_connected": r.isConnected() and (c is None or c.isConnected()),
                "q": r.getActualQ(), "qd": r.getActualQd(), "safety_mode": r.getSafetyMode(),
                "safety_bits": r.getSafetyStatusBits(), "robot_mode": r.getRobotMode(),
                "runtime_state": r.getRuntimeState(),
                "program_running": c.isProgramRunning() if c is not None else False}

    def servoj(self, q: list[float]) -> dict[str, Any]:
        s = self.s
        try:
            sent = self.c.servoJ(q, SERVO_SPEED, SERVO_ACCELERATION, self.dt, s["lookahead_time"], s["gain"])
            error = None if sent else "servoJ returned False"
        except RuntimeError as exc:  # ur_rtde's reconnect attempt failed
            sent, error = False, str(exc)
        return {**self.state(), "sent": bool(sent), "error": error}

    def movej(self, q: list[float], speed: float, acceleration: float) -> dict[str, Any]:
        try:
            self.c.servoStop()
            sent, error = self.c.moveJ(q, speed, acceleration), None
        except RuntimeError as exc:
            sent, error = False, str(exc)
        return {**self.state(), "sent": bool(sent), "error": error}

    def fresh(self, wait_s: float = 0.5) -> bool:
        """True when the controller still streams: connected and the timestamp moves within ``wait_s``."""
        if self.r is None or not self.r.isConnected():
            return False
        t0, end = self.r.getTimestamp(), time.monotonic() + wait_s
        while time.monotonic() < end:
            if self.r.getTimestamp() != t0:
                return True
            time.sleep(0.002)
        return False

    def shutdown(self) -> list[str]:
        """servoStop, stopScript, disconnect: whatever of it a live controller can still take."""
        steps: list[str] = []
        if not self.fresh():
            return ["skipped: controller not streaming"]  # any ur_rtde call could now block for good
        c = self.c
        try:
            if c is not None and c.isProgramRunning():
                steps.append("servoStop" if c.servoStop() else "servoStop failed")
                c.stopScript()
                steps.append("stopScript")
            elif self.r.getRuntimeState() == 4:  # paused by a protective stop: stop it so 'play' cannot resume it
                import dashboard_client

                db = dashboard_client.DashboardClient(self.host)
                db.connect(int(self.s["connect_timeout_s"] * 1000))
                db.stop()
                db.disconnect()
                steps.append("dashboard stop")
        except RuntimeError as exc:
            steps.append(f"error: {exc}")
        # Each ur_rtde disconnect sleeps 0.5 s (releasing the GIL): run them side by side.
        threads = [threading.Thread(target=x.disconnect) for x in (c, self.r) if x is not None]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        steps.append("disconnect")
        return steps


class _Refused(Exception):
    """The robot is reachable but not in a state to be driven; the message names the fix."""


def _connect_error(exc: BaseException, host: str) -> str:
    text = str(exc)
    if isinstance(exc, _Refused):
        return text
    if "remote control" in text:
        return (f"UR robot at {host} is not in remote control: enable it on the teach pendant "
                f"(Settings > System > Remote Control, then select Remote) and connect again")
    if "control script" in text:
        return (f"the controller at {host} did not start ur_rtde's control script ({text}): check it is "
                f"powered on, brakes released, no protective stop, remote control enabled")
    if "not found by the controller" in text:
        return f"the controller at {host} lacks RTDE variables ur_rtde needs ({text}); update PolyScope"
    if "already in use" in text:
        return (f"the RTDE input registers of {host} are in use by another client or fieldbus ({text}); "
                f"disconnect it (EtherNet/IP, PROFINET, MODBUS) and connect again")
    return f"ur_rtde could not connect to {host}: {type(exc).__name__}: {text}"


def _raise_exit(*_: object) -> None:
    raise SystemExit(0)


def _worker_entry(fd: int) -> None:
    """Worker process: serve state/servoj/movej/close requests until 'close' or the socket closes."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C belongs to the parent, which asks us to stop
    signal.signal(signal.SIGTERM, _raise_exit)
    conn = Connection(fd)
    try:
        settings, frequency = conn.recv()
    except (EOFError, OSError):
        os._exit(0)
    _worker_main(conn, settings, frequency)


def _worker_main(conn: Connection, settings: dict[str, Any], frequency: float) -> None:
    if not settings["verbose"]:  # ur_rtde prints progress to stdout/stderr
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, 1)
        os.dup2(null, 2)
    worker, closing = None, False
    try:
        try:
            worker = _Worker(settings, frequency)
        except Exception as exc:
            conn.send({"fatal": _connect_error(exc, settings["host"])})
            return
        conn.send(worker.hello())
        while True:
            msg = conn.recv()
            if msg[0] == "state":
                if worker.watchdog:  # every call proves this side is alive; servoJ feeds it too
                    worker.c.kickWatchdog()
                conn.send(worker.state())
            elif msg[0] == "servoj":
                conn.send(worker.servoj(msg[1]))
            elif msg[0] == "movej":
                conn.send(worker.movej(*msg[1:]))
            elif msg[0] == "close":
                closing = True
                break
    except (EOFError, OSError, SystemExit):
        pass  # parent gone or terminated: fall through to the shutdown below
    finally:
        steps = worker.shutdown() if worker is not None else []
        if closing:
            try:
                conn.send({"steps": steps})
            except OSError:
                pass
        os._exit(0)  # skip ur_rtde's destructors: with a dead peer they can block
