"""The predictor thread: on each new operator frame, forecast far enough to cover the
measured latency plus the robot's actuation lead, and publish a Trajectory.

The control loop never waits for it: it reads ``latest`` (an atomic reference swap) and
samples whatever trajectory is newest. Until the history holds the model's window, for
methods that hold (``none``), and whenever a forecast fails or is rejected (non-finite or
implausible values), the published trajectory is the last good observed frame alone: the
arm holds. Those fallbacks are counted.

``RemotePredictor`` runs the model in a worker process: Python threads share one GIL, and
a model forward pass holding it for milliseconds would delay the control loop's ticks.
The thread here then only ships the keypoint window over a pipe and waits (GIL released).
The worker is supervised: one that dies or stops answering is restarted (a bounded number
of times) while the arm holds; past the bound the runner reports itself failed and the
session stops the arm.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

import numpy as np
import torch

from stlie.errors import PoseError
from stlie.features import arm_lie_to_torso_keypoints, keypoints_to_arm_lie
from stlie.runtime.history import HistoryBuffer
from stlie.runtime.trajectory import Trajectory

#: A forecast bone vector longer than this (rad) is not a rotation any model should output.
MAX_ROTATION = 2 * math.pi


class PredictorDied(RuntimeError):
    """The worker process exited or stopped answering."""


def plausible_forecast(pred: np.ndarray, dim: int) -> bool:
    pred = np.asarray(pred)
    if pred.ndim != 2 or pred.shape[1] != dim or not np.all(np.isfinite(pred)):
        return False
    return bool(np.linalg.norm(pred.reshape(len(pred), -1, 3), axis=-1).max(initial=0.0) <= MAX_ROTATION)


def forecast(predictor, kp: np.ndarray, horizon: int, t_last: float | None = None) -> tuple[np.ndarray | None, np.ndarray | None, bool, bool]:
    """Keypoint window (n, 6, 3) -> (trajectory frames (1 + H, 18), bone lengths (6,), fell back, failed).

    Frame 0 is the newest observation; the rest the forecast. Lengths are the window's
    median, robust to a tracker's frame-to-frame noise. Never raises: a window that cannot
    be converted gives (None, None, False, True); a forecast that fails or is implausible
    gives the newest frame alone with failed=True.
    """
    need = predictor.min_window
    try:
        frames, lengths = _window_lie(kp, 1 if predictor.holds else max(need, 2))
    except PoseError:
        return None, None, False, True
    lengths = np.median(lengths, axis=0)
    if predictor.holds:
        return frames[-1:], lengths, False, False
    if len(frames) < getattr(predictor, "min_history", need):  # models trained on short histories pad them
        return frames[-1:], lengths, True, False
    try:
        if getattr(predictor, "needs_time", False):
            pred = predictor.predict_at(frames, horizon, t_last)
        else:
            pred = predictor.predict(frames[-max(need, 2) :], horizon)
    except PoseError:
        return frames[-1:], lengths, False, True
    if not plausible_forecast(pred, frames.shape[1]):
        return frames[-1:], lengths, False, True
    return np.concatenate([frames[-1:], pred], axis=0), lengths, False, False


_SHARED: tuple = (None, None, None)  #: (window, its so(3) frames, its bone lengths): the last read-only window converted


def _window_lie(kp: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """so(3) frames and bone lengths of the window's last ``n`` frames.

    A read-only window (``HistoryBuffer.window``: every method of a session gets the same one) is
    converted whole, once, and sliced for each method (the conversion is per frame, so a slice of
    it equals converting the slice); any other window, only its last ``n`` frames.
    """
    global _SHARED
    shared = _SHARED
    if shared[0] is kp:
        return shared[1][-n:], shared[2][-n:]
    if not kp.flags.writeable:
        try:
            frames, lengths, _ = keypoints_to_arm_lie(kp)
        except PoseError:
            pass  # a bad frame this method does not need must not cost it the forecast: convert only its frames
        else:
            _SHARED = (kp, frames, lengths)  # one tuple: a thread reading it sees the old or the new one
            return frames[-n:], lengths[-n:]
    frames, lengths, _ = keypoints_to_arm_lie(kp[-n:])
    return frames, lengths


class LocalForecaster:
    """A predictor called in this process (cheap methods, and the oracle, which knows the recording)."""

    def __init__(self, predictor):
        self.predictor = predictor
        self.name = predictor.name
        self.min_window = predictor.min_window
        self.max_horizon = getattr(predictor, "max_horizon", 10**6)
        self.worker_s = 0.0
        self.restarts = 0

    def forecast(self, kp: np.ndarray, horizon: int, t_last: float | None = None):
        return forecast(self.predictor, kp, horizon, t_last)

    def restart(self) -> None:  # nothing to restart in-process
        pass

    def close(self) -> None:
        pass


def _worker(conn, method: str, fmt: str, checkpoint: str | None) -> None:
    from stlie.models.registry import make_predictor

    torch.set_num_threads(1)
    try:
        p = make_predictor(method, fmt, checkpoint=checkpoint)
    except Exception as exc:  # report, do not die silently
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", p.name, p.min_window, getattr(p, "max_horizon", 10**6)))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        kp, horizon, t_last = msg
        t0 = time.perf_counter()
        try:
            out = forecast(p, kp, horizon, t_last)
        except Exception:  # a bug in a model must not kill the worker: the runner holds
            out = (None, None, False, True)
        conn.send((*out, time.perf_counter() - t0))


class RemotePredictor:
    """A predictor living in its own process; ``forecast`` has the same meaning as the function.

    Raises :class:`PredictorDied` when the worker is gone or does not answer within
    ``answer_timeout_s``; :meth:`restart` starts a fresh one.
    """

    def __init__(self, method: str, fmt: str = "arm_lie", checkpoint: str | None = None, timeout_s: float = 60.0,
                 answer_timeout_s: float = 5.0):
        self.method, self.fmt, self.checkpoint = method, fmt, checkpoint
        self.timeout_s, self.answer_timeout_s = timeout_s, answer_timeout_s
        self.restarts = 0
        self.worker_s = 0.0
        self._start()

    def _start(self) -> None:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")  # no fork: torch and threads do not survive it reliably
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_worker, args=(child, self.method, self.fmt, self.checkpoint), daemon=True, name=f"predictor-{self.method}")
        self._proc.start()
        child.close()
        if not self._conn.poll(self.timeout_s):
            self.close()
            raise RuntimeError(f"predictor process '{self.method}' did not start within {self.timeout_s:.0f} s")
        try:
            msg = self._conn.recv()
        except EOFError:
            self.close()
            raise RuntimeError(f"predictor process '{self.method}' exited while starting (exit code {self._proc.exitcode})") from None
        if msg[0] == "error":
            self.close()
            from stlie.errors import CheckpointError

            raise CheckpointError(f"predictor '{self.method}' failed to load: {msg[1]}")
        _, self.name, self.min_window, self.max_horizon = msg

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    def forecast(self, kp: np.ndarray, horizon: int, t_last: float | None = None):
        try:
            self._conn.send((kp, horizon, t_last))
            if not self._conn.poll(self.answer_timeout_s):
                raise PredictorDied(f"predictor process '{self.method}' did not answer within {self.answer_timeout_s:.1f} s")
            *out, self.worker_s = self._conn.recv()
        except (EOFError, OSError, BrokenPipeError) as exc:
            raise PredictorDied(f"predictor process '{self.method}' is gone (exit code {self._proc.exitcode}): {exc}") from exc
        return tuple(out)

    def restart(self) -> None:
        self.close()
        self.restarts += 1
        self._start()

    def close(self) -> None:
        try:
            self._conn.send(None)
        except (OSError, BrokenPipeError):
            pass
        self._proc.join(timeout=2.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(timeout=1.0)
        self._conn.close()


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
        max_restarts: int = 3,
    ):
        self.forecaster = predictor if hasattr(predictor, "forecast") else LocalForecaster(predictor)
        self.history = history
        self.lead_s = lead_s
        self.latency_s = latency_s
        self.clock = clock
        self.margin_s = margin_s
        self.max_window = max(max_window, self.forecaster.min_window)
        self.max_restarts = max_restarts
        self.rate = history.rate_hz
        self.latest: Trajectory | None = None
        self.predict_s: list[float] = []  #: recent prediction times (bounded)
        self.horizons: list[int] = []
        self.predictions = 0
        self.fallbacks = 0
        self.errors = 0
        self.clipped = 0
        self.restarts = 0
        self.failed: str | None = None  #: set when the predictor cannot be brought back; the session stops the arm
        self._event = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def method(self) -> str:
        return self.forecaster.name

    @property
    def predictor(self):
        return getattr(self.forecaster, "predictor", self.forecaster)

    def horizon_frames(self, t_last: float, now: float) -> int:
        """Frames from the newest observed frame to now + lead (+ margin for the next update)."""
        need = (now - t_last) + self.lead_s + self.margin_s
        h = max(1, math.ceil(need * self.rate))
        cap = self.forecaster.max_horizon
        if h > cap:
            self.clipped += 1
        return min(h, cap)

    def _hold(self, t_last: float) -> Trajectory | None:
        """The last good observed frame alone (the arm holds), or nothing when there is none yet."""
        prev = self.latest
        if prev is None:
            return None
        return Trajectory(prev.t0, self.rate, prev.frames[:1], prev.lengths, self.method, created=self.clock(), held=True,
                          keypoints=None if prev.keypoints is None else prev.keypoints[:1])

    def step(self) -> Trajectory | None:
        """Build one prediction from the current history (also usable without the thread)."""
        if self.failed:
            return self.latest
        try:
            t_last, kp = self.history.window(self.max_window)
        except PoseError:
            return None
        horizon = self.horizon_frames(t_last, self.clock())
        t_start = time.perf_counter()
        try:
            traj_frames, lengths, fell_back, failed = self.forecaster.forecast(kp, horizon, t_last)
        except PredictorDied as exc:
            self.errors += 1
            self.latest = self._hold(t_last)
            self._restart(str(exc))
            return self.latest
        self.fallbacks += fell_back
        self.errors += failed
        self.predictions += 1
        self._record(time.perf_counter() - t_start, 0 if traj_frames is None else len(traj_frames) - 1)
        if traj_frames is None:  # the window itself could not be read: hold the last good frame
            self.latest = self._hold(t_last)
            return self.latest
        # Positions of every frame in one vectorised pass, here in the predictor thread, not per tick in the control loop
        # (a caching forecaster converts each stored forecast once).
        to_keypoints = getattr(self.forecaster, "keypoints", arm_lie_to_torso_keypoints)
        kp = to_keypoints(traj_frames, lengths)
        traj = Trajectory(t_last, self.rate, traj_frames, lengths, self.method, created=self.clock(), held=failed, keypoints=kp)
        self.latest = traj
        return traj

    def _record(self, seconds: float, horizon: int, keep: int = 20_000) -> None:
        self.predict_s.append(seconds)
        self.horizons.append(horizon)
        if len(self.predict_s) > 2 * keep:  # bounded memory on long runs: keep the newest
            del self.predict_s[:keep]
            del self.horizons[:keep]

    def _restart(self, why: str) -> None:
        if self.restarts >= self.max_restarts:
            self.failed = f"{why}; gave up after {self.restarts} restarts"
            return
        self.restarts += 1
        try:
            self.forecaster.restart()
        except Exception as exc:  # noqa: BLE001 - any start failure ends the predictor
            self.failed = f"{why}; restart failed: {exc}"

    def notify(self) -> None:
        self._event.set()

    def _run(self) -> None:
        torch.set_num_threads(1)  # one core for the model; the control loop keeps the other
        while not self._stop.is_set():
            if not self._event.wait(timeout=0.1):
                continue
            self._event.clear()
            try:
                self.step()
            except Exception as exc:  # noqa: BLE001 - never let the thread die silently: hold and report
                self.errors += 1
                self.latest = self._hold(0.0)
                self.failed = f"predictor thread error: {type(exc).__name__}: {exc}"

    def start(self) -> "PredictorRunner":
        self._thread = threading.Thread(target=self._run, name=f"predictor-{self.method}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._event.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.forecaster.close()
