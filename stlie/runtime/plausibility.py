"""Is an arm keypoint frame a plausible human pose? Pure checks shared by the link and the runtime.

Frames are (6, 3) keypoints in metres in ``ARM_KEYPOINTS`` order (left shoulder, elbow, wrist,
right shoulder, elbow, wrist), (7, 3) with a grip row ``[left, right, 0]`` (0 open .. 1 closed),
or (8, 3) with a hand keypoint per arm. A frame is refused, with the first matching reason of
:data:`REASONS`, when it

- ``shape``: is not (6, 3), (7, 3) or (8, 3);
- ``grip``: has a grip value outside 0..1;
- ``non_finite``: holds NaN or inf;
- ``zero``: is all zeros (what trackers send when they lost the person);
- ``out_of_box``: has a coordinate beyond ``max_abs_m`` (5 m) from the origin, or a bone
  longer than ``max_bone_m`` (1 m): not a human in the tracker's working volume, e.g. a
  unit error (mm sent as m) or a corrupted value;
- ``bone_length``: has a bone more than ``ratio`` (2) times longer or shorter than the
  running median of that bone over the operator's recent frames. Bones are rigid, so this
  catches swapped or jumping keypoints that stay inside the box.

:func:`check_arm_pose` is the stateless test; :class:`ArmPlausibility` keeps the median
(over the last ``window`` frames that passed the absolute tests, refused ones included, so a
new operator with other proportions is learnt within about ``window / 2`` frames) and counts
refusals. Neither raises on bad data: they return the reason.
"""

from __future__ import annotations

from collections import deque

import numpy as np

REASONS = ("shape", "grip", "non_finite", "zero", "out_of_box", "bone_length")
GRIP_ROWS = 7  #: six keypoints and the grip row

#: (from, to) keypoint indices of the rigid segments: shoulder span, left upper arm and forearm,
#: right upper arm and forearm; with hands, the two hand segments.
ARM_BONES = ((0, 3), (0, 1), (1, 2), (3, 4), (4, 5))
HAND_BONES = ((2, 6), (5, 7))


def _bones(rows: int) -> tuple[tuple[int, int], ...]:
    return ARM_BONES + (HAND_BONES if rows == 8 else ())


def arm_bone_lengths(kp: np.ndarray) -> np.ndarray:
    """Lengths (m) of :data:`ARM_BONES` (plus :data:`HAND_BONES` for 8 rows) of one frame."""
    kp = np.asarray(kp, dtype=float)
    idx = np.array(_bones(len(kp)))
    return np.linalg.norm(kp[idx[:, 1]] - kp[idx[:, 0]], axis=-1)


def check_arm_pose(kp, median_bones: np.ndarray | None = None, *, max_abs_m: float = 5.0,
                   max_bone_m: float = 1.0, ratio: float = 2.0) -> str | None:
    """The reason (one of :data:`REASONS`) an arm keypoint frame is implausible, or None if it is fine.

    ``median_bones``: typical bone lengths of this operator (as :func:`arm_bone_lengths`); the
    ratio test is skipped without it.
    """
    try:
        a = np.asarray(kp, dtype=float)
    except (TypeError, ValueError):
        return "shape"
    if a.shape not in ((6, 3), (GRIP_ROWS, 3), (8, 3)):
        return "shape"
    if len(a) == GRIP_ROWS:
        g = a[6, :2]
        if not (np.all(np.isfinite(g)) and np.all(g >= -1e-6) and np.all(g <= 1 + 1e-6)):
            return "grip"
        a = a[:6]
    if not np.all(np.isfinite(a)):
        return "non_finite"
    if not np.any(a):
        return "zero"
    if np.max(np.abs(a)) > max_abs_m:
        return "out_of_box"
    bones = arm_bone_lengths(a)
    if np.max(bones) > max_bone_m:
        return "out_of_box"
    if median_bones is not None and len(median_bones) == len(bones):
        if np.any(bones > ratio * median_bones) or np.any(bones * ratio < median_bones):
            return "bone_length"
    return None


class ArmPlausibility:
    """:func:`check_arm_pose` against the running median of the operator's bone lengths, with counts.

    ``check(kp)`` returns the refusal reason or None and never raises. The ratio test starts
    once ``min_samples`` frames are in the window. ``counts`` maps each reason to its refusals.
    Not thread-safe.
    """

    def __init__(self, *, max_abs_m: float = 5.0, max_bone_m: float = 1.0, ratio: float = 2.0,
                 window: int = 64, min_samples: int = 5) -> None:
        if not (max_abs_m > 0 and max_bone_m > 0 and ratio > 1 and window >= 1 and 1 <= min_samples <= window):
            raise ValueError("ArmPlausibility needs max_abs_m, max_bone_m > 0, ratio > 1 and 1 <= min_samples <= window")
        self.max_abs_m, self.max_bone_m, self.ratio, self.min_samples = max_abs_m, max_bone_m, ratio, min_samples
        self.counts: dict[str, int] = dict.fromkeys(REASONS, 0)
        self._lengths: deque[np.ndarray] = deque(maxlen=window)

    def reset(self) -> None:
        """Forget the operator's bone lengths (a new operator session)."""
        self._lengths.clear()

    def median_bones(self) -> np.ndarray | None:
        """Median bone lengths of the recent frames, or None while fewer than ``min_samples``."""
        if len(self._lengths) < self.min_samples:
            return None
        return np.median(np.stack(self._lengths), axis=0)

    def check(self, kp) -> str | None:
        try:
            median = self.median_bones()
            shape = np.shape(kp)
            rows = 6 if len(shape) == 2 and shape[0] == GRIP_ROWS else (shape[0] if len(shape) == 2 else 0)
            if median is not None and len(shape) == 2 and len(median) != len(_bones(rows)):
                median = None  # rows changed (hands added/dropped): only the absolute tests apply
                self._lengths.clear()
            why = check_arm_pose(kp, median, max_abs_m=self.max_abs_m, max_bone_m=self.max_bone_m, ratio=self.ratio)
            if why in (None, "bone_length"):
                self._lengths.append(arm_bone_lengths(np.asarray(kp)[:6] if len(kp) == GRIP_ROWS else kp))
        except Exception:  # never let a pose check take the receiver down
            why = "shape"
        if why is not None:
            self.counts[why] += 1
        return why
