"""Operator history at the model rate, resampled from whatever rate the source sends.

Raw keypoint frames arrive with a robot-clock capture time (from the link's clock offset).
``window()`` returns the last N frames on a grid spaced 1/rate back from the newest
frame, linearly interpolated between raw samples. A gap between raw samples longer than
``max_gap_s`` is not bridged: the window starts after it (and the gap is counted), so a
tracking dropout never turns into a fake straight-line motion.

Frames that do not extend the history:

- **From the future.** Given ``clock`` (the clock capture times are on, e.g.
  ``time.monotonic``), a frame captured later than ``clock() + max_future_s`` is refused
  (``future``): accepted, it would become the newest frame and every genuine frame after it
  would look out of order, freezing the history.
- **Late but useful.** A frame older than the newest that falls into a hole of the kept span
  (the neighbours are more than 1.5 typical spacings apart, a frame lost and then delivered
  late by the network) is slotted in (``late``).
- **Backwards.** Other older frames are refused (``out_of_order``). When ``restart_after``
  of them in a row lie more than ``max_gap_s`` behind the newest and follow each other as a
  stream does (increasing, no gap), the timeline itself moved back (a source clock reset, or
  a bad newest frame): the history restarts from them (``restarts``).
"""

from __future__ import annotations

import bisect
import math
import threading
from collections import deque
from itertools import islice
from typing import Callable

import numpy as np

from stlie.errors import PoseError


class HistoryBuffer:
    def __init__(self, rate_hz: float = 25.0, keep_s: float = 4.0, max_gap_s: float = 0.3,
                 clock: Callable[[], float] | None = None, max_future_s: float = 0.05, restart_after: int = 3):
        self.rate_hz = rate_hz
        self.max_gap_s = max_gap_s
        self.clock = clock
        self.max_future_s = max_future_s
        self.restart_after = restart_after
        self._t: deque[float] = deque()
        self._kp: deque[np.ndarray] = deque()
        self._back: list[tuple[float, np.ndarray]] = []  # consecutive frames far behind the newest
        self.keep_s = keep_s
        self.lock = threading.Lock()
        self.gaps = 0
        self.rejected = 0
        self.out_of_order = 0
        self.future = 0
        self.late = 0
        self.restarts = 0
        self._version = 0  #: bumped whenever the kept frames change
        self._window: tuple | None = None  #: (version, frames resampled, result) of the last window()
        self._widest = 0  #: the most frames any caller has asked for: each new window is resampled that long once

    def add(self, t_capture: float, keypoints: np.ndarray) -> bool:
        """Add a frame; True if it is now part of the history. Refusals are counted (see the module doc)."""
        kp = np.asarray(keypoints, dtype=float)
        if kp.shape != (6, 3) or not np.all(np.isfinite(kp)) or not math.isfinite(t_capture):
            self.rejected += 1
            return False
        with self.lock:
            if self.clock is not None and t_capture > self.clock() + self.max_future_s:
                self.future += 1
                return False
            if not self._t or t_capture > self._t[-1]:
                self._back.clear()
                self._append(t_capture, kp)
                self._version += 1
                return True
            if self._insert_late(t_capture, kp):
                self.late += 1
                self._version += 1
                return True
            self.out_of_order += 1
            moved = self._backwards(t_capture, kp)
            self._version += moved
            return moved

    def _append(self, t: float, kp: np.ndarray) -> None:
        if self._t and t - self._t[-1] > self.max_gap_s:
            self.gaps += 1
            self._t.clear()
            self._kp.clear()
        self._t.append(t)
        self._kp.append(kp)
        while self._t and self._t[0] < t - self.keep_s:
            self._t.popleft()
            self._kp.popleft()

    def _insert_late(self, t: float, kp: np.ndarray) -> bool:
        if len(self._t) < 3:
            return False
        i = bisect.bisect_left(self._t, t)
        if i == 0 or self._t[i] == t:
            return False  # before the kept span, or a duplicate
        spacing = float(np.median(np.diff(np.fromiter(self._t, float))))
        prev, nxt = self._t[i - 1], self._t[i]
        # only into a hole: a frame between two regular neighbours would zigzag the motion
        if nxt - prev <= 1.5 * spacing or min(t - prev, nxt - t) < 0.25 * spacing:
            return False
        self._t.insert(i, t)
        self._kp.insert(i, kp)
        return True

    def _backwards(self, t: float, kp: np.ndarray) -> bool:
        if t >= self._t[-1] - self.max_gap_s:
            self._back.clear()  # a straggler near the head, not a timeline that moved back
            return False
        if self._back and not (0 < t - self._back[-1][0] <= self.max_gap_s):
            self._back.clear()
        self._back.append((t, kp))
        if len(self._back) < self.restart_after:
            return False
        self._t = deque(tb for tb, _ in self._back)
        self._kp = deque(kb for _, kb in self._back)
        self._back.clear()
        self.restarts += 1
        return True

    @property
    def latest_time(self) -> float | None:
        with self.lock:
            return self._t[-1] if self._t else None

    def since(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The kept frames captured after ``t``: (times, (n, 6, 3) keypoints), for logs and viewers."""
        with self.lock:
            i = bisect.bisect_right(self._t, t)
            times = np.fromiter((self._t[k] for k in range(i, len(self._t))), float)
            kp = np.stack([self._kp[k] for k in range(i, len(self._kp))]) if len(times) else np.zeros((0, 6, 3))
        return times, kp

    def window(self, frames: int) -> tuple[float, np.ndarray]:
        """(time of the newest frame, (n, 6, 3) keypoints on the model-rate grid), n <= frames.

        The keypoints are read-only: until the next frame arrives every caller (one per method)
        gets the same array, resampled once, at the widest window any caller has asked for; a
        caller asking for fewer frames gets its tail (the grid runs back from the newest frame, so
        the tail of a longer window is the shorter one, value for value).
        """
        asked = frames
        with self.lock:
            if not self._t:
                raise PoseError("no operator frames received yet")
            memo = self._window
            # (one frame is the newest raw frame as it is; a longer grid interpolates onto it, an ulp apart)
            if memo is not None and memo[0] == self._version and (memo[1] == asked or memo[1] > asked > 1):
                return _tail(memo[2], asked)
            if asked > 1:
                self._widest = frames = max(asked, self._widest)
            version = self._version
            # only the frames the grid reaches back to, and one before it (the deque keeps seconds more)
            cutoff = self._t[-1] - (frames - 1) / self.rate_hz
            m = 0
            for t_k in reversed(self._t):
                m += 1
                if t_k <= cutoff:
                    break
            start = len(self._t) - m
            t = np.fromiter(islice(self._t, start, None), float, count=m)
            kp = np.concatenate(list(islice(self._kp, start, None))).reshape(m, 6, 3)  # a third of np.stack's cost
            oldest = self._t[0]
        span = int(np.floor((t[-1] - oldest) * self.rate_hz + 1e-9)) + 1
        n = min(frames, span)
        grid = t[-1] - np.arange(n - 1, -1, -1) / self.rate_hz
        flat = kp.reshape(len(t), -1)
        # linear interpolation of every coordinate at once (np.interp per column, vectorised)
        j = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, max(len(t) - 2, 0))
        if len(t) == 1:
            out = np.repeat(flat, n, axis=0)
        else:
            a = np.clip((grid - t[j]) / (t[j + 1] - t[j]), 0.0, 1.0)[:, None]
            out = flat[j] + a * (flat[j + 1] - flat[j])
        out = out.reshape(n, 6, 3)
        out.flags.writeable = False
        result = (float(t[-1]), out)
        with self.lock:
            self._window = (version, frames, result)
        return _tail(result, asked)


def _tail(window: tuple[float, np.ndarray], frames: int) -> tuple[float, np.ndarray]:
    """A resampled window cut to its newest ``frames`` (itself where it is no longer)."""
    t, kp = window
    return window if len(kp) <= frames else (t, kp[len(kp) - frames:])
