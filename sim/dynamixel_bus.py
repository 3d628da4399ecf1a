"""Dynamixel Protocol 2.0 bus emulator on a pseudo-terminal (X-series: XL330-M288, XL430-W250, XM430-W350).

Run ``python -m sim.dynamixel_bus --ids 1 2 3 4 5 6 --model xl430 --baud 1000000``; it prints the pty
path to give ``dynamixel_sdk.PortHandler`` (or ``backend.port``). Implemented: CRC-16 (polynomial
0x8005), byte stuffing both ways, PING (also broadcast), READ, WRITE, REG_WRITE/ACTION, REBOOT,
FACTORY_RESET, SYNC_READ, FAST_SYNC_READ, SYNC_WRITE, BULK_READ, BULK_WRITE; status packets with the
error field; EEPROM writes refused with torque on (access error); goals outside the position limits
refused (data limit error); the motor model, timing and faults of ``sim.servo_bus``.
Not modelled: the single-turn wrap of Present_Position, current/PWM control modes (treated as position).
"""

from __future__ import annotations

import sys

from sim.control_tables import DXL_HW_ERRORS
from sim.servo_bus import TICKS_PER_REV, ServoBusEmulator, Servo, cli_parser, decode_value, per_id, serve_cli

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
STATUS = 0x55
PING, READ, WRITE, REG_WRITE, ACTION, FACTORY_RESET, REBOOT, CLEAR = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x08, 0x10
SYNC_READ, SYNC_WRITE, FAST_SYNC_READ, BULK_READ, BULK_WRITE = 0x82, 0x83, 0x8A, 0x92, 0x93
ERR_RESULT_FAIL, ERR_INSTRUCTION, ERR_CRC, ERR_DATA_RANGE, ERR_DATA_LENGTH, ERR_DATA_LIMIT, ERR_ACCESS = range(1, 8)
ERR_ALERT = 0x80

VELOCITY_UNIT = 0.229 / 60.0 * TICKS_PER_REV  #: ticks/s per Present/Profile_Velocity unit (0.229 rpm)
ACCELERATION_UNIT = 214.577 / 3600.0 * TICKS_PER_REV  #: ticks/s^2 per Profile_Acceleration unit (214.577 rev/min^2)


def _crc_table() -> list[int]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else crc << 1
        table.append(crc & 0xFFFF)
    return table


_CRC_TABLE = _crc_table()


def crc16(data: bytes | bytearray) -> int:
    """Dynamixel CRC-16: polynomial 0x8005, initial 0, not reflected, over header..last parameter."""
    crc = 0
    for byte in data:
        crc = ((crc << 8) ^ _CRC_TABLE[((crc >> 8) ^ byte) & 0xFF]) & 0xFFFF
    return crc


def stuff(payload: bytes) -> bytes:
    """Insert 0xFD after every FF FF FD in the instruction/parameter region."""
    out = bytearray()
    for i, byte in enumerate(payload):
        out.append(byte)
        if byte == 0xFD and i >= 2 and payload[i - 2] == 0xFF and payload[i - 1] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(payload: bytes) -> bytes:
    """Remove the 0xFD that follows every FF FF FD."""
    out = bytearray()
    for i, byte in enumerate(payload):
        if byte == 0xFD and i >= 3 and payload[i - 3: i] == b"\xff\xff\xfd":
            continue
        out.append(byte)
    return bytes(out)


def packet(servo_id: int, payload: bytes) -> bytes:
    """A complete packet (instruction or status) from its unstuffed payload (INST [ERR] params)."""
    body = stuff(payload)
    head = HEADER + bytes([servo_id]) + (len(body) + 2).to_bytes(2, "little") + body
    return head + crc16(head).to_bytes(2, "little")


def status_packet(servo_id: int, error: int, params: bytes = b"") -> bytes:
    return packet(servo_id, bytes([STATUS, error]) + params)


class DynamixelServo(Servo):
    """An X-series servo: EEPROM/RAM rules, homing offset and drive mode, profile-driven motor."""

    hw_error_bits = DXL_HW_ERRORS

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.put("Goal_Position", 2048)  # a stale goal: enabling torque before writing goal = present jumps
        self.registered: tuple[int, bytes] | None = None
        self._apply_motor_params()

    # frame conversion: Present = direction * shaft + Homing_Offset
    def _direction(self) -> int:
        return -1 if self.get("Drive_Mode") & 1 else 1

    def goal_to_shaft(self, goal: int) -> float:
        return float(self._direction() * (goal - self.get("Homing_Offset")))

    def _apply_motor_params(self) -> None:
        m = self.motor
        m.profile_velocity = self.get("Profile_Velocity") * VELOCITY_UNIT
        m.profile_acceleration = self.get("Profile_Acceleration") * ACCELERATION_UNIT
        m.max_velocity = min(self.table.max_speed_rpm, max(self.get("Velocity_Limit"), 1) * 0.229) / 60 * TICKS_PER_REV
        m.goal = self.goal_to_shaft(self.get("Goal_Position"))

    def status_error(self, code: int = 0) -> int:
        return code | (ERR_ALERT if self.hw_error else 0)

    def publish(self, now: float) -> None:
        m, d = self.motor, self._direction()
        self.put("Present_Position", round(d * m.position + self.get("Homing_Offset")))
        self.put("Present_Velocity", round(d * m.velocity / VELOCITY_UNIT))
        self.put("Position_Trajectory", round(d * m.ref + self.get("Homing_Offset")))
        self.put("Velocity_Trajectory", round(d * m.ref_vel / VELOCITY_UNIT))
        self.put("Moving", int(m.moving))
        self.put("Realtime_Tick", int(now * 1000) % 32768)
        self.put("Hardware_Error_Status", self.hw_error)
        self.put("Torque_Enable", int(m.enabled))

    def write(self, addr: int, data: bytes, now: float) -> int:
        end = addr + len(data)
        if not data or end > len(self.mem):
            return ERR_ACCESS
        covered = [(n, r) for n, r in self.table.regs.items() if r.addr < end and r.addr + r.size > addr]
        if sum(r.size for _, r in covered) != len(data) or covered and (min(r.addr for _, r in covered) != addr):
            self.log("write_refused", f"addr {addr} len {len(data)} does not cover whole registers")
            return ERR_DATA_LENGTH
        torque_on = self.get("Torque_Enable") == 1
        for name, reg in covered:
            value = decode_value(reg, data[reg.addr - addr: reg.addr - addr + reg.size])
            if not reg.writable:
                self.log("write_refused", f"{name} is read-only")
                return ERR_ACCESS
            if reg.addr < self.table.eeprom_end and torque_on:
                self.log("eeprom_write_torque_on", name)
                return ERR_ACCESS
            if isinstance(reg.valid, tuple) and not reg.valid[0] <= value <= reg.valid[1] or \
                    isinstance(reg.valid, frozenset) and value not in reg.valid:
                self.log("write_refused", f"{name}={value} out of range")
                return ERR_DATA_RANGE
            if name == "Goal_Position" and self.get("Operating_Mode") in (3, 5):
                lo, hi = self.get("Min_Position_Limit"), self.get("Max_Position_Limit")
                if not lo <= value <= hi:
                    self.log("goal_outside_limits", f"{value} not in [{lo}, {hi}]")
                    return ERR_DATA_LIMIT
            if name == "Torque_Enable" and value == 1 and self.hw_error & self.get("Shutdown"):
                self.log("write_refused", "torque enable during a hardware-error shutdown; reboot first")
                return ERR_RESULT_FAIL
        self.refresh(now)
        self.mem[addr:end] = data
        names = {n for n, _ in covered}
        if "Torque_Enable" in names:
            self.motor.enable(self.get("Torque_Enable") == 1)
        if names & {"Goal_Position", "Homing_Offset", "Drive_Mode", "Profile_Velocity", "Profile_Acceleration",
                    "Velocity_Limit", "Torque_Enable"}:
            self._apply_motor_params()
        if "Goal_Position" in names:
            self.goal_log.append((now, self.get("Goal_Position")))
        return 0

    def set_hardware_error(self, name: str | int) -> None:
        self.hw_error |= self.hw_bits(name)
        self.put("Hardware_Error_Status", self.hw_error)
        if self.hw_error & self.get("Shutdown"):  # the servo protects itself: torque off until reboot
            self.motor.enable(False)
            self.put("Torque_Enable", 0)
        self.log("hardware_error", f"bits 0x{self.hw_error:02x}")

    def reboot(self) -> None:
        self.hw_error = 0
        self.motor.enable(False)
        self.put("Torque_Enable", 0)
        self.put("Hardware_Error_Status", 0)
        self.registered = None


class DynamixelBus(ServoBusEmulator):
    """A Protocol 2.0 bus of X-series servos on a pty."""

    family = "dynamixel"

    servo_class = DynamixelServo
    default_model = "xl430-w250"

    def _extract_frames(self, buf: bytearray) -> list[bytes]:
        frames = []
        while True:
            i = buf.find(HEADER)
            if i < 0:
                del buf[: max(0, len(buf) - 3)]
                return frames
            del buf[:i]
            if len(buf) < 7:
                return frames
            length = buf[5] | buf[6] << 8
            if length < 3 or length > 1024:
                del buf[0]
                continue
            if len(buf) < 7 + length:
                return frames
            frames.append(bytes(buf[: 7 + length]))
            del buf[: 7 + length]

    def _dispatch(self, frame: bytes, now: float) -> list[tuple[int, bytes]]:
        sid = frame[4]
        unicast = sid != BROADCAST_ID
        if crc16(frame[:-2]) != int.from_bytes(frame[-2:], "little"):
            self.log(sid, "bad_crc_instruction")
            servo = self._listening(sid) if unicast else None
            return [(sid, status_packet(sid, servo.status_error(ERR_CRC)))] if servo else []
        payload = unstuff(frame[7:-2])
        inst, p = payload[0], payload[1:]
        if inst in (SYNC_READ, FAST_SYNC_READ, SYNC_WRITE, BULK_READ, BULK_WRITE):
            return self._group(inst, p, now) if not unicast else []
        targets = [s for s in (self._listening(i) for i in (sorted(self.servos) if not unicast else [sid])) if s]
        replies = []
        for servo in targets:
            code, params = self._single(servo, inst, p, now)
            level = servo.get("Status_Return_Level")
            wants_reply = inst == PING or (inst == READ and level >= 1) or level >= 2
            if (unicast or inst == PING) and wants_reply and code is not None:
                replies.append((servo.id, status_packet(servo.id, servo.status_error(code), params)))
        return replies

    def _single(self, servo: DynamixelServo, inst: int, p: bytes, now: float) -> tuple[int | None, bytes]:
        """One servo's part of a unicast/broadcast instruction: (error code or None for no reply, params)."""
        if inst == PING:
            return 0, servo.get("Model_Number").to_bytes(2, "little") + bytes([servo.get("Firmware_Version")])
        if inst == READ:
            if len(p) != 4:
                return ERR_DATA_LENGTH, b""
            data = servo.read(int.from_bytes(p[:2], "little"), int.from_bytes(p[2:], "little"), now)
            return (0, data) if data is not None else (ERR_ACCESS, b"")
        if inst == WRITE:
            return (servo.write(int.from_bytes(p[:2], "little"), p[2:], now) if len(p) > 2 else ERR_DATA_LENGTH), b""
        if inst == REG_WRITE:
            if len(p) <= 2:
                return ERR_DATA_LENGTH, b""
            servo.registered = (int.from_bytes(p[:2], "little"), bytes(p[2:]))
            servo.put("Registered_Instruction", 1)
            return 0, b""
        if inst == ACTION:
            if servo.registered is None:
                return ERR_INSTRUCTION, b""
            (addr, data), servo.registered = servo.registered, None
            servo.put("Registered_Instruction", 0)
            return servo.write(addr, data, now), b""
        if inst == REBOOT:
            servo.reboot()
            return 0, b""
        if inst == FACTORY_RESET:
            keep = {"ID": servo.get("ID"), "Baud_Rate": servo.get("Baud_Rate")}
            option = p[0] if p else 0xFF
            for name, reg in servo.table.regs.items():
                servo.put(name, reg.default)
            servo.put("ID", keep["ID"] if option in (0x01, 0x02) else 1)
            servo.put("Baud_Rate", keep["Baud_Rate"] if option == 0x02 else 1)
            servo.reboot()
            return 0, b""
        if inst == CLEAR:
            return 0, b""
        return ERR_INSTRUCTION, b""

    def _group(self, inst: int, p: bytes, now: float) -> list[tuple[int, bytes]]:
        replies: list[tuple[int, bytes]] = []
        if inst in (SYNC_READ, FAST_SYNC_READ):
            addr, length, ids = int.from_bytes(p[:2], "little"), int.from_bytes(p[2:4], "little"), list(p[4:])
            if inst == FAST_SYNC_READ:
                return self._fast_sync_read(addr, length, ids, now)
            for sid in ids:
                servo = self._listening(sid)
                if servo is not None:
                    data = servo.read(addr, length, now)
                    code = 0 if data is not None else ERR_ACCESS
                    replies.append((sid, status_packet(sid, servo.status_error(code), data or b"")))
        elif inst == SYNC_WRITE:
            addr, length = int.from_bytes(p[:2], "little"), int.from_bytes(p[2:4], "little")
            for k in range(4, len(p) - length, length + 1):
                servo = self._listening(p[k])
                if servo is not None:
                    servo.write(addr, p[k + 1: k + 1 + length], now)
        elif inst == BULK_READ:
            for k in range(0, len(p) - 4, 5):
                servo = self._listening(p[k])
                if servo is not None:
                    data = servo.read(int.from_bytes(p[k + 1: k + 3], "little"),
                                      int.from_bytes(p[k + 3: k + 5], "little"), now)
                    replies.append((p[k], status_packet(p[k], servo.status_error(0 if data is not None else ERR_ACCESS),
                                                        data or b"")))
        elif inst == BULK_WRITE:
            k = 0
            while k + 5 <= len(p):
                sid, addr, length = p[k], int.from_bytes(p[k + 1: k + 3], "little"), int.from_bytes(p[k + 3: k + 5], "little")
                servo = self._listening(sid)
                if servo is not None:
                    servo.write(addr, p[k + 5: k + 5 + length], now)
                k += 5 + length
        return replies

    def _fast_sync_read(self, addr: int, length: int, ids: list[int], now: float) -> list[tuple[int, bytes]]:
        """One packet from 0xFE: [ERR ID data CRC] per servo, the last CRC being the packet's (not stuffed,
        as the SDK does not unstuff fast replies). A missing servo breaks the chain: the packet is cut short."""
        size = 1 + len(ids) * (length + 4)
        out = bytearray(HEADER + bytes([BROADCAST_ID]) + size.to_bytes(2, "little") + bytes([STATUS]))
        for k, sid in enumerate(ids):
            servo = self._listening(sid)
            data = servo.read(addr, length, now) if servo is not None else None
            if data is None:
                return [(ids[0], bytes(out))] if k > 0 else []
            out += bytes([servo.status_error(0), sid]) + data
            out += crc16(out).to_bytes(2, "little")
        return [(ids[0], bytes(out))]


def main(argv: list[str] | None = None) -> None:
    args = cli_parser("python -m sim.dynamixel_bus", "xl430-w250", 1_000_000).parse_args(argv)
    models = per_id(args.models, args.ids, args.model, "models")
    positions = per_id(args.positions, args.ids, 2048.0, "positions")
    try:
        bus = DynamixelBus.create(args.ids, models=models, baud=args.baud, positions=positions,
                                  return_delay=args.return_delay, timing=not args.no_timing,
                                  usb_latency_s=args.usb_latency_ms / 1000.0, wrong_baud=args.wrong_baud, seed=args.seed)
    except ValueError as exc:
        raise SystemExit(f"error: {exc}") from None
    serve_cli(bus, args.link)


if __name__ == "__main__":
    main(sys.argv[1:])
