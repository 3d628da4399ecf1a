"""The predictor thread: on each new operator frame, forecast far enough to cover the
measured latency plus the robot's actuation lead, and publish a Trajectory.

The control loop never waits for it: it reads ``latest`` (an atomic reference swap) and
samples whatever trajectory is newest. Until the history holds the model's window, and
for ``none``, the published trajectory is the last observed frame alone (zero velocity);
those fallbacks are counted.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

import numpy as np
import torch

from stlie.errors import PoseError
from stlie.features import keypoints_to_arm_lie
from stlie.runtime.history import HistoryBuffer
from stlie.runtime.trajectory import Trajectory


class PredictorRunner:
    def __init__(
        self,
        predictor,
        history: HistoryBuffer,
        lead_s: float,
        latency_s: Callable[[], float],
        clock: Callable[[], float] = time.monotonic,
        margin_s: float = 0.08,
        max_window: int = 50,
    ):
        self.predictor = predictor
        self.history = history
        self.lead_s = lead_s
        self.latency_s = latency_s
        self.clock = clock
        self.margin_s = margin_s
        self.max_window = max(max_window, getattr(predictor, "min_window", 2))
        self.rate = history.rate_hz
        self.latest: Trajectory | None = None
        self.predict_s: list[float] = []
        self.horizons: list[int] = []
        self.fallbacks = 0
        self.errors = 0
        self.clipped = 0
        self._event = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def method(self) -> str:
        return getattr(self.predictor, "name", "none")

    def horizon_frames(self, t_last: float, now: float) -> int:
        """Frames from the newest observed frame to now + lead (+ margin for the next update)."""
        need = (now - t_last) + self.lead_s + self.margin_s
        h = max(1, math.ceil(need * self.rate))
        cap = getattr(self.predictor, "max_horizon", 10**6)
        if h > cap:
            self.clipped += 1
        return min(h, cap)

    def step(self) -> Trajectory | None:
        """Build one prediction from the current history (also usable without the thread)."""
        try:
            t_last, kp = self.history.window(self.max_window)
        except PoseError:
            return None
        frames, lengths, _ = keypoints_to_arm_lie(kp)
        lengths = np.median(lengths, axis=0)
        now = self.clock()
        horizon = self.horizon_frames(t_last, now)
        need = getattr(self.predictor, "min_window", 1)
        t_start = time.perf_counter()
        if self.method == "none" or len(frames) < need:
            if self.method != "none":
                self.fallbacks += 1
            traj_frames = frames[-1:]
        else:
            try:
                pred = self.predictor.predict(frames[-max(need, 2) :] if need > 1 else frames, horizon)
                traj_frames = np.concatenate([frames[-1:], pred], axis=0)
            except PoseError:
                self.errors += 1
                traj_frames = frames[-1:]
        self.predict_s.append(time.perf_counter() - t_start)
        self.horizons.append(len(traj_frames) - 1)
        traj = Trajectory(t_last, self.rate, traj_frames, lengths, self.method, created=self.clock())
        self.latest = traj
        return traj

    def notify(self) -> None:
        self._event.set()

    def _run(self) -> None:
        torch.set_num_threads(1)  # one core for the model; the control loop keeps the other
        while not self._stop.is_set():
            if not self._event.wait(timeout=0.1):
                continue
            self._event.clear()
            self.step()

    def start(self) -> "PredictorRunner":
        self._thread = threading.Thread(target=self._run, name=f"predictor-{self.method}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._event.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
