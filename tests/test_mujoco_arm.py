"""The shipped MuJoCo arms: published kinematics, stable position servos, the MujocoArm API."""

from __future__ import annotations

import numpy as np
import pytest

import mujoco
from robots.description import ASSET_DIR, available_models
from sim.mujoco_arm import MujocoArm
from stlie.errors import ConfigError, RobotError

UR5E_JOINTS = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]
SO101_JOINTS = ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper"]


def ur5e_dh_fk(q: np.ndarray) -> np.ndarray:
    """Independent FK from UR's published standard-DH table (flange pose, 4x4)."""
    d = [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996]
    a = [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0]
    alpha = [np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0]
    T = np.eye(4)
    for i in range(6):
        ct, st, ca, sa = np.cos(q[i]), np.sin(q[i]), np.cos(alpha[i]), np.sin(alpha[i])
        A = [[ct, -st * ca, st * sa, a[i] * ct], [st, ct * ca, -ct * sa, a[i] * st], [0, sa, ca, d[i]], [0, 0, 0, 1]]
        T = T @ np.array(A)
    return T


def _rpy(r: float, p: float, y: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return Rz @ Ry @ Rx


# TheRobotStudio SO-ARM100 so101_new_calib.urdf joint origins (xyz, rpy), transcribed independently of the MJCF.
SO101_URDF = [
    ((0.0388353, -8.97657e-09, 0.0624), (3.14159, 4.18253e-17, -3.14159)),
    ((-0.0303992, -0.0182778, -0.0542), (-1.5708, -1.5708, 0.0)),
    ((-0.11257, -0.028, 1.73763e-16), (-3.63608e-16, 8.74301e-16, 1.5708)),
    ((-0.1349, 0.0052, 3.62355e-17), (4.02456e-15, 8.67362e-16, -1.5708)),
    ((5.55112e-17, -0.0611, 0.0181), (1.5708, 0.0486795, 3.14159)),
    ((0.0202, 0.0188, -0.0234), (1.5708, -5.24284e-08, -1.41553e-15)),
]


def so101_urdf_joint_origins(q: np.ndarray) -> np.ndarray:
    T, out = np.eye(4), []
    for (xyz, rpy), qi in zip(SO101_URDF, q):
        A = np.eye(4)
        A[:3, :3] = _rpy(*rpy)
        A[:3, 3] = xyz
        T = T @ A
        out.append(T[:3, 3].copy())
        Rq = np.eye(4)
        Rq[:3, :3] = _rpy(0, 0, qi)
        T = T @ Rq
    return np.array(out)


@pytest.mark.parametrize("name", ["ur5e", "so101"])
def test_model_loads_with_from_xml_path(name: str) -> None:
    model = mujoco.MjModel.from_xml_path(str(ASSET_DIR / f"{name}.xml"))
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "ee_site") >= 0
    assert model.opt.gravity[2] < -9.0
    assert model.nlight >= 1
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor") >= 0
    assert model.nu == model.njnt  # every joint has a position actuator
    assert name in available_models()


def test_joint_names_and_limits_from_model() -> None:
    ur, so = MujocoArm("ur5e"), MujocoArm("so101")
    assert ur.joint_names == UR5E_JOINTS and so.joint_names == SO101_JOINTS
    np.testing.assert_allclose(ur.upper_limits, [2 * np.pi, 2 * np.pi, np.pi, 2 * np.pi, 2 * np.pi, 2 * np.pi], atol=1e-6)
    np.testing.assert_allclose(ur.lower_limits, -ur.upper_limits)
    np.testing.assert_allclose(so.lower_limits, [-1.91986, -1.74533, -1.69, -1.65806, -2.74385, -0.174533])


def test_ur5e_fk_matches_published_dh() -> None:
    arm = MujocoArm("ur5e")
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.uniform(-np.pi, np.pi, 6)
        T = ur5e_dh_fk(q)
        np.testing.assert_allclose(arm.fk_pose(q), T, atol=1e-9)
    np.testing.assert_allclose(arm.fk(np.zeros(6)), [-0.8172, -0.2329, 0.0628], atol=1e-9)  # a2+a3, -(d4+d6), d1-d5


def test_so101_joint_frames_match_published_urdf() -> None:
    arm = MujocoArm("so101")
    bodies = ["shoulder", "upper_arm", "lower_arm", "wrist", "gripper", "moving_jaw"]
    rng = np.random.default_rng(2)
    for _ in range(10):
        q = rng.uniform(arm.lower_limits, arm.upper_limits)
        arm.reset(q)
        got = np.array([arm.data.xpos[arm.model.body(b).id] for b in bodies])
        np.testing.assert_allclose(got, so101_urdf_joint_origins(q), atol=2e-5)  # MJCF quats carry 6 digits


def test_fk_uses_separate_data() -> None:
    arm = MujocoArm("ur5e")
    arm.reset(np.array([0.3, -1.2, 1.0, -1.3, -1.5, 0.2]))
    arm.step(10)
    before = (arm.qpos, arm.qvel, arm.time, arm.ee_position())
    p = arm.fk(np.zeros(6))
    after = (arm.qpos, arm.qvel, arm.time, arm.ee_position())
    assert not np.allclose(p, before[3])
    for b, a in zip(before, after):
        np.testing.assert_array_equal(b, a)


@pytest.mark.parametrize("name", ["ur5e", "so101"])
def test_random_targets_step_stably(name: str) -> None:
    arm = MujocoArm(name)
    rng = np.random.default_rng(3)
    lo, hi = arm.lower_limits, arm.upper_limits
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    arm.reset(mid)
    for _ in range(20):  # a new random target every 50 ms, 1 s in all
        arm.set_targets(mid + rng.uniform(-0.6, 0.6, arm.n_joints) * half)
        arm.step(50)
        assert np.all(np.isfinite(arm.qpos)) and np.all(np.abs(arm.qvel) < 100.0)
    target = arm.targets
    arm.step(1000)
    assert np.max(np.abs(arm.qvel)) < 1e-2
    assert np.max(np.abs(arm.qpos - target)) < 0.02  # gravity sag and contact only


@pytest.mark.parametrize(
    "name, start",
    [("ur5e", [2.84, -1.66, 2.01, -1.92, -1.57, -0.3]), ("so101", [0.0, -0.24, 0.28, -0.09, 0.0, 0.0])],
)
def test_tracks_200hz_stream_with_small_lag(name: str, start: list[float]) -> None:
    arm = MujocoArm(name)
    q0 = np.asarray(start)
    arm.reset(q0)
    speed, period = 0.5, 0.005  # rad/s on every joint, 200 Hz
    t = 0.0
    for _ in range(80):  # 0.4 s ramp
        t += period
        arm.set_targets(q0 + speed * t)
        arm.step_until(t)
    lag = (q0 + speed * t - arm.qpos) / speed
    assert np.all(lag > 0.0) and np.all(lag < 0.03), lag  # behind by < 30 ms
    arm.step_until(t + 0.3)
    assert np.max(np.abs(arm.qpos - arm.targets)) < 3e-3


def test_step_until_reaches_time() -> None:
    arm = MujocoArm("so101", timestep=0.001)
    assert arm.timestep == 0.001
    assert arm.step_until(0.0123) == 12  # to the nearest step
    assert arm.time == pytest.approx(0.012)
    assert arm.step_until(0.005) == 0  # never backwards
    coarse = MujocoArm("so101")  # the file's 2 ms
    assert coarse.step_until(0.0123) == 6 and coarse.time == pytest.approx(0.012)
    assert arm.model is not coarse.model and MujocoArm("so101").model is coarse.model  # one shared model per step


@pytest.mark.parametrize("bad", [np.nan, 1e12])
@pytest.mark.parametrize("after_s", [0.0, 0.05])
def test_diverged_simulation_stops_instead_of_resetting(bad: float, after_s: float, tmp_path, monkeypatch) -> None:
    # MuJoCo resets an unstable simulation to the reference pose and carries on: the arm would
    # jump to zero angles with no error. Both at the start and mid-run, it must raise instead.
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warning to MUJOCO_LOG.TXT in the working directory
    arm = MujocoArm("ur5e")
    arm.reset(np.array([0.3, -1.2, 1.0, -1.4, -1.57, 0.2]))
    arm.step_until(after_s)
    arm.data.qvel[1] = bad
    with pytest.raises(RobotError, match="diverged"):
        arm.step(2)


def test_arms_of_one_name_share_a_model_but_not_their_state() -> None:
    a, b = MujocoArm("ur5e"), MujocoArm("ur5e")
    assert a.model is b.model
    a.set_targets(np.full(6, 0.4))
    a.step(50)
    assert np.allclose(b.qpos, 0.0) and not np.allclose(a.qpos, 0.0)


def test_bad_inputs_are_clear_errors(monkeypatch: pytest.MonkeyPatch) -> None:
    arm = MujocoArm("ur5e")
    with pytest.raises(RobotError, match="shape"):
        arm.set_targets(np.zeros(5))
    with pytest.raises(RobotError, match="NaN"):
        arm.set_targets(np.full(6, np.nan))
    with pytest.raises(ConfigError, match="ur5e"):
        MujocoArm("no_such_arm")
    with pytest.raises(ConfigError, match="ee_site"):
        MujocoArm("ur5e", ee_site="tool0")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    with pytest.raises(RobotError, match="display"):
        arm.open_viewer()
