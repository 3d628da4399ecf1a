"""SimRobot: the Robot protocol on a MuJoCo arm (the default backend, used in CI).

Real time: each ``read_state``/``command_positions`` first advances the physics to
the wall-clock time since ``connect`` (``time.monotonic``), so a 200 Hz control
loop drives the simulated arm in real time with no thread. ``realtime=False``
instead advances exactly one control period per command: fast and deterministic.
"""

from __future__ import annotations

import math
import operator
import time
from typing import Callable, Sequence

import numpy as np

from robots.config import RobotConfig
from robots.robot import JointState, RobotBase, RobotGroup
from sim.mujoco_arm import MujocoArm
from stlie.errors import ConfigError, RobotError, SafetyError

#: Commands may exceed a limit by this much (rad) before they are refused: float round-off only.
LIMIT_TOLERANCE = 1e-9


def physics_step(period: float, longest: float) -> float:
    """The longest physics step (s) no longer than ``longest`` that divides the control ``period`` into whole steps.

    A non-real-time arm advances one period per command, so a step that does not divide it
    would drift against the clock (2 ms steps on a 5 ms period: a millisecond a command).
    """
    return period / max(1, math.ceil(period / longest - 1e-9))


def _as_slice(idx: np.ndarray) -> slice | np.ndarray:
    """``idx`` as the equal slice where it is a contiguous ascending run, else unchanged."""
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx


class SimRobot(RobotBase):
    """A simulated position-controlled arm built from a :class:`RobotConfig` (``type: sim``)."""

    def __init__(
        self,
        config: RobotConfig,
        *,
        realtime: bool = True,
        initial_pose: Sequence[float] | np.ndarray | None = None,
        viewer: bool = False,
        clock: Callable[[], float] = time.monotonic,
        model: str | None = None,
        response_tau: float = 0.0,
    ) -> None:
        """
        Args:
            config: robot description; ``config.model`` names the MJCF in robots/descriptions.
            realtime: advance physics to wall-clock time (True) or one control period per command.
            initial_pose: pose set on connect instead of ``config.home`` (rad, config joint order).
            viewer: open MuJoCo's passive viewer on connect (needs a display).
            clock: monotonic time source in s (tests may pass a fake clock).
            model: MJCF name overriding ``config.model``.
            response_tau: time constant (s) of a first-order filter on the commands, as a UR
                controller's servoJ lookahead smooths them (0: none, the targets act at once).
        """
        self.config = config
        self.realtime = bool(realtime)
        self._clock = clock
        self._want_viewer = viewer
        name = model or config.model
        # The model file's step is the longest it is stable and accurate at (2 ms for the shipped arms):
        # shortened to divide the control period, one or a few steps a command.
        longest = MujocoArm.file_timestep(name)
        self.arm = MujocoArm(name, ee_site=config.retarget.ee_site, timestep=physics_step(1.0 / config.control_rate_hz, longest))
        model_joints = self.arm.joint_names
        missing = [j for j in config.joint_names if j not in model_joints]
        if missing:
            raise ConfigError(
                f"robot '{config.name}': joints {missing} are not in MuJoCo model '{self.arm.model_name}' "
                f"(its joints: {model_joints})"
            )
        self._idx = np.array([model_joints.index(j) for j in config.joint_names], dtype=int)
        self._qadr, self._dadr = self.arm.addresses(self._idx)
        # Read through slices where the joints are contiguous (every shipped arm): a slice's copy is cheaper than a gather.
        self._qat, self._dat, self._cat = _as_slice(self._qadr), _as_slice(self._dadr), _as_slice(self._idx)
        # Views of the arm's joint positions and targets in its MjData (which lives as long as the arm; reset
        # writes into it), for the group's per-tick reads and writes; None where the joints are not contiguous.
        data = self.arm.data
        self._q_view = data.qpos[self._qat] if isinstance(self._qat, slice) else None
        self._ctrl_view = data.ctrl[self._cat] if isinstance(self._cat, slice) else None
        self._lower = np.asarray(config.lower_limits, dtype=float)
        self._upper = np.asarray(config.upper_limits, dtype=float)
        self._lower_ok, self._upper_ok = self._lower - LIMIT_TOLERANCE, self._upper + LIMIT_TOLERANCE
        # As Python floats: six comparisons in Python beat three NumPy calls on a 6-vector, every tick of every arm.
        self._lower_list, self._upper_list = self._lower_ok.tolist(), self._upper_ok.tolist()
        self._n = len(config.joint_names)
        mlo, mhi = self.arm.lower_limits[self._idx], self.arm.upper_limits[self._idx]
        tol = 1e-5  # YAML rounding of pi and friends
        bad = [j for j, lo, hi, a, b in zip(config.joint_names, self._lower, self._upper, mlo, mhi) if lo < a - tol or hi > b + tol]
        if bad:
            raise ConfigError(f"robot '{config.name}': limits of {bad} exceed the MuJoCo model's joint ranges; tighten them")
        home = np.asarray(config.home if initial_pose is None else initial_pose, dtype=float)
        if home.shape != (len(config.joint_names),) or not np.all(np.isfinite(home)):
            raise ConfigError(f"robot '{config.name}': initial pose must be {len(config.joint_names)} finite angles, got {home}")
        self._start = home
        self._period = 1.0 / config.control_rate_hz
        self._t0 = 0.0
        self._advanced_to: float | None = None  #: the clock reading the physics was last advanced to
        self._connected = False
        self.response_tau = float(response_tau)
        self._filtered: np.ndarray | None = None
        self._filtered_t = 0.0

    # ------------------------------------------------------------------ protocol
    @property
    def connected(self) -> bool:
        return self._connected

    @property
    def sim_time(self) -> float:
        """Simulated seconds since connect."""
        return self.arm.time

    def connect(self) -> None:
        """Place the arm at rest at the start pose; time starts now."""
        full = self.arm.qpos
        full[self._idx] = self._start
        self.arm.reset(np.clip(full, self.arm.lower_limits, self.arm.upper_limits))
        self._filtered = None
        self._t0 = self._clock()
        self._advanced_to = None
        self._connected = True
        if self._want_viewer:
            self.arm.open_viewer()

    def read_state(self) -> JointState:
        self._advance()
        # Without real time the reading is stamped on the simulated clock, so stamps stay consistent with motion.
        stamp = self._advanced_to if self.realtime else self._t0 + self.arm.time
        data = self.arm.data
        return JointState(position=data.qpos[self._qat].copy(), velocity=data.qvel[self._dat].copy(), timestamp=stamp)

    def command_positions(self, q: np.ndarray) -> np.ndarray:
        """Set joint targets (rad). Refuses non-finite or out-of-limit targets with :class:`SafetyError`."""
        self._advance()  # in real time, the previous target acted until now
        q = self.check_command(q)
        if self.realtime:
            self._set(q)
        else:
            self._set(q)
            self.arm.step_until(self.arm.time + self._period)
        return q.copy()

    def disconnect(self) -> None:
        self.arm.close()
        self._connected = False

    # ------------------------------------------------------------------ helpers
    def check_command(self, q: np.ndarray) -> np.ndarray:
        """The second line of defence: the safety layer must already have clamped ``q``."""
        q = np.asarray(q, dtype=float)
        n = self._n
        if q.shape != (n,):
            raise SafetyError(f"robot '{self.config.name}': command must have shape ({n},), got {q.shape}")
        v = q.tolist()
        if all(map(operator.le, self._lower_list, v)) and all(map(operator.le, v, self._upper_list)):
            return q  # the usual case (NaN fails every comparison, so it is diagnosed below)
        if not np.isfinite(q).all():
            raise SafetyError(f"robot '{self.config.name}': refusing non-finite command {q}")
        over = np.flatnonzero((q < self._lower_ok) | (q > self._upper_ok))
        if over.size:
            j = int(over[0])
            raise SafetyError(
                f"robot '{self.config.name}': command {q[j]:.6g} rad for joint '{self.config.joint_names[j]}' is outside "
                f"[{self._lower[j]:.6g}, {self._upper[j]:.6g}]; the safety layer should have clamped it"
            )
        return q

    def ee_position(self) -> np.ndarray:
        """End-effector position now (m, base frame)."""
        return self.arm.ee_position()

    def _set(self, q: np.ndarray) -> None:
        if self.response_tau > 0:
            now = self.arm.time
            f = self._filtered
            if f is None:
                f = self._filtered = self.arm.qpos[self._idx]
            a = 1.0 - math.exp(-max(now - self._filtered_t, self._period) / self.response_tau)
            f += a * (q - f)  # in place: ``f`` is this filter's own array
            self._filtered_t, q = now, f
        self.arm.set_targets_at(self._idx, q)

    def _advance(self) -> None:
        """The connection check and, in real time, the physics advanced to the clock."""
        if not self._connected:
            self._require_connected()
        if self.realtime:
            now = self._clock()
            if now != self._advanced_to:  # a command right after a reading finds the physics already there
                self._advanced_to = now
                self.arm.step_until(now - self._t0)

    def _require_connected(self) -> None:
        if not self._connected:
            raise RobotError(f"robot '{self.config.name}' is not connected; call connect() or use it as a context manager")


class SimRobotGroup(RobotGroup):
    """Simulated arms read and commanded together: each arm's own arithmetic, the per-arm NumPy calls done once for all.

    A sweep drives a hundred arms at 500 Hz, where a call on a 6-vector costs as much as one on
    all of them: the limit check and the servoJ filter run on (arms, n) arrays here. The filter
    state stays each robot's (``_filtered`` is a row of this group's array), so a robot's own
    ``command_positions`` between group commands continues it exactly.
    """

    def __init__(self, robots) -> None:
        super().__init__(robots)
        rs = self.robots
        self._lo = np.stack([r._lower_ok for r in rs])
        self._hi = np.stack([r._upper_ok for r in rs])
        taus = {r.response_tau for r in rs}
        self._tau = taus.pop() if len(taus) == 1 else None  #: one filter constant for all (else each robot filters itself)
        self._filtered = np.zeros(self._lo.shape)

    def read_positions(self, out: np.ndarray) -> None:
        for k, r in enumerate(self.robots):
            r._advance()
            q = r._q_view
            out[k] = r.arm.data.qpos[r._qat] if q is None else q

    def command(self, cmds: np.ndarray) -> None:
        cmds = np.asarray(cmds, dtype=float)
        if cmds.shape != self._lo.shape or not ((cmds >= self._lo) & (cmds <= self._hi)).all():
            if cmds.ndim != 2 or len(cmds) != len(self.robots):
                raise SafetyError(f"commands for {len(self.robots)} arms must have shape {self._lo.shape}, got {cmds.shape}")
            for k, r in enumerate(self.robots):
                r.check_command(cmds[k])  # raises the robot's own error naming the joint
        rs, tau = self.robots, self._tau
        if tau is None:  # arms with different filters: each filters its own
            for k, r in enumerate(rs):
                r._advance()
                r._set(cmds[k])
        elif tau > 0:
            F, a = self._filtered, []
            for k, r in enumerate(rs):
                r._advance()  # the previous target acted until now
                now = r.arm.data.time
                if r._filtered is None or r._filtered.base is not F:
                    # the filter's state, from the arm where it starts, else from where the robot kept it
                    # (its own array or another group's: the arm went on under another group for a while)
                    F[k] = r.arm.qpos[r._idx] if r._filtered is None else r._filtered
                    r._filtered = F[k]  # a view: the robot's own filter state
                a.append(1.0 - math.exp(-max(now - r._filtered_t, r._period) / tau))
                r._filtered_t = now
            F += np.asarray(a)[:, None] * (cmds - F)
            cmds = F
        else:
            for r in rs:
                r._advance()
        for k, r in enumerate(rs):
            if tau is not None:
                c = r._ctrl_view
                if c is None:
                    r.arm.data.ctrl[r._cat] = cmds[k]
                else:
                    c[:] = cmds[k]
            if not r.realtime:
                r.arm.step_until(r.arm.data.time + r._period)


SimRobot.Group = SimRobotGroup
