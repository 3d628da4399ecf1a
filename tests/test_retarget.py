"""Retargeting: anatomical angles (golden poses), joint maps, and mink IK on the shipped arms."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robots.config import load_robot_config
from robots.retarget import make_retargeter
from robots.retarget_ik import IKRetargeter, hand_rotation
from robots.retarget_jointmap import JointMapRetargeter, anatomical_angles
from sim.mujoco_arm import MujocoArm
from stlie.errors import ConfigError, PoseError

RS = np.array([0.0, -0.18, 0.0])  # right shoulder in the torso frame (y is the operator's left)
UPPER, FORE = 0.28, 0.26


def right_arm(upper_dir, fore_dir, hand_dir=None) -> dict:
    u, f = np.asarray(upper_dir, float), np.asarray(fore_dir, float)
    elbow = RS + UPPER * u / np.linalg.norm(u)
    wrist = elbow + FORE * f / np.linalg.norm(f)
    kp = {"shoulder": RS, "elbow": elbow, "wrist": wrist}
    if hand_dir is not None:
        kp["hand"] = wrist + 0.08 * np.asarray(hand_dir, float) / np.linalg.norm(hand_dir)
    return kp


def mirror(kp: dict) -> dict:
    return {k: v * np.array([1.0, -1.0, 1.0]) for k, v in kp.items()}


DOWN, FWD, UP, RIGHT, LEFT = (0, 0, -1), (1, 0, 0), (0, 0, 1), (0, -1, 0), (0, 1, 0)


# ----------------------------------------------------------------------------- anatomical angles
@pytest.mark.parametrize(
    "kp, expected",
    [
        (right_arm(DOWN, DOWN), dict(shoulder_flexion=0, shoulder_abduction=0, elbow_flexion=0, wrist_flexion=0)),
        (right_arm(DOWN, FWD), dict(shoulder_flexion=0, elbow_flexion=np.pi / 2, shoulder_rotation=0)),
        (right_arm(FWD, FWD), dict(shoulder_flexion=np.pi / 2, shoulder_abduction=0, elbow_flexion=0)),
        (right_arm(UP, UP), dict(shoulder_flexion=np.pi, elbow_flexion=0)),
        (right_arm(RIGHT, RIGHT), dict(shoulder_abduction=np.pi / 2, elbow_flexion=0)),
        (right_arm((1, -1, 0), (1, -1, 0)), dict(shoulder_flexion=np.pi / 2, shoulder_abduction=np.pi / 4)),
        (right_arm(DOWN, LEFT), dict(elbow_flexion=np.pi / 2, shoulder_rotation=np.pi / 2)),  # internal: toward the belly
        (right_arm(DOWN, RIGHT), dict(shoulder_rotation=-np.pi / 2)),
        (right_arm(FWD, UP), dict(shoulder_flexion=np.pi / 2, elbow_flexion=np.pi / 2, shoulder_rotation=0)),
        (right_arm(DOWN, FWD, hand_dir=UP), dict(wrist_flexion=np.pi / 2)),  # curls toward the biceps
        (right_arm(DOWN, FWD, hand_dir=(1, 0, -1)), dict(wrist_flexion=-np.pi / 4)),
        (right_arm(DOWN, FWD, hand_dir=FWD), dict(wrist_flexion=0)),
    ],
)
def test_golden_poses(kp: dict, expected: dict) -> None:
    got = anatomical_angles(kp, "right")
    for name, value in expected.items():
        assert got[name] == pytest.approx(value, abs=1e-9), name


def test_left_arm_is_mirrored() -> None:
    rng = np.random.default_rng(5)
    for _ in range(20):
        kp = right_arm(rng.normal(size=3), rng.normal(size=3), rng.normal(size=3))
        left = mirror(kp)
        right = anatomical_angles(kp, "right")
        mirrored = anatomical_angles(left, "left")
        for name in right:
            assert mirrored[name] == pytest.approx(right[name], abs=1e-9)
    # Left arm out to the operator's left is abduction, forearm toward the belly is internal rotation.
    assert anatomical_angles(mirror(right_arm(RIGHT, RIGHT)), "left")["shoulder_abduction"] == pytest.approx(np.pi / 2)
    assert anatomical_angles(mirror(right_arm(DOWN, LEFT)), "left")["shoulder_rotation"] == pytest.approx(np.pi / 2)


def test_rotation_falls_back_when_elbow_straight() -> None:
    kp = right_arm(DOWN, (0.02, 0, -1))  # ~1 deg of elbow flexion: the forearm plane is noise
    assert anatomical_angles(kp, "right", rotation_fallback=0.7)["shoulder_rotation"] == 0.7
    assert anatomical_angles(right_arm(DOWN, FWD), "right", rotation_fallback=0.7)["shoulder_rotation"] == pytest.approx(0.0)


@pytest.mark.parametrize(
    "kp, side, match",
    [
        ({"shoulder": RS, "elbow": RS}, "right", "wrist"),
        ({"shoulder": RS, "elbow": RS + 0.1, "wrist": np.array([np.nan, 0, 0])}, "right", "NaN"),
        ({"shoulder": RS, "elbow": RS + 0.1, "wrist": np.zeros(2)}, "right", "shape"),
        ({"shoulder": RS, "elbow": RS, "wrist": RS + 0.2}, "right", "degenerate"),
        (right_arm(DOWN, FWD), "middle", "side"),
    ],
)
def test_bad_keypoints_are_pose_errors(kp: dict, side: str, match: str) -> None:
    with pytest.raises(PoseError, match=match):
        anatomical_angles(kp, side)


# ----------------------------------------------------------------------------- joint map (SO-101)
def _so101_points(arm: MujocoArm, q: np.ndarray) -> list[np.ndarray]:
    arm.reset(q)
    return [arm.data.xpos[arm.model.body(b).id] for b in ("upper_arm", "lower_arm", "wrist")] + [arm.ee_position()]


def test_so101_joint_map_neutral_pose_geometry() -> None:
    cfg = load_robot_config("sim_so101")
    rt = make_retargeter(cfg)
    assert isinstance(rt, JointMapRetargeter)
    q = rt.retarget(right_arm(DOWN, FWD, hand_dir=FWD))
    np.testing.assert_allclose(q, cfg.home, atol=1e-3)
    shoulder, elbow, wrist, ee = _so101_points(MujocoArm("so101"), q)
    assert abs(elbow[0] - shoulder[0]) < 1e-3  # upper arm vertical (the operator's hangs down)
    assert abs(wrist[2] - elbow[2]) < 1e-3 and wrist[0] > elbow[0] + 0.1  # forearm forward horizontal
    assert abs(ee[2] - wrist[2]) < 2e-3  # hand in line


def test_so101_joint_map_follows_the_arm() -> None:
    cfg = load_robot_config("sim_so101")
    rt = JointMapRetargeter(cfg)
    arm = MujocoArm("so101")
    q = rt.retarget(right_arm(FWD, FWD))  # arm straight forward: robot arm stretched forward, level
    shoulder, elbow, wrist, ee = _so101_points(arm, q)
    assert abs(elbow[2] - shoulder[2]) < 2e-3 and abs(wrist[2] - elbow[2]) < 2e-3 and ee[0] > wrist[0] > elbow[0]
    q_right = rt.retarget(right_arm((1, -1, 0), (1, -1, 0)))  # swept to the operator's right -> robot pans right
    assert MujocoArm("so101").fk(q_right)[1] < -0.1
    q_up = rt.retarget(right_arm(UP, UP))  # beyond the robot's range: clipped to the limits
    assert q_up[1] == pytest.approx(cfg.upper_limits[1])
    assert np.all(q_up >= cfg.lower_limits) and np.all(q_up <= cfg.upper_limits)


def test_joint_map_config_errors() -> None:
    cfg = load_robot_config("sim_so101")
    short = dataclasses.replace(cfg, retarget=dataclasses.replace(cfg.retarget, joint_map=cfg.retarget.joint_map[:3]))
    with pytest.raises(ConfigError, match="6"):
        JointMapRetargeter(short)
    entries = list(cfg.retarget.joint_map)
    entries[0] = dataclasses.replace(entries[0], source="shoulder_pitch")
    with pytest.raises(ConfigError, match="shoulder_pitch"):
        JointMapRetargeter(dataclasses.replace(cfg, retarget=dataclasses.replace(cfg.retarget, joint_map=entries)))
    with pytest.raises(ConfigError, match="mode"):
        make_retargeter(dataclasses.replace(cfg, retarget=dataclasses.replace(cfg.retarget, mode="magic")))


# ----------------------------------------------------------------------------- IK (UR5e)
@pytest.fixture(scope="module")
def ur_cfg():
    return load_robot_config("sim")


@pytest.fixture(scope="module")
def ur_arm():
    return MujocoArm("ur5e")


def test_home_is_at_workspace_center(ur_cfg, ur_arm) -> None:
    np.testing.assert_allclose(ur_arm.fk(ur_cfg.home), ur_cfg.retarget.workspace_center, atol=1e-3)
    ik = make_retargeter(ur_cfg)
    assert isinstance(ik, IKRetargeter)
    neutral = {"shoulder": RS, "elbow": RS + [0, 0, -0.28], "wrist": RS + np.array(ur_cfg.retarget.neutral_offset)}
    np.testing.assert_allclose(ik.hand_target(neutral), ur_cfg.retarget.workspace_center)
    q = ik.retarget(neutral)
    assert np.max(np.abs(q - ur_cfg.home)) < 0.05


def test_ik_reaches_targets_in_workspace(ur_cfg, ur_arm) -> None:
    ik = IKRetargeter(ur_cfg)
    rng = np.random.default_rng(6)
    lo, hi = np.array(ur_cfg.retarget.workspace_min), np.array(ur_cfg.retarget.workspace_max)
    for _ in range(12):
        target = rng.uniform(lo + 0.03, hi - 0.03)
        ik.reset()
        q = ik.solve(target)  # cold: converges in one call
        assert np.linalg.norm(ur_arm.fk(q) - target) < 3e-3, target
        assert np.all(q >= ur_cfg.lower_limits) and np.all(q <= ur_cfg.upper_limits)


def test_ik_streaming_is_continuous_and_converges(ur_cfg, ur_arm) -> None:
    ik = IKRetargeter(ur_cfg)
    center = np.array(ur_cfg.retarget.workspace_center)
    q_prev = ik.solve(center)
    for k in range(1, 200):  # a 0.15 m circle in 1 s at 200 Hz: ~1 m/s, 4.7 mm per tick
        target = center + 0.15 * np.array([0.0, np.sin(2 * np.pi * k / 200), 1 - np.cos(2 * np.pi * k / 200)])
        q = ik.solve(target)
        assert np.max(np.abs(q - q_prev)) < 0.05  # small target change -> small joint change
        assert np.linalg.norm(ur_arm.fk(q) - target) < 3e-3
        q_prev = q


def test_ik_clamps_targets_to_the_box(ur_cfg, ur_arm) -> None:
    ik = IKRetargeter(ur_cfg)
    hi = np.array(ur_cfg.retarget.workspace_max)
    lo = np.array(ur_cfg.retarget.workspace_min)
    far = {"shoulder": RS, "elbow": RS + [0.28, 0, 0], "wrist": RS + [3.0, 2.0, 5.0]}
    for _ in range(20):
        q = ik.retarget(far)
    np.testing.assert_allclose(ik.last_target, [hi[0], hi[1], hi[2]])
    p = ur_arm.fk(q)
    assert np.all(p <= hi + 0.01) and np.all(p >= lo - 0.01)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3))
def test_ik_solution_always_within_limits(offset: list[float]) -> None:
    cfg = load_robot_config("sim")
    ik = _shared_ik(cfg)
    kp = {"shoulder": RS, "elbow": RS + [0, 0, -0.28], "wrist": RS + np.array(offset)}
    q = ik.retarget(kp)
    assert np.all(np.isfinite(q))
    assert np.all(q >= cfg.lower_limits) and np.all(q <= cfg.upper_limits)


_IK_CACHE: dict[str, IKRetargeter] = {}


def _shared_ik(cfg) -> IKRetargeter:
    return _IK_CACHE.setdefault(cfg.name, IKRetargeter(cfg))


def test_ik_respects_tighter_config_limits(ur_cfg) -> None:
    lower = list(ur_cfg.lower_limits)
    upper = list(ur_cfg.upper_limits)
    lower[2], upper[2] = 1.9, 2.1  # elbow nearly locked
    cfg = dataclasses.replace(ur_cfg, lower_limits=lower, upper_limits=upper)
    ik = IKRetargeter(cfg)
    q = ik.solve(np.array(cfg.retarget.workspace_center) + [0.15, 0.0, -0.2])
    assert 1.9 - 1e-9 <= q[2] <= 2.1 + 1e-9


def test_ik_orientation_tracking(ur_cfg, ur_arm) -> None:
    cfg = dataclasses.replace(ur_cfg, retarget=dataclasses.replace(ur_cfg.retarget, orientation=True))
    ik = IKRetargeter(cfg)
    rng = np.random.default_rng(7)
    home = np.array(cfg.home)
    for _ in range(5):
        T = ur_arm.fk_pose(home + rng.uniform(-0.4, 0.4, 6))  # a reachable pose
        ik.reset()
        q = ik.solve(T[:3, 3], T[:3, :3])
        got = ur_arm.fk_pose(q)
        assert np.linalg.norm(got[:3, 3] - T[:3, 3]) < 3e-3
        angle = np.arccos(np.clip((np.trace(got[:3, :3].T @ T[:3, :3]) - 1) / 2, -1, 1))
        assert angle < np.deg2rad(2.0)
    # In the neutral pose (forearm and hand forward) the hand frame is the identity: home orientation.
    kp = right_arm(DOWN, FWD, hand_dir=FWD)
    R, _ = hand_rotation(kp)
    np.testing.assert_allclose(R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(ik.hand_target_rotation(kp), ik.home_rotation, atol=1e-12)


@pytest.mark.parametrize("orientation", [False, True])
def test_ik_step_is_the_step_mink_solves(ur_cfg, orientation) -> None:
    """The direct QP (posture and limits added by hand, mink's frame task, DAQP bounds) against ``mink.solve_ik``.

    Compared step by step from the same configurations: far and near targets, joints at and
    beyond their limits' reach, with and without orientation; any difference in the problem
    built (a sign, a weight, a bound) shows as a different displacement.
    """
    import mink

    lower = list(ur_cfg.lower_limits)
    upper = list(ur_cfg.upper_limits)
    lower[2], upper[2] = 1.0, 2.2  # a tight elbow range, so the bounds bind
    cfg = dataclasses.replace(ur_cfg, lower_limits=lower, upper_limits=upper,
                              retarget=dataclasses.replace(ur_cfg.retarget, orientation=orientation))
    ik = IKRetargeter(cfg)
    assert ik._direct, "the shipped arms have hinge joints only: the direct step must be the one used"
    rng = np.random.default_rng(11)
    center = np.array(cfg.retarget.workspace_center)
    bound_hit = 0
    for trial in range(60):
        q = rng.uniform(ik.lower, ik.upper)
        if trial % 3 == 0:
            q[2] = ik.lower[2] if trial % 2 else ik.upper[2]  # start on a limit
        ik.reset(q)
        target = center + rng.uniform(-0.6, 0.6, 3) * (1.0 if trial % 2 else 0.1)
        R = mink.SO3.exp(rng.normal(size=3)) if orientation else ik._home_so3
        ik.frame_task.set_orientation_cost(0.5 if orientation else 0.0)
        ik.frame_task.set_target(mink.SE3.from_rotation_and_translation(R, target))
        want = mink.solve_ik(ik.configuration, ik.tasks, 1.0, "daqp", damping=ik.damping, limits=ik.limits)
        got = ik._step()
        np.testing.assert_allclose(got, want, atol=1e-9, rtol=0)
        lim = ik.limits[0]
        bound_hit += bool(np.any(np.isclose(got, lim.gain * (lim.upper - ik.configuration.q), atol=1e-12)
                                 | np.isclose(got, lim.gain * (lim.lower - ik.configuration.q), atol=1e-12)))
    assert bound_hit >= 5, "the comparison must include steps stopped by a joint limit"


def test_ik_position_step_solves_its_qp(ur_cfg) -> None:
    """The position-only step is the minimiser of its stated QP, checked independently of how it is built.

    ``1/2 |J dq - (target - p)|^2 + 1/2 w^2 |q + dq - home|^2 + 1/2 damping |dq|^2`` within the
    limit box, with J from finite differences of the forward kinematics (not MuJoCo's Jacobian):
    the KKT conditions of a box-constrained QP (zero gradient inside the box, the gradient
    pointing outward at an active bound) hold at the returned step. A wrong sign, weight,
    Jacobian or bound breaks them.
    """
    lower = list(ur_cfg.lower_limits)
    upper = list(ur_cfg.upper_limits)
    lower[2], upper[2] = 1.0, 2.2  # a tight elbow range, so the bounds bind
    cfg = dataclasses.replace(ur_cfg, lower_limits=lower, upper_limits=upper)
    ik = IKRetargeter(cfg)
    rng = np.random.default_rng(5)
    center = np.array(cfg.retarget.workspace_center)
    w2 = np.asarray(ik.posture_task.cost) ** 2 * np.ones(6)
    lim = ik.limits[0]
    at_bound = 0
    for trial in range(40):
        q = rng.uniform(ik.lower, ik.upper)
        if trial % 3 == 0:
            q[2] = ik.lower[2] if trial % 2 else ik.upper[2]
        ik.reset(q)
        target = center + rng.uniform(-0.6, 0.6, 3) * (1.0 if trial % 2 else 0.1)
        qa = ik.configuration.data.qpos[ik._qadr].copy()
        p0 = ik.ee_position(qa)
        J = np.column_stack([(ik.ee_position(qa + 1e-6 * e) - ik.ee_position(qa - 1e-6 * e)) / 2e-6 for e in np.eye(6)])
        dq = ik._position_step(target)
        assert dq is not None
        grad = J.T @ (J @ dq - (target - p0)) + w2 * (qa + dq - ik.home) + ik.damping * dq
        hi, lo = lim.gain * (lim.upper - ik.configuration.q), lim.gain * (lim.lower - ik.configuration.q)
        assert np.all(dq <= hi + 1e-9) and np.all(dq >= lo - 1e-9)
        up, down = np.isclose(dq, hi, atol=1e-9), np.isclose(dq, lo, atol=1e-9)
        free = ~(up | down)
        scale = 1e-5 * (1.0 + np.abs(J.T @ (target - p0)).max())
        np.testing.assert_allclose(grad[free], 0.0, atol=scale)
        assert np.all(grad[up] <= scale) and np.all(grad[down] >= -scale)
        at_bound += bool(np.any(up | down))
    assert at_bound >= 5, "the check must include steps stopped by a joint limit"


def test_ik_takes_the_position_step_near_and_mink_far(ur_cfg, ur_arm) -> None:
    """Without orientation a near target is solved by the position step, a far one by mink's frame task; both converge."""
    ik = IKRetargeter(ur_cfg)
    calls = []
    step = ik._position_step
    ik._position_step = lambda p: calls.append(1) or step(p)
    home = ik.ee_position(ik.home)
    for offset, near in (([0.02, -0.01, -0.02], True), ([0.15, -0.1, -0.2], False)):
        calls.clear()
        ik.reset()
        target = home + offset
        q = ik.solve(target)
        assert bool(calls) == near, offset
        assert ik.last_error < ik.tolerance
        assert np.linalg.norm(ur_arm.fk_pose(q)[:3, 3] - target) < 1e-3


def test_ik_recovers_from_large_jumps(ur_cfg) -> None:
    """Warm solves after random jumps across the workspace box stay on target (a position step alone folds the arm here)."""
    ik = IKRetargeter(ur_cfg)
    lo, hi = np.array(ur_cfg.retarget.workspace_min), np.array(ur_cfg.retarget.workspace_max)
    rng = np.random.default_rng(0)
    p, errs = (lo + hi) / 2, []
    ik.solve(p)
    for _ in range(400):
        p = np.clip(p + rng.normal(size=3) * 0.3, lo, hi)
        ik.solve(p)
        errs.append(ik.last_error)
    assert np.mean(errs) < 0.01, f"mean error after a jump {1000 * np.mean(errs):.1f} mm"


def test_every_shipped_robot_config_builds_its_retargeter() -> None:
    from robots.config import available_robots

    names = available_robots()
    assert {"sim", "sim_so101"} <= set(names)
    for name in names:
        cfg = load_robot_config(name)
        rt = make_retargeter(cfg)
        q = rt.retarget(right_arm(DOWN, FWD, hand_dir=FWD), cfg.retarget.arm)
        assert q.shape == (len(cfg.joint_names),), name
        assert np.all(q >= cfg.lower_limits) and np.all(q <= cfg.upper_limits), name
