"""Any tracker's frames into the link: the line format, its errors, and a separate tracker process driving the sim arm."""

from __future__ import annotations

import csv
import json
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from stlie.link.tracker_input import BadLine, InputProblems, SenderClock, frames, parse_line

KP = [[0.0, 0.18, 1.4], [0.0, 0.2, 1.1], [0.25, 0.2, 1.0], [0.0, -0.18, 1.4], [0.0, -0.2, 1.1], [0.25, -0.2, 1.0]]


def test_json_and_csv_lines_give_the_same_frame():
    flat = ",".join(str(v) for p in KP for v in p)
    t1, a, g1 = parse_line(json.dumps({"t": 1.5, "keypoints": KP}))
    t2, b, _ = parse_line(f"1.5,{flat}")
    t3, c, _ = parse_line(flat)
    assert g1 is None
    _, d, g4 = parse_line(json.dumps({"keypoints": KP, "grip": [0.0, 0.75]}))
    _, e, g5 = parse_line(f"2.0,{flat},0,0.75")
    np.testing.assert_array_equal(g4, [0.0, 0.75])
    np.testing.assert_array_equal(g4, g5)
    np.testing.assert_array_equal(d, e)
    assert t1 == t2 == 1.5 and t3 is None
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, c)
    assert a.shape == (6, 3)
    assert parse_line("") is None and parse_line("# comment") is None and parse_line("t,left_shoulder_x") is None


@pytest.mark.parametrize("line, words", [
    ('{"keypoints": [[0, 0, 1]]', "not valid JSON"),
    ('{"kp": []}', '"keypoints" list'),
    (json.dumps({"keypoints": KP[:5]}), "exactly six"),
    (json.dumps({"keypoints": KP, "t": "now"}), '"t" must be a number'),
    (json.dumps({"keypoints": [[float("nan"), 0, 0]] + KP[1:]}).replace("NaN", "NaN"), "NaN or infinite"),
    ("1,2,3", "holds 3 numbers"),
    ("1,2,x", "18 numbers"),
    (json.dumps({"keypoints": KP, "grip": [0.5]}), '"grip" must be two numbers'),
    (json.dumps({"keypoints": KP, "grip": [0.5, 1.5]}), "0 \\(open\\) .. 1"),
])
def test_bad_lines_are_named(line, words):
    with pytest.raises(BadLine, match=words):
        parse_line(line)


def test_bad_lines_are_skipped_and_reported_with_their_line_number():
    out: list[str] = []
    problems = InputProblems(interval_s=0.0, write=out.append)
    lines = [json.dumps({"keypoints": KP}), "garbage,1", json.dumps({"keypoints": KP})]
    got = list(frames(iter(lines), problems=problems))
    assert len(got) == 2 and problems.counts and "line 2" in out[0]


def test_sender_time_keeps_the_spacing_and_is_never_later_than_arrival():
    now = [100.0]
    clock = SenderClock(lambda: now[0])
    stamps = []
    for k, delay in enumerate([0.03, 0.01, 0.05, 0.01]):  # frames 1/30 s apart, delivered with varying delay
        now[0] = 100.0 + k / 30 + delay
        stamps.append(clock(5.0 + k / 30))
    assert all(s <= 100.0 + k / 30 + d + 1e-12 for k, (s, d) in enumerate(zip(stamps, [0.03, 0.01, 0.05, 0.01])))
    np.testing.assert_allclose(np.diff(stamps[1:]), 1 / 30, atol=1e-9)  # once the fastest delivery is seen, spacing is exact


def test_units_and_up_axis_are_converted():
    y_down_mm = np.array(KP)[:, [0, 2, 1]] * np.array([1, -1, 1]) * 1000  # a camera frame: y down, millimetres
    line = json.dumps({"keypoints": y_down_mm.tolist()})
    (_, kp, _), = frames(iter([line]), up="-y", scale=0.001)
    z = kp[:, 2]
    assert z[0] > z[1] > z[2] - 0.2  # shoulders above elbows: z is up again
    np.testing.assert_allclose(np.linalg.norm(kp[2] - kp[1]), np.linalg.norm(np.subtract(KP[2], KP[1])), rtol=1e-9)


TRACKER = r"""
import json, sys, time
from stlie.runtime.sources import load_source
rec = load_source(None)
start = time.monotonic()
for k, (t, kp) in enumerate(zip(rec.times, rec.keypoints)):
    if t > float(sys.argv[1]):
        break
    wait = start + t - time.monotonic()
    if wait > 0:
        time.sleep(wait)
    if k == 2:
        print("this is not a frame", flush=True)
    print(json.dumps({"t": t, "keypoints": kp.round(5).tolist()}), flush=True)
"""


@pytest.mark.timeout(300)
def test_a_tracker_in_another_process_drives_the_sim_arm_through_teleop_operator(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    teleop = [sys.executable, "-m", "stlie.cli"]
    robot = subprocess.Popen(teleop + ["run", "--robot", "sim", "--listen", str(port), "--insecure", "--duration", "14",
                                       "--log", str(tmp_path / "log.csv"), "--json", str(tmp_path / "s.json")],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(3.0)  # the robot side binds its port (poll below checks it came up)
    assert robot.poll() is None, robot.communicate()[1][-2000:]
    tracker = subprocess.Popen([sys.executable, "-c", TRACKER, "12"], stdout=subprocess.PIPE)
    operator = subprocess.Popen(teleop + ["operator", "--input", "-", "--to", f"127.0.0.1:{port}", "--insecure"], stdin=tracker.stdout,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    tracker.stdout.close()
    _, op_err = operator.communicate(timeout=120)
    tracker.wait(timeout=30)
    robot.communicate(timeout=120)
    assert "line 3" in op_err and "skipped" in op_err  # the bad line was named
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["link"]["accepted"] > 200, summary["link"]
    assert summary["compensated"]["tracking_ticks"] > 200
    with open(tmp_path / "log.csv") as fh:
        rows = list(csv.DictReader(fh))
    q = np.array([[float(r[f"compensated_q{j}"]) for j in range(6)] for r in rows])
    assert np.ptp(q, axis=0).max() > 0.3  # the arm followed the operator's motion
