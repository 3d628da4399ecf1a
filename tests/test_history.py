"""HistoryBuffer against bad timestamps: future frames, late frames, a timeline that moves back."""

from __future__ import annotations

import numpy as np

from stlie.runtime.history import HistoryBuffer
from stlie.skeleton import ARM

REST = ARM.rest_positions()[1:] + np.array([0.0, 0.0, 1.4])


def pose(t: float) -> np.ndarray:
    """Rest pose with the right wrist moving along x at 1 m/s: its x gives the time back."""
    kp = REST.copy()
    kp[5, 0] = t
    return kp


def feed(h: HistoryBuffer, times) -> list[bool]:
    return [h.add(float(t), pose(float(t))) for t in times]


def test_a_far_future_frame_is_refused_given_a_clock():
    now = [10.0]
    h = HistoryBuffer(clock=lambda: now[0])
    assert all(feed(h, np.arange(9.0, 10.0, 0.02)))
    assert not h.add(1010.0, pose(1010.0)) and h.future == 1
    now[0] = 10.5
    assert all(feed(h, np.arange(10.0, 10.5, 0.02)))  # tracking goes on
    assert h.latest_time > 10.4


def test_without_a_clock_a_far_future_frame_freezes_tracking_only_briefly():
    h = HistoryBuffer(restart_after=3)
    feed(h, np.arange(9.0, 10.0, 0.02))
    assert h.add(1010.0, pose(1010.0))  # nothing to compare it with
    after = feed(h, np.arange(10.0, 10.2, 0.02))
    assert after[:2] == [False, False] and all(after[2:])  # the third consistent frame restarts the history
    assert h.restarts == 1 and h.latest_time < 11.0
    t, win = h.window(25)
    assert abs(win[-1, 5, 0] - t) < 1e-9  # the window is the genuine stream


def test_a_single_old_straggler_does_not_restart_the_history():
    h = HistoryBuffer(restart_after=3)
    feed(h, np.arange(9.0, 10.0, 0.02))
    assert not h.add(5.0, pose(5.0))
    assert all(feed(h, np.arange(10.0, 10.1, 0.02)))
    assert not h.add(5.02, pose(5.02)) and h.restarts == 0 and h.latest_time > 10.0


def test_late_frames_that_fill_a_hole_are_used():
    h = HistoryBuffer(rate_hz=50.0)
    times = np.round(np.arange(0.0, 1.0, 0.02), 6)
    lost = times[30]
    feed(h, [t for t in times if t != lost])
    marked = pose(float(lost))
    marked[5, 2] += 0.1  # so the window shows whether the sample itself is used
    assert h.add(float(lost), marked)  # arrives after all the others
    assert h.late == 1 and h.out_of_order == 0
    t_last, win = h.window(50)
    k = int(round((lost - (t_last - (len(win) - 1) / 50.0)) * 50))
    assert abs(win[k, 5, 2] - (REST[5, 2] + 0.1)) < 1e-9  # the late sample itself, not an interpolation


def test_late_frames_between_regular_neighbours_are_refused():
    h = HistoryBuffer(rate_hz=50.0)
    feed(h, np.arange(0.0, 1.0, 0.02))
    assert not h.add(0.51, pose(0.51))  # no hole there: a shifted timeline, it would zigzag the motion
    assert not h.add(0.5, pose(0.5))  # an exact duplicate
    assert h.out_of_order == 2 and h.late == 0


def test_the_window_is_resampled_once_per_change_and_shared_read_only():
    """Every method of a session asks for the same window on every frame: one resampling, one array, not writable."""
    import pytest

    h = HistoryBuffer(rate_hz=25.0)
    feed(h, np.arange(9.0, 10.0, 1 / 30))
    t, a = h.window(20)
    assert h.window(20)[1] is a
    with pytest.raises(ValueError):
        a[0, 0, 0] = 1.0  # a method writing into it would corrupt the others' input
    assert not h.add(5.0, pose(5.0))  # refused: the history did not change, nor does the window
    assert h.window(20)[1] is a
    assert h.window(10)[1] is not a and np.array_equal(h.window(10)[1], a[-10:])
    assert h.add(10.05, pose(10.05))
    t2, b = h.window(20)
    assert t2 == 10.05 and b is not a and abs(b[-1, 5, 0] - 10.05) < 1e-9
    fresh = HistoryBuffer(rate_hz=25.0)
    feed(fresh, list(np.arange(9.0, 10.0, 1 / 30)) + [10.05])
    np.testing.assert_array_equal(fresh.window(20)[1], b)  # the same as resampling from scratch


def test_a_shorter_window_is_the_tail_of_the_widest_one_value_for_value():
    """Methods read windows of different lengths (50 and 51 frames): the history resamples the widest asked once
    per frame and hands the others its tail, which must equal resampling them alone, bit for bit (gaps,
    irregular arrival and one-frame windows included)."""
    rng = np.random.default_rng(0)
    checks = 0
    for _ in range(200):
        shared, alone = HistoryBuffer(rate_hz=25.0), HistoryBuffer(rate_hz=25.0)
        t = 0.0
        for _ in range(int(rng.integers(1, 120))):
            t += rng.uniform(0.005, 0.06) if rng.random() > 0.03 else rng.uniform(0.35, 0.5)  # some gaps
            kp = rng.normal(size=(6, 3))
            shared.add(t, kp)
            alone.add(t, kp)
            if rng.random() < 0.3:
                short, wide = sorted(int(f) for f in rng.integers(1, 80, size=2))
                shared.window(wide)
                got = shared.window(short)
                alone._window, alone._widest = None, 0  # resample from scratch, at this length only
                want = alone.window(short)
                assert got[0] == want[0] and got[1].shape == want[1].shape
                np.testing.assert_array_equal(got[1], want[1])
                assert not got[1].flags.writeable
                checks += 1
    assert checks > 500
