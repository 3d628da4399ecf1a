"""Frames from any tracker program: JSON lines or CSV rows, on stdin or a local UDP port.

The format is documented in ``docs/operator-protocol.md``. In short, one frame per line (or per
datagram), six arm keypoints in ``stlie.skeleton.ARM_KEYPOINTS`` order (left shoulder, elbow,
wrist, right shoulder, elbow, wrist), metres, z up, operator facing +x:

    {"t": 12.345, "keypoints": [[x, y, z], ... six of them], "grip": [left, right]}
    12.345,x1,y1,z1,...,x6,y6,z6[,grip_left,grip_right]   (CSV: 19 or 21 numbers; 18 or 20 without the time)

``grip`` (optional): how closed each hand is, 0 open .. 1 closed; robots with a gripper follow the
driving hand's value (without it the gripper stays closed).

``t`` (optional) is the capture time in seconds on the tracker's own clock; it keeps the
frames' spacing (a tracker that batches frames does not add jitter). It is mapped onto this
process's clock by the smallest (arrival - t) seen, so a frame is never stamped later than it
arrived. Without ``t`` a frame is stamped when it arrives.

A line that cannot be read is skipped and counted; :class:`InputProblems` reports each reason
with its line number at most once a second, so a misconfigured tracker is named, not silent.
"""

from __future__ import annotations

import json
import math
import socket
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np

from stlie.errors import ConfigError

N_KEYPOINTS = 6
UP_AXES = {"z": (0.0, 0.0, 1.0), "y": (0.0, 1.0, 0.0), "-y": (0.0, -1.0, 0.0)}


class BadLine(ValueError):
    """A line that is not a frame; the message says why and how to fix it."""


def _grip(values) -> np.ndarray:
    try:
        g = np.asarray(values, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise BadLine('"grip" must be two numbers, left and right hand, 0 open .. 1 closed') from None
    if g.shape != (2,) or not np.all(np.isfinite(g)) or np.any(g < 0) or np.any(g > 1):
        raise BadLine('"grip" must be two numbers, left and right hand, each in 0 (open) .. 1 (closed)')
    return g


def parse_line(text: str, header_ok: bool = True) -> tuple[float | None, np.ndarray, np.ndarray | None] | None:
    """One line -> (sender time or None, (6, 3) keypoints, (2,) grip or None), or None for a blank
    line, a comment or (``header_ok``: before the first frame) a CSV header."""
    grip = None
    text = text.strip()
    if not text or text.startswith("#"):
        return None
    if text.startswith("{"):
        try:
            obj = json.loads(text)
        except json.JSONDecodeError as exc:
            raise BadLine(f"not valid JSON ({exc.msg} at column {exc.colno})") from None
        if not isinstance(obj, dict) or "keypoints" not in obj:
            raise BadLine('a JSON frame needs a "keypoints" list of six [x, y, z] points')
        t = obj.get("t")
        if t is not None and (isinstance(t, bool) or not isinstance(t, (int, float))):
            raise BadLine(f'"t" must be a number of seconds, got {json.dumps(t)[:40]}')
        try:
            kp = np.asarray(obj["keypoints"], dtype=float)
        except (TypeError, ValueError):
            raise BadLine('"keypoints" must be six [x, y, z] lists of numbers') from None
        if obj.get("grip") is not None:
            grip = _grip(obj["grip"])
    else:
        if header_ok and (text[0].isalpha() or text[0] == "_"):
            return None  # a CSV header
        try:
            values = [float(v) for v in text.replace(";", ",").split(",")]
        except ValueError:
            raise BadLine("a CSV row must hold 18 numbers (x, y, z of six keypoints), or 19 with the time first") from None
        t = None
        if len(values) in (3 * N_KEYPOINTS + 1, 3 * N_KEYPOINTS + 3):
            t, values = values[0], values[1:]
        if len(values) == 3 * N_KEYPOINTS + 2:
            grip, values = _grip(values[-2:]), values[:-2]
        if len(values) != 3 * N_KEYPOINTS:
            raise BadLine(f"a CSV row holds {len(values) + (t is not None) + 2 * (grip is not None)} numbers; it needs 18 (six keypoints "
                          "x, y, z), 19 (time first), or either plus two grip values")
        kp = np.asarray(values, dtype=float)
    if kp.size != 3 * N_KEYPOINTS:
        raise BadLine(f"{kp.size // 3 if kp.size % 3 == 0 else kp.size} keypoint values given; a frame has exactly six [x, y, z] points "
                      "(left shoulder, elbow, wrist, right shoulder, elbow, wrist)")
    kp = kp.reshape(N_KEYPOINTS, 3)
    if not np.isfinite(kp).all():
        raise BadLine("a keypoint is NaN or infinite (the tracker lost it?); send only frames with all six keypoints")
    if t is not None and not math.isfinite(t):
        raise BadLine('"t" is not finite')
    return (None if t is None else float(t)), kp, grip


@dataclass
class InputProblems:
    """Counts of skipped lines, each reason reported (with a line number) at most every ``interval_s``."""

    interval_s: float = 1.0
    write: Callable[[str], object] = sys.stderr.write
    counts: dict[str, int] = field(default_factory=dict)
    _last: float = -1e9

    def __call__(self, line_no: int, reason: str) -> None:
        self.counts[reason] = self.counts.get(reason, 0) + 1
        now = time.monotonic()
        if now - self._last >= self.interval_s:
            self._last = now
            self.write(f"operator input line {line_no}: {reason} (skipped; {sum(self.counts.values())} so far)\n")


class SenderClock:
    """Sender timestamps -> this process's clock, by the smallest (arrival - t) seen so far."""

    def __init__(self, clock: Callable[[], float] = time.monotonic):
        self.clock = clock
        self.offset: float | None = None

    def __call__(self, t_sender: float | None) -> float:
        now = self.clock()
        if t_sender is None:
            return now
        d = now - t_sender
        if self.offset is None or d < self.offset:
            self.offset = d
        return min(t_sender + self.offset, now)


def _lines_udp(host: str, port: int, stop: Callable[[], bool]) -> Iterator[str]:
    if host not in ("127.0.0.1", "localhost", "::1"):
        raise ConfigError(f"operator input udp:{host}:{port}: listen on loopback (127.0.0.1) only; the tracker runs on this machine "
                        "and the authenticated link carries frames between machines")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((host, port))
    sock.settimeout(0.2)
    try:
        while not stop():
            try:
                data, _ = sock.recvfrom(65536)
            except socket.timeout:
                continue
            for line in data.decode("utf-8", errors="replace").splitlines():
                yield line
    finally:
        sock.close()


def open_input(spec: str, stop: Callable[[], bool] = lambda: False, stdin=None) -> Iterator[str]:
    """'-' (stdin) or 'udp:HOST:PORT' (a local UDP port) -> the lines that arrive."""
    if spec == "-":
        return iter(stdin or sys.stdin)
    if spec.startswith("udp:"):
        host, _, port = spec[4:].rpartition(":")
        if not port.isdigit():
            raise ConfigError(f"operator input {spec!r}: write udp:127.0.0.1:PORT")
        return _lines_udp(host or "127.0.0.1", int(port), stop)
    raise ConfigError(f"operator input {spec!r}: use '-' for stdin or udp:127.0.0.1:PORT (recordings go through --source)")


def frames(lines: Iterator[str], up: str = "z", scale: float = 1.0, problems: InputProblems | None = None,
           clock: SenderClock | None = None) -> Iterator[tuple[float, np.ndarray, np.ndarray | None]]:
    """Readable frames -> (time on this clock, (6, 3) keypoints in metres, z up, grip or None); unreadable ones are skipped and reported."""
    from stlie.skeleton import to_z_up

    if up not in UP_AXES:
        raise ConfigError(f"--up {up!r}: choose z (z up), y (y up) or -y (y down, camera frames)")
    problems = problems or InputProblems()
    clock = clock or SenderClock()
    header_ok = True
    for n, line in enumerate(lines, 1):
        try:
            got = parse_line(line, header_ok)
        except BadLine as exc:
            problems(n, str(exc))
            continue
        if got is None:
            continue
        header_ok = False
        t, kp, grip = got
        kp = kp * scale
        if up != "z":
            kp = to_z_up(kp, UP_AXES[up])
        yield clock(t), kp, grip
