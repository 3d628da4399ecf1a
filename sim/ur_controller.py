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

Run it: ``python -m sim.ur_controller --host 127.0.0.2 --model ur5e``. Start it in its own
process (:class:`URControllerProcess` does): ur_rtde keeps the GIL while it blocks, so an
emulator on a thread of the client's interpreter deadlocks.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import select
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim import rtde_protocol as rp

RTDE_PORT, DASHBOARD_PORT, SCRIPT_PORTS, CONTROL_PORT = 30004, 29999, (30001, 30002, 30003), 30100
UR_PORTS = (RTDE_PORT, DASHBOARD_PORT, *SCRIPT_PORTS)

# Controller enums (RTDE guide).
ROBOT_MODES = {-1: "NO_CONTROLLER", 0: "DISCONNECTED", 1: "CONFIRM_SAFETY", 2: "BOOTING", 3: "POWER_OFF",
               4: "POWER_ON", 5: "IDLE", 6: "BACKDRIVE", 7: "RUNNING"}
POWER_OFF, IDLE, RUNNING = 3, 5, 7
SAFETY_MODES = {1: "NORMAL", 2: "REDUCED", 3: "PROTECTIVE_STOP", 4: "RECOVERY", 5: "SAFEGUARD_STOP",
                6: "SYSTEM_EMERGENCY_STOP", 7: "ROBOT_EMERGENCY_STOP", 8: "VIOLATION", 9: "FAULT"}
NORMAL, PROTECTIVE_STOP, ROBOT_EMERGENCY_STOP = 1, 3, 7
STOPPED, PLAYING, PAUSED = 1, 2, 4  #: runtime_state
JOINT_RUNNING = 253

# Control-script command words (ur_rtde's RobotCommand::Type) the emulator acts on.
CMD_NONE, CMD_MOVEJ, CMD_SPEEDJ, CMD_SERVOJ = 0, 1, 9, 11
CMD_SPEED_STOP, CMD_SERVO_STOP, CMD_STOPJ, CMD_SET_WATCHDOG, CMD_STOP_SCRIPT = 15, 16, 34, 35, 255
#: Commands the script handles every cycle without the ready/done handshake.
REALTIME_CMDS = {24, 11, 9, 10, 6, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71}
SCRIPT_READY, SCRIPT_DONE = 1, 2


@dataclass(frozen=True)
class ModelSpec:
    """What distinguishes one arm/controller generation."""

    name: str
    robot_model: str  #: dashboard ``get robot model``
    version: tuple[int, int, int, int]  #: RTDE ``v`` reply: major, minor, bugfix, build
    polyscope: str  #: dashboard ``PolyscopeVersion``
    frequency: float  #: Hz, controller cycle and RTDE maximum
    dh_d: tuple[float, ...]
    dh_a: tuple[float, ...]
    max_velocity: tuple[float, ...]  #: rad/s
    max_acceleration: tuple[float, ...]  #: rad/s^2
    home: tuple[float, ...] = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)

    @property
    def e_series(self) -> bool:
        return self.version[0] >= 5


PI = math.pi
MODELS = {
    "ur5e": ModelSpec("ur5e", "UR5", (5, 11, 1, 108318), "URSoftware 5.11.1.108318 (Nov 28 2021)", 500.0,
                      (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996), (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0),
                      (PI,) * 6, (15.0,) * 6),
    "ur5": ModelSpec("ur5", "UR5", (3, 15, 7, 106331), "URSoftware 3.15.7.106331 (Mar 22 2022)", 125.0,
                     (0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823), (0.0, -0.425, -0.39225, 0.0, 0.0, 0.0),
                     (PI, PI, PI, 2 * PI, 2 * PI, 2 * PI), (15.0,) * 6),
}
DH_ALPHA = (PI / 2, 0.0, 0.0, PI / 2, -PI / 2, 0.0)


def forward_kinematics(spec: ModelSpec, q: np.ndarray) -> list[float]:
    """Flange pose ``[x, y, z, rx, ry, rz]`` (m, axis-angle rad) from standard DH parameters."""
    T = np.eye(4)
    for i in range(6):
        ct, st = math.cos(q[i]), math.sin(q[i])
        ca, sa = math.cos(DH_ALPHA[i]), math.sin(DH_ALPHA[i])
        a, d = spec.dh_a[i], spec.dh_d[i]
        T = T @ np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st],
                          [0.0, sa, ca, d], [0.0, 0.0, 0.0, 1.0]])
    R = T[:3, :3]
    angle = math.acos(max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0)))
    if angle < 1e-9:
        rv = np.zeros(3)
    elif PI - angle < 1e-6:  # near pi the skew part vanishes; take the axis from the diagonal
        rv = np.sqrt(np.maximum((np.diag(R) + 1.0) / 2.0, 0.0)) * angle
    else:
        rv = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) * angle / (2 * math.sin(angle))
    return [*T[:3, 3].tolist(), *rv.tolist()]


class JointPlant:
    """Six joints driven by servoJ targets, moveJ trapezoids, speedJ or a stop ramp."""

    def __init__(self, spec: ModelSpec) -> None:
        self.spec = spec
        self.vmax = np.array(spec.max_velocity)
        self.amax = np.array(spec.max_acceleration)
        self.q = np.array(spec.home, dtype=float)
        self.qd = np.zeros(6)
        self.qdd = np.zeros(6)
        self.target = self.q.copy()
        self.mode = "idle"  #: idle | servo | move | speed | stop
        self.omega = 150.0  #: servo natural frequency, rad/s
        self.tau = 0.1  #: servoj lookahead filter time constant, s
        self.filtered = self.q.copy()  #: lookahead-filtered servo target
        self.stop_decel = self.amax.copy()
        self.speed_target = np.zeros(6)
        self.speed_accel = 1.0
        self._move: tuple[np.ndarray, np.ndarray, float, float, float, float] | None = None  # q0, dq, D, v, a, t

    def servo(self, q: np.ndarray, lookahead: float, gain: float) -> None:
        """Track ``q``: a first-order filter with time constant ``lookahead`` (servoj's smoothing),
        then a critically damped position servo with natural frequency gain/2 rad/s. A ramp is
        followed ``lookahead + 4/gain`` s late (0.113 s at 0.1 s / 300)."""
        if self.mode != "servo":
            self.filtered = self.q.copy()
        self.tau = max(lookahead, 1e-3)
        self.omega = max(gain, 1.0) / 2.0
        self.target = np.asarray(q, dtype=float).copy()
        self.mode = "servo"

    def move(self, q: np.ndarray, v: float, a: float) -> float:
        """Start a synchronised trapezoid to ``q``; returns its duration (s)."""
        dq = np.asarray(q, dtype=float) - self.q
        D = float(np.max(np.abs(dq)))
        if D < 1e-9:
            self.mode, self._move = "idle", None
            return 0.0
        share = np.maximum(np.abs(dq) / D, 1e-9)  # each joint's share of the leading joint's path
        v = min(max(v, 1e-3), float(np.min(self.vmax / share)))
        a = min(max(a, 1e-3), float(np.min(self.amax / share)))
        duration = 2 * math.sqrt(D / a) if D < v * v / a else D / v + v / a
        self._move = (self.q.copy(), dq, D, v, a, 0.0)
        self.mode, self.qd = "move", np.zeros(6)
        return duration

    def speed(self, qd: np.ndarray, accel: float) -> None:
        self.speed_target = np.clip(np.asarray(qd, dtype=float), -self.vmax, self.vmax)
        self.speed_accel, self.mode = max(accel, 1e-3), "speed"

    def stop(self, decel: float | None = None) -> None:
        """Decelerate to rest (servoStop, stopJ, protective stop)."""
        self.stop_decel = np.minimum(self.amax, decel) if decel else self.amax.copy()
        self.mode, self._move = "stop", None

    @property
    def moving(self) -> bool:
        return self.mode == "move"

    def step(self, dt: float) -> None:
        qd_prev = self.qd.copy()
        if self.mode == "servo":
            n = max(1, math.ceil(max(self.omega * dt, dt / self.tau) / 0.2))  # substeps keep it stable
            h = dt / n
            for _ in range(n):
                self.filtered = self.filtered + (self.target - self.filtered) * (h / self.tau)
                acc = self.omega**2 * (self.filtered - self.q) - 2.0 * self.omega * self.qd
                acc = np.clip(acc, -self.amax, self.amax)
                self.qd = np.clip(self.qd + acc * h, -self.vmax, self.vmax)
                self.q = self.q + self.qd * h
        elif self.mode == "move" and self._move is not None:
            q0, dq, D, v, a, t = self._move
            t += dt
            s, sd = _trapezoid(t, D, v, a)
            self.q, self.qd = q0 + dq * (s / D), dq * (sd / D)
            self._move = (q0, dq, D, v, a, t)
            self.target = self.q.copy()
            if s >= D:
                self.q, self.qd, self.mode, self._move = q0 + dq, np.zeros(6), "idle", None
        elif self.mode == "speed":
            step = self.speed_accel * dt
            self.qd = self.qd + np.clip(self.speed_target - self.qd, -step, step)
            self.q = self.q + self.qd * dt
            self.target = self.q.copy()
        elif self.mode == "stop":
            step = self.stop_decel * dt
            self.qd = self.qd - np.clip(self.qd, -step, step)
            self.q = self.q + self.qd * dt
            self.target = self.q.copy()
            if not np.any(self.qd):
                self.mode = "idle"
        else:
            self.qd = np.zeros(6)
        self.qdd = (self.qd - qd_prev) / dt


def _trapezoid(t: float, D: float, v: float, a: float) -> tuple[float, float]:
    """Position and speed along a trapezoid of length D, cruise v, acceleration a, at time t."""
    if D < v * v / a:  # triangular profile
        v = math.sqrt(D * a)
    ta = v / a
    tc = D / v - ta  # cruise time
    if t < ta:
        return 0.5 * a * t * t, a * t
    if t < ta + tc:
        return 0.5 * a * ta * ta + v * (t - ta), v
    td = t - ta - tc
    if td >= ta:
        return D, 0.0
    return D - 0.5 * a * (ta - td) ** 2, v - a * td


class Controller:
    """Robot, safety and program state plus the emulated control script; guarded by ``lock``."""

    def __init__(self, spec: ModelSpec, *, frequency: float | None = None, unlock_delay_s: float = 5.0,
                 remote_control: bool = True, powered: bool = True, initial_q: list[float] | None = None) -> None:
        self.spec = spec
        self.frequency = float(frequency or spec.frequency)
        self.dt = 1.0 / self.frequency
        self.lock = threading.RLock()
        self.plant = JointPlant(spec)
        if initial_q is not None:
            if len(initial_q) != 6 or not np.all(np.isfinite(initial_q)):
                raise ValueError(f"initial joint positions need 6 finite values (rad), got {initial_q}")
            self.plant.q = np.array(initial_q, dtype=float)
            self.plant.target = self.plant.q.copy()
        self.tick = 0
        self.robot_mode = RUNNING if powered else POWER_OFF
        self.safety_mode = NORMAL
        self.safety_since = 0.0
        self.unlock_delay_s = unlock_delay_s
        self.remote_control = remote_control
        self.runtime_state = STOPPED
        self.program = ""  #: name of the program that is loaded or running
        self.in_int = [0] * rp.N_REGISTERS
        self.in_double = [0.0] * rp.N_REGISTERS
        self.in_updated: dict[str, float] = {}  #: input name -> controller time of last write
        self.out_int = [0] * rp.N_REGISTERS
        self.out_double = [0.0] * rp.N_REGISTERS
        self.inputs: dict[str, Any] = {}  #: other inputs (digital outputs, speed slider...)
        # Emulated rtde_control script.
        self.script_active = False
        self.reg_offset = 0
        self.executing = False
        self.waiting_move = False  #: a blocking moveJ is in progress
        self.watchdog: tuple[str, float] | None = None  #: (variable, min frequency)
        self.servoj_packets = 0
        self.unsupported: set[int] = set()  #: real-time command words already logged as unsupported
        self.events: list[dict[str, Any]] = []
        self._registers = {("output", "int"): self.out_int, ("output", "double"): self.out_double,
                           ("input", "int"): self.in_int, ("input", "double"): self.in_double}

    # -- bookkeeping -------------------------------------------------------------------------
    @property
    def now(self) -> float:
        """Controller time (s): the RTDE ``timestamp``."""
        return self.tick * self.dt

    def log(self, name: str, **detail: Any) -> None:
        self.events.append({"t": round(self.now, 4), "wall": time.time(), "event": name, **detail})

    @property
    def motion_allowed(self) -> bool:
        return self.robot_mode == RUNNING and self.safety_mode in (1, 2)

    # -- RTDE inputs -----------------------------------------------------------------------------
    def write_inputs(self, values: dict[str, Any]) -> None:
        """Apply one input data package (called by RTDE sessions)."""
        for name, value in values.items():
            reg = rp.register_index(name)
            if reg is not None and reg[1] == "int":
                self.in_int[reg[2]] = int(value)
            elif reg is not None and reg[1] == "double":
                self.in_double[reg[2]] = float(value)
            else:
                self.inputs[name] = value
            self.in_updated[name] = self.now
        if self.script_active and "input_int_register_%d" % self.reg_offset in values:
            if values["input_int_register_%d" % self.reg_offset] == CMD_SERVOJ:
                self.servoj_packets += 1

    # -- programs ----------------------------------------------------------------------------------
    def start_program(self, text: str, port: int) -> None:
        """A program arrived on a script port."""
        name = _program_name(text)
        if self.spec.e_series and not self.remote_control:
            self.log("script_refused", port=port, reason="robot is in local control")
            return
        if not self.motion_allowed:
            self.log("script_refused", port=port, reason=f"robot mode {ROBOT_MODES.get(self.robot_mode)}, "
                                                         f"safety {SAFETY_MODES.get(self.safety_mode)}")
            return
        if self.runtime_state != STOPPED:
            self.stop_program("replaced by a new program")
        self.program = name or "<unnamed>"
        self.runtime_state = PLAYING
        self.script_active = "rtde_control" in (name or "")
        self.executing = self.waiting_move = False
        self.watchdog = None
        if self.script_active:
            m = re.search(r"reg_offset_int\s*=\s*(\d+)", text)
            self.reg_offset = int(m.group(1)) if m else 0
            self.out(0, SCRIPT_READY)
        self.log("script_started", port=port, program=self.program, bytes=len(text),
                 emulated=self.script_active, reg_offset=self.reg_offset)

    def stop_program(self, reason: str) -> None:
        if self.runtime_state == STOPPED:
            return
        self.runtime_state = STOPPED
        self.script_active = self.executing = self.waiting_move = False
        self.watchdog = None
        if self.plant.mode != "idle":
            self.plant.stop()
        self.log("program_stopped", reason=reason)

    def out(self, i: int, value: int) -> None:
        self.out_int[i + self.reg_offset] = value

    def cmd_arg(self, i: int) -> float:
        return self.in_double[i + self.reg_offset]

    def cmd_int(self, i: int) -> int:
        return self.in_int[i + self.reg_offset]

    def q_arg(self, first: int = 0) -> np.ndarray:
        return np.array([self.cmd_arg(first + k) for k in range(6)])

    # -- one controller cycle ----------------------------------------------------------------------
    def step(self) -> None:
        self.tick += 1
        if self.runtime_state == PLAYING and self.script_active:
            self._script_cycle()
        self.plant.step(self.dt)

    def _script_cycle(self) -> None:
        if self.watchdog is not None:
            var, freq = self.watchdog
            if self.now - self.in_updated.get(var, self.now) > 1.0 / freq:
                self.log("watchdog", variable=var, min_frequency=freq)
                self.stop_program("RTDE watchdog: no input update within 1/min_frequency")
                return
        if self.waiting_move:  # the script blocks inside movej until the trapezoid ends
            if not self.plant.moving:
                self.waiting_move = False
                self.out(0, SCRIPT_DONE)
                self.log("movej_done", q=self.plant.q.round(5).tolist())
            return
        cmd = self.cmd_int(0)
        if cmd in REALTIME_CMDS:
            self._realtime(cmd)
            self.out(0, SCRIPT_READY)
        elif cmd == CMD_NONE:
            self.executing = False
            self.out(0, SCRIPT_READY)
        elif not self.executing:
            self.executing = True
            self._command(cmd)

    def _realtime(self, cmd: int) -> None:
        if cmd == CMD_SERVOJ:
            q, lookahead, gain = self.q_arg(0), self.cmd_arg(9), self.cmd_arg(10)
            if self.plant.mode != "servo":
                self.log("servoj_start", lookahead_time=lookahead, gain=gain, time=self.cmd_arg(8))
            self.plant.servo(q, lookahead, gain)
        elif cmd == CMD_SPEEDJ:
            if self.plant.mode != "speed":
                self.log("speedj_start")
            self.plant.speed(self.q_arg(0), self.cmd_arg(6))
        elif cmd not in self.unsupported:
            self.unsupported.add(cmd)
            self.log("unsupported_command", cmd=cmd, realtime=True)

    def _command(self, cmd: int) -> None:
        done = True
        if cmd == CMD_MOVEJ:
            q, v, a, asynchronous = self.q_arg(0), self.cmd_arg(6), self.cmd_arg(7), self.cmd_int(1) == 1
            duration = self.plant.move(q, v, a)
            self.log("movej", q=q.round(5).tolist(), speed=v, acceleration=a, asynchronous=asynchronous,
                     duration=round(duration, 4))
            done = asynchronous or duration == 0.0
            self.waiting_move = not done
        elif cmd in (CMD_SERVO_STOP, CMD_SPEED_STOP, CMD_STOPJ):
            decel = self.cmd_arg(0) or None
            self.plant.stop(decel)
            self.log({CMD_SERVO_STOP: "servo_stop", CMD_SPEED_STOP: "speed_stop", CMD_STOPJ: "stopj"}[cmd],
                     deceleration=decel)
        elif cmd == CMD_SET_WATCHDOG:
            freq = self.cmd_arg(0)
            self.watchdog = ("input_int_register_%d" % self.reg_offset, freq) if freq > 0 else None
            self.log("set_watchdog", min_frequency=freq)
        elif cmd == CMD_STOP_SCRIPT:
            self.log("stop_script")
            self.plant.stop()
            self.stop_program("stopScript")
            return
        else:
            self.log("unsupported_command", cmd=cmd, realtime=False)
        if done:
            self.out(0, SCRIPT_DONE)

    # -- safety ----------------------------------------------------------------------------------------
    def protective_stop(self, reason: str = "injected") -> None:
        self.safety_mode, self.safety_since = PROTECTIVE_STOP, time.monotonic()
        self.plant.stop()
        if self.runtime_state == PLAYING:
            self.runtime_state = PAUSED  # PolyScope pauses the program on a protective stop
        self.executing = self.waiting_move = False
        self.log("protective_stop", reason=reason)

    def emergency_stop(self) -> None:
        self.safety_mode, self.safety_since = ROBOT_EMERGENCY_STOP, time.monotonic()
        self.plant.stop()
        self.plant.qd[:] = 0.0
        self.stop_program("emergency stop")
        self.robot_mode = POWER_OFF
        self.log("emergency_stop")

    def unlock_protective_stop(self) -> str:
        if self.safety_mode != PROTECTIVE_STOP:
            return "Protective stop releasing" if self.safety_mode == NORMAL else "Failed to unlock protective stop"
        if time.monotonic() - self.safety_since < self.unlock_delay_s:
            return ("Cannot unlock protective stop until 5s after occurrence. "
                    "Always inspect cause of protective stop before unlocking")
        self.safety_mode = NORMAL
        self.log("protective_stop_unlocked")
        return "Protective stop releasing"

    # -- RTDE outputs ------------------------------------------------------------------------------------
    def robot_status_bits(self) -> int:
        powered = self.robot_mode in (4, 5, 6, 7)
        return int(powered) | (int(self.runtime_state == PLAYING) << 1)

    def safety_status_bits(self) -> int:
        bit = {1: 0, 2: 1, 3: 2, 4: 3, 5: 4, 6: 5, 7: 6, 8: 8, 9: 9}.get(self.safety_mode, 9)
        bits = 1 << bit
        if self.safety_mode in (6, 7):
            bits |= 1 << 7  # "emergency stopped"
        if self.safety_mode not in (1, 2):
            bits |= 1 << 10  # "stopped due to safety"
        return bits

    def snapshot(self) -> dict[str, Any]:
        """Every fixed-name output variable for this cycle."""
        p = self.plant
        q, qd = p.q.tolist(), p.qd.tolist()
        pose = forward_kinematics(self.spec, p.q)
        target_pose = forward_kinematics(self.spec, p.target) if p.mode == "servo" else pose
        z6, f6 = [0.0] * 6, [0.0] * 6
        current = (0.1 * np.sign(p.qd)).tolist()
        return {
            "timestamp": self.now, "target_q": p.target.tolist() if p.mode == "servo" else q,
            "target_qd": qd, "target_qdd": p.qdd.tolist(), "target_current": current,
            "target_moment": z6, "actual_q": q, "actual_qd": qd, "actual_qdd": p.qdd.tolist(),
            "actual_current": current, "actual_current_window": z6, "actual_moment": z6,
            "actual_current_as_torque": z6, "joint_control_output": z6, "actual_TCP_pose": pose,
            "actual_TCP_speed": z6, "actual_TCP_force": f6, "target_TCP_pose": target_pose,
            "target_TCP_speed": z6, "actual_digital_input_bits": 0,
            "actual_digital_output_bits": int(self.inputs.get("standard_digital_output", 0)),
            "joint_temperatures": [31.5] * 6, "actual_execution_time": 0.3, "robot_mode": self.robot_mode,
            "joint_mode": [JOINT_RUNNING if self.robot_mode == RUNNING else 236] * 6,
            "safety_mode": self.safety_mode, "safety_status": self.safety_mode,
            "actual_tool_accelerometer": [0.0, 0.0, 9.81], "speed_scaling": 1.0, "target_speed_fraction": 1.0,
            "actual_momentum": 0.0, "actual_main_voltage": 48.0, "actual_robot_voltage": 48.0,
            "actual_robot_current": 0.5, "actual_joint_voltage": [47.5] * 6, "runtime_state": self.runtime_state,
            "elbow_position": [0.0, 0.0, 0.0], "elbow_velocity": [0.0, 0.0, 0.0],
            "robot_status_bits": self.robot_status_bits(), "safety_status_bits": self.safety_status_bits(),
            "analog_io_types": 0, "standard_analog_input0": 0.0, "standard_analog_input1": 0.0,
            "standard_analog_output0": 0.0, "standard_analog_output1": 0.0, "io_current": 0.0,
            "tool_mode": 0, "tool_analog_input_types": 0, "tool_analog_input0": 0.0, "tool_analog_input1": 0.0,
            "tool_output_voltage": 0, "tool_output_current": 0.0, "tool_temperature": 30.0,
            "tcp_force_scalar": 0.0, "output_bit_registers0_to_31": 0, "output_bit_registers32_to_63": 0,
            "input_bit_registers0_to_31": int(self.inputs.get("input_bit_registers0_to_31", 0)),
            "input_bit_registers32_to_63": int(self.inputs.get("input_bit_registers32_to_63", 0)),
            "tool_output_mode": 0, "tool_digital_output0_mode": 0, "tool_digital_output1_mode": 0,
            "payload": 0.0, "payload_cog": [0.0, 0.0, 0.0], "payload_inertia": z6, "script_control_line": 0,
            "ft_raw_wrench": f6, "joint_position_deviation_ratio": 0.0, "collision_detection_ratio": 0.0,
        }

    def value(self, name: str, snap: dict[str, Any]) -> Any:
        if name in snap:
            return snap[name]
        reg = rp.register_index(name)
        if reg is None:
            return 0
        direction, kind, idx = reg
        return False if kind == "bit" else self._registers[(direction, kind)][idx]

    def status(self) -> dict[str, Any]:
        p = self.plant
        return {"model": self.spec.name, "frequency": self.frequency, "timestamp": self.now,
                "q": p.q.tolist(), "qd": p.qd.tolist(), "target": p.target.tolist(), "mode": p.mode,
                "robot_mode": self.robot_mode, "safety_mode": self.safety_mode,
                "runtime_state": self.runtime_state, "program": self.program,
                "script_active": self.script_active, "remote_control": self.remote_control,
                "servoj_packets": self.servoj_packets, "n_events": len(self.events),
                "out_int_0": self.out_int[self.reg_offset], "wall": time.time()}


def _program_name(text: str) -> str | None:
    """Name of the top-level ``def name():`` / ``sec name():`` of a complete program, else None."""
    lines = [ln for ln in text.replace("\r", "").split("\n") if ln.strip()]
    if not lines:
        return None
    m = re.match(r"^(def|sec)\s+(\w+)\s*\(", lines[0].strip())
    if not m or lines[-1].rstrip() != "end":
        return None
    return m.group(2)


class _Conn:
    """A client socket with a send buffer, so the cycle thread never blocks on a slow reader."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self._out = bytearray()
        self._lock = threading.Lock()
        self.closed = False

    def send(self, data: bytes, block: bool = True) -> None:
        with self._lock:
            if self.closed:
                return
            self._out += data
            while self._out:
                try:
                    n = self.sock.send(self._out, socket.MSG_DONTWAIT)
                except BlockingIOError:
                    if not block:
                        if len(self._out) > 1 << 20:  # a client that stopped reading for seconds
                            self.close()
                        return
                    select.select([], [self.sock], [], 0.5)
                    continue
                except OSError:
                    self.close()
                    return
                del self._out[:n]

    def close(self) -> None:
        self.closed = True
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.sock.close()


class RTDESession:
    """One RTDE client connection: its protocol version, recipes and streaming state."""

    def __init__(self, emu: "Emulator", sock: socket.socket, peer: tuple) -> None:
        self.emu, self.ctl, self.conn, self.peer = emu, emu.ctl, _Conn(sock), peer
        self.protocol_version = 1
        self.output: rp.Recipe | None = None
        self.inputs: dict[int, rp.Recipe] = {}
        self.started = False
        self.every = 1  #: send on every n-th controller cycle

    def run(self) -> None:
        reader = rp.PackageReader()
        try:
            while True:
                data = self.conn.sock.recv(65536)
                if not data:
                    break
                for ptype, payload in reader.feed(data):
                    if not self.emu.rtde_silent:
                        self.handle(ptype, payload)
        except (OSError, ValueError) as exc:
            self.ctl.log("rtde_error", peer=str(self.peer), error=str(exc))
        finally:
            self.close()

    def reply(self, ptype: int, payload: bytes = b"") -> None:
        self.conn.send(rp.package(ptype, payload))

    def handle(self, ptype: int, payload: bytes) -> None:
        ctl = self.ctl
        if ptype == rp.REQUEST_PROTOCOL_VERSION:
            version = int.from_bytes(payload[:2], "big") if len(payload) >= 2 else 1
            accepted = version in (1, 2)
            if accepted:
                self.protocol_version = version
            self.reply(ptype, bytes([int(accepted)]))
        elif ptype == rp.GET_URCONTROL_VERSION:
            self.reply(ptype, b"".join(int(v).to_bytes(4, "big") for v in ctl.spec.version))
        elif ptype == rp.CONTROL_PACKAGE_SETUP_OUTPUTS:
            freq, names = rp.parse_setup_outputs(payload, self.protocol_version)
            types = [rp.output_type(n, ctl.spec.version) for n in names]
            ok = bool(names) and rp.NOT_FOUND not in types and 0 < freq
            recipe = rp.Recipe(1 if ok else 0, names, types, min(freq, ctl.frequency))
            if ok:
                self.output = recipe
                self.every = max(1, round(ctl.frequency / recipe.frequency))
            with ctl.lock:
                ctl.log("rtde_outputs", peer=str(self.peer), names=names, frequency=freq, ok=ok,
                        not_found=[n for n, t in zip(names, types) if t == rp.NOT_FOUND])
            self.reply(ptype, rp.recipe_reply(recipe, self.protocol_version))
        elif ptype == rp.CONTROL_PACKAGE_SETUP_INPUTS:
            names = rp.split_names(payload)
            with ctl.lock:
                types = []
                for n in names:
                    t = rp.input_type(n)
                    owner = self.emu.input_owner.get(n)
                    types.append(rp.IN_USE if t != rp.NOT_FOUND and owner not in (None, self) else t)
                ok = bool(names) and rp.NOT_FOUND not in types and rp.IN_USE not in types
                recipe = rp.Recipe(len(self.inputs) + 1 if ok else 0, names, types)
                if ok:
                    self.inputs[recipe.recipe_id] = recipe
                    for n in names:
                        self.emu.input_owner[n] = self
                else:
                    ctl.log("rtde_inputs_refused", names=names, types=types)
            self.reply(ptype, rp.recipe_reply(recipe, self.protocol_version))
        elif ptype == rp.CONTROL_PACKAGE_START:
            self.started = True
            self.reply(ptype, b"\x01")
        elif ptype == rp.CONTROL_PACKAGE_PAUSE:
            self.started = False
            self.reply(ptype, b"\x01")
        elif ptype == rp.DATA_PACKAGE:
            recipe = self.inputs.get(payload[0]) if payload else None
            if recipe is None or len(payload) - 1 != recipe.size:
                with ctl.lock:
                    ctl.log("rtde_bad_input", recipe=payload[0] if payload else None, size=len(payload))
                return
            values = recipe.unpack(payload[1:])
            with ctl.lock:
                ctl.write_inputs(values)
        elif ptype == rp.TEXT_MESSAGE:
            with ctl.lock:
                ctl.log("rtde_text", text=payload[1 : 1 + payload[0]].decode(errors="replace") if payload else "")

    def stream(self, snap: dict[str, Any]) -> None:
        """Called by the cycle thread with the lock held: queue one output package if due."""
        if not self.started or self.output is None or self.ctl.tick % self.every:
            return
        values = [self.ctl.value(n, snap) for n in self.output.names]
        self.conn.send(rp.package(rp.DATA_PACKAGE, bytes([self.output.recipe_id]) + self.output.pack(values)),
                       block=False)

    def close(self) -> None:
        self.conn.close()
        with self.ctl.lock:
            for n in [n for n, owner in self.emu.input_owner.items() if owner is self]:
                del self.emu.input_owner[n]
            if self in self.emu.sessions:
                self.emu.sessions.remove(self)
                self.ctl.log("rtde_disconnected", peer=str(self.peer))


def dashboard_reply(ctl: Controller, line: str) -> tuple[str, bool]:
    """Answer one dashboard command as PolyScope does; returns (reply, close connection)."""
    cmd = line.strip()
    low = cmd.lower()
    e = ctl.spec.e_series
    local = e and not ctl.remote_control
    if low == "quit":
        return "Disconnected", True
    if low == "polyscopeversion":
        return ctl.spec.polyscope, False
    if low == "get serial number" and e:
        return "20205500" + "%04d" % (os.getpid() % 10000), False
    if low == "get robot model":
        return ctl.spec.robot_model, False
    if low == "is in remote control" and e:
        return ("true" if ctl.remote_control else "false"), False
    if low == "robotmode":
        return "Robotmode: " + ROBOT_MODES.get(ctl.robot_mode, "UNKNOWN"), False
    if low in ("safetymode", "safetystatus"):
        return ("Safetymode: " if low == "safetymode" else "Safetystatus: ") + SAFETY_MODES[ctl.safety_mode], False
    if low == "programstate":
        return f"{ {STOPPED: 'STOPPED', PLAYING: 'PLAYING', PAUSED: 'PAUSED'}[ctl.runtime_state]} " \
               f"{ctl.program or '<unnamed>'}", False
    if low == "running":
        return "Program running: " + ("true" if ctl.runtime_state == PLAYING else "false"), False
    if low == "get loaded program":
        return ("Loaded program: " + ctl.program) if ctl.program else "No program loaded", False
    if low == "isprogramsaved":
        return "true " + (ctl.program or "<unnamed>"), False
    if low in ("close popup", "close safety popup"):
        return ("closing safety popup" if "safety" in low else "closing popup"), False
    if low.startswith("popup "):
        return "showing popup", False
    if low.startswith("addtolog "):
        return "Added log message", False
    if low == "get operational mode" and e:
        return "NONE", False
    if low == "unlock protective stop":
        return ctl.unlock_protective_stop(), False
    if low == "restart safety":
        if ctl.safety_mode in (1, 2):
            return "Restarting safety", False
        ctl.safety_mode, ctl.robot_mode = NORMAL, POWER_OFF
        ctl.stop_program("restart safety")
        return "Restarting safety", False
    # Commands that operate the robot are refused in local control (e-Series).
    if local and low.split(" ")[0] in ("power", "brake", "play", "pause", "stop", "load", "shutdown"):
        return "Command is not allowed due to safety reasons", False
    if low == "power on":
        if ctl.robot_mode == POWER_OFF and ctl.safety_mode == NORMAL:
            ctl.robot_mode = IDLE
        return "Powering on", False
    if low == "power off":
        ctl.stop_program("power off")
        ctl.robot_mode = POWER_OFF
        return "Powering off", False
    if low == "brake release":
        if ctl.robot_mode in (IDLE, 4):
            ctl.robot_mode = RUNNING
        return "Brake releasing", False
    if low == "stop":
        if ctl.runtime_state == STOPPED:
            return "Failed to execute: stop", False
        ctl.stop_program("dashboard stop")
        return "Stopped", False
    if low == "pause":
        if ctl.runtime_state != PLAYING:
            return "Failed to execute: pause", False
        ctl.runtime_state = PAUSED
        ctl.plant.stop()
        return "Pausing program", False
    if low == "play":
        if ctl.runtime_state == PAUSED and ctl.motion_allowed:
            ctl.runtime_state = PLAYING
            ctl.executing = False
            ctl.log("program_resumed")
            return "Starting program", False
        return "Failed to execute: play", False
    if low.startswith("load "):
        name = cmd[5:].strip()
        if not name.endswith(".urp"):
            return f"File not found: {name}", False
        ctl.program = name
        return f"Loading program: {name}", False
    if low == "shutdown":
        return "Shutting down", True
    return f"could not understand: '{cmd}'", False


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
