"""The Human3.6M short/long-term angle-error protocol (Martinez et al. 2017; SRNN windows).

S5, sub-actions 1 and 2, 8 windows per action (seed 1234567890): 49 encoder frames, one
seed frame, 100 target frames at 25 fps. For every frame the prediction and ground truth
are converted to Euler angles per joint (root excluded); the error is the L2 norm over the
dimensions whose ground truth moves (std > 1e-4 over the target frames), averaged over the
8 windows and reported at 80, 160, 320, 400, 560, 640, 720 and 1000 ms.

``metric="paper-compat"`` reproduces the official ST-HRN/HMR code: only the last predicted
frame is converted to Euler angles, every other frame is compared as raw expmap numbers.
It exists so our numbers can sit beside the paper's table like for like; it is not an
angle error and is labelled as such wherever it is printed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stlie.data import h36m
from stlie.evaluation.euler import expmap_frames_to_euler

HORIZONS_MS = (80, 160, 320, 400, 560, 640, 720, 1000)
FRAME_MS = 40.0
METRICS = ("euler", "paper-compat")


def horizon_frames(horizons_ms=HORIZONS_MS) -> list[int]:
    """0-based frame index of each horizon (80 ms -> frame 1, 1000 ms -> frame 24)."""
    return [int(round(h / FRAME_MS)) - 1 for h in horizons_ms]


def window_error(pred: np.ndarray, gt: np.ndarray, metric: str = "euler") -> np.ndarray:
    """(L, 99) predicted and true expmap frames -> (L,) per-frame error."""
    if metric not in METRICS:
        raise ValueError(f"unknown metric '{metric}'; use one of {METRICS}")
    gt_e = expmap_frames_to_euler(gt)
    if metric == "euler":
        pred_e = expmap_frames_to_euler(pred)
    else:  # the official code: root zeroed, raw expmap except the last frame
        pred_e = pred.copy()
        pred_e[:, :6] = 0.0
        pred_e[-1] = expmap_frames_to_euler(pred[-1])
        gt_raw = gt.copy()
        gt_raw[:, :6] = 0.0
        gt_raw[-1] = gt_e[-1]
        gt_e = gt_raw
    used = np.flatnonzero(np.std(gt_e, axis=0) > 1e-4)
    return np.sqrt(((pred_e[:, used] - gt_e[:, used]) ** 2).sum(axis=1))


@dataclass
class ProtocolResult:
    metric: str
    method: str
    per_action: dict[str, list[float]]  #: action -> error at each horizon
    missing: list[str] = field(default_factory=list)

    @property
    def average(self) -> list[float]:
        return list(np.mean(list(self.per_action.values()), axis=0))


def evaluate(predictor, root, metric: str = "euler", target_len: int = 100, actions=None) -> ProtocolResult:
    """Run ``predictor`` (stlie.models.predictor interface, h36m_expmap format) on every SRNN window."""
    windows, report = h36m.srnn_test_set(root, target_len=target_len)
    frames = horizon_frames()
    out = {}
    for action, w in windows.items():
        if actions and action not in actions:
            continue
        errs = []
        for k in range(len(w.windows)):
            observed = w.windows[k, :50]
            gt = w.windows[k, 50:]
            pred = predictor.predict(observed, target_len)
            errs.append(window_error(pred, gt, metric))
        mean = np.mean(errs, axis=0)
        out[action] = [float(mean[f]) for f in frames]
    return ProtocolResult(metric, getattr(predictor, "name", "?"), out, list(report.missing))
