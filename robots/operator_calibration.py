"""Operator calibration: this operator's neutral pose and arm length, mapped onto the robot's workspace.

The IK retargeting puts the robot's hand at ``workspace_center + workspace_scale * (wrist -
shoulder - neutral_offset)`` (torso frame). Defaults assume an average adult holding the
elbow at 90 degrees, forearm forward. :func:`calibrate` measures instead, from a few seconds
of the operator standing still in that pose: ``neutral_offset`` is their own wrist - shoulder,
and ``workspace_scale`` grows for a shorter arm (and shrinks for a longer one) so every
operator reaches the same robot workspace. Saved as YAML; ``teleop run --operator FILE``
applies it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from stlie.errors import ConfigError, PoseError

#: Upper arm + forearm (m) the default robot workspaces were laid out for (stlie.skeleton's rest lengths).
NOMINAL_ARM_M = 0.29 + 0.26
#: A neutral pose held this still (m, RMS of the wrist about its median) is accepted.
MAX_WRIST_MOTION_M = 0.03


@dataclass
class OperatorCalibration:
    side: str = "right"  #: the arm that drives the robot
    neutral_offset: list[float] = field(default_factory=lambda: [0.25, 0.0, -0.3])  #: m, wrist - shoulder (torso frame, right-arm convention)
    workspace_scale: float = 1.0  #: robot metres per operator metre of hand motion
    arm_length_m: float = NOMINAL_ARM_M  #: measured upper arm + forearm
    frames: int = 0  #: frames the calibration used
    source: str = ""  #: where they came from

    def __post_init__(self) -> None:
        if self.side not in ("left", "right"):
            raise ConfigError(f"operator calibration: side must be 'left' or 'right', got {self.side!r}")
        if len(self.neutral_offset) != 3 or not np.all(np.isfinite(self.neutral_offset)):
            raise ConfigError("operator calibration: neutral_offset needs 3 finite numbers (m)")
        if not 0.2 <= self.workspace_scale <= 5.0:
            raise ConfigError(f"operator calibration: workspace_scale {self.workspace_scale} is outside 0.2..5; record the neutral pose again")

    def apply(self, config) -> None:
        """Set ``config.retarget``'s neutral offset, scale and arm from this calibration (IK robots)."""
        r = config.retarget
        if r.mode != "ik":
            raise ConfigError(f"robot '{config.name}' retargets by joint map (angles, not hand positions): an operator calibration does not apply")
        r.neutral_offset = [float(v) for v in self.neutral_offset]
        r.workspace_scale = float(self.workspace_scale)
        r.arm = self.side


def calibrate(torso_keypoints: np.ndarray, side: str = "right", source: str = "") -> OperatorCalibration:
    """(N, 6, 3) torso-frame arm keypoints of a still neutral pose -> the calibration.

    Raises PoseError naming the problem when the operator moved or the arm is implausible.
    """
    kp = np.asarray(torso_keypoints, dtype=float)
    if kp.ndim != 3 or kp.shape[1:] != (6, 3) or len(kp) < 10:
        raise PoseError(f"operator calibration needs at least 10 frames of six keypoints, got {kp.shape}")
    s, e, w = (0, 1, 2) if side == "left" else (3, 4, 5)
    offset = kp[:, w] - kp[:, s]
    if side == "left":
        offset = offset * np.array([1.0, -1.0, 1.0])  # stored in the right-arm convention, as the retargeter mirrors it
    median = np.median(offset, axis=0)
    motion = float(np.sqrt(np.mean(np.sum((offset - median) ** 2, axis=1))))
    if motion > MAX_WRIST_MOTION_M:
        raise PoseError(f"the {side} wrist moved {motion * 100:.1f} cm RMS during the calibration (at most {MAX_WRIST_MOTION_M * 100:.0f} cm): "
                        "hold the neutral pose still (elbow at 90 degrees, forearm forward) and record again")
    length = float(np.median(np.linalg.norm(kp[:, e] - kp[:, s], axis=1) + np.linalg.norm(kp[:, w] - kp[:, e], axis=1)))
    if not 0.25 <= length <= 1.0:
        raise PoseError(f"measured arm length {length:.2f} m (upper arm + forearm) is implausible; check the tracker's units (--scale) and keypoint order")
    return OperatorCalibration(side, [round(float(v), 4) for v in median], round(NOMINAL_ARM_M / length, 4), round(length, 4), len(kp), source)


def to_yaml(cal: OperatorCalibration) -> str:
    import yaml

    head = ("# Operator calibration (teleop calibrate-operator): apply with teleop run --operator THIS_FILE.\n"
            "# neutral_offset: wrist - shoulder in the neutral pose (m, torso frame: x forward, y left, z up; right-arm convention).\n")
    return head + yaml.safe_dump(asdict(cal), sort_keys=False)
