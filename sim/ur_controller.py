"""A Universal Robots controller emulator for the real ``ur_rtde`` client, on loopback.

It serves, on its own address 127.0.0.N (Linux routes all of 127/8 to lo, so the fixed UR ports
never collide between emulators):

- RTDE (30004): version negotiation, controller version, text messages, output/input recipes
  (NOT_FOUND for unknown names, IN_USE for registers another connection owns), start/pause,
  output data at the controller rate (500 Hz e-Series, 125 Hz CB3), input registers;
- the dashboard server (29999): the text commands ur_rtde and operators use;
- script ports (30001-30003): a program arriving there is not interpreted as URScript; when it is
  ur_rtde's ``rtde_control`` script, the script's register handshake is emulated instead
  (``output_int_register_0`` 1 = ready, 2 = done; command word in ``input_int_register_0``);
- a JSON-lines control port (30100) for tests: status, event log and fault injection, one request
  per line, e.g. ``{"op": "protective_stop"}``; ops: status, events (since), protective_stop,
  emergency_stop, remote_control (value), set_joints (q), drop (mode "close": close and refuse
  every UR port; "silence": RTDE stops answering), restore, shutdown.

Control-script commands acted on: moveJ 1, speedJ 9, servoJ 11, speedStop 15, servoStop 16,
stopJ 34, setWatchdog 35 (rtde_set_watchdog on input_int_register_0, action "stop"), stopScript
255. Any other command is acknowledged (done) and logged as ``unsupported_command``.

Joints follow servoJ through a first-order lookahead filter (time constant = lookahead_time) and a
critically damped second-order servo (natural frequency gain/2 rad/s), so a ramp lags by
lookahead_time + 4/gain; moveJ follows a synchronised trapezoid; both stay inside the model's
velocity and acceleration limits and are integrated at the controller rate.

The parts, one module each: ``sim.ur_arm`` (model specs, kinematics, the joint plant),
``sim.ur_script`` (controller state and the control script's commands), ``sim.ur_rtde_server``,
``sim.ur_dashboard``; this module serves them on their ports (and the test control port) and
starts them in a process of their own.

Run it: ``python -m sim.ur_controller --host 127.0.0.2 --model ur5e``. Start it in its own
process (:class:`URControllerProcess` does): ur_rtde keeps the GIL while it blocks, so an
emulator on a thread of the client's interpreter deadlocks.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from typing import Any

import numpy as np

from sim.ur_arm import MODELS
from sim.ur_dashboard import dashboard_reply
from sim.ur_rtde_server import RTDESession, _Conn
from sim.ur_script import Controller, _program_name

RTDE_PORT, DASHBOARD_PORT, SCRIPT_PORTS, CONTROL_PORT = 30004, 29999, (30001, 30002, 30003), 30100
UR_PORTS = (RTDE_PORT, DASHBOARD_PORT, *SCRIPT_PORTS)


class Emulator:
    """Listeners, sessions and the controller cycle of one emulated UR controller."""

    def __init__(self, host: str, ctl: Controller, control_port: int = CONTROL_PORT, verbose: bool = False) -> None:
        self.host, self.ctl, self.control_port, self.verbose = host, ctl, control_port, verbose
        self.sessions: list[RTDESession] = []
        self.input_owner: dict[str, RTDESession] = {}
        self.others: list[_Conn] = []  #: dashboard and script connections
        self.listeners: dict[int, socket.socket] = {}
        self.rtde_silent = False
        self.shutdown = threading.Event()
        self.late_cycles = 0  #: times the OS starved the cycle thread by more than 20 cycles
        self.max_gap = 0.0  #: longest time between two controller cycles (s)

    # -- sockets ---------------------------------------------------------------------------------------
    def listen(self, ports: tuple[int, ...]) -> None:
        for port in ports:
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind((self.host, port))
            except OSError as exc:
                s.close()
                raise OSError(f"cannot listen on {self.host}:{port} ({exc.strerror}); pick another 127.0.0.N "
                              f"with --host") from exc
            s.listen(16)
            self.listeners[port] = s
            threading.Thread(target=self._accept, args=(port, s), daemon=True, name=f"accept-{port}").start()

    def _accept(self, port: int, lsock: socket.socket) -> None:
        while not self.shutdown.is_set():
            try:
                sock, peer = lsock.accept()
            except OSError:
                return  # listener closed (drop fault or shutdown)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if port == RTDE_PORT:
                session = RTDESession(self, sock, peer)
                with self.ctl.lock:
                    self.sessions.append(session)
                    self.ctl.log("rtde_connected", peer=str(peer))
                target = session.run
            elif port == DASHBOARD_PORT:
                target = self._dashboard
            elif port == self.control_port:
                target = self._control
            else:
                target = self._script
            args = () if port == RTDE_PORT else (_Conn(sock), port)
            threading.Thread(target=target, args=args, daemon=True, name=f"conn-{port}").start()

    def _lines(self, conn: _Conn):
        buf = b""
        while True:
            try:
                data = conn.sock.recv(65536)
            except OSError:
                return
            if not data:
                return
            buf += data
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                yield line.decode(errors="replace")

    def _dashboard(self, conn: _Conn, port: int) -> None:
        self.others.append(conn)
        conn.send(b"Connected: Universal Robots Dashboard Server\n")
        for line in self._lines(conn):
            with self.ctl.lock:
                reply, close = dashboard_reply(self.ctl, line)
                self.ctl.log("dashboard", command=line.strip(), reply=reply)
            conn.send(reply.encode() + b"\n")
            if close:
                break
        conn.close()

    def _script(self, conn: _Conn, port: int) -> None:
        """Collect program text; a complete ``def ...: ... end`` program starts running."""
        self.others.append(conn)
        buf = ""
        while True:
            try:
                data = conn.sock.recv(1 << 16)
            except OSError:
                break
            if not data:
                break
            buf += data.decode(errors="replace")
            if _program_name(buf) is not None and not select.select([conn.sock], [], [], 0.005)[0]:
                with self.ctl.lock:
                    self.ctl.start_program(buf, port)
                if self.verbose:
                    dump = os.path.join(tempfile.gettempdir(), f"ur_controller_{self.host}_program.script")
                    with open(dump, "w") as f:
                        f.write(buf)
                buf = ""
            elif buf.strip() and "\n" in buf and not buf.lstrip().startswith(("def ", "sec ")):
                with self.ctl.lock:
                    self.ctl.log("script_ignored", port=port, text=buf.strip()[:200])
                buf = ""
        conn.close()

    def _control(self, conn: _Conn, port: int) -> None:
        for line in self._lines(conn):
            try:
                req = json.loads(line)
                reply = {"ok": True, **(self.control(req) or {})}
            except Exception as exc:  # answer the test with the error instead of dying
                reply = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
            conn.send((json.dumps(reply) + "\n").encode())
        conn.close()

    # -- test control ----------------------------------------------------------------------------------
    def control(self, req: dict[str, Any]) -> dict[str, Any] | None:
        op, ctl = req.get("op"), self.ctl
        with ctl.lock:
            if op == "status":
                return {"status": {**ctl.status(), "late_cycles": self.late_cycles,
                                   "max_cycle_gap_ms": round(self.max_gap * 1e3, 2)}}
            if op == "events":
                since = int(req.get("since", 0))
                return {"events": ctl.events[since:]}
            if op == "protective_stop":
                ctl.protective_stop(req.get("reason", "injected by test"))
            elif op == "emergency_stop":
                ctl.emergency_stop()
            elif op == "remote_control":
                ctl.remote_control = bool(req["value"])
                ctl.log("remote_control", value=ctl.remote_control)
            elif op == "set_joints":
                ctl.plant.q = np.array(req["q"], dtype=float)
                ctl.plant.target, ctl.plant.mode = ctl.plant.q.copy(), "idle"
            elif op == "drop":
                self._drop(req.get("mode", "close"))
            elif op == "restore":
                self.rtde_silent = False
                missing = tuple(p for p in UR_PORTS if p not in self.listeners)
                self.listen(missing)
                ctl.log("restored")
            elif op == "shutdown":
                self.shutdown.set()
            else:
                raise ValueError(f"unknown op {op!r}; use status, events, protective_stop, emergency_stop, "
                                 f"remote_control, set_joints, drop, restore or shutdown")
        return None

    def _drop(self, mode: str) -> None:
        """Connection loss: 'silence' freezes RTDE output; 'close' also closes and refuses every UR port."""
        self.ctl.log("drop", mode=mode)
        if mode == "silence":
            self.rtde_silent = True
            return
        if mode != "close":
            raise ValueError(f"drop mode {mode!r}: use 'close' or 'silence'")
        for port in UR_PORTS:
            lsock = self.listeners.pop(port, None)
            if lsock is not None:
                _close_listener(lsock)
        for s in list(self.sessions):
            s.conn.close()
        for c in self.others:
            c.close()
        self.others.clear()

    # -- controller cycle ------------------------------------------------------------------------------
    def run(self) -> None:
        dt, ctl = self.ctl.dt, self.ctl
        next_t = last = time.monotonic()
        while not self.shutdown.is_set():
            now = time.monotonic()
            self.max_gap = max(self.max_gap, now - last)
            last = now
            with ctl.lock:
                ctl.step()
                if self.sessions and not self.rtde_silent:
                    snap = ctl.snapshot()
                    for s in list(self.sessions):
                        s.stream(snap)
            next_t += dt
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -20 * dt:  # starved by the OS: resynchronise rather than burst
                self.late_cycles += 1
                next_t = time.monotonic()

    def close(self) -> None:
        self.shutdown.set()
        for lsock in self.listeners.values():
            _close_listener(lsock)
        for s in list(self.sessions):
            s.conn.close()
        for c in self.others:
            c.close()


def _close_listener(lsock: socket.socket) -> None:
    try:  # shutdown wakes the thread blocked in accept(); close alone leaves the port listening
        lsock.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass
    lsock.close()


# -- process handle for tests, benchmarks and users -------------------------------------------------------
def free_loopback_host(ports: tuple[int, ...] = (*UR_PORTS, CONTROL_PORT), start: int | None = None) -> str:
    """A 127.0.0.N (N >= 2) on which every port in ``ports`` can be bound right now."""
    first = start if start is not None else 2 + (os.getpid() * 7) % 200
    for k in range(253):
        host = f"127.0.0.{2 + (first - 2 + k) % 253}"
        socks = []
        try:
            for port in ports:
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                socks.append(s)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                s.bind((host, port))
            return host
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise OSError("no free 127.0.0.N address for the UR emulator ports")


class URControllerProcess:
    """Start ``python -m sim.ur_controller`` in a child process and talk to its control port.

    ``with URControllerProcess(model="ur5e") as emu: ...`` picks a free 127.0.0.N, waits until
    every port listens, and on exit shuts the child down (killing it if it does not stop).
    """

    def __init__(self, host: str | None = None, model: str = "ur5e", *, frequency: float | None = None,
                 unlock_delay_s: float = 5.0, remote_control: bool = True, powered: bool = True,
                 initial_q: list[float] | None = None, control_port: int = CONTROL_PORT) -> None:
        if model not in MODELS:
            raise ValueError(f"unknown UR model {model!r}; choose one of {sorted(MODELS)}")
        self.host, self.model, self.frequency = host, model, frequency
        self.unlock_delay_s, self.remote_control, self.powered = unlock_delay_s, remote_control, powered
        self.initial_q, self.control_port = initial_q, control_port
        self.proc: subprocess.Popen | None = None
        self._log = None

    def start(self, timeout: float = 15.0) -> "URControllerProcess":
        for _ in range(3):  # another emulator may grab the address between the probe and the bind
            host = self.host or free_loopback_host()
            args = [sys.executable, "-m", "sim.ur_controller", "--host", host, "--model", self.model,
                    "--unlock-delay", str(self.unlock_delay_s), "--control-port", str(self.control_port)]
            if self.frequency:
                args += ["--frequency", str(self.frequency)]
            if not self.remote_control:
                args.append("--local-control")
            if not self.powered:
                args.append("--powered-off")
            if self.initial_q is not None:
                args += ["--initial-q", *map(repr, map(float, self.initial_q))]
            self._log = tempfile.TemporaryFile()
            root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
            env = {**os.environ, "PYTHONPATH": root + os.pathsep + os.environ.get("PYTHONPATH", "")}
            self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=self._log, cwd=root, env=env)
            ready, line = select.select([self.proc.stdout], [], [], timeout)[0], b""
            if ready:
                line = self.proc.stdout.readline()
            if b"ready on" in line:
                self.host = host
                return self
            self.proc.kill()
            self.proc.wait()
            if self.host is not None:
                break
        raise RuntimeError(f"UR emulator did not start on {host}: {self.stderr()[-2000:]}")

    def stderr(self) -> str:
        if self._log is None:
            return ""
        self._log.seek(0)
        return self._log.read().decode(errors="replace")

    def request(self, op: str, timeout: float = 5.0, **kw: Any) -> dict[str, Any]:
        """One JSON request on the control port; raises RuntimeError when the emulator reports an error."""
        with socket.create_connection((self.host, self.control_port), timeout=timeout) as s:
            s.sendall((json.dumps({"op": op, **kw}) + "\n").encode())
            buf = b""
            while not buf.endswith(b"\n"):
                chunk = s.recv(1 << 20)
                if not chunk:
                    break
                buf += chunk
        reply = json.loads(buf)
        if not reply.pop("ok"):
            raise RuntimeError(f"UR emulator refused {op!r}: {reply['error']}")
        return reply

    def status(self) -> dict[str, Any]:
        return self.request("status")["status"]

    def events(self, name: str | None = None, since: int = 0) -> list[dict[str, Any]]:
        events = self.request("events", since=since)["events"]
        return [e for e in events if name is None or e["event"] == name]

    def protective_stop(self) -> None:
        self.request("protective_stop")

    def drop(self, mode: str = "close") -> None:
        self.request("drop", mode=mode)

    def restore(self) -> None:
        self.request("restore")

    def set_remote_control(self, value: bool) -> None:
        self.request("remote_control", value=value)

    def stop(self) -> None:
        if self.proc is None:
            return
        if self.proc.poll() is None:
            try:
                self.request("shutdown", timeout=2.0)
                self.proc.wait(timeout=3.0)
            except (OSError, subprocess.TimeoutExpired, ValueError):
                self.proc.kill()
                self.proc.wait()
        self.proc.stdout.close()
        self.proc = None

    def __enter__(self) -> "URControllerProcess":
        return self.start() if self.proc is None else self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim.ur_controller", description=__doc__.split("\n")[0])
    ap.add_argument("--host", default="127.0.0.2", help="loopback address to serve on (default 127.0.0.2)")
    ap.add_argument("--model", default="ur5e", choices=sorted(MODELS))
    ap.add_argument("--frequency", type=float, default=None, help="controller rate, Hz (default: 500 e-Series, 125 CB3)")
    ap.add_argument("--control-port", type=int, default=CONTROL_PORT, help="JSON test-control port")
    ap.add_argument("--unlock-delay", type=float, default=5.0,
                    help="seconds before a protective stop may be unlocked (PolyScope: 5)")
    ap.add_argument("--local-control", action="store_true", help="start in local control (not remote)")
    ap.add_argument("--powered-off", action="store_true", help="start powered off (dashboard: power on, brake release)")
    ap.add_argument("--initial-q", type=float, nargs=6, metavar="RAD", default=None,
                    help="joint positions at start (default: 0 -pi/2 pi/2 -pi/2 -pi/2 0)")
    ap.add_argument("--verbose", action="store_true", help="print events to stderr; keep uploaded programs in /tmp")
    args = ap.parse_args(argv)
    spec = MODELS[args.model]
    ctl = Controller(spec, frequency=args.frequency, unlock_delay_s=args.unlock_delay,
                     remote_control=not args.local_control, powered=not args.powered_off, initial_q=args.initial_q)
    emu = Emulator(args.host, ctl, args.control_port, verbose=args.verbose)
    try:
        emu.listen((*UR_PORTS, args.control_port))
    except OSError as exc:
        print(f"ur_controller: {exc}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, signal.default_int_handler)  # stop cleanly on kill as on Ctrl-C
    try:
        print(f"ur_controller ready on {args.host} ({spec.name}, PolyScope {'.'.join(map(str, spec.version[:3]))}, "
              f"{ctl.frequency:g} Hz): RTDE {RTDE_PORT}, dashboard {DASHBOARD_PORT}, script "
              f"{SCRIPT_PORTS[0]}-{SCRIPT_PORTS[-1]}, control {args.control_port}. Ctrl-C stops it.", flush=True)
        if args.verbose:
            threading.Thread(target=_print_events, args=(emu,), daemon=True).start()
        emu.run()
    except KeyboardInterrupt:
        pass
    finally:
        emu.close()
    return 0


def _print_events(emu: Emulator) -> None:
    seen = 0
    while not emu.shutdown.wait(0.2):
        with emu.ctl.lock:
            new = emu.ctl.events[seen:]
        seen += len(new)
        for e in new:
            print(json.dumps(e), file=sys.stderr, flush=True)


if __name__ == "__main__":
    sys.exit(main())
