"""Choose a robot backend by ``config.type``: a plain table of lazily imported classes."""

from __future__ import annotations

import importlib
import importlib.util
from typing import Any, NamedTuple

from robots.config import RobotConfig, load_robot_config
from robots.robot import Robot
from stlie.errors import ConfigError, RobotError


class Backend(NamedTuple):
    module: str  #: module holding the class
    cls: str  #: class name; constructor (config: RobotConfig, **overrides)
    sdk_modules: tuple[str, ...]  #: top-level imports the backend needs
    pip: str  #: what to install when one is missing


BACKENDS: dict[str, Backend] = {
    "sim": Backend("robots.backends.sim", "SimRobot", ("mujoco",), "mujoco"),
    "dynamixel": Backend("robots.backends.dynamixel", "DynamixelRobot", ("dynamixel_sdk",), "dynamixel-sdk"),
    "feetech": Backend("robots.backends.feetech", "FeetechRobot", ("scservo_sdk",), "feetech-servo-sdk"),
    "ur": Backend("robots.backends.ur", "URRobot", ("rtde_control", "rtde_receive"), "ur-rtde"),
}

#: pip distribution for import names a backend may pull in indirectly.
_PIP_NAMES = {
    "mujoco": "mujoco",
    "mink": "mink",
    "daqp": "daqp",
    "dynamixel_sdk": "dynamixel-sdk",
    "scservo_sdk": "feetech-servo-sdk",
    "rtde_control": "ur-rtde",
    "rtde_receive": "ur-rtde",
    "rtde_io": "ur-rtde",
    "dashboard_client": "ur-rtde",
    "serial": "pyserial",
}


def known_types() -> list[str]:
    return sorted(BACKENDS)


def _missing_sdk(modules: tuple[str, ...]) -> str | None:
    for name in modules:
        try:
            if importlib.util.find_spec(name) is None:
                return name
        except (ImportError, ValueError):  # a broken or half-removed install counts as missing
            return name
    return None


def _sdk_error(type_: str, module: str, pip: str, exc: BaseException | None = None) -> RobotError:
    err = RobotError(
        f"robot type '{type_}' needs the Python package '{pip}' (import '{module}' failed); "
        f"install it with: pip install {pip}"
    )
    if exc is not None:
        err.__cause__ = exc
    return err


def backend_class(type_: str) -> type:
    """Import and return the backend class for ``type_``."""
    if type_ not in BACKENDS:
        raise ConfigError(f"unknown robot type '{type_}'; known types: {', '.join(known_types())}")
    b = BACKENDS[type_]
    missing = _missing_sdk(b.sdk_modules)
    if missing is not None:
        raise _sdk_error(type_, missing, b.pip)
    try:
        module = importlib.import_module(b.module)
    except ModuleNotFoundError as exc:
        top = (exc.name or "").split(".")[0]
        if exc.name == b.module or (exc.name and b.module.startswith(exc.name + ".")):
            raise RobotError(f"robot type '{type_}': backend module {b.module} is not present in this installation") from exc
        raise _sdk_error(type_, top, _PIP_NAMES.get(top, top), exc) from exc
    try:
        return getattr(module, b.cls)
    except AttributeError as exc:
        raise RobotError(f"robot type '{type_}': {b.module} defines no class {b.cls}") from exc


def make_robot(config: RobotConfig | str, **overrides: Any) -> Robot:
    """Build the robot a config describes; ``overrides`` go to the backend's constructor.

    ``config`` may be a :class:`RobotConfig` or a robot name / YAML path for
    :func:`robots.config.load_robot_config`.
    """
    if isinstance(config, str):
        config = load_robot_config(config)
    cls = backend_class(config.type)
    try:
        return cls(config, **overrides)
    except ModuleNotFoundError as exc:  # a backend that imports its SDK in the constructor
        top = (exc.name or "").split(".")[0]
        raise _sdk_error(config.type, top, _PIP_NAMES.get(top, BACKENDS[config.type].pip), exc) from exc
