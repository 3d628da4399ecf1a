"""The robot descriptions shipped with the project (MJCF, ``robots/descriptions/*.xml``) and their forward kinematics.

Used by the IK retargeting, the safety layer's workspace box and the scoring on real
hardware, and by the simulated arms in ``sim/``: one description per robot for both.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np

from stlie.errors import ConfigError

#: Folder of the shipped MJCF models.
ASSET_DIR = Path(__file__).resolve().parent / "descriptions"


def available_models() -> list[str]:
    """Names of the shipped models (``robots/descriptions/*.xml``)."""
    return sorted(p.stem for p in ASSET_DIR.glob("*.xml"))


def model_path(name: str) -> Path:
    """Path of model ``name``; :class:`ConfigError` listing the known models if it is missing."""
    path = ASSET_DIR / f"{name}.xml"
    if not name or not path.is_file():
        raise ConfigError(
            f"unknown MuJoCo model '{name}'; shipped models: {', '.join(available_models()) or '(none)'} "
            f"(set 'model:' in the robot config to one of them)"
        )
    return path


def load_model(name: str) -> mujoco.MjModel:
    """Compile model ``name`` from ``robots/descriptions``."""
    path = model_path(name)
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except ValueError as exc:  # mujoco reports XML/compile errors as ValueError
        raise ConfigError(f"MuJoCo could not compile {path}: {exc}") from exc


class ForwardKinematics:
    """q (the given joints, rad) -> end-effector site position (m, base frame); other joints at the model's rest."""

    def __init__(self, model_name: str, joint_names: Sequence[str], ee_site: str = "ee_site"):
        self.model = load_model(model_name)
        self.data = mujoco.MjData(self.model)
        adr = []
        for j in joint_names:
            jid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, j)
            if jid < 0:
                raise ConfigError(f"joint '{j}' is not in MuJoCo model '{model_name}'")
            adr.append(int(self.model.jnt_qposadr[jid]))
        self._adr = np.asarray(adr, dtype=int)
        self._site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, ee_site)
        if self._site < 0:
            raise ConfigError(f"MuJoCo model '{model_name}' has no site '{ee_site}'")
        body, bodies = int(self.model.site_bodyid[self._site]), []
        while body > 0:  # the bodies from the base out to the end effector's
            bodies.append(body)
            body = int(self.model.body_parentid[body])
        self._chain = np.asarray(bodies[::-1], dtype=int)

    def __call__(self, q) -> np.ndarray:
        self.data.qpos[self._adr] = np.asarray(q, dtype=float)
        mujoco.mj_kinematics(self.model, self.data)
        return self.data.site_xpos[self._site].copy()

    def chain(self, q) -> np.ndarray:
        """(k, 3) positions (m, base frame) of the bodies from the base to the end effector, then the end-effector site."""
        ee = self(q)
        return np.vstack([self.data.xpos[self._chain], ee])
