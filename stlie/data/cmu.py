"""CMU mocap expmap sequences (Li et al. 2018 8-action subset, 117 columns, 120 Hz).

Columns 0-2 are the root position, then 38 axis-angle triplets (root rotation first),
each relative to its parent. Only the training split is shared; :func:`train_val_split`
holds out the highest-numbered take of each action for validation.

Resampling to another rate interpolates rotations on SO(3) (quaternion slerp per joint,
with sign continuity) and the root position linearly: lerping axis-angle vectors directly
is wrong across the +-pi wrap, where (pi-e)*n and -(pi-e)*n are nearly the same rotation.
"""

from __future__ import annotations

import os
import re
from fractions import Fraction
from pathlib import Path
from typing import Literal

import numpy as np

from stlie.data.paths import dataset_dir
from stlie.data.textfile import read_table
from stlie.errors import DataError

FOLDER = "cmu_mocap_expmap"
COLUMNS = 117
RATE_HZ = 120.0
#: The benchmark's 8 actions; washwindow has no training take in the shared copy.
ACTIONS = ("basketball", "basketball_signal", "directing_traffic", "jumping", "running", "soccer",
           "walking", "washwindow")
#: Leading columns that are positions (interpolated linearly); the rest are axis-angle triplets.
POSITION_COLUMNS = 3

Key = tuple[str, int]


def _train_dir(root: str | os.PathLike) -> Path:
    return dataset_dir(root, FOLDER) / "train"


def _check_action(action: str) -> str:
    if action not in ACTIONS:
        raise DataError(f"unknown CMU action {action!r}; valid actions are {', '.join(ACTIONS)}")
    return action


def takes(root: str | os.PathLike, action: str) -> list[int]:
    """The take numbers present for ``action``, sorted (may be empty, e.g. washwindow)."""
    _check_action(action)
    folder = _train_dir(root) / action
    pattern = re.compile(rf"^{re.escape(action)}_(\d+)\.txt(\.gz)?$")
    found = {int(m.group(1)) for p in folder.glob("*.txt*") if (m := pattern.match(p.name))}
    return sorted(found)


def load_sequence(root: str | os.PathLike, action: str, take: int) -> np.ndarray:
    """Load one take as ``(N, 117)`` float64 at 120 Hz."""
    _check_action(action)
    folder = _train_dir(root) / action
    gz, plain = folder / f"{action}_{take}.txt.gz", folder / f"{action}_{take}.txt"
    path = plain if not gz.exists() and plain.exists() else gz
    if not path.exists():
        have = takes(root, action)
        raise DataError(f"CMU file {path} is missing; takes present for {action}: {have or 'none'} "
                        f"(the shared copy lacks some files, see {FOLDER}/README.md)")
    return read_table(path, COLUMNS, ",")


def load_all(root: str | os.PathLike) -> dict[Key, np.ndarray]:
    """Every take present: ``{(action, take): (N, 117)}`` at 120 Hz."""
    out = {(a, t): load_sequence(root, a, t) for a in ACTIONS for t in takes(root, a)}
    if not out:
        raise DataError(f"no CMU takes found under {_train_dir(root)}; check the data folder")
    return out


def train_val_split(root: str | os.PathLike) -> tuple[list[Key], list[Key]]:
    """Hold out the highest-numbered take of each action for validation.

    An action with a single take keeps it for training (nothing to validate on); an action
    with none (washwindow) is absent from both lists.
    """
    train, val = [], []
    for action in ACTIONS:
        present = takes(root, action)
        if len(present) >= 2:
            train += [(action, t) for t in present[:-1]]
            val.append((action, present[-1]))
        else:
            train += [(action, t) for t in present]
    return train, val


# --- rotation helpers (small and private; the project's Lie module may supersede them) ---

def _expmap_to_quat(w: np.ndarray) -> np.ndarray:
    """Axis-angle ``(..., 3)`` -> unit quaternion ``(..., 4)`` as (w, x, y, z)."""
    theta = np.linalg.norm(w, axis=-1, keepdims=True)
    half = 0.5 * theta
    # sin(theta/2)/theta, with its Taylor series near 0
    small = theta < 1e-8
    k = np.where(small, 0.5 - theta**2 / 48.0, np.sin(half) / np.where(small, 1.0, theta))
    return np.concatenate([np.cos(half), k * w], axis=-1)


def _quat_to_expmap(q: np.ndarray) -> np.ndarray:
    """Unit quaternion -> axis-angle with angle in [0, pi]."""
    q = np.where(q[..., :1] < 0, -q, q)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    theta = 2.0 * np.arctan2(s, q[..., :1])
    small = s < 1e-8
    k = np.where(small, 2.0 / np.maximum(q[..., :1], 1e-12), theta / np.where(small, 1.0, s))
    return k * v


def _slerp(q0: np.ndarray, q1: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Shortest-path slerp between unit quaternions (broadcast over leading axes)."""
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)  # q and -q are one rotation: take the short arc
    dot = np.clip(np.abs(dot), -1.0, 1.0)
    omega = np.arccos(dot)
    sin = np.sin(omega)
    near = sin < 1e-6
    a = np.where(near, 1.0 - t, np.sin((1.0 - t) * omega) / np.where(near, 1.0, sin))
    b = np.where(near, t, np.sin(t * omega) / np.where(near, 1.0, sin))
    out = a * q0 + b * q1
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def decimate(array: np.ndarray, factor: int) -> np.ndarray:
    """Keep every ``factor``-th frame, starting at frame 0 (the literature's 2x subsampling)."""
    if isinstance(factor, bool) or not isinstance(factor, int) or factor < 1:
        raise DataError(f"decimation factor must be a positive integer, not {factor!r}")
    return np.asarray(array)[::factor]


def resample(array: np.ndarray, src_hz: float, dst_hz: float,
             method: Literal["auto", "slerp", "decimate"] = "auto",
             position_columns: int = POSITION_COLUMNS) -> np.ndarray:
    """Resample an expmap sequence ``(N, P + 3J)`` from ``src_hz`` to ``dst_hz``.

    Output frame k is at time k / dst_hz (frame 0 kept), up to the last source frame.
    ``"slerp"`` interpolates each joint's rotation on SO(3) and the first ``position_columns``
    columns linearly; ``"decimate"`` keeps every (src/dst)-th frame and needs an integer
    ratio; ``"auto"`` decimates when the ratio is an integer and slerps otherwise. No
    anti-alias filter is applied (the literature subsamples the same way). Interpolated
    rotations come out with angles in [0, pi], the branch the source files use.
    """
    x = np.asarray(array, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] < position_columns or (x.shape[1] - position_columns) % 3:
        raise DataError(f"resample expects (frames, {position_columns} + 3*joints) columns, got shape {x.shape}")
    if not (src_hz > 0 and dst_hz > 0):
        raise DataError(f"frame rates must be positive, got {src_hz} -> {dst_hz} Hz")
    ratio = Fraction(src_hz).limit_denominator(10_000) / Fraction(dst_hz).limit_denominator(10_000)
    integer = ratio.denominator == 1
    if method == "decimate" or (method == "auto" and integer):
        if not integer:
            raise DataError(f"{src_hz} -> {dst_hz} Hz is not an integer ratio; use method='slerp'")
        return decimate(x, int(ratio))
    if method not in ("auto", "slerp"):
        raise DataError(f"unknown resample method {method!r}; use 'auto', 'slerp' or 'decimate'")
    n = len(x)
    if n == 0:
        return x.copy()
    count = int(np.floor((n - 1) * dst_hz / src_hz + 1e-9)) + 1
    pos = np.arange(count) * (src_hz / dst_hz)
    lo = np.minimum(np.floor(pos + 1e-9).astype(int), n - 1)
    hi = np.minimum(lo + 1, n - 1)
    t = np.clip(pos - lo, 0.0, 1.0)[:, None]
    p = position_columns
    out = np.empty((count, x.shape[1]))
    out[:, :p] = (1.0 - t) * x[lo, :p] + t * x[hi, :p]
    w0 = x[lo, p:].reshape(count, -1, 3)
    w1 = x[hi, p:].reshape(count, -1, 3)
    q = _slerp(_expmap_to_quat(w0), _expmap_to_quat(w1), t[:, :, None])
    out[:, p:] = _quat_to_expmap(q).reshape(count, -1)
    exact = t[:, 0] < 1e-9
    out[exact] = x[lo[exact]]  # frames that land on a source frame reproduce it bit for bit
    return out
