"""The emulated UR arm: model specs (DH, limits), forward kinematics and the joint plant that servoJ, moveJ, speedJ and stops drive.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ModelSpec:
    """What distinguishes one arm/controller generation."""

    name: str
    robot_model: str  #: dashboard ``get robot model``
    version: tuple[int, int, int, int]  #: RTDE ``v`` reply: major, minor, bugfix, build
    polyscope: str  #: dashboard ``PolyscopeVersion``
    frequency: float  #: Hz, controller cycle and RTDE maximum
    dh_d: tuple[float, ...]
    dh_a: tuple[float, ...]
    max_velocity: tuple[float, ...]  #: rad/s
    max_acceleration: tuple[float, ...]  #: rad/s^2
    home: tuple[float, ...] = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)

    @property
    def e_series(self) -> bool:
        return self.version[0] >= 5


PI = math.pi
MODELS = {
    "ur5e": ModelSpec("ur5e", "UR5", (5, 11, 1, 108318), "URSoftware 5.11.1.108318 (Nov 28 2021)", 500.0,
                      (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996), (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0),
                      (PI,) * 6, (15.0,) * 6),
    "ur5": ModelSpec("ur5", "UR5", (3, 15, 7, 106331), "URSoftware 3.15.7.106331 (Mar 22 2022)", 125.0,
                     (0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823), (0.0, -0.425, -0.39225, 0.0, 0.0, 0.0),
                     (PI, PI, PI, 2 * PI, 2 * PI, 2 * PI), (15.0,) * 6),
}
DH_ALPHA = (PI / 2, 0.0, 0.0, PI / 2, -PI / 2, 0.0)


def forward_kinematics(spec: ModelSpec, q: np.ndarray) -> list[float]:
    """Flange pose ``[x, y, z, rx, ry, rz]`` (m, axis-angle rad) from standard DH parameters."""
    T = np.eye(4)
    for i in range(6):
        ct, st = math.cos(q[i]), math.sin(q[i])
        ca, sa = math.cos(DH_ALPHA[i]), math.sin(DH_ALPHA[i])
        a, d = spec.dh_a[i], spec.dh_d[i]
        T = T @ np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st],
                          [0.0, sa, ca, d], [0.0, 0.0, 0.0, 1.0]])
    R = T[:3, :3]
    angle = math.acos(max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0)))
    if angle < 1e-9:
        rv = np.zeros(3)
    elif PI - angle < 1e-6:  # near pi the skew part vanishes; take the axis from the diagonal
        rv = np.sqrt(np.maximum((np.diag(R) + 1.0) / 2.0, 0.0)) * angle
    else:
        rv = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) * angle / (2 * math.sin(angle))
    return [*T[:3, 3].tolist(), *rv.tolist()]


class JointPlant:
    """Six joints driven by servoJ targets, moveJ trapezoids, speedJ or a stop ramp."""

    def __init__(self, spec: ModelSpec) -> None:
        self.spec = spec
        self.vmax = np.array(spec.max_velocity)
        self.amax = np.array(spec.max_acceleration)
        self.q = np.array(spec.home, dtype=float)
        self.qd = np.zeros(6)
        self.qdd = np.zeros(6)
        self.target = self.q.copy()
        self.mode = "idle"  #: idle | servo | move | speed | stop
        self.omega = 150.0  #: servo natural frequency, rad/s
        self.tau = 0.1  #: servoj lookahead filter time constant, s
        self.filtered = self.q.copy()  #: lookahead-filtered servo target
        self.stop_decel = self.amax.copy()
        self.speed_target = np.zeros(6)
        self.speed_accel = 1.0
        self._move: tuple[np.ndarray, np.ndarray, float, float, float, float] | None = None  # q0, dq, D, v, a, t

    def servo(self, q: np.ndarray, lookahead: float, gain: float) -> None:
        """Track ``q``: a first-order filter with time constant ``lookahead`` (servoj's smoothing),
        then a critically damped position servo with natural frequency gain/2 rad/s. A ramp is
        followed ``lookahead + 4/gain`` s late (0.113 s at 0.1 s / 300)."""
        if self.mode != "servo":
            self.filtered = self.q.copy()
        self.tau = max(lookahead, 1e-3)
        self.omega = max(gain, 1.0) / 2.0
        self.target = np.asarray(q, dtype=float).copy()
        self.mode = "servo"

    def move(self, q: np.ndarray, v: float, a: float) -> float:
        """Start a synchronised trapezoid to ``q``; returns its duration (s)."""
        dq = np.asarray(q, dtype=float) - self.q
        D = float(np.max(np.abs(dq)))
        if D < 1e-9:
            self.mode, self._move = "idle", None
            return 0.0
        share = np.maximum(np.abs(dq) / D, 1e-9)  # each joint's share of the leading joint's path
        v = min(max(v, 1e-3), float(np.min(self.vmax / share)))
        a = min(max(a, 1e-3), float(np.min(self.amax / share)))
        duration = 2 * math.sqrt(D / a) if D < v * v / a else D / v + v / a
        self._move = (self.q.copy(), dq, D, v, a, 0.0)
        self.mode, self.qd = "move", np.zeros(6)
        return duration

    def speed(self, qd: np.ndarray, accel: float) -> None:
        self.speed_target = np.clip(np.asarray(qd, dtype=float), -self.vmax, self.vmax)
        self.speed_accel, self.mode = max(accel, 1e-3), "speed"

    def stop(self, decel: float | None = None) -> None:
        """Decelerate to rest (servoStop, stopJ, protective stop)."""
        self.stop_decel = np.minimum(self.amax, decel) if decel else self.amax.copy()
        self.mode, self._move = "stop", None

    @property
    def moving(self) -> bool:
        return self.mode == "move"

    def step(self, dt: float) -> None:
        qd_prev = self.qd.copy()
        if self.mode == "servo":
            n = max(1, math.ceil(max(self.omega * dt, dt / self.tau) / 0.2))  # substeps keep it stable
            h = dt / n
            for _ in range(n):
                self.filtered = self.filtered + (self.target - self.filtered) * (h / self.tau)
                acc = self.omega**2 * (self.filtered - self.q) - 2.0 * self.omega * self.qd
                acc = np.clip(acc, -self.amax, self.amax)
                self.qd = np.clip(self.qd + acc * h, -self.vmax, self.vmax)
                self.q = self.q + self.qd * h
        elif self.mode == "move" and self._move is not None:
            q0, dq, D, v, a, t = self._move
            t += dt
            s, sd = _trapezoid(t, D, v, a)
            self.q, self.qd = q0 + dq * (s / D), dq * (sd / D)
            self._move = (q0, dq, D, v, a, t)
            self.target = self.q.copy()
            if s >= D:
                self.q, self.qd, self.mode, self._move = q0 + dq, np.zeros(6), "idle", None
        elif self.mode == "speed":
            step = self.speed_accel * dt
            self.qd = self.qd + np.clip(self.speed_target - self.qd, -step, step)
            self.q = self.q + self.qd * dt
            self.target = self.q.copy()
        elif self.mode == "stop":
            step = self.stop_decel * dt
            self.qd = self.qd - np.clip(self.qd, -step, step)
            self.q = self.q + self.qd * dt
            self.target = self.q.copy()
            if not np.any(self.qd):
                self.mode = "idle"
        else:
            self.qd = np.zeros(6)
        self.qdd = (self.qd - qd_prev) / dt


def _trapezoid(t: float, D: float, v: float, a: float) -> tuple[float, float]:
    """Position and speed along a trapezoid of length D, cruise v, acceleration a, at time t."""
    if D < v * v / a:  # triangular profile
        v = math.sqrt(D * a)
    ta = v / a
    tc = D / v - ta  # cruise time
    if t < ta:
        return 0.5 * a * t * t, a * t
    if t < ta + tc:
        return 0.5 * a * ta * ta + v * (t - ta), v
    td = t - ta - tc
    if td >= ta:
        return D, 0.0
    return D - 0.5 * a * (ta - td) ** 2, v - a * td
