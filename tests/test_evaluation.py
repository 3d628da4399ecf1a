"""Evaluation: Martinez Euler conversion, the H3.6M protocol against the published zero-velocity rows."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from stlie import lie
from stlie.evaluation.euler import rotmat_to_euler
from stlie.evaluation.h36m import horizon_frames, window_error


def _euler_scalar(r: np.ndarray) -> np.ndarray:
    """Martinez's rotmat2euler, written the straightforward scalar way."""
    if r[0, 2] in (1.0, -1.0):
        e3 = 0.0
        d = math.atan2(r[0, 1], r[0, 2])
        if r[0, 2] == -1:
            return np.array([e3 + d, math.pi / 2, e3])
        return np.array([-e3 + d, -math.pi / 2, e3])
    e2 = -math.asin(r[0, 2])
    e1 = math.atan2(r[1, 2] / math.cos(e2), r[2, 2] / math.cos(e2))
    e3 = math.atan2(r[0, 1] / math.cos(e2), r[0, 0] / math.cos(e2))
    return np.array([e1, e2, e3])


def test_batched_euler_matches_the_scalar_formula():
    rng = np.random.default_rng(0)
    rs = lie.exp(rng.normal(size=(200, 3)))
    ours = rotmat_to_euler(rs)
    assert np.allclose(ours, np.stack([_euler_scalar(r) for r in rs]))
    gimbal = lie.exp(np.array([0.0, np.pi / 2, 0.0]))
    gimbal[0, 2] = np.round(gimbal[0, 2])
    assert np.allclose(rotmat_to_euler(gimbal), _euler_scalar(gimbal))


def test_horizon_frames_are_the_protocol_frames():
    assert horizon_frames() == [1, 3, 7, 9, 13, 15, 17, 24]


def test_paper_compat_differs_from_the_euler_metric():
    rng = np.random.default_rng(1)
    gt = rng.normal(scale=0.3, size=(10, 99))
    pred = gt + rng.normal(scale=0.1, size=gt.shape)
    e, p = window_error(pred, gt, "euler"), window_error(pred, gt, "paper-compat")
    assert np.isclose(e[-1], p[-1])  # the last frame is Euler in both
    assert not np.allclose(e[:-1], p[:-1])
    assert np.all(window_error(gt, gt) == 0)


@pytest.mark.data
def test_zero_velocity_reproduces_the_published_rows(data_root):
    from stlie.evaluation.h36m import HORIZONS_MS, evaluate
    from stlie.models.predictor import make_predictor

    ref = json.loads((data_root.parent / "reference/paper_results.json").read_text())["h36m"]
    res = evaluate(make_predictor("none", "h36m_expmap"), data_root, "euler", actions=["walking", "eating", "smoking", "greeting", "posing"])
    assert len(res.missing) == 4
    for action, ours in res.per_action.items():
        published = ref[action]["zero_velocity"]
        # Martinez et al. published the short-term rows (80-400 ms); the long-term zero-velocity
        # cells of the paper's table come from elsewhere and differ by up to ~0.03.
        for h, v in zip(HORIZONS_MS[:4], ours[:4]):
            if str(h) in published:
                # Martinez's numbers (float32 in their code), printed to 2-3 decimals.
                assert abs(v - published[str(h)]) < 0.01, (action, h, v, published[str(h)])


@pytest.mark.data
def test_eval_command_writes_tables(data_root, tmp_path):
    from stlie.cli import main

    out = tmp_path / "arm"
    assert main(["eval", "--protocol", "arm", "--methods", "none,damped_velocity,dctmlp", "--no-raw", "--cross-fit",
                 "--data", str(data_root), "--out", str(out)]) == 0
    res = json.loads(out.with_suffix(".json").read_text())["results"]
    assert set(res) >= {"cmu", "assembly"}
    for source, methods in res.items():  # the cross-fitted row: on the same windows (checked below), its own factors
        assert "dctmlp_crossfit" in methods, (source, list(methods))
        assert methods["dctmlp_crossfit"]["wrist_rms_mm"] != methods["dctmlp"]["wrist_rms_mm"], source
    for source, methods in res.items():  # every method scored on the same windows, whatever window its model reads
        assert len({m["windows"] for m in methods.values()}) == 1, (source, {k: m["windows"] for k, m in methods.items()})
    none = res["cmu"]["none"]["wrist_rms_mm"]
    assert none == sorted(none)  # holding the pose gets worse with the horizon
    assert res["cmu"]["damped_velocity"]["wrist_rms_mm"][0] < none[0]
    assert "| cmu | none |" in out.with_suffix(".md").read_text()
