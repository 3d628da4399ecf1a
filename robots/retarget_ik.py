"""IK retargeting: the operator's wrist position drives the robot's end effector.

The wrist relative to the shoulder, minus the configured neutral offset, is
scaled (``workspace_scale``) about ``workspace_center`` in the robot base frame
(assumed aligned with the operator torso frame: x forward, y left, z up),
clamped to the workspace box, then solved by differential IK with mink on the
robot's MuJoCo model: a FrameTask on ``ee_site``, a PostureTask toward the home
pose for regularisation, and a ConfigurationLimit holding the joint limits (the
model's ranges tightened to the config's). Each call warm-starts from the
previous solution and runs a few QP iterations (daqp), so a 200 Hz stream
converges over a few ticks and consecutive solutions stay close. Each iteration solves the QP
``mink.solve_ik`` would build (mink's frame task; the posture and limit terms, diagonal and box
for hinge joints, added directly; DAQP with simple bounds): the same step at a third of the cost.
Without orientation, a target near the end effector (the usual streaming case) takes a
position-only step instead (world position error, MuJoCo's site Jacobian): a third of the cost
again.

With ``retarget.orientation`` and a hand keypoint, the hand frame's rotation
away from the neutral hand frame (hand pointing forward, elbow plane vertical)
is applied to the home end-effector orientation and tracked as well.
"""

from __future__ import annotations

import math
from typing import Mapping

import daqp
import mink
import mujoco
import numpy as np

from robots.config import RobotConfig
from robots.retarget_jointmap import elbow_axis, shoulder_frame, unit, validate_keypoints
from robots.description import load_model
from stlie.errors import ConfigError, PoseError

_MIRROR = np.array([1.0, -1.0, 1.0])


def hand_rotation(kp: Mapping[str, np.ndarray], fallback_axis: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Operator hand frame (3x3, torso frame) and the elbow axis used to build it.

    x = wrist->hand, y = minus the elbow flexion axis made orthogonal to x; identity in the neutral pose.
    """
    u = unit(kp["elbow"] - kp["shoulder"], "upper arm (shoulder->elbow)")
    f = unit(kp["wrist"] - kp["elbow"], "forearm (elbow->wrist)")
    x = unit(kp["hand"] - kp["wrist"], "hand (wrist->hand)")
    n = np.cross(u, f)
    if np.linalg.norm(n) > np.sin(np.deg2rad(10.0)) or fallback_axis is None:
        flex = float(np.arctan2(u[0], -u[2]))
        abd = float(np.arctan2(-u[1], np.hypot(u[0], u[2])))
        e = elbow_axis(u, f, shoulder_frame(flex, abd), 0.0)
    else:
        e = fallback_axis
    y = -(e - (e @ x) * x)
    y = unit(y, "hand frame (hand along the elbow axis)")
    return np.column_stack([x, y, np.cross(x, y)]), e


class IKRetargeter:
    """Wrist position (and optionally hand orientation) -> joint targets by mink IK."""

    def __init__(
        self,
        config: RobotConfig,
        *,
        iterations: int = 3,
        cold_iterations: int = 60,
        tolerance: float = 5e-4,
        posture_cost: float = 1e-2,
        orientation_cost: float = 0.5,
        damping: float = 1e-5,
        solver: str = "daqp",
        near: float = 0.05,
    ) -> None:
        """
        Args:
            config: robot; uses ``model``, ``joint_names``, limits, ``home`` and ``retarget``.
            iterations: QP iterations per call when warm (previous solution as the start).
            cold_iterations: iterations for the first call after construction or reset.
            tolerance: stop iterating once the position error is below this (m). The posture task
                holds a warm solve ~0.2 mm off its target (measured), so a tighter one runs every
                solve to ``iterations``; 0.5 mm is far below what the hand can feel.
            posture_cost: weight of the pull toward ``home`` (per rad, against 1 per m of position).
            orientation_cost: weight of orientation error (per rad) when orientation is tracked.
            damping: Levenberg-Marquardt damping of the QP.
            solver: qpsolvers backend.
            near: without orientation, a target closer than this to the end effector (m) is solved
                by the position-only step (:meth:`_position_step`, a third of the cost); farther
                ones by mink's frame task, which recovers from large jumps where the position step
                can fold the arm (measured on random jumps of 0.3 m: 2.8 mm mean error after a warm
                solve either way with this switch, 267 mm with the position step alone).
        """
        if not config.model:
            raise ConfigError(f"robot '{config.name}': IK retargeting needs 'model:' (a MuJoCo model in robots/descriptions)")
        r = config.retarget
        for key in ("workspace_center", "workspace_min", "workspace_max", "neutral_offset"):
            if len(getattr(r, key)) != 3:
                raise ConfigError(f"robot '{config.name}': retarget.{key} needs 3 values (x, y, z in m)")
        self.config = config
        self.side = r.arm
        self.center = np.asarray(r.workspace_center, dtype=float)
        self.box_min = np.asarray(r.workspace_min, dtype=float)
        self.box_max = np.asarray(r.workspace_max, dtype=float)
        if np.any(self.box_min >= self.box_max):
            raise ConfigError(f"robot '{config.name}': retarget.workspace_min must be below workspace_max on every axis")
        self.neutral = np.asarray(r.neutral_offset, dtype=float)
        self.scale = float(r.workspace_scale)
        self.track_orientation = bool(r.orientation)
        self.iterations, self.cold_iterations, self.tolerance = int(iterations), int(cold_iterations), float(tolerance)
        self.solver, self.damping, self.near = solver, float(damping), float(near)
        self._orientation_cost = float(orientation_cost)

        model = load_model(config.model)
        self._qadr = []
        for name, lo, hi in zip(config.joint_names, config.lower_limits, config.upper_limits):
            j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
            if j < 0:
                raise ConfigError(f"robot '{config.name}': joint '{name}' is not in MuJoCo model '{config.model}'")
            # The IK's ConfigurationLimit then also holds the (possibly tighter) config limits.
            model.jnt_range[j] = (max(lo, model.jnt_range[j, 0]), min(hi, model.jnt_range[j, 1]))
            self._qadr.append(int(model.jnt_qposadr[j]))
        self._qadr = np.asarray(self._qadr, dtype=int)
        self.model = model
        self.lower = np.asarray(config.lower_limits, dtype=float)
        self.upper = np.asarray(config.upper_limits, dtype=float)
        self.home = np.asarray(config.home, dtype=float)
        self._q_home = model.qpos0.copy()
        self._q_home[self._qadr] = self.home
        self.configuration = mink.Configuration(model, self._q_home)
        self.frame_task = mink.FrameTask(r.ee_site, "site", position_cost=1.0, orientation_cost=0.0)
        self.posture_task = mink.PostureTask(model, cost=posture_cost)
        self.posture_task.set_target(self._q_home)
        self.tasks = [self.frame_task, self.posture_task]
        self._site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, r.ee_site)
        if self._site < 0:
            raise ConfigError(f"robot '{config.name}': MuJoCo model '{config.model}' has no site '{r.ee_site}'")
        self.limits = [mink.ConfigurationLimit(model)]
        self._direct = self._direct_qp_possible()
        self._no_rows = np.zeros((0, model.nv))
        self._sense = np.zeros(model.nv, dtype=np.intc)
        self._jac = np.zeros((3, model.nv))  #: the end-effector site's position Jacobian (scratch)
        self._fk_data = mujoco.MjData(model)
        home_pose = self.configuration.get_transform_frame_to_world(r.ee_site, "site")
        self.home_rotation = home_pose.rotation().as_matrix()
        self._home_so3 = mink.SO3.from_matrix(self.home_rotation)
        self._cost_set = 0.0  # the frame task was built with orientation_cost=0
        self.home_position = home_pose.translation().copy()
        self.reset()

    def reset(self, q: np.ndarray | None = None) -> None:
        """Restart from ``q`` (default home); the next call runs ``cold_iterations``."""
        q_full = self._q_home.copy()
        if q is not None:
            q_full[self._qadr] = np.clip(np.asarray(q, dtype=float), self.lower, self.upper)
        self.configuration.update(q_full)
        self._cold = True
        self.failures = 0
        self._axis: np.ndarray | None = None
        self.last_target: np.ndarray | None = None
        self.last_error = float("nan")
        self.last_iterations = 0

    # ------------------------------------------------------------------ mapping
    def hand_target(self, keypoints: Mapping[str, object], side: str | None = None) -> np.ndarray:
        """End-effector target position (m, robot base frame), clamped to the workspace box."""
        side = side or self.side
        kp = validate_keypoints(keypoints, side)
        neutral = self.neutral * _MIRROR if side == "left" else self.neutral
        offset = kp["wrist"] - kp["shoulder"] - neutral
        return np.minimum(np.maximum(self.center + self.scale * offset, self.box_min), self.box_max)  # np.clip costs twice as much

    def hand_target_rotation(self, keypoints: Mapping[str, object], side: str | None = None) -> np.ndarray | None:
        """End-effector target rotation (3x3), or None without a hand keypoint."""
        kp = validate_keypoints(keypoints, side or self.side)
        if "hand" not in kp:
            return None
        try:
            R_hand, self._axis = hand_rotation(kp, self._axis)
        except PoseError:
            return None  # hand on the wrist or along the elbow axis: orientation undefined this frame
        return R_hand @ self.home_rotation

    # ------------------------------------------------------------------ solving
    def solve(self, position: np.ndarray, rotation: np.ndarray | None = None) -> np.ndarray:
        """Joint angles (config order) putting ee_site at ``position`` (and ``rotation`` if given)."""
        position = np.asarray(position, dtype=float)
        if position.shape != (3,) or (not math.isfinite(sum(position.tolist())) and not np.all(np.isfinite(position))):
            raise PoseError(f"IK target position must be 3 finite numbers (m), got {position}")
        # Near the target, the cheap position step; a far one (a jump) takes mink's frame-task step, which
        # stays robust there where the position step, from a distant start, can wind the arm into a fold.
        conf = self.configuration
        site_x = conf.data.site_xpos[self._site]  # a view: follows every update
        target = position.tolist()
        positional = rotation is None and self._direct and math.dist(site_x.tolist(), target) < self.near
        if not positional:
            cost = self._orientation_cost if rotation is not None else 0.0
            if cost != self._cost_set:  # mink rebuilds the task's weights on every set: only when it changes
                self.frame_task.set_orientation_cost(cost)
                self._cost_set = cost
            R = self._home_so3 if rotation is None else mink.SO3.from_matrix(np.asarray(rotation, dtype=float))
            self.frame_task.set_target(mink.SE3.from_rotation_and_translation(R, position))
        iters = self.cold_iterations if self._cold else self.iterations
        err = float("nan")
        done = 0
        for done in range(1, iters + 1):
            # dt only scales the returned velocity: each iteration is one full Gauss-Newton step.
            vel = self._position_step(position) if positional else self._step()
            if vel is None:
                self.failures += 1  # keep the last solution rather than move on a failed QP
                break
            conf.integrate_inplace(vel, 1.0)
            err = math.dist(site_x.tolist(), target)
            if err < self.tolerance and rotation is None:
                break
        self._cold = False
        self.last_error, self.last_iterations = err, done
        return np.minimum(np.maximum(conf.data.qpos[self._qadr], self.lower), self.upper)

    def _direct_qp_possible(self) -> bool:
        """Whether :meth:`_step` may build mink's QP itself: hinge/slide joints only, every task term as assumed."""
        m = self.model
        return (self.solver == "daqp" and m.nq == m.nv and m.neq == 0 and self.frame_task.lm_damping == 0.0
                and self.posture_task.lm_damping == 0.0 and self.frame_task.gain == 1.0 and self.posture_task.gain == 1.0)

    def _step(self) -> np.ndarray | None:
        """One Gauss-Newton step (joint displacement, rad) of the QP ``mink.solve_ik`` builds; None if it has no solution.

        mink assembles it in Python at ~0.15-0.3 ms a call, most of a sweep's IK time. For an arm of
        hinge joints the posture task and the joint limits are plain diagonal and box terms, so they
        are added here directly; the frame task (its SE(3) error and Jacobian) stays mink's, and the
        bounds go to DAQP as simple bounds. The same problem, the same solver: ``tests/test_retarget.py``
        checks the step against ``mink.solve_ik``.
        """
        conf = self.configuration
        if not self._direct:
            try:
                return mink.solve_ik(conf, self.tasks, 1.0, self.solver, damping=self.damping, limits=self.limits)
            except mink.NoSolutionFound:
                return None
        Jf, ef, _ = self.frame_task.compute_qp_residual(conf)
        return self._least_squares_step(Jf, ef)

    def _least_squares_step(self, J: np.ndarray, e: np.ndarray) -> np.ndarray | None:
        """argmin |J dq - e|^2 + w^2 |q + dq - home|^2 + damping |dq|^2 within the joint limits (DAQP); None if it fails."""
        q = self.configuration.data.qpos
        w = self.posture_task.cost
        H = J.T @ J
        H.flat[:: len(q) + 1] += w * w + self.damping
        c = w * w * (q - self.posture_task.target_q) - e @ J  # posture: weighted Jacobian w*I, weighted error -w*(q - home)
        # dq within gain * (limit - q), as ConfigurationLimit (an unlimited joint's limit is mjMAXVAL: no bound)
        lim = self.limits[0]
        x, _, exitflag, _ = daqp.solve(H, c, self._no_rows, lim.gain * (lim.upper - q), lim.gain * (lim.lower - q), self._sense)
        return x if exitflag > 0 else None

    def _position_step(self, position: np.ndarray) -> np.ndarray | None:
        """One Gauss-Newton step toward the end-effector ``position`` alone (orientation free); None if the QP has no solution.

        The residual is the world-frame position error with MuJoCo's site Jacobian, the textbook
        problem: mink's frame task with a zero orientation weight measures position in the SE(3)
        log of the full pose instead, which mixes the (untracked) rotation into the position rows.
        The same posture, damping and limit terms as :meth:`_step`, at a third of its cost.
        """
        d = self.configuration.data
        mujoco.mj_jacSite(self.model, d, self._jac, None, self._site)
        return self._least_squares_step(self._jac, position - d.site_xpos[self._site])

    def retarget(self, keypoints: Mapping[str, object], side: str | None = None) -> np.ndarray:
        """Joint targets (rad, config joint order) for one arm's keypoints."""
        target = self.hand_target(keypoints, side)
        rotation = self.hand_target_rotation(keypoints, side) if self.track_orientation else None
        self.last_target = target
        return self.solve(target, rotation)

    def ee_position(self, q: np.ndarray) -> np.ndarray:
        """Forward kinematics of the IK model (m): q in config order, other joints at home."""
        data = self._fk_data
        data.qpos[:] = self._q_home
        data.qpos[self._qadr] = q
        mujoco.mj_kinematics(self.model, data)
        return data.site_xpos[self._site].copy()
