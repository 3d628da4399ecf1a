"""Simple predictors on so(3) vectors: hold the last pose, constant velocity, damped velocity.

All work on rotations per triplet (one so(3) vector per bone or joint) on the group, not by
adding axis-angle vectors: the step between the last two frames is log(R_{t-1}^T R_t), and
the forecast composes it onto the last rotation.
"""

from __future__ import annotations

import numpy as np

from stlie import lie


def _as_rotations(window: np.ndarray) -> np.ndarray:
    t, d = window.shape[-2:]
    if d % 3:
        raise ValueError(f"baselines need so(3) triplets; got {d} dims")
    return window.reshape(window.shape[:-1] + (d // 3, 3))


def zero_velocity(window: np.ndarray, horizon: int) -> np.ndarray:
    """(..., T, D) -> (..., horizon, D): the last observed frame repeated (= no compensation)."""
    last = window[..., -1:, :]
    return np.repeat(last, horizon, axis=-2)


def damped_velocity(window: np.ndarray, horizon: int, damping: float = 1.0) -> np.ndarray:
    """Rotate on from the last frame by the last step, scaled by damping**k at step k.

    damping = 1 is constant velocity in the Lie algebra; damping < 1 slows to a stop
    (total travel ``damping / (1 - damping)`` steps), which is kinder to long horizons.
    """
    if window.shape[-2] < 2:
        raise ValueError("velocity baselines need at least 2 observed frames")
    w = _as_rotations(window)
    r_last = lie.exp(w[..., -1, :, :])
    step = lie.log(np.swapaxes(lie.exp(w[..., -2, :, :]), -1, -2) @ r_last)  # body-frame step
    k = np.arange(1, horizon + 1, dtype=float)
    travel = k if damping == 1.0 else damping * (1 - damping**k) / (1 - damping)
    # (..., H, J, 3): R_last exp(travel_k * step)
    inc = lie.exp(travel[:, None, None] * step[..., None, :, :])
    out = lie.log(r_last[..., None, :, :, :] @ inc)
    return out.reshape(out.shape[:-2] + (-1,))


def constant_velocity(window: np.ndarray, horizon: int) -> np.ndarray:
    return damped_velocity(window, horizon, damping=1.0)
