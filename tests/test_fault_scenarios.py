"""Network faults against the whole robot side: real UDP through the link emulator into a live
Session (receiver, latency estimate, history, predictor, IK, safety layer, simulated UR5e).

One session runs every scenario in turn (starting a session and getting the arm to track costs
more than most faults): a 0.5 s stream pause, a 3 s pause, a 50% loss burst, a reordering burst
and a latency jump from 100 to 800 ms. The timeline waits on conditions with deadlines; the tests
then read the tick log, the safety layer's state changes and the frames' arrivals. They compare
timings with each other and with the safety settings (hold after 0.25 s, stop after 1 s), never
with wall-clock figures, and a pause the host stretched out of its band is run again, so they
hold on a loaded machine (two busy loops beside them).
"""

from __future__ import annotations

import csv
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import pytest

from sim.link_emulator import LinkEmulator
from stlie.data.generated_motion import generate
from stlie.link import OperatorLink
from stlie.runtime.session import RunOptions, Session

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

KEY = "fault-scenario-key-0123456789"
BASE_DELAY = 0.1  #: s, one way
JUMP_DELAY = 0.8
RATE_HZ = 50.0  #: operator frames per second
SESSION_S = 40.0  #: the session's duration: the timeline below normally needs about 20 s of it
STEADY_S = 1.0  #: "tracking again" means tracking without a break for this long
LATENCY_WINDOW_S = 1.0  #: the latency estimator's window (RobotLink's default, which the Session keeps)


class Operator:
    """Streams generated arm motion at RATE_HZ through a LinkEmulator to the robot, on its own thread.

    Operator and robot share ``time.monotonic``, so each frame's true latency is its arrival time
    minus its ``t_operator``.
    """

    def __init__(self, robot_address) -> None:
        motion = generate(SESSION_S + 30.0, rate_hz=RATE_HZ, seed=7)
        self.poses = motion.keypoints[:, :6].astype(np.float32)
        self.emu = LinkEmulator(robot_address, delay=BASE_DELAY, seed=3)
        self.link = OperatorLink(self.emu.address, key=KEY, skeleton="arm")
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="operator", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        t0 = time.monotonic()
        k = 0
        while not self.stop.is_set():
            wait = t0 + k / RATE_HZ - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            self.link.send_frame(self.poses[min(k, len(self.poses) - 1)], time.monotonic())
            k += 1

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=2.0)
        self.link.close()
        self.emu.close()


class Arrivals:
    """Polls the robot link's newest frame: (arrival, true latency) of every frame it sees, and the
    latency estimate at each poll. Frames the poll misses only make a gap look longer by a poll."""

    def __init__(self, session: Session) -> None:
        self.session = session
        self.frames: list[tuple[float, float]] = []
        self.estimates: list[tuple[float, float]] = []  #: (time, estimate)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="arrivals", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        seen = None
        while not self.stop.wait(0.004):
            link = self.session.link
            ev = link.latest() if link is not None else None
            if ev is not None and ev.seq != seen:
                seen = ev.seq
                self.frames.append((ev.t_arrival, ev.t_arrival - ev.t_operator))
            if link is not None:
                self.estimates.append((time.monotonic(), link.latency()))

    def largest_gap(self, start: float, end: float) -> float:
        """Longest time without a new frame between ``start`` and ``end`` (arrival times)."""
        t = [a for a, _ in self.frames if start - 1.0 <= a <= end]
        return float(np.max(np.diff(t))) if len(t) > 1 else math.inf

    def true_latency(self, start: float, end: float) -> float:
        lat = [lat for a, lat in self.frames if start <= a <= end]
        return float(np.median(lat)) if len(lat) >= 10 else math.nan


@dataclass
class Phase:
    name: str
    start: float  #: when the fault began (monotonic)
    end: float  #: when it was undone
    recovered: float | None  #: when the arm had been tracking again for STEADY_S
    gap_s: float = math.nan  #: longest stretch without a frame during the fault
    stats_before: dict = field(default_factory=dict)
    stats_after: dict = field(default_factory=dict)
    notes: dict = field(default_factory=dict)


@dataclass
class Run:
    session: Session
    summary: dict
    phases: dict[str, Phase]
    ticks: dict[str, np.ndarray]
    events: list[tuple[float, str, str]]
    arrivals: Arrivals

    def window(self, start: float, end: float) -> np.ndarray:
        return (self.ticks["t"] >= start) & (self.ticks["t"] <= end)

    def events_between(self, start: float, end: float) -> list[tuple[str, str]]:
        return [(a, b) for t, a, b in self.events if start <= t <= end]


def _state(session: Session) -> str:
    return session.pipelines[0].safety.state.value if session.pipelines else "none"


def _wait_steady(session: Session, deadline_s: float, steady_s: float = STEADY_S) -> float | None:
    """Time at which the arm had been tracking without a break for ``steady_s``, or None."""
    end = time.monotonic() + deadline_s
    since = None
    while time.monotonic() < end:
        now = time.monotonic()
        if _state(session) == "tracking":
            since = since or now
            if now - since >= steady_s:
                return now
        else:
            since = None
        time.sleep(0.005)
    return None


def _read_log(path) -> dict[str, np.ndarray]:
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    head, body = rows[0], rows[1:]
    col = {name: i for i, name in enumerate(head)}
    num = lambda name: np.array([float(r[col[name]]) if r[col[name]] else np.nan for r in body])  # noqa: E731
    joints = sorted(int(n[len("none_cmd"):]) for n in head if n.startswith("none_cmd"))
    return {"t": num("t"), "latency": num("latency_est_s"), "state": np.array([r[col["none_state"]] for r in body]),
            "target": np.stack([num(f"none_target{j}") for j in joints], 1),
            "cmd": np.stack([num(f"none_cmd{j}") for j in joints], 1),
            "q": np.stack([num(f"none_q{j}") for j in joints], 1)}


def _timeline(session: Session, op: Operator, arrivals: Arrivals) -> dict[str, Phase]:
    phases: dict[str, Phase] = {}
    safety = session.cfg.safety

    def pause(name: str, seconds: float, band: tuple[float, float], tries: int = 3) -> None:
        """Pause the stream; again if the host stretched or shrank the gap out of ``band``."""
        for attempt in range(tries):
            start = time.monotonic()
            op.emu.pause()
            time.sleep(seconds)
            op.emu.resume()
            end = time.monotonic()
            recovered = _wait_steady(session, 20.0)
            gap = arrivals.largest_gap(start, recovered or time.monotonic())
            phases[name] = Phase(name, start, end, recovered, gap, notes={"attempts": attempt + 1})
            if recovered is None or band[0] < gap < band[1]:
                return

    def counts() -> dict:
        return {"emulator": op.emu.stats()["forward"], "link": session.link.stats(), "history_late": session.history.late}

    def burst(name: str, seconds: float, on: dict, off: dict) -> None:
        before = counts()
        start = time.monotonic()
        op.emu.set_impairments(**on)
        time.sleep(seconds)
        op.emu.set_impairments(**off)
        after = counts()  # at the end of the burst: the counts cover it alone
        end = time.monotonic()
        recovered = _wait_steady(session, 20.0)
        phases[name] = Phase(name, start, end, recovered, arrivals.largest_gap(start, end), before, after)

    assert _wait_steady(session, 40.0, 2.0) is not None, "the arm never tracked the operator"
    # the 0.5 s pause must land between hold (0.25 s) and stop (1 s) with room for the host either way
    pause("pause_0.5s", 0.5, (safety.hold_after_s + 0.1, safety.stop_after_s - 0.15))
    pause("pause_3s", 3.0, (safety.stop_after_s + 0.5, math.inf))
    burst("loss_50pct", 3.0, {"loss": 0.5}, {"loss": 0.0})
    burst("reordering", 3.0, {"reorder": 0.5, "reorder_gap_s": 0.03}, {"reorder": 0.0})
    # latency jump: frames sent after it arrive 0.7 s after the last ones sent before it
    t0 = time.monotonic()
    before = arrivals.true_latency(t0 - 2.0, t0)
    op.emu.set_delay(JUMP_DELAY)
    followed = None
    end = t0 + 20.0
    while time.monotonic() < end and followed is None:
        now = time.monotonic()
        true = arrivals.true_latency(now - 0.5, now)
        if true > JUMP_DELAY - 0.05 and abs(session.link.latency() - true) < 0.03:
            followed = now
        time.sleep(0.02)
    recovered = _wait_steady(session, 20.0)
    jump = Phase("latency_jump", t0, t0, recovered, arrivals.largest_gap(t0, recovered or time.monotonic()))
    jump.notes = {"true_before": before, "followed": followed}
    phases["latency_jump"] = jump
    return phases


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Run:
    log = tmp_path_factory.mktemp("faults") / "ticks.csv"
    # listen=0: live mode (frames from outside this Session) on a free port, as `teleop run --listen`
    session = Session(RunOptions(listen=0, method="none", duration=SESSION_S, progress=False, key=KEY, compare=False,
                                 latency=BASE_DELAY, log=str(log)))
    box: dict = {}

    def play() -> None:
        try:
            box["summary"] = session.run()
        except BaseException as exc:  # noqa: BLE001 -- reported by the fixture below
            box["error"] = exc

    runner = threading.Thread(target=play, name="session", daemon=True)
    runner.start()
    end = time.monotonic() + 60.0
    while (session.link is None or not session.pipelines) and time.monotonic() < end:
        time.sleep(0.01)
    assert session.link is not None, "the session did not open its link"
    arrivals = Arrivals(session)
    op = Operator(session.link.address)
    try:
        phases = _timeline(session, op, arrivals)
    finally:
        runner.join(timeout=SESSION_S + 60.0)
        op.close()
        arrivals.stop.set()
        arrivals.thread.join(timeout=2.0)
    assert "summary" in box, f"the session did not finish: {box.get('error')!r}"
    assert all(p.recovered is None or p.recovered < session.start + SESSION_S for p in phases.values()), \
        "the timeline ran past the session; raise SESSION_S"
    return Run(session, box["summary"], phases, _read_log(log), list(session.pipelines[0].safety.events), arrivals)


def _speeds(cmd: np.ndarray, dt: float) -> np.ndarray:
    """Per-tick joint speeds (rad/s) of a command sequence."""
    return np.abs(np.diff(cmd, axis=0)) / dt


def _tracking_errors(run: Run, start: float = -math.inf, end: float = math.inf) -> np.ndarray:
    """Per tracking tick, the largest joint gap between target and command (rad)."""
    w = run.window(start, end) & (run.ticks["state"] == "tracking")
    err = np.abs(run.ticks["target"][w] - run.ticks["cmd"][w])
    return np.nanmax(err, axis=1) if len(err) else np.zeros(0)


def _assert_tracks_again(run: Run, p: Phase) -> None:
    """After recovering, the arm follows its targets as closely as it does anywhere in the run: the
    median gap over the steady second is within the run's own 99th percentile (fast reaches included)."""
    assert p.recovered is not None, f"{p.name}: the arm did not track again"
    after = _tracking_errors(run, p.recovered - STEADY_S, p.recovered)
    # every tick of the steady second tracked, and there were enough of them for a median; counted against
    # the ticks the loop really made in that second (a loaded host ticks below the nominal rate)
    ticked = int(np.count_nonzero(run.window(p.recovered - STEADY_S, p.recovered)))
    assert ticked >= 0.1 * STEADY_S * run.session.rate, (p.name, ticked)
    assert len(after) >= ticked - 2, (p.name, len(after), ticked)
    assert np.median(after) <= np.percentile(_tracking_errors(run), 99), (p.name, np.median(after))


def _runs(mask: np.ndarray) -> list[np.ndarray]:
    """Index arrays of the contiguous True stretches of ``mask``."""
    idx = np.flatnonzero(mask)
    return np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1) if len(idx) else []


def test_a_half_second_pause_holds_the_arm_then_tracks_again_without_a_new_startup(run):
    p = run.phases["pause_0.5s"]
    safety = run.session.cfg.safety
    assert safety.hold_after_s < p.gap_s < safety.stop_after_s, p  # the pause really fell between hold and stop
    changes = run.events_between(p.start, p.recovered)
    # it holds, and comes back straight to tracking: no stop, no start-up (a loaded host may add a
    # hold/track blip of its own; those are holds too)
    assert changes and changes[0] == ("tracking", "holding") and changes[-1][1] == "tracking", changes
    assert {b for _, b in changes} <= {"holding", "tracking"}, changes
    hold = _runs(run.window(p.start, p.recovered) & (run.ticks["state"] == "holding"))[0]
    v = _speeds(run.ticks["cmd"][hold], 1.0 / run.session.rate)
    assert len(v) >= 5 and np.all(np.diff(v, axis=0) <= 1e-6), "holding must only ever slow the arm down"
    # held long enough to brake from any speed (max_velocity / max_acceleration ~ 0.1 s): at rest at the end
    assert np.max(v[-1]) < 1e-3, v[-1]
    _assert_tracks_again(run, p)


def test_a_three_second_pause_stops_the_arm_then_starts_up_smoothly(run):
    p = run.phases["pause_3s"]
    cfg = run.session.cfg
    assert p.gap_s > cfg.safety.stop_after_s, p
    changes = run.events_between(p.start, p.recovered)
    states = [b for _, b in changes]
    assert changes and changes[0] == ("tracking", "holding"), changes
    assert "stopped" in states and states[-1] == "tracking", changes
    k = states.index("stopped")
    assert states[k + 1] == "startup", changes  # out of a stop only through a start-up
    assert ("stopped", "tracking") not in changes, changes
    ticks, dt = run.ticks, 1.0 / run.session.rate
    stopped = run.window(p.start, p.recovered) & (ticks["state"] == "stopped")
    # stopped: the command is the arm's own measured pose, it is not driven anywhere
    assert np.max(np.abs(ticks["cmd"][stopped] - ticks["q"][stopped])) < 1e-3
    startups = _runs(run.window(p.start, p.recovered) & (ticks["state"] == "startup"))
    assert startups and len(startups[0]) > 1
    first = startups[0][0]
    # start-up begins where the robot is (one step away at most) ...
    assert np.max(np.abs(ticks["cmd"][first] - ticks["q"][first])) <= cfg.safety.max_step + 1e-9
    # ... and closes the gap gently: relative speed startup_speed plus the target's own (capped the same)
    for up in startups:
        v = _speeds(ticks["cmd"][up[0] - 1:up[-1] + 1], dt)
        assert np.max(v) <= 2 * cfg.safety.startup_speed + 1e-6, np.max(v)
    _assert_tracks_again(run, p)


def test_a_fifty_percent_loss_burst_keeps_the_arm_tracking(run):
    p = run.phases["loss_50pct"]
    lost = p.stats_after["emulator"]["lost"] - p.stats_before["emulator"]["lost"]
    received = p.stats_after["emulator"]["received"] - p.stats_before["emulator"]["received"]
    assert received > 0 and abs(lost / received - 0.5) < 4.5 * math.sqrt(0.25 / received) + 0.02, (lost, received)
    # no stop and no re-start: at most a brief hold if a dozen frames in a row were lost
    assert not {b for _, b in run.events_between(p.start, p.recovered)} & {"stopped", "startup"}
    w = run.window(p.start, p.end)
    assert np.mean(run.ticks["state"][w] == "tracking") > 0.8
    _assert_tracks_again(run, p)


def test_a_reordering_burst_is_absorbed_without_a_hold(run):
    p = run.phases["reordering"]
    reordered = p.stats_after["emulator"]["reordered"] - p.stats_before["emulator"]["reordered"]
    late = p.stats_after["link"]["late"] - p.stats_before["link"]["late"]
    slotted = p.stats_after["history_late"] - p.stats_before["history_late"]
    assert reordered > 0 and late > 0 and slotted > 0, (reordered, late, slotted)  # frames came late, the history used them
    # tracking throughout: no stop, no start-up, and no more holding than a loaded host causes on its own
    assert not {b for _, b in run.events_between(p.start, p.recovered)} & {"stopped", "startup"}
    assert np.mean(run.ticks["state"][run.window(p.start, p.end)] == "tracking") > 0.9
    _assert_tracks_again(run, p)


def test_a_latency_jump_from_100_to_800_ms_is_followed_by_the_estimate(run):
    p = run.phases["latency_jump"]
    before, followed = p.notes["true_before"], p.notes["followed"]
    assert before < JUMP_DELAY / 2, before  # the 100 ms link really was faster, whatever the host adds
    assert followed is not None, "the latency estimate did not reach the new latency"
    est = run.arrivals.estimates
    est_before = np.median([e for t, e in est if p.start - 2.0 <= t < p.start])
    est_after = np.median([e for t, e in est if followed <= t <= followed + 1.0])
    true_after = run.arrivals.true_latency(followed, followed + 1.0)
    # the estimate moved by what the latency moved (the host's share cancels), not by a fixed figure
    assert abs((est_after - est_before) - (true_after - before)) < 0.05, (est_before, est_after, before, true_after)
    # it follows within a couple of the estimator's windows of the first slow frame arriving
    first_slow = next(a for a, lat in run.arrivals.frames if a >= p.start and lat > (before + true_after) / 2)
    assert followed - first_slow < 2.0 * LATENCY_WINDOW_S + 0.5, followed - first_slow
    # the jump leaves the stream silent for ~0.7 s: the arm holds, and with a gap under stop_after_s it
    # resumes without stopping
    events = {b for _, b in run.events_between(p.start, p.recovered)}
    if p.gap_s < run.session.cfg.safety.stop_after_s - 0.05:
        assert "stopped" not in events and "startup" not in events, events
    _assert_tracks_again(run, p)
