"""The safety layer between retargeting and the robot: limits, rates, watchdog, start-up.

Whatever the predictor outputs, the command sent is finite, inside the joint
limits, and within the velocity, acceleration and per-tick step limits relative
to the previous command. Each clamp is a small pure function; :class:`SafetyLayer`
applies them in order (non-finite rejection, joint limits, velocity,
acceleration, max step) and counts how often each one fired.

The acceleration limit also caps the speed toward each joint limit to what can
still be braked to rest before reaching it, so clamping at a limit never needs
an infinite deceleration. Call :meth:`SafetyLayer.step` once per control period.

One layer can guard several arms of the same robot config at once (``arms=N``,
:meth:`SafetyLayer.step_arms`): every arm keeps its own state and counters and gets exactly
the commands a layer of its own would give (``tests/test_safety.py`` checks it), but the
arithmetic runs once over all of them. A run with a compensated and an uncompensated arm,
or a sweep with five, then pays the per-call cost of NumPy once per tick instead of per arm.
"""

from __future__ import annotations

import collections
import enum
import math
from typing import Callable, Sequence

import numpy as np

from robots.config import RobotConfig
from stlie.errors import ConfigError, SafetyError

#: A clamp "fired" when it moved a joint by more than this (rad).
FIRED_EPS = 1e-12
# The reductions as bare ufunc calls: ndarray.any()/max() go through a Python wrapper, and
# step() runs once per arm and tick (a sweep makes millions of them).
_any, _all, _max, _min = np.logical_or.reduce, np.logical_and.reduce, np.maximum.reduce, np.minimum.reduce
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


def approach(prev: np.ndarray, target: np.ndarray, speed, dt: float) -> np.ndarray:
    """One tick along the straight joint-space line to ``target``, the fastest joint at ``speed`` rad/s.

    Rows of (arms, n) arrays are separate arms (``speed`` then one value per arm).
    """
    delta = target - prev
    dist = _max(np.abs(delta), axis=-1, keepdims=True) if delta.size else np.zeros(delta.shape[:-1] + (1,))
    reach = np.asarray(speed, dtype=float)[..., None] * dt
    there = dist <= reach
    return np.where(there, target, prev + delta * (reach / np.where(there, 1.0, dist)))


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
#: State codes of the per-arm state array, in SafetyState order (the tick log's codes too).
_STATES = list(SafetyState)
_STARTUP, _TRACKING, _HOLDING, _STOPPED = (_STATES.index(s) for s in
                                           (SafetyState.STARTUP, SafetyState.TRACKING, SafetyState.HOLDING, SafetyState.STOPPED))
COUNTERS = ("non_finite", "no_target", "joint_limit", "velocity", "acceleration", "step", "workspace", "startup", "holding", "stopped")
_C = {k: i for i, k in enumerate(COUNTERS)}
#: counter column of the ticks spent in each state (-1: tracking, not counted)
_STATE_COUNTER = np.array([_C[s.value] if s != SafetyState.TRACKING else -1 for s in _STATES])


class SafetyLayer:
    """Stateful safety filter: one :meth:`step` per control tick turns a target into the command to send.

    With ``arms=N`` it guards N arms of one robot config: :meth:`step_arms` takes one target,
    data age and measured pose per arm; :meth:`arm` gives one arm's state, counters and events.
    """

    def __init__(
        self,
        config: RobotConfig,
        dt: float,
        ee_position: Callable[[np.ndarray], np.ndarray] | Sequence[Callable[[np.ndarray], np.ndarray]] | None = None,
        workspace_min: Sequence[float] | None = None,
        workspace_max: Sequence[float] | None = None,
        workspace_margin: float = WORKSPACE_MARGIN,
        arms: int = 1,
        ee_reach: Sequence[float] | None = None,
    ) -> None:
        """
        Args:
            config: limits come from ``config.lower_limits/upper_limits`` and ``config.safety``.
            dt: control period, s.
            ee_position: optional forward kinematics q -> end-effector position (m); enables the box check.
                One function for every arm, or one per arm.
            workspace_min, workspace_max: the box (m, robot base frame); default ``config.retarget.workspace_*``.
            workspace_margin: room (m) added on every side of the box.
            arms: how many arms this layer guards.
            ee_reach: per joint, a bound (m/rad) on how far ``ee_position`` moves per radian of that joint
                (``robots.description.reach_bounds``). With it the box check computes the forward kinematics
                only when the bound cannot show that a command keeps the end effector inside the box:
                the same decisions, most ticks without the FK.
        """
        if not dt > 0:
            raise ConfigError(f"safety layer: dt must be positive, got {dt}")
        if int(arms) < 1:
            raise ConfigError(f"safety layer: arms must be at least 1, got {arms}")
        s = config.safety
        n = len(config.joint_names)
        self.n = n
        self.arms = int(arms)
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
        far = braking_distance(self.max_velocity + amax * self.dt, amax, self.dt) * 1.01 + 1e-9
        self._upper_far, self._lower_far = self.upper - far, self.lower + far
        # braking_speed with its constants folded, for distances >= 0 (finite limits; else the general form)
        if _all(np.isfinite(amax)):
            adt, c = amax * self.dt, 2.0 / (amax * self.dt * self.dt)
            self._brake = lambda d: adt * (np.sqrt(1.0 + c * d) - 1.0)
        else:
            self._brake = lambda d: braking_speed(d, amax, self.dt)
        self.hold_after_s = float(s.hold_after_s)
        self.stop_after_s = float(s.stop_after_s)
        self.startup_speed = float(s.startup_speed)
        self._startup_cap = np.minimum(self.max_velocity, self.startup_speed)
        self._startup_accel = float(np.min(self.max_acceleration))
        ees = [ee_position] * self.arms if ee_position is None or callable(ee_position) else list(ee_position)
        if len(ees) != self.arms:
            raise ConfigError(f"safety layer: {len(ees)} end-effector functions for {self.arms} arms")
        self._ee = ees[0]
        # per arm (None: that arm has no end effector, so no box check)
        self._ees = None if all(f is None for f in ees) else ees
        lo = config.retarget.workspace_min if workspace_min is None else workspace_min
        hi = config.retarget.workspace_max if workspace_max is None else workspace_max
        self.workspace_min = np.asarray(lo, dtype=float) - workspace_margin
        self.workspace_max = np.asarray(hi, dtype=float) + workspace_margin
        self._rows = np.arange(self.arms)
        self._events = [collections.deque(maxlen=256) for _ in range(self.arms)]
        self._counts = np.zeros((self.arms, len(COUNTERS)), dtype=np.int64)
        self._code = np.zeros(self.arms, dtype=np.int64)
        self._startup_since = np.full(self.arms, np.nan)
        self._target_speed = np.zeros(self.arms)
        self._approached = np.zeros(self.arms, dtype=bool)
        self._has_prev = np.zeros(self.arms, dtype=bool)
        self._prev = np.zeros((self.arms, n))
        self._vel = np.zeros((self.arms, n))
        self._prev_box_dist = np.zeros(self.arms)
        self._reach = None if ee_reach is None else np.asarray(ee_reach, dtype=float)
        if self._reach is not None and (self._reach.shape != (n,) or not np.all(self._reach >= 0)):
            raise ConfigError(f"safety layer: ee_reach needs {n} non-negative bounds (m/rad), got {ee_reach}")
        self._box_q = np.zeros((self.arms, n))  #: per arm, the command whose end effector was last computed inside the box
        self._box_clear = np.full(self.arms, -np.inf)  #: and that end effector's distance to the box's nearest face (m)
        self._has_last_goal = np.zeros(self.arms, dtype=bool)
        self._last_goal = np.zeros((self.arms, n))
        self._goal_velocity = np.zeros((self.arms, n))
        self.reset()

    def reset(self, arm: int | None = None) -> None:
        """Forget the previous command (of every arm, or of ``arm``): the next step starts up from the robot's pose again."""
        k = slice(None) if arm is None else arm
        self._code[k] = _STARTUP
        self._startup_since[k] = np.nan
        self._target_speed[k] = 0.0
        self._approached[k] = False
        self._has_prev[k] = False
        self._vel[k] = 0.0
        self._prev_box_dist[k] = 0.0
        self._box_clear[k] = -np.inf
        self._has_last_goal[k] = False
        self._goal_velocity[k] = 0.0
        self._counts[k] = 0
        self._started = False

    # ----------------------------------------------------------------------- views
    def _one(self) -> int:
        if self.arms != 1:
            raise SafetyError(f"this safety layer guards {self.arms} arms: use step_arms() and arm(k)")
        return 0

    @property
    def state(self) -> SafetyState:
        return self.state_of(self._one())

    @property
    def counters(self) -> dict[str, int]:
        """How often each clamp fired and how many ticks were spent outside tracking (a copy)."""
        return self.counters_of(self._one())

    @property
    def events(self) -> collections.deque:
        """(time, old state, new state) of the latest state changes."""
        return self._events[self._one()]

    @property
    def last_command(self) -> np.ndarray | None:
        return self.last_command_of(self._one())

    @property
    def last_velocity(self) -> np.ndarray:
        return self._vel[self._one()].copy()

    def state_of(self, arm: int) -> SafetyState:
        return _STATES[int(self._code[arm])]

    @property
    def state_codes(self) -> np.ndarray:
        """Every arm's state as its index in ``list(SafetyState)`` (a view: do not write)."""
        return self._code

    def counters_of(self, arm: int) -> dict[str, int]:
        return dict(zip(COUNTERS, self._counts[arm].tolist()))

    def last_command_of(self, arm: int) -> np.ndarray | None:
        return self._prev[arm].copy() if self._has_prev[arm] else None

    def arm(self, k: int) -> "ArmSafety":
        """Arm ``k``'s view: its state, counters, events and last command."""
        if not 0 <= k < self.arms:
            raise IndexError(f"arm {k} of a safety layer for {self.arms} arms")
        return ArmSafety(self, k)

    # ----------------------------------------------------------------------- tick
    def step(self, target: np.ndarray | None, now: float, data_age: float, current: np.ndarray) -> np.ndarray:
        """The command to send this tick (a one-arm layer).

        Args:
            target: desired joint angles (rad) or None when there is none this tick.
            now: time of this tick (s, monotonic); stamps state changes in ``events``.
            data_age: age (s) of the newest operator data behind ``target``.
            current: the robot's measured joint angles (rad).
        """
        self._one()
        current = np.asarray(current, dtype=float)
        if current.shape != (self.n,):
            raise SafetyError(f"safety layer: current pose must have shape ({self.n},), got {current.shape}")
        return self.step_arms([target], now, (data_age,), current[None])[0]

    def step_arms(self, targets: Sequence[np.ndarray | None], now: float, data_age, current: np.ndarray) -> np.ndarray:
        """Every arm's command this tick: (arms, n).

        Args:
            targets: one per arm, desired joint angles (rad) or None.
            now: time of this tick (s).
            data_age: age (s) of the newest operator data, one for all arms or one per arm.
            current: measured joint angles (rad), (arms, n).
        """
        B, n = self.arms, self.n
        current = np.asarray(current, dtype=float)
        if current.shape != (B, n):
            raise SafetyError(f"safety layer: current poses must have shape ({B}, {n}), got {current.shape}")
        if len(targets) != B:
            raise SafetyError(f"safety layer: {len(targets)} targets for {B} arms")
        scalar_age = np.ndim(data_age) == 0
        if scalar_age:
            age = float(data_age)
            age = age if math.isfinite(age) else math.inf
        else:
            age = np.asarray(data_age, dtype=float)
            age = np.where(np.isfinite(age), age, np.inf)
        if not self._started:
            self._start(current)
        self._update_states(age, now)
        if _all(self._code == _TRACKING):
            t = self._usable(targets)
            if t is not None:  # the usual tick: every arm tracks a usable target
                return self._track(t)
        else:
            col = _STATE_COUNTER[self._code]
            out = col >= 0  # ticks spent outside normal tracking
            self._counts[self._rows[out], col[out]] += 1
        desired, has_desired, goal, has_goal = self._desired(targets, current)
        cmd = brake(self._prev, self._vel, self.max_acceleration, self.dt)
        if _any(has_desired):
            cmd = np.where(has_desired[:, None], self._limit(desired, has_desired), cmd)
        cmd = self._send(cmd)

        starting = has_goal & (self._code == _STARTUP)
        if _any(starting):
            since = self._startup_since
            since[starting & np.isnan(since)] = now
            gap = _max(np.abs(goal - cmd), axis=-1)
            # Only a target that keeps moving earns the wider hand-off; a still one is approached to the tolerance.
            patient = (now - since >= STARTUP_PATIENCE_S) & (self._target_speed > 0.5 * self.startup_speed)
            done = starting & ((gap <= STARTUP_TOLERANCE) | (patient & (gap <= STARTUP_HANDOFF_GAP)))
            if _any(done):
                self._approached[done] = True
                self._set_states(done, _TRACKING, now)
        return cmd

    def _send(self, cmd: np.ndarray) -> np.ndarray:
        """The limited command, past the round-off guard and the workspace box, becomes the previous one; a copy."""
        cmd = clamp_to_limits(cmd, self.lower, self.upper)  # round-off guard; the limits before it already hold
        cmd = self._check_workspace(cmd)
        self._vel = (cmd - self._prev) / self.dt
        self._prev = cmd
        return cmd.copy()

    def _track(self, t: np.ndarray) -> np.ndarray:
        """The tick when every arm tracks a usable target: the general path with its branches known."""
        clamped = clamp_to_limits(t, self.lower, self.upper)
        self._count("joint_limit", t, clamped)
        step = (clamped - self._last_goal) / self.dt
        gv = np.minimum(np.maximum(step, -self.max_velocity), self.max_velocity)
        if not _all(self._has_last_goal):
            gv = np.where(self._has_last_goal[:, None], gv, 0.0)
            self._has_last_goal[:] = True
        self._goal_velocity = gv
        self._last_goal = clamped
        return self._send(self._limit(clamped, None))

    def _start(self, current: np.ndarray) -> None:
        """Arms without a previous command start exactly where the robot is."""
        fresh = ~self._has_prev
        if not np.isfinite(current[fresh]).all():
            raise SafetyError(f"safety layer: cannot start, the robot reports non-finite joint angles {current[fresh]}")
        self._prev[fresh] = clamp_to_limits(current[fresh], self.lower, self.upper)
        self._vel[fresh] = 0.0
        self._has_prev[fresh] = True
        for k in np.flatnonzero(fresh):
            self._prev_box_dist[k] = self._box_dist(self._prev[k], k)
        self._started = True

    def _usable(self, targets) -> np.ndarray | None:
        """Every target as one (arms, n) array if every arm has a finite one of the right shape, else None."""
        for t in targets:
            if t is None:
                return None
        try:
            t = np.asarray(targets, dtype=float)
        except ValueError:  # ragged: the general path names the bad one
            return None
        if t.shape != (self.arms, self.n) or not np.isfinite(t).all():
            return None
        return t

    # ----------------------------------------------------------------------- parts
    def _desired(self, targets, current: np.ndarray):
        """(desired (arms, n), which arms have one, limit-clamped targets, which arms have a usable one this tick)."""
        code = self._code
        t, present = self._targets(targets)
        finite = _all(np.isfinite(t), axis=-1)
        resting = (code == _HOLDING) | (code == _STOPPED)
        self._has_last_goal[resting] = False
        active = ~resting
        ok = active & present & finite
        self._counts[active & ~present, _C["no_target"]] += 1
        self._counts[active & present & ~finite, _C["non_finite"]] += 1
        self._has_last_goal[active & ~ok] = False  # no target velocity across a gap
        desired = self._prev.copy()
        has_desired = ok.copy()
        stopped = (code == _STOPPED) & _all(np.isfinite(current), axis=-1)
        if _any(stopped):  # come to rest at the measured pose (if the robot reports one)
            desired[stopped] = clamp_to_limits(current[stopped], self.lower, self.upper)
            has_desired |= stopped
        if not _any(ok):
            return desired, has_desired, desired, ok
        clamped = clamp_to_limits(np.where(ok[:, None], t, self._prev), self.lower, self.upper)
        self._count("joint_limit", t, clamped, ok)
        had_last = ok & self._has_last_goal
        step = (clamped - self._last_goal) / self.dt
        gv = np.where(had_last[:, None], np.minimum(np.maximum(step, -self.max_velocity), self.max_velocity), 0.0)
        self._goal_velocity[ok] = gv[ok]
        starting = ok & (code == _STARTUP)
        if _any(starting):
            # Close the gap at startup_speed relative to the target, slowing so it arrives without
            # overshoot. Following the target's own motion (capped at startup_speed, so a jumpy target
            # cannot drag the arm) lets start-up end while the operator moves: joints stay under
            # 2 * startup_speed and any target slower than that is caught.
            cap = self._startup_cap
            speed_now = _max(np.abs(clamped - self._last_goal), axis=-1) / self.dt
            self._target_speed[starting] = np.where(had_last, speed_now, 0.0)[starting]
            v_target = np.where(had_last[:, None], np.clip(step, -cap, cap), 0.0)
            base = self._prev + v_target * self.dt
            dist = _max(np.abs(clamped - base), axis=-1)
            speed = np.minimum(self.startup_speed, braking_speed(dist, self._startup_accel, self.dt))
            closing = approach(base, clamped, np.maximum(speed, 1e-9), self.dt)
            desired[starting] = closing[starting]
        tracking = ok & ~starting
        desired[tracking] = clamped[tracking]
        self._last_goal[ok] = clamped[ok]
        self._has_last_goal[ok] = True
        return desired, has_desired, clamped, ok

    def _targets(self, targets) -> tuple[np.ndarray, np.ndarray]:
        """(targets as an (arms, n) array, zero where missing; which arms have one)."""
        B, n = self.arms, self.n
        present = np.fromiter((t is not None for t in targets), bool, count=B)
        if _all(present):
            try:
                t = np.asarray(targets, dtype=float)
            except ValueError:
                t = None
            if t is not None and t.shape == (B, n):
                return t, present
        t = np.zeros((B, n))
        for k in np.flatnonzero(present):
            tk = np.asarray(targets[k], dtype=float)
            if tk.shape != (n,):
                raise SafetyError(f"safety layer: target must have shape ({n},), got {tk.shape}")
            t[k] = tk
        return t, present

    def _approach(self, q: np.ndarray, rows: np.ndarray | None) -> np.ndarray:
        """Head for the target no faster than the speed from which it can still stop on it, plus the target's own speed.

        Without this the acceleration clamp overshoots every target that stops or turns (it notices
        too late), and a target oscillating faster than the arm can turn drives a limit cycle: a UR5e
        at 10 rad/s^2 swung 0.4 rad past its targets on generated motion (floor error 104 mm, 60 s run).
        """
        e = q - self._prev
        gv = self._goal_velocity
        v = gv + np.sign(e) * self._brake(np.abs(e))
        capped = np.minimum(np.maximum(v, -self.max_velocity), self.max_velocity)
        self._count("velocity", v, capped, rows)  # the velocity limit acts here now; limit_velocity below is the backstop
        step = capped * self.dt
        # never step past a target this tick (the braking speed already allows for its motion)
        return self._prev + np.where(np.abs(step) > np.abs(e) + np.abs(gv) * self.dt, e, step)

    def _limit(self, q: np.ndarray, rows: np.ndarray | None) -> np.ndarray:
        """Rate limits for the arms in ``rows`` (None: every arm, all tracking)."""
        prev = self._prev
        if rows is None:
            q = self._approach(q, None)
        else:
            tracking = rows & (self._code == _TRACKING)
            if _any(tracking):
                q = np.where(tracking[:, None], self._approach(q, tracking), q)
        v = limit_velocity(q, prev, self.max_velocity, self.dt)
        self._count("velocity", q, v, rows)
        near = _any((prev > self._upper_far) | (prev < self._lower_far), axis=-1)
        if not _any(near):
            a = limit_acceleration(v, prev, self._vel, self.max_acceleration, self.dt)
        else:
            a = limit_acceleration(v, prev, self._vel, self.max_acceleration, self.dt, self.lower, self.upper)
            if not _all(near):
                a = np.where(near[:, None], a, limit_acceleration(v, prev, self._vel, self.max_acceleration, self.dt))
        self._count("acceleration", v, a, rows)
        s = limit_step(a, prev, self.max_step)
        self._count("step", a, s, rows)
        return s

    def _check_workspace(self, cmd: np.ndarray) -> np.ndarray:
        """Refuse a command whose end effector would leave the box (or get farther outside it)."""
        if self._ees is None:
            return cmd
        lo, hi = self.workspace_min, self.workspace_max
        if self._reach is None:
            ee = np.array([f(q) if f is not None else lo for f, q in zip(self._ees, cmd)], dtype=float)
            inside = _all((ee >= lo) & (ee <= hi), axis=-1)
        else:
            # Inside for certain: the end effector was this far inside at _box_q and cannot have moved farther since.
            moved = np.abs(cmd - self._box_q) @ self._reach
            inside = moved * (1.0 + 1e-9) + 1e-12 < self._box_clear
            if not _all(inside):
                ee = np.tile(lo, (self.arms, 1))
                for k in np.flatnonzero(~inside):
                    f = self._ees[k]
                    if f is not None:
                        ee[k] = f(cmd[k])
                    clear = _min(np.minimum(ee[k] - lo, hi - ee[k]))
                    inside[k] = clear >= 0.0
                    self._box_clear[k] = clear if (inside[k] and f is not None) else -np.inf
                    self._box_q[k] = cmd[k]
        if _all(inside):  # the usual case, without the norms
            self._prev_box_dist[:] = 0.0
            return cmd
        for k in range(self.arms):
            d = 0.0 if inside[k] else box_distance(ee[k], self.workspace_min, self.workspace_max)
            if d <= self._prev_box_dist[k] + 1e-9:
                self._prev_box_dist[k] = d
                continue
            self._counts[k, _C["workspace"]] += 1
            slid = self._slide(k, cmd[k])
            if slid is not None:
                self._prev_box_dist[k] = self._box_dist(slid, k)
                cmd[k] = slid
                continue
            held = clamp_to_limits(brake(self._prev[k], self._vel[k], self.max_acceleration, self.dt), self.lower, self.upper)
            dh = self._box_dist(held, k)
            if dh <= self._prev_box_dist[k] + 1e-9:
                self._prev_box_dist[k] = dh
                cmd[k] = held
            else:
                cmd[k] = self._prev[k]  # even braking would leave the box: stop dead at the last safe command
        return cmd

    def _slide(self, k: int, cmd: np.ndarray) -> np.ndarray | None:
        """Arm ``k``'s refused step with its push through the box's faces taken out, or None where that does not help.

        A step refused at a face is usually not aimed out of the box: the straight joint-space line to a target
        inside it bulges out on the way. Holding there holds forever (each tick's step is refused again) while the
        operator moves on. Instead the step's end-effector motion through each face the arm is at is cancelled
        (least-norm in joint space, through a finite-difference Jacobian, with a 0.1 mm pull inward), the result
        kept within the rate and joint limits, and accepted only if it obeys the same rule: no farther outside.
        """
        f = self._ees[k] if self._ees is not None else None
        if f is None:
            return None
        prev = self._prev[k]
        step = cmd - prev
        p0 = np.asarray(f(prev), dtype=float)
        h = 1e-5
        jac = np.stack([(np.asarray(f(prev + h * e), dtype=float) - p0) / h for e in np.eye(self.n)], axis=1)  # (3, n)
        move = jac @ step
        lo, hi = self.workspace_min, self.workspace_max
        near = 1e-3  # m: at a face
        out = np.concatenate([(p0 >= hi - near) & (move > 0), (p0 <= lo + near) & (move < 0)])
        if not _any(out):
            return None
        normals = np.concatenate([np.eye(3), -np.eye(3)])[out]  # outward, one row per face pushed through
        a = normals @ jac
        excess = a @ step + 1e-4  # what the step moves outward, plus the pull inward
        slid = step - np.linalg.pinv(a) @ excess
        # the same rate limits as every command (velocity, acceleration with its braking cap at the joint limits, step)
        q = limit_velocity(prev + slid, prev, self.max_velocity, self.dt)
        q = limit_acceleration(q, prev, self._vel[k], self.max_acceleration, self.dt, self.lower, self.upper)
        q = clamp_to_limits(limit_step(q, prev, self.max_step), self.lower, self.upper)
        return q if self._box_dist(q, k) <= self._prev_box_dist[k] + 1e-9 else None

    def _box_dist(self, q: np.ndarray, arm: int = 0) -> float:
        if self._ees is None or self._ees[arm] is None:
            return 0.0
        return box_distance(np.asarray(self._ees[arm](q), dtype=float), self.workspace_min, self.workspace_max)

    def _update_states(self, age: np.ndarray, now: float) -> None:
        st = self._code
        if (age if isinstance(age, float) else _max(age)) <= self.hold_after_s and not _any(st >= _HOLDING):
            return  # fresh data and nobody resting: no state changes
        age = np.full(self.arms, age) if isinstance(age, float) else age
        new = st.copy()
        stop = age > self.stop_after_s
        hold = age > self.hold_after_s
        was_stopped = ~stop & (st == _STOPPED)
        restart = was_stopped & ~hold
        new[restart] = _STARTUP
        self._approached[restart] = False  # targets resume only after a smooth re-approach
        rest = ~stop & ~was_stopped
        new[rest & hold] = _HOLDING
        back = rest & ~hold & (st == _HOLDING)
        new[back] = np.where(self._approached[back], _TRACKING, _STARTUP)
        new[stop] = _STOPPED
        changed = new != st
        for k in np.flatnonzero(changed):
            self._set_state(int(k), int(new[k]), now)

    def _set_states(self, arms: np.ndarray, code: int, now: float) -> None:
        for k in np.flatnonzero(arms):
            self._set_state(int(k), code, now)

    def _set_state(self, arm: int, code: int, now: float) -> None:
        self._events[arm].append((float(now), _STATES[int(self._code[arm])].value, _STATES[code].value))
        self._code[arm] = code
        self._startup_since[arm] = np.nan

    def _count(self, key: str, before: np.ndarray, after: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Count the arms (of ``rows``, default all) where a clamp moved a joint."""
        fired = _max(np.abs(after - before), axis=-1) > FIRED_EPS
        if rows is not None:
            fired &= rows
        if _any(fired):
            self._counts[:, _C[key]] += fired


class ArmSafety:
    """One arm of a :class:`SafetyLayer` for several: what a pipeline reports (state, counters, events)."""

    def __init__(self, layer: SafetyLayer, k: int):
        self.layer, self.k = layer, k
        self.dt, self.n = layer.dt, layer.n

    @property
    def state(self) -> SafetyState:
        return self.layer.state_of(self.k)

    @property
    def counters(self) -> dict[str, int]:
        return self.layer.counters_of(self.k)

    @property
    def events(self) -> collections.deque:
        return self.layer._events[self.k]

    @property
    def last_command(self) -> np.ndarray | None:
        return self.layer.last_command_of(self.k)

    def reset(self) -> None:
        self.layer.reset(self.k)
