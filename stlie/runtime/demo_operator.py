"""The demo's operator, in a process of its own: a recording played in real time over the emulated link.

It stands for the operator's machine: its own clock reads (CLOCK_MONOTONIC, shared with the
robot side on one host), real UDP through ``sim.link_emulator``, the authenticated link.
"""

from __future__ import annotations

import time

import numpy as np

from stlie.runtime.sources import load_source


def play_operator(conn, source: str | None, source_rate: float, target: tuple, key: str | None, insecure: bool,
                  delay: float, jitter: float, loss: float, seed: int, preroll_s: float = 0.0) -> None:
    """The operator's world, in its own process: the recording played over the emulated link."""
    from sim.link_emulator import LinkEmulator
    from stlie.link import OperatorLink

    rec = load_source(source, source_rate)
    emulator = LinkEmulator(target, delay=delay, jitter=jitter, loss=loss, seed=seed)
    operator = OperatorLink(emulator.address, key=key, insecure=insecure, skeleton="arm")
    conn.send("ready")
    start = conn.recv()  # the recording's t = 0 on CLOCK_MONOTONIC, set once this process is up
    step = float(np.median(np.diff(rec.times))) if len(rec.times) > 1 else 0.02
    pre = np.arange(-preroll_s, 0.0, step) if preroll_s > 0 else np.zeros(0)
    times = np.concatenate([pre, rec.times])
    poses = np.concatenate([np.repeat(rec.keypoints[:1], len(pre), axis=0), rec.keypoints])
    try:
        for t, kp in zip(times, poses):
            wait = start + t - time.monotonic()
            if wait > 0 and conn.poll(wait):
                break  # told to stop
            operator.send_frame(kp.astype(np.float32), time.monotonic())
        conn.poll(None)  # keep answering pings until the robot side is done
    finally:
        conn.send({"emulator": emulator.stats(), "operator": operator.stats()})
        operator.close()
        emulator.close()
