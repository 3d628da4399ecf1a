"""One robot driven by one forecast: sample -> retarget -> safety -> command, on any clock.

The live loop (``stlie.runtime.session``) and the simulated-clock runs behind ``teleop sweep``
(``stlie.runtime.simulated``) both drive their pipelines through ``Session._tick``: every
pipeline's target, one safety step for all their arms, every robot's command; neither has a
stage of its own.

Retargeting runs on the forecast's frames, not on every control tick: the frames around the
sampled instant are retargeted once per forecast (lazily, in time order, so the IK stays
warm-started along the path) and the tick interpolates their joint angles. At 500 Hz on a UR
that is ~60 IK solves a second instead of 500 (measured 1.3 ms each on the build machine),
and between two frames 40 ms apart joint-space and bone-space interpolation differ by well
under a millimetre at the hand.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from stlie.features import arm_lie_to_torso_keypoints
from stlie.representation import torso_frame
from stlie.runtime.trajectory import Trajectory, side_keypoints
from stlie.skeleton import ARM, arm_keypoints_with_root


def torso_keypoints(world_kp: np.ndarray) -> np.ndarray:
    """(6, 3) z-up world keypoints -> the same in the operator's torso frame."""
    pts = arm_keypoints_with_root(world_kp)
    return torso_frame(ARM, pts).to_local(pts)[1:]


class FixedRunner:
    """A runner whose forecast is one fixed trajectory: the recording itself (the zero-latency floor arm)."""

    def __init__(self, traj: Trajectory):
        self.latest = traj
        self.method = traj.method
        self.failed = None
        self.predict_s: list[float] = []
        self.horizons: list[int] = []
        self.predictions = self.fallbacks = self.errors = self.restarts = 0
        self.clock = None

    def step(self):
        return self.latest

    def notify(self) -> None:
        pass

    def start(self) -> "FixedRunner":
        return self

    def stop(self) -> None:
        pass


@dataclass
class Pipeline:
    """One robot driven by one predictor runner."""

    name: str
    runner: object  #: PredictorRunner (or FixedRunner): ``latest`` is the newest Trajectory
    robot: object
    retargeter: object
    safety: object  #: this arm's view of the session's shared SafetyLayer (state, counters, events); set by Session.setup
    side: str
    lead_s: float
    ee: object = None  #: q -> end-effector position, for scoring
    #: time constant with which the step between consecutive forecasts fades out, s (0: switch at once;
    #: any fade delays the newest observation too: 10 ms cost 4-5% of end-effector error, simulated clock)
    smooth_s: float = 0.0
    grip: object = None  #: () -> the driving hand's grip, 0 open .. 1 closed (held, not forecast), for a gripper joint
    beyond: int = 0  #: ticks that sampled past the end of their forecast (then held its last frame)
    tracking_ticks: int = 0
    last_sample: tuple | None = None  #: (robot time sampled, forecast wrist in the torso frame: 3 floats) of this tick
    _traj: Trajectory | None = None
    _frames: dict = field(default_factory=dict)  #: frame index -> (joints, wrist keypoint) of the followed forecast
    _steps: dict = field(default_factory=dict)  #: frame index k -> (joints, joint step, wrist, wrist step) from frame k to k + 1
    _shown: np.ndarray | None = None  #: joint target of the previous tick
    _offset: np.ndarray | None = None  #: joint step from the new forecast to what was shown at the switch
    _offset_t: float = 0.0

    def _frame(self, traj: Trajectory, k: int) -> tuple[np.ndarray, list]:
        """(joint angles, forecast wrist as 3 floats) of frame ``k`` of the followed forecast, retargeted on first use."""
        got = self._frames.get(k)
        if got is None:
            kp = traj.keypoints[k] if traj.keypoints is not None else arm_lie_to_torso_keypoints(traj.frames[k], traj.lengths)
            arm = side_keypoints(kp, self.side)
            if self.grip is not None:
                arm["grip"] = self.grip()
            got = self._frames[k] = (self.retargeter.retarget(arm, self.side), arm["wrist"].tolist())
        return got

    def _segment(self, k: int) -> tuple:
        """(joints, joint step, wrist, wrist step) from frame ``k`` to ``k + 1`` of the followed forecast, once per pair."""
        seg = self._steps.get(k)
        if seg is None:
            q0, w0 = self._frame(self._traj, k)
            q1, w1 = self._frame(self._traj, k + 1)
            seg = self._steps[k] = (q0, q1 - q0, w0, [b - a for a, b in zip(w0, w1)])
        return seg

    def target(self, now: float) -> np.ndarray | None:
        """Joint target for the instant this tick's command lands (now + lead), or None before any forecast."""
        traj = self.runner.latest
        if traj is None:
            return None
        t = now + self.lead_s
        k, a, beyond = traj.bracket(t)
        self.beyond += beyond
        switched = traj is not self._traj
        if switched:
            self._traj, self._frames, self._steps = traj, {}, {}
        if a > 0.0:
            q, dq, w, dw = self._segment(k)
            q = q + a * dq
            wrist = [w[0] + a * dw[0], w[1] + a * dw[1], w[2] + a * dw[2]]
        else:
            q, wrist = self._frame(traj, k)
        if self.smooth_s > 0:
            if switched:
                self._offset = None if self._shown is None or len(traj.frames) == 1 else self._shown - q
                self._offset_t = now
            if self._offset is not None:
                q = q + self._offset * math.exp(-max(now - self._offset_t, 0.0) / self.smooth_s)
        self._shown = q
        self.last_sample = (t, wrist)
        return q


def recording_trajectory(rec, start: float) -> Trajectory:
    """The whole recording as one 'forecast' on the robot clock (recording t = 0 at ``start``): the floor arm's input.

    Its keypoints are the recording's own (torso frame), so the floor follows exactly the pose the scoring reference uses.
    """
    from stlie.features import keypoints_to_arm_lie

    step = float(np.median(np.diff(rec.times))) if len(rec.times) > 1 else 0.02
    world = np.stack([rec.at(t) for t in np.arange(0.0, rec.duration_s + 1e-9, step)])
    frames, lengths, _ = keypoints_to_arm_lie(world)
    kp = np.stack([torso_keypoints(w) for w in world])
    return Trajectory(start, 1.0 / step, frames, np.median(lengths, axis=0), "floor", keypoints=kp)
