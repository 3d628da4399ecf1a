"""A position-controlled arm in MuJoCo, headless by default.

Loads ``robots/descriptions/<name>.xml`` (``robots.description``: primitive-geom models shipped with the project,
no downloads). The arm's joints are the hinge joints driven by the model's
position actuators, in actuator order; joint names and limits are read from the
model, so one class serves every shipped arm.
"""

from __future__ import annotations

import functools
import os
import sys
import math
import time
from typing import Any, Sequence

import mujoco
import numpy as np

from robots.description import load_model
from stlie.errors import ConfigError, RobotError


@functools.lru_cache(maxsize=None)
def shared_model(name: str, timestep: float | None = None) -> mujoco.MjModel:
    """The compiled model ``name`` (its physics step set to ``timestep`` s if given), one per process
    and step: every arm of that name and step simulates on it (read-only).

    One copy in the cache instead of one per arm makes a sweep's hundred arms step ~15% faster.
    """
    model = load_model(name)
    if timestep is not None:
        if not (math.isfinite(timestep) and timestep > 0):
            raise ConfigError(f"{name}: physics timestep must be a positive number of seconds, got {timestep}")
        model.opt.timestep = float(timestep)
    return model


def display_available() -> bool:
    """True where a window can be opened (macOS, Windows, or an X11/Wayland display)."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


class MujocoArm:
    """One simulated arm: joint targets in, physics stepped on demand, state out.

    Joint order is actuator order (``joint_names``). All angles in rad, time in s.
    """

    def __init__(self, model_name: str, ee_site: str = "ee_site", timestep: float | None = None) -> None:
        """``timestep``: physics step (s) instead of the model file's."""
        self.model_name = model_name
        if timestep is not None and timestep == self.file_timestep(model_name):
            timestep = None  # the file's own: share its model
        self.model = shared_model(model_name, timestep)  #: shared by every arm of this name and step: never modify it
        self.data = mujoco.MjData(self.model)
        self._dt = float(self.model.opt.timestep)
        self._fk_data = mujoco.MjData(self.model)  # scratch data: fk() never touches the simulation
        m = self.model
        names, qadr, dadr, lo, hi = [], [], [], [], []
        for a in range(m.nu):
            if m.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT:
                raise ConfigError(f"{model_name}: actuator {a} does not drive a joint; MujocoArm needs joint actuators")
            j = int(m.actuator_trnid[a, 0])
            if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
                raise ConfigError(f"{model_name}: joint {m.joint(j).name} is not a hinge")
            names.append(m.joint(j).name)
            qadr.append(int(m.jnt_qposadr[j]))
            dadr.append(int(m.jnt_dofadr[j]))
            limited = bool(m.jnt_limited[j])
            lo.append(m.jnt_range[j, 0] if limited else -np.inf)
            hi.append(m.jnt_range[j, 1] if limited else np.inf)
        self._joint_names = names
        self._qadr = np.array(qadr, dtype=int)
        self._dadr = np.array(dadr, dtype=int)
        self._lower = np.array(lo, dtype=float)
        self._upper = np.array(hi, dtype=float)
        self._site_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, ee_site)
        if self._site_id < 0:
            sites = [m.site(i).name for i in range(m.nsite)]
            raise ConfigError(f"{model_name}: no site named '{ee_site}'; sites in the model: {sites}")
        self._viewer: Any = None
        self._last_sync = 0.0
        self.reset(np.clip(np.zeros(self.n_joints), self._lower, self._upper))

    # ----------------------------------------------------------------- description
    @property
    def joint_names(self) -> list[str]:
        return list(self._joint_names)

    @property
    def n_joints(self) -> int:
        return len(self._joint_names)

    @property
    def lower_limits(self) -> np.ndarray:
        return self._lower.copy()

    @property
    def upper_limits(self) -> np.ndarray:
        return self._upper.copy()

    @staticmethod
    def file_timestep(model_name: str) -> float:
        """The physics step (s) model ``model_name``'s file declares."""
        return float(shared_model(model_name).opt.timestep)

    @property
    def timestep(self) -> float:
        return float(self.model.opt.timestep)

    @property
    def time(self) -> float:
        """Simulated time since the last reset, s."""
        return float(self.data.time)

    # ----------------------------------------------------------------- state
    def _vector(self, q: Sequence[float] | np.ndarray, what: str) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != (self.n_joints,):
            raise RobotError(f"{what} must have shape ({self.n_joints},) for joints {self._joint_names}, got {q.shape}")
        if not np.isfinite(q).all():
            raise RobotError(f"{what} contains NaN or inf: {q}")
        return q

    def reset(self, q: Sequence[float] | np.ndarray) -> None:
        """Place the arm at rest at ``q`` (targets = ``q``) and set simulated time to 0."""
        q = self._vector(q, "reset pose")
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self._qadr] = q
        self.data.ctrl[:] = q
        mujoco.mj_forward(self.model, self.data)

    def addresses(self, joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(qpos, qvel) addresses of the arm joints at indices ``joints``, for reading ``data`` without copies of every joint."""
        return self._qadr[joints], self._dadr[joints]

    def set_targets_at(self, joints: np.ndarray, q: np.ndarray) -> None:
        """Set the targets of the arm joints at indices ``joints`` (actuator i drives joint i); ``q`` already checked."""
        self.data.ctrl[joints] = q

    def set_targets(self, q: Sequence[float] | np.ndarray) -> None:
        """Set the position actuators' targets (rad); MuJoCo clamps them to ctrlrange."""
        self.data.ctrl[:] = self._vector(q, "joint targets")

    @property
    def targets(self) -> np.ndarray:
        return self.data.ctrl.copy()

    @property
    def qpos(self) -> np.ndarray:
        """Arm joint positions, rad."""
        return self.data.qpos[self._qadr].copy()

    @property
    def qvel(self) -> np.ndarray:
        """Arm joint velocities, rad/s."""
        return self.data.qvel[self._dadr].copy()

    # ----------------------------------------------------------------- stepping
    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` timesteps.

        An unstable simulation (NaN or huge positions, velocities or accelerations) is not left to
        run: MuJoCo would reset it to the model's reference pose, time 0, and carry on, so the arm
        would jump. Such a reset shows as time going backwards, or as its warning at the very start.
        """
        d = self.data
        t_end = d.time + n * self._dt
        mujoco.mj_step(self.model, d, nstep=int(n))
        if d.time < t_end - 0.5 * self._dt or (t_end < 2.5 * self._dt and self._reset_warned()):
            raise RobotError(f"{self.model_name}: simulation diverged (non-finite or huge joint state; MuJoCo reset it)")
        if self._viewer is not None:
            self._sync_viewer()

    def _reset_warned(self) -> bool:
        w = self.data.warning
        return any(w[k].number for k in (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQACC))

    def step_until(self, t_sim: float) -> int:
        """Step until simulated time reaches ``t_sim`` (to the nearest timestep); returns steps taken."""
        n = math.floor((t_sim - self.data.time) / self._dt + 0.5)
        if n > 0:
            self.step(n)
            return n
        return 0

    # ----------------------------------------------------------------- kinematics
    def ee_position(self) -> np.ndarray:
        """End-effector site position in the world (= robot base) frame, m."""
        return self.data.site_xpos[self._site_id].copy()

    def ee_pose(self) -> np.ndarray:
        """End-effector pose as a 4x4 homogeneous transform, world <- ee_site."""
        return self._pose(self.data)

    def _pose(self, data: mujoco.MjData) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = data.site_xmat[self._site_id].reshape(3, 3)
        T[:3, 3] = data.site_xpos[self._site_id]
        return T

    def _scratch_kinematics(self, q: Sequence[float] | np.ndarray) -> mujoco.MjData:
        self._fk_data.qpos[:] = self.data.qpos  # other joints (if any) as in the simulation
        self._fk_data.qpos[self._qadr] = self._vector(q, "fk joint angles")
        mujoco.mj_kinematics(self.model, self._fk_data)
        return self._fk_data

    def fk_pose(self, q: Sequence[float] | np.ndarray) -> np.ndarray:
        """End-effector pose (4x4) at joint angles ``q``, computed on scratch data."""
        return self._pose(self._scratch_kinematics(q))

    def fk(self, q: Sequence[float] | np.ndarray) -> np.ndarray:
        """End-effector position (3,) at joint angles ``q``; the simulation is not disturbed."""
        return self._scratch_kinematics(q).site_xpos[self._site_id].copy()

    # ----------------------------------------------------------------- viewer
    def open_viewer(self) -> Any:
        """Open MuJoCo's passive viewer on this simulation (needs a display)."""
        if not display_available():
            raise RobotError(
                "cannot open the MuJoCo viewer: no display (DISPLAY/WAYLAND_DISPLAY unset); "
                "run headless (the default) or from a desktop session"
            )
        import mujoco.viewer  # imported here: pulls in GLFW, which headless runs never need

        if self._viewer is None:
            self._viewer = mujoco.viewer.launch_passive(self.model, self.data)
        return self._viewer

    def _sync_viewer(self) -> None:
        if self._viewer is None:
            return
        now = time.monotonic()
        if now - self._last_sync >= 1.0 / 60.0:  # redraw at screen rate, not physics rate
            if self._viewer.is_running():
                self._viewer.sync()
            self._last_sync = now

    def close(self) -> None:
        """Close the viewer if one is open."""
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
