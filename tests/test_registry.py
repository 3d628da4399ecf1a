"""make_robot: backend chosen by config.type from a table of lazily imported classes."""

from __future__ import annotations

import dataclasses
import sys

import pytest

from robots import registry
from robots.backends.sim import SimRobot
from robots.config import load_robot_config
from robots.registry import BACKENDS, Backend, make_robot
from robots.robot import Robot
from stlie.errors import ConfigError, RobotError


def test_sim_config_gives_sim_robot_with_overrides() -> None:
    robot = make_robot(load_robot_config("sim"), realtime=False)
    assert isinstance(robot, SimRobot) and isinstance(robot, Robot)
    assert robot.realtime is False
    assert isinstance(make_robot("sim_so101"), SimRobot)  # by name too


def test_table_names_the_four_backends() -> None:
    assert BACKENDS["sim"][:2] == ("robots.backends.sim", "SimRobot")
    assert BACKENDS["dynamixel"][:2] == ("robots.backends.dynamixel", "DynamixelRobot")
    assert BACKENDS["feetech"][:2] == ("robots.backends.feetech", "FeetechRobot")
    assert BACKENDS["ur"][:2] == ("robots.backends.ur", "URRobot")


def test_unknown_type_lists_known_ones() -> None:
    cfg = dataclasses.replace(load_robot_config("sim"), type="kuka")
    with pytest.raises(ConfigError) as info:
        make_robot(cfg)
    for name in ("sim", "dynamixel", "feetech", "ur", "kuka"):
        assert name in str(info.value)


@pytest.mark.parametrize(
    "type_, sdk, pip",
    [("sim", "mujoco", "mujoco"), ("dynamixel", "dynamixel_sdk", "dynamixel-sdk"),
     ("feetech", "scservo_sdk", "feetech-servo-sdk"), ("ur", "rtde_control", "ur-rtde")],
)
def test_missing_sdk_names_the_pip_package(monkeypatch: pytest.MonkeyPatch, type_: str, sdk: str, pip: str) -> None:
    monkeypatch.setitem(sys.modules, sdk, None)  # makes the import machinery treat the SDK as absent
    cfg = dataclasses.replace(load_robot_config("sim"), type=type_)
    with pytest.raises(RobotError, match=f"pip install {pip}"):
        make_robot(cfg)


def test_sdk_missing_inside_backend_import(monkeypatch: pytest.MonkeyPatch) -> None:
    # The SDK check passes, but the backend module itself imports something absent.
    monkeypatch.setitem(BACKENDS, "sim", Backend("robots.backends.sim", "SimRobot", (), "mujoco"))
    monkeypatch.delitem(sys.modules, "robots.backends.sim")
    monkeypatch.delitem(sys.modules, "sim.mujoco_arm")
    monkeypatch.setitem(sys.modules, "mujoco", None)
    with pytest.raises(RobotError, match="pip install mujoco"):
        make_robot(load_robot_config("sim"))


def test_absent_backend_module_is_a_robot_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(BACKENDS, "ghost", Backend("robots.backends.ghost_arm", "GhostRobot", (), "ghost"))
    cfg = dataclasses.replace(load_robot_config("sim"), type="ghost")
    with pytest.raises(RobotError, match="robots.backends.ghost_arm"):
        make_robot(cfg)
    assert "ghost" in registry.known_types()


@pytest.mark.parametrize("type_", ["sim", "dynamixel", "feetech", "ur"])
def test_backend_class_resolves_or_says_which_module_is_absent(type_: str) -> None:
    import importlib.util

    b = BACKENDS[type_]
    if importlib.util.find_spec(b.module) is None:  # a backend another engineer has not landed yet
        with pytest.raises(RobotError, match=b.module):
            registry.backend_class(type_)
    else:
        cls = registry.backend_class(type_)
        assert cls.__name__ == b.cls
