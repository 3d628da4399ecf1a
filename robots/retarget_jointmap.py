"""Joint-map retargeting: operator arm keypoints -> anatomical angles -> robot joints.

Keypoints are in the operator TORSO frame: origin at the shoulder midpoint, x
forward (out of the chest), y to the operator's left, z up, metres. A left arm
is mirrored (y -> -y) first, so both arms share one sign convention, stated for
the right arm:

- shoulder_flexion: upper arm swung forward from hanging down (0 down, pi/2
  forward horizontal, pi straight up); shoulder_abduction: swung outward (to
  the right for the right arm; pi/2 = sideways horizontal). The upper-arm
  direction is ``R_y(-flexion) R_x(-abduction) (0, 0, -1)``: with the arm
  forward, abduction is a horizontal sweep, like a robot's base pan. At
  abduction = +-pi/2 flexion is undefined (gimbal lock) and reads 0.
- shoulder_rotation: humeral rotation, the angle of the forearm around the
  upper arm from its reference direction (forward when hanging down);
  positive = internal (forearm swings toward the body). Undefined when the
  elbow is nearly straight (< STRAIGHT_ELBOW): then ``rotation_fallback`` is
  returned (JointMapRetargeter passes its last value, i.e. it holds).
- elbow_flexion: angle between upper arm and forearm (0 straight, pi/2 at 90 deg).
- wrist_flexion: hand relative to the forearm, in the arm plane, positive when
  it bends the same way as the elbow flexes; 0 without a hand keypoint.
"""

from __future__ import annotations

import math

from typing import Mapping

import numpy as np

from robots.config import RobotConfig
from stlie.errors import ConfigError, PoseError

ANGLE_NAMES = ("shoulder_flexion", "shoulder_abduction", "shoulder_rotation", "elbow_flexion", "wrist_flexion")
#: joint_map source that contributes no angle: the joint sits at its offset.
NO_SOURCE = "none"
#: The operator's grip of the driving hand, 0 open .. 1 closed (the frame's optional grip row; 1 when absent, as before).
GRIP_SOURCE = "gripper"
REQUIRED_KEYPOINTS = ("shoulder", "elbow", "wrist")
SIDES = ("left", "right")
#: Below this elbow flexion (rad) the forearm plane, hence humeral rotation, is undefined.
STRAIGHT_ELBOW = np.deg2rad(10.0)
_MIN_BONE = 1e-3  # m; shorter bones are tracking failures
_MIRROR = np.array([1.0, -1.0, 1.0])
_DOWN = np.array([0.0, 0.0, -1.0])


def validate_keypoints(keypoints: Mapping[str, object], side: str) -> dict[str, np.ndarray]:
    """Check the keypoint dict (shapes, finiteness, side) and return float arrays."""
    if side not in SIDES:
        raise PoseError(f"side must be 'left' or 'right', got {side!r}")
    if not isinstance(keypoints, Mapping):
        raise PoseError(f"keypoints must be a dict of name -> (3,) position, got {type(keypoints).__name__}")
    missing = [k for k in REQUIRED_KEYPOINTS if k not in keypoints]
    if missing:
        raise PoseError(f"keypoints lack {missing}; need {list(REQUIRED_KEYPOINTS)} (+ optional 'hand'), got {sorted(keypoints)}")
    out = {}
    for name in (*REQUIRED_KEYPOINTS, "hand"):
        if name not in keypoints or keypoints[name] is None:
            continue
        p = np.asarray(keypoints[name], dtype=float)
        if p.shape != (3,):
            raise PoseError(f"keypoint '{name}' must have shape (3,), got {p.shape}")
        if not math.isfinite(sum(p.tolist())) and not np.all(np.isfinite(p)):  # the sum: one cheap check in the usual case
            raise PoseError(f"keypoint '{name}' contains NaN or inf: {p}; drop the frame or fill the gap upstream")
        out[name] = p
    return out


def unit(v: np.ndarray, what: str) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if n < _MIN_BONE:
        raise PoseError(f"{what} is degenerate ({n * 1000:.2f} mm long); check the tracker")
    return v / n


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotate_about(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: rotate ``v`` about unit ``axis`` by ``angle``."""
    c, s = np.cos(angle), np.sin(angle)
    return v * c + np.cross(axis, v) * s + axis * float(axis @ v) * (1.0 - c)


def shoulder_frame(flexion: float, abduction: float) -> np.ndarray:
    """Rotation taking the hanging-arm reference frame to the upper arm's (see module docstring)."""
    return rot_y(-flexion) @ rot_x(-abduction)


def elbow_axis(u: np.ndarray, f: np.ndarray, frame: np.ndarray, rotation: float) -> np.ndarray:
    """Unit elbow flexion axis: u x f when the elbow is bent, else the reference axis turned by ``rotation``."""
    n = np.cross(u, f)
    if np.linalg.norm(n) > np.sin(STRAIGHT_ELBOW):
        return n / np.linalg.norm(n)
    return rotate_about(frame @ np.array([0.0, -1.0, 0.0]), -u, rotation)


def anatomical_angles(keypoints: Mapping[str, object], side: str, rotation_fallback: float = 0.0) -> dict[str, float]:
    """Named anatomical angles (rad) of one arm; see the module docstring for the conventions."""
    kp = validate_keypoints(keypoints, side)
    if side == "left":
        kp = {k: v * _MIRROR for k, v in kp.items()}
    u = unit(kp["elbow"] - kp["shoulder"], "upper arm (shoulder->elbow)")
    f = unit(kp["wrist"] - kp["elbow"], "forearm (elbow->wrist)")
    flexion = float(np.arctan2(u[0], -u[2]))
    abduction = float(np.arctan2(-u[1], np.hypot(u[0], u[2])))
    elbow = float(np.arccos(np.clip(u @ f, -1.0, 1.0)))
    frame = shoulder_frame(flexion, abduction)
    if elbow >= STRAIGHT_ELBOW:
        ref = frame @ np.array([1.0, 0.0, 0.0])  # forearm direction at zero rotation
        f_perp = f - (f @ u) * u
        rotation = float(np.arctan2(f_perp @ np.cross(ref, u), f_perp @ ref))
    else:
        rotation = float(rotation_fallback)
    wrist = 0.0
    if "hand" in kp and np.linalg.norm(kp["hand"] - kp["wrist"]) >= _MIN_BONE:
        h = unit(kp["hand"] - kp["wrist"], "hand (wrist->hand)")
        e = elbow_axis(u, f, frame, rotation)
        wrist = float(np.arctan2(h @ np.cross(e, f), h @ f))
    return {
        "shoulder_flexion": flexion,
        "shoulder_abduction": abduction,
        "shoulder_rotation": rotation,
        "elbow_flexion": elbow,
        "wrist_flexion": wrist,
    }


class JointMapRetargeter:
    """robot joint j = sign_j * scale_j * angle[source_j] + offset_j, clipped to the joint limits."""

    def __init__(self, config: RobotConfig) -> None:
        entries = config.retarget.joint_map
        n = len(config.joint_names)
        if len(entries) != n:
            raise ConfigError(
                f"robot '{config.name}': retarget.joint_map has {len(entries)} entries, need {n} "
                f"(one per joint: {config.joint_names})"
            )
        valid = (*ANGLE_NAMES, NO_SOURCE, GRIP_SOURCE)
        for joint, e in zip(config.joint_names, entries):
            if e.source not in valid:
                raise ConfigError(
                    f"robot '{config.name}': joint_map source '{e.source}' for joint '{joint}' is not one of {list(valid)}"
                )
        self.config = config
        self.side = config.retarget.arm
        self._sources = [e.source for e in entries]
        self._gain = np.array([e.sign * e.scale for e in entries], dtype=float)
        self._offset = np.array([e.offset for e in entries], dtype=float)
        self.lower = np.asarray(config.lower_limits, dtype=float)
        self.upper = np.asarray(config.upper_limits, dtype=float)
        self._rotation = 0.0  # last defined humeral rotation, held while the elbow is straight
        self.last_angles: dict[str, float] = {}

    def reset(self) -> None:
        self._rotation = 0.0

    def retarget(self, keypoints: Mapping[str, object], side: str | None = None) -> np.ndarray:
        """Joint targets (rad, config joint order) for one arm's keypoints."""
        angles = anatomical_angles(keypoints, side or self.side, rotation_fallback=self._rotation)
        self._rotation = angles["shoulder_rotation"]
        self.last_angles = angles
        grip = keypoints.get("grip") if hasattr(keypoints, "get") else None
        grip = 1.0 if grip is None or not np.isfinite(grip) else float(np.clip(grip, 0.0, 1.0))
        raw = np.array([0.0 if s == NO_SOURCE else grip if s == GRIP_SOURCE else angles[s] for s in self._sources])
        return np.clip(self._gain * raw + self._offset, self.lower, self.upper)
