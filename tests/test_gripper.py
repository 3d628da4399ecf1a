"""The gripper channel end to end: a grip row in the operator's frames moves the gripper joint, within its limits."""

from __future__ import annotations

import csv
import socket
import threading
import time

import numpy as np
import pytest
import yaml

from robots.config import load_robot_config, robot_config_dir
from robots.retarget import make_retargeter
from stlie.runtime.session import RunOptions, Session
from stlie.runtime.sources import load_source

pytestmark = pytest.mark.timeout(300)


def test_the_joint_map_follows_the_grip_and_stays_closed_without_one():
    cfg = load_robot_config("sim_so101")
    rt = make_retargeter(cfg)
    kp = {"shoulder": np.array([0.0, -0.18, 0.0]), "elbow": np.array([0.0, -0.2, -0.29]), "wrist": np.array([0.26, -0.2, -0.3])}
    g = cfg.joint_names.index("gripper")
    closed = rt.retarget(kp)[g]
    opened = rt.retarget({**kp, "grip": 0.0})[g]
    half = rt.retarget({**kp, "grip": 0.5})[g]
    assert closed == pytest.approx(0.0) and opened == pytest.approx(1.2) and half == pytest.approx(0.6)
    assert rt.retarget({**kp, "grip": 7.0})[g] == pytest.approx(0.0)  # clipped to closed, never past it


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _operator(port: int, seconds: float, stop: threading.Event) -> None:
    """An operator sending the bundled motion with the hand open for the first half, closed after."""
    from stlie.link import OperatorLink

    rec = load_source(None)
    with OperatorLink(("127.0.0.1", port), insecure=True, skeleton="arm", kind="keypoints") as link:
        start = time.monotonic()
        for t, kp in zip(rec.times, rec.keypoints):
            if t > seconds or stop.is_set():
                break
            wait = start + t - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            grip = 0.0 if t < seconds / 2 else 1.0
            link.send_frame(np.vstack([kp, [grip, grip, 0.0]]).astype("float32"))


def _run_with_grip(robot: str, tmp_path, **opts) -> tuple[np.ndarray, np.ndarray, np.ndarray, object]:
    port = _free_port()
    log = tmp_path / f"{robot}.csv"
    session = Session(RunOptions(robot=robot, method="none", listen=port, insecure=True, duration=10.0, progress=False, log=str(log), **opts))
    stop = threading.Event()
    sender = threading.Thread(target=_operator, args=(port, 10.0, stop), daemon=True)
    sender.start()
    try:
        session.run()
    finally:
        stop.set()
        sender.join(timeout=10)
    with open(log) as fh:
        rows = list(csv.DictReader(fh))
    g = session.cfg.joint_names.index("gripper")
    t = np.array([float(r["t"]) for r in rows]) - float(rows[0]["t"])
    q = np.array([float(r[f"none_q{g}"]) for r in rows])
    cmd = np.array([float(r[f"none_cmd{g}"]) for r in rows])
    return t, q, cmd, session.cfg


def _check(t, q, cmd, cfg):
    g = cfg.joint_names.index("gripper")
    lo, hi = cfg.lower_limits[g], cfg.upper_limits[g]
    assert np.all(cmd >= lo - 1e-9) and np.all(cmd <= hi + 1e-9)  # never commanded outside its limits
    early, late = q[(t > 3.5) & (t < 5.0)], q[t > 8.5]
    assert len(early) and len(late)
    assert early.mean() > 0.8 and late.mean() < 0.3, (early.mean(), late.mean())  # opened, then closed


def test_the_sim_gripper_opens_and_closes_with_the_operators_grip(tmp_path):
    _check(*_run_with_grip("sim_so101", tmp_path))


def test_a_feetech_gripper_servo_moves_with_the_grip_on_the_emulator(tmp_path, monkeypatch):
    from sim.feetech_bus import FeetechBus

    monkeypatch.setenv("STLIE_CALIBRATION_DIR", str(tmp_path / "calibration"))
    cfg = yaml.safe_load((robot_config_dir() / "so101.yaml").read_text())
    cfg["backend"]["timeout_ms"] = 200  # a loaded 2-core machine can starve the emulator thread for a while
    (tmp_path / "so101.yaml").write_text(yaml.safe_dump(cfg))
    with FeetechBus.create(range(1, 7), positions=[2048.0] * 6, return_delay=0) as bus:
        t, q, cmd, cfg = _run_with_grip(str(tmp_path / "so101.yaml"), tmp_path, port=bus.port)
        ticks = bus.servo(6).motor.position
    _check(t, q, cmd, cfg)  # q is what the bus read back from the emulated servo: it opened, then closed
    assert abs(ticks - 2048) < 120  # and the servo's own shaft ended near closed (0 rad = the centre tick uncalibrated)
