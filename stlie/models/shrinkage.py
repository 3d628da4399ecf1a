"""Calibrated shrinkage toward holding the last pose: do no harm on inputs the model cannot read.

A forecast is moved part of the way back to the last observed frame, on the rotation group,
by a factor s in [0, 1] that depends on the horizon frame k and on the window's noise level,
its roughness: the RMS second difference of its bone vectors over the last frames divided by
their RMS first difference. Smooth motion, however fast, has second differences far below
its first (about omega * dt); tracker jitter, white over frames, has them larger (about
sqrt(3)x). So the measure separates a noisy tracker from a fast operator, unit-free:

    R'_k = R_last exp(s(noise, k) log(R_last^T R_k))

s = 1 keeps the forecast, s = 0 holds the pose. The factors are fitted, per noise bin and
horizon, as the grid value that minimises the mean wrist and elbow position error on
held-out windows (``fit``), so a noisy tracker makes the compensator hold rather than
amplify its noise, and a good forecast is left alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stlie import lie
from stlie.features import arm_lie_to_torso_keypoints

NOISE_FRAMES = 10  #: frames of the window the noise level is measured over
GRID = np.linspace(0.0, 1.0, 21)


#: rad per frame of first difference below which a window counts as still (its roughness is then ~0)
STILL = 1e-4


def _differences(windows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    w = np.asarray(windows, dtype=float)[..., -NOISE_FRAMES:, :]
    if w.shape[-2] < 3:
        z = np.zeros(w.shape[:-2])
        return z, z
    d1 = np.diff(w, axis=-2)
    d2 = np.diff(d1, axis=-2)
    return np.sqrt((d1**2).mean(axis=(-1, -2))), np.sqrt((d2**2).mean(axis=(-1, -2)))


def _roughness(d1: np.ndarray, d2: np.ndarray) -> np.ndarray:
    return d2 / (d1 + STILL)


def noise_level(windows: np.ndarray) -> np.ndarray:
    """(..., T, D) raw so(3) frames -> (...,) roughness over the last NOISE_FRAMES: RMS(d2) / RMS(d1), in [0, 2]."""
    return _roughness(*_differences(windows))


def jitter_amplitude(windows: np.ndarray) -> np.ndarray:
    """(..., T, D) -> (...,) RMS second difference (rad per frame^2): how large the roughness is.

    Roughness alone mixes a tracker's jitter with the tiny wobbles of a nearly still
    operator (both rough); their amplitudes differ by an order of magnitude.
    """
    return _differences(windows)[1]


def blend_toward(last: np.ndarray, pred: np.ndarray, s: np.ndarray) -> np.ndarray:
    """last (..., 1, D), pred (..., H, D), s broadcastable to (..., H) -> (..., H, D) on SO(3) per triplet."""
    shape = pred.shape
    w0 = np.asarray(last, dtype=float).reshape(last.shape[:-1] + (-1, 3))  # broadcast over H
    s = np.broadcast_to(np.asarray(s, dtype=float), shape[:-1])
    return lie.geodesic_blend(w0, np.asarray(pred, dtype=float).reshape(shape[:-1] + (-1, 3)), s[..., None]).reshape(shape)


@dataclass
class Shrinkage:
    noise_edges: np.ndarray  #: (R - 1,) inner edges on the roughness (unit-free)
    factors: np.ndarray  #: (R * A, H) factor per (roughness bin, amplitude bin) cell and horizon frame; later frames use the last column
    amplitude_edges: np.ndarray = None  #: (A - 1,) inner edges on the jitter amplitude (rad); None: one amplitude bin

    def __post_init__(self) -> None:
        self.noise_edges = np.asarray(self.noise_edges, dtype=float)
        self.amplitude_edges = np.zeros(0) if self.amplitude_edges is None else np.asarray(self.amplitude_edges, dtype=float)
        self.factors = np.asarray(self.factors, dtype=float)

    def cell(self, windows: np.ndarray) -> np.ndarray:
        d1, d2 = _differences(windows)  # noise_level and jitter_amplitude from one pass
        r = np.searchsorted(self.noise_edges, _roughness(d1, d2))
        a = np.searchsorted(self.amplitude_edges, d2)
        return r * (len(self.amplitude_edges) + 1) + a

    def factor(self, windows: np.ndarray, horizon: int) -> np.ndarray:
        """(..., T, D) windows -> (..., horizon) factors."""
        cols = np.minimum(np.arange(horizon), self.factors.shape[1] - 1)
        return self.factors[self.cell(windows)][..., cols]

    def apply(self, windows: np.ndarray, pred: np.ndarray) -> np.ndarray:
        """Raw windows (B, T, D) and forecasts (B, H, D) -> shrunk forecasts; only so(3) formats (rot_start 0)."""
        s = self.factor(windows, pred.shape[-2])
        keep = s >= 1.0
        if keep.all():
            return pred
        # every frame blended in one pass (picking out the moved ones cost more than blending them all), then
        # the kept frames restored exactly: a blend by 1 could re-express a bone turned past pi
        out = blend_toward(windows[..., -1:, :], pred, s)
        return np.where(keep[..., None], pred, out) if keep.any() else out

    def to_dict(self) -> dict:
        return {"noise_edges": [float(x) for x in self.noise_edges], "amplitude_edges": [float(x) for x in self.amplitude_edges],
                "factors": np.asarray(self.factors, dtype=float).tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "Shrinkage":
        return cls(np.asarray(d["noise_edges"], dtype=float), np.asarray(d["factors"], dtype=float), d.get("amplitude_edges"))


def _position_error(frames: np.ndarray, truth_kp: np.ndarray) -> np.ndarray:
    """Mean wrist+elbow error (m) per window and frame: frames (..., H, 18), truth (..., H, 6, 3)."""
    kp = arm_lie_to_torso_keypoints(frames)
    return np.linalg.norm(kp - truth_kp, axis=-1)[..., [1, 2, 4, 5]].mean(-1)


def _quantile_edges(x: np.ndarray, bins: int) -> np.ndarray:
    return np.quantile(x, np.linspace(0, 1, bins + 1)[1:-1]) if bins > 1 else np.zeros(0)


#: Prefer holding by this much: a cell's factor is the smallest one whose error (RMS scale) is within
#: MARGIN x holding's of the best. Without it (0), factors fitted on one half of the validation recordings
#: and scored on the other put CMU forecasts 0.2-1.4% above holding at 640-1000 ms and the assembly
#: keypoints 2.1% above at 80 ms; with 0.01, 0.9-3.0% below and 1.3% above (``teleop eval --cross-fit``).
MARGIN = 0.01


def fit(windows: np.ndarray, pred: np.ndarray, truth: np.ndarray, bins: int = 6, amplitude_bins: int = 3,
        min_windows: int = 50, relative: bool = True, floor_m: float = 0.02, groups: np.ndarray | None = None,
        margin: float = MARGIN) -> Shrinkage:
    """Fit factors on held-out raw windows (W, T, D), their forecasts (W, H, D) and the truth (W, H, D).

    Cells are quantile bins of the roughness, each split by quantiles of the jitter amplitude
    (fewer where there are too few windows); in each cell and frame the grid factor with the
    lowest mean position error wins. With ``relative`` each window's error counts relative to
    holding's error on it (floored at ``floor_m``): a cell mixing a slow, noisy tracker with
    fast mocap then serves both instead of the large mocap errors alone. A cell with under
    ``min_windows`` // 2 windows takes its roughness bin's factors.

    With ``groups`` (a source label per window, e.g. "cmu", "assembly") the objective is
    instead each source's squared error relative to its own holding error, summed over the
    sources: sum_g sum_{w in g, cell} e_w(s)^2 / (N_g mean_{w in g} e_w(0)^2) per frame. That is
    what the evaluation reports (RMS per source against holding), so a cell cannot buy a
    small mean relative gain with a larger RMS on a source, and the many windows of one
    source cannot outvote another's harm.

    Ties go to holding: the factor chosen is the smallest grid value whose error is within
    ``margin`` times holding's of the lowest, on the RMS scale (the square root of the source-balanced
    objective). A gain smaller than that is within what one set of recordings says and another does
    not, and holding is the move that does no harm.
    """
    bins = max(1, min(bins, len(windows) // min_windows))
    amplitude_bins = max(1, min(amplitude_bins, len(windows) // (bins * min_windows)))
    noise, amp = noise_level(windows), jitter_amplitude(windows)
    r_edges = _quantile_edges(noise, bins)
    rb = np.searchsorted(r_edges, noise)
    a_edges = _quantile_edges(amp, amplitude_bins)
    shr = Shrinkage(r_edges, np.ones((bins * amplitude_bins, pred.shape[1])), a_edges)
    cell = shr.cell(windows)
    truth_kp = arm_lie_to_torso_keypoints(truth)
    last = windows[:, -1:, :]
    errs = np.stack([_position_error(blend_toward(last, pred, s), truth_kp) for s in GRID])  # (G, W, H)
    if groups is not None:
        groups = np.asarray(groups)
        if groups.shape != (len(windows),):
            raise ValueError(f"groups needs one label per window ({len(windows)}), got shape {groups.shape}")
        sq = errs**2
        for g in np.unique(groups):  # each source's share: its squared error over its own holding MSE per frame
            sel = groups == g
            sq[:, sel] /= np.maximum(sq[0, sel].mean(axis=0), 1e-12) * sel.sum()
        errs = sq  # a cell's mean below is this sum over its windows, divided by the cell's size (same argmin)
    elif relative:
        errs = errs / np.maximum(errs[0], floor_m)  # GRID[0] = 0: holding
    rms_scale = groups is not None  # that objective is a mean square; the others are mean distances already

    def best(sel: np.ndarray) -> np.ndarray:
        obj = errs[:, sel].mean(axis=1)  # (G, H): the objective of each grid factor per frame
        if rms_scale:
            obj = np.sqrt(obj)
        near = obj <= obj.min(axis=0) + margin * obj[0]  # GRID[0] = 0 is holding
        return GRID[np.argmax(near, axis=0)]  # the first (smallest) factor that is near the best

    for b in range(bins):
        row = best(rb == b) if (rb == b).any() else np.ones(pred.shape[1])
        for a in range(amplitude_bins):
            sel = cell == b * amplitude_bins + a
            shr.factors[b * amplitude_bins + a] = best(sel) if sel.sum() >= min_windows // 2 else row
    return shr
