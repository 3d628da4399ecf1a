"""Operator-to-robot network link: authenticated UDP frames, clock sync and latency estimation.

Public API::

    # transport (stlie.link.udp)
    OperatorLink(target, *, key=None, insecure=False, skeleton="0", kind="keypoints",
                 clock=time.monotonic, bind=None, session=None)
        .send_frame(data, t_operator=None, *, kind=None, skeleton=None) -> int   # seq
        .address, .stats(), .close(), context manager
    RobotLink(port=0, *, host="127.0.0.1", key=None, insecure=False, max_age_s=1.5,
              ping_interval_s=0.2, fallback_latency_s=0.1, fixed_latency=False, clock_window=32,
              latency_window_s=1.0, latency_percentile=50.0, queue_size=256, on_frame=None)
        .get(timeout=None) -> FrameEvent | None, .latest() -> FrameEvent | None
        .latency() -> float, .offset() -> float | None, .synced, .peer, .address
        .stats() -> dict[str, int], .close(), context manager
    LinkConfig (dataclass; OperatorLink.from_config(cfg), RobotLink.from_config(cfg))

    # receiver (stlie.link.receiver): FrameEvent, Receiver(key, *, max_age_s, clock).feed(bytes, t_arrival)
    # clock (stlie.link.clock): offset_rtt, ClockEstimator, LatencyEstimator, LinkClock
    # wire (stlie.link.wire): encode_frame, encode_ping, encode_pong, decode, resolve_key,
    #                         PayloadKind, PacketRejected, MAX_PACKET_BYTES, MAX_ROWS

Keys: a shared secret of >= 16 bytes from ``key=`` / ``link.key`` or ``$STLIE_LINK_KEY``;
``insecure=True`` on both ends disables authentication.
"""

from stlie.link.clock import ClockEstimator, ClockSample, LatencyEstimator, LinkClock, offset_rtt
from stlie.link.receiver import DROP_REASONS, FrameEvent, Receiver
from stlie.link.udp import LinkConfig, OperatorLink, RobotLink
from stlie.link.wire import (KEY_ENV, MAX_PACKET_BYTES, MAX_ROWS, FramePacket, PacketRejected, PayloadKind,
                             PingPacket, PongPacket, decode, encode_frame, encode_ping, encode_pong, resolve_key)

__all__ = [
    "ClockEstimator", "ClockSample", "DROP_REASONS", "FrameEvent", "FramePacket", "KEY_ENV", "LatencyEstimator",
    "LinkClock", "LinkConfig", "MAX_PACKET_BYTES", "MAX_ROWS", "OperatorLink", "PacketRejected", "PayloadKind",
    "PingPacket", "PongPacket", "Receiver", "RobotLink", "decode", "encode_frame", "encode_ping", "encode_pong",
    "offset_rtt", "resolve_key",
]
