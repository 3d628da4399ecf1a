"""CMU loader, held-out split and SO(3) resampling."""

from __future__ import annotations

import numpy as np
import pytest

from stlie.data import cmu
from stlie.errors import DataError


def _quat(w: np.ndarray) -> np.ndarray:
    theta = np.linalg.norm(w, axis=-1, keepdims=True)
    axis = w / np.where(theta == 0, 1, theta)
    return np.concatenate([np.cos(theta / 2), np.sin(theta / 2) * axis], axis=-1)


def _angle_between(w1: np.ndarray, w2: np.ndarray) -> np.ndarray:
    """Geodesic distance between the rotations of two axis-angle arrays (radians)."""
    dot = np.abs(np.sum(_quat(w1) * _quat(w2), axis=-1))
    return 2 * np.arccos(np.clip(dot, 0, 1))


def _canonical(theta: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Axis-angle with angle in [0, pi], as the data files store it."""
    theta = np.mod(theta, 2 * np.pi)
    flip = theta > np.pi
    theta = np.where(flip, 2 * np.pi - theta, theta)
    return np.where(flip[:, None], -1, 1) * theta[:, None] * axis


# --- real data ---

def test_load_all_matches_manifest(data_root):
    rows = (data_root / "cmu_mocap_expmap" / "MANIFEST.tsv").read_text().splitlines()[1:]
    manifest = {r.split("\t")[0]: int(r.split("\t")[1]) for r in rows}
    data = cmu.load_all(data_root)
    assert len(data) == len(manifest) == 32
    for (action, take), x in data.items():
        assert x.shape == (manifest[f"train/{action}/{action}_{take}.txt.gz"], 117)
    assert cmu.takes(data_root, "washwindow") == []
    assert cmu.takes(data_root, "directing_traffic") == [1, 4]


def test_train_val_split_holds_out_highest_take(data_root):
    train, val = cmu.train_val_split(data_root)
    assert ("directing_traffic", 4) in val and ("walking", 5) in val and ("directing_traffic", 1) in train
    assert len(val) == 7 and len(train) == 25 and not set(train) & set(val)
    for action, take in val:
        assert take == max(cmu.takes(data_root, action))


def test_missing_take_is_an_error(data_root):
    with pytest.raises(DataError, match=r"directing_traffic_2\.txt\.gz is missing.*\[1, 4\]"):
        cmu.load_sequence(data_root, "directing_traffic", 2)


def test_slerp_on_a_divisible_ratio_equals_decimation(data_root):
    x = cmu.load_sequence(data_root, "walking", 1)
    np.testing.assert_array_equal(cmu.resample(x, 120, 30, method="slerp"), cmu.decimate(x, 4))
    np.testing.assert_array_equal(cmu.resample(x, 120, 60), x[::2])  # "auto" decimates integer ratios


def test_120_to_25_hz_on_real_data(data_root):
    x = cmu.load_sequence(data_root, "basketball_signal", 1)
    y = cmu.resample(x, 120, 25)
    assert len(y) == (len(x) - 1) * 25 // 120 + 1
    np.testing.assert_array_equal(y[::5], x[::24][: len(y[::5])])  # every 5th output lands on a source frame
    # Output k sits at source position 4.8k: its rotations lie on the geodesic between neighbours.
    k = np.arange(len(y))
    lo, t = np.floor(4.8 * k + 1e-9).astype(int), (4.8 * k) % 1
    inner = (t > 1e-6) & (lo + 1 < len(x))
    a = x[lo[inner], 3:].reshape(-1, 38, 3)
    b = x[lo[inner] + 1, 3:].reshape(-1, 38, 3)
    m = y[inner, 3:].reshape(-1, 38, 3)
    gap = _angle_between(a, b)
    np.testing.assert_allclose(_angle_between(a, m) + _angle_between(m, b), gap, atol=1e-7)
    np.testing.assert_allclose(_angle_between(a, m), t[inner, None] * gap, atol=1e-7)
    w = t[inner, None]
    np.testing.assert_allclose(y[inner, :3], (1 - w) * x[lo[inner], :3] + w * x[lo[inner] + 1, :3])


# --- synthetic ---

def test_rotation_through_pi_has_no_wrap_artefact():
    src_hz, dst_hz = 120.0, 25.0
    axis = np.array([0.48, -0.6, 0.64])
    axis /= np.linalg.norm(axis)
    rate = 4.0  # rad/s about a fixed axis: 2.5 -> 4.5 rad, through pi at source frame 19.25
    t_src = np.arange(61) / src_hz
    x = np.zeros((61, 3 + 6))
    x[:, :3] = np.outer(t_src, [1.0, -2.0, 0.5])  # root moves linearly
    x[:, 3:6] = _canonical(2.5 + rate * t_src, axis)
    x[:, 6:9] = _canonical(0.3 + 0.5 * t_src, axis[[1, 2, 0]])  # a joint far from the wrap
    assert np.linalg.norm(np.diff(x[:, 3:6], axis=0), axis=1).max() > 5  # the stored vectors flip at the wrap
    y = cmu.resample(x, src_hz, dst_hz)
    t_dst = np.arange(len(y)) / dst_hz
    assert len(y) == 13
    np.testing.assert_allclose(_angle_between(y[:, 3:6], _canonical(2.5 + rate * t_dst, axis)), 0, atol=1e-7)
    np.testing.assert_allclose(_angle_between(y[:, 6:9], _canonical(0.3 + 0.5 * t_dst, axis[[1, 2, 0]])), 0, atol=1e-7)
    np.testing.assert_allclose(y[:, :3], np.outer(t_dst, [1.0, -2.0, 0.5]), atol=1e-12)
    assert np.all(np.linalg.norm(y[:, 3:6], axis=1) <= np.pi + 1e-9)
    # The scenario is one that naive lerp of the vectors gets badly wrong.
    pos = t_dst * src_hz
    lo = np.minimum(pos.astype(int), 59)
    w = (pos - lo)[:, None]
    naive = (1 - w) * x[lo, 3:6] + w * x[lo + 1, 3:6]
    assert _angle_between(naive, _canonical(2.5 + rate * t_dst, axis)).max() > 1.0


def test_resample_argument_errors():
    x = np.zeros((10, 9))
    with pytest.raises(DataError, match="not an integer ratio"):
        cmu.resample(x, 120, 25, method="decimate")
    with pytest.raises(DataError, match="3 \\+ 3\\*joints"):
        cmu.resample(np.zeros((10, 8)), 120, 25)
    with pytest.raises(DataError, match="positive"):
        cmu.resample(x, 120, 0)
    with pytest.raises(DataError, match="unknown resample method"):
        cmu.resample(x, 120, 25, method="cubic")
    with pytest.raises(DataError, match="unknown CMU action"):
        cmu.takes(".", "dancing")
