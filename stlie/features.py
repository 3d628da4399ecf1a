"""Motion formats the predictors work on, and the conversion of arm keypoints into them.

* ``arm_lie``: the paper's bone-to-bone so(3) vectors of the ARM skeleton (torso chain of
  two clavicles, then upper arm and forearm per side): 6 bones, 18 numbers per frame.
  Computed from 3D arm keypoints, so any tracker that gives shoulders, elbows and wrists
  (and the assembly recordings, and mocap after forward kinematics) feeds the same model.
* ``h36m_expmap``: Human3.6M's 99 joint-local expmap numbers (the paper's benchmark).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stlie.errors import PoseError
from stlie.representation import TorsoFrame, lie_to_positions, positions_to_lie
from stlie.skeleton import ARM, H36M, Skeleton, arm_keypoints_with_root, to_z_up


@dataclass(frozen=True)
class MotionFormat:
    name: str
    skeleton: Skeleton
    dim: int  #: numbers per frame
    rot_start: int  #: dims from here on are so(3) triplets; the ones before are positions

    def describe(self) -> dict:
        return {"format": self.name, "skeleton": self.skeleton.name, "dim": self.dim, "bones": list(self.skeleton.bone_joints)}


ARM_LIE = MotionFormat("arm_lie", ARM, 3 * len(ARM.bone_joints), 0)
H36M_EXPMAP = MotionFormat("h36m_expmap", H36M, 99, 3)
FORMATS = {f.name: f for f in (ARM_LIE, H36M_EXPMAP)}


def get_format(name: str) -> MotionFormat:
    try:
        return FORMATS[name]
    except KeyError:
        raise PoseError(f"unknown motion format '{name}'; known: {', '.join(FORMATS)}") from None


def keypoints_to_arm_lie(keypoints: np.ndarray, up: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray, TorsoFrame]:
    """Tracker keypoints (..., 6, 3) in any frame with the given up axis -> (frames (..., 18), bone lengths (..., 6), torso frame).

    The torso frame is returned in the z-up frame the keypoints are rotated into.
    """
    kp = np.asarray(keypoints, dtype=float)
    if not np.all(np.isfinite(kp)):
        raise PoseError("arm keypoints contain NaN or infinite values; interpolate or drop those frames first")
    if tuple(up) != (0.0, 0.0, 1.0):
        kp = to_z_up(kp, up)
    w, lengths, frame = positions_to_lie(ARM, arm_keypoints_with_root(kp))
    return w.reshape(w.shape[:-2] + (-1,)), lengths, frame


def arm_lie_to_torso_keypoints(frames: np.ndarray, lengths: np.ndarray | None = None) -> np.ndarray:
    """(..., 18) -> arm keypoints (..., 6, 3) in the torso frame (x forward, y left, z up, origin at the shoulder midpoint)."""
    frames = np.asarray(frames, dtype=float)
    pos = lie_to_positions(ARM, frames.reshape(frames.shape[:-1] + (-1, 3)), lengths)
    return pos[..., 1:7, :]
