"""Arm-model errors on held-out sequences: hand (wrist) and elbow position error against horizon.

Windows are cut at a fixed stride from every validation sequence; predictions and truth
are rebuilt into keypoints in the torso frame with the ARM skeleton's fixed bone lengths,
so errors are in millimetres on a standard-sized operator, for every predictor alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stlie.features import arm_lie_to_torso_keypoints

HORIZONS_MS = (80, 160, 200, 320, 400, 560, 640, 720, 1000)
_WRISTS, _ELBOWS = [2, 5], [1, 4]


@dataclass
class ArmResult:
    method: str
    horizons_ms: tuple[int, ...]
    wrist_mm: list[float]  #: mean over windows and both wrists
    elbow_mm: list[float]
    windows: int
    wrist_rms_mm: list[float] | None = None  #: root mean square, what the live summary reports


def windows_from(seqs: list[np.ndarray], length: int, stride: int) -> np.ndarray:
    out = [s[i : i + length] for s in seqs for i in range(0, len(s) - length + 1, stride)]
    if not out:
        raise ValueError(f"no validation sequence holds {length} frames")
    return np.stack(out)


def horizon_frames(rate_hz: float, horizons_ms=HORIZONS_MS) -> list[int]:
    """Forecast frames scored for each horizon at ``rate_hz``; a window is ``observed + max(...)`` frames long."""
    return [max(1, int(round(h / 1000.0 * rate_hz))) for h in horizons_ms]


def evaluate(predictor, seqs: list[np.ndarray], rate_hz: float = 25.0, observed: int = 25, stride: int = 10, horizons_ms=HORIZONS_MS) -> ArmResult:
    frames = horizon_frames(rate_hz, horizons_ms)
    horizon = max(frames)
    wins = windows_from(seqs, observed + horizon, stride)
    obs, truth = wins[:, :observed], wins[:, observed:]
    if hasattr(predictor, "predict_batch") and predictor.min_window <= observed:  # its own tail of each window, as predict reads it
        tail = obs[:, observed - predictor.min_window :]
        pred = np.concatenate([predictor.predict_batch(tail[i : i + 256], horizon) for i in range(0, len(obs), 256)])
    else:
        pred = np.stack([predictor.predict(o, horizon) for o in obs])
    kp_p, kp_t = arm_lie_to_torso_keypoints(pred), arm_lie_to_torso_keypoints(truth)
    err = np.linalg.norm(kp_p - kp_t, axis=-1) * 1000.0  # (W, H, 6) mm
    idx = [f - 1 for f in frames]
    return ArmResult(
        getattr(predictor, "name", "?"), tuple(horizons_ms),
        [float(err[:, i][:, _WRISTS].mean()) for i in idx], [float(err[:, i][:, _ELBOWS].mean()) for i in idx], len(wins),
        [float(np.sqrt((err[:, i][:, _WRISTS] ** 2).mean())) for i in idx],
    )
