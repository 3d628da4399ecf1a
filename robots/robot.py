"""The one robot interface every backend implements (sim, Dynamixel, Feetech, UR).

Radians and seconds outside the backend; joint order is the config's ``joint_names``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class JointState:
    """One reading of the robot's joints."""

    position: np.ndarray  #: (n,) rad
    velocity: np.ndarray | None  #: (n,) rad/s, None where the backend cannot read it
    timestamp: float  #: time.monotonic() seconds when the reading was taken


@runtime_checkable
class Robot(Protocol):
    """A position-controlled arm. Use as a context manager: connect on enter, disconnect on exit."""

    @property
    def joint_names(self) -> list[str]: ...

    @property
    def lower_limits(self) -> np.ndarray: ...

    @property
    def upper_limits(self) -> np.ndarray: ...

    def connect(self) -> None: ...

    def read_state(self) -> JointState: ...

    def command_positions(self, q: np.ndarray) -> np.ndarray:
        """Send joint targets (rad); returns what was actually sent."""
        ...

    def disconnect(self) -> None: ...

    def __enter__(self) -> "Robot": ...

    def __exit__(self, *exc: object) -> None: ...


class RobotBase:
    """Plumbing every backend shares: joints and limits from its config, the context manager.

    A backend sets ``self.config`` (RobotConfig), ``self._lower`` and ``self._upper`` (rad)
    and implements connect, read_state, command_positions and disconnect.
    """

    config: "object"
    _lower: np.ndarray
    _upper: np.ndarray

    @property
    def joint_names(self) -> list[str]:
        return list(self.config.joint_names)  # type: ignore[attr-defined]

    @property
    def lower_limits(self) -> np.ndarray:
        return self._lower.copy()

    @property
    def upper_limits(self) -> np.ndarray:
        return self._upper.copy()

    def __enter__(self):
        self.connect()  # type: ignore[attr-defined]
        return self

    def __exit__(self, *exc: object) -> None:
        self.disconnect()  # type: ignore[attr-defined]


class RobotGroup:
    """Several robots read and commanded as one, every control tick: (arms, n) arrays in and out.

    The same calls as each robot's own ``read_state`` and ``command_positions``; a backend can
    offer a faster group of its own robots (a class attribute ``Group``), which :func:`group` picks.
    """

    def __init__(self, robots) -> None:
        self.robots = list(robots)

    def read_positions(self, out: np.ndarray) -> None:
        """Every robot's measured joint angles (rad) into the rows of ``out`` (arms, n)."""
        for k, r in enumerate(self.robots):
            out[k] = r.read_state().position

    def command(self, cmds: np.ndarray) -> None:
        """Row k of ``cmds`` (arms, n), rad, to robot k."""
        for k, r in enumerate(self.robots):
            r.command_positions(cmds[k])


def group(robots) -> RobotGroup:
    """A group of ``robots``: their backend's own where all are of one backend that has one, else the plain loop."""
    robots = list(robots)
    kinds = {type(r) for r in robots}
    own = getattr(next(iter(kinds)), "Group", None) if len(kinds) == 1 else None
    return own(robots) if own is not None else RobotGroup(robots)
