"""The live run's progress line: clock, latency estimate, frames accepted, each arm's safety state."""

from __future__ import annotations

import sys
import threading
import time


def start_progress(session, stop: threading.Event, start: float) -> threading.Thread:
    """A thread printing one status line every 0.5 s (every 5 s, without carriage returns, to a log file) until ``stop``."""
    tty = sys.stderr.isatty()

    def show() -> None:
        last_line = -1e9
        while not stop.wait(0.5):
            el = time.monotonic() - start
            states = " ".join(f"{p.name}:{p.safety.state.value}" for p in session.pipelines)
            lat = session.link.latency() * 1000 if session.link else float("nan")
            clock = f"starting in {-el:3.1f} s" if el < 0 else f"{el:5.1f}/{session.opts.duration:.0f} s"
            problem = session.link.auth_problem()
            line = f"  {clock}  latency {lat:5.0f} ms  frames {session.link.stats().get('accepted', 0):5d}  {states}" + (f"  [{problem}]" if problem else "")
            if tty:
                sys.stderr.write(f"\r{line}   ")
            elif time.monotonic() - last_line >= 5.0:  # a log file gets a line every 5 s, no carriage returns
                sys.stderr.write(line + "\n")
                last_line = time.monotonic()
            sys.stderr.flush()
        if tty:
            sys.stderr.write("\n")

    th = threading.Thread(target=show, name="progress", daemon=True)
    th.start()
    return th
