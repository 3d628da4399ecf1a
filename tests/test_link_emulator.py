"""The link emulator's impairments, and the latency/offset estimators measured through it."""

from __future__ import annotations

import math
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from sim.link_emulator import LinkEmulator
from stlie.link import OperatorLink, RobotLink

REPO = Path(__file__).resolve().parents[1]
KEY = "emulator-test-key-0123456"


SO_TIMESTAMPNS = 35  # Linux: kernel receive timestamps (CLOCK_REALTIME); not exported by the socket module


@pytest.fixture
def sink():
    """A plain UDP socket standing in for the robot, with kernel arrival timestamps where available."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    if sys.platform.startswith("linux"):
        s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    s.settimeout(1.0)
    yield s
    s.close()


def collect(sock: socket.socket, quiet: float = 0.15) -> list[tuple[bytes, float]]:
    """Read until nothing arrives for ``quiet`` s; (datagram, arrival time.time()) pairs.

    The arrival time is the kernel's when it is there, so a late reader thread does not count.
    """
    out = []
    sock.settimeout(quiet)
    try:
        while True:
            data, anc, _, _ = sock.recvmsg(2048, socket.CMSG_SPACE(16))
            t = time.time()
            for level, kind, payload in anc:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(payload) >= 16:
                    sec, nsec = struct.unpack("qq", payload[:16])
                    t = sec + nsec * 1e-9
            out.append((data, t))
    except socket.timeout:
        return out


def collect_while(sock: socket.socket, send, quiet: float = 0.15) -> list[tuple[bytes, float]]:
    """Run ``send()`` while a thread reads ``sock``."""
    got: list = []
    reader = threading.Thread(target=lambda: got.extend(collect(sock, quiet)))
    reader.start()
    send()
    reader.join()
    return got


def blast(sock: socket.socket, dest, n: int, spacing: float = 0.0) -> None:
    """Send n datagrams (index, time.time() at send)."""
    for i in range(n):
        sock.sendto(struct.pack("!Id", i, time.time()), dest)
        if spacing:
            time.sleep(spacing)
        elif i % 20 == 19:
            time.sleep(0.001)  # keep the loopback socket buffers from overflowing


def trimmed_mean(x: np.ndarray, cut: float = 0.1) -> float:
    x = np.sort(x)
    k = int(len(x) * cut)
    return float(x[k:len(x) - k].mean())


def test_constant_delay_with_jitter_is_accurate(sink):
    # The build VMs lose the CPU for 10-70 ms at random (measured in a busy loop), which delays
    # the releases due meanwhile (visible in late_max_s). Hence: packets spread over 0.5 s, a
    # 10%-trimmed mean next to the plain one, and up to three attempts (a real error fails all).
    for _ in range(3):
        with LinkEmulator(sink.getsockname(), delay=0.1, jitter=0.005, seed=3) as emu, \
                socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as src:
            got = collect_while(sink, lambda: blast(src, emu.address, 100, spacing=0.005))
            late = emu.stats()["forward"]["late_max_s"]
        delays = np.array([t - struct.unpack("!Id", d)[1] for d, t in got])
        assert len(delays) == 100
        ok = abs(delays.mean() - 0.1) < 0.005 and abs(trimmed_mean(delays) - 0.1) < 0.003
        if ok:
            break
    assert ok, (delays.mean(), trimmed_mean(delays), late)
    q1, q3 = np.percentile(delays, [25, 75])
    assert 0.004 < q3 - q1 < 0.012  # the jitter is really there (normal, std 5 ms: IQR 6.7 ms)
    order = [struct.unpack("!Id", d)[0] for d, _ in got]
    assert order != sorted(order)  # 5 ms jitter on 5 ms spacing reorders now and then


def test_zero_jitter_delay_is_sub_millisecond_precise(sink):
    for _ in range(3):
        with LinkEmulator(sink.getsockname(), delay=0.02) as emu, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as src:
            got = collect_while(sink, lambda: blast(src, emu.address, 40, spacing=0.005))
        delays = np.array([t - struct.unpack("!Id", d)[1] for d, t in got])
        if np.median(delays) - 0.02 < 0.001:
            break
    assert 0.02 <= np.median(delays) < 0.021


def test_loss_rate_and_duplicates_within_statistical_tolerance(sink):
    n, loss, dup = 1500, 0.2, 0.1
    with LinkEmulator(sink.getsockname(), loss=loss, duplicate=dup, seed=11) as emu, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as src:
        reader = collect_while(sink, lambda: blast(src, emu.address, n), quiet=0.3)
        st = emu.stats()["forward"]
    ids = [struct.unpack("!Id", d)[0] for d, _ in reader]
    unique = len(set(ids))
    assert st["received"] == n and st["lost"] == n - unique  # nothing lost outside the emulator
    sigma = math.sqrt(n * loss * (1 - loss))
    assert abs(unique - n * (1 - loss)) < 4.5 * sigma
    dups = len(ids) - unique
    kept = n - st["lost"]
    assert dups == st["duplicated"] and abs(dups - kept * dup) < 4.5 * math.sqrt(kept * dup * (1 - dup))


def test_explicit_reordering_and_seeded_repeatability(sink):
    def run(seed):
        with LinkEmulator(sink.getsockname(), reorder=0.3, reorder_gap_s=0.01, seed=seed) as emu, \
                socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as src:
            blast(src, emu.address, 40, spacing=0.001)
            ids = [struct.unpack("!Id", d)[0] for d, _ in collect(sink)]
            return ids, emu.stats()["forward"]["reordered"]
    ids, n_reordered = run(5)
    assert sorted(ids) == list(range(40)) and ids != list(range(40)) and n_reordered > 0
    assert run(5)[1] == n_reordered  # same seed, same decisions
    with pytest.raises(ValueError, match="loss"):
        LinkEmulator(sink.getsockname(), loss=1.5)


class Pump:
    """Operator side sending 17-keypoint frames at ``rate`` Hz on its own thread."""

    def __init__(self, op: OperatorLink, rate: float = 100.0) -> None:
        self.op, self.period, self.stop = op, 1.0 / rate, threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        pose = np.zeros((17, 3), np.float32)
        while not self.stop.wait(self.period):
            self.op.send_frame(pose)

    def close(self) -> None:
        self.stop.set()
        self.thread.join()


def wait_until(pred, timeout: float) -> float | None:
    """Seconds until ``pred()`` held, or None."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if pred():
            return time.monotonic() - t0
        time.sleep(0.01)
    return None


def test_latency_estimate_converges_and_follows_a_delay_change():
    with RobotLink(key=KEY, ping_interval_s=0.05, fallback_latency_s=0.5) as robot, \
            LinkEmulator(robot.address, delay=0.05, jitter=0.002, seed=1) as emu, \
            OperatorLink(emu.address, key=KEY) as op:
        pump = Pump(op)
        try:
            assert wait_until(lambda: robot.synced and abs(robot.latency() - 0.05) < 0.005, 1.5) is not None, robot.latency()
            emu.set_delay(0.15)
            took = wait_until(lambda: abs(robot.latency() - 0.15) < 0.008, 2.0)
            assert took is not None and took < 1.5, robot.latency()
            assert robot.offset() == pytest.approx(0.0, abs=0.003)  # symmetric change: the offset holds
            assert robot.stats()["clock_jumps"] == 0
        finally:
            pump.close()


@pytest.mark.parametrize("step", [4.0, -4.0])
def test_shifted_operator_clock_and_a_clock_jump(step):
    shift = [1000.0]
    with RobotLink(key=KEY, ping_interval_s=0.05) as robot, \
            LinkEmulator(robot.address, delay=0.03, jitter=0.003, seed=2) as emu, \
            OperatorLink(emu.address, key=KEY, clock=lambda: time.monotonic() + shift[0]) as op:
        pump = Pump(op)
        try:
            assert wait_until(lambda: robot.stats()["pongs"] >= 12, 1.5)
            assert wait_until(lambda: abs(robot.offset() - 1000.0) < 0.005, 1.0) is not None, robot.offset()  # 3 ms jitter each way
            assert robot.latency() == pytest.approx(0.03, abs=0.005)
            shift[0] += step  # the operator's clock steps 4 s (back: frames look too old until the reset)
            took = wait_until(lambda: robot.stats()["clock_jumps"] == 1, 1.5)
            assert took is not None
            # the min-RTT window restarts at the jump, so its first samples may carry a CPU stall: allow it to settle
            assert wait_until(lambda: abs(robot.offset() - (1000.0 + step)) < 0.005, 1.0) is not None, robot.offset()
            assert wait_until(lambda: abs(robot.latency() - 0.03) < 0.005, 1.0) is not None, robot.latency()
            n = robot.stats()["accepted"]
            assert wait_until(lambda: robot.stats()["accepted"] > n + 10, 1.0)  # frames keep flowing
            assert (robot.stats()["drop_too_old"] > 0) == (step < 0)
        finally:
            pump.close()


def test_command_line_relays_and_prints_stats_on_ctrl_c(sink):
    proc = subprocess.Popen([sys.executable, "-m", "sim.link_emulator", "--listen", "0", "--forward",
                             f"127.0.0.1:{sink.getsockname()[1]}", "--delay", "0.01", "--loss", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONPATH=str(REPO)))
    try:
        line = proc.stdout.readline()
        assert line.startswith("relaying 127.0.0.1:"), line + proc.stderr.read()
        port = int(line.split()[1].rsplit(":", 1)[1])
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as src:
            src.sendto(b"ping through the emulator", ("127.0.0.1", port))
            assert sink.recv(100) == b"ping through the emulator"
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=5)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "forward  received=1 sent=1 lost=0 duplicated=0 reordered=0 late_max_s=" in out
