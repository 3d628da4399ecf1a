"""Per-dimension z-score statistics (Martinez's ``normalization_stats``), from training data only.

Dimensions whose training std is below a threshold (1e-4) are constant: they are left out
of the normalised vector, their std is set to 1, and un-normalising puts their training
mean back. For the 99-D H3.6M expmap this keeps the 54 dims the ST-HRN code assumes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable, Mapping

import numpy as np

from stlie.errors import CheckpointError, DataError, PoseError

#: Martinez's threshold below which a dimension counts as constant.
CONSTANT_STD = 1e-4


@dataclass(frozen=True)
class NormStats:
    """Training mean/std and which dimensions are used (``std >= threshold``) or ignored."""

    mean: np.ndarray  # (D,)
    std: np.ndarray  # (D,), 1.0 in the ignored dims
    dims_used: np.ndarray  # (D_used,) int, ascending
    dims_ignored: np.ndarray  # (D - D_used,) int, ascending
    threshold: float = CONSTANT_STD

    @property
    def dim(self) -> int:
        """Width of the raw vectors."""
        return int(self.mean.shape[0])

    def normalize(self, x: np.ndarray) -> np.ndarray:
        """``(..., D)`` raw -> ``(..., D_used)`` z-scores of the used dims."""
        return normalize(x, self)

    def unnormalize(self, z: np.ndarray) -> np.ndarray:
        """``(..., D_used)`` z-scores -> ``(..., D)`` raw, ignored dims set to the training mean."""
        return unnormalize(z, self)

    def to_dict(self) -> dict[str, Any]:
        """Plain lists and numbers, safe to store in a checkpoint or JSON."""
        return {"mean": self.mean.tolist(), "std": self.std.tolist(), "dims_used": self.dims_used.tolist(),
                "dims_ignored": self.dims_ignored.tolist(), "threshold": float(self.threshold)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "NormStats":
        """Rebuild from :meth:`to_dict`; a malformed entry raises :class:`CheckpointError`."""
        need = ("mean", "std", "dims_used", "dims_ignored")
        missing = [k for k in need if k not in data]
        if missing:
            raise CheckpointError(f"normalisation stats lack {missing}; the checkpoint is incomplete or from "
                                  "another version: retrain or re-export it")
        try:
            mean = np.asarray(data["mean"], dtype=np.float64)
            std = np.asarray(data["std"], dtype=np.float64)
            used = np.asarray(data["dims_used"], dtype=np.int64).reshape(-1)
            ignored = np.asarray(data["dims_ignored"], dtype=np.int64).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise CheckpointError(
                f"normalisation stats hold non-numeric values ({exc}); the checkpoint is corrupt") from exc
        d = mean.shape[0] if mean.ndim == 1 else -1
        ok = (mean.ndim == 1 and std.shape == mean.shape and np.all(np.isfinite(mean)) and np.all(std > 0)
              and np.array_equal(np.sort(np.concatenate([used, ignored])), np.arange(d)))
        if not ok:
            raise CheckpointError(f"normalisation stats are inconsistent (mean {mean.shape}, std {std.shape}, "
                                  f"{used.size} used + {ignored.size} ignored dims); the checkpoint is corrupt")
        return cls(mean, std, np.sort(used), np.sort(ignored), float(data.get("threshold", CONSTANT_STD)))


def _as_arrays(data: np.ndarray | Iterable[np.ndarray] | Mapping[Any, np.ndarray]) -> list[np.ndarray]:
    if isinstance(data, np.ndarray):
        return [data]
    if isinstance(data, Mapping):
        return list(data.values())
    return list(data)


def compute_stats(data: np.ndarray | Iterable[np.ndarray] | Mapping[Any, np.ndarray],
                  threshold: float = CONSTANT_STD) -> NormStats:
    """Statistics over all frames of the given ``(N_i, D)`` sequences (a dict's values count too).

    Pass training sequences only. The std is the population std (``ddof=0``, as numpy and
    Martinez); sequences are merged with Chan's update so nothing is concatenated.
    """
    arrays = _as_arrays(data)
    if not arrays:
        raise DataError("no sequences given to compute normalisation statistics from")
    count, mean, m2 = 0, None, None
    for i, a in enumerate(arrays):
        a = np.asarray(a, dtype=np.float64)
        if a.ndim != 2 or (mean is not None and a.shape[1] != mean.shape[0]):
            raise DataError(f"sequence {i} has shape {a.shape}; every sequence must be (frames, D) with one D")
        if len(a) == 0:
            continue
        if not np.all(np.isfinite(a)):
            raise DataError(f"sequence {i} holds NaN or infinite values; clean it before computing statistics")
        n, mu = len(a), a.mean(axis=0)
        s2 = ((a - mu) ** 2).sum(axis=0)
        if mean is None:
            count, mean, m2 = n, mu, s2
        else:
            delta = mu - mean
            total = count + n
            mean = mean + delta * (n / total)
            m2 = m2 + s2 + delta**2 * (count * n / total)
            count = total
    if mean is None:
        raise DataError("all sequences given to compute normalisation statistics are empty")
    std = np.sqrt(m2 / count)
    ignored = np.flatnonzero(std < threshold)
    used = np.flatnonzero(std >= threshold)
    std = std.copy()
    std[ignored] = 1.0
    return NormStats(mean, std, used, ignored, float(threshold))


def normalize(x: np.ndarray, stats: NormStats) -> np.ndarray:
    """``(..., D)`` -> ``(..., D_used)``: ``(x - mean) / std`` on the used dims only."""
    x = np.asarray(x, dtype=np.float64)
    if x.shape[-1:] != (stats.dim,):
        raise PoseError(f"cannot normalise an array of shape {x.shape}: its last axis must be {stats.dim} "
                        "(the raw width the statistics were computed on)")
    u = stats.dims_used
    return (x[..., u] - stats.mean[u]) / stats.std[u]


def unnormalize(z: np.ndarray, stats: NormStats) -> np.ndarray:
    """``(..., D_used)`` -> ``(..., D)``: undo :func:`normalize`, ignored dims from the training mean."""
    z = np.asarray(z, dtype=np.float64)
    u = stats.dims_used
    if z.shape[-1:] != (u.size,):
        raise PoseError(f"cannot un-normalise an array of shape {z.shape}: its last axis must be {u.size} "
                        "(the number of used dims)")
    out = np.broadcast_to(stats.mean, z.shape[:-1] + (stats.dim,)).copy()
    out[..., u] = z * stats.std[u] + stats.mean[u]
    return out
