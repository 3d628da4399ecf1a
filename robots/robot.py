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
