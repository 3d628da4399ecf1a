"""Calibration: the pure maths, the YAML file, and `teleop calibrate`'s routine against both emulators."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from robots.backends.servo_common import RAD_PER_TICK, rad_to_ticks, ticks_to_rad
from robots.calibration import (Calibration, JointCalibration, calibrate, compute_calibration,
                                default_calibration_path, directions_from_motion, load_calibration,
                                make_servo_arm, save_calibration)
from robots.config import load_robot_config
from sim.dynamixel_bus import DynamixelBus
from sim.feetech_bus import FeetechBus
from stlie.errors import ConfigError, RobotError

pytestmark = pytest.mark.timeout(30)
KOCH_MODELS = ["xl430-w250"] * 3 + ["xl330-m288"] * 3


@pytest.fixture(autouse=True)
def _env(monkeypatch, tmp_path):
    old = sys.getswitchinterval()
    sys.setswitchinterval(2e-4)
    monkeypatch.setenv("STLIE_CALIBRATION_DIR", str(tmp_path / "calibration"))
    yield
    sys.setswitchinterval(old)


@given(ticks=st.lists(st.integers(300, 3800), min_size=6, max_size=6),
       home=st.lists(st.floats(-1.5, 1.5), min_size=6, max_size=6),
       directions=st.lists(st.sampled_from([-1, 1]), min_size=6, max_size=6))
def test_calibration_maps_home_ticks_to_home(ticks, home, directions):
    names = [f"j{i}" for i in range(6)]
    cal = compute_calibration("r", names, list(range(1, 7)), ticks, home, directions)
    off = np.array([cal.joints[n].offset for n in names])
    d = np.array([cal.joints[n].direction for n in names], dtype=float)
    np.testing.assert_allclose(ticks_to_rad(np.array(ticks), off, d), home, atol=1e-5)
    np.testing.assert_allclose(rad_to_ticks(ticks_to_rad(np.array(ticks), off, d), off, d), ticks, atol=1e-9)


def test_yaml_round_trip_and_clear_errors(tmp_path):
    cal = Calibration("koch", {"a": JointCalibration(1, 0.25, -1), "b": JointCalibration(2, -0.5, 1)}, "dynamixel")
    path = save_calibration(cal, tmp_path / "sub" / "koch.yaml")
    assert load_calibration(path) == cal
    data = yaml.safe_load(path.read_text())
    data["joints"]["a"]["direction"] = 2
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=r"koch.yaml.*joints.a.*direction must be 1 or -1"):
        load_calibration(path)
    with pytest.raises(ConfigError, match="does not exist"):
        load_calibration(tmp_path / "nope.yaml")
    path.write_text("robot: koch\njoints: {a: {id: 1, offset: 0.1, sign: 1}}\n")
    with pytest.raises(ConfigError, match="unknown key"):
        load_calibration(path)


def test_directions_need_a_clear_motion():
    before = np.array([2000, 2000, 2000])
    assert directions_from_motion(["a", "b", "c"], before, before + [200, -200, 150]) == [1, -1, 1]
    with pytest.raises(RobotError, match=r"\['b'\] moved less than"):
        directions_from_motion(["a", "b", "c"], before, before + [200, 20, -150])


def test_calibrate_a_dynamixel_arm_by_hand(tmp_path):
    koch = load_robot_config("koch")
    home_ticks = [1500, 2600, 1900, 2200, 2048, 2500]
    nudge = [150, -150, 200, -200, 120, 130]  # servo 2 and 4 turn against their joints
    prompts = []
    with DynamixelBus.create(range(1, 7), models=KOCH_MODELS, positions=[2048] * 6) as bus:
        bus.servo(2).put("Homing_Offset", 333)  # stale servo-side offsets must not leak into the raw reading
        bus.servo(3).put("Drive_Mode", 1)

        def hand(message):
            prompts.append(message)
            for sid, t in enumerate(home_ticks, start=1):
                bus.set_position(sid, t + (nudge[sid - 1] if len(prompts) == 2 else 0))

        path = calibrate(koch, out=tmp_path / "koch.yaml", prompt=hand, port=bus.port, timeout_ms=200, retries=2)
        assert len(prompts) == 2 and "home pose" in prompts[0] and "positive direction" in prompts[1]
        cal = load_calibration(path)
        assert [cal.joints[n].direction for n in koch.joint_names] == [1, -1, 1, -1, 1, 1]
        assert [cal.joints[n].id for n in koch.joint_names] == [1, 2, 3, 4, 5, 6]
        assert bus.servo(2).get("Homing_Offset") == 0 and bus.servo(3).get("Drive_Mode") == 0
        assert all(bus.servo(i).get("Torque_Enable") == 0 for i in range(1, 7))
        for sid, t in enumerate(home_ticks, start=1):
            bus.set_position(sid, t)  # back to the home pose
        with make_servo_arm(koch, port=bus.port, calibration=str(path), timeout_ms=200, retries=2) as arm:
            np.testing.assert_allclose(arm.read_state().position, koch.home, atol=1e-5)
            arm.command_positions(np.array([0.2, 0.2, 0, 0, 0, 0]))
            arm.read_state()
            # +0.2 rad on joint 1 (direction +1) raises the tick count, on joint 2 (direction -1) lowers it
            assert bus.servo(1).get("Goal_Position") == round(1500 + 0.2 / RAD_PER_TICK)
            assert bus.servo(2).get("Goal_Position") == round(2600 - 0.2 / RAD_PER_TICK)


def test_calibrate_a_feetech_arm_with_known_directions_and_default_path():
    so101 = load_robot_config("so101")
    home_ticks = [2048 + round(q / RAD_PER_TICK) + 40 * i for i, q in enumerate(so101.home)]
    with FeetechBus.create(range(1, 7), positions=home_ticks) as bus:
        bus.servo(4).put("Homing_Offset", -250)
        prompts = []
        path = calibrate(so101, prompt=prompts.append, directions=[1, 1, -1, 1, 1, -1], port=bus.port, timeout_ms=200, retries=2)
        assert len(prompts) == 1 and path == default_calibration_path("so101")
        cal = load_calibration(path)
        assert [cal.joints[n].direction for n in so101.joint_names] == [1, 1, -1, 1, 1, -1]
        assert bus.servo(4).get("Homing_Offset") == 0 and bus.servo(4).get("Lock") == 1
        with make_servo_arm(so101, port=bus.port, timeout_ms=200, retries=2) as arm:  # picks the default path up
            assert arm.calibration_path == path
            np.testing.assert_allclose(arm.read_state().position, so101.home, atol=1e-5)


def test_calibration_that_does_not_fit_the_config_is_refused(tmp_path):
    koch = load_robot_config("koch")
    with DynamixelBus.create(range(1, 7), models=KOCH_MODELS) as bus:
        with pytest.raises(RobotError, match="does not exist.*teleop calibrate --robot koch"):
            make_servo_arm(koch, port=bus.port, calibration=str(tmp_path / "missing.yaml")).connect()
        joints = {n: JointCalibration(i + 1, 0.0, 1) for i, n in enumerate(koch.joint_names)}
        joints["gripper"] = JointCalibration(9, 0.0, 1)
        wrong_id = save_calibration(Calibration("koch", joints), tmp_path / "wrong.yaml")
        with pytest.raises(RobotError, match="servo 9 for gripper but the config says 6"):
            make_servo_arm(koch, port=bus.port, calibration=str(wrong_id)).connect()
        joints["gripper"] = JointCalibration(6, 0.0, 1)
        joints["shoulder_pan"] = JointCalibration(1, math.pi / 2, 1)  # pan limit +1.92 rad -> beyond tick 4095
        shifted = save_calibration(Calibration("koch", joints), tmp_path / "shifted.yaml")
        with pytest.raises(RobotError, match=r"outside the servo range 0..4095.*shoulder_pan"):
            make_servo_arm(koch, port=bus.port, calibration=str(shifted), timeout_ms=200, retries=2).connect()
        assert all(bus.servo(i).get("Torque_Enable") == 0 for i in range(1, 7))


def test_only_servo_arms_are_calibrated_by_hand():
    with pytest.raises(ConfigError, match="calibration by hand is for 'dynamixel' and 'feetech'"):
        make_servo_arm(load_robot_config("sim_so101"))
