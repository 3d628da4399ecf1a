"""Servo control tables as data: Dynamixel X-series (XL330-M288, XL430-W250, XM430-W350) and Feetech STS3215.

Addresses and sizes follow the ROBOTIS e-Manual / the dynamixel_easy_sdk ``.model`` files and the
Feetech STS memory table (see /work/shared/reference/robot-protocols.md §1.4, §2.4). The emulators
load their register maps from here; the backends keep their own few addresses so the emulator
stays an independent oracle.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Reg:
    """One control-table item."""

    addr: int
    size: int  #: bytes: 1, 2 or 4
    writable: bool = True
    default: int = 0
    signed: bool = False  #: two's complement (Dynamixel)
    sign_bit: int | None = None  #: sign-magnitude with the sign at this bit (Feetech)
    valid: tuple[int, int] | frozenset[int] | None = None  #: allowed written values


@dataclass(frozen=True)
class ControlTable:
    """A model's register map plus the physical numbers its emulator needs."""

    model: str  #: canonical name, e.g. "xl430-w250"
    family: str  #: "dynamixel" or "feetech"
    model_number: int
    regs: dict[str, Reg]
    eeprom_end: int  #: addresses below this are EEPROM
    memory_size: int
    max_speed_rpm: float  #: no-load speed at the nominal voltage
    response_time_s: float  #: first-order lag of the shaft behind the internal profile
    baud_rates: dict[int, int] = field(default_factory=dict)  #: Baud_Rate register value -> bit/s
    aliases: tuple[str, ...] = ()


R = Reg
_RO = dict(writable=False)

#: Dynamixel X-series Baud_Rate register (index -> bit/s).
DXL_BAUD_RATES = {0: 9600, 1: 57600, 2: 115200, 3: 1_000_000, 4: 2_000_000, 5: 3_000_000, 6: 4_000_000, 7: 4_500_000}
#: Feetech STS Baud_Rate register (index -> bit/s).
STS_BAUD_RATES = {0: 1_000_000, 1: 500_000, 2: 250_000, 3: 128_000, 4: 115200, 5: 57600, 6: 38400, 7: 19200}

#: Dynamixel Hardware_Error_Status bits (address 70).
DXL_HW_ERRORS = {"input_voltage": 0x01, "overheating": 0x04, "motor_encoder": 0x08, "electrical_shock": 0x10, "overload": 0x20}
#: Feetech status-packet ERR bits.
STS_HW_ERRORS = {"voltage": 0x01, "angle_sensor": 0x02, "overheating": 0x04, "overcurrent": 0x08, "overload": 0x20}


def _dxl_common(model_number: int, firmware: int, *, temp_limit: int, vmax: int, vmin: int, vel_limit: int,
                gains: tuple[int, int, int, int, int], voltage: int, current: bool, modes: frozenset[int]) -> dict[str, Reg]:
    vi, vp, pd, pi, pp = gains
    regs = {
        "Model_Number": R(0, 2, default=model_number, **_RO),
        "Model_Information": R(2, 4, **_RO),
        "Firmware_Version": R(6, 1, default=firmware, **_RO),
        "ID": R(7, 1, default=1, valid=(0, 252)),
        "Baud_Rate": R(8, 1, default=1, valid=(0, 7)),
        "Return_Delay_Time": R(9, 1, default=250, valid=(0, 254)),
        "Drive_Mode": R(10, 1, default=0, valid=(0, 13)),
        "Operating_Mode": R(11, 1, default=3, valid=modes),
        "Secondary_ID": R(12, 1, default=255),
        "Protocol_Type": R(13, 1, default=2, valid=frozenset({1, 2})),
        "Homing_Offset": R(20, 4, signed=True, valid=(-1_044_479, 1_044_479)),
        "Moving_Threshold": R(24, 4, default=10, valid=(0, 1023)),
        "Temperature_Limit": R(31, 1, default=temp_limit, valid=(0, 100)),
        "Max_Voltage_Limit": R(32, 2, default=vmax),
        "Min_Voltage_Limit": R(34, 2, default=vmin),
        "PWM_Limit": R(36, 2, default=885, valid=(0, 885)),
        "Velocity_Limit": R(44, 4, default=vel_limit, valid=(0, 2047)),
        "Max_Position_Limit": R(48, 4, default=4095, valid=(0, 4095)),
        "Min_Position_Limit": R(52, 4, default=0, valid=(0, 4095)),
        "Shutdown": R(63, 1, default=0x34),
        "Torque_Enable": R(64, 1, valid=(0, 1)),
        "LED": R(65, 1, valid=(0, 1)),
        "Status_Return_Level": R(68, 1, default=2, valid=(0, 2)),
        "Registered_Instruction": R(69, 1, **_RO),
        "Hardware_Error_Status": R(70, 1, **_RO),
        "Velocity_I_Gain": R(76, 2, default=vi),
        "Velocity_P_Gain": R(78, 2, default=vp),
        "Position_D_Gain": R(80, 2, default=pd),
        "Position_I_Gain": R(82, 2, default=pi),
        "Position_P_Gain": R(84, 2, default=pp),
        "Feedforward_2nd_Gain": R(88, 2),
        "Feedforward_1st_Gain": R(90, 2),
        "Bus_Watchdog": R(98, 1),
        "Goal_PWM": R(100, 2, default=885, signed=True),
        "Goal_Velocity": R(104, 4, signed=True),
        "Profile_Acceleration": R(108, 4, valid=(0, 32767)),
        "Profile_Velocity": R(112, 4, valid=(0, 32767)),
        "Goal_Position": R(116, 4, signed=True),
        "Realtime_Tick": R(120, 2, **_RO),
        "Moving": R(122, 1, **_RO),
        "Moving_Status": R(123, 1, **_RO),
        "Present_PWM": R(124, 2, signed=True, **_RO),
        "Present_Velocity": R(128, 4, signed=True, **_RO),
        "Present_Position": R(132, 4, signed=True, **_RO),
        "Velocity_Trajectory": R(136, 4, signed=True, **_RO),
        "Position_Trajectory": R(140, 4, signed=True, **_RO),
        "Present_Input_Voltage": R(144, 2, default=voltage, **_RO),
        "Present_Temperature": R(146, 1, default=30, **_RO),
    }
    if current:
        regs["Current_Limit"] = R(38, 2, default=1750 if model_number == 1200 else 1193)
        regs["Goal_Current"] = R(102, 2, default=regs["Current_Limit"].default, signed=True)
        regs["Present_Current"] = R(126, 2, signed=True, **_RO)
    else:
        regs["Present_Load"] = R(126, 2, signed=True, **_RO)
    return regs


XL330_M288 = ControlTable(
    model="xl330-m288", family="dynamixel", model_number=1200, eeprom_end=64, memory_size=256,
    regs=_dxl_common(1200, 46, temp_limit=70, vmax=70, vmin=35, vel_limit=445, gains=(1600, 180, 0, 0, 400),
                     voltage=50, current=True, modes=frozenset({0, 1, 3, 4, 5, 16})),
    max_speed_rpm=103.0, response_time_s=0.025, baud_rates=DXL_BAUD_RATES, aliases=("xl330", "xl330_m288"),
)
XL430_W250 = ControlTable(
    model="xl430-w250", family="dynamixel", model_number=1060, eeprom_end=64, memory_size=256,
    regs=_dxl_common(1060, 52, temp_limit=72, vmax=140, vmin=60, vel_limit=265, gains=(1000, 100, 4000, 0, 640),
                     voltage=120, current=False, modes=frozenset({1, 3, 4, 16})),
    max_speed_rpm=57.0, response_time_s=0.03, baud_rates=DXL_BAUD_RATES, aliases=("xl430", "xl430_w250"),
)
XM430_W350 = ControlTable(
    model="xm430-w350", family="dynamixel", model_number=1020, eeprom_end=64, memory_size=256,
    regs=_dxl_common(1020, 52, temp_limit=80, vmax=160, vmin=95, vel_limit=200, gains=(1920, 100, 0, 0, 800),
                     voltage=120, current=True, modes=frozenset({0, 1, 3, 4, 5, 16})),
    max_speed_rpm=46.0, response_time_s=0.025, baud_rates=DXL_BAUD_RATES, aliases=("xm430", "xm430_w350"),
)

_S = dict(sign_bit=15)
STS3215 = ControlTable(
    model="sts3215", family="feetech", model_number=777, eeprom_end=40, memory_size=128,
    regs={
        "Firmware_Major_Version": R(0, 1, default=3, **_RO),
        "Firmware_Minor_Version": R(1, 1, default=10, **_RO),
        "Model_Number": R(3, 2, default=777, **_RO),
        "ID": R(5, 1, default=1, valid=(0, 253)),
        "Baud_Rate": R(6, 1, default=0, valid=(0, 7)),
        "Return_Delay_Time": R(7, 1, default=250),
        "Response_Status_Level": R(8, 1, default=1, valid=(0, 1)),
        "Min_Position_Limit": R(9, 2, default=0, valid=(0, 4095)),
        "Max_Position_Limit": R(11, 2, default=4095, valid=(0, 4095)),
        "Max_Temperature_Limit": R(13, 1, default=70),
        "Max_Voltage_Limit": R(14, 1, default=140),
        "Min_Voltage_Limit": R(15, 1, default=40),
        "Max_Torque_Limit": R(16, 2, default=1000, valid=(0, 1000)),
        "Phase": R(18, 1, default=12),
        "Unloading_Condition": R(19, 1, default=0x2C),
        "LED_Alarm_Condition": R(20, 1, default=0x2F),
        "P_Coefficient": R(21, 1, default=32),
        "D_Coefficient": R(22, 1, default=32),
        "I_Coefficient": R(23, 1, default=0),
        "Minimum_Startup_Force": R(24, 2, default=16),
        "CW_Dead_Zone": R(26, 1, default=1),
        "CCW_Dead_Zone": R(27, 1, default=1),
        "Protection_Current": R(28, 2, default=500),
        "Angular_Resolution": R(30, 1, default=1),
        "Homing_Offset": R(31, 2, sign_bit=11, valid=(-2047, 2047)),
        "Operating_Mode": R(33, 1, default=0, valid=(0, 3)),
        "Protective_Torque": R(34, 1, default=20),
        "Protection_Time": R(35, 1, default=200),
        "Overload_Torque": R(36, 1, default=80),
        "Velocity_closed_loop_P_proportional_coefficient": R(37, 1, default=10),
        "Over_Current_Protection_Time": R(38, 1, default=200),
        "Velocity_closed_loop_I_integral_coefficient": R(39, 1, default=200),
        "Torque_Enable": R(40, 1, valid=frozenset({0, 1, 128})),
        "Acceleration": R(41, 1, valid=(0, 254)),
        "Goal_Position": R(42, 2, **_S),
        "Goal_Time": R(44, 2),
        "Goal_Velocity": R(46, 2, **_S),
        "Torque_Limit": R(48, 2, default=1000, valid=(0, 1000)),
        "Lock": R(55, 1, default=1, valid=(0, 1)),
        "Present_Position": R(56, 2, **_S, **_RO),
        "Present_Velocity": R(58, 2, **_S, **_RO),
        "Present_Load": R(60, 2, sign_bit=10, **_RO),
        "Present_Voltage": R(62, 1, default=120, **_RO),
        "Present_Temperature": R(63, 1, default=30, **_RO),
        "Status": R(65, 1, **_RO),
        "Moving": R(66, 1, **_RO),
        "Present_Current": R(69, 2, **_S, **_RO),
        "Maximum_Acceleration": R(85, 1, default=254),
    },
    max_speed_rpm=45.0, response_time_s=0.035, baud_rates=STS_BAUD_RATES, aliases=("sts3215", "sts-3215", "st3215"),
)

TABLES: tuple[ControlTable, ...] = (XL330_M288, XL430_W250, XM430_W350, STS3215)


def get_table(name: str) -> ControlTable:
    """Look up a control table by model name or alias (case-insensitive), e.g. "xl430" or "STS3215"."""
    key = name.strip().lower().replace("_", "-")
    for table in TABLES:
        if key == table.model or key in {a.replace("_", "-") for a in table.aliases}:
            return table
    known = ", ".join(t.model for t in TABLES)
    raise ValueError(f"unknown servo model '{name}'; known models: {known}")


def baud_index(table: ControlTable, baud: int) -> int:
    """The Baud_Rate register value for ``baud`` bit/s on this model."""
    for index, rate in table.baud_rates.items():
        if rate == baud:
            return index
    rates = ", ".join(str(r) for r in table.baud_rates.values())
    raise ValueError(f"{table.model} does not support {baud} baud; supported: {rates}")
