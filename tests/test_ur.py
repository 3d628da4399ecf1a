"""UR backend through the real ur_rtde client against sim/ur_controller.py in its own process.

Nothing of ur_rtde is mocked: every test talks RTDE, dashboard and script-port TCP to an emulator
on its own 127.0.0.N, and checks what the emulator saw (its event log and joint state).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import dashboard_client  # ur_rtde is a project dependency: a missing one fails here, it is not skipped
import numpy as np
import pytest
import rtde_receive

from robots.backends.ur import URRobot
from robots.config import load_robot_config
from sim.ur_controller import URControllerProcess, free_loopback_host
from stlie.errors import ConfigError, RobotError, SafetyError

ROOT = Path(__file__).resolve().parent.parent
#: Staleness limit in these tests. Configs use 0.1 s (50 cycles of a hard real-time controller);
#: the emulator is a Python process on 2 shared cores and was seen to stall ~90 ms under load.
STALE_S = 0.5


@pytest.fixture
def emu():
    with URControllerProcess(model="ur5e", unlock_delay_s=0.2) as e:
        yield e


@pytest.fixture
def cfg():
    return load_robot_config("ur5e")


def _wait_for(pred, timeout: float, what: str):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = pred()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def _events(emu, name):
    return emu.events(name)


def _stream(robot: URRobot, q0: np.ndarray, seconds: float, speed: float = 0.3, joint: int = 0):
    """servoJ a ramp on one joint at the config's rate; returns (commanded, measured) per cycle."""
    dt = 1.0 / robot.frequency
    log, t0 = [], time.perf_counter()
    for k in range(int(round(seconds / dt))):
        state = robot.read_state()
        q = q0.copy()
        q[joint] += speed * k * dt
        robot.command_positions(q)
        log.append((q[joint], state.position[joint]))
        time.sleep(max(0.0, t0 + (k + 1) * dt - time.perf_counter()))  # no spinning: 2 shared cores
    return np.array(log)


# --------------------------------------------------------------------------- configs
def test_configs_are_consistent():
    e, cb3 = load_robot_config("ur5e"), load_robot_config("ur5")
    for c in (e, cb3):
        assert c.type == "ur" and c.model == "ur5e" and c.retarget.mode == "ik"
        assert 0.03 <= c.backend["lookahead_time"] <= 0.2 and 100 <= c.backend["gain"] <= 2000
        assert c.backend["rtde_frequency"] == c.control_rate_hz
        assert np.allclose(np.abs(c.upper_limits), [2 * np.pi] * 2 + [np.pi] + [2 * np.pi] * 3, atol=1e-5)
        assert np.max(c.safety.max_velocity) * 1.0 / c.control_rate_hz < c.safety.max_step
    assert (e.control_rate_hz, cb3.control_rate_hz) == (500.0, 125.0)
    sim_yaml = ROOT / "configs" / "robots" / "sim.yaml"
    if sim_yaml.is_file():  # the MuJoCo stand-in must describe the same arm
        sim = load_robot_config("sim")
        assert sim.joint_names == e.joint_names and sim.model == e.model
        assert np.allclose(sim.lower_limits, e.lower_limits) and np.allclose(sim.upper_limits, e.upper_limits)


@pytest.mark.parametrize("bad, match", [({"lookahead_time": 0.5}, "lookahead_time"), ({"gain": 50}, "gain"),
                                        ({"host": ""}, "backend.host"), ({"nonsense": 1}, "nonsense")])
def test_bad_backend_settings_are_config_errors(cfg, bad, match):
    with pytest.raises(ConfigError, match=match):
        URRobot(cfg, **bad)


# --------------------------------------------------------------------------- emulator fidelity
@pytest.mark.timeout(30)
def test_emulator_serves_real_receive_interface(emu):
    r = rtde_receive.RTDEReceiveInterface(emu.host)  # ur_rtde's full default recipe
    try:
        status = emu.status()
        assert np.allclose(r.getActualQ(), status["q"])
        assert (r.getRobotMode(), r.getSafetyMode(), r.getRuntimeState()) == (7, 1, 1)
        assert r.getJointMode() == [253] * 6 and r.getActualMainVoltage() == 48.0  # sizes decode in order
        stamps, t0 = [], time.monotonic()
        ts0 = r.getTimestamp()
        while time.monotonic() - t0 < 0.5:
            stamps.append(r.getTimestamp())
            time.sleep(0.0005)
        steps = np.diff(np.unique(stamps))
        assert steps.min() == pytest.approx(1.0 / 500)  # one package per 2 ms controller cycle
        assert 0.3 < stamps[-1] - ts0 < 0.7  # the controller clock runs in real time
    finally:
        r.disconnect()
    with pytest.raises(RuntimeError, match="no_such_variable"):  # NOT_FOUND, as a real controller answers
        rtde_receive.RTDEReceiveInterface(emu.host, -1.0, ["actual_q", "no_such_variable"])


# --------------------------------------------------------------------------- streaming
@pytest.mark.timeout(40)
def test_servoj_stream_moves_emulated_joints(emu, cfg):
    robot = URRobot(cfg, host=emu.host, stale_after_s=STALE_S)
    with robot:
        q0 = robot.read_state().position
        assert np.allclose(q0, emu.status()["q"])
        log = _stream(robot, q0, 1.0, speed=0.3)
        time.sleep(0.4)  # let the servo settle on the last target
        final = np.array(emu.status()["q"])
    target = q0.copy()
    target[0] += 0.3 * (len(log) - 1) / robot.frequency
    assert np.allclose(final, target, atol=2e-3), f"emulated joints at {final}, commanded {target}"
    lag = np.mean(log[-200:, 0] - log[-200:, 1]) / 0.3  # steady ramp: lag = offset / speed
    # The servo lags by about its lookahead (idle: within 0.6-1.4x of the lead). The host reads the
    # measured joints over RTDE, and on a loaded 2-core machine those reads arrive late (measured
    # up to 1.8x the lead with two busy loops alongside), so only the lower side is tight here.
    assert 0.6 * cfg.actuation_lead_s < lag < 2.5 * cfg.actuation_lead_s, f"servoJ lag {lag:.3f} s"
    start = _events(emu, "servoj_start")[0]
    assert (start["lookahead_time"], start["gain"]) == (0.1, 300.0)
    assert start["time"] == pytest.approx(1.0 / 500)
    assert emu.status()["servoj_packets"] >= 0.9 * len(log)
    assert robot.shutdown_steps == ["servoStop", "stopScript", "disconnect"]
    assert _events(emu, "servo_stop") and _events(emu, "stop_script")
    assert emu.status()["runtime_state"] == 1  # program stopped on the controller


@pytest.mark.timeout(30)
def test_cb3_ur5_at_125_hz():
    with URControllerProcess(model="ur5") as emu:
        with URRobot(load_robot_config("ur5"), host=emu.host, stale_after_s=STALE_S) as robot:
            assert robot.controller["polyscope"].startswith("3.15")
            q0 = robot.read_state().position
            log = _stream(robot, q0, 0.4, speed=0.5, joint=5)
            assert len(log) == 50 and log[-1, 1] > q0[5] + 0.05
        assert _events(emu, "servoj_start")[0]["time"] == pytest.approx(1.0 / 125)
        assert not [e for e in _events(emu, "dashboard") if "remote" in e["command"]]  # CB3 has no such mode
        assert _events(emu, "stop_script")


@pytest.mark.timeout(30)
def test_refuses_unsafe_commands_without_sending(emu, cfg):
    with URRobot(cfg, host=emu.host, stale_after_s=STALE_S) as robot:
        q = robot.read_state().position
        robot.command_positions(q)
        deadline = time.monotonic() + 1.0  # the servoJ packet reaches the controller a little later
        while emu.status()["servoj_packets"] < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.05)
        sent = emu.status()["servoj_packets"]
        assert sent >= 1
        over = q.copy()
        over[2] = 3.2  # elbow limit is pi
        for bad, match in ((over, "elbow_joint"), (np.full(6, np.nan), "non-finite"), (q[:5], "shape"),
                           (q + np.r_[0.05, 0, 0, 0, 0, 0], "jump")):
            with pytest.raises(SafetyError, match=match):
                robot.command_positions(bad)
        time.sleep(0.05)
        assert emu.status()["servoj_packets"] == sent
        robot.command_positions(q)  # a refused command is not a robot fault


@pytest.mark.timeout(30)
def test_move_to_uses_movej(emu, cfg):
    with URRobot(cfg, host=emu.host, stale_after_s=STALE_S) as robot:
        q = robot.read_state().position + 0.1
        robot.move_to(q, speed=1.0, acceleration=2.0)  # returns when the script reports the move done
        assert np.allclose(emu.status()["q"], q, atol=1e-9)
        assert np.allclose(robot.read_state().position, q, atol=1e-3)  # RTDE may be a cycle behind
        robot.command_positions(q)  # servoJ may follow a moveJ
    assert _events(emu, "movej")[0]["duration"] > 0.2


# --------------------------------------------------------------------------- faults
@pytest.mark.timeout(40)
def test_protective_stop_stops_commanding(emu, cfg):
    robot = URRobot(cfg, host=emu.host, stale_after_s=STALE_S)
    with robot:
        q0 = robot.read_state().position
        _stream(robot, q0, 0.2)
        emu.protective_stop()
        with pytest.raises(RobotError, match="protective stop") as info:
            _stream(robot, q0 + np.r_[0.06, 0, 0, 0, 0, 0], 0.5)
        assert "unlock" in str(info.value) and "pendant" in str(info.value)
        time.sleep(0.1)
        sent, status = emu.status()["servoj_packets"], emu.status()
        assert max(abs(v) for v in status["qd"]) < 1e-9 and status["runtime_state"] == 4  # stopped, paused
        with pytest.raises(RobotError, match="protective stop"):
            robot.command_positions(q0)  # sticky: nothing more is sent
        time.sleep(0.05)
        assert emu.status()["servoj_packets"] == sent
    assert "dashboard stop" in robot.shutdown_steps  # the paused script cannot be resumed by 'play'
    assert emu.status()["runtime_state"] == 1
    # Recovery as the message says: unlock from the dashboard, reconnect.
    db = dashboard_client.DashboardClient(emu.host)
    db.connect(2000)
    db.unlockProtectiveStop()
    db.disconnect()
    with URRobot(cfg, host=emu.host, stale_after_s=STALE_S) as again:
        q = again.read_state().position
        again.command_positions(q)


@pytest.mark.timeout(30)
@pytest.mark.parametrize("mode", ["close", "silence"])
def test_connection_drop_is_detected_in_bounded_time(emu, cfg, mode):
    robot = URRobot(cfg, host=emu.host, stale_after_s=STALE_S)
    with robot:
        q0 = robot.read_state().position
        _stream(robot, q0, 0.2)
        emu.drop(mode)
        t0 = time.monotonic()
        with pytest.raises(RobotError, match=r"30004|stale") as info:
            _stream(robot, q0 + np.r_[0.06, 0, 0, 0, 0, 0], 3.0, speed=0.0)
        detected = time.monotonic() - t0
        assert detected < STALE_S + 0.4, f"drop noticed after {detected:.2f} s"
        assert emu.host in str(info.value) and "reconnect" in str(info.value)
        t1 = time.monotonic()
    assert time.monotonic() - t1 < 8.0  # disconnect never hangs, even on a silent controller


@pytest.mark.timeout(30)
def test_rtde_watchdog_stops_script_when_calls_cease(emu, cfg):
    # A 2 Hz (500 ms) watchdog: wide enough that a loaded CI machine's stalls (up to ~100 ms
    # seen here) never trip it while calls keep coming every 20 ms.
    robot = URRobot(cfg, host=emu.host, stale_after_s=STALE_S, watchdog_hz=2.0)
    with robot:
        q = robot.read_state().position
        for _ in range(30):
            robot.command_positions(q)
            time.sleep(0.02)
            robot.read_state()
        assert not _events(emu, "watchdog")
        time.sleep(1.5)  # this side "freezes"
        with pytest.raises(RobotError, match="no longer running"):
            robot.read_state()
    assert _events(emu, "watchdog")[0]["min_frequency"] == 2.0


@pytest.mark.timeout(30)
def test_not_in_remote_control_is_a_clear_error(emu, cfg):
    emu.set_remote_control(False)
    with pytest.raises(RobotError, match="remote control") as info:
        URRobot(cfg, host=emu.host, stale_after_s=STALE_S).connect()
    assert "pendant" in str(info.value)
    assert not _events(emu, "script_started")


@pytest.mark.timeout(30)
def test_second_client_gets_registers_in_use(emu, cfg):
    with URRobot(cfg, host=emu.host, stale_after_s=STALE_S):
        with pytest.raises(RobotError, match="in use by another client"):
            URRobot(cfg, host=emu.host, stale_after_s=STALE_S).connect()
        assert _events(emu, "rtde_inputs_refused")


@pytest.mark.timeout(20)
def test_unreachable_controller_names_host_and_port(cfg):
    host = free_loopback_host(start=250)
    t0 = time.monotonic()
    with pytest.raises(RobotError, match=rf"{host}:29999"):
        URRobot(cfg, host=host).connect()
    assert time.monotonic() - t0 < 3.0


def test_missing_sdk_names_pip_package(cfg, monkeypatch):
    monkeypatch.setitem(sys.modules, "rtde_control", None)  # what an environment without ur-rtde imports
    with pytest.raises(RobotError, match="pip install ur-rtde"):
        URRobot(cfg, host="127.0.0.2").connect()


# --------------------------------------------------------------------------- exit paths
@pytest.mark.timeout(30)
def test_exception_inside_with_still_stops_servo_and_script(emu, cfg):
    with pytest.raises(ZeroDivisionError):
        with URRobot(cfg, host=emu.host, stale_after_s=STALE_S) as robot:
            _stream(robot, robot.read_state().position, 0.1)
            1 / 0
    assert _events(emu, "servo_stop") and _events(emu, "stop_script")


_CHILD = textwrap.dedent("""
    import sys, time
    import numpy as np
    from robots.backends.ur import URRobot
    from robots.config import load_robot_config
    with URRobot(load_robot_config("ur5e"), host=sys.argv[1], stale_after_s=0.5) as robot:
        q = robot.read_state().position
        print("streaming", flush=True)
        while True:
            robot.read_state()
            robot.command_positions(q)
            time.sleep(0.002)
""")


def _readline_within(stream, seconds: float) -> bytes:
    """The next line of a child's pipe, or b"" after ``seconds``: a hung child fails the test instead of hanging it."""
    box: list[bytes] = []
    reader = threading.Thread(target=lambda: box.append(stream.readline()), daemon=True)
    reader.start()
    reader.join(seconds)
    return box[0] if box else b""


@pytest.mark.timeout(180)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["ctrl-c", "killed"])
def test_ctrl_c_or_killed_process_still_stops_the_robot(emu, sig):
    """Ctrl-C reaches the whole terminal process group; SIGKILL gives the parent no chance at all."""
    t0 = time.monotonic()
    child = subprocess.Popen([sys.executable, "-c", _CHILD, emu.host], cwd=ROOT, stdout=subprocess.PIPE,
                             stderr=subprocess.DEVNULL, start_new_session=True,
                             env={**os.environ, "PYTHONPATH": str(ROOT)},
                             # a terminal's SIGINT, even when these tests run from a background job (which ignores it)
                             preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        assert _readline_within(child.stdout, 60.0).strip() == b"streaming"
        # deadlines scale with how slow this host is right now: the child's start (imports, RTDE connect)
        slack = max(10.0, 3 * (time.monotonic() - t0))
        _wait_for(lambda: emu.status()["servoj_packets"] > 50, slack, "servoJ packets")
        os.killpg(child.pid, sig)  # like a terminal: parent and (same group) children
        child.wait(timeout=slack)
        _wait_for(lambda: _events(emu, "stop_script"), slack, "stopScript after the signal")
    finally:
        if child.poll() is None:
            child.kill()
        child.stdout.close()
    assert _events(emu, "servo_stop")
    assert emu.status()["runtime_state"] == 1
