"""Servo-arm calibration: per-joint offset and direction, recorded by hand and saved to YAML.

A joint's angle is ``q = direction * ((ticks - 2048) * 2*pi/4096 - offset)``: ``offset`` is the servo
angle (rad from its centre tick, in the servo's own sense) at which the joint reads 0, ``direction``
(+1/-1) whether the servo turns with or against the joint's positive sense. ``teleop calibrate``
calls :func:`calibrate`: torque off, the user puts the arm in its home pose (the config's ``home``),
then nudges every joint in its positive direction; both poses are read, the YAML is written.
"""

from __future__ import annotations

import datetime as _dt
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import yaml

from robots.config import RobotConfig, load_robot_config
from stlie.config import load_dataclass
from stlie.errors import ConfigError, RobotError

_RAD_PER_TICK = 2.0 * math.pi / 4096
_CENTER = 2048


@dataclass
class JointCalibration:
    id: int  #: servo ID
    offset: float  #: rad
    direction: int = 1  #: +1 or -1

    def __post_init__(self) -> None:
        if self.direction not in (-1, 1):
            raise ValueError(f"direction must be 1 or -1, got {self.direction}")
        if not math.isfinite(self.offset):
            raise ValueError(f"offset must be a finite number of radians, got {self.offset}")


@dataclass
class Calibration:
    robot: str
    joints: dict[str, JointCalibration] = field(default_factory=dict)  #: by joint name
    family: str = ""  #: "dynamixel" or "feetech"
    created: str = ""  #: ISO time of recording


def default_calibration_path(robot: str) -> Path:
    """Where ``teleop calibrate`` writes by default: $STLIE_CALIBRATION_DIR or ~/.config/stlie/calibration."""
    root = os.environ.get("STLIE_CALIBRATION_DIR") or os.path.join("~", ".config", "stlie", "calibration")
    return Path(root).expanduser() / f"{robot}.yaml"


def load_calibration(path: str | os.PathLike) -> Calibration:
    """Read a calibration YAML (ConfigError naming the file and key on any problem)."""
    return load_dataclass(Calibration, path)


def save_calibration(calibration: Calibration, path: str | os.PathLike) -> Path:
    """Write ``calibration`` as YAML, creating the folder; returns the path."""
    path = Path(path).expanduser()
    path.parent.mkdir(parents=True, exist_ok=True)
    data = asdict(calibration)
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def compute_calibration(robot: str, joint_names: Sequence[str], ids: Sequence[int], home_ticks: Sequence[float],
                        home: Sequence[float], directions: Sequence[int], family: str = "") -> Calibration:
    """Offsets that make the arm read ``home`` (rad) when its servos read ``home_ticks``."""
    if not len(joint_names) == len(ids) == len(home_ticks) == len(home) == len(directions):
        raise ConfigError("compute_calibration: joint_names, ids, home_ticks, home and directions differ in length")
    joints = {}
    for name, sid, ticks, q, d in zip(joint_names, ids, home_ticks, home, directions):
        raw = (float(ticks) - _CENTER) * _RAD_PER_TICK
        joints[name] = JointCalibration(id=int(sid), offset=round(raw - int(d) * float(q), 6), direction=int(d))
    created = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    return Calibration(robot=robot, joints=joints, family=family, created=created)


def directions_from_motion(joint_names: Sequence[str], before: np.ndarray, after: np.ndarray,
                           min_motion: float = 0.1) -> list[int]:
    """+1/-1 per joint from the sign of a nudge in the joint's positive direction (ticks before/after)."""
    delta = (np.asarray(after, dtype=float) - np.asarray(before, dtype=float)) * _RAD_PER_TICK
    still = [n for n, d in zip(joint_names, delta) if abs(d) < min_motion]
    if still:
        raise RobotError(f"joints {still} moved less than {math.degrees(min_motion):.0f} degrees; move each joint "
                         f"clearly in its positive direction and try again")
    return [1 if d > 0 else -1 for d in delta]


def make_servo_arm(config: RobotConfig, **overrides: Any):
    """The backend for a Dynamixel or Feetech robot config (through robots.registry)."""
    if config.type not in ("dynamixel", "feetech"):
        raise ConfigError(f"robot '{config.name}' is of type '{config.type}'; calibration by hand is for "
                          f"'dynamixel' and 'feetech' arms")
    from robots.registry import make_robot

    return make_robot(config, **overrides)


def calibrate(robot: RobotConfig | str, *, out: str | os.PathLike | None = None,
              prompt: Callable[[str], Any] = input, directions: Sequence[int] | None = None,
              min_motion: float = 0.1, **overrides: Any) -> Path:
    """Record offsets (and, unless ``directions`` is given, directions) by hand; write the YAML; return its path.

    ``prompt`` is shown each instruction and must return once the user has done it (``input`` by default).
    ``overrides`` go to the backend (e.g. ``port=``). The output defaults to the config's
    ``backend.calibration`` or :func:`default_calibration_path`.
    """
    config = robot if isinstance(robot, RobotConfig) else load_robot_config(robot)
    arm = make_servo_arm(config, **overrides)
    names = config.joint_names
    path = Path(out or arm.settings.calibration or default_calibration_path(config.name)).expanduser()
    try:
        arm.open_passive()
        pose = ", ".join(f"{n} {math.degrees(q):.0f} deg" for n, q in zip(names, config.home))
        prompt(f"Torque is off. Move the '{config.name}' arm by hand to its home pose ({pose}), then press Enter.")
        home_ticks = arm.read_raw_ticks()
        if directions is None:
            prompt("Now move every joint a little (at least 10 degrees) in its positive direction, as defined by "
                   "the robot model, and hold it there; then press Enter.")
            directions = directions_from_motion(names, home_ticks, arm.read_raw_ticks(), min_motion)
        elif len(directions) != len(names) or any(d not in (-1, 1) for d in directions):
            raise ConfigError(f"directions must be {len(names)} values of 1 or -1, got {list(directions)}")
        cal = compute_calibration(config.name, names, arm.ids, home_ticks, config.home, directions, config.type)
    finally:
        arm.disconnect()
    return save_calibration(cal, path)
