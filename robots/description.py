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


def reach_bounds(model: mujoco.MjModel, joint_names: Sequence[str], site: str) -> np.ndarray | None:
    """Per joint (in ``joint_names`` order), a bound on how far ``site`` moves per radian of it, in any configuration (m/rad).

    A hinge rotating by d moves a point at distance r from its axis by 2 r sin(d/2) <= r |d|, and
    r is at most the anchor's distance to the site: the sum of the rigid offsets from the anchor
    out along the chain (the joint's ``pos``, each child body's ``pos``, the site's ``pos``), which
    no joint angle changes. Moving several joints in turn, the site moves at most
    ``sum(bound * |dq|)``. None where that does not hold: a joint between the base and the site
    that is not a hinge or not among ``joint_names``.
    """
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
    if sid < 0:
        raise ConfigError(f"MuJoCo model has no site '{site}'")
    index = {}
    for k, name in enumerate(joint_names):
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if j < 0:
            raise ConfigError(f"joint '{name}' is not in the MuJoCo model")
        index[j] = k
    bounds = np.zeros(len(joint_names))
    below = float(np.linalg.norm(model.site_pos[sid]))  # from the current body's origin out to the site
    body = int(model.site_bodyid[sid])
    while body > 0:
        for j in range(model.body_jntadr[body], model.body_jntadr[body] + model.body_jntnum[body]):
            if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE or j not in index:
                return None
            bounds[index[j]] = float(np.linalg.norm(model.jnt_pos[j])) + below
        below += float(np.linalg.norm(model.body_pos[body]))
        body = int(model.body_parentid[body])
    return bounds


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
