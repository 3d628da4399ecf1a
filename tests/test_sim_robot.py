"""SimRobot: the Robot protocol on MuJoCo, in real time and in deterministic stepping."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from robots.backends.sim import SimRobot
from robots.config import load_robot_config
from robots.robot import Robot
from stlie.errors import ConfigError, RobotError, SafetyError


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture(scope="module")
def ur_config():
    return load_robot_config("sim")


def test_is_a_robot_and_connects_at_home(ur_config) -> None:
    robot = SimRobot(ur_config, realtime=False)
    assert isinstance(robot, Robot)
    with pytest.raises(RobotError, match="connect"):
        robot.read_state()
    with robot:
        s = robot.read_state()
        np.testing.assert_allclose(s.position, ur_config.home, atol=1e-12)
        np.testing.assert_allclose(s.velocity, 0.0)
        assert robot.joint_names == ur_config.joint_names
    assert not robot.connected


def test_initial_pose_override(ur_config) -> None:
    start = np.array(ur_config.home) + 0.3
    with SimRobot(ur_config, realtime=False, initial_pose=start) as robot:
        np.testing.assert_allclose(robot.read_state().position, start, atol=1e-12)


def test_non_realtime_advances_one_period_per_command(ur_config) -> None:
    with SimRobot(ur_config, realtime=False) as robot:
        q = np.array(ur_config.home)
        for k in range(1, 11):
            sent = robot.command_positions(q)
            np.testing.assert_array_equal(sent, q)
            assert robot.sim_time == pytest.approx(k / ur_config.control_rate_hz)
        robot.read_state()
        assert robot.sim_time == pytest.approx(10 / ur_config.control_rate_hz)  # reads do not advance


@pytest.mark.parametrize("name", ["sim", "sim_so101", "ur5e", "ur5", "so101"])
def test_physics_step_divides_the_control_period(name) -> None:
    """Whole physics steps fill a command's period, each no longer than the model file's: no drift against the clock."""
    cfg = load_robot_config(name)
    robot = SimRobot(cfg, realtime=False)
    period, dt, longest = 1.0 / cfg.control_rate_hz, robot.arm.timestep, robot.arm.file_timestep(cfg.model)
    steps = round(period / dt)
    assert period / dt == pytest.approx(steps, abs=1e-9)
    assert dt <= longest + 1e-15
    assert steps == 1 or period / (steps - 1) > longest  # the fewest steps: one fewer would be too long
    with robot:
        for k in range(1, 1001):
            robot.command_positions(np.array(cfg.home))
        assert robot.sim_time == pytest.approx(1000 * period, abs=1e-9)


def test_physics_step_is_the_longest_that_divides() -> None:
    from robots.backends.sim import physics_step

    assert physics_step(0.002, 0.002) == 0.002
    assert physics_step(0.005, 0.002) == pytest.approx(0.005 / 3)
    assert physics_step(0.008, 0.002) == pytest.approx(0.002)
    assert physics_step(0.001, 0.002) == 0.001  # a step longer than the period: one step
    assert physics_step(0.01, 0.003) == pytest.approx(0.0025)


def test_realtime_follows_the_clock(ur_config) -> None:
    clock = FakeClock()
    with SimRobot(ur_config, realtime=True, clock=clock) as robot:
        assert robot.read_state().timestamp == clock.t
        clock.t += 0.25
        robot.command_positions(np.array(ur_config.home) + 0.05)
        assert robot.sim_time == pytest.approx(0.25)
        clock.t += 0.2  # physics only moves when asked, then catches up
        s = robot.read_state()
        assert robot.sim_time == pytest.approx(0.45)
        np.testing.assert_allclose(s.position, np.array(ur_config.home) + 0.05, atol=3e-3)


def test_realtime_200hz_loop_on_wall_clock(ur_config) -> None:
    period = 1.0 / ur_config.control_rate_hz
    with SimRobot(ur_config) as robot:
        start = time.monotonic()
        q = np.array(ur_config.home)
        for k in range(40):  # 0.2 s
            robot.command_positions(q + 0.2 * k * period)
            time.sleep(max(0.0, start + (k + 1) * period - time.monotonic()))
        robot.read_state()
        elapsed = time.monotonic() - start
        assert abs(robot.sim_time - elapsed) < 0.01


def test_refuses_commands_outside_limits(ur_config) -> None:
    with SimRobot(ur_config, realtime=False) as robot:
        q = np.array(ur_config.home)
        bad = q.copy()
        bad[2] = 3.2  # elbow limit is pi
        with pytest.raises(SafetyError, match="elbow_joint"):
            robot.command_positions(bad)
        with pytest.raises(SafetyError, match="non-finite"):
            robot.command_positions(np.full(6, np.nan))
        with pytest.raises(SafetyError, match="shape"):
            robot.command_positions(q[:5])
        np.testing.assert_allclose(robot.arm.targets, q)  # nothing refused reached the servos


def test_tracks_a_stream(ur_config) -> None:
    with SimRobot(ur_config, realtime=False) as robot:
        q = np.array(ur_config.home)
        for _ in range(100):
            q = q + 0.002
            robot.command_positions(q)
        lag = (q - robot.read_state().position) / (0.002 * ur_config.control_rate_hz)
        assert np.all(lag < 0.03)


def test_so101_config_and_subset_of_joints() -> None:
    cfg = load_robot_config("sim_so101")
    with SimRobot(cfg, realtime=False) as robot:
        np.testing.assert_allclose(robot.read_state().position, cfg.home, atol=1e-12)
    # A config may drive a subset of the model's joints (the gripper stays at its start).
    sub = dataclasses.replace(cfg, joint_names=cfg.joint_names[:5], lower_limits=cfg.lower_limits[:5],
                              upper_limits=cfg.upper_limits[:5], home=cfg.home[:5],
                              safety=dataclasses.replace(cfg.safety, max_velocity=[], max_acceleration=[]))
    with SimRobot(sub, realtime=False) as robot:
        robot.command_positions(np.array(sub.home) + 0.1)
        assert robot.read_state().position.shape == (5,)


def test_config_mismatch_is_a_config_error(ur_config) -> None:
    wrong = dataclasses.replace(ur_config, joint_names=["a", "b", "c", "d", "e", "f"])
    with pytest.raises(ConfigError, match="not in MuJoCo model"):
        SimRobot(wrong)
    wide = dataclasses.replace(ur_config, lower_limits=[-7.0] * 6, upper_limits=[7.0] * 6)
    with pytest.raises(ConfigError, match="exceed"):
        SimRobot(wide)
    with pytest.raises(ConfigError, match="shipped models"):
        SimRobot(dataclasses.replace(ur_config, model=""))


@pytest.mark.parametrize("name", ["sim", "sim_so101"])
def test_keypoints_to_motion_pipeline(name: str) -> None:
    """Keypoints -> retarget -> safety -> SimRobot: the arm starts smoothly, then follows the hand."""
    from robots.retarget import make_retargeter
    from robots.safety import SafetyLayer

    cfg = load_robot_config(name)
    rt = make_retargeter(cfg)
    period = 1.0 / cfg.control_rate_hz
    layer = SafetyLayer(cfg, period)
    shoulder = np.array([0.0, -0.18, 0.0])
    start = np.array(cfg.home) + 0.2  # not where the first target is
    with SimRobot(cfg, realtime=False, initial_pose=start) as robot:
        for k in range(400):  # 2 s: the hand circles slowly in front of the body
            ph = 2 * np.pi * 0.5 * k * period
            wrist = shoulder + [0.25 + 0.05 * np.sin(ph), 0.08 * np.cos(ph), -0.3 + 0.05 * np.sin(ph)]
            kp = {"shoulder": shoulder, "elbow": shoulder + [0.0, 0.0, -0.28], "wrist": wrist}
            target = rt.retarget(kp)
            cmd = layer.step(target, k * period, 0.0, robot.read_state().position)
            robot.command_positions(cmd)
        assert layer.state.value == "tracking"
        assert np.max(np.abs(robot.read_state().position - target)) < 0.03  # ~20 ms of servo lag


@pytest.mark.parametrize("realtime", [True, False])
@pytest.mark.parametrize("tau", [0.0, 0.05])
def test_group_drives_arms_exactly_as_their_own_calls(ur_config, realtime: bool, tau: float) -> None:
    from robots.robot import group

    clock = FakeClock()
    make = lambda: [SimRobot(ur_config, realtime=realtime, clock=clock, response_tau=tau) for _ in range(3)]  # noqa: E731
    alone, banded = make(), make()
    g = group(banded)
    assert type(g).__name__ == "SimRobotGroup"
    for r in alone + banded:
        r.connect()
    rng = np.random.default_rng(0)
    home = np.asarray(ur_config.home)
    got, want = np.zeros((3, 6)), np.zeros((3, 6))
    for k in range(200):
        clock.t += 0.005
        cmds = np.clip(home + 0.3 * np.sin(0.02 * k + np.arange(3)[:, None]) + 0.01 * rng.standard_normal((3, 6)),
                       ur_config.lower_limits, ur_config.upper_limits)
        if k == 120:  # one arm reconnects mid-run: its filter restarts from where it stands, in both
            alone[1].connect()
            banded[1].connect()
        for j, r in enumerate(alone):
            want[j] = r.read_state().position
            r.command_positions(cmds[j])
        g.read_positions(got)
        g.command(cmds)
        np.testing.assert_array_equal(got, want)
    if tau:  # a robot's own command after group commands continues the same filter
        clock.t += 0.005
        alone[0].command_positions(home)
        banded[0].command_positions(home)
    clock.t += 0.005
    np.testing.assert_array_equal([r.read_state().position for r in banded], [r.read_state().position for r in alone])


def test_group_refuses_out_of_limit_commands_naming_the_joint(ur_config) -> None:
    from robots.robot import RobotGroup, group

    robots = [SimRobot(ur_config, realtime=False) for _ in range(2)]
    g = group(robots)
    for r in robots:
        r.connect()
    cmds = np.tile(np.asarray(ur_config.home, dtype=float), (2, 1))
    cmds[1, 2] = ur_config.upper_limits[2] + 0.1
    with pytest.raises(SafetyError, match=ur_config.joint_names[2]):
        g.command(cmds)
    cmds[1, 2] = np.nan
    with pytest.raises(SafetyError, match="non-finite"):
        g.command(cmds)
    with pytest.raises(SafetyError, match="shape"):
        g.command(cmds[:1])
    # robots of different backends get the plain loop over their own calls
    assert type(group([robots[0], object()])) is RobotGroup
