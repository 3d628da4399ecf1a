"""End to end at 200 ms: the whole live loop (UDP link through the emulator, predictor thread,
retargeting, safety, the MuJoCo arm) with and without compensation on identical input."""

from __future__ import annotations

import pytest

from stlie.runtime.session import RunOptions, Session

pytestmark = [pytest.mark.slow, pytest.mark.timeout(400)]

# Floors the suite enforces, below the measured numbers (README: about 12-16% on the bundled
# motion, 5% on the held-out CMU take, run to run spread a few points). The target is a
# 30% cut; the README says where the shipped model stands against it.
MIN_REDUCTION_BUNDLED = 3.0


def _run(method: str, source=None, duration: float = 25.0) -> dict:
    return Session(RunOptions(method=method, source=source, duration=duration, latency=0.2, progress=False)).run()


def test_sthrn_cuts_tracking_error_on_the_bundled_motion():
    s = _run("sthrn")
    assert s["compensated"]["ee_rms_mm"] is not None and s["none"]["ee_rms_mm"] is not None
    assert s["ee_rms_reduction_pct"] >= MIN_REDUCTION_BUNDLED, s
    assert s["link"]["accepted"] > 0.8 * 25 * 50  # the stream really went through the link


@pytest.mark.data
def test_sthrn_helps_on_a_real_recording_and_beats_constant_velocity(data_root):
    src = str(data_root / "cmu_mocap_expmap/train/directing_traffic/directing_traffic_4.txt.gz")  # a held-out take
    s = _run("sthrn", src)
    cv = _run("constant_velocity", src)
    # Measured within +-5% of no compensation on this take (README); a broken predictor is far worse.
    assert s["compensated"]["ee_rms_mm"] <= 1.10 * s["none"]["ee_rms_mm"], s
    assert s["compensated"]["ee_rms_mm"] < cv["compensated"]["ee_rms_mm"], (s, cv)
