"""A run streamed to rerun (``teleop run --rerun``): operator skeleton, forecast, arms and errors.

A tick-ring consumer like the scorer: it reads finished ticks in the consumer thread, so
the control loop never waits on it, and logs them at ``fps`` on the ``time`` timeline
(seconds since the run's start). Two 3D spaces, each in its own units and axes:

- ``operator/``: the received keypoints (``skeleton``), the true wrist (demo runs), every
  arm's forecast wrist at the instant it was sampled (``forecast/<arm>``) and the newest
  forecast's wrist path at each batch (``forecast/<arm>/path``, four a second, at the capture
  time of the forecast's newest observed frame), in
  the operator's torso frame (x forward, y left, z up, origin between the shoulders), m.
- ``robot/``: each arm's links (``<arm>/links``) and end effector, and the ideal pose
  (``ideal/``, the true operator pose retargeted at zero latency, demo runs), robot base frame, m.

Scalars: ``errors/<arm>/ee_mm`` (end effector against the ideal), ``errors/<arm>/forecast_wrist_mm``,
``joints/<arm>/q`` (measured) and ``joints/<arm>/cmd`` (commanded), one series per joint, rad.

``target`` is a ``.rrd`` path (saved), ``spawn`` (a local viewer) or a viewer's gRPC URL
(``rerun+http://127.0.0.1:9876/proxy``). rerun-sdk is the ``rerun`` extra.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence

import numpy as np

from stlie.errors import ConfigError
from stlie.runtime.pipeline import torso_keypoints
from stlie.runtime.trajectory import SIDES

#: Keypoint pairs drawn as bones: (shoulder, elbow), (elbow, wrist) per side, and shoulder to shoulder.
BONES = ((0, 1), (1, 2), (3, 4), (4, 5), (0, 3))
TIMELINE = "time"
COLORS = {"ideal": (90, 200, 90), "compensated": (60, 130, 240), "none": (230, 90, 60)}


def import_rerun():
    """The rerun module, or a :class:`ConfigError` saying how to install it."""
    try:
        import rerun as rr
    except ImportError as exc:
        raise ConfigError("--rerun needs rerun-sdk: pip install 'stlie-teleop[rerun]'") from exc
    return rr


def check_target(target: str) -> None:
    """Refuse a ``--rerun`` target that is none of ``FILE.rrd``, ``spawn`` or a URL, and a missing rerun-sdk, before a run."""
    import_rerun()
    if target == "spawn":
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise ConfigError("--rerun spawn opens rerun's viewer, which needs a display (DISPLAY/WAYLAND_DISPLAY is unset); "
                              "save a FILE.rrd and open it where there is one (rerun FILE.rrd), or give a running viewer's URL")
        return
    if "://" in target:
        return
    if not target.endswith(".rrd"):
        raise ConfigError(f"--rerun {target!r}: give a FILE.rrd to save, 'spawn' for a local viewer, or a viewer's URL "
                          "(rerun+http://HOST:PORT/proxy)")
    folder = os.path.dirname(os.path.abspath(target))
    if not os.path.isdir(folder):
        raise ConfigError(f"--rerun {target}: folder {folder} does not exist; create it or save elsewhere")


def open_stream(target: str, application: str = "stlie-teleop"):
    """A rerun recording stream sending to ``target`` (``FILE.rrd``, ``spawn`` or a gRPC URL)."""
    check_target(target)
    rec = import_rerun().RecordingStream(application)
    if target == "spawn":
        rec.spawn()
    elif "://" in target:
        rec.connect_grpc(target)
    else:
        rec.save(target)
    return rec


class RerunLog:
    """Consumes finished ticks (``(ring, idx)``) and sends every ``1/fps`` s of them to ``rec``.

    Each batch goes out as columns (one ``send_columns`` per entity), not a ``log`` call per
    value: a few hundred microseconds of the GIL per batch, so the control loop keeps its period.
    """

    def __init__(self, rec, names: Sequence[str], side: str, chain: Callable[[np.ndarray], np.ndarray] | None,
                 t0: Callable[[], float | None], history=None, reference: Callable[[float], np.ndarray | None] | None = None,
                 true_wrist: Callable[[float], np.ndarray | None] | None = None,
                 forecasts: Callable[[], dict] | None = None, fps: float = 30.0):
        self.rr = rr = import_rerun()
        self.rec = rec
        self.names = list(names)
        self.chain = chain
        self.t0 = t0
        self.history = history
        self.reference = reference
        self.true_wrist = true_wrist
        self.forecasts = forecasts  #: () -> {arm: newest Trajectory or None}
        self.wrist_index = SIDES[side][2]  #: the driving arm's wrist among the six keypoints
        self._paths: dict[str, object] = {}  #: arm -> the trajectory whose path was sent last
        self.period = 1.0 / fps
        self._next = -np.inf
        self._frames_after = -np.inf
        rec.log("operator", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log("robot", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for name in ["ideal", *self.names]:  # static styles, merged with the values sent over time
            color = [COLORS.get(name, (200, 200, 60))]
            rec.log(f"robot/{name}/links", rr.LineStrips3D.from_fields(colors=color), static=True)
            rec.log(f"robot/{name}/ee", rr.Points3D.from_fields(colors=color, radii=0.012), static=True)
            if name != "ideal":
                rec.log(f"operator/forecast/{name}", rr.Points3D.from_fields(colors=color, radii=0.02), static=True)
                rec.log(f"operator/forecast/{name}/path", rr.LineStrips3D.from_fields(colors=color), static=True)
        rec.log("operator/true_wrist", rr.Points3D.from_fields(colors=[COLORS["ideal"]], radii=0.02), static=True)
        rec.log("operator/skeleton/keypoints", rr.Points3D.from_fields(radii=0.015), static=True)

    def _send(self, path: str, times: list[float], columns) -> None:
        if times:
            self.rec.send_columns(path, indexes=[self.rr.TimeColumn(TIMELINE, duration=np.asarray(times))], columns=columns)

    def _points(self, path: str, rows: list[tuple[float, np.ndarray]]) -> None:
        if rows:
            self._send(path, [t for t, _ in rows], self.rr.Points3D.columns(positions=np.stack([p for _, p in rows])))

    def _scalars(self, path: str, rows: list[tuple[float, float | np.ndarray]]) -> None:
        if rows:
            values = np.stack([np.atleast_1d(v) for _, v in rows])
            cols = self.rr.Scalars.columns(scalars=values.reshape(-1)).partition([values.shape[1]] * len(rows))
            self._send(path, [t for t, _ in rows], cols)

    def _strips(self, path: str, rows: list[tuple[float, np.ndarray]]) -> None:
        if rows:
            self._send(path, [t for t, _ in rows], self.rr.LineStrips3D.columns(strips=[s for _, s in rows]))

    def __call__(self, ring, idx: np.ndarray) -> None:
        t0 = self.t0()
        if t0 is None:
            return
        self._operator_frames(t0)
        self._forecast_paths(t0)
        rows: dict[tuple[str, str], list] = {}

        def put(kind: str, path: str, t: float, value) -> None:
            rows.setdefault((kind, path), []).append((t, value))

        for i in idx:
            t = float(ring.t[i])
            if t + 1e-9 < self._next:
                continue
            self._next = t + self.period
            rt = t - t0
            q_ref = self.reference(t) if self.reference is not None else None
            ee_ref = None
            if q_ref is not None and self.chain is not None:
                links = self.chain(q_ref)
                ee_ref = links[-1]
                put("strips", "robot/ideal/links", rt, links)
                put("points", "robot/ideal/ee", rt, ee_ref)
            if self.true_wrist is not None:
                true_now = self.true_wrist(t)
                if true_now is not None:
                    put("points", "operator/true_wrist", rt, true_now)
            for k, name in enumerate(self.names):
                put("scalars", f"joints/{name}/q", rt, ring.q[i, k].copy())
                put("scalars", f"joints/{name}/cmd", rt, ring.cmd[i, k].copy())
                if self.chain is not None:
                    links = self.chain(ring.q[i, k])
                    put("strips", f"robot/{name}/links", rt, links)
                    put("points", f"robot/{name}/ee", rt, links[-1])
                    if ee_ref is not None:
                        put("scalars", f"errors/{name}/ee_mm", rt, float(np.linalg.norm(links[-1] - ee_ref)) * 1000.0)
                ts = ring.t_sample[i, k]
                if np.isfinite(ts):
                    w = ring.wrist[i, k].copy()
                    put("points", f"operator/forecast/{name}", rt, w)
                    true_w = self.true_wrist(ts) if self.true_wrist is not None else None
                    if true_w is not None:
                        put("scalars", f"errors/{name}/forecast_wrist_mm", rt, float(np.linalg.norm(w - true_w)) * 1000.0)
        send = {"points": self._points, "scalars": self._scalars, "strips": self._strips}
        for (kind, path), values in rows.items():
            send[kind](path, values)

    def _operator_frames(self, t0: float) -> None:
        """The operator frames received since the last batch, on the timeline at their capture instant."""
        if self.history is None:
            return
        times, kps = self.history.since(self._frames_after)
        keep_t, keep_kp = [], []
        for t, kp in zip(times, kps):
            if t < self._frames_after + self.period - 1e-9:
                continue
            self._frames_after = float(t)
            keep_t.append(float(t) - t0)
            keep_kp.append(torso_keypoints(kp))
        if keep_t:
            rr = self.rr
            kp = np.stack(keep_kp)
            self._send("operator/skeleton/keypoints", keep_t, rr.Points3D.columns(positions=kp.reshape(-1, 3)).partition([6] * len(kp)))
            self._send("operator/skeleton/bones", keep_t, rr.LineStrips3D.columns(strips=[f[[a, b]] for f in kp for a, b in BONES])
                       .partition([len(BONES)] * len(kp)))

    def _forecast_paths(self, t0: float) -> None:
        """Each arm's newest forecast, if new since the last batch: its wrist path over the forecast horizon."""
        if self.forecasts is None:
            return
        for name, traj in self.forecasts().items():
            if traj is None or traj is self._paths.get(name) or traj.keypoints is None or len(traj.keypoints) < 2:
                continue
            self._paths[name] = traj
            path = traj.keypoints[: int(2.0 * traj.rate_hz) + 1, self.wrist_index]  # at most 2 s ahead
            self._strips(f"operator/forecast/{name}/path", [(traj.t0 - t0, path)])

    def close(self, timeout_s: float = 5.0) -> str | None:
        """Flush and end the stream (a saved file gets its footer, so readers can index it); a problem is returned, not raised.

        A viewer that went away (or never answered) must not cost the run its summary.
        """
        try:
            self.rec.flush(timeout_sec=timeout_s)
            self.rec.disconnect()
        except Exception as exc:  # noqa: BLE001 - rerun reports a lost viewer as RuntimeError
            return f"rerun stream not completed: {exc}"
        return None
