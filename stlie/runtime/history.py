"""Operator history at the model rate, resampled from whatever rate the source sends.

Raw keypoint frames arrive with a robot-clock capture time (from the link's clock offset).
``window()`` returns the last N frames on a grid spaced 1/rate back from the newest
frame, linearly interpolated between raw samples. A gap between raw samples longer than
``max_gap_s`` is not bridged: the window starts after it (and the gap is counted), so a
tracking dropout never turns into a fake straight-line motion.
"""

from __future__ import annotations

import threading
from collections import deque

import numpy as np

from stlie.errors import PoseError


class HistoryBuffer:
    def __init__(self, rate_hz: float = 25.0, keep_s: float = 4.0, max_gap_s: float = 0.3):
        self.rate_hz = rate_hz
        self.max_gap_s = max_gap_s
        self._t: deque[float] = deque()
        self._kp: deque[np.ndarray] = deque()
        self.keep_s = keep_s
        self.lock = threading.Lock()
        self.gaps = 0
        self.rejected = 0
        self.out_of_order = 0

    def add(self, t_capture: float, keypoints: np.ndarray) -> bool:
        """Append a frame; NaN frames and frames older than the newest are rejected (counted)."""
        kp = np.asarray(keypoints, dtype=float)
        if kp.shape != (6, 3) or not np.all(np.isfinite(kp)):
            self.rejected += 1
            return False
        with self.lock:
            if self._t and t_capture <= self._t[-1]:
                self.out_of_order += 1
                return False
            if self._t and t_capture - self._t[-1] > self.max_gap_s:
                self.gaps += 1
                self._t.clear()
                self._kp.clear()
            self._t.append(t_capture)
            self._kp.append(kp)
            while self._t and self._t[0] < t_capture - self.keep_s:
                self._t.popleft()
                self._kp.popleft()
        return True

    @property
    def latest_time(self) -> float | None:
        with self.lock:
            return self._t[-1] if self._t else None

    def window(self, frames: int) -> tuple[float, np.ndarray]:
        """(time of the newest frame, (n, 6, 3) keypoints on the model-rate grid), n <= frames."""
        with self.lock:
            if not self._t:
                raise PoseError("no operator frames received yet")
            t = np.fromiter(self._t, float)
            kp = np.stack(self._kp)
        span = int(np.floor((t[-1] - t[0]) * self.rate_hz + 1e-9)) + 1
        n = min(frames, span)
        grid = t[-1] - np.arange(n - 1, -1, -1) / self.rate_hz
        flat = kp.reshape(len(t), -1)
        out = np.empty((n, flat.shape[1]))
        for k in range(flat.shape[1]):
            out[:, k] = np.interp(grid, t, flat[:, k])
        return float(t[-1]), out.reshape(n, 6, 3)
