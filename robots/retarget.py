"""Build the retargeter a robot config asks for (``retarget.mode``)."""

from __future__ import annotations

from typing import Mapping, Protocol

import numpy as np

from robots.config import RobotConfig
from stlie.errors import ConfigError

MODES = ("ik", "jointmap")


class Retargeter(Protocol):
    """Operator arm keypoints (torso frame, m) -> robot joint targets (rad, config joint order)."""

    def retarget(self, keypoints: Mapping[str, object], side: str | None = None) -> np.ndarray: ...

    def reset(self) -> None: ...


def make_retargeter(config: RobotConfig, **options: object) -> Retargeter:
    """An :class:`IKRetargeter` (mode "ik") or :class:`JointMapRetargeter` (mode "jointmap").

    ``options`` go to the IK retargeter's constructor (iterations, posture_cost, ...).
    """
    mode = config.retarget.mode
    if config.retarget.arm not in ("left", "right"):
        raise ConfigError(f"robot '{config.name}': retarget.arm must be 'left' or 'right', got {config.retarget.arm!r}")
    if mode == "ik":
        from robots.retarget_ik import IKRetargeter  # mink is only needed in IK mode

        return IKRetargeter(config, **options)  # type: ignore[arg-type]
    if mode == "jointmap":
        if options:
            raise ConfigError(f"jointmap retargeting takes no options, got {sorted(options)}")
        from robots.retarget_jointmap import JointMapRetargeter

        return JointMapRetargeter(config)
    raise ConfigError(f"robot '{config.name}': unknown retarget.mode '{mode}'; choose one of {list(MODES)}")
