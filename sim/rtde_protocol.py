"""RTDE wire format (Universal Robots Real-Time Data Exchange, protocol v2), controller side.

Every package is ``uint16 size | uint8 type | payload``, big-endian, with ``size`` counting the
3-byte header. This module holds the package codes, the name -> type table a controller answers
recipe setups from, and the struct packing of recipes; it has no sockets and no robot state.

Sources: Universal Robots' RTDE guide (names and types), ur_rtde 1.6.5 as observed against the
emulator (which names it requests and the sizes it decodes them with).
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass, field

HEADER = struct.Struct(">HB")

# Package types (ASCII letters).
REQUEST_PROTOCOL_VERSION = ord("V")
GET_URCONTROL_VERSION = ord("v")
TEXT_MESSAGE = ord("M")
DATA_PACKAGE = ord("U")
CONTROL_PACKAGE_SETUP_OUTPUTS = ord("O")
CONTROL_PACKAGE_SETUP_INPUTS = ord("I")
CONTROL_PACKAGE_START = ord("S")
CONTROL_PACKAGE_PAUSE = ord("P")

NOT_FOUND = "NOT_FOUND"
IN_USE = "IN_USE"

#: struct format of each RTDE type (big-endian prefix added by :class:`Recipe`).
TYPE_FORMAT = {
    "BOOL": "?",
    "UINT8": "B",
    "UINT32": "I",
    "UINT64": "Q",
    "INT32": "i",
    "DOUBLE": "d",
    "VECTOR3D": "3d",
    "VECTOR6D": "6d",
    "VECTOR6INT32": "6i",
    "VECTOR6UINT32": "6I",
}

_V6 = "VECTOR6D"
_ALL = None  #: on every controller
_E = {5: (5, 0)}  #: e-Series only
#: Fixed-name outputs: name -> (type, availability). Availability maps a major version (3 = CB3,
#: 5 = e-Series) to the first (major, minor) offering the field; a missing major means never.
OUTPUTS: dict[str, tuple[str, dict[int, tuple[int, int]] | None]] = {
    "timestamp": ("DOUBLE", _ALL),
    **{n: (_V6, _ALL) for n in (
        "target_q", "target_qd", "target_qdd", "target_current", "target_moment", "actual_q",
        "actual_qd", "actual_current", "joint_control_output", "actual_TCP_pose", "actual_TCP_speed",
        "actual_TCP_force", "target_TCP_pose", "target_TCP_speed", "joint_temperatures",
        "actual_joint_voltage")},
    "actual_qdd": (_V6, _E),
    "actual_current_window": (_V6, _E),
    "actual_moment": (_V6, _E),
    "actual_current_as_torque": (_V6, {5: (5, 23)}),
    "actual_digital_input_bits": ("UINT64", _ALL),
    "actual_digital_output_bits": ("UINT64", _ALL),
    "actual_execution_time": ("DOUBLE", _ALL),
    "robot_mode": ("INT32", _ALL),
    "joint_mode": ("VECTOR6INT32", _ALL),
    "safety_mode": ("INT32", _ALL),
    "safety_status": ("INT32", {3: (3, 10), 5: (5, 4)}),
    "actual_tool_accelerometer": ("VECTOR3D", _ALL),
    "speed_scaling": ("DOUBLE", _ALL),
    "target_speed_fraction": ("DOUBLE", _ALL),
    "actual_momentum": ("DOUBLE", _ALL),
    "actual_main_voltage": ("DOUBLE", _ALL),
    "actual_robot_voltage": ("DOUBLE", _ALL),
    "actual_robot_current": ("DOUBLE", _ALL),
    "runtime_state": ("UINT32", _ALL),
    "elbow_position": ("VECTOR3D", _ALL),
    "elbow_velocity": ("VECTOR3D", _ALL),
    "robot_status_bits": ("UINT32", _ALL),
    "safety_status_bits": ("UINT32", _ALL),
    "analog_io_types": ("UINT32", _ALL),
    "standard_analog_input0": ("DOUBLE", _ALL),
    "standard_analog_input1": ("DOUBLE", _ALL),
    "standard_analog_output0": ("DOUBLE", _ALL),
    "standard_analog_output1": ("DOUBLE", _ALL),
    "io_current": ("DOUBLE", _ALL),
    "tool_mode": ("UINT32", _ALL),
    "tool_analog_input_types": ("UINT32", _ALL),
    "tool_analog_input0": ("DOUBLE", _ALL),
    "tool_analog_input1": ("DOUBLE", _ALL),
    "tool_output_voltage": ("INT32", _ALL),
    "tool_output_current": ("DOUBLE", _ALL),
    "tool_temperature": ("DOUBLE", _ALL),
    "tcp_force_scalar": ("DOUBLE", _ALL),
    "output_bit_registers0_to_31": ("UINT32", _ALL),
    "output_bit_registers32_to_63": ("UINT32", _ALL),
    "input_bit_registers0_to_31": ("UINT32", _ALL),
    "input_bit_registers32_to_63": ("UINT32", _ALL),
    "tool_output_mode": ("UINT8", {5: (5, 2)}),
    "tool_digital_output0_mode": ("UINT8", {5: (5, 2)}),
    "tool_digital_output1_mode": ("UINT8", {5: (5, 2)}),
    "payload": ("DOUBLE", {3: (3, 11), 5: (5, 5)}),
    "payload_cog": ("VECTOR3D", {3: (3, 11), 5: (5, 5)}),
    "payload_inertia": (_V6, {3: (3, 15), 5: (5, 11)}),
    "script_control_line": ("UINT32", {3: (3, 14), 5: (5, 9)}),
    "ft_raw_wrench": (_V6, {5: (5, 9)}),  # CB3 has no built-in force/torque sensor
    "joint_position_deviation_ratio": ("DOUBLE", {5: (5, 15)}),
    "collision_detection_ratio": ("DOUBLE", {5: (5, 15)}),
}

#: Fixed-name inputs (what a client may write): name -> type.
INPUTS: dict[str, str] = {
    "speed_slider_mask": "UINT32",
    "speed_slider_fraction": "DOUBLE",
    "standard_digital_output_mask": "UINT8",
    "standard_digital_output": "UINT8",
    "configurable_digital_output_mask": "UINT8",
    "configurable_digital_output": "UINT8",
    "tool_digital_output_mask": "UINT8",
    "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8",
    "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE",
    "standard_analog_output_1": "DOUBLE",
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
    "external_force_torque": _V6,
}

N_REGISTERS = 48  #: int and double registers 0..47 (24..47 are the "upper range")
_REGISTER = re.compile(r"^(input|output)_(int|double|bit)_register_(\d+)$")
_REGISTER_TYPE = {"int": "INT32", "double": "DOUBLE", "bit": "BOOL"}


def register_index(name: str) -> tuple[str, str, int] | None:
    """``"input_int_register_3"`` -> ``("input", "int", 3)``; None for other names."""
    m = _REGISTER.match(name)
    if not m:
        return None
    direction, kind, idx = m.group(1), m.group(2), int(m.group(3))
    valid = 64 <= idx <= 127 if kind == "bit" else 0 <= idx < N_REGISTERS
    return (direction, kind, idx) if valid else None


def output_type(name: str, version: tuple[int, ...]) -> str:
    """The type a controller of ``version`` reports for output ``name``, or NOT_FOUND."""
    reg = register_index(name)
    if reg is not None:  # both input and output registers can be read back
        return _REGISTER_TYPE[reg[1]]
    entry = OUTPUTS.get(name)
    if entry is None:
        return NOT_FOUND
    typ, since = entry
    if since is not None:
        first = since.get(version[0])
        if first is None or tuple(version[:2]) < first:
            return NOT_FOUND  # newer than this controller, or not on this line (e.g. e-Series only)
    return typ


def input_type(name: str) -> str:
    """The type of input variable ``name``, or NOT_FOUND."""
    reg = register_index(name)
    if reg is not None:
        return _REGISTER_TYPE[reg[1]] if reg[0] == "input" else NOT_FOUND
    return INPUTS.get(name, NOT_FOUND)


def split_names(text: bytes | str) -> list[str]:
    """Comma-separated variable names; clients send a trailing comma, so empty items are dropped."""
    if isinstance(text, bytes):
        text = text.decode("ascii", errors="replace")
    return [n.strip() for n in text.split(",") if n.strip()]


@dataclass
class Recipe:
    """One output or input recipe: names, their types, and the packed layout."""

    recipe_id: int
    names: list[str]
    types: list[str]
    frequency: float = 0.0  #: outputs only, Hz
    _struct: struct.Struct = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._struct = struct.Struct(">" + "".join(TYPE_FORMAT.get(t, "") for t in self.types))

    @property
    def valid(self) -> bool:
        return all(t in TYPE_FORMAT for t in self.types)

    @property
    def size(self) -> int:
        return self._struct.size

    def pack(self, values: list) -> bytes:
        """Flatten per-variable values (scalars or sequences) into the payload after the recipe id."""
        flat: list = []
        for v, t in zip(values, self.types):
            if t.startswith("VECTOR"):
                flat.extend(v)
            else:
                flat.append(v)
        return self._struct.pack(*flat)

    def unpack(self, payload: bytes) -> dict[str, object]:
        """Inverse of :meth:`pack`: a name -> value mapping (vectors become tuples)."""
        flat = self._struct.unpack(payload)
        out, i = {}, 0
        for name, t in zip(self.names, self.types):
            n = int(TYPE_FORMAT[t][0]) if TYPE_FORMAT[t][0].isdigit() else 1
            out[name] = tuple(flat[i : i + n]) if n > 1 else flat[i]
            i += n
        return out


def package(ptype: int, payload: bytes = b"") -> bytes:
    """Frame one package."""
    return HEADER.pack(HEADER.size + len(payload), ptype) + payload


def text_message(message: str, source: str = "URControl", level: int = 1) -> bytes:
    """A v2 text-message package (level 0 exception, 1 error, 2 warning, 3 info)."""
    m, s = message.encode()[:255], source.encode()[:255]
    return package(TEXT_MESSAGE, bytes([len(m)]) + m + bytes([len(s)]) + s + bytes([level]))


def parse_setup_outputs(payload: bytes, protocol_version: int) -> tuple[float, list[str]]:
    """``O`` request -> (frequency Hz, names). Protocol v1 has no frequency field."""
    if protocol_version >= 2:
        if len(payload) < 8:
            raise ValueError("setup-outputs package shorter than its 8-byte frequency field")
        return struct.unpack(">d", payload[:8])[0], split_names(payload[8:])
    return 125.0, split_names(payload)


def recipe_reply(recipe: Recipe, protocol_version: int) -> bytes:
    """Payload of the answer to an ``O``/``I`` setup: recipe id + comma-separated types."""
    types = ",".join(recipe.types).encode()
    return (bytes([recipe.recipe_id]) + types) if protocol_version >= 2 else types


class PackageReader:
    """Incremental de-framer: feed bytes, take complete ``(type, payload)`` packages."""

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[tuple[int, bytes]]:
        self._buf += data
        out = []
        while len(self._buf) >= HEADER.size:
            size, ptype = HEADER.unpack_from(self._buf)
            if size < HEADER.size:
                raise ValueError(f"RTDE package with impossible size {size} (< 3); the stream is corrupt")
            if len(self._buf) < size:
                break
            out.append((ptype, bytes(self._buf[HEADER.size : size])))
            del self._buf[:size]
        return out
