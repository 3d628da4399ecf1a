"""MP4 of arms side by side, rendered offscreen with MuJoCo: the ideal pose, the delayed arm, the compensated arm.

Used by ``teleop sweep --video`` and ``teleop run --record FILE.mp4``. Rendering needs an
OpenGL context without a display (EGL; OSMesa as a fallback) and encoding needs PyAV (the
``video`` extra: ``pip install 'stlie-teleop[video]'``); :func:`check_video` says which is
missing before any work starts.
"""

from __future__ import annotations

import os
from collections.abc import Callable

import numpy as np

from stlie.errors import ConfigError


class JointRecorder:
    """A tick-ring consumer keeping every pipeline's measured joints (and the reference's) at ``fps``."""

    def __init__(self, names: list[str], reference: Callable[[float], np.ndarray | None] | None = None, fps: float = 30.0):
        self.names = list(names)
        self.reference = reference
        self.period = 1.0 / fps
        self.t: list[float] = []
        self.q: list[np.ndarray] = []
        self.q_ref: list[np.ndarray | None] = []
        self._next = -np.inf

    def __call__(self, ring, idx: np.ndarray) -> None:
        for i in idx:
            t = float(ring.t[i])
            if t + 1e-9 < self._next:
                continue
            self._next = t + self.period
            self.t.append(t)
            self.q.append(ring.q[i].copy())
            self.q_ref.append(self.reference(t) if self.reference is not None else None)

    def tracks(self) -> dict[str, np.ndarray]:
        """label -> (N, n) joints; the ideal first where a reference was given (its gaps hold the nearest pose)."""
        out: dict[str, np.ndarray] = {}
        if not self.t:
            return out
        if self.reference is not None and any(q is not None for q in self.q_ref):
            ref = list(self.q_ref)
            first = next(q for q in ref if q is not None)
            last = first
            for k, q in enumerate(ref):
                last = q if q is not None else last
                ref[k] = last
            out["ideal"] = np.stack(ref)
        q = np.stack(self.q)
        for p, name in enumerate(self.names):
            out[name] = q[:, p]
        return out


def _in_fresh_process(fn, *args):
    """Run ``fn(*args)`` in a new interpreter: MuJoCo picks its GL backend (MUJOCO_GL) once, at import,
    and this process may already have imported it with an on-screen one."""
    import multiprocessing as mp

    os.environ.setdefault("MUJOCO_GL", "egl")  # inherited by the child; offscreen, no display needed
    ctx = mp.get_context("spawn")
    with ctx.Pool(1) as pool:
        ok, value = pool.apply(_call, (fn, args))
    if not ok:
        raise ConfigError(value)
    return value


def _call(fn, args):
    try:
        return True, fn(*args)
    except ConfigError as exc:
        return False, str(exc)
    except Exception as exc:  # noqa: BLE001 - reported to the parent as a named error
        return False, f"{type(exc).__name__}: {exc}"


def _probe_gl() -> None:
    import mujoco

    try:
        m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='0.1'/></worldbody></mujoco>")
        with mujoco.Renderer(m, 32, 32) as r:
            r.update_scene(mujoco.MjData(m))
            r.render()
    except Exception as exc:  # noqa: BLE001 - any GL failure means: no offscreen rendering here
        raise ConfigError(f"no offscreen OpenGL for the video (MUJOCO_GL={os.environ.get('MUJOCO_GL')}: {exc}); "
                          "install EGL (Debian: libegl1) or OSMesa (libosmesa6 and MUJOCO_GL=osmesa), or drop --video/--record") from None


def check_video() -> None:
    """Raise a ConfigError naming what is missing (encoder or offscreen GL) for a video."""
    try:
        import av  # noqa: F401
    except ImportError:
        raise ConfigError("a video needs PyAV: pip install 'stlie-teleop[video]' (or pip install av)") from None
    _in_fresh_process(_probe_gl)


LABELS = {"ideal": "ideal (true pose, no latency)", "none": "no compensation (delayed)"}


def render_arms(model_name: str, joint_names: list[str], times: np.ndarray, tracks: dict[str, np.ndarray], path, fps: float = 30.0,
                size: tuple[int, int] = (360, 300), labels: dict[str, str] | None = None) -> str:
    """Write an MP4 with one panel per track (same camera), each the arm at those joints; returns the path."""
    return _in_fresh_process(_render, model_name, joint_names, np.asarray(times), {k: np.asarray(v) for k, v in tracks.items()},
                             str(path), fps, size, labels)


def _render(model_name, joint_names, times, tracks, path, fps, size, labels) -> str:
    import av
    import mujoco
    from PIL import Image, ImageDraw

    from robots.description import load_model

    labels = {**LABELS, **(labels or {})}
    model = load_model(model_name)
    data = mujoco.MjData(model)
    qadr = []
    for j in joint_names:
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j)
        if jid < 0:
            raise ConfigError(f"joint '{j}' is not in MuJoCo model '{model_name}'")
        qadr.append(int(model.jnt_qposadr[jid]))
    w, h = size
    cam = mujoco.MjvCamera()
    cam.lookat[:] = [0.3, 0.0, 0.3]
    cam.distance, cam.azimuth, cam.elevation = 1.25, 150.0, -20.0
    names = list(tracks)
    n = len(times)
    with mujoco.Renderer(model, h, w) as renderer, av.open(str(path), mode="w") as container:
        stream = container.add_stream("libx264" if "libx264" in av.codecs_available else "mpeg4", rate=int(round(fps)))
        stream.width, stream.height, stream.pix_fmt = w * len(names), h, "yuv420p"
        for k in range(n):
            panels = []
            for name in names:
                data.qpos[qadr] = tracks[name][k]
                mujoco.mj_forward(model, data)
                renderer.update_scene(data, camera=cam)
                img = Image.fromarray(renderer.render())
                ImageDraw.Draw(img).text((8, 8), labels.get(name, name), fill=(255, 255, 255))
                panels.append(np.asarray(img))
            frame = av.VideoFrame.from_ndarray(np.hstack(panels), format="rgb24")
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return str(path)
