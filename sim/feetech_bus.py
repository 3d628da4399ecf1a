"""Feetech STS bus emulator on a pseudo-terminal (STS3215, as in the SO-100/SO-101 arms).

Run ``python -m sim.feetech_bus --ids 1 2 3 4 5 6 --baud 1000000``; it prints the pty path to give
``scservo_sdk.PortHandler`` (or ``backend.port``). Packets ``FF FF ID LEN INST params CHK`` with
CHK = ~(ID + LEN + INST + params) & 0xFF; PING, READ, WRITE, REG_WRITE/ACTION, SYNC_READ, SYNC_WRITE;
status ``FF FF ID LEN ERR data CHK`` with the hardware-error bits in ERR. Sign-magnitude fields
(position, speed: bit 15; Homing_Offset: bit 11), Present = Actual - Homing_Offset, and the Lock
register (55): EEPROM (addresses < 40) only changes while Lock = 0, as on the real servo.
Goals outside the position limits are clamped to them and logged.
"""

from __future__ import annotations

import sys

from sim.control_tables import STS_HW_ERRORS
from sim.servo_bus import ServoBusEmulator, Servo, cli_parser, decode_value, per_id, serve_cli

BROADCAST_ID = 0xFE
PING, READ, WRITE, REG_WRITE, ACTION, SYNC_READ, SYNC_WRITE = 0x01, 0x02, 0x03, 0x04, 0x05, 0x82, 0x83
ACCELERATION_UNIT = 100.0  #: steps/s^2 per Acceleration unit


def checksum(body: bytes | bytearray) -> int:
    """~(ID + LEN + INST/ERR + params) & 0xFF."""
    return ~sum(body) & 0xFF


def packet(servo_id: int, first: int, params: bytes = b"") -> bytes:
    """An instruction (``first`` = INST) or status (``first`` = ERR) packet."""
    body = bytes([servo_id, len(params) + 2, first]) + params
    return b"\xff\xff" + body + bytes([checksum(body)])


class FeetechServo(Servo):
    """An STS servo: Lock-protected EEPROM, sign-magnitude registers, profile-driven motor."""

    hw_error_bits = STS_HW_ERRORS

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.put("Goal_Position", 2048)  # a stale goal: enabling torque before writing goal = present jumps
        self.registered: tuple[int, bytes] | None = None
        self._apply_motor_params()

    def goal_to_shaft(self, goal: int) -> float:
        lo, hi = self.get("Min_Position_Limit"), self.get("Max_Position_Limit")
        if self.get("Operating_Mode") == 0 and (lo, hi) != (0, 0):
            goal = min(max(goal, lo), hi)
        return float(goal + self.get("Homing_Offset"))

    def _apply_motor_params(self) -> None:
        m = self.motor
        m.profile_acceleration = self.get("Acceleration") * ACCELERATION_UNIT
        m.profile_velocity = float(abs(self.get("Goal_Velocity")))
        m.goal = self.goal_to_shaft(self.get("Goal_Position"))

    def publish(self, now: float) -> None:
        m = self.motor
        self.put("Present_Position", round(m.position - self.get("Homing_Offset")))
        self.put("Present_Velocity", round(m.velocity))
        self.put("Moving", int(m.moving))
        self.put("Status", self.hw_error)
        self.put("Torque_Enable", int(m.enabled))

    def write(self, addr: int, data: bytes, now: float) -> int:
        end = addr + len(data)
        if not data or end > len(self.mem):
            self.log("write_refused", f"addr {addr} len {len(data)} outside the memory")
            return self.hw_error
        self.refresh(now)
        locked = self.get("Lock") == 1
        changed = set()
        for name, reg in self.table.regs.items():
            if not (reg.addr >= addr and reg.addr + reg.size <= end):
                continue
            raw = data[reg.addr - addr: reg.addr - addr + reg.size]
            value = decode_value(reg, raw)
            if not reg.writable:
                self.log("write_refused", f"{name} is read-only")
                continue
            if reg.addr < self.table.eeprom_end:
                if locked:
                    self.log("eeprom_write_locked", name)
                    continue
                if self.motor.enabled:
                    self.log("eeprom_write_torque_on", name)
            if isinstance(reg.valid, tuple) and not reg.valid[0] <= value <= reg.valid[1] or \
                    isinstance(reg.valid, frozenset) and value not in reg.valid:
                self.log("write_refused", f"{name}={value} out of range")
                continue
            if name == "Goal_Position":
                lo, hi = self.get("Min_Position_Limit"), self.get("Max_Position_Limit")
                if self.get("Operating_Mode") == 0 and not lo <= value <= hi:
                    self.log("goal_outside_limits", f"{value} not in [{lo}, {hi}]")
                self.goal_log.append((now, value))
            if name == "Torque_Enable" and value == 128:  # "this is the middle": Present reads 2048 from now on
                self.put("Homing_Offset", round(self.motor.position) - 2048)
                continue
            if name == "Torque_Enable" and value == 1 and self.hw_error & self.get("Unloading_Condition"):
                self.log("write_refused", "torque enable while a protection fault is active")
                continue
            self.mem[reg.addr: reg.addr + reg.size] = raw
            changed.add(name)
        if "Torque_Enable" in changed:
            self.motor.enable(self.get("Torque_Enable") == 1)
        self._apply_motor_params()
        return self.hw_error

    def set_hardware_error(self, name: str | int) -> None:
        self.hw_error |= self.hw_bits(name)
        if self.hw_error & self.get("Unloading_Condition"):  # protection: the servo unloads (torque off)
            self.motor.enable(False)
            self.put("Torque_Enable", 0)
        self.log("hardware_error", f"bits 0x{self.hw_error:02x}")

    def clear_hardware_error(self) -> None:
        self.hw_error = 0


class FeetechBus(ServoBusEmulator):
    """An STS bus on a pty."""

    family = "feetech"

    servo_class = FeetechServo
    default_model = "sts3215"

    def _extract_frames(self, buf: bytearray) -> list[bytes]:
        frames = []
        while True:
            i = buf.find(b"\xff\xff")
            if i < 0:
                del buf[: max(0, len(buf) - 1)]
                return frames
            del buf[:i]
            if len(buf) >= 3 and buf[2] == 0xFF:  # FF FF FF: the header starts one byte later
                del buf[0]
                continue
            if len(buf) < 4:
                return frames
            length = buf[3]
            if length < 2:
                del buf[0]
                continue
            if len(buf) < length + 4:
                return frames
            frames.append(bytes(buf[: length + 4]))
            del buf[: length + 4]

    def _dispatch(self, frame: bytes, now: float) -> list[tuple[int, bytes]]:
        sid, inst, p = frame[2], frame[4], frame[5:-1]
        if checksum(frame[2:-1]) != frame[-1]:
            self.log(sid, "bad_checksum_instruction")  # the servo ignores it
            return []
        if inst == SYNC_READ:
            if len(p) < 2:
                return []
            replies = []
            for target in p[2:]:
                servo = self._listening(target)
                data = servo.read(p[0], p[1], now) if servo is not None else None
                if data is not None:
                    replies.append((target, packet(target, servo.hw_error, data)))
            return replies
        if inst == SYNC_WRITE:
            if len(p) >= 2 and p[1] > 0:
                addr, length = p[0], p[1]
                for k in range(2, len(p) - length, length + 1):
                    servo = self._listening(p[k])
                    if servo is not None:
                        servo.write(addr, p[k + 1: k + 1 + length], now)
            return []
        unicast = sid != BROADCAST_ID
        targets = [s for s in (self._listening(i) for i in (sorted(self.servos) if not unicast else [sid])) if s]
        replies = []
        for servo in targets:
            data = self._single(servo, inst, p, now)
            wants_reply = inst in (PING, READ) or servo.get("Response_Status_Level") >= 1
            if data is not None and wants_reply and (unicast or inst == PING):
                replies.append((servo.id, packet(servo.id, servo.hw_error, data)))
        return replies

    def _single(self, servo: FeetechServo, inst: int, p: bytes, now: float) -> bytes | None:
        """One servo's part of an instruction; the reply's data, or None for no reply."""
        if inst == PING:
            return b""
        if inst == READ:
            return servo.read(p[0], p[1], now) if len(p) == 2 else None
        if inst == WRITE:
            return b"" if len(p) >= 2 and servo.write(p[0], p[1:], now) is not None else None
        if inst == REG_WRITE:
            servo.registered = (p[0], bytes(p[1:])) if len(p) >= 2 else None
            return b""
        if inst == ACTION:
            if servo.registered is not None:
                (addr, data), servo.registered = servo.registered, None
                servo.write(addr, data, now)
            return b""
        self.log(servo.id, "unknown_instruction", f"0x{inst:02x}")
        return None


def main(argv: list[str] | None = None) -> None:
    args = cli_parser("python -m sim.feetech_bus", "sts3215", 1_000_000).parse_args(argv)
    models = per_id(args.models, args.ids, args.model, "models")
    positions = per_id(args.positions, args.ids, 2048.0, "positions")
    try:
        bus = FeetechBus.create(args.ids, models=models, baud=args.baud, positions=positions,
                                return_delay=args.return_delay, timing=not args.no_timing,
                                usb_latency_s=args.usb_latency_ms / 1000.0, wrong_baud=args.wrong_baud, seed=args.seed)
    except ValueError as exc:
        raise SystemExit(f"error: {exc}") from None
    serve_cli(bus, args.link)


if __name__ == "__main__":
    main(sys.argv[1:])
