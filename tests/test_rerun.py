"""`teleop run --rerun`: a real run saved as a .rrd and read back with rerun's own reader."""

import csv
import os
import subprocess
import sys

import numpy as np
import pytest


def _rerun():
    try:
        import rerun  # noqa: F401
        import rerun.chunk
    except ImportError:
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail("CI=true but rerun-sdk is not installed (the test extra installs it)")
        pytest.skip("rerun-sdk is not installed (pip install 'stlie-teleop[rerun]'); the .rrd read-back needs it")
    return rerun


def _columns(path) -> dict[str, dict[str, list]]:
    """entity path -> {"time": [s], "values": [row arrays]}, from every chunk of the file's recording."""
    import rerun.chunk

    out: dict[str, dict[str, list]] = {}
    for chunk in rerun.chunk.RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if "time" not in names:
            continue
        comp = [n for n in names if ":" in n and not n.startswith("rerun.")]
        entry = out.setdefault(chunk.entity_path, {"time": [], "values": []})
        entry["time"] += [v.value / 1e9 for v in batch.column("time")]  # durations, ns
        for row in batch.column(comp[0]).to_pylist():
            entry["values"].append(np.asarray(row, dtype=float))
    return out


def test_a_run_streams_skeleton_forecast_arms_and_errors_to_a_rrd_that_reads_back(tmp_path):
    _rerun()
    rrd, log = tmp_path / "run.rrd", tmp_path / "ticks.csv"
    out = subprocess.run([sys.executable, "-m", "stlie.cli", "run", "--robot", "sim", "--duration", "6", "--rerun", str(rrd),
                          "--log", str(log), "--lenient"], capture_output=True, text=True, timeout=240, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    data = _columns(rrd)
    for entity in ("/operator/skeleton/keypoints", "/operator/skeleton/bones", "/operator/true_wrist", "/operator/forecast/compensated",
                   "/robot/ideal/links", "/robot/compensated/links", "/robot/compensated/ee", "/robot/none/ee",
                   "/joints/compensated/q", "/joints/compensated/cmd", "/errors/compensated/ee_mm", "/errors/compensated/forecast_wrist_mm"):
        assert entity in data, f"{entity} missing; the file has {sorted(data)}"
    ee = data["/robot/compensated/ee"]
    assert 6 * 30 * 0.6 < len(ee["time"]) < 10 * 30 * 1.2, len(ee["time"])  # ~30 Hz over the run (pre-roll included)
    assert all(k.shape == (6, 3) for k in data["/operator/skeleton/keypoints"]["values"])
    assert all(v.shape == (6,) for v in data["/joints/compensated/q"]["values"])  # one series per joint

    # The arm's end effector in the file is the one the tick log has, at one fixed clock offset.
    with open(log) as fh:
        rows = list(csv.DictReader(fh))
    t_log = np.array([float(r["t"]) for r in rows])
    ee_log = np.array([[float(r[f"compensated_ee_{a}"]) for a in "xyz"] for r in rows])
    offsets = []
    previous = None
    for t, p in zip(ee["time"], ee["values"]):
        k = int(np.argmin(np.linalg.norm(ee_log - p, axis=1)))
        assert np.linalg.norm(ee_log[k] - p) < 1e-5, (t, p, ee_log[k])
        if previous is not None and np.linalg.norm(p - previous) > 1e-3:  # moving: the matching row is unique
            offsets.append(t_log[k] - t)
        previous = p
    assert len(offsets) > 50, "the arm hardly moved: the match above would be trivial"
    assert np.ptp(offsets) < 0.05, f"end effectors matched log rows at different clock offsets: {np.ptp(offsets):.3f} s"

    # Errors in the file are the distances between the arm and the ideal pose it also holds.
    ideal = dict(zip(np.round(data["/robot/ideal/ee"]["time"], 6), data["/robot/ideal/ee"]["values"]))
    arm = dict(zip(np.round(ee["time"], 6), ee["values"]))
    err = data["/errors/compensated/ee_mm"]
    checked = 0
    for t, v in zip(np.round(err["time"], 6), err["values"]):
        if t in ideal and t in arm:
            assert v[0] == pytest.approx(np.linalg.norm(arm[t] - ideal[t]) * 1000.0, abs=1e-3)  # positions are float32 in the file
            checked += 1
    assert checked > 50

    # One frame for the operator space: each forecast path starts at the observed wrist (torso frame).
    skel = data["/operator/skeleton/keypoints"]
    skel_t = np.asarray(skel["time"])
    paths = data["/operator/forecast/compensated/path"]
    assert len(paths["time"]) > 10
    near = 0
    for t, strips in zip(paths["time"], paths["values"]):
        assert strips.ndim == 3 and len(strips) == 1, strips.shape  # one strip per row
        path = strips[0]
        assert len(path) >= 2
        k = int(np.argmin(np.abs(skel_t - t)))
        if abs(skel_t[k] - t) < 0.02:
            near += 1
            assert np.linalg.norm(path[0] - skel["values"][k][5]) < 0.05, (t, path[0], skel["values"][k][5])  # right wrist
    assert near > 5, "too few forecast paths next to a skeleton frame to check the frames agree"
    assert np.median([v[0] for v in err["values"]]) < 500.0  # the arm tracks the ideal pose, not somewhere else


def test_rerun_targets_and_a_missing_sdk_are_refused_before_a_run(tmp_path):
    from stlie.errors import ConfigError
    from stlie.runtime.session import RunOptions, Session

    _rerun()
    with pytest.raises(ConfigError, match="FILE.rrd"):
        Session(RunOptions(rerun=str(tmp_path / "run.txt")))
    with pytest.raises(ConfigError, match="does not exist"):
        Session(RunOptions(rerun=str(tmp_path / "nowhere" / "run.rrd")))
    code = ("import sys; sys.modules['rerun'] = None\n"
            "from stlie.cli import main\n"
            f"sys.exit(main(['run', '--robot', 'sim', '--rerun', {str(tmp_path / 'run.rrd')!r}]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode != 0
    assert "pip install 'stlie-teleop[rerun]'" in out.stderr + out.stdout
    assert not (tmp_path / "run.rrd").exists()


def test_a_viewer_that_never_answers_costs_the_run_nothing_but_a_note(tmp_path, monkeypatch):
    _rerun()
    import json
    import socket

    with socket.socket() as s:  # a local port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    summary = tmp_path / "summary.json"
    out = subprocess.run([sys.executable, "-m", "stlie.cli", "run", "--robot", "sim", "--duration", "5", "--no-compare", "--lenient",
                          "--rerun", f"rerun+http://127.0.0.1:{port}/proxy", "--json", str(summary)],
                         capture_output=True, text=True, timeout=240, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    s = json.loads(summary.read_text())
    assert s["compensated"]["tracking_ticks"] > 0
    assert any("rerun stream not completed" in n for n in s["notes"]), s["notes"]

    from stlie.errors import ConfigError
    from stlie.runtime.rerun_log import check_target

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(ConfigError, match="needs a display"):
        check_target("spawn")
