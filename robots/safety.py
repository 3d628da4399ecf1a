"""The safety layer between retargeting and the robot: limits, rates, watchdog, start-up.

Whatever the predictor outputs, the command sent is finite, inside the joint
limits, and within the velocity, acceleration and per-tick step limits relative
to the previous command. Each clamp is a small pure function; :class:`SafetyLayer`
applies them in order (non-finite rejection, joint limits, velocity,
acceleration, max step) and counts how often each one fired.

The acceleration limit also caps the speed toward each joint limit to what can
still be braked to rest before reaching it, so clamping at a limit never needs
an infinite deceleration. Call :meth:`SafetyLayer.step` once per control period.
"""

from __future__ import annotations

import collections
import enum
from typing import Callable, Sequence

import numpy as np

from robots.config import RobotConfig
from stlie.errors import ConfigError, SafetyError

#: A clamp "fired" when it moved a joint by more than this (rad).
FIRED_EPS = 1e-12
# The reductions as bare ufunc calls: ndarray.any()/max() go through a Python wrapper, and
# step() runs once per arm and tick (a sweep makes millions of them).
_any, _all, _max = np.logical_or.reduce, np.logical_and.reduce, np.maximum.reduce
#: Start-up ends once every joint is this close to the target (rad).
STARTUP_TOLERANCE = 1e-2  # rad; tracking applies the rate limits too, so the hand-off never jumps
#: A target that keeps moving faster than start-up can close the gap: after this long in
#: start-up, hand off to tracking once the gap is under STARTUP_HANDOFF_GAP. Tracking applies
#: the velocity, acceleration and step limits, so closing the rest never jumps.
STARTUP_PATIENCE_S = 1.0
STARTUP_HANDOFF_GAP = 0.25  # rad
#: Extra room (m) around the workspace box before the safety check rejects a command.
WORKSPACE_MARGIN = 0.05


class SafetyState(str, enum.Enum):
    STARTUP = "startup"  #: closing the gap from the robot's pose to the target at startup_speed (relative)
    TRACKING = "tracking"  #: following targets within the limits
    HOLDING = "holding"  #: data stale (> hold_after_s): decelerating to rest, targets ignored
    STOPPED = "stopped"  #: data stale (> stop_after_s): resting at the robot's pose until fresh data + re-approach


# --------------------------------------------------------------------------- pure clamps
def reject_non_finite(target: np.ndarray | None, n: int) -> np.ndarray | None:
    """``target`` as a float array, or None if it is missing or holds NaN/inf. Wrong shape is an error."""
    if target is None:
        return None
    t = np.asarray(target, dtype=float)
    if t.shape != (n,):
        raise SafetyError(f"safety layer: target must have shape ({n},), got {t.shape}")
    return t if _all(np.isfinite(t)) else None


def clamp_to_limits(q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Clip each joint into [lower, upper]."""
    return np.minimum(np.maximum(q, lower), upper)


def limit_velocity(q: np.ndarray, prev: np.ndarray, max_velocity: np.ndarray, dt: float) -> np.ndarray:
    """Limit the move from ``prev`` so no joint exceeds ``max_velocity`` (rad/s) over ``dt``."""
    step = max_velocity * dt
    return prev + np.minimum(np.maximum(q - prev, -step), step)


def braking_speed(distance: np.ndarray, max_acceleration: np.ndarray, dt: float) -> np.ndarray:
    """Largest speed (rad/s) for the next tick from which an accel-limited brake still stops within ``distance``.

    Discrete braking from v = n*a*dt covers at most a*dt^2*(n + n^2/2); solving for n gives the bound.
    """
    d = np.maximum(distance, 0.0)
    a = np.asarray(max_acceleration, dtype=float)
    if _all(np.isfinite(a)):  # the usual case, without the error-state context (this runs twice a tick)
        adt = a * dt
        return adt * (np.sqrt(1.0 + 2.0 * d / (adt * dt)) - 1.0)
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        v = a * dt * (np.sqrt(1.0 + 2.0 * d / (a * dt * dt)) - 1.0)
    return np.where(np.isinf(a), np.inf, v)


def limit_acceleration(
    q: np.ndarray,
    prev: np.ndarray,
    prev_velocity: np.ndarray,
    max_acceleration: np.ndarray,
    dt: float,
    lower: np.ndarray | None = None,
    upper: np.ndarray | None = None,
) -> np.ndarray:
    """Limit the change of velocity from ``prev_velocity`` to ``max_acceleration`` (rad/s^2).

    With ``lower``/``upper`` the velocity toward a limit is also capped at the
    braking speed for the remaining distance, so a later tick can always stop in time.
    """
    v = (q - prev) / dt
    lo = prev_velocity - max_acceleration * dt
    hi = prev_velocity + max_acceleration * dt
    if lower is not None and upper is not None:
        hi = np.minimum(hi, braking_speed(upper - prev, max_acceleration, dt))
        lo = np.maximum(lo, -braking_speed(prev - lower, max_acceleration, dt))
    return prev + np.minimum(np.maximum(v, lo), hi) * dt


def limit_step(q: np.ndarray, prev: np.ndarray, max_step: float) -> np.ndarray:
    """Limit every joint's change from ``prev`` to ``max_step`` rad (one tick)."""
    return prev + np.minimum(np.maximum(q - prev, -max_step), max_step)


def brake(prev: np.ndarray, prev_velocity: np.ndarray, max_acceleration: np.ndarray, dt: float) -> np.ndarray:
    """The command that decelerates toward rest as fast as the acceleration limit allows (a hold)."""
    speed = np.maximum(np.abs(prev_velocity) - max_acceleration * dt, 0.0)
    return prev + np.sign(prev_velocity) * speed * dt


def approach(prev: np.ndarray, target: np.ndarray, speed: float, dt: float) -> np.ndarray:
    """One tick along the straight joint-space line to ``target``, the fastest joint at ``speed`` rad/s."""
    delta = target - prev
    dist = float(np.max(np.abs(delta))) if delta.size else 0.0
    if dist <= speed * dt:
        return target.copy()
    return prev + delta * (speed * dt / dist)


def box_distance(p: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
    """Distance (m) from point ``p`` to the box [lower, upper]; 0 inside."""
    if _all(p >= lower) and _all(p <= upper):  # the usual case, without the norm
        return 0.0
    return float(np.linalg.norm(np.maximum(lower - p, 0.0) + np.maximum(p - upper, 0.0)))


def braking_distance(speed: np.ndarray, max_acceleration: np.ndarray, dt: float) -> np.ndarray:
    """The distance at which :func:`braking_speed` reaches ``speed``: farther from a limit, its cap cannot bind."""
    a = np.asarray(max_acceleration, dtype=float)
    with np.errstate(invalid="ignore", over="ignore"):
        d = a * dt * dt * ((speed / (a * dt) + 1.0) ** 2 - 1.0) / 2.0
    return np.where(np.isinf(a), 0.0, d)


# --------------------------------------------------------------------------- the layer
class SafetyLayer:
    """Stateful safety filter: one :meth:`step` per control tick turns a target into the command to send."""

    def __init__(
        self,
        config: RobotConfig,
        dt: float,
        ee_position: Callable[[np.ndarray], np.ndarray] | None = None,
        workspace_min: Sequence[float] | None = None,
        workspace_max: Sequence[float] | None = None,
        workspace_margin: float = WORKSPACE_MARGIN,
    ) -> None:
        """
        Args:
            config: limits come from ``config.lower_limits/upper_limits`` and ``config.safety``.
            dt: control period, s.
            ee_position: optional forward kinematics q -> end-effector position (m); enables the box check.
            workspace_min, workspace_max: the box (m, robot base frame); default ``config.retarget.workspace_*``.
            workspace_margin: room (m) added on every side of the box.
        """
        if not dt > 0:
            raise ConfigError(f"safety layer: dt must be positive, got {dt}")
        s = config.safety
        n = len(config.joint_names)
        self.n = n
        self.dt = float(dt)
        self.lower = np.asarray(config.lower_limits, dtype=float)
        self.upper = np.asarray(config.upper_limits, dtype=float)
        if s.max_step <= 0 or s.startup_speed <= 0:
            raise ConfigError(f"robot '{config.name}': safety.max_step and safety.startup_speed must be positive")
        if not 0 < s.hold_after_s <= s.stop_after_s:
            raise ConfigError(f"robot '{config.name}': need 0 < safety.hold_after_s <= safety.stop_after_s")
        vmax = np.asarray(s.max_velocity, dtype=float) if s.max_velocity else np.full(n, np.inf)
        amax = np.asarray(s.max_acceleration, dtype=float) if s.max_acceleration else np.full(n, np.inf)
        if np.any(vmax <= 0) or np.any(amax <= 0):
            raise ConfigError(f"robot '{config.name}': safety.max_velocity/max_acceleration must be positive")
        self.max_step = float(s.max_step)
        # A velocity above max_step/dt would be cut by the step clamp, a hidden infinite deceleration.
        self.max_velocity = np.minimum(vmax, self.max_step / self.dt)
        self.max_acceleration = amax
        # Beyond this distance from a joint limit the braking cap of the acceleration clamp cannot
        # bind (|velocity| <= max_velocity, one tick adds at most a*dt): the clamp skips it there.
        self._far = braking_distance(self.max_velocity + amax * self.dt, amax, self.dt) * 1.01 + 1e-9
        # braking_speed with its constants folded, for distances >= 0 (finite limits; else the general form)
        if _all(np.isfinite(amax)):
            adt, c = amax * self.dt, 2.0 / (amax * self.dt * self.dt)
            self._brake = lambda d: adt * (np.sqrt(1.0 + c * d) - 1.0)
        else:
            self._brake = lambda d: braking_speed(d, amax, self.dt)
        self.hold_after_s = float(s.hold_after_s)
        self.stop_after_s = float(s.stop_after_s)
        self.startup_speed = float(s.startup_speed)
        self._ee = ee_position
        lo = config.retarget.workspace_min if workspace_min is None else workspace_min
        hi = config.retarget.workspace_max if workspace_max is None else workspace_max
        self.workspace_min = np.asarray(lo, dtype=float) - workspace_margin
        self.workspace_max = np.asarray(hi, dtype=float) + workspace_margin
        self.events: collections.deque[tuple[float, str, str]] = collections.deque(maxlen=256)
        self.reset()

    def reset(self) -> None:
        """Forget the previous command: the next step starts up from the robot's pose again."""
        self._state = SafetyState.STARTUP
        self._startup_since: float | None = None
        self._target_speed = 0.0
        self._approached = False
        self._prev: np.ndarray | None = None
        self._vel = np.zeros(self.n)
        self._prev_box_dist = 0.0
        self._goal: np.ndarray | None = None
        self._last_goal: np.ndarray | None = None
        self._goal_velocity = np.zeros(self.n)
        self.counters = dict.fromkeys(
            ("non_finite", "no_target", "joint_limit", "velocity", "acceleration", "step", "workspace",
             "startup", "holding", "stopped"), 0
        )

    @property
    def state(self) -> SafetyState:
        return self._state

    @property
    def last_command(self) -> np.ndarray | None:
        return None if self._prev is None else self._prev.copy()

    @property
    def last_velocity(self) -> np.ndarray:
        return self._vel.copy()

    # ----------------------------------------------------------------------- tick
    def step(self, target: np.ndarray | None, now: float, data_age: float, current: np.ndarray) -> np.ndarray:
        """The command to send this tick.

        Args:
            target: desired joint angles (rad) or None when there is none this tick.
            now: time of this tick (s, monotonic); stamps state changes in ``events``.
            data_age: age (s) of the newest operator data behind ``target``.
            current: the robot's measured joint angles (rad).
        """
        current = np.asarray(current, dtype=float)
        if current.shape != (self.n,):
            raise SafetyError(f"safety layer: current pose must have shape ({self.n},), got {current.shape}")
        if self._prev is None:
            if not np.all(np.isfinite(current)):
                raise SafetyError(f"safety layer: cannot start, the robot reports non-finite joint angles {current}")
            self._prev = clamp_to_limits(current, self.lower, self.upper)  # start exactly where the robot is
            self._vel = np.zeros(self.n)
            self._prev_box_dist = self._box_dist(self._prev)
        self._update_state(float(data_age) if np.isfinite(data_age) else np.inf, now)
        if self._state != SafetyState.TRACKING:
            self.counters[self._state.value] += 1  # ticks spent outside normal tracking

        desired = self._desired(target, current)
        cmd = brake(self._prev, self._vel, self.max_acceleration, self.dt) if desired is None else self._limit(desired)
        cmd = clamp_to_limits(cmd, self.lower, self.upper)  # round-off guard; the limits above already hold
        cmd = self._check_workspace(cmd)

        if self._state == SafetyState.STARTUP and self._goal is not None:
            if self._startup_since is None:
                self._startup_since = now
            gap = float(np.max(np.abs(self._goal - cmd)))
            # Only a target that keeps moving earns the wider hand-off; a still one is approached to the tolerance.
            patient = now - self._startup_since >= STARTUP_PATIENCE_S and self._target_speed > 0.5 * self.startup_speed
            if gap <= STARTUP_TOLERANCE or (patient and gap <= STARTUP_HANDOFF_GAP):
                self._approached = True
                self._set_state(SafetyState.TRACKING, now)
        self._vel = (cmd - self._prev) / self.dt
        self._prev = cmd
        return cmd.copy()

    # ----------------------------------------------------------------------- parts
    def _desired(self, target: np.ndarray | None, current: np.ndarray) -> np.ndarray | None:
        self._goal = None  # the limit-clamped target, when this tick has a usable one
        if self._state in (SafetyState.HOLDING, SafetyState.STOPPED):
            self._last_goal = None
        if self._state == SafetyState.HOLDING:
            return None
        if self._state == SafetyState.STOPPED:
            # Come to rest at the measured pose (if the robot reports one).
            return clamp_to_limits(current, self.lower, self.upper) if np.all(np.isfinite(current)) else None
        t = None if target is None else reject_non_finite(target, self.n)
        if t is None:
            self.counters["no_target" if target is None else "non_finite"] += 1
            self._last_goal = None  # no target velocity across a gap
            return None
        clamped = clamp_to_limits(t, self.lower, self.upper)
        self._count("joint_limit", t, clamped)
        self._goal = clamped
        last, self._last_goal = self._last_goal, clamped
        if last is None:
            self._goal_velocity = np.zeros(self.n)
        else:
            self._goal_velocity = np.minimum(np.maximum((clamped - last) / self.dt, -self.max_velocity), self.max_velocity)
        if self._state == SafetyState.STARTUP:
            # Close the gap at startup_speed relative to the target, slowing so it arrives without
            # overshoot. Following the target's own motion (capped at startup_speed, so a jumpy target
            # cannot drag the arm) lets start-up end while the operator moves: joints stay under
            # 2 * startup_speed and any target slower than that is caught.
            v_target = np.zeros(self.n)
            self._target_speed = 0.0
            if last is not None:
                cap = np.minimum(self.max_velocity, self.startup_speed)
                self._target_speed = float(np.max(np.abs(clamped - last))) / self.dt
                v_target = np.clip((clamped - last) / self.dt, -cap, cap)
            base = self._prev + v_target * self.dt
            dist = float(np.max(np.abs(clamped - base)))
            a = float(np.min(self.max_acceleration))
            speed = min(self.startup_speed, float(braking_speed(np.array(dist), np.array(a), self.dt)))
            return approach(base, clamped, max(speed, 1e-9), self.dt)
        return clamped

    def _approach(self, q: np.ndarray) -> np.ndarray:
        """Head for the target no faster than the speed from which it can still stop on it, plus the target's own speed.

        Without this the acceleration clamp overshoots every target that stops or turns (it notices
        too late), and a target oscillating faster than the arm can turn drives a limit cycle: a UR5e
        at 10 rad/s^2 swung 0.4 rad past its targets on generated motion (floor error 104 mm, 60 s run).
        """
        e = q - self._prev
        v = self._goal_velocity + np.sign(e) * self._brake(np.abs(e))
        capped = np.minimum(np.maximum(v, -self.max_velocity), self.max_velocity)
        self._count("velocity", v, capped)  # the velocity limit acts here now; limit_velocity below is the backstop
        v = capped
        step = v * self.dt
        # never step past a target this tick (the braking speed already allows for its motion)
        return self._prev + np.where(np.abs(step) > np.abs(e) + np.abs(self._goal_velocity) * self.dt, e, step)

    def _limit(self, q: np.ndarray) -> np.ndarray:
        assert self._prev is not None
        if self._state == SafetyState.TRACKING:
            q = self._approach(q)
        v = limit_velocity(q, self._prev, self.max_velocity, self.dt)
        self._count("velocity", q, v)
        prev = self._prev
        near = _any((self.upper - prev) < self._far) or _any((prev - self.lower) < self._far)
        a = limit_acceleration(v, prev, self._vel, self.max_acceleration, self.dt, *((self.lower, self.upper) if near else (None, None)))
        self._count("acceleration", v, a)
        s = limit_step(a, self._prev, self.max_step)
        self._count("step", a, s)
        return s

    def _check_workspace(self, cmd: np.ndarray) -> np.ndarray:
        """Refuse a command whose end effector would leave the box (or get farther outside it)."""
        if self._ee is None:
            return cmd
        assert self._prev is not None
        d = self._box_dist(cmd)
        if d <= self._prev_box_dist + 1e-9:
            self._prev_box_dist = d
            return cmd
        self.counters["workspace"] += 1
        held = clamp_to_limits(brake(self._prev, self._vel, self.max_acceleration, self.dt), self.lower, self.upper)
        dh = self._box_dist(held)
        if dh <= self._prev_box_dist + 1e-9:
            self._prev_box_dist = dh
            return held
        return self._prev.copy()  # even braking would leave the box: stop dead at the last safe command

    def _box_dist(self, q: np.ndarray) -> float:
        if self._ee is None:
            return 0.0
        return box_distance(np.asarray(self._ee(q), dtype=float), self.workspace_min, self.workspace_max)

    def _update_state(self, age: float, now: float) -> None:
        st = self._state
        if age > self.stop_after_s:
            new = SafetyState.STOPPED
        elif st == SafetyState.STOPPED:
            new = SafetyState.STOPPED if age > self.hold_after_s else SafetyState.STARTUP
            if new == SafetyState.STARTUP:
                self._approached = False  # targets resume only after a smooth re-approach
        elif age > self.hold_after_s:
            new = SafetyState.HOLDING
        elif st == SafetyState.HOLDING:
            new = SafetyState.TRACKING if self._approached else SafetyState.STARTUP
        else:
            new = st
        if new != st:
            self._set_state(new, now)

    def _set_state(self, new: SafetyState, now: float) -> None:
        self.events.append((float(now), self._state.value, new.value))
        self._state = new
        self._startup_since = None

    def _count(self, key: str, before: np.ndarray, after: np.ndarray) -> None:
        if _max(np.abs(after - before)) > FIRED_EPS:
            self.counters[key] += 1
