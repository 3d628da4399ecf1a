"""Normalisation statistics: correctness, constant dims, checkpoint round trip, H3.6M's 54 dims."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from stlie.data import h36m
from stlie.data.normalization import NormStats, compute_stats, normalize, unnormalize
from stlie.errors import CheckpointError, DataError, PoseError

# paper-and-official-code.md section 2.1: the 54 dims ST-HRN keeps (Martinez's 48 plus 0-5).
REFERENCE_DIMS_USED = (list(range(6)) + [6, 7, 8, 9, 12, 13, 14, 15, 21, 22, 23, 24, 27, 28, 29, 30]
                       + list(range(36, 48)) + [51, 52, 53, 54, 55, 56, 57, 60, 61, 62]
                       + [75, 76, 77, 78, 79, 80, 81, 84, 85, 86])


def _sequences(seed=0):
    rng = np.random.default_rng(seed)
    seqs = {}
    for i, n in enumerate((50, 7, 300)):
        x = rng.normal(size=(n, 5)) * [1.0, 10.0, 0.1, 0.0, 2.0] + [0.0, 100.0, -3.0, 4.2, 1.0]
        x[:, 4] = 1.0 + 1e-6 * rng.normal(size=n)  # std far below 1e-4: constant
        seqs[("s", i)] = x
    return seqs


def test_h36m_training_split_keeps_the_reference_54_dims(data_root):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the shared copy lacks some training files
        train = h36m.load_split(data_root, "train", downsample=1)  # Martinez: every 50-Hz frame
    stats = compute_stats(train)
    assert len(REFERENCE_DIMS_USED) == 54
    assert stats.dims_used.tolist() == REFERENCE_DIMS_USED
    assert stats.dims_ignored.size == 45 and np.all(stats.std[stats.dims_ignored] == 1.0)


def test_stats_equal_numpy_on_the_concatenation():
    seqs = _sequences()
    stats = compute_stats(seqs)
    allx = np.concatenate(list(seqs.values()))
    np.testing.assert_allclose(stats.mean, allx.mean(axis=0), rtol=1e-12, atol=1e-12)
    std = allx.std(axis=0)
    np.testing.assert_allclose(stats.std[:3], std[:3], rtol=1e-10)
    assert stats.dims_used.tolist() == [0, 1, 2] and stats.dims_ignored.tolist() == [3, 4]
    assert stats.std[3] == stats.std[4] == 1.0


def test_round_trip_and_ignored_dims_from_mean():
    seqs = _sequences()
    stats = compute_stats(seqs)
    x = seqs[("s", 2)]
    z = stats.normalize(x)
    assert z.shape == (300, 3)
    zall = stats.normalize(np.concatenate(list(seqs.values())))
    np.testing.assert_allclose(zall.mean(axis=0), 0.0, atol=1e-10)
    np.testing.assert_allclose(zall.std(axis=0), 1.0, rtol=1e-10)
    back = stats.unnormalize(z)
    np.testing.assert_allclose(back[:, :3], x[:, :3], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(back[:, 3:], np.broadcast_to(stats.mean[3:], (300, 2)))
    batch = np.stack([x[:10], x[10:20]])  # extra leading axes work too
    np.testing.assert_allclose(unnormalize(normalize(batch, stats), stats)[..., :3], batch[..., :3], atol=1e-9)


def test_to_dict_survives_json():
    stats = compute_stats(_sequences())
    again = NormStats.from_dict(json.loads(json.dumps(stats.to_dict())))
    np.testing.assert_array_equal(again.mean, stats.mean)
    np.testing.assert_array_equal(again.std, stats.std)
    np.testing.assert_array_equal(again.dims_used, stats.dims_used)
    np.testing.assert_array_equal(again.dims_ignored, stats.dims_ignored)


def test_bad_checkpoint_dicts():
    good = compute_stats(_sequences()).to_dict()
    with pytest.raises(CheckpointError, match="lack.*'std'"):
        NormStats.from_dict({k: v for k, v in good.items() if k != "std"})
    with pytest.raises(CheckpointError, match="inconsistent"):
        NormStats.from_dict({**good, "dims_used": [0, 1]})
    with pytest.raises(CheckpointError, match="inconsistent"):
        NormStats.from_dict({**good, "std": good["std"][:-1]})
    with pytest.raises(CheckpointError, match="non-numeric"):
        NormStats.from_dict({**good, "mean": ["a"] * 5})


def test_bad_inputs():
    stats = compute_stats(_sequences())
    with pytest.raises(PoseError, match="last axis must be 5"):
        stats.normalize(np.zeros((4, 6)))
    with pytest.raises(PoseError, match="last axis must be 3"):
        stats.unnormalize(np.zeros((4, 5)))
    with pytest.raises(DataError, match="NaN"):
        compute_stats([np.array([[1.0, np.nan]])])
    with pytest.raises(DataError, match="one D"):
        compute_stats([np.zeros((3, 2)), np.zeros((3, 4))])
    with pytest.raises(DataError, match="no sequences"):
        compute_stats([])
