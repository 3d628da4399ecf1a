"""The emulated controller: robot and safety modes, the rtde_control script's register handshake and the commands it acts on.
"""

from __future__ import annotations

import re
import threading
import time
from typing import Any

import numpy as np

from sim import rtde_protocol as rp
from sim.ur_arm import JointPlant, ModelSpec, forward_kinematics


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
