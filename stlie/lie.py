"""SO(3) and so(3): small pure functions, batched over leading axes, in numpy and torch.

Every function takes either numpy arrays or torch tensors and returns the same kind.
Rotations are 3x3 matrices acting on column vectors; tangent vectors are ``(..., 3)``
axis-angle vectors ``w = theta * axis``.

Numerics: ``exp`` and ``log`` switch to Taylor expansions near theta = 0 and keep a
"safe" value in the branch that is not taken, so autograd never sees a NaN. ``log``
goes through a unit quaternion (Shepperd's method) and ``atan2``, which stays accurate
near theta = pi where the paper's eq. 5 (``theta / (2 sin theta)``) divides by zero and
an unclipped ``arccos`` returns NaN.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

Array = Any  # np.ndarray | torch.Tensor

__all__ = [
    "hat",
    "vee",
    "exp",
    "log",
    "compose",
    "inverse",
    "between",
    "min_rotation",
    "matrix_to_quaternion",
    "quaternion_to_matrix",
    "project_to_so3",
    "geodesic_blend",
]


class _Ops:
    """The handful of array operations that differ between numpy and torch."""

    def __init__(self, x: Array):
        self.torch = isinstance(x, torch.Tensor)

    def eps(self, x: Array) -> float:
        dtype = x.dtype
        if self.torch:
            return {torch.float64: 1e-12, torch.float32: 1e-6, torch.float16: 1e-3, torch.bfloat16: 1e-2}.get(dtype, 1e-6)
        return 1e-12 if dtype == np.float64 else 1e-6

    def where(self, c, a, b):
        return torch.where(c, a, b) if self.torch else np.where(c, a, b)

    def sqrt(self, x):
        return torch.sqrt(x) if self.torch else np.sqrt(x)

    def atan2(self, y, x):
        return torch.atan2(y, x) if self.torch else np.arctan2(y, x)

    def cross(self, a, b):
        if self.torch:
            a, b = torch.broadcast_tensors(a, b)
            return torch.linalg.cross(a, b, dim=-1)
        # Written out: np.cross's generic broadcasting costs ~40 us a call, and this runs per bone per frame.
        a, b = np.broadcast_arrays(a, b)
        out = np.empty(a.shape, dtype=np.result_type(a, b))
        a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
        b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
        out[..., 0] = a1 * b2 - a2 * b1
        out[..., 1] = a2 * b0 - a0 * b2
        out[..., 2] = a0 * b1 - a1 * b0
        return out

    def stack(self, xs, axis):
        return torch.stack(xs, dim=axis) if self.torch else np.stack(xs, axis=axis)

    def sum(self, x, axis, keepdims=False):
        return x.sum(dim=axis, keepdim=keepdims) if self.torch else x.sum(axis=axis, keepdims=keepdims)

    def eye_like(self, x):
        shape = tuple(x.shape[:-1]) + (3, 3)
        if self.torch:
            return torch.eye(3, dtype=x.dtype, device=x.device).expand(shape)
        return np.broadcast_to(np.eye(3, dtype=x.dtype), shape)

    def swap(self, m):
        return m.transpose(-1, -2) if self.torch else np.swapaxes(m, -1, -2)

    def sin(self, x):
        return torch.sin(x) if self.torch else np.sin(x)

    def cos(self, x):
        return torch.cos(x) if self.torch else np.cos(x)

    def abs(self, x):
        return torch.abs(x) if self.torch else np.abs(x)


def _float(x: Array) -> Array:
    if isinstance(x, torch.Tensor):
        return x if x.is_floating_point() else x.double()
    x = np.asarray(x)
    return x if np.issubdtype(x.dtype, np.floating) else x.astype(np.float64)


def hat(w: Array) -> Array:
    """(..., 3) -> (..., 3, 3) skew-symmetric matrix with hat(w) @ v == cross(w, v)."""
    w = _float(w)
    o = _Ops(w)
    x, y, z = w[..., 0], w[..., 1], w[..., 2]
    if not o.torch:  # filled in place: four np.stack calls cost more than the arithmetic on a few bones
        out = np.zeros(w.shape + (3,), dtype=w.dtype)
        out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -z, y, -x
        out[..., 1, 0], out[..., 2, 0], out[..., 2, 1] = z, -y, x
        return out
    zero = x * 0
    rows = [o.stack([zero, -z, y], -1), o.stack([z, zero, -x], -1), o.stack([-y, x, zero], -1)]
    return o.stack(rows, -2)


def vee(m: Array) -> Array:
    """(..., 3, 3) -> (..., 3); the inverse of :func:`hat` (antisymmetric part only)."""
    m = _float(m)
    o = _Ops(m)
    return 0.5 * o.stack([m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1)


def exp(w: Array) -> Array:
    """Rodrigues' formula: (..., 3) axis-angle -> (..., 3, 3) rotation matrix."""
    w = _float(w)
    o = _Ops(w)
    theta2 = o.sum(w * w, -1)
    small = theta2 < o.eps(w) ** 0.5
    safe2 = o.where(small, theta2 * 0 + 1, theta2)
    safe = o.sqrt(safe2)
    # sin(t)/t and (1 - cos t)/t^2, with Taylor series for small t.
    a = o.where(small, 1 - theta2 / 6 + theta2 * theta2 / 120, o.sin(safe) / safe)
    b = o.where(small, 0.5 - theta2 / 24 + theta2 * theta2 / 720, (1 - o.cos(safe)) / safe2)
    k = hat(w)
    if not o.torch:  # hat(w)^2 = w w^T - |w|^2 I, without a batched matmul
        kk = w[..., :, None] * w[..., None, :]
        kk[..., [0, 1, 2], [0, 1, 2]] -= theta2[..., None]
        return o.eye_like(w) + a[..., None, None] * k + b[..., None, None] * kk
    return o.eye_like(w) + a[..., None, None] * k + b[..., None, None] * (k @ k)


def matrix_to_quaternion(m: Array) -> Array:
    """(..., 3, 3) rotation -> (..., 4) unit quaternion (w, x, y, z) with w >= 0.

    Shepperd's method: pick the largest of (w, x, y, z) to divide by, so every
    branch works with a denominator of at least 1/2.
    """
    m = _float(m)
    o = _Ops(m)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    tr = m00 + m11 + m22
    cands = o.stack([tr, m00, m11, m22], -1)
    if o.torch:
        choice = torch.argmax(cands, dim=-1)
    else:
        choice = np.argmax(cands, axis=-1)

    def safe_root(v):
        return o.sqrt(o.where(v > 0.25, v, v * 0 + 1.0))

    # Each branch: s = 2 * (the chosen component), guarded by safe_root when not chosen.
    s0 = 2 * safe_root(1 + tr)
    q0 = o.stack([s0 / 4, (m[..., 2, 1] - m[..., 1, 2]) / s0, (m[..., 0, 2] - m[..., 2, 0]) / s0, (m[..., 1, 0] - m[..., 0, 1]) / s0], -1)
    s1 = 2 * safe_root(1 + m00 - m11 - m22)
    q1 = o.stack([(m[..., 2, 1] - m[..., 1, 2]) / s1, s1 / 4, (m[..., 0, 1] + m[..., 1, 0]) / s1, (m[..., 0, 2] + m[..., 2, 0]) / s1], -1)
    s2 = 2 * safe_root(1 - m00 + m11 - m22)
    q2 = o.stack([(m[..., 0, 2] - m[..., 2, 0]) / s2, (m[..., 0, 1] + m[..., 1, 0]) / s2, s2 / 4, (m[..., 1, 2] + m[..., 2, 1]) / s2], -1)
    s3 = 2 * safe_root(1 - m00 - m11 + m22)
    q3 = o.stack([(m[..., 1, 0] - m[..., 0, 1]) / s3, (m[..., 0, 2] + m[..., 2, 0]) / s3, (m[..., 1, 2] + m[..., 2, 1]) / s3, s3 / 4], -1)
    c = choice[..., None]
    q = o.where(c == 0, q0, o.where(c == 1, q1, o.where(c == 2, q2, q3)))
    sign = o.where(q[..., :1] < 0, q[..., :1] * 0 - 1, q[..., :1] * 0 + 1)
    q = q * sign
    return q / o.sqrt(o.sum(q * q, -1, keepdims=True))


def quaternion_to_matrix(q: Array) -> Array:
    """(..., 4) quaternion (w, x, y, z), not necessarily unit -> (..., 3, 3) rotation."""
    q = _float(q)
    o = _Ops(q)
    q = q / o.sqrt(o.sum(q * q, -1, keepdims=True))
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        o.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        o.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        o.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ]
    return o.stack(rows, -2)


def log(m: Array) -> Array:
    """(..., 3, 3) rotation -> (..., 3) axis-angle with |w| <= pi; stable at 0 and pi."""
    q = matrix_to_quaternion(m)
    o = _Ops(q)
    w, v = q[..., 0], q[..., 1:]
    n2 = o.sum(v * v, -1)
    small = n2 < o.eps(q) ** 0.5
    n = o.sqrt(o.where(small, n2 * 0 + 1, n2))
    ws = o.where(small, w * 0 + 1, w)  # w ~ 1 when the angle is small (w >= 0 by construction)
    # theta = 2 atan2(|v|, w); scale = theta / |v|, Taylor 2/w (1 - n^2 / (3 w^2)) near |v| = 0.
    scale = o.where(small, 2 / ws * (1 - n2 / (3 * ws * ws)), 2 * o.atan2(n, w) / n)
    return scale[..., None] * v


def compose(a: Array, b: Array) -> Array:
    """Rotation a followed by... in matrix form: a @ b (apply b first, then a)."""
    return a @ b


def inverse(m: Array) -> Array:
    """Inverse of a rotation matrix (its transpose)."""
    return _Ops(m).swap(m)


def between(a: Array, b: Array) -> Array:
    """Relative rotation log(a^T b) as a tangent vector: the rotation taking frame a to frame b."""
    return log(inverse(a) @ b)


def _perpendicular(u: Array, o: _Ops) -> Array:
    """A unit vector perpendicular to unit u, chosen continuously away from a fixed axis."""
    ax = o.abs(u)
    # Cross with the basis vector least aligned with u.
    if o.torch:
        idx = torch.argmin(ax, dim=-1)
        basis = torch.nn.functional.one_hot(idx, 3).to(u.dtype)
    else:
        idx = np.argmin(ax, axis=-1)
        basis = np.eye(3, dtype=u.dtype)[idx]
    p = o.cross(u, basis)
    return p / o.sqrt(o.sum(p * p, -1, keepdims=True))


def min_rotation(u: Array, v: Array) -> Array:
    """The minimal rotation taking direction u to direction v, as an so(3) vector (paper eqs. 2-4).

    ``exp(min_rotation(u, v)) @ u_hat == v_hat``. The axis is u x v and the angle
    atan2(|u x v|, u . v), which is accurate everywhere. Parallel bones give 0;
    antiparallel bones (angle pi, where u x v vanishes and the axis is undefined) get
    a deterministic axis perpendicular to u instead of the wrong zero rotation.
    """
    u = _float(u)
    v = _float(v)
    o = _Ops(u)
    u = u / o.sqrt(o.sum(u * u, -1, keepdims=True))
    v = v / o.sqrt(o.sum(v * v, -1, keepdims=True))
    c = o.sum(u * v, -1)
    x = o.cross(u, v)
    n2 = o.sum(x * x, -1)
    near = n2 < o.eps(u) ** 0.5  # |u x v| < ~1e-3 (float64): Taylor for parallel bones
    parallel = near & (c > 0)
    degenerate = (n2 < o.eps(u) ** 1.5) & (c <= 0)  # exactly antiparallel: the axis is undefined
    n = o.sqrt(o.where(parallel | degenerate, n2 * 0 + 1, n2))
    cs = o.where(parallel, c, c * 0 + 1)
    # angle / |u x v| with angle = atan2(|u x v|, u . v); near 0 it is (1 - n^2 / (3 c^2)) / c.
    scale = o.where(parallel, (1 - n2 / (3 * cs * cs)) / cs, o.atan2(n, c) / n)
    w = scale[..., None] * x
    if not o.torch and not degenerate.any():
        return w  # the usual case: no antiparallel bone, so no fallback axis to build
    pi = torch.pi if o.torch else np.pi
    return o.where(degenerate[..., None], pi * _perpendicular(u, o), w)


def project_to_so3(m: Array) -> Array:
    """Nearest rotation matrix (SVD), for cleaning accumulated round-off."""
    if isinstance(m, torch.Tensor):
        u, _, vh = torch.linalg.svd(m)
        d = torch.sign(torch.linalg.det(u @ vh))
        u = torch.cat([u[..., :2], u[..., 2:] * d[..., None, None]], dim=-1)
        return u @ vh
    u, _, vh = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vh))
    u = np.concatenate([u[..., :2], u[..., 2:] * d[..., None, None]], axis=-1)
    return u @ vh


def _rotvec_to_quaternion(w: np.ndarray) -> np.ndarray:
    """(..., 3) axis-angle -> (..., 4) unit quaternion (w, x, y, z); sinc keeps sin(t/2)/t exact at t = 0."""
    t = np.sqrt(np.einsum("...i,...i->...", w, w))
    out = np.empty(w.shape[:-1] + (4,))
    out[..., 0] = np.cos(0.5 * t)
    out[..., 1:] = (0.5 * np.sinc(t / (2.0 * np.pi)))[..., None] * w
    return out


def _hamilton_tensor() -> np.ndarray:
    """T with (a b)_i = sum_jk T[i, j, k] a_j b_k: the Hamilton product (w, x, y, z) as one tensor."""
    t = np.zeros((4, 4, 4))
    for i, j, k, sign in ((0, 0, 0, 1), (0, 1, 1, -1), (0, 2, 2, -1), (0, 3, 3, -1),
                          (1, 0, 1, 1), (1, 1, 0, 1), (1, 2, 3, 1), (1, 3, 2, -1),
                          (2, 0, 2, 1), (2, 1, 3, -1), (2, 2, 0, 1), (2, 3, 1, 1),
                          (3, 0, 3, 1), (3, 1, 2, 1), (3, 2, 1, -1), (3, 3, 0, 1)):
        t[i, j, k] = sign
    return t


_HAMILTON = _hamilton_tensor()


def _quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 4) x (..., 4) -> (..., 4), broadcasting: a's left-multiplication matrix, then one product.

    Two einsum calls instead of 28 elementwise ones and a stack: a forecast's shrinkage blends
    a few hundred bones per call, where NumPy's per-call cost is most of the time.
    """
    left = np.einsum("ijk,...j->...ik", _HAMILTON, a)
    return np.einsum("...ik,...k->...i", left, b)


def _quaternion_to_rotvec(q: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternion -> (..., 3) axis-angle with angle <= pi (the sign of q does not matter).

    atan2 is exact for tiny |v| (atan2(n, w) / n -> 1 / w), so no series branch is needed.
    """
    w, v = np.abs(q[..., 0]), q[..., 1:] * np.where(q[..., :1] < 0.0, -1.0, 1.0)
    n = np.sqrt(np.einsum("...i,...i->...", v, v))
    return (2.0 * np.arctan2(n, w) / np.maximum(n, 1e-300))[..., None] * v


def geodesic_blend(w0: np.ndarray, w1: np.ndarray, s) -> np.ndarray:
    """Point s of the way from rotation w0 to w1 on SO(3), all as (..., 3) axis-angle: log(R0 exp(s log(R0^T R1))).

    NumPy only, through unit quaternions (slerp): no 3x3 matrices, so a forecast's few hundred
    bones blend in a fraction of the matrix route's time. ``s`` broadcasts against the leading axes.
    """
    q0 = _rotvec_to_quaternion(np.asarray(w0, dtype=float))
    q1 = _rotvec_to_quaternion(np.asarray(w1, dtype=float))
    conj = q0 * np.array([1.0, -1.0, -1.0, -1.0])
    rel = _quaternion_to_rotvec(_quaternion_multiply(conj, q1))  # log(R0^T R1), angle <= pi
    step = _rotvec_to_quaternion(np.asarray(s, dtype=float)[..., None] * rel)
    return _quaternion_to_rotvec(_quaternion_multiply(q0, step))
