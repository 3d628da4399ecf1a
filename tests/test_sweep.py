"""`teleop sweep` in robot space: its arguments, its shared pipeline, and a real report read back (PNGs, HTML in a browser, MP4)."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from stlie.cli import main as cli
from stlie.errors import ConfigError, DataError
from stlie.evaluation.robot_sweep import expand_sources, parse_latencies

pytestmark = pytest.mark.timeout(600)


def test_latency_ranges_are_inclusive_and_bad_ones_are_named():
    assert parse_latencies("0:1000:50") == [float(x) for x in range(0, 1001, 50)]
    assert parse_latencies("200,50,100,50") == [50.0, 100.0, 200.0]
    for bad, words in [("300:100:50", "start <= stop"), ("0:100:0", "the step must be positive"), ("fast", "start:stop:step"),
                       ("", "no latency"), ("0:100", "start:stop:step"), ("-5", "0..5000")]:
        with pytest.raises(ConfigError, match=words):
            parse_latencies(bad)


def test_sources_expand_folders_and_missing_ones_fail(tmp_path):
    (tmp_path / "a.npz").write_bytes(b"")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "b.txt.gz").write_bytes(b"")
    (tmp_path / "notes.md").write_text("not a recording")
    assert expand_sources([str(tmp_path)]) == [str(tmp_path / "a.npz"), str(tmp_path / "sub" / "b.txt.gz")]
    assert expand_sources(None) == [None]
    with pytest.raises(DataError, match="does not exist"):
        expand_sources([str(tmp_path / "nope.npz")])
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="holds no recording"):
        expand_sources([str(tmp_path / "empty")])


@pytest.mark.parametrize("argv, words", [
    (["--methods", "none,teleport"], "unknown method 'teleport'"),
    (["--latencies", "500:100:50"], "start <= stop"),
    (["--source", "/nonexistent/take.txt.gz"], "does not exist"),
    (["--robot", "ur7"], "ur7"),
    (["--workers", "0"], "at least 1"),
])
def test_bad_arguments_fail_before_any_work(argv, words, tmp_path, capsys):
    assert cli(["sweep", *argv, "--out", str(tmp_path / "out")]) == 2
    assert words in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_every_method_forecasts_a_prefix_of_its_longer_forecast():
    """The sweep shares forecasts across latencies (CachedForecaster), which holds only if this does."""
    from stlie.models.registry import METHODS, make_predictor
    from stlie.runtime.predictor_runner import forecast
    from stlie.runtime.sources import load_source

    rec = load_source(None)
    kp = rec.keypoints[100:150:2]  # 25 frames of moving arm
    for name, spec in METHODS.items():
        if spec.needs_truth:
            continue
        p = make_predictor(name, "arm_lie")
        short, _, _, _ = forecast(p, kp, 6)
        long, _, _, _ = forecast(p, kp, 25)
        assert short.shape[0] == (1 if p.holds else 7), name
        np.testing.assert_allclose(short, long[: len(short)], atol=1e-6, err_msg=name)


def test_the_sweeps_pipeline_gives_the_live_loops_commands(tmp_path):
    """The live Session's own wiring, played on the simulated clock, commands what the sweep's session commands."""
    import csv

    from stlie.runtime.session import RunOptions, Session
    from stlie.runtime.simulated import SimulatedSession, drive

    def opts(log):
        return RunOptions(method="constant_velocity", duration=6.0, latency=0.15, jitter=0.02, loss=0.05, seed=3, strict=False,
                          log=str(log), progress=False, predictor_process=False, realtime_sim=False)

    SimulatedSession(opts(tmp_path / "sim.csv")).run()
    live = Session(opts(tmp_path / "live.csv"))
    clock = {"now": 0.0}
    live.history.clock = lambda: clock["now"]
    robots = live._make_robots()  # the live loop's sim arms, one control period per command
    live.setup(robots)
    for p in live.pipelines:
        p.runner.clock = lambda: clock["now"]
    live.start = 0.5 + live.opts.preroll_s
    drive(live, [r for _, _, r in robots], lambda t: clock.__setitem__("now", t))

    def commands(path):
        with open(path) as fh:
            rows = list(csv.DictReader(fh))
        cols = [c for c in rows[0] if re.fullmatch(r"(compensated|none)_cmd\d", c)]
        return np.array([[float(r[c]) for c in cols] for r in rows]), cols

    a, cols_a = commands(tmp_path / "sim.csv")
    b, cols_b = commands(tmp_path / "live.csv")
    assert cols_a == cols_b and len(cols_a) == 12
    assert a.shape == b.shape and a.shape[0] > 1000
    assert np.ptp(a, axis=0).max() > 0.1  # the arms moved
    np.testing.assert_allclose(a, b, atol=1e-9)


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


def _browser_images(page: Path, tmp: Path) -> tuple[int, int]:
    """(images loaded, images) of ``page`` in headless Chromium."""
    exe = _chromium()
    if exe is None:
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail("CI=true but chromium is not installed (.ci/run installs Debian's chromium)")
        pytest.skip("chromium is not installed (Debian: apt-get install chromium); the report's browser check needs it")
    probe = tmp / "probe.html"
    script = ("<script>window.addEventListener('load',function(){var im=[].slice.call(document.images);"
              "document.title='IMAGES '+im.filter(function(i){return i.complete&&i.naturalWidth>0;}).length+'/'+im.length;});</script>")
    probe.write_text(page.read_text().replace("</body>", script + "</body>"))
    out = subprocess.run([exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                          "--disable-background-networking", "--disable-component-update", "--disable-sync",
                          f"--user-data-dir={tmp / 'profile'}", "--virtual-time-budget=5000", "--dump-dom", probe.as_uri()],
                         capture_output=True, text=True, timeout=120)
    m = re.search(r"<title>IMAGES (\d+)/(\d+)</title>", out.stdout)
    assert m, f"chromium printed no result: {out.stdout[-500:]} {out.stderr[-1500:]}"
    return int(m.group(1)), int(m.group(2))


@pytest.mark.data
def test_a_small_sweep_on_real_motion_writes_a_report_that_reads_back(data_root, tmp_path):
    from PIL import Image

    take = data_root / "cmu_mocap_expmap" / "train" / "basketball_signal" / "basketball_signal_5.txt.gz"  # held out from training
    out = tmp_path / "report"
    rc = cli(["sweep", "--source", str(take), "--latencies", "0:200:100", "--methods", "none,constant_velocity,dctmlp",
              "--duration", "9", "--workers", "2", "--video", "--out", str(out)])
    assert rc == 0
    for name in ("results.json", "report.md", "report.html", "ee_error.png", "efficiency.png", "hand_path.png", "arms.mp4"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    for png in ("ee_error.png", "efficiency.png", "hand_path.png"):
        with Image.open(out / png) as im:
            im.load()
            px = np.asarray(im.convert("L"), dtype=float)
        assert im.format == "PNG" and px.shape[0] > 200 and px.std() > 5, png  # decodes and is not blank

    r = json.loads((out / "results.json").read_text())
    assert r["latencies_ms"] == [0.0, 100.0, 200.0] and r["robot"] == "sim" and r["seed"] == 0 and r["version"]
    assert set(r["methods"]) == {"none", "constant_velocity", "dctmlp", "oracle"}  # the ceiling is always there
    assert list(r["per_source"]) == r["sources"] and "CMU" in r["sources"][0]
    for m, e in r["methods"].items():
        for key in ("ee_rms_mm", "ee_p95_mm", "efficiency", "joint_rms_rad", "jerk"):
            assert len(e[key]) == 3, (m, key)
        assert all(v is not None and v > 0 for v in e["ee_rms_mm"])
    floor = r["floor_ee_rms_mm"]
    none = np.array(r["methods"]["none"]["ee_rms_mm"])
    assert floor is not None and 0 < floor < none[-1]
    assert none[2] > none[0] + 10  # latency costs the uncompensated arm
    for m in ("constant_velocity", "dctmlp", "oracle"):
        for j, eff in enumerate(r["methods"][m]["efficiency"]):
            expect = (none[j] - r["methods"][m]["ee_rms_mm"][j]) / (none[j] - floor) if none[j] - floor >= 1.0 else None
            assert (eff is None and expect is None) or abs(eff - expect) < 1e-9
    assert r["methods"]["oracle"]["efficiency"][2] > 0.8  # a perfect forecast removes most of the latency error

    # the markdown table says what results.json says
    md = (out / "report.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith("| no compensation |"))
    cells = [c.strip() for c in row.strip("|").split("|")][1:]
    assert [float(c.split()[0]) for c in cells] == [round(v, 1) for v in r["methods"]["none"]["ee_rms_mm"]]
    assert "mocap.cs.cmu.edu" in md  # CMU's acknowledgement

    loaded, total = _browser_images(out / "report.html", tmp_path)
    assert total == 3 and loaded == 3
    assert "http" not in (out / "report.html").read_text().split("<body>")[1].split("mocap.cs.cmu.edu")[0]  # nothing fetched

    import av

    with av.open(str(out / "arms.mp4")) as c:
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    assert len(frames) > 100 and frames[0].shape[1] == 3 * frames[0].shape[0] * 360 // 300
    assert np.abs(frames[-1].astype(float) - frames[len(frames) // 3]).mean() > 0.5  # the arms move


def test_forecast_only_sweep_writes_a_plot_and_errors_grow_with_latency(tmp_path):
    from stlie.data.generated_motion import generate, save_npz

    src = save_npz(generate(40.0, rate_hz=50.0, seed=3), tmp_path / "take.npz")
    out = tmp_path / "report"
    rc = cli(["sweep", "--forecast-only", "--source", str(src), "--methods", "none,damped_velocity", "--latencies", "50,200,600", "--out", str(out)])
    assert rc == 0
    data = json.loads((out / "forecast_sweep.json").read_text())
    none = data["wrist_mm"]["none"]
    assert len(none) == 3 and none[0] < none[1] < none[2]  # holding the pose gets worse with latency
    assert data["wrist_mm"]["damped_velocity"][0] < none[0]  # extrapolation helps at short latency
    import matplotlib.image as mpimg

    img = mpimg.imread(out / "forecast_sweep.png")
    assert img.shape[0] > 300 and img.shape[1] > 500
    assert np.std(img[..., :3]) > 0.05  # not a blank canvas
    assert "no compensation" in (out / "forecast_sweep.md").read_text()


def test_a_hardware_robot_config_is_swept_in_simulation_with_its_own_rate(tmp_path):
    out = tmp_path / "ur"
    from stlie.commands.sweep import available_cores

    assert cli(["sweep", "--robot", "ur5e", "--latencies", "300,600", "--methods", "none", "--duration", "6", "--out", str(out)]) == 0
    r = json.loads((out / "results.json").read_text())
    assert r["robot"] == "ur5e" and r["control_rate_hz"] == 500.0
    # no --workers: one per core, never more than the lockstep groups there are (one per latency here at most)
    assert r["workers"] == min(available_cores(), 2), r["workers"]
    e = r["methods"]["oracle"]
    assert e["efficiency"][0] > 0.8 and r["methods"]["none"]["ee_rms_mm"][0] > r["floor_ee_rms_mm"] + 10


def test_a_run_can_record_its_arms_to_mp4(tmp_path):
    """`teleop run --record`: the same renderer as the sweep's video; here on the simulated clock (same session code)."""
    import av

    from stlie.runtime.session import RunOptions
    from stlie.runtime.simulated import SimulatedSession

    out = tmp_path / "run.mp4"
    s = SimulatedSession(RunOptions(method="constant_velocity", duration=4.0, strict=False, record=str(out)))
    summary = s.run()
    assert summary["video"] == str(out) and out.stat().st_size > 10_000
    with av.open(str(out)) as c:
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    h, w, _ = frames[0].shape
    assert w == 3 * 360 and h == 300  # ideal, compensated and none side by side
    assert abs(len(frames) - 30 * (0.5 + 2.0 + 4.0)) < 10  # 30 fps over the run


def test_a_sweep_is_deterministic_for_a_seed_in_one_or_two_processes():
    """Same seed: the same numbers whether latencies share one process's forecast cache or are split over two
    (three latencies on two workers: one of them is split by method between the two)."""
    from stlie.evaluation.robot_sweep import SweepSpec, run_sweep

    def sweep(workers: int, seed: int = 0) -> dict:
        spec = SweepSpec(latencies_ms=[100.0, 300.0, 500.0], methods=["none", "constant_velocity"], duration_s=6.0, workers=workers,
                         seed=seed, jitter_s=0.02, loss=0.05)
        return run_sweep(spec, progress=False)

    one, two, other = sweep(1), sweep(2), sweep(1, seed=4)
    assert one["methods"] == two["methods"] and one["per_source"] == two["per_source"]
    assert one["series"]["latency_ms"] == two["series"]["latency_ms"] == 100.0
    np.testing.assert_array_equal(one["series"]["ee"]["constant_velocity"], two["series"]["ee"]["constant_velocity"])
    assert one["methods"]["constant_velocity"]["ee_rms_mm"] != other["methods"]["constant_velocity"]["ee_rms_mm"]


def test_forecasts_computed_beforehand_in_shares_are_the_ones_the_runs_ask_for(monkeypatch):
    """A source split over two workers has its forecasts computed once, in two disjoint shares; runs at
    latencies where the jitter is never clipped at zero then compute none themselves, and score the same."""
    from stlie.evaluation import robot_sweep as rs
    from stlie.runtime.predictor_runner import LocalForecaster

    computed = []
    real = LocalForecaster.forecast

    def counted(self, kp, horizon, t_last=None):
        computed.append(self.name)
        return real(self, kp, horizon, t_last)

    monkeypatch.setattr(LocalForecaster, "forecast", counted)
    spec = rs.SweepSpec(latencies_ms=[300.0, 600.0], methods=["none", "constant_velocity"], duration_s=4.0, jitter_s=0.02, loss=0.05)
    methods = ["none", "constant_velocity", "oracle"]
    def windows(store):
        return {key for key in store if key[0] != "longest" and key[0] != "keypoints"}

    whole = windows(rs.forecast_share(spec, methods, None, 0, 1))
    computed.clear()
    shares = [rs.forecast_share(spec, methods, None, k, 2) for k in range(2)]
    union = windows(shares[0]) | windows(shares[1])
    assert union == whole
    # split: each share computes part (a window is in both only where its values repeat, as in the pre-roll's held pose)
    assert all(len(windows(share)) < 0.8 * len(whole) for share in shares)
    assert len(computed) == len(windows(shares[0])) + len(windows(shares[1]))  # each once in its share
    store = {**shares[0], **shares[1]}
    computed.clear()
    rs._CACHE.clear()
    found = rs.run_points(spec, methods, 0, None, [(lat, methods) for lat in spec.latencies_ms], None, forecasts=store)
    assert computed == []
    rs._CACHE.clear()
    own = rs.run_points(spec, methods, 0, None, [(lat, methods) for lat in spec.latencies_ms], None)
    assert len(union) - 2 * len(methods) <= len(computed) <= len(union)  # the windows the runs ask for (a frame's worth more)
    for lat in spec.latencies_ms:
        for m in methods:
            assert _without_wall_times(found["points"][lat]["methods"][m]) == _without_wall_times(own["points"][lat]["methods"][m])


def test_lockstep_groups_split_only_the_leftover_latencies_by_method():
    from stlie.evaluation.robot_sweep import sweep_groups

    methods = ["none", "constant_velocity", "dctmlp", "oracle"]
    lats = [float(x) for x in range(0, 1001, 50)]
    for groups, whole in ((1, 200.0), (2, 200.0), (2, 0.0), (3, 50.0), (4, 0.0), (5, 1000.0)):
        got = sweep_groups(lats, methods, groups, whole)
        assert len(got) == groups
        units = [(lat, m) for g in got for lat, at in g for m in at]
        assert sorted(units) == sorted((lat, m) for lat in lats for m in methods)  # each point exactly once
        arms = [sum(len(at) for _, at in g) for g in got]
        assert max(arms) - min(arms) <= 1, (groups, arms)
        split = [lat for g in got for lat, at in g if len(at) < len(methods)]
        assert whole not in split and len(set(split)) == len(lats) % groups



def _without_wall_times(d):
    """A summary without what the machine's speed sets (the predictors' measured compute times)."""
    if isinstance(d, dict):
        return {k: _without_wall_times(v) for k, v in d.items() if not str(k).startswith("predict_")}
    if isinstance(d, list):
        return [_without_wall_times(v) for v in d]
    return d


@pytest.mark.parametrize("durations", [(5.0, 5.0, 5.0), (3.0, 5.0, 4.0)])
def test_sessions_run_in_lockstep_give_what_each_gives_alone(tmp_path, durations):
    """run_together steps one safety layer for the arms of several sessions (a sweep's latencies):
    each session's summary, commands included, must be exactly its own run's, also where one ends
    before the others (its arms then wait in the layer, and the others' go on commanded apart)."""
    from stlie.runtime.session import RunOptions
    from stlie.runtime.simulated import SimulatedSession, run_together

    def sessions(log_dir):
        out = []
        for k, (latency, loss) in enumerate([(0.05, 0.0), (0.3, 0.1), (0.6, 0.0)]):
            opts = RunOptions(robot="ur5e", latency=latency, jitter=0.02, loss=loss, duration=durations[k], seed=k, strict=False,
                              progress=False, log=str(log_dir / f"{k}.csv"))
            out.append(SimulatedSession(opts, methods=["none", "constant_velocity", "oracle"], floor=k == 1))
        return out

    tmp = tmp_path
    (tmp / "alone").mkdir()
    (tmp / "together").mkdir()
    alone = [s.run() for s in sessions(tmp / "alone")]
    together = run_together(sessions(tmp / "together"))
    assert len(together) == 3
    for a, b in zip(alone, together):
        assert _without_wall_times(a) == _without_wall_times(b)
        assert a["constant_velocity"]["ee_rms_mm"] > 0
    for k in range(3):
        assert (tmp / "alone" / f"{k}.csv").read_text() == (tmp / "together" / f"{k}.csv").read_text()
