"""Assembly keypoints: arm order, up axis, cleaning on real and synthetic recordings."""

from __future__ import annotations

import numpy as np
import pytest

from stlie.data import assembly
from stlie.data.assembly import ARM_KEYPOINTS, CleaningConfig, clean_keypoints
from stlie.data.textfile import read_table
from stlie.errors import ConfigError, DataError, PoseError

RIGHT_SIDE_LESS_SHOULDER = tuple(k for k in ARM_KEYPOINTS if k != "right_shoulder")


def _synthetic_arms(n: int = 300, rate: float = 30.0) -> np.ndarray:
    """Two rigid arms (upper 0.26 m, forearm 0.22 m) from fixed shoulders, moving at < 1 m/s."""
    t = np.arange(n) / rate
    kp = np.zeros((n, 6, 3))
    for side, (sx, sign) in enumerate(((0.18, 1.0), (-0.15, -1.0))):
        shoulder = np.array([sx, -0.2, 0.8])
        a = 0.4 + 0.3 * np.sin(1.1 * t + side)
        b = 0.9 + 0.4 * np.sin(1.7 * t + 2 * side)
        upper = np.stack([sign * 0.3 * np.sin(a), np.cos(a), -np.sin(a)], axis=1)
        fore = np.stack([sign * 0.2 * np.ones(n), np.cos(b), -np.sin(b)], axis=1)
        upper /= np.linalg.norm(upper, axis=1, keepdims=True)
        fore /= np.linalg.norm(fore, axis=1, keepdims=True)
        kp[:, 3 * side] = shoulder
        kp[:, 3 * side + 1] = shoulder + 0.26 * upper
        kp[:, 3 * side + 2] = kp[:, 3 * side + 1] + 0.22 * fore
    return kp


# --- real data ---

def test_real_file_arm_order_and_nans(data_root):
    path = assembly.recording_path(data_root, 3, 2, 2)
    raw = read_table(path, 18, None, allow_nan=True)
    assert raw.shape == (1207, 18) and np.isnan(raw).sum() == 12  # as the README states
    kp = assembly.load_keypoints(data_root, 3, 2, 2)
    # File order: L wrist, R wrist, L elbow, R elbow, L shoulder, R shoulder.
    np.testing.assert_array_equal(kp[:, ARM_KEYPOINTS.index("left_shoulder")], raw[:, 12:15])
    np.testing.assert_array_equal(kp[:, ARM_KEYPOINTS.index("right_elbow")], raw[:, 9:12])
    np.testing.assert_array_equal(kp[:, ARM_KEYPOINTS.index("left_wrist")], raw[:, 0:3])
    with pytest.raises(DataError, match=r"trial2.txt.gz: line 212, column 4 is NaN"):
        read_table(path, 18, None)


def test_cleaning_the_real_file_with_nans(data_root):
    kp = assembly.load_keypoints(data_root, 3, 2, 2)
    nan_frames = np.flatnonzero(np.isnan(kp).any(axis=(1, 2)))
    segments, report = assembly.load_clean(data_root, 3, 2, 2)
    assert report.nan_samples == 4 and nan_frames.tolist() == [211, 212]
    # This file's right shoulder is (0, 0, 0) throughout: not tracked, so with every keypoint
    # required nothing survives, and the report says why.
    assert report.dead_keypoints == ("right_shoulder",) and report.origin_samples == 1207
    assert segments == [] and report.frames_dropped == 1207
    assert "never tracked" in str(report) and "right_shoulder" in str(report)
    segments, report = assembly.clean_keypoints(kp, CleaningConfig(required=RIGHT_SIDE_LESS_SHOULDER))
    assert report.frames_kept + report.frames_dropped == 1207 and report.frames_kept > 1100
    seg = next(s for s in segments if s.start <= 211 < s.start + len(s))
    i = 211 - seg.start
    for name in ("right_elbow", "right_wrist"):
        j = ARM_KEYPOINTS.index(name)
        assert seg.interpolated[i:i + 2, j].all() and not seg.interpolated[i - 1, j]
        expected = kp[210, j] + (kp[213, j] - kp[210, j]) * np.array([[1 / 3], [2 / 3]])
        np.testing.assert_allclose(seg.keypoints[i:i + 2, j], expected, atol=1e-12)


def test_segments_of_every_recording_are_clean(data_root):
    cfg = CleaningConfig()
    recordings = assembly.list_recordings(data_root)
    assert len(recordings) == 16
    for rec in recordings:
        segments, report = assembly.load_clean(data_root, *rec, config=cfg)
        assert report.frames_kept + report.frames_dropped == report.frames_total
        assert sum(len(s) for s in segments) == report.frames_kept
        for s in segments:
            assert len(s) >= cfg.frames(cfg.min_segment_s) and np.isfinite(s.keypoints).all()
            speed = np.linalg.norm(np.diff(s.keypoints, axis=0), axis=-1) * cfg.rate_hz
            assert speed.max() <= cfg.max_speed_m_s, (rec, s.start)
        if report.dead_keypoints == ():
            assert report.frames_kept > 0.8 * report.frames_total, str(report)
            assert set(report.held_keypoints) == {"left_shoulder", "right_shoulder"}


def test_up_axis_puts_shoulders_above_elbows(data_root):
    for rec in assembly.list_recordings(data_root):
        kp = assembly.load_keypoints(data_root, *rec)
        above = assembly.fraction_shoulders_above_elbows(kp)
        assert above > 0.9, rec
        assert assembly.fraction_shoulders_above_elbows(kp, up=(0.0, 1.0, 0.0)) < 0.1  # the check can fail
    assert assembly.UP_AXIS_CAMERA == (0.0, -1.0, 0.0)


# --- synthetic ---

def test_clean_synthetic_is_untouched():
    kp = _synthetic_arms()
    segments, report = clean_keypoints(kp)
    assert len(segments) == 1 and len(segments[0]) == 300 and report.frames_dropped == 0
    np.testing.assert_array_equal(segments[0].keypoints, kp)
    assert report.held_keypoints == ("left_shoulder", "right_shoulder")


def test_injected_jump_is_removed_and_filled():
    kp = _synthetic_arms()
    truth = kp.copy()
    j = ARM_KEYPOINTS.index("right_wrist")
    kp[100:102, j] += [0.3, 0.0, 0.0]  # a 2-frame OpenPose spike: 9 m/s out and back
    segments, report = clean_keypoints(kp, CleaningConfig(bone_tolerance=10.0))  # isolate the speed test
    assert report.jump_samples == 2 and report.gaps_interpolated == 1 and report.discontinuities == 0
    assert len(segments) == 1 and len(segments[0]) == 300
    assert segments[0].interpolated[100:102, j].all() and segments[0].interpolated.sum() == 2
    np.testing.assert_allclose(segments[0].keypoints[100:102, j], truth[100:102, j], atol=2e-3)
    # With the default bone check the same spike is caught as a bone-length change instead.
    _, report = clean_keypoints(kp)
    assert report.bone_samples + report.jump_samples == 2


def test_long_gap_splits_and_nan_is_missing():
    kp = _synthetic_arms()
    kp[150:180, ARM_KEYPOINTS.index("left_elbow")] = np.nan  # 1 s: too long to fill
    kp[40, ARM_KEYPOINTS.index("left_wrist"), 1] = np.nan  # one frame: filled
    segments, report = clean_keypoints(kp)
    assert [(s.start, len(s)) for s in segments] == [(0, 150), (180, 120)]
    assert report.nan_samples == 31 and report.gaps_interpolated == 1 and report.frames_dropped == 30
    assert report.missing_runs == 1
    # A limb that is not required does not cut segments.
    segments, _ = clean_keypoints(kp, CleaningConfig(required=("right_shoulder", "right_elbow", "right_wrist")))
    assert [(s.start, len(s)) for s in segments] == [(0, 300)]
    assert np.isnan(segments[0].keypoints[150:180, ARM_KEYPOINTS.index("left_elbow")]).all()
    assert not segments[0].valid[150:180, ARM_KEYPOINTS.index("left_elbow")].any()


def test_frozen_elbow_and_origin_and_short_segments():
    kp = _synthetic_arms()
    j = ARM_KEYPOINTS.index("left_elbow")
    kp[200:230, j] = kp[200, j]  # identical for 1 s: a frozen track
    kp[0:5, ARM_KEYPOINTS.index("right_wrist")] = 0.0  # "not tracked" written as the origin
    segments, report = clean_keypoints(kp)
    assert report.frozen_samples == 29 and report.origin_samples == 5
    assert [(s.start, len(s)) for s in segments] == [(5, 196), (230, 70)]
    assert report.frames_dropped == 5 + 29


def test_rate_option_scales_the_speed_limit():
    kp = _synthetic_arms()
    j = ARM_KEYPOINTS.index("left_wrist")
    kp[100:102, j] += [0.07, 0.0, 0.0]  # 70 mm per frame: 2.1 m/s at 30 Hz, 4.2 m/s at 60 Hz
    loose = CleaningConfig(bone_tolerance=10.0)
    _, at30 = clean_keypoints(kp, loose)
    _, at60 = clean_keypoints(kp, CleaningConfig(rate_hz=60.0, bone_tolerance=10.0))
    assert at30.jump_samples == 0 and at60.jump_samples == 2


def test_bad_input_and_config(tmp_path):
    with pytest.raises(PoseError, match=r"\(frames, 6, 3\)"):
        clean_keypoints(np.zeros((10, 18)))
    with pytest.raises(ConfigError, match="unknown keypoint"):
        CleaningConfig(required=("left_hand",))
    with pytest.raises(ConfigError, match="max_gap_s must be positive"):
        CleaningConfig(max_gap_s=0)
    (tmp_path / "human_assembly_arm").mkdir()
    with pytest.raises(DataError, match="Task1/Human1/trial9.txt.gz is missing"):
        assembly.load_keypoints(tmp_path, 1, 1, 9)
    with pytest.raises(DataError, match="no assembly recordings"):
        assembly.list_recordings(tmp_path)


def test_z_up_rotation_maps_camera_up_to_z():
    r = assembly.rotation_to_z_up()
    np.testing.assert_allclose(r @ np.array(assembly.UP_AXIS_CAMERA), [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(r), 1.0)
    np.testing.assert_allclose(r @ [1.0, 0, 0], [1, 0, 0], atol=1e-12)  # minimal: x (the rotation axis) stays
    np.testing.assert_allclose(assembly.rotation_to_z_up((0, 0, -1)) @ [0, 0, -1], [0, 0, 1], atol=1e-12)
    segments, _ = clean_keypoints(_synthetic_arms())
    zup = segments[0].keypoints_z_up
    assert np.all(zup[:, 0, 2] > zup[:, 1, 2])  # left shoulder above left elbow along +z
