"""Operator calibration: a still neutral pose sets the neutral offset and scale, and the robot's hand lands on its workspace centre."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from stlie.cli import main as cli
from stlie.data.generated_motion import OperatorMotion, save_npz


def _still(tmp_path, forearm: float, upper: float = 0.25, seconds: float = 3.0, wobble: float = 0.002, name: str = "still"):
    """A short operator (arm upper + forearm) standing still, elbow at 90 degrees, forearm forward; world z up, facing +x."""
    rng = np.random.default_rng(0)
    n = int(seconds * 30)
    base = np.array([[0.0, 0.17, 1.35], [0.0, 0.17, 1.35 - upper], [forearm, 0.17, 1.35 - upper],
                     [0.0, -0.17, 1.35], [0.0, -0.17, 1.35 - upper], [forearm, -0.17, 1.35 - upper]])
    kp = base[None] + wobble * rng.standard_normal((n, 6, 3))
    motion = OperatorMotion(times=np.arange(n) / 30.0, keypoints=kp, rate_hz=30.0, skeleton="arm", movements=[])
    return save_npz(motion, tmp_path / f"{name}.npz")


def test_a_still_neutral_pose_calibrates_offset_and_scale(tmp_path):
    src = _still(tmp_path, forearm=0.22)
    out = tmp_path / "op.yaml"
    assert cli(["calibrate-operator", "--source", str(src), "--out", str(out)]) == 0
    cal = yaml.safe_load(out.read_text())
    np.testing.assert_allclose(cal["neutral_offset"], [0.22, 0.0, -0.25], atol=0.005)
    assert cal["arm_length_m"] == pytest.approx(0.47, abs=0.01)
    assert cal["workspace_scale"] == pytest.approx(0.55 / 0.47, rel=0.02)  # a shorter arm reaches the same robot workspace

    # applied to a run: the operator's own neutral pose puts the robot's hand on the workspace centre
    from robots.retarget import make_retargeter
    from stlie.runtime.pipeline import torso_keypoints
    from stlie.runtime.session import RunOptions, Session
    from stlie.runtime.sources import load_source
    from stlie.runtime.trajectory import side_keypoints

    session = Session(RunOptions(robot="sim", operator=str(out), progress=False))
    assert session.cfg.retarget.workspace_scale == cal["workspace_scale"]
    rt = make_retargeter(session.cfg)
    pose = torso_keypoints(load_source(str(src)).keypoints[10])
    np.testing.assert_allclose(rt.hand_target(side_keypoints(pose, "right"), "right"), session.cfg.retarget.workspace_center, atol=0.01)


def test_moving_or_implausible_calibrations_are_refused_with_the_reason(tmp_path, capsys):
    moving = _still(tmp_path, forearm=0.22, wobble=0.05, name="moving")
    assert cli(["calibrate-operator", "--source", str(moving), "--out", str(tmp_path / "a.yaml")]) == 2
    assert "hold the neutral pose still" in capsys.readouterr().err
    tiny = _still(tmp_path, forearm=0.05, upper=0.05, name="tiny")
    assert cli(["calibrate-operator", "--source", str(tiny), "--out", str(tmp_path / "b.yaml")]) == 2
    assert "implausible" in capsys.readouterr().err
    assert cli(["calibrate-operator", "--out", str(tmp_path / "c.yaml")]) == 2
    assert "--input" in capsys.readouterr().err
    assert cli(["run", "--robot", "koch", "--operator", str(tmp_path / "nope.yaml")]) == 2


def test_a_joint_map_robot_says_a_calibration_does_not_apply(tmp_path, capsys):
    p = tmp_path / "op.yaml"
    p.write_text(yaml.safe_dump({"side": "right", "neutral_offset": [0.2, 0.0, -0.25], "workspace_scale": 1.1}))
    assert cli(["run", "--robot", "koch", "--operator", str(p)]) == 2
    assert "joint map" in capsys.readouterr().err
    p.write_text(yaml.safe_dump({"side": "middle"}))
    assert cli(["run", "--robot", "sim", "--operator", str(p)]) == 2
    assert "side must be" in capsys.readouterr().err
