"""Training losses: the paper's bone-length weighted error (eqs. 14-15) and plain L2.

Eq. 14-15 weight each rotation's squared error by the length of the chain it moves: an
error at a shoulder displaces the whole arm, one at the wrist only the hand. For bone
vectors (our arm representation) bone j carries its own length plus every bone below it;
for joint-local expmaps (the Human3.6M layout) joint j carries the bones of its subtree.
On a serial chain this is exactly Theta accumulating the successive bones of the chain;
on a branching one (the torso feeding both arms) it is its natural generalisation.
"""

from __future__ import annotations

import numpy as np
import torch

from stlie.skeleton import Skeleton


def _descendants(skeleton: Skeleton) -> list[set[int]]:
    kids: list[set[int]] = [set() for _ in skeleton.joint_names]
    for j in reversed(range(skeleton.num_joints)):
        p = skeleton.parents[j]
        if p >= 0:
            kids[p] |= {j} | kids[j]
    return kids


def bone_weights(skeleton: Skeleton) -> np.ndarray:
    """(B,) weights of the bone vectors (skeleton.bone_joints order), max 1."""
    bones = skeleton.bone_joints
    seg = dict(zip(bones, skeleton.segment_lengths))
    desc = _descendants(skeleton)
    w = np.array([seg[j] + sum(seg[d] for d in desc[j] if d in seg) for j in bones])
    return w / w.max()


def joint_weights(skeleton: Skeleton) -> np.ndarray:
    """(J,) weights of joint-local rotations (expmap layout): the bone lengths of each joint's subtree, max 1."""
    lengths = skeleton.bone_lengths
    w = np.array([sum(lengths[d] for d in desc) for desc in _descendants(skeleton)])
    return w / w.max()


def weighted_l2(pred: torch.Tensor, target: torch.Tensor, weights: torch.Tensor, horizon_weights: torch.Tensor | None = None) -> torch.Tensor:
    """Mean over batch and time of sum_d w_d (pred_d - target_d)^2 / sum_d w_d (time optionally weighted)."""
    per_frame = ((pred - target) ** 2 * weights).sum(-1) / weights.sum()  # [B, L]
    if horizon_weights is not None:
        per_frame = per_frame * horizon_weights[: per_frame.shape[1]]
    return per_frame.mean()


def make_loss_weights(kind: str, per_dim: np.ndarray, mask: np.ndarray) -> torch.Tensor:
    """Per-dim weights for ``kind`` ('bone_weighted' or 'l2'); masked dims (constant ones) get 0."""
    if kind == "l2":
        w = np.ones_like(per_dim)
    elif kind == "bone_weighted":
        w = per_dim.copy()
    else:
        raise ValueError(f"unknown loss '{kind}'; use 'bone_weighted' or 'l2'")
    return torch.tensor(w * mask, dtype=torch.float32)
