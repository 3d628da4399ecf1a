"""Typed robot configuration, loaded from ``configs/robots/<name>.yaml``."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from stlie.config import CONFIG_DIR, load_dataclass
from stlie.errors import ConfigError


@dataclass
class JointMapEntry:
    """Joint-map retargeting: robot joint = sign * scale * anatomical_angle + offset."""

    source: str  #: anatomical angle name, e.g. "shoulder_flexion" (robots.retarget_jointmap.ANGLE_NAMES), or "none"
    sign: float = 1.0
    scale: float = 1.0
    offset: float = 0.0  #: rad


@dataclass
class RetargetConfig:
    mode: str = "ik"  #: "ik" (hand position by inverse kinematics) or "jointmap"
    arm: str = "right"  #: which operator arm drives the robot
    joint_map: list[JointMapEntry] = field(default_factory=list)  #: one per robot joint (jointmap mode)
    workspace_scale: float = 1.0  #: operator hand offset (m) -> robot offset (m)
    workspace_center: list[float] = field(default_factory=lambda: [0.4, 0.0, 0.3])  #: m, robot base frame
    workspace_min: list[float] = field(default_factory=lambda: [-1.0, -1.0, 0.0])  #: m, box clamp
    workspace_max: list[float] = field(default_factory=lambda: [1.0, 1.0, 1.0])  #: m
    ee_site: str = "ee_site"  #: MuJoCo site that IK drives
    orientation: bool = False  #: also track hand orientation when the source gives it
    #: m, wrist - shoulder in the operator's neutral pose (torso frame, right arm; y mirrored for the left);
    #: IK maps it to workspace_center
    neutral_offset: list[float] = field(default_factory=lambda: [0.25, 0.0, -0.3])


@dataclass
class SafetyConfig:
    max_velocity: list[float] = field(default_factory=list)  #: rad/s per joint
    max_acceleration: list[float] = field(default_factory=list)  #: rad/s^2 per joint
    max_step: float = 0.05  #: rad, largest change of any joint in one tick
    hold_after_s: float = 0.25  #: no fresh operator data this long -> hold position
    stop_after_s: float = 1.0  #: no fresh operator data this long -> stop (torque kept, commands cease)
    startup_speed: float = 0.5  #: rad/s, speed of the smooth move to the first target


@dataclass
class RobotConfig:
    name: str
    type: str  #: backend: "sim", "dynamixel", "feetech" or "ur"
    joint_names: list[str]
    lower_limits: list[float]  #: rad
    upper_limits: list[float]  #: rad
    home: list[float]  #: rad, start pose
    control_rate_hz: float = 200.0
    actuation_lead_s: float = 0.02  #: delay from command to motion; the compensator predicts over it too
    model: str = ""  #: MuJoCo model name in robots/descriptions (used by sim and IK)
    retarget: RetargetConfig = field(default_factory=RetargetConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    backend: dict[str, Any] = field(default_factory=dict)  #: backend-specific settings (port, ids, host...)

    def __post_init__(self) -> None:
        self._check_finite()
        n = len(self.joint_names)
        for key in ("lower_limits", "upper_limits", "home"):
            if len(getattr(self, key)) != n:
                raise ConfigError(f"robot '{self.name}': {key} has {len(getattr(self, key))} values, expected {n} (one per joint)")
        lo, hi = np.asarray(self.lower_limits), np.asarray(self.upper_limits)
        if np.any(lo >= hi):
            raise ConfigError(f"robot '{self.name}': every lower limit must be below its upper limit")
        home = np.asarray(self.home)
        if np.any(home < lo) or np.any(home > hi):
            raise ConfigError(f"robot '{self.name}': home pose is outside the joint limits")
        for key in ("max_velocity", "max_acceleration"):
            v = getattr(self.safety, key)
            if v and len(v) != n:
                raise ConfigError(f"robot '{self.name}': safety.{key} needs {n} values")
        if not 1.0 <= self.control_rate_hz <= 1000.0:
            raise ConfigError(f"robot '{self.name}': control_rate_hz {self.control_rate_hz} outside 1..1000")

    def _check_finite(self) -> None:
        """NaN compares false with everything, so a NaN limit would pass every range check below and
        then turn each clamped command into NaN: refuse non-finite numbers by name first."""
        s, rt = self.safety, self.retarget
        numbers = {"lower_limits": self.lower_limits, "upper_limits": self.upper_limits, "home": self.home,
                   "control_rate_hz": [self.control_rate_hz], "actuation_lead_s": [self.actuation_lead_s],
                   "safety.max_velocity": s.max_velocity, "safety.max_acceleration": s.max_acceleration,
                   "safety.max_step": [s.max_step], "safety.hold_after_s": [s.hold_after_s],
                   "safety.stop_after_s": [s.stop_after_s], "safety.startup_speed": [s.startup_speed],
                   "retarget.workspace_scale": [rt.workspace_scale], "retarget.workspace_center": rt.workspace_center,
                   "retarget.workspace_min": rt.workspace_min, "retarget.workspace_max": rt.workspace_max,
                   "retarget.neutral_offset": rt.neutral_offset}
        for i, e in enumerate(rt.joint_map):
            numbers[f"retarget.joint_map[{i}]"] = [e.sign, e.scale, e.offset]
        for key, values in numbers.items():
            bad = [v for v in values if not np.isfinite(v)]
            if bad:
                raise ConfigError(f"robot '{self.name}': {key} holds {bad[0]}; every limit, rate and distance must be a "
                                  "finite number (write it out; .nan and .inf are not allowed)")


def robot_config_dir() -> Path:
    return CONFIG_DIR / "robots"


def available_robots() -> list[str]:
    return sorted(p.stem for p in robot_config_dir().glob("*.yaml"))


def load_robot_config(name_or_path: str) -> RobotConfig:
    """Load a robot by name (``configs/robots/<name>.yaml``) or by path to a YAML file."""
    path = Path(name_or_path)
    if path.suffix not in (".yaml", ".yml"):
        path = robot_config_dir() / f"{name_or_path}.yaml"
        if not path.is_file():
            raise ConfigError(f"unknown robot '{name_or_path}'; known robots: {', '.join(available_robots()) or '(none)'}")
    return load_dataclass(RobotConfig, path)
