"""Receiver filtering rules on hand-made packet sequences (no sockets, no sleeping)."""

from __future__ import annotations

import numpy as np

from stlie.link.clock import ClockEstimator, LatencyEstimator, LinkClock
from stlie.link.receiver import DROP_REASONS, Receiver
from stlie.link.wire import decode, encode_frame, encode_ping, encode_pong

KEY = b"receiver-test-key-0123"
POSE = np.zeros((4, 3))


def pkt(seq: int, t: float, session: int = 1, key: bytes | None = KEY) -> bytes:
    return encode_frame(seq, t, "h36m", "keypoints", POSE + seq, key=key, session=session)


def accepted(rx: Receiver, packets, t_arrival: float = 0.0) -> list[int]:
    return [ev.seq for p in packets if (ev := rx.feed(p, t_arrival)) is not None]


def sync(rx: Receiver, t1: float, offset: float, d: float = 0.01) -> None:
    """Answer one of the receiver's pings as an operator whose clock is robot + offset."""
    ping = decode(rx.make_ping(t1), key=rx.key)
    rx.feed(encode_pong(0, ping.seq, ping.t1, t1 + d + offset, t1 + d + offset, key=KEY, session=1), t1 + 2 * d)


def test_in_order_frames_and_all_reason_keys_present():
    rx = Receiver(KEY)
    assert accepted(rx, [pkt(i, 100.0 + i * 0.01) for i in range(5)]) == [0, 1, 2, 3, 4]
    assert rx.stats["accepted"] == 5 and rx.stats["dropped"] == 0
    assert all(f"drop_{r}" in rx.stats for r in DROP_REASONS)


def test_duplicates_and_reordering_are_dropped_and_counted():
    rx = Receiver(KEY)
    seq = [pkt(0, 1.0), pkt(1, 1.1), pkt(1, 1.1), pkt(3, 1.3), pkt(2, 1.2), pkt(3, 1.3), pkt(4, 1.4), pkt(0, 1.0)]
    assert accepted(rx, seq) == [0, 1, 3, 4]
    assert rx.drops() == {"duplicate": 3, "out_of_order": 1}


def test_garbage_never_raises_and_is_counted():
    rx = Receiver(KEY)
    for junk in [b"", b"\x00" * 3, b"SL" + b"\xff" * 60, pkt(0, 1.0, key=None), pkt(0, 1.0, key=b"x" * 16), b"z" * 5000]:
        assert rx.feed(junk, 0.0) is None
    assert rx.drops() == {"too_short": 2, "bad_version": 1, "unauthenticated": 1, "bad_tag": 1, "too_long": 1}
    assert accepted(rx, [pkt(7, 1.0)]) == [7]  # still working


def test_sequence_wraps_around():
    rx = Receiver(KEY)
    assert accepted(rx, [pkt(2**32 - 2, 1.0), pkt(2**32 - 1, 1.1), pkt(0, 1.2), pkt(1, 1.3)]) == [2**32 - 2, 2**32 - 1, 0, 1]


def test_new_session_is_adopted_and_the_old_one_retired():
    rx = Receiver(KEY)
    assert accepted(rx, [pkt(100, 5.0, session=1), pkt(101, 5.1, session=1)]) == [100, 101]
    assert accepted(rx, [pkt(0, 6.0, session=2), pkt(102, 5.2, session=1), pkt(1, 6.1, session=2)]) == [0, 1]
    assert rx.drops() == {"stale_session": 1}
    assert rx.stats["sessions"] == 2 and rx.session == 2


def test_counter_reset_within_a_session_needs_a_newer_timestamp():
    rx = Receiver(KEY)
    assert accepted(rx, [pkt(i, 10.0 + i, session=9) for i in range(50, 55)]) == list(range(50, 55))
    assert accepted(rx, [pkt(0, 100.0, session=9), pkt(1, 100.1, session=9)]) == [0, 1]
    assert rx.stats["restarts"] == 1
    assert accepted(rx, [pkt(54, 14.0, session=9), pkt(2, 100.2, session=9)]) == [2]  # 54: old-run straggler
    assert rx.drops() == {"stale_session": 1}
    assert accepted(rx, [pkt(i, 100.0 + i * 0.1, session=9) for i in range(3, 60)]) == list(range(3, 60))


def test_too_old_needs_sync_then_uses_the_offset():
    rx = Receiver(KEY, max_age_s=0.5, clock=LinkClock(ClockEstimator(), LatencyEstimator(fallback_s=0.1)))
    first = rx.feed(pkt(0, 1000.0), 5.0)  # no sync: age unknown, accepted with the fallback latency
    assert first is not None and not first.synced and first.t_capture == 4.9
    sync(rx, t1=10.0, offset=990.0)
    assert rx.clock.offset == 990.0 and rx.stats["pongs"] == 1
    ev = rx.feed(pkt(1, 1000.2), 10.3)  # captured at robot 10.2, arrived 10.3
    assert ev is not None and ev.synced and abs(ev.latency - 0.1) < 1e-9 and abs(ev.t_capture - 10.2) < 1e-9
    assert rx.feed(pkt(2, 1000.3), 11.0) is None  # 0.7 s old
    assert rx.drops() == {"too_old": 1}


def test_pongs_must_answer_our_own_pings_once():
    rx = Receiver(KEY)
    ping = decode(rx.make_ping(1.0), key=KEY)
    pong = encode_pong(0, ping.seq, ping.t1, 2.0, 2.0, key=KEY, session=1)
    rx.feed(pong, 1.1)
    rx.feed(pong, 1.2)
    rx.feed(encode_pong(0, 77, 1.0, 2.0, 2.0, key=KEY, session=1), 1.2)
    rx.feed(encode_ping(0, 1.0, key=KEY, session=5), 1.2)
    assert rx.stats["pongs"] == 1
    assert rx.drops() == {"duplicate_pong": 1, "unknown_pong": 1, "unexpected_type": 1}


def test_insecure_receiver():
    rx = Receiver(None)
    assert accepted(rx, [pkt(0, 1.0, key=None), pkt(1, 1.1, key=KEY)]) == [0]
    assert rx.drops() == {"unexpected_tag": 1}
