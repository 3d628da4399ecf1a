"""Skeletons: joint names, parents, rest offsets, named kinematic chains; expmap forward kinematics.

Three skeletons ship with the project:

* ``H36M``: Human3.6M's 32 joints (Martinez et al. offsets, metres).
* ``CMU``: the 38-joint CMU mocap skeleton of the Li et al. 2018 expmap split (metres).
* ``ARM``: the arm-keypoint skeleton that trackers and the assembly data give (left and
  right shoulder, elbow, wrist), plus a virtual root at the shoulder midpoint. ``ARM_HANDS``
  adds a hand keypoint at the end of each arm.

Every bone is the segment parent(j) -> j of a joint j with a non-zero rest offset. Chains
group joints (their incoming bones) for the decoder and the loss: for the body skeletons the
paper's five chains (two legs, spine, two arms); for the arm skeletons a torso chain (the two
clavicles) and one chain per arm.

The datasets' native form is joint-local exponential maps: column block ``3 + 3j`` holds the
axis-angle rotation of joint ``j`` relative to its parent, columns 0-2 the root position.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stlie import lie
from stlie.errors import PoseError


@dataclass(frozen=True)
class Skeleton:
    name: str
    joint_names: tuple[str, ...]
    parents: tuple[int, ...]  #: parent index per joint, -1 for the root
    offsets: np.ndarray  #: (J, 3) rest offset of each joint in its parent's frame, metres
    chains: dict[str, tuple[int, ...]]  #: chain name -> joints whose incoming bones form it, root side first
    torso_left: int  #: joint on the left side that, with torso_right, defines heading
    torso_right: int
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)  #: world up in the skeleton's position frame
    #: keypoint joints of each arm, for trackers and retargeting: shoulder, elbow, wrist[, hand]
    arm_joints: dict[str, tuple[int, ...]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        j = len(self.joint_names)
        if len(self.parents) != j or self.offsets.shape != (j, 3):
            raise ValueError(f"skeleton {self.name}: parents/offsets must have one entry per joint ({j})")
        for i, p in enumerate(self.parents):
            if p >= i:
                raise ValueError(f"skeleton {self.name}: joint {i} has parent {p}; parents must come first")

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def bone_lengths(self) -> np.ndarray:
        """(J,) rest length of the bone ending at each joint (0 for the root and zero offsets)."""
        return np.linalg.norm(self.offsets, axis=-1)

    @property
    def bone_joints(self) -> tuple[int, ...]:
        """Joints of the bones used by the Lie representation, in chain order."""
        return tuple(j for chain in self.chains.values() for j in chain)

    def reference_bone(self, j: int) -> int:
        """The bone (by its end joint) whose frame bone j is measured in, or -1 for the torso frame."""
        p = self.base_joint(j)
        return p if p in self.bone_joints else -1

    def base_joint(self, j: int) -> int:
        """Where bone j starts: the nearest ancestor that is a chain joint, else the root.

        Joints outside the chains (coincident joints such as CMU's clavicle origins, or
        H3.6M's 0.1 mm "Spine") are folded into the segment that passes through them.
        """
        chain_joints = set(self.bone_joints)
        p = self.parents[j]
        while p > 0 and p not in chain_joints:
            p = self.parents[p]
        return max(p, 0)

    @property
    def segment_lengths(self) -> np.ndarray:
        """(B,) rest length of each representation bone base_joint(j) -> j, in bone_joints order."""
        rest = self.rest_positions()
        return np.array([np.linalg.norm(rest[j] - rest[self.base_joint(j)]) for j in self.bone_joints])

    def index(self, name: str) -> int:
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise KeyError(f"skeleton {self.name} has no joint '{name}'; joints: {', '.join(self.joint_names)}") from None

    def rest_positions(self) -> np.ndarray:
        """(J, 3) joint positions of the zero pose (every joint rotation the identity)."""
        pos = np.zeros((self.num_joints, 3))
        for j, p in enumerate(self.parents):
            if p >= 0:
                pos[j] = pos[p] + self.offsets[j]
        return pos


# --- Human3.6M -------------------------------------------------------------------------

_H36M_NAMES = (
    "Hips", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase", "RightToeSite",
    "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "LeftToeSite",
    "Spine", "Spine1", "Neck", "Head", "HeadSite",
    "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "LeftHandThumb", "LeftThumbSite", "L_Wrist_End", "LeftWristSite",
    "RightShoulder", "RightArm", "RightForeArm", "RightHand", "RightHandThumb", "RightThumbSite", "R_Wrist_End", "RightWristSite",
)  # fmt: skip
# 1-based parents from Martinez's forward_kinematics.py (also in the dataset README).
_H36M_PARENTS = tuple(p - 1 for p in (0, 1, 2, 3, 4, 5, 1, 7, 8, 9, 10, 1, 12, 13, 14, 15, 13, 17, 18, 19, 20, 21, 20, 23, 13, 25, 26, 27, 28, 29, 28, 31))
# Martinez's H3.6M rest offsets in mm (the numbers behind the bone-length table of the reference).
_H36M_OFFSETS_MM = np.array([
    [0, 0, 0], [-132.948591, 0, 0], [0, -442.894612, 0], [0, -454.206447, 0], [0, 0, 162.767078], [0, 0, 74.999437],
    [132.948826, 0, 0], [0, -442.894413, 0], [0, -454.20659, 0], [0, 0, 162.767426], [0, 0, 74.999948],
    [0, 0.1, 0], [0, 233.383263, 0], [0, 257.077681, 0], [0, 121.134938, 0], [0, 115.002227, 0],
    [0, 257.077681, 0], [0, 151.034226, 0], [0, 278.882773, 0], [0, 251.733451, 0], [0, 0, 0], [0, 0, 99.999627], [0, 100.000188, 0], [0, 0, 0],
    [0, 257.077681, 0], [0, 151.031437, 0], [0, 278.892924, 0], [0, 251.72868, 0], [0, 0, 0], [0, 0, 99.999888], [0, 137.499922, 0], [0, 0, 0],
])  # fmt: skip

H36M = Skeleton(
    name="h36m",
    joint_names=_H36M_NAMES,
    parents=_H36M_PARENTS,
    offsets=_H36M_OFFSETS_MM / 1000.0,
    chains={
        "spine": (12, 13, 14, 15),
        "right_leg": (1, 2, 3, 4, 5),
        "left_leg": (6, 7, 8, 9, 10),
        "left_arm": (16, 17, 18, 19),
        "right_arm": (24, 25, 26, 27),
    },
    torso_left=6,
    torso_right=1,
    arm_joints={"left": (17, 18, 19), "right": (25, 26, 27)},
)

# --- CMU ---------------------------------------------------------------------------------

_CMU_NAMES = (
    "root", "lhip_origin", "lhipjoint", "lknee", "lankle", "ltoes", "ltoes_end",
    "rhip_origin", "rhipjoint", "rknee", "rankle", "rtoes", "rtoes_end",
    "spine_origin", "lowerback", "thorax", "neck_origin", "lowerneck", "upperneck", "head",
    "lclavicle_origin", "lshoulder", "lelbow", "lwrist", "lwrist_site", "lhand", "lfingers", "lthumb_origin", "lthumb",
    "rclavicle_origin", "rshoulder", "relbow", "rwrist", "rwrist_site", "rhand", "rfingers", "rthumb_origin", "rthumb",
)  # fmt: skip
_CMU_PARENTS = tuple(p - 1 for p in (0, 1, 2, 3, 4, 5, 6, 1, 8, 9, 10, 11, 12, 1, 14, 15, 16, 17, 18, 19, 16, 21, 22, 23, 24, 25, 26, 24, 28, 16, 30, 31, 32, 33, 34, 35, 33, 37))
# Rest offsets of the LTD/DMGNN CMU utilities (a factor of 70 on the raw values, which gives mm).
_CMU_OFFSETS_RAW = np.array([
    [0, 0, 0], [0, 0, 0], [1.65674, -1.80282, 0.62477], [2.5972, -7.13576, 0], [2.49236, -6.8477, 0], [0.19704, -0.54136, 2.14581], [0, 0, 1.11249],
    [0, 0, 0], [-1.6107, -1.80282, 0.62476], [-2.59502, -7.12977, 0], [-2.4678, -6.78024, 0], [-0.23024, -0.63258, 2.13368], [0, 0, 1.11569],
    [0, 0, 0], [0.01961, 2.0545, -0.14112], [0.01021, 2.06436, -0.05921], [0, 0, 0], [0.00713, 1.56711, 0.14968], [0.03429, 1.56041, -0.10006], [0.01305, 1.6256, -0.05265],
    [0, 0, 0], [3.54205, 0.90436, -0.17364], [4.86513, 0, 0], [3.35554, 0, 0], [0, 0, 0], [0.66117, 0, 0], [0.53306, 0, 0], [0, 0, 0], [0.5412, 0, 0.5412],
    [0, 0, 0], [-3.49802, 0.75994, -0.32616], [-5.02649, 0, 0], [-3.36431, 0, 0], [0, 0, 0], [-0.73041, 0, 0], [-0.58887, 0, 0], [0, 0, 0], [-0.59786, 0, 0.59786],
])  # fmt: skip

CMU = Skeleton(
    name="cmu",
    joint_names=_CMU_NAMES,
    parents=_CMU_PARENTS,
    offsets=_CMU_OFFSETS_RAW * 70.0 / 1000.0,
    chains={
        "spine": (14, 15, 17, 18, 19),
        "left_leg": (2, 3, 4, 5, 6),
        "right_leg": (8, 9, 10, 11, 12),
        "left_arm": (21, 22, 23, 25, 26),
        "right_arm": (30, 31, 32, 34, 35),
    },
    torso_left=2,
    torso_right=8,
    arm_joints={"left": (21, 22, 23, 25), "right": (30, 31, 32, 34)},
)

# --- Arm keypoints -------------------------------------------------------------------------

#: Keypoint order of arm trackers and of the assembly data after loading (shoulder, elbow, wrist per side).
ARM_KEYPOINTS = ("left_shoulder", "left_elbow", "left_wrist", "right_shoulder", "right_elbow", "right_wrist")
ARM_HAND_KEYPOINTS = ARM_KEYPOINTS + ("left_hand", "right_hand")

# Default adult proportions (m); the Lie representation only keeps directions, so these are the
# fixed bone lengths used when rebuilding positions without an operator calibration.
_CLAVICLE, _UPPER_ARM, _FOREARM, _HAND = 0.18, 0.29, 0.26, 0.08


def _arm_skeleton(with_hands: bool) -> Skeleton:
    names = ("torso",) + ARM_KEYPOINTS + (("left_hand", "right_hand") if with_hands else ())
    parents = [-1, 0, 1, 2, 0, 4, 5]
    # Rest pose: arms hanging down beside the body; x forward, y left, z up.
    offsets = [[0, 0, 0], [0, _CLAVICLE, 0], [0, 0, -_UPPER_ARM], [0, 0, -_FOREARM],
               [0, -_CLAVICLE, 0], [0, 0, -_UPPER_ARM], [0, 0, -_FOREARM]]  # fmt: skip
    chains = {"torso": (1, 4), "left_arm": (2, 3), "right_arm": (5, 6)}
    arms = {"left": (1, 2, 3), "right": (4, 5, 6)}
    if with_hands:
        parents += [3, 6]
        offsets += [[0, 0, -_HAND], [0, 0, -_HAND]]
        chains = {"torso": (1, 4), "left_arm": (2, 3, 7), "right_arm": (5, 6, 8)}
        arms = {"left": (1, 2, 3, 7), "right": (4, 5, 6, 8)}
    return Skeleton(
        name="arm_hands" if with_hands else "arm",
        joint_names=names,
        parents=tuple(parents),
        offsets=np.array(offsets, dtype=float),
        chains=chains,
        torso_left=1,
        torso_right=4,
        up=(0.0, 0.0, 1.0),
        arm_joints=arms,
    )


ARM = _arm_skeleton(with_hands=False)
ARM_HANDS = _arm_skeleton(with_hands=True)

SKELETONS: dict[str, Skeleton] = {s.name: s for s in (H36M, CMU, ARM, ARM_HANDS)}


def get_skeleton(name: str) -> Skeleton:
    try:
        return SKELETONS[name]
    except KeyError:
        raise KeyError(f"unknown skeleton '{name}'; known: {', '.join(SKELETONS)}") from None


def arm_keypoints_with_root(keypoints: np.ndarray) -> np.ndarray:
    """(..., 6 or 8, 3) tracker keypoints (ARM_KEYPOINTS order) -> (..., 7 or 9, 3) ARM skeleton joints.

    Prepends the virtual root, the midpoint of the two shoulders.
    """
    keypoints = np.asarray(keypoints, dtype=float)
    if keypoints.shape[-2:] not in ((6, 3), (8, 3)):
        raise PoseError(f"arm keypoints must have shape (..., 6, 3) or (..., 8, 3), got {keypoints.shape}")
    root = 0.5 * (keypoints[..., 0, :] + keypoints[..., 3, :])
    if keypoints.shape[-2] == 6:
        return np.concatenate([root[..., None, :], keypoints], axis=-2)
    return np.concatenate([root[..., None, :], keypoints[..., :6, :], keypoints[..., 6:, :]], axis=-2)


# --- Expmap forward kinematics ---------------------------------------------------------------


def expmap_columns(skeleton: Skeleton) -> int:
    return 3 + 3 * skeleton.num_joints


def forward_kinematics(skeleton: Skeleton, frames: np.ndarray, use_root_position: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Joint-local expmaps (..., 3 + 3J) -> joint positions (..., J, 3) and global rotations (..., J, 3, 3).

    Same maths as Martinez's ``fkl`` (which uses row vectors): joint j's rotation in its
    parent's frame is exp(w_j)^T in column-vector form, and x_j = x_p + A_p o_j. Root
    position is applied only when asked: H3.6M stores a per-frame increment there.
    """
    frames = np.asarray(frames, dtype=float)
    if frames.shape[-1] != expmap_columns(skeleton):
        raise PoseError(f"{skeleton.name} expmap frames need {expmap_columns(skeleton)} columns, got {frames.shape[-1]}")
    if not np.all(np.isfinite(frames)):
        raise PoseError("expmap frames contain NaN or infinite values; clean the input first")
    lead = frames.shape[:-1]
    local = lie.exp(frames[..., 3:].reshape(lead + (skeleton.num_joints, 3)))
    local = np.swapaxes(local, -1, -2)
    rot = np.empty(lead + (skeleton.num_joints, 3, 3))
    pos = np.empty(lead + (skeleton.num_joints, 3))
    for j, p in enumerate(skeleton.parents):
        if p < 0:
            rot[..., j, :, :] = local[..., j, :, :]
            pos[..., j, :] = skeleton.offsets[j] + (frames[..., :3] if use_root_position else 0.0)
        else:
            rot[..., j, :, :] = rot[..., p, :, :] @ local[..., j, :, :]
            pos[..., j, :] = pos[..., p, :] + rot[..., p, :, :] @ skeleton.offsets[j]
    return pos, rot


def arm_keypoints_from_body(skeleton: Skeleton, positions: np.ndarray, with_hands: bool = False) -> np.ndarray:
    """Body joint positions (..., J, 3) -> arm keypoints (..., 6 or 8, 3) in ARM_KEYPOINTS order.

    The result is rotated into a z-up frame (x, y, z) -> matching the ARM skeleton, so the
    same arm model serves mocap and trackers.
    """
    if not skeleton.arm_joints:
        raise KeyError(f"skeleton {skeleton.name} has no arm keypoints")
    n = 4 if with_hands else 3
    left, right = skeleton.arm_joints["left"], skeleton.arm_joints["right"]
    if len(left) < n:
        raise KeyError(f"skeleton {skeleton.name} has no hand keypoints")
    idx = list(left[:3]) + list(right[:3]) + ([left[3], right[3]] if with_hands else [])
    kp = positions[..., idx, :]
    return to_z_up(kp, skeleton.up)


def to_z_up(points: np.ndarray, up: tuple[float, float, float]) -> np.ndarray:
    """Rotate points so that the given ``up`` direction becomes +z (minimal rotation)."""
    up_v = np.asarray(up, dtype=float)
    r = lie.exp(lie.min_rotation(up_v, np.array([0.0, 0.0, 1.0])))
    return points @ r.T
