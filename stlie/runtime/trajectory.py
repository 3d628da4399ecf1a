"""A predicted operator trajectory and its sampling on the rotation group.

The predictor thread publishes one of these per new operator frame; the control loop
samples it at (now + actuation lead) without ever waiting: ``bracket`` finds the two frames
around that instant (``stlie.runtime.pipeline`` retargets them and interpolates joints).
``sample_frame`` interpolates each bone rotation geodesically instead:
R(a) = R_k exp(a log(R_k^T R_{k+1})).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stlie import lie
from stlie.features import arm_lie_to_torso_keypoints

SIDES = {"left": (0, 1, 2), "right": (3, 4, 5)}


def geodesic_blend(f0: np.ndarray, f1: np.ndarray, a: float) -> np.ndarray:
    """Per-bone point a of the way from frame f0 to f1 on SO(3) (frames are (..., 18) arm_lie)."""
    if a <= 0.0:
        return f0
    if a >= 1.0:
        return f1
    return lie.geodesic_blend(f0.reshape(-1, 3), f1.reshape(-1, 3), a).reshape(f0.shape)


@dataclass(frozen=True)
class Trajectory:
    t0: float  #: robot-clock capture time of frame 0 (the latest observed frame)
    rate_hz: float
    frames: np.ndarray  #: (H+1, 18) arm_lie frames; frame 0 observed, 1..H predicted
    lengths: np.ndarray  #: (6,) operator bone lengths used to rebuild positions (m)
    method: str = "none"
    created: float = 0.0  #: robot time the prediction was published
    held: bool = False  #: a fallback: the forecast failed or was rejected, so the last good frame is held
    keypoints: np.ndarray | None = None  #: (H+1, 6, 3) torso-frame keypoints per frame, where known exactly (a recording)

    @property
    def t_end(self) -> float:
        return self.t0 + (len(self.frames) - 1) / self.rate_hz

    def bracket(self, t: float) -> tuple[int, float, bool]:
        """(k, a, beyond): robot time t lies a (0..1) of the way from frame k to k + 1, clamped to the
        frames; beyond says t lay past the last one (then the last is held)."""
        x = (t - self.t0) * self.rate_hz
        last = len(self.frames) - 1
        beyond = last > 0 and x > last + 1e-9
        x = min(max(x, 0.0), float(last))
        k = min(math.floor(x), max(last - 1, 0))
        return k, (x - k if last > 0 else 0.0), beyond

    def sample_frame(self, t: float) -> tuple[np.ndarray, bool]:
        """arm_lie frame at robot time t (geodesic between frames), and whether t lay beyond the predicted span."""
        k, a, beyond = self.bracket(t)
        if a <= 0.0:
            return self.frames[k], beyond
        return geodesic_blend(self.frames[k], self.frames[k + 1], a), beyond

    def sample_keypoints(self, t: float) -> tuple[np.ndarray, bool]:
        """(6, 3) torso-frame arm keypoints at robot time t."""
        frame, beyond = self.sample_frame(t)
        return arm_lie_to_torso_keypoints(frame, self.lengths), beyond


def side_keypoints(keypoints: np.ndarray, side: str) -> dict[str, np.ndarray]:
    """(6, 3) ARM_KEYPOINTS -> the retargeters' dict for one arm."""
    s, e, w = SIDES[side]
    return {"shoulder": keypoints[s], "elbow": keypoints[e], "wrist": keypoints[w]}
