"""`teleop sweep`: error against latency per method, written as JSON, Markdown and a real PNG."""

from __future__ import annotations

import json

import numpy as np

from sim.operator_motion import generate, save_npz
from stlie.cli import main


def test_sweep_writes_a_plot_and_errors_grow_with_latency(tmp_path):
    src = save_npz(generate(40.0, rate_hz=50.0, seed=3), tmp_path / "take.npz")
    out = tmp_path / "report"
    rc = main(["sweep", "--source", str(src), "--methods", "none,damped_velocity", "--latencies", "50,200,600", "--out", str(out)])
    assert rc == 0
    data = json.loads((out / "sweep.json").read_text())
    none = data["wrist_mm"]["none"]
    assert len(none) == 3 and none[0] < none[1] < none[2]  # holding the pose gets worse with latency
    assert data["wrist_mm"]["damped_velocity"][0] < none[0]  # extrapolation helps at short latency
    import matplotlib.image as mpimg

    img = mpimg.imread(out / "sweep.png")
    assert img.shape[0] > 300 and img.shape[1] > 500
    assert np.std(img[..., :3]) > 0.05  # not a blank canvas
    assert "none" in (out / "sweep.md").read_text()
