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
from collections import deque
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


def collect(sock: socket.socket, until, deadline_s: float = 10.0) -> list[tuple[bytes, float]]:
    """Read until ``until(got)`` holds or ``deadline_s`` passes; (datagram, arrival time.time()) pairs.

    The arrival time is the kernel's when it is there, so a late reader thread does not count.
    A deadline, not a quiet gap, ends the read: a loaded host can stall a sender longer than any gap.
    """
    out: list[tuple[bytes, float]] = []
    end = time.monotonic() + deadline_s
    sock.settimeout(0.05)
    while not until(out) and time.monotonic() < end:
        try:
            data, anc, _, _ = sock.recvmsg(2048, socket.CMSG_SPACE(16))
        except socket.timeout:
            continue
        t = time.time()
        for level, kind, payload in anc:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(payload) >= 16:
                sec, nsec = struct.unpack("qq", payload[:16])
                t = sec + nsec * 1e-9
        out.append((data, t))
    return out


def collect_while(sock: socket.socket, send, until, deadline_s: float = 10.0) -> list[tuple[bytes, float]]:
    """Run ``send()`` while a thread reads ``sock`` (see :func:`collect`)."""
    got: list = []
    reader = threading.Thread(target=lambda: got.extend(collect(sock, until, deadline_s)))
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


class PlainRelay:
    """Forwards each datagram ``delay`` s after it arrived, with none of the emulator's code (a sleeping
    thread per datagram): what delaying a datagram costs on this host right now (waking threads on time,
    loopback), the reference the emulator's delays are read against."""

    def __init__(self, forward, delay: float) -> None:
        self.forward, self.delay = forward, delay
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.address = self.sock.getsockname()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            try:
                data, _ = self.sock.recvfrom(2048)
            except socket.timeout:
                continue
            threading.Thread(target=self._send_at, args=(time.monotonic() + self.delay, data), daemon=True).start()

    def _send_at(self, due: float, data: bytes) -> None:
        time.sleep(max(0.0, due - time.monotonic()))
        try:
            self.sock.sendto(data, self.forward)
        except OSError:  # closed after a failed test
            pass

    def __enter__(self) -> "PlainRelay":
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.thread.join()
        self.sock.close()


def paired_delays(sink: socket.socket, n: int, spacing: float, delay: float, **impairments):
    """One-way delays (s) of ``n`` datagrams through an emulator with ``delay`` and ``impairments`` and,
    interleaved with them, through a :class:`PlainRelay` with the same delay: (delays, relay delays,
    emulator arrival order, late_max_s).

    The relay sees the same host at the same moments, so what the machine adds shows in both and
    cancels in the comparison; what is left is the emulator's own error (and its jitter).
    """
    with LinkEmulator(sink.getsockname(), delay=delay, seed=3, **impairments) as emu, \
            PlainRelay(sink.getsockname(), delay) as ctrl, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as src:
        def send():
            for i in range(n):
                for tag, dest in ((0, emu.address), (1, ctrl.address)):
                    src.sendto(struct.pack("!BId", tag, i, time.time()), dest)
                time.sleep(spacing)
        got = collect_while(sink, send, until=lambda got: len(got) >= 2 * n)
        late = emu.stats()["forward"]["late_max_s"]
    delays: dict[int, list[float]] = {0: [], 1: []}
    order = []
    for data, t in got:
        tag, i, sent = struct.unpack("!BId", data)
        delays[tag].append(t - sent)
        if tag == 0:
            order.append(i)
    return np.array(delays[0]), np.array(delays[1]), order, late


def measure_until(deadline_s: float, measure, ok):
    """Measure again while the host spoils a run (the build VMs lose the CPU for 10-70 ms at random),
    until ``ok(result)`` or the deadline; the last result. A real error fails every run."""
    end = time.monotonic() + deadline_s
    while True:
        result = measure()
        if ok(result) or time.monotonic() > end:
            return result


def test_constant_delay_with_jitter_is_accurate(sink):
    def iqr(x):
        q1, q3 = np.percentile(x, [25, 75])
        return q3 - q1

    def ok(r):
        d, ctrl, _, _ = r
        return (len(d) == len(ctrl) == 100 and abs(np.median(d) - np.median(ctrl)) < 0.003
                and abs(trimmed_mean(d) - trimmed_mean(ctrl)) < 0.003 and 0.004 < iqr(d) < 0.012 + iqr(ctrl))

    d, ctrl, order, late = measure_until(20.0, lambda: paired_delays(sink, 100, 0.005, 0.1, jitter=0.005), ok)
    assert len(d) == len(ctrl) == 100, (len(d), len(ctrl))
    assert abs(np.median(d) - np.median(ctrl)) < 0.003, (np.median(d), np.median(ctrl), late)
    assert abs(trimmed_mean(d) - trimmed_mean(ctrl)) < 0.003, (trimmed_mean(d), trimmed_mean(ctrl), late)
    # the jitter is really there (normal, std 5 ms: IQR 6.7 ms), and no wider than it plus the host's spread
    assert 0.004 < iqr(d) < 0.012 + iqr(ctrl), (iqr(d), iqr(ctrl))
    assert order != sorted(order)  # 5 ms jitter on 5 ms spacing reorders now and then


def test_zero_jitter_delay_is_sub_millisecond_precise(sink):
    def ok(r):
        d, ctrl, _, _ = r
        return len(d) == len(ctrl) == 40 and np.median(d) - np.median(ctrl) < 0.001

    d, ctrl, order, late = measure_until(20.0, lambda: paired_delays(sink, 40, 0.005, 0.02), ok)
    assert len(d) == len(ctrl) == 40 and order == sorted(order)  # no jitter: no reordering
    assert d.min() >= 0.02 - 1e-6  # never early, however loaded the host
    assert np.median(d) - np.median(ctrl) < 0.001, (np.median(d), np.median(ctrl), late)


def test_loss_rate_and_duplicates_within_statistical_tolerance(sink):
    n, loss, dup = 1500, 0.2, 0.1
    with LinkEmulator(sink.getsockname(), loss=loss, duplicate=dup, seed=11) as emu, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as src:
        def forwarded_all(got):  # every datagram in, every kept copy out and read
            st = emu.stats()["forward"]
            return st["received"] == n and st["sent"] == n - st["lost"] + st["duplicated"] <= len(got)

        reader = collect_while(sink, lambda: blast(src, emu.address, n), until=forwarded_all, deadline_s=30.0)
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
            ids = [struct.unpack("!Id", d)[0] for d, _ in collect(sink, until=lambda got: len(got) >= 40)]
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


WINDOW_S = 1.0  #: the robot link's latency window in these tests


class TrueLatency:
    """The one-way latency each accepted frame really had, from the RobotLink's ``on_frame`` callback.

    Operator and robot read one monotonic clock here (the operator's shifted by ``shift()``), so
    arrival minus capture is known exactly, including whatever a loaded host adds to the emulated
    delay; the estimate is compared with this, not with the emulator's setting.
    """

    def __init__(self, shift=lambda: 0.0) -> None:
        self.shift = shift
        self.frames: deque[tuple[float, float]] = deque(maxlen=5000)  # (arrival, true latency)

    def __call__(self, event) -> None:
        self.frames.append((event.t_arrival, event.t_arrival - (event.t_operator - self.shift())))

    def recent(self, since: float = -math.inf) -> np.ndarray:
        """True latencies of the frames that arrived within the estimator's window (and after ``since``)."""
        frames = list(self.frames)
        if not frames:
            return np.array([])
        last = frames[-1][0]
        return np.array([lat for t, lat in frames if t >= max(last - WINDOW_S, since)])

    def median(self, since: float = -math.inf) -> float:
        lat = self.recent(since)
        return float(np.median(lat)) if len(lat) >= 20 else math.nan

    def floor(self) -> float:
        """5th percentile of the window: the emulated delay less its jitter, barely moved by a host that
        delays most frames for a while (which shifts the median)."""
        lat = self.recent()
        return float(np.percentile(lat, 5)) if len(lat) >= 20 else math.nan

    def first_arrival_above(self, level: float, since: float) -> float | None:
        return next((t for t, lat in list(self.frames) if t >= since and lat > level), None)


def estimate_error(robot: RobotLink, truth: TrueLatency, since: float = -math.inf, seconds: float = 0.5) -> float:
    """Median over ``seconds`` of the latency estimate minus the true latency of the same window's frames.

    Read over a while, not at one instant: a polled condition could pass on one lucky sample."""
    diffs = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        true = truth.median(since)
        if not math.isnan(true):
            diffs.append(robot.latency() - true)
        time.sleep(0.01)
    return float(np.median(diffs)) if diffs else math.nan


def test_latency_estimate_converges_and_follows_a_delay_change():
    truth = TrueLatency()
    with RobotLink(key=KEY, ping_interval_s=0.05, fallback_latency_s=0.5, latency_window_s=WINDOW_S,
                   on_frame=truth) as robot, \
            LinkEmulator(robot.address, delay=0.05, jitter=0.002, seed=1) as emu, \
            OperatorLink(emu.address, key=KEY) as op:
        pump = Pump(op)
        try:
            tracks = lambda tol: robot.synced and abs(robot.latency() - truth.median()) < tol  # noqa: E731
            assert wait_until(lambda: robot.stats()["pongs"] >= 20 and tracks(0.003), 10.0) is not None, \
                (robot.latency(), truth.median())
            err = estimate_error(robot, truth)
            assert abs(err) < 0.0025, err
            assert truth.median() >= 0.05 - 0.002, truth.median()  # the emulated delay is there (a host only adds)
            # a few windows of the old delay first, so following the change takes what the window really holds
            first = truth.frames[0][0]
            assert wait_until(lambda: truth.frames[-1][0] - first > 3 * WINDOW_S, 10.0) is not None
            before = truth.floor()
            t_change = time.monotonic()
            emu.set_delay(0.15)
            # the estimate follows the change...
            assert wait_until(lambda: truth.median() - before > 0.08 and tracks(0.004), 10.0) is not None, \
                (robot.latency(), truth.median(), before)
            # ...once the window holds more new frames than old: about half a window after the first late one
            first_late = truth.first_arrival_above(before + 0.05, since=t_change)
            assert first_late is not None and robot.latest().t_arrival - first_late < 0.8 * WINDOW_S, \
                robot.latest().t_arrival - first_late
            # the frames show the change as it was made, +100 ms, and the estimate stays on them
            assert wait_until(lambda: abs(truth.floor() - before - 0.1) < 0.005, 5.0) is not None, \
                (truth.floor(), before)
            err = estimate_error(robot, truth)
            assert abs(err) < 0.0025, err
            # symmetric change: the offset holds (the true offset is 0: one clock)
            assert wait_until(lambda: abs(robot.offset()) < 0.003, 5.0) is not None, robot.offset()
            assert robot.stats()["clock_jumps"] == 0
        finally:
            pump.close()


@pytest.mark.parametrize("step", [4.0, -4.0])
def test_shifted_operator_clock_and_a_clock_jump(step):
    shift = [1000.0]
    truth = TrueLatency(lambda: shift[0])
    with RobotLink(key=KEY, ping_interval_s=0.05, latency_window_s=WINDOW_S, on_frame=truth) as robot, \
            LinkEmulator(robot.address, delay=0.03, jitter=0.003, seed=2) as emu, \
            OperatorLink(emu.address, key=KEY, clock=lambda: time.monotonic() + shift[0]) as op:
        pump = Pump(op)
        try:
            assert wait_until(lambda: robot.stats()["pongs"] >= 12, 10.0)
            assert wait_until(lambda: abs(robot.offset() - 1000.0) < 0.005, 10.0) is not None, robot.offset()  # 3 ms jitter each way
            assert wait_until(lambda: abs(robot.latency() - truth.median()) < 0.004, 10.0) is not None, \
                (robot.latency(), truth.median())
            err = estimate_error(robot, truth)
            assert abs(err) < 0.004, err
            assert truth.median() >= 0.03 - 0.003, truth.median()  # the emulated delay is there
            t_jump = time.monotonic()
            shift[0] += step  # the operator's clock steps 4 s (back: frames look too old until the reset)
            assert wait_until(lambda: robot.stats()["clock_jumps"] == 1, 10.0) is not None
            # the min-RTT window restarts at the jump, so its first samples may carry a CPU stall: let it refill
            pongs = robot.stats()["pongs"]
            assert wait_until(lambda: robot.stats()["pongs"] >= pongs + 12, 10.0)
            assert wait_until(lambda: abs(robot.offset() - (1000.0 + step)) < 0.005, 10.0) is not None, robot.offset()
            after = t_jump + 0.2  # frames captured on the new clock only (the link delay is 30 ms)
            assert wait_until(lambda: abs(robot.latency() - truth.median(after)) < 0.004, 10.0) is not None, \
                (robot.latency(), truth.median(after))
            err = estimate_error(robot, truth, after)
            assert abs(err) < 0.004, err
            n = robot.stats()["accepted"]
            assert wait_until(lambda: robot.stats()["accepted"] > n + 10, 10.0)  # frames keep flowing
            assert (robot.stats()["drop_too_old"] > 0) == (step < 0)
            assert robot.stats()["clock_jumps"] == 1
        finally:
            pump.close()


def readline_within(stream, seconds: float):
    """The next line of a child's pipe, or an empty one after ``seconds``: a child that hangs fails the test
    instead of hanging it."""
    box: list = []
    reader = threading.Thread(target=lambda: box.append(stream.readline()), daemon=True)
    reader.start()
    reader.join(seconds)
    return box[0] if box else ""


def _ctrl_c_as_in_a_terminal() -> None:
    """A child started from a background job (``pytest ... &``) inherits SIGINT ignored, and Python then installs
    no KeyboardInterrupt handler: give it a terminal's default, which is what these tests press Ctrl-C against."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_command_line_relays_and_prints_stats_on_ctrl_c(sink):
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "sim.link_emulator", "--listen", "0", "--forward",
                             f"127.0.0.1:{sink.getsockname()[1]}", "--delay", "0.01", "--loss", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONPATH=str(REPO)),
                            preexec_fn=_ctrl_c_as_in_a_terminal)
    try:
        line = readline_within(proc.stdout, 60.0)
        startup = time.monotonic() - t0  # how slow this host is right now: the deadlines below scale with it
        assert line.startswith("relaying 127.0.0.1:"), line
        port = int(line.split()[1].rsplit(":", 1)[1])
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as src:
            src.sendto(b"ping through the emulator", ("127.0.0.1", port))
            got = collect(sink, until=lambda got: len(got) >= 1, deadline_s=max(10.0, 5 * startup))
            assert [d for d, _ in got] == [b"ping through the emulator"]
        t_stop = time.monotonic()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=max(10.0, 5 * startup))
        stopping = time.monotonic() - t_stop
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "forward  received=1 sent=1 lost=0 duplicated=0 reordered=0 late_max_s=" in out
    # stopping is far less work than starting (imports, sockets, a thread): taking longer means it waited on
    # something, e.g. a relay thread that does not end
    assert stopping < max(1.0, startup), (stopping, startup)
