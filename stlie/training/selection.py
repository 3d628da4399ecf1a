"""Checkpoint selection by the evaluation's own measure: wrist error against holding the pose.

The validation loss (the training loss on a few hundred windows) swings by a few percent from
one check to the next and ranks checkpoints differently from the tables users read (session
16: a run's lowest-loss checkpoint was its worst forecaster). This score is what
``teleop eval --protocol arm`` reports, per source: the wrist RMS error at 80-1000 ms divided by
holding's on the same windows. The shipped model has a shrinkage toward holding fitted on
top after training, so each (source, horizon) is scored at its best pull toward holding on a
grid (a ratio of 1 where the raw forecast is worse than holding everywhere on the grid). The
score is the mean over sources and horizons: every source counts alike, motion in general
rather than the largest recording.
"""

from __future__ import annotations

import numpy as np
import torch

from stlie.evaluation.arm import HORIZONS_MS, horizon_frames, windows_from

#: the forecast's share kept when pulled toward holding (0 is holding, 1 the raw forecast)
PULLS = tuple(np.round(np.linspace(0.0, 1.0, 11), 2))
STRIDE = 5  #: frames between validation windows, as ``teleop eval``


class WristVsHold:
    """Score a model (normalised frames in and out) on fixed validation windows per source.

    ``positions(z)`` maps normalised frames (..., D) to arm joints (..., J, 3) in metres;
    ``wrists`` indexes the wrists among those joints.
    """

    def __init__(self, seqs_by_source: dict[str, list[np.ndarray]], observed: int, rate_hz: float,
                 positions, wrists: list[int], horizons_ms=HORIZONS_MS, stride: int = STRIDE):
        self.observed, self.horizons_ms = observed, tuple(horizons_ms)
        self.frames = torch.tensor(horizon_frames(rate_hz, horizons_ms)) - 1  # forecast frame of each horizon
        self.horizon = int(self.frames.max()) + 1
        self._positions, self._wrists = positions, wrists
        self.windows: dict[str, torch.Tensor] = {}
        for source, seqs in seqs_by_source.items():
            long = [s for s in seqs if len(s) >= observed + self.horizon]
            if long:
                self.windows[source] = torch.from_numpy(windows_from(long, observed + self.horizon, stride).astype(np.float32))
        if not self.windows:
            raise ValueError(f"no validation sequence holds {observed + self.horizon} frames to score checkpoints on")
        self._hold = {s: self._sq_error(w[:, observed - 1 : observed].expand(-1, len(self.frames), -1), w) for s, w in self.windows.items()}

    def _wrist(self, z: torch.Tensor) -> torch.Tensor:
        return self._positions(z)[..., self._wrists, :]

    def _sq_error(self, at_frames: torch.Tensor, wins: torch.Tensor) -> torch.Tensor:
        """Summed squared wrist distance per horizon (H,), over windows and both wrists."""
        truth = wins[:, self.observed :][:, self.frames]
        return ((self._wrist(at_frames) - self._wrist(truth)) ** 2).sum(-1).sum((0, 2))

    @torch.no_grad()
    def ratios(self, model, batch: int = 256) -> dict[str, np.ndarray]:
        """Per source, the wrist RMS error over holding's at each horizon, at its best pull (<= 1)."""
        out = {}
        for source, wins in self.windows.items():
            sq = torch.zeros(len(PULLS), len(self.frames))
            for i in range(0, len(wins), batch):
                w = wins[i : i + batch]
                last = w[:, self.observed - 1 : self.observed]
                delta = model(w[:, : self.observed], self.horizon)[:, self.frames] - last
                for k, a in enumerate(PULLS):
                    sq[k] += self._sq_error(last + a * delta, w)
            out[source] = (sq / self._hold[source].clamp_min(1e-12)).sqrt().min(0).values.numpy()
        return out

    def __call__(self, model) -> tuple[float, dict[str, float]]:
        """(score, per-source mean ratio): lower is better, 1 no better than holding anywhere."""
        per = {s: float(r.mean()) for s, r in self.ratios(model).items()}
        return float(np.mean(list(per.values()))), per
