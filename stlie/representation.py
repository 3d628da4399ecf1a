"""The paper's bone-to-bone Lie representation (section 3, eqs. 1-6) and its inverse.

For every bone of every chain, the so(3) vector of the minimal rotation that takes the
direction of its reference bone to its own direction, expressed in the reference bone's
frame. Bone lengths are kept fixed (the skeleton's rest lengths, or an operator's
measured lengths), so the vectors carry the pose and nothing else.

Frames. Each bone gets a frame whose x axis is the bone direction: F_j = F_ref @ exp(w_j)
with w_j = min_rotation(x, F_ref^T d_j). The minimal rotation transports the reference
frame without twist, so the frame is fixed by the directions alone (positions carry no
twist information).

How each chain's first bone is referenced: against the **torso frame**, built from the
positions themselves: origin at the skeleton's root joint (the hips for the body
skeletons, the shoulder midpoint for arm keypoints), z along world up, y the horizontal
direction from the right to the left torso joint (hips, or shoulders for arm keypoints)
and x = y cross z pointing forward. Global position and heading therefore drop out of the
representation, while leaning and tilting stay in it. A chain whose first joint hangs off
another chain (an arm off the spine) is referenced to that chain's bone frame instead.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stlie import lie
from stlie.errors import PoseError
from stlie.skeleton import Skeleton

_X = np.array([1.0, 0.0, 0.0])


@dataclass(frozen=True)
class TorsoFrame:
    origin: np.ndarray  #: (..., 3) world position of the root joint
    rotation: np.ndarray  #: (..., 3, 3) columns: forward, left, up in world coordinates

    def to_local(self, points: np.ndarray) -> np.ndarray:
        """World points (..., K, 3) -> torso coordinates."""
        return np.einsum("...ji,...kj->...ki", self.rotation, points - self.origin[..., None, :])

    def to_world(self, points: np.ndarray) -> np.ndarray:
        return np.einsum("...ij,...kj->...ki", self.rotation, points) + self.origin[..., None, :]


def _check(positions: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    positions = np.asarray(positions, dtype=float)
    if positions.shape[-2:] != (skeleton.num_joints, 3):
        raise PoseError(f"{skeleton.name} positions need shape (..., {skeleton.num_joints}, 3), got {positions.shape}")
    if not np.all(np.isfinite(positions)):
        raise PoseError("positions contain NaN or infinite values; fill or drop those frames first")
    return positions


def torso_frame(skeleton: Skeleton, positions: np.ndarray, up: tuple[float, float, float] | None = None) -> TorsoFrame:
    """The heading frame of each pose (see the module docstring)."""
    positions = _check(positions, skeleton)
    z = np.asarray(up if up is not None else skeleton.up, dtype=float)
    z = z / np.linalg.norm(z)
    side = positions[..., skeleton.torso_left, :] - positions[..., skeleton.torso_right, :]
    side = side - (side @ z)[..., None] * z
    n = np.linalg.norm(side, axis=-1, keepdims=True)
    if np.any(n < 1e-6):
        raise PoseError(
            f"cannot build a torso frame: joints '{skeleton.joint_names[skeleton.torso_left]}' and "
            f"'{skeleton.joint_names[skeleton.torso_right]}' are vertically aligned or coincide; check the up axis"
        )
    y = side / n
    x = np.cross(y, np.broadcast_to(z, y.shape))
    rot = np.stack([x, y, np.broadcast_to(z, y.shape)], axis=-1)
    return TorsoFrame(origin=positions[..., 0, :].copy(), rotation=rot)


def positions_to_lie(
    skeleton: Skeleton, positions: np.ndarray, up: tuple[float, float, float] | None = None
) -> tuple[np.ndarray, np.ndarray, TorsoFrame]:
    """Joint positions (..., J, 3) -> (bone vectors (..., B, 3), bone lengths (..., B), torso frame).

    Bones are in ``skeleton.bone_joints`` order (chain by chain). The lengths are the
    measured ones, returned so a caller can rebuild the input exactly; the model uses the
    vectors only.
    """
    frame = torso_frame(skeleton, positions, up)
    local = frame.to_local(positions)
    bones = skeleton.bone_joints
    lead = positions.shape[:-2]
    frames: dict[int, np.ndarray] = {}
    omegas = np.empty(lead + (len(bones), 3))
    lengths = np.empty(lead + (len(bones),))
    # Bone by bone in order of depth, every bone of one depth at once: a bone needs only its
    # reference bone's frame, which a shallower level has built.
    for joints, bases, refs, slots in _levels(skeleton):
        seg = local[..., joints, :] - local[..., bases, :]
        length = np.linalg.norm(seg, axis=-1)
        short = length < 1e-9
        if np.any(short):
            j = joints[int(np.flatnonzero(short.reshape(-1, len(joints)).any(axis=0))[0])]
            raise PoseError(f"bone ending at '{skeleton.joint_names[j]}' has zero length in some frame; the keypoints coincide")
        d = seg / length[..., None]
        if refs[0] < 0:  # the first level: the chains' first bones, against the torso frame
            d_ref, f_ref = d, None
        else:
            f_ref = np.stack([frames[r] for r in refs], axis=-3)
            d_ref = np.einsum("...ji,...j->...i", f_ref, d)
        w = lie.min_rotation(np.broadcast_to(_X, d_ref.shape), d_ref)
        r = _turn_x_to(d_ref) if np.all(d_ref[..., 0] > -0.9) else lie.exp(w)
        f = r if f_ref is None else f_ref @ r
        for k, j in enumerate(joints):
            frames[j] = f[..., k, :, :]
        omegas[..., slots, :] = w
        lengths[..., slots] = length
    return omegas, lengths, frame


def _turn_x_to(d: np.ndarray) -> np.ndarray:
    """exp(min_rotation(x, d)) for unit d (..., 3) in closed form: I + K + K^2 / (1 + d_x), K = hat(x cross d).

    Rodrigues' formula with sin and cos read off d itself (no trigonometry); 1 + d_x must stay
    away from 0, so callers keep d off -x (there ``lie.exp`` of the vector is used instead).
    """
    c, y, z = d[..., 0], d[..., 1], d[..., 2]
    k = 1.0 / (1.0 + c)
    r = np.empty(d.shape + (3,))
    r[..., :, 0] = d
    r[..., 0, 1], r[..., 0, 2] = -y, -z
    r[..., 1, 1], r[..., 2, 2] = 1.0 - y * y * k, 1.0 - z * z * k
    r[..., 1, 2] = r[..., 2, 1] = -y * z * k
    return r


_LEVEL_CACHE: dict[tuple, list] = {}


def _levels(skeleton: Skeleton) -> list[tuple[list[int], list[int], list[int], list[int]]]:
    """The bones grouped by depth below the torso frame: per level (end joints, base joints, reference bones, slots)."""
    key = (skeleton.name, tuple(skeleton.parents), skeleton.bone_joints)
    got = _LEVEL_CACHE.get(key)
    if got is None:
        bones = skeleton.bone_joints
        slot = {j: i for i, j in enumerate(bones)}
        depth: dict[int, int] = {}
        for j in sorted(bones):  # a bone's reference bone has a smaller joint index
            ref = skeleton.reference_bone(j)
            depth[j] = 0 if ref < 0 else depth[ref] + 1
        got = []
        for level in range(max(depth.values(), default=-1) + 1):
            joints = [j for j in sorted(bones) if depth[j] == level]
            got.append((joints, [skeleton.base_joint(j) for j in joints], [skeleton.reference_bone(j) for j in joints],
                        [slot[j] for j in joints]))
        _LEVEL_CACHE[key] = got
    return got


def lie_to_positions(
    skeleton: Skeleton,
    omegas: np.ndarray,
    lengths: np.ndarray | None = None,
    frame: TorsoFrame | None = None,
) -> np.ndarray:
    """Bone vectors (..., B, 3) -> joint positions (..., J, 3).

    Lengths default to the skeleton's rest segment lengths. Without ``frame`` the result is
    in torso coordinates (root at the origin, x forward, y left, z up); with it, in world
    coordinates. Joints outside the chains sit on their nearest rebuilt ancestor.
    """
    omegas = np.asarray(omegas, dtype=float)
    bones = skeleton.bone_joints
    if omegas.shape[-2:] != (len(bones), 3):
        raise PoseError(f"{skeleton.name} needs bone vectors of shape (..., {len(bones)}, 3), got {omegas.shape}")
    if not np.all(np.isfinite(omegas)):
        raise PoseError("bone vectors contain NaN or infinite values")
    lead = omegas.shape[:-2]
    if lengths is None:
        lengths = np.broadcast_to(skeleton.segment_lengths, lead + (len(bones),))
    slot = {j: i for i, j in enumerate(bones)}
    rots = lie.exp(omegas)
    pos = np.zeros(lead + (skeleton.num_joints, 3))
    frames: dict[int, np.ndarray] = {}
    done = {0}
    for j in range(1, skeleton.num_joints):
        if j not in slot:
            continue
        ref = skeleton.reference_bone(j)
        f = rots[..., slot[j], :, :] if ref < 0 else frames[ref] @ rots[..., slot[j], :, :]
        frames[j] = f
        pos[..., j, :] = pos[..., skeleton.base_joint(j), :] + lengths[..., slot[j], None] * f[..., :, 0]
        done.add(j)
    for j in range(1, skeleton.num_joints):  # joints outside the chains follow their parent
        if j not in done:
            pos[..., j, :] = pos[..., skeleton.parents[j], :]
    return pos if frame is None else frame.to_world(pos)


def chain_slices(skeleton: Skeleton) -> dict[str, slice]:
    """Chain name -> slice into the bone axis of the representation."""
    out, start = {}, 0
    for name, joints in skeleton.chains.items():
        out[name] = slice(start, start + len(joints))
        start += len(joints)
    return out


def lie_to_positions_torch(skeleton: Skeleton, omegas, lengths=None):
    """:func:`lie_to_positions` in torch, differentiable, torso coordinates: (..., B, 3) -> (..., J, 3).

    For position-space training losses (wrist and elbow error through the bone chain).
    """
    import torch

    bones = skeleton.bone_joints
    slot = {j: i for i, j in enumerate(bones)}
    if lengths is None:
        lengths = torch.as_tensor(skeleton.segment_lengths, dtype=omegas.dtype, device=omegas.device)
    rots = lie.exp(omegas)
    pos = [torch.zeros_like(omegas[..., 0, :])] + [None] * (skeleton.num_joints - 1)
    frames: dict[int, object] = {}
    for j in range(1, skeleton.num_joints):
        if j not in slot:
            continue
        ref = skeleton.reference_bone(j)
        f = rots[..., slot[j], :, :] if ref < 0 else frames[ref] @ rots[..., slot[j], :, :]
        frames[j] = f
        pos[j] = pos[skeleton.base_joint(j)] + lengths[..., slot[j], None] * f[..., :, 0]
    for j in range(1, skeleton.num_joints):
        if pos[j] is None:
            pos[j] = pos[skeleton.parents[j]]
    return torch.stack(pos, dim=-2)
