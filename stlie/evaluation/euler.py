"""Rotation matrix -> Euler angles exactly as the Martinez et al. evaluation does it.

The Human3.6M angle error compares Euler-angle vectors (radians) of every joint, so this
conversion is part of the metric: same axis order, same gimbal branch.
"""

from __future__ import annotations

import numpy as np

from stlie import lie


def rotmat_to_euler(r: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 3), Martinez's ``rotmat2euler`` (gimbal branch at R[0,2] = +-1), batched."""
    r = np.asarray(r, dtype=float)
    r02 = r[..., 0, 2]
    gimbal = np.abs(r02) >= 1.0
    e2 = -np.arcsin(np.clip(r02, -1.0, 1.0))
    c = np.cos(e2)
    c = np.where(gimbal, 1.0, c)
    e1 = np.arctan2(r[..., 1, 2] / c, r[..., 2, 2] / c)
    e3 = np.arctan2(r[..., 0, 1] / c, r[..., 0, 0] / c)
    dlta = np.arctan2(r[..., 0, 1], r[..., 0, 2])
    e1 = np.where(gimbal, np.where(r02 <= -1.0, dlta, dlta), e1)
    e2 = np.where(gimbal, np.where(r02 <= -1.0, np.pi / 2, -np.pi / 2), e2)
    e3 = np.where(gimbal, 0.0, e3)
    return np.stack([e1, e2, e3], axis=-1)


def expmap_frames_to_euler(frames: np.ndarray) -> np.ndarray:
    """(..., 3 + 3J) expmap frames -> same shape with every joint triplet as Euler angles.

    Columns 0-5 (root position and root rotation) are zeroed, as the protocol excludes them.
    """
    frames = np.asarray(frames, dtype=float)
    out = frames.copy()
    trip = frames[..., 3:].reshape(frames.shape[:-1] + (-1, 3))
    out[..., 3:] = rotmat_to_euler(lie.exp(trip)).reshape(frames.shape[:-1] + (-1,))
    out[..., :6] = 0.0
    return out
