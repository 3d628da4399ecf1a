"""Session-level safety and honesty: the workspace box is applied, per-tick data stays in fixed
memory and reaches the log as the run goes, and runs that cannot be read say so."""

from __future__ import annotations

import csv
import os
import socket
import subprocess
import sys

import numpy as np
import pytest

from robots.safety import SafetyState, box_distance
from stlie.runtime.scoring import ErrorStat
from stlie.runtime.session import RunOptions, Session
from stlie.runtime.ticklog import STATE_CODE, TickConsumer, TickRing


def test_the_workspace_box_is_applied_in_every_session_pipeline():
    session = Session(RunOptions(method="constant_velocity", progress=False, duration=5.0, compare=True))
    session.setup(session._make_robots())
    layer, pipes = session.safety, session.pipelines
    assert len(pipes) == 2 and layer.arms == 2
    assert all(f is not None for f in layer._ees), "the session built its safety layer without an end effector: the box is never checked"
    home = np.asarray(session.cfg.home, dtype=float)
    q = layer.step_arms([home, home], 0.0, 0.0, np.stack([home, home]))
    # Joint targets that would throw the flange far out of the box: refused tick after tick, on every arm.
    far = home + np.array([0.0, 1.2, -1.2, 0.0, 0.0, 0.0])
    t = 0.0
    for _ in range(400):
        t += layer.dt
        q = layer.step_arms([far, far], t, 0.0, q)
        for k, p in enumerate(pipes):
            assert box_distance(np.asarray(p.ee(q[k])), layer.workspace_min, layer.workspace_max) <= 1e-9
    assert all(p.safety.counters["workspace"] > 0 for p in pipes)


def test_tick_rows_stay_in_fixed_memory_and_reach_the_log_before_the_run_ends(tmp_path):
    ring = TickRing(["a"], 2, capacity=50)
    log = tmp_path / "ticks.csv"
    scored = []
    consumer = TickConsumer(ring, lambda r, idx: scored.extend(r.t[idx].tolist()), str(log),
                            lambda: ["t", "state"], lambda r, i: [f"{r.t[i]:.3f}", int(r.state[i, 0])], period_s=10.0)
    before = (ring.t.nbytes, ring.q.nbytes)
    for k in range(40):
        i = ring.slot()
        ring.t[i], ring.state[i, 0] = k * 0.01, STATE_CODE[SafetyState.TRACKING]
        ring.commit()
    consumer.drain()
    with open(log) as fh:  # already on disk, not only at a clean exit
        assert len(list(csv.reader(fh))) == 41
    for k in range(40, 140):  # the consumer falls more than a ring behind: rows are counted, memory does not grow
        i = ring.slot()
        ring.t[i] = k * 0.01
        ring.commit()
    consumer.close()
    assert (ring.t.nbytes, ring.q.nbytes) == before
    assert consumer.overwritten == 50 and len(scored) == 90


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full to simulate a full disk")
def test_a_full_disk_stops_the_log_but_not_the_run():
    ring = TickRing(["a"], 1, capacity=10)
    consumer = TickConsumer(ring, None, "/dev/full", lambda: ["t"], lambda r, i: ["x" * 5000])
    for _ in range(5):
        ring.commit()
    consumer.close()  # no exception: the failure is reported
    assert consumer.log_error and "logging stopped" in consumer.log_error


def test_error_percentiles_from_the_histogram():
    e = ErrorStat()
    values = np.random.default_rng(0).uniform(0, 100, 5000)
    e.add(values)
    assert abs(e.rms - np.sqrt(np.mean(values**2))) < 1e-9
    assert abs(e.percentile(95) - np.percentile(values, 95)) < 1.0


def test_a_run_that_never_tracks_says_so_and_exits_non_zero(tmp_path):
    """`teleop run --listen` with nobody sending: the summary names the problem, exit code 1."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "summary.json"
    env = {**os.environ, "STLIE_LINK_KEY": "k" * 16}
    r = subprocess.run([sys.executable, "-m", "stlie.cli", "run", "--robot", "sim", "--method", "none", "--listen", str(port),
                        "--duration", "2", "--no-compare", "--json", str(out)], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "never tracked" in r.stdout and out.is_file()


def test_a_servo_port_lost_mid_run_still_leaves_the_summary_and_the_log(tmp_path, monkeypatch):
    """USB unplugged during a demo run on a Feetech arm: a clear error, and the per-tick log and the
    summary up to the fault exist (they used to be written only at a clean exit)."""
    import threading
    import time

    from sim.feetech_bus import FeetechBus
    from stlie.errors import SerialPortLost

    import yaml

    from robots.config import robot_config_dir

    monkeypatch.setenv("STLIE_CALIBRATION_DIR", str(tmp_path / "calibration"))
    log = tmp_path / "ticks.csv"
    cfg = yaml.safe_load((robot_config_dir() / "so101.yaml").read_text())
    cfg["backend"]["timeout_ms"] = 200  # a loaded 2-core machine can starve the emulator thread for a while
    (tmp_path / "so101.yaml").write_text(yaml.safe_dump(cfg))
    with FeetechBus.create(range(1, 7), positions=[2000.0, 1900.0, 2150.0, 2048.0, 1700.0, 2300.0], return_delay=0) as bus:
        session = Session(RunOptions(robot=str(tmp_path / "so101.yaml"), port=bus.port, method="none", duration=20.0, progress=False, log=str(log)))
        def unplug_after_some_ticks() -> None:
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline and getattr(getattr(session, "ring", None), "written", 0) < 300:
                time.sleep(0.05)
            bus.vanish()

        unplug = threading.Thread(target=unplug_after_some_ticks, daemon=True)
        unplug.start()
        with pytest.raises(SerialPortLost):
            session.run()
        unplug.join()
    s = session.summary
    assert s["fault"] and "SerialPortLost" in s["fault"] and any("fault" in p for p in s["problems"])
    with open(log) as fh:
        rows = list(csv.reader(fh))
    assert len(rows) > 250 and rows[0][0] == "t"  # the ticks before the fault reached the disk


def test_a_missing_key_is_refused_before_any_model_loads():
    from stlie.errors import ConfigError

    env = os.environ.pop("STLIE_LINK_KEY", None)
    try:
        with pytest.raises(ConfigError, match="STLIE_LINK_KEY"):
            Session(RunOptions(listen=9, method="sthrn", progress=False))
        with pytest.raises(ConfigError, match="16"):
            Session(RunOptions(listen=9, method="sthrn", progress=False, key="short"))
        with pytest.raises(ConfigError, match="allow-insecure-remote"):
            Session(RunOptions(listen=9, method="none", progress=False, insecure=True, bind="0.0.0.0"))
    finally:
        if env is not None:
            os.environ["STLIE_LINK_KEY"] = env


def test_progress_in_a_log_file_has_no_carriage_returns_and_a_short_recording_is_named(tmp_path):
    from stlie.data.generated_motion import generate, save_npz

    src = save_npz(generate(3.0, seed=3), tmp_path / "short.npz")
    r = subprocess.run([sys.executable, "-m", "stlie.cli", "run", "--robot", "sim", "--method", "none", "--source", str(src),
                        "--duration", "20", "--no-compare"], capture_output=True, text=True, timeout=180)
    assert "\r" not in r.stderr and "starting in" in r.stderr  # lines, not a terminal's redraws; no negative clock
    assert "cut to the recording's 3.0 s" in r.stdout
    assert "scored tracking" in r.stdout and r.returncode == 1  # 3 s of motion is too short to read: said, and exit 1
