"""The predictor thread: on each new operator frame, forecast far enough to cover the
measured latency plus the robot's actuation lead, and publish a Trajectory.

The control loop never waits for it: it reads ``latest`` (an atomic reference swap) and
samples whatever trajectory is newest. Until the history holds the model's window, and
for ``none``, the published trajectory is the last observed frame alone (zero velocity);
those fallbacks are counted.

``RemotePredictor`` runs the model in a worker process: Python threads share one GIL, and
a model forward pass holding it for milliseconds would delay the control loop's ticks.
The thread here then only ships the keypoint window over a pipe and waits (GIL released).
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


def forecast(predictor, kp: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray, bool, bool]:
    """Keypoint window (n, 6, 3) -> (trajectory frames (1 + H, 18), bone lengths (6,), fell back, failed).

    Frame 0 is the newest observation; the rest the forecast. Lengths are the window's
    median, robust to a tracker's frame-to-frame noise.
    """
    need = getattr(predictor, "min_window", 1)
    name = getattr(predictor, "name", "none")
    frames, lengths, _ = keypoints_to_arm_lie(kp[-max(need, 2) :] if name != "none" else kp[-1:])
    lengths = np.median(lengths, axis=0)
    if name == "none":
        return frames[-1:], lengths, False, False
    if len(frames) < need:
        return frames[-1:], lengths, True, False
    try:
        pred = predictor.predict(frames[-max(need, 2) :], horizon)
    except PoseError:
        return frames[-1:], lengths, False, True
    return np.concatenate([frames[-1:], pred], axis=0), lengths, False, False


def _worker(conn, method: str, fmt: str, checkpoint: str | None) -> None:
    from stlie.models.predictor import make_predictor

    torch.set_num_threads(1)
    try:
        p = make_predictor(method, fmt, checkpoint=checkpoint)
    except Exception as exc:  # report, do not die silently
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", p.name, getattr(p, "min_window", 1), getattr(p, "max_horizon", 10**6)))
    while True:
        msg = conn.recv()
        if msg is None:
            return
        kp, horizon = msg
        t0 = time.perf_counter()
        out = forecast(p, kp, horizon)
        conn.send((*out, time.perf_counter() - t0))


class RemotePredictor:
    """A predictor living in its own process; ``forecast`` has the same meaning as the function."""

    def __init__(self, method: str, fmt: str = "arm_lie", checkpoint: str | None = None, timeout_s: float = 60.0):
        import multiprocessing as mp

        ctx = mp.get_context("spawn")  # no fork: torch and threads do not survive it reliably
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_worker, args=(child, method, fmt, checkpoint), daemon=True, name=f"predictor-{method}")
        self._proc.start()
        if not self._conn.poll(timeout_s):
            self.close()
            raise RuntimeError(f"predictor process '{method}' did not start within {timeout_s:.0f} s")
        msg = self._conn.recv()
        if msg[0] == "error":
            self.close()
            from stlie.errors import CheckpointError

            raise CheckpointError(f"predictor '{method}' failed to load: {msg[1]}")
        _, self.name, self.min_window, self.max_horizon = msg
        self.worker_s = 0.0

    def forecast(self, kp: np.ndarray, horizon: int):
        self._conn.send((kp, horizon))
        *out, self.worker_s = self._conn.recv()
        return tuple(out)

    def close(self) -> None:
        try:
            self._conn.send(None)
        except (OSError, BrokenPipeError):
            pass
        self._proc.join(timeout=2.0)
        if self._proc.is_alive():
            self._proc.kill()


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
        horizon = self.horizon_frames(t_last, self.clock())
        t_start = time.perf_counter()
        if isinstance(self.predictor, RemotePredictor):
            traj_frames, lengths, fell_back, failed = self.predictor.forecast(kp, horizon)
        else:
            traj_frames, lengths, fell_back, failed = forecast(self.predictor, kp, horizon)
        self.fallbacks += fell_back
        self.errors += failed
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
        if isinstance(self.predictor, RemotePredictor):
            self.predictor.close()
