"""Robot-side packet filter: turns datagrams into :class:`FrameEvent` objects, drops the rest.

:meth:`Receiver.feed` never raises. Each datagram is either accepted (a frame becomes a
FrameEvent, a pong updates the clock estimate) or dropped and counted under
``stats["drop_<reason>"]``; the reasons are the decoder's (:data:`stlie.link.wire.DECODE_REASONS`)
plus :data:`FILTER_REASONS`.

Filtering rules, in order, for an authenticated frame:

1. ``too_old``: once the clock is synced (at least one pong), a frame whose age
   ``t_arrival - (t_operator - offset)`` exceeds ``max_age_s`` is dropped. Before the first
   pong the age cannot be known and this check is skipped.
2. Session. Each sender picks a random 32-bit session id when it starts. The first session
   seen is adopted. A frame from another session id that is not a retired one is a sender
   restart: it is adopted (``stats["sessions"]``), ordering restarts, and the old id is
   retired, so late packets of the old session are dropped as ``stale_session``.
3. Order, within the session, by RFC 1982 serial arithmetic on the 32-bit seq (so wrapping
   from 2**32-1 to 0 is just "newer"): seq newer than the last accepted one is accepted; a
   seq accepted recently (last ``history`` seqs) with the same timestamp is a ``duplicate``; an older seq is
   ``out_of_order`` -- unless its operator timestamp is later than the last accepted frame's,
   which means the sender restarted its counter with the same session id (a seq reset): that
   frame is accepted and counted in ``stats["restarts"]``; until the new run's seq passes the
   old run's last seq, frames numbered in the old range with timestamps before the reset are
   the old run's stragglers and are dropped as ``stale_session``.

Replay protection therefore rests on seq numbers within a session and on timestamps across
sessions: a recorded packet of an old session is stopped by ``too_old`` (needs sync) or by
the retired list. Insecure links (no key) have no protection against forged packets at all.

Pongs are accepted only for pings this receiver sent (matching seq and echoed t1), once.
Not thread-safe: the transport serialises calls with a lock.
"""

from __future__ import annotations

import logging
import secrets
from collections import OrderedDict, deque
from dataclasses import dataclass

import numpy as np

from stlie.link.clock import LinkClock
from stlie.link.wire import (DECODE_REASONS, FramePacket, PacketRejected, PayloadKind, PongPacket,
                             decode, encode_ping)

log = logging.getLogger(__name__)

FILTER_REASONS = ("too_old", "stale_session", "duplicate", "out_of_order", "unexpected_type",
                  "unknown_pong", "duplicate_pong", "internal_error")
DROP_REASONS = DECODE_REASONS + FILTER_REASONS


@dataclass(frozen=True)
class FrameEvent:
    """One accepted operator frame, with its timing on the robot clock."""

    seq: int
    session: int
    t_operator: float  #: s, operator clock, when the pose was captured
    t_capture: float  #: s, robot clock (time.monotonic): t_operator - offset, or t_arrival - fallback before sync
    t_arrival: float  #: s, robot clock (time.monotonic) when the datagram was read
    latency: float  #: s, this frame's one-way latency, t_arrival - t_capture
    synced: bool  #: whether t_capture came from a measured clock offset (False: fallback latency)
    skeleton: str
    kind: PayloadKind
    data: np.ndarray  #: (rows, 3) float32, read-only: keypoints in m or so(3) rotation vectors in rad


def _newer(a: int, b: int) -> bool:
    """RFC 1982: is 32-bit serial number ``a`` after ``b``?"""
    return 0 < (a - b) % 2**32 < 2**31


class Receiver:
    """Validates, orders and times incoming datagrams; counts every drop by reason."""

    def __init__(self, key: bytes | None, *, max_age_s: float = 1.5, clock: LinkClock | None = None,
                 history: int = 128, retired_sessions: int = 16, pending_pings: int = 64) -> None:
        self.key = key
        self.max_age_s = max_age_s
        self.clock = clock if clock is not None else LinkClock()
        self.session: int | None = None  #: session id of the sender being followed
        self.last_seq: int | None = None
        self.last_t_operator: float | None = None
        self.stats: dict[str, int] = dict.fromkeys(
            ["received", "accepted", "pongs", "pings_sent", "sessions", "restarts", "dropped"]
            + [f"drop_{r}" for r in DROP_REASONS], 0)
        self._recent: OrderedDict[int, float] = OrderedDict()  # accepted seq -> its t_operator
        self._old_run: tuple[int, float] | None = None  # after a counter reset: (old last seq, first new t_operator)
        self._history = history
        self._retired: deque[int] = deque(maxlen=retired_sessions)
        self._ping_session = secrets.randbits(32)
        self._ping_seq = 0
        self._pending: OrderedDict[int, float] = OrderedDict()  # ping seq -> t1
        self._pending_max = pending_pings
        self._answered: deque[int] = deque(maxlen=pending_pings)

    # ---- pings -------------------------------------------------------------------------------
    def make_ping(self, t1: float) -> bytes:
        """A ping stamped with robot time ``t1`` (send it right away); remembered until answered."""
        seq = self._ping_seq
        self._ping_seq = (seq + 1) % 2**32
        self._pending[seq] = t1
        while len(self._pending) > self._pending_max:
            self._pending.popitem(last=False)
        self.stats["pings_sent"] += 1
        return encode_ping(seq, t1, key=self.key, session=self._ping_session)

    # ---- datagrams ---------------------------------------------------------------------------
    def drops(self) -> dict[str, int]:
        """Nonzero drop counts by reason."""
        return {k[5:]: v for k, v in self.stats.items() if k.startswith("drop_") and v}

    def _drop(self, reason: str) -> None:
        self.stats["dropped"] += 1
        self.stats[f"drop_{reason}"] = self.stats.get(f"drop_{reason}", 0) + 1

    def feed(self, datagram: bytes, t_arrival: float) -> FrameEvent | None:
        """Process one datagram read at robot time ``t_arrival``; a FrameEvent if it was an accepted frame.

        Never raises: malformed, unauthenticated, stale and misordered input is counted and dropped.
        """
        self.stats["received"] += 1
        try:
            packet = decode(datagram, key=self.key)
            if isinstance(packet, FramePacket):
                return self._frame(packet, t_arrival)
            if isinstance(packet, PongPacket):
                self._pong(packet, t_arrival)
            else:
                self._drop("unexpected_type")  # a ping reflected back at the robot
        except PacketRejected as exc:
            self._drop(exc.reason)
        except Exception:  # a bug here must not stop the robot's receive loop
            log.exception("link receiver: internal error on a %d-byte datagram", len(datagram))
            self._drop("internal_error")
        return None

    def _pong(self, p: PongPacket, t4: float) -> None:
        t1 = self._pending.get(p.ping_seq)
        if t1 is None or t1 != p.t1:
            self._drop("duplicate_pong" if p.ping_seq in self._answered else "unknown_pong")
            return
        del self._pending[p.ping_seq]
        self._answered.append(p.ping_seq)
        self.clock.on_pong(p.t1, p.t2, p.t3, t4)
        self.stats["pongs"] += 1

    def _remember(self, seq: int, t_operator: float) -> None:
        self._recent[seq] = t_operator
        self._recent.move_to_end(seq)
        while len(self._recent) > self._history:
            self._recent.popitem(last=False)

    def _start_session(self, session: int) -> None:
        if self.session is not None:
            self._retired.append(self.session)
        self.session = session
        self._recent.clear()
        self._old_run = None
        self.stats["sessions"] += 1

    def _frame(self, p: FramePacket, t_arrival: float) -> FrameEvent | None:
        off = self.clock.offset
        if off is not None and t_arrival - (p.t_operator - off) > self.max_age_s:
            self._drop("too_old")
            return None
        if p.session != self.session:
            if p.session in self._retired:
                self._drop("stale_session")
                return None
            self._start_session(p.session)
        elif self._old_run is not None and p.t_operator < self._old_run[1] and not _newer(p.seq, self._old_run[0]):
            self._drop("stale_session")  # a straggler from before the counter reset
            return None
        elif not _newer(p.seq, self.last_seq):  # type: ignore[arg-type]
            if self._recent.get(p.seq) == p.t_operator:
                self._drop("duplicate")
                return None
            if not p.t_operator > self.last_t_operator:  # type: ignore[operator]
                self._drop("out_of_order")
                return None
            self._recent.clear()  # same session, counter reset, newer timestamp: sender restarted
            self._old_run = (self.last_seq, p.t_operator)  # type: ignore[assignment]
            self.stats["restarts"] += 1
        if self._old_run is not None and _newer(p.seq, self._old_run[0]):
            self._old_run = None  # the new run has passed the old one's numbers
        self.last_seq, self.last_t_operator = p.seq, p.t_operator
        self._remember(p.seq, p.t_operator)
        synced = self.clock.synced
        t_capture, latency = self.clock.on_frame(p.t_operator, t_arrival)
        self.stats["accepted"] += 1
        return FrameEvent(p.seq, p.session, p.t_operator, t_capture, t_arrival, latency, synced,
                          p.skeleton, p.kind, p.data)
