"""The live loop's code on a simulated clock: deterministic, load-independent compensation numbers."""

from __future__ import annotations

import numpy as np
import pytest

from stlie.runtime.session import RunOptions
from stlie.runtime.simulated import SimulatedSession, link_arrivals

pytestmark = pytest.mark.timeout(400)


def _sim(method: str, duration: float = 12.0, seed: int = 0, **kw) -> dict:
    return SimulatedSession(RunOptions(method=method, duration=duration, latency=0.2, seed=seed, strict=False, **kw)).run()


def test_link_model_delays_jitters_and_loses_as_asked():
    t = np.arange(0, 100, 0.02)
    arrival, kept = link_arrivals(t, 0.2, 0.01, 0.1, seed=1)
    d = arrival - t
    assert abs(d.mean() - 0.2) < 0.002 and abs(d.std() - 0.01) < 0.001
    assert abs((~kept).mean() - 0.1) < 0.02
    assert np.any(np.diff(arrival) < 0)  # jitter reorders, as on a real network


def test_simulated_runs_are_deterministic_for_a_seed_and_differ_across_seeds():
    a, b, c = _sim("constant_velocity"), _sim("constant_velocity"), _sim("constant_velocity", seed=5, jitter=0.03)
    assert a["compensated"]["ee_rms_mm"] == b["compensated"]["ee_rms_mm"]
    assert a["none"]["ee_rms_mm"] == b["none"]["ee_rms_mm"]
    assert c["compensated"]["ee_rms_mm"] != a["compensated"]["ee_rms_mm"]
    assert a["clock"] == "simulated" and a["compensated"]["scored_s"] > 10.0


def test_the_oracle_is_the_loops_ceiling_and_the_default_forecaster_helps_on_the_bundled_motion():
    oracle = _sim("oracle")
    default = _sim("dctmlp")
    none = oracle["none"]["ee_rms_mm"]
    assert oracle["compensated"]["forecast_wrist_rms_mm"] < 10.0  # a perfect forecast, sampled where it should be
    assert oracle["compensated"]["ee_rms_mm"] < 0.5 * none  # the loop itself keeps most of a perfect forecast's gain
    assert default["none"]["ee_rms_mm"] == none  # the same uncompensated twin on the same seed
    assert default["compensated"]["forecast_wrist_rms_mm"] < 0.85 * default["none"]["forecast_wrist_rms_mm"]
    assert default["compensated"]["ee_rms_mm"] < 0.9 * none
    assert oracle["compensated"]["ee_rms_mm"] <= default["compensated"]["ee_rms_mm"]


def test_a_recording_read_at_many_times_at_once_equals_reading_each():
    """The oracle reads its whole horizon with at_many; it must be at() exactly, ends and clamps included."""
    from stlie.runtime.sources import load_source

    rec = load_source(None)
    ts = np.concatenate([np.linspace(-1.0, rec.duration_s + 1.0, 3001), rec.times[:40], [rec.times[-1]]])
    one_by_one = np.stack([rec.at(t) for t in ts])
    np.testing.assert_array_equal(rec.at_many(ts), one_by_one)
    assert np.ptp(one_by_one[:, 5, 0]) > 0.05  # the wrist moved over these times
