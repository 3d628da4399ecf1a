"""Clock offset and latency estimation on synthetic timelines (no sleeping, no sockets)."""

from __future__ import annotations

import numpy as np
import pytest

from stlie.errors import ConfigError
from stlie.link.clock import ClockEstimator, LatencyEstimator, LinkClock, offset_rtt


def exchange(t1: float, offset: float, d_out: float, d_back: float, turnaround: float = 1e-4):
    """Times of one ping/pong: robot sends at t1, operator clock = robot clock + offset."""
    t2 = t1 + d_out + offset
    t3 = t2 + turnaround
    t4 = t3 - offset + d_back
    return t1, t2, t3, t4


def test_offset_rtt_symmetric_is_exact():
    off, rtt = offset_rtt(*exchange(10.0, offset=-37.25, d_out=0.08, d_back=0.08))
    assert off == pytest.approx(-37.25, abs=1e-9)
    assert rtt == pytest.approx(0.16, abs=1e-9)


def test_offset_error_is_half_the_asymmetry_and_bounded_by_half_rtt():
    off, rtt = offset_rtt(*exchange(0.0, offset=5.0, d_out=0.05, d_back=0.01))
    assert off - 5.0 == pytest.approx(+0.02, abs=1e-9)  # (robot->operator - operator->robot) / 2
    assert abs(off - 5.0) <= rtt / 2


def test_min_rtt_samples_beat_the_mean_under_one_sided_queueing():
    rng = np.random.default_rng(1)
    est = ClockEstimator(window=32)
    offsets, rtts = [], []
    for i in range(32):
        d_out = 0.05 + rng.exponential(0.03)  # queueing mostly on the way out
        d_back = 0.05 + rng.exponential(0.005)
        sample = est.add(*exchange(i * 0.2, 12.0, d_out, d_back))
        offsets.append(sample.offset)
        rtts.append(sample.rtt)
    assert abs(est.offset - 12.0) < 0.004
    assert abs(np.mean(offsets) - 12.0) > 2 * abs(est.offset - 12.0)  # the naive average is worse
    assert est.best_rtt == min(rtts)
    assert est.jumps == 0


def test_unusable_samples_are_refused():
    est = ClockEstimator()
    assert est.add(0.0, float("nan"), 1.0, 2.0) is None
    assert est.add(1.0, 5.0, 5.1, 0.5) is None  # t4 before t1: negative rtt
    assert est.add(1.0, 5.1, 5.0, 1.2) is None  # operator sent before it received
    assert not est.synced and est.offset is None and est.rejected == 3


@pytest.mark.parametrize("step", [3.0, -2.5])
def test_clock_jump_is_detected_after_confirmations_and_resets(step):
    rng = np.random.default_rng(2)
    est = ClockEstimator(window=32, jump_confirm=3)
    t = 0.0
    for _ in range(20):
        est.add(*exchange(t, 1.0, 0.1 + rng.uniform(0, 0.01), 0.1 + rng.uniform(0, 0.01)))
        t += 0.2
    assert est.offset == pytest.approx(1.0, abs=0.006)
    for i in range(3):
        est.add(*exchange(t, 1.0 + step, 0.1, 0.1))
        t += 0.2
        if i < 2:
            assert est.offset == pytest.approx(1.0, abs=0.006), "one or two odd samples must not move the estimate"
    assert est.jumps == 1
    assert est.offset == pytest.approx(1.0 + step, abs=1e-6)


def test_single_glitch_does_not_reset():
    est = ClockEstimator(jump_confirm=3)
    for i in range(10):
        est.add(*exchange(i * 0.2, 0.0, 0.05, 0.05))
    est.add(*exchange(2.0, 4.0, 0.05, 0.05))
    for i in range(11, 20):
        est.add(*exchange(i * 0.2, 0.0, 0.05, 0.05))
    assert est.jumps == 0 and est.offset == pytest.approx(0.0, abs=1e-9)


def test_delay_change_and_asymmetry_are_not_mistaken_for_jumps():
    est = ClockEstimator(jump_confirm=2)
    for i in range(10):
        est.add(*exchange(i * 0.2, 0.5, 0.05, 0.05))
    for i in range(10, 30):
        est.add(*exchange(i * 0.2, 0.5, 0.45, 0.05))  # the outbound path got 400 ms slower
    assert est.jumps == 0
    assert est.offset == pytest.approx(0.5, abs=1e-9)  # min-RTT samples are the old symmetric ones


def test_latency_fallback_fixed_and_window():
    lat = LatencyEstimator(window_s=1.0, fallback_s=0.25)
    assert lat.latency() == 0.25
    for i in range(100):
        lat.add(i * 0.01, 0.1)
    assert lat.latency() == pytest.approx(0.1)
    lat.add(1.0, 5.0)  # one wild frame does not move the median
    assert lat.latency() == pytest.approx(0.1)
    assert LatencyEstimator(fallback_s=0.3, fixed=True).latency() == 0.3
    with pytest.raises(ConfigError):
        LatencyEstimator(window_s=0)


def test_latency_follows_a_step_within_the_window():
    lat = LatencyEstimator(window_s=1.0)
    t = 0.0
    for _ in range(200):
        lat.add(t, 0.1)
        t += 0.01
    crossed = None
    for i in range(200):
        lat.add(t, 0.3)
        t += 0.01
        if crossed is None and lat.latency() > 0.2:
            crossed = i * 0.01
    assert crossed is not None and 0.4 <= crossed <= 0.6
    assert lat.latency() == pytest.approx(0.3)
    assert len(lat) <= 101


def test_link_clock_frames_before_and_after_sync_and_jump():
    clock = LinkClock(ClockEstimator(jump_confirm=2), LatencyEstimator(fallback_s=0.2))
    t_capture, latency = clock.on_frame(t_operator=500.0, t_arrival=10.0)
    assert (t_capture, latency) == (pytest.approx(9.8), pytest.approx(0.2))
    assert clock.latency() == 0.2  # unsynced frames do not feed the estimator
    clock.on_pong(*exchange(10.0, 490.0, 0.05, 0.05))
    t_capture, latency = clock.on_frame(t_operator=500.5, t_arrival=10.58)
    assert t_capture == pytest.approx(10.5) and latency == pytest.approx(0.08)
    assert clock.latency() == pytest.approx(0.08)
    _, latency = clock.on_frame(t_operator=511.0, t_arrival=10.7)  # operator stepped 10 s ahead
    assert latency < -9 and clock.impossible_frames == 1 and clock.latency() == pytest.approx(0.08)
    clock.on_pong(*exchange(11.0, 480.0, 0.05, 0.05))
    clock.on_pong(*exchange(11.2, 480.0, 0.05, 0.05))
    assert clock.offset_estimator.jumps == 1 and clock.offset == pytest.approx(480.0)
    assert len(clock.latency_estimator) == 0  # latencies measured with the old offset were dropped
