"""Generated operator arm motion: the demo stream of ``teleop run --robot sim``.

Nothing here comes from a dataset: a seeded planner writes a sequence of tabletop tasks
and the arm keypoints follow from a kinematic model.

World frame: metres, z up; the operator stands at the origin facing +x, shoulders 0.36 m
apart at 1.40 m. A table top lies in front (wrist at :data:`TABLE_WRIST_Z` when touching it).

Model, per arm:

* Wrist path: a chain of movements, each a quadratic Bezier curve through a via-point (so
  paths curve) traversed with the minimum-jerk profile s = 10t^3 - 15t^4 + 6t^5; velocity and
  acceleration are zero at both ends. Durations 0.6-1.5 s, set from a drawn peak speed;
  dwells of 0.2-0.8 s between movements. Exception: wave strokes last 0.25-0.4 s and chain
  without dwell (people wave at 1.5-2 Hz).
* Right-arm tasks: ``reach`` (reach above a table point, put the hand down, return),
  ``pick_place`` (reach, grasp, lifted transport to a second point, release, return),
  ``wave`` (raise, 4-7 lateral strokes, lower) and ``idle`` (small drifts around rest).
  The left arm mostly rests (with drifts) and sometimes assists by holding a point on the
  table while the right hand works. Wrist paths are fixed in the world (the table does not
  sway); the torso's sway changes the arm's posture, not the hand's path.
* Physiological tremor added to the wrist: band-limited 8-12 Hz, ``tremor_mm`` per-axis
  amplitude (RMS * sqrt 2). Slow postural sway of the torso: the shoulder midpoint moves
  up to ~2 cm per axis at 0.03-0.35 Hz, the torso yaws up to ~3.5 degrees and rolls ~1 degree.
* Elbow: closed-form two-link IK (upper arm 0.29 m, forearm 0.26 m, the ARM skeleton's rest
  lengths) with a swivel angle that drifts smoothly by up to ~10 degrees around a natural
  elbow-down-and-back posture. Shoulder-wrist distance is clamped so elbow flexion stays in
  [0, 145] degrees; the planner keeps targets within 0.50 m so the clamp does not engage.

File format (``save_npz`` / ``load_npz``, also accepted by ``--source``): an ``.npz`` with
``times`` (N,) seconds, increasing; ``keypoints`` (N, 6, 3) in ``stlie.skeleton.ARM_KEYPOINTS``
order, or (N, 8, 3) with ``left_hand, right_hand`` appended, metres, z up; ``rate_hz``
(scalar, nominal rate); ``skeleton`` ("arm" or "arm_hands"). Only ``times`` and
``keypoints`` are required. Optional ``movement_*`` arrays keep the task annotations.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stlie import lie
from stlie.errors import ConfigError, DataError, PoseError
from stlie.skeleton import ARM, ARM_HAND_KEYPOINTS, ARM_HANDS, ARM_KEYPOINTS

STYLES = ("mixed", "reach", "wave", "pick_place")
UPPER_ARM = float(ARM.bone_lengths[ARM.index("right_elbow")])  # 0.29 m
FOREARM = float(ARM.bone_lengths[ARM.index("right_wrist")])  # 0.26 m
HAND = float(ARM_HANDS.bone_lengths[ARM_HANDS.index("right_hand")])  # 0.08 m
HALF_SHOULDER = float(ARM.bone_lengths[ARM.index("right_shoulder")])  # 0.18 m
SHOULDER_HEIGHT = 1.40
TABLE_WRIST_Z = 1.05  #: wrist height when the hand touches the table top (~1.0 m)
MAX_FLEXION = np.radians(145.0)  #: IK limit; anatomical range is 0-150 degrees
_PLAN_REACH = (0.24, 0.50)  #: planned shoulder-wrist distances, margin for sway and tremor

_SHOULDER0 = {"left": np.array([0.0, HALF_SHOULDER, SHOULDER_HEIGHT]), "right": np.array([0.0, -HALF_SHOULDER, SHOULDER_HEIGHT])}
REST = {"left": np.array([0.08, 0.22, 0.93]), "right": np.array([0.10, -0.24, 0.98])}  #: wrist at rest
_WAVE_CENTRE = np.array([0.20, -0.30, 1.62])  #: hand beside the head
_WAVE_VIA = np.array([0.32, -0.28, 1.32])  #: raising and lowering pass in front of the chest
# Elbow direction at swivel 0, torso frame: down, back and a little out (never reached by the
# wrist, so the swivel reference is never singular).
_ELBOW_REF = {"left": np.array([-0.6, 0.25, -0.75]), "right": np.array([-0.6, -0.25, -0.75])}


@dataclass(frozen=True)
class Movement:
    """One wrist movement: ``start`` -> (through ``via`` at half-way) -> ``end`` over [t0, t1]."""

    arm: str  #: "left" or "right"
    kind: str  #: reach, place, descend, transport, return, raise, stroke, lower, drift, assist
    task: str  #: reach, pick_place, wave, idle, assist
    t0: float
    t1: float
    start: np.ndarray
    via: np.ndarray
    end: np.ndarray


@dataclass(frozen=True)
class OperatorMotion:
    """Arm keypoints over time, world frame (z up, metres)."""

    times: np.ndarray  #: (N,) seconds
    keypoints: np.ndarray  #: (N, 6, 3) ARM_KEYPOINTS order, or (N, 8, 3) with hands
    rate_hz: float
    skeleton: str = "arm"  #: "arm" or "arm_hands"
    movements: tuple[Movement, ...] = field(default=(), repr=False)
    seed: int | None = None
    style: str | None = None

    @property
    def keypoint_names(self) -> tuple[str, ...]:
        return ARM_HAND_KEYPOINTS if self.skeleton == "arm_hands" else ARM_KEYPOINTS

    @property
    def duration_s(self) -> float:
        return float(self.times[-1] - self.times[0]) if len(self.times) else 0.0


# --- small maths -------------------------------------------------------------------------


def min_jerk(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimum-jerk profile s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 and its first two derivatives."""
    t = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    return t**3 * (10 - 15 * t + 6 * t**2), 30 * t**2 * (1 - t) ** 2, 60 * t * (1 - t) * (1 - 2 * t)


def _bezier(a: np.ndarray, via: np.ndarray, b: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Quadratic Bezier from a to b passing through ``via`` at s = 0.5 (s broadcast over the last axis)."""
    c = 2.0 * via - 0.5 * (a + b)
    s = np.asarray(s)[..., None]
    return (1 - s) ** 2 * a + 2 * s * (1 - s) * c + s**2 * b


def _unit_peak_speed(a: np.ndarray, via: np.ndarray, b: np.ndarray) -> float:
    """Peak speed (m/s) of the movement if it took 1 s; divide by the duration for others."""
    tau = np.linspace(0.0, 1.0, 201)
    s, ds, _ = min_jerk(tau)
    c = 2.0 * via - 0.5 * (a + b)
    deriv = 2 * (1 - s)[:, None] * (c - a) + 2 * s[:, None] * (b - c)
    return float(np.max(np.linalg.norm(deriv, axis=1) * ds))


def two_link_ik(shoulder: np.ndarray, wrist: np.ndarray, swivel: np.ndarray, reference: np.ndarray,
                side: str, upper: float = UPPER_ARM, fore: float = FOREARM) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form elbow of a two-link arm: (..., 3) shoulder, wrist, reference; (...,) swivel (rad).

    The elbow lies on the circle of points ``upper`` from the shoulder and ``fore`` from the
    wrist; swivel 0 is the point nearest the ``reference`` direction, positive swivel turns it
    outward (away from the body) about the shoulder-wrist axis. The shoulder-wrist distance is
    clamped to the reachable range with flexion <= MAX_FLEXION. Returns (elbow, wrist used).
    """
    if side not in ("left", "right"):
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    v = np.asarray(wrist, float) - shoulder
    d = np.linalg.norm(v, axis=-1, keepdims=True)
    if np.any(d < 1e-9):
        raise PoseError("wrist coincides with shoulder; the arm direction is undefined")
    u = v / d
    d_min = np.sqrt(upper**2 + fore**2 + 2 * upper * fore * np.cos(MAX_FLEXION))
    d = np.clip(d, d_min, (upper + fore) * (1 - 1e-4))
    cos_a = (upper**2 + d**2 - fore**2) / (2 * upper * d)
    e1 = reference - np.sum(reference * u, axis=-1, keepdims=True) * u
    n = np.linalg.norm(e1, axis=-1, keepdims=True)
    if np.any(n < 1e-6):
        raise PoseError("shoulder-wrist axis is parallel to the swivel reference; choose another reference")
    e1 = e1 / n
    e2 = np.cross(u, e1) * (1.0 if side == "left" else -1.0)  # outward for each side
    sw = np.asarray(swivel, float)[..., None]
    elbow = shoulder + upper * (cos_a * u + np.sqrt(1 - cos_a**2) * (np.cos(sw) * e1 + np.sin(sw) * e2))
    return elbow, shoulder + d * u


def elbow_flexion(shoulder: np.ndarray, elbow: np.ndarray, wrist: np.ndarray) -> np.ndarray:
    """Elbow flexion (rad): 0 for a straight arm, the angle between upper-arm and forearm directions."""
    a, b = elbow - shoulder, wrist - elbow
    c = np.sum(a * b, -1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.arccos(np.clip(c, -1.0, 1.0))


def _smooth_noise(times: np.ndarray, rng: np.random.Generator, amps: tuple[float, ...], band: tuple[float, float]) -> np.ndarray:
    """Sum of sinusoids with the given amplitudes, random frequencies in ``band`` Hz and phases."""
    out = np.zeros_like(times)
    for a in amps:
        f, ph = rng.uniform(*band), rng.uniform(0, 2 * np.pi)
        out += a * np.sin(2 * np.pi * f * times + ph)
    return out


def _tremor(times: np.ndarray, rng: np.random.Generator, amplitude_m: float) -> np.ndarray:
    """(N, 3) band-limited 8-12 Hz tremor; per axis RMS = amplitude / sqrt 2, slowly modulated."""
    k = 5
    out = np.empty((len(times), 3))
    for axis in range(3):
        envelope = 1.0 + 0.25 * np.sin(2 * np.pi * rng.uniform(0.1, 0.3) * times + rng.uniform(0, 2 * np.pi))
        out[:, axis] = envelope * _smooth_noise(times, rng, (amplitude_m / np.sqrt(k),) * k, (8.0, 12.0))
    return out / np.sqrt(1 + 0.25**2 / 2)  # the envelope's RMS


# --- task planner ------------------------------------------------------------------------


class _Planner:
    """Writes the movement lists of both arms from a seeded generator."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.moves: list[Movement] = []

    def _in_reach(self, arm: str, a: np.ndarray, via: np.ndarray, b: np.ndarray) -> bool:
        d = np.linalg.norm(_bezier(a, via, b, np.linspace(0, 1, 21)) - _SHOULDER0[arm], axis=-1)
        return bool(np.all((d >= _PLAN_REACH[0]) & (d <= _PLAN_REACH[1])))

    def move(self, arm: str, kind: str, task: str, t: float, a: np.ndarray, b: np.ndarray, *, lift: float = 0.0,
             bulge: float = 0.0, speed: tuple[float, float] = (0.5, 0.9), dur: tuple[float, float] = (0.6, 1.5),
             through: np.ndarray | None = None) -> float:
        """Append a movement starting at t; returns its end time.

        The via-point is ``through`` if given, else the chord midpoint raised by ``lift`` and
        pushed sideways by up to ``bulge`` (m), halved until the path stays within reach.
        """
        if through is not None:
            lift, bulge, a_b_mid = 0.0, 0.0, through
        else:
            a_b_mid = 0.5 * (a + b)
        chord = b - a
        side = np.cross(chord, [0.0, 0.0, 1.0])
        side = side / n if (n := np.linalg.norm(side)) > 1e-9 else np.zeros(3)
        offset = np.array([0.0, 0.0, lift]) + self.rng.uniform(-1, 1) * bulge * side
        for _ in range(6):  # shrink the curvature until the whole path is comfortably reachable
            via = a_b_mid + offset
            if self._in_reach(arm, a, via, b):
                break
            offset = 0.5 * offset
        unit = _unit_peak_speed(a, via, b)
        duration = float(np.clip(unit / self.rng.uniform(*speed), *dur))
        self.moves.append(Movement(arm, kind, task, t, t + duration, a.copy(), via, b.copy()))
        return t + duration

    def dwell(self) -> float:
        return float(self.rng.uniform(0.2, 0.8))

    def table_point(self, arm: str, y_range: tuple[float, float], away_from: np.ndarray | None = None, min_dist: float = 0.0) -> np.ndarray:
        for _ in range(1000):
            p = np.array([self.rng.uniform(0.22, 0.40), self.rng.uniform(*y_range), TABLE_WRIST_Z])
            d = np.linalg.norm(p - _SHOULDER0[arm])
            far = away_from is None or np.linalg.norm(p - away_from) >= min_dist
            if _PLAN_REACH[0] + 0.05 <= d <= _PLAN_REACH[1] - 0.04 and far:
                return p
        raise RuntimeError("no reachable table point found; the workspace constants are inconsistent")

    def rest_point(self, arm: str) -> np.ndarray:
        return REST[arm] + self.rng.uniform(-0.02, 0.02, 3)

    def right_task(self, task: str, t: float, p: np.ndarray) -> tuple[float, np.ndarray]:
        """Plan one right-arm task from time t and wrist position p; returns (end time, position)."""
        r, up = "right", np.array([0.0, 0.0, 1.0])
        if task == "idle":
            for _ in range(self.rng.integers(1, 3)):
                q = self.rest_point(r)
                t = self.move(r, "drift", task, t, p, q, speed=(0.02, 0.05), dur=(1.0, 1.5)) + self.dwell()
                p = q
        elif task == "wave":
            centre = _WAVE_CENTRE + self.rng.uniform(-0.03, 0.03, 3)
            via = _WAVE_VIA + self.rng.uniform(-0.02, 0.02, 3)
            t = self.move(r, "raise", task, t, p, centre, through=via, speed=(0.6, 1.0)) + self.dwell()
            half = self.rng.uniform(0.06, 0.08)
            ends = [centre + [0, half, 0], centre - [0, half, 0]]
            p = centre
            for k in range(int(self.rng.integers(4, 8))):
                q = ends[k % 2] + self.rng.uniform(-0.005, 0.005, 3)
                t = self.move(r, "stroke", task, t, p, q, lift=-0.015, speed=(0.6, 0.9), dur=(0.25, 0.4))
                p = q
            q = self.rest_point(r)
            via = _WAVE_VIA + self.rng.uniform(-0.02, 0.02, 3)
            t = self.move(r, "lower", task, t + self.dwell(), p, q, through=via, speed=(0.5, 0.9)) + self.dwell()
            p = q
        elif task in ("reach", "pick_place"):
            target = self.table_point(r, (-0.42, 0.06), away_from=p, min_dist=0.20)
            above = target + up * self.rng.uniform(0.04, 0.07)
            t = self.move(r, "reach", task, t, p, above, lift=self.rng.uniform(0.02, 0.06), bulge=0.04, speed=(0.6, 1.05))
            lower = "place" if task == "reach" else "descend"  # put something down / go down to grasp
            t = self.move(r, lower, task, t + self.dwell(), above, target, speed=(0.1, 0.2), dur=(0.6, 0.9))
            t += self.dwell()
            p = target
            if task == "pick_place":
                goal = self.table_point(r, (-0.42, 0.06), away_from=target, min_dist=0.15)
                t = self.move(r, "transport", task, t, p, goal, lift=self.rng.uniform(0.08, 0.14), bulge=0.03, speed=(0.5, 0.9))
                t += self.dwell()
                p = goal
            q = self.rest_point(r)
            t = self.move(r, "return", task, t, p, q, lift=self.rng.uniform(0.02, 0.05), bulge=0.04, speed=(0.5, 0.9))
            t += self.dwell()
            p = q
        else:
            raise ConfigError(f"unknown task {task!r}")
        return t, p

    def left_arm(self, windows: list[tuple[float, float]], duration: float) -> None:
        """Rest with occasional drifts; during ``windows`` (right-arm work) hold a table point."""
        lf, t, p = "left", 0.0, REST["left"].copy()
        for w0, w1 in windows + [(duration + 10.0, duration + 10.0)]:
            while t + 2.0 < w0:  # rest: wait, maybe drift, until the next assist
                t += self.rng.uniform(1.0, 4.0)
                if t + 1.5 < w0 and self.rng.random() < 0.6:
                    q = self.rest_point(lf)
                    t = self.move(lf, "drift", "idle", t, p, q, speed=(0.02, 0.05), dur=(1.0, 1.5)) + self.dwell()
                    p = q
            if w0 > duration:
                break
            if t > w1 - 1.5:  # still busy when this window is nearly over: skip the assist
                continue
            t = max(t, w0)
            hold = self.table_point(lf, (0.10, 0.26))
            t = self.move(lf, "assist", "assist", t, p, hold, lift=0.04, bulge=0.03, speed=(0.4, 0.7))
            q = self.rest_point(lf)
            t = self.move(lf, "return", "assist", max(t + self.dwell(), w1), hold, q, lift=0.03, speed=(0.4, 0.7))
            t += self.dwell()
            p = q


def _task_sequence(style: str, rng: np.random.Generator):
    """Endless task names: shuffled blocks for "mixed" (every task in every block), else the style."""
    block = ("reach", "reach", "pick_place", "pick_place", "wave", "idle")
    while True:
        if style == "mixed":
            yield from (block[i] for i in rng.permutation(len(block)))
        else:
            yield style
            if rng.random() < 0.3:
                yield "idle"


def _plan(duration: float, rng: np.random.Generator, style: str) -> list[Movement]:
    planner = _Planner(rng)
    t, p, windows = 0.2 + planner.dwell(), REST["right"].copy(), []
    for task in _task_sequence(style, rng):
        if t >= duration:
            break
        t_start = t
        t, p = planner.right_task(task, t, p)
        if task in ("reach", "pick_place") and rng.random() < 0.5:
            windows.append((t_start + rng.uniform(0.1, 0.5), t - 1.0))
    planner.left_arm(windows, duration)
    return planner.moves


def _wrist_path(moves: list[Movement], rest: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Evaluate a movement list (sorted, non-overlapping) at ``times``; dwell holds the last end."""
    out = np.repeat(rest[None], len(times), axis=0)
    if not moves:
        return out
    t0, t1 = np.array([m.t0 for m in moves]), np.array([m.t1 for m in moves])
    a, v, b = (np.stack([getattr(m, k) for m in moves]) for k in ("start", "via", "end"))
    i = np.searchsorted(t0, times, side="right") - 1
    ok = i >= 0
    i = i[ok]
    out[ok] = _bezier(a[i], v[i], b[i], min_jerk((times[ok] - t0[i]) / (t1[i] - t0[i]))[0])
    return out


# --- public API --------------------------------------------------------------------------


def generate(duration_s: float, rate_hz: float = 50.0, seed: int = 0, style: str = "mixed", *,
             tremor_mm: float = 0.5, sway: float = 1.0, with_hands: bool = False) -> OperatorMotion:
    """Generate operator arm motion (see the module docstring for the model).

    ``tremor_mm``: per-axis tremor amplitude in mm (0 turns it off); ``sway``: scale of the
    torso's postural sway (0 holds the shoulders still); ``with_hands``: (N, 8, 3) keypoints
    with a hand point 8 cm beyond each wrist. Deterministic for a given seed; the random
    streams of plan, sway, tremor and swivel are independent, so changing ``tremor_mm`` or
    ``sway`` changes only that component.
    """
    if style not in STYLES:
        raise ConfigError(f"unknown operator motion style {style!r}; choose one of {', '.join(STYLES)}")
    for name, value, low in (("duration_s", duration_s, 0.0), ("rate_hz", rate_hz, 0.0)):
        if not np.isfinite(value) or value <= low:
            raise ConfigError(f"{name} must be a positive number, got {value}")
    if not (np.isfinite(tremor_mm) and tremor_mm >= 0 and np.isfinite(sway) and sway >= 0):
        raise ConfigError(f"tremor_mm and sway must be >= 0, got {tremor_mm} and {sway}")
    plan_ss, sway_ss, tremor_ss, swivel_ss = np.random.SeedSequence(seed).spawn(4)
    moves = _plan(float(duration_s), np.random.default_rng(plan_ss), style)
    times = np.arange(max(1, int(round(duration_s * rate_hz)))) / float(rate_hz)

    sr = np.random.default_rng(sway_ss)
    # Several incommensurate components per axis so the sway does not look periodic.
    mid = np.stack([_smooth_noise(times, sr, (0.008, 0.006, 0.004, 0.003), (0.03, 0.35)),
                    _smooth_noise(times, sr, (0.007, 0.005, 0.004, 0.002), (0.03, 0.35)),
                    _smooth_noise(times, sr, (0.002, 0.0015, 0.001), (0.05, 0.35))], axis=-1) * sway
    mid += [0.0, 0.0, SHOULDER_HEIGHT]
    yaw = _smooth_noise(times, sr, np.radians((1.5, 1.2, 0.8)), (0.02, 0.12)) * sway
    roll = _smooth_noise(times, sr, np.radians((0.6, 0.4)), (0.05, 0.2)) * sway
    rot = lie.exp(yaw[:, None] * [0.0, 0.0, 1.0]) @ lie.exp(roll[:, None] * [1.0, 0.0, 0.0])  # Rz(yaw) Rx(roll)

    tremor_rngs = [np.random.default_rng(s) for s in tremor_ss.spawn(2)]
    swivel_rng = np.random.default_rng(swivel_ss)
    points = {}
    for k, arm in enumerate(("left", "right")):
        sign = 1.0 if arm == "left" else -1.0
        shoulder = mid + rot @ np.array([0.0, sign * HALF_SHOULDER, 0.0])
        target = _wrist_path([m for m in moves if m.arm == arm], REST[arm], times)
        target = target + _tremor(times, tremor_rngs[k], tremor_mm * 1e-3)
        swivel = _smooth_noise(times, swivel_rng, np.radians((6.0, 4.0)), (0.05, 0.25))
        elbow, wrist = two_link_ik(shoulder, target, swivel, rot @ _ELBOW_REF[arm], arm)
        forearm = (wrist - elbow) / FOREARM
        # The hand continues the forearm, bent down toward the table when the hand is out in front.
        bend = 0.5 * min_jerk((wrist[:, 0] - 0.12) / 0.15)[0] * (1 - min_jerk((wrist[:, 2] - 1.25) / 0.2)[0])
        hand_dir = forearm + bend[:, None] * [0.0, 0.0, -1.0]
        hand = wrist + HAND * hand_dir / np.linalg.norm(hand_dir, axis=-1, keepdims=True)
        points[arm] = (shoulder, elbow, wrist, hand)
    kp = [points["left"][i] for i in range(3)] + [points["right"][i] for i in range(3)]
    if with_hands:
        kp += [points["left"][3], points["right"][3]]
    shown = tuple(m for m in moves if m.t0 <= times[-1])  # the plan runs past the end; keep what is seen
    return OperatorMotion(times=times, keypoints=np.stack(kp, axis=1), rate_hz=float(rate_hz),
                          skeleton="arm_hands" if with_hands else "arm", movements=shown, seed=seed, style=style)


def bundled_motion() -> OperatorMotion:
    """The fixed 60 s demo motion (seed 0, mixed tasks, 50 Hz) that ``teleop run --robot sim`` streams."""
    return generate(60.0, 50.0, seed=0, style="mixed")


_MOVE_FIELDS = ("arm", "kind", "task")


def save_npz(motion: OperatorMotion, path: str | os.PathLike) -> Path:
    """Write ``motion`` in the documented .npz format; returns the path written (".npz" appended if missing)."""
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    mv = motion.movements
    extra = {f"movement_{k}": np.array([getattr(m, k) for m in mv], dtype=str) for k in _MOVE_FIELDS}
    extra["movement_t"] = np.array([[m.t0, m.t1] for m in mv], dtype=float).reshape(-1, 2)
    extra["movement_points"] = np.array([[m.start, m.via, m.end] for m in mv], dtype=float).reshape(-1, 3, 3)
    try:
        np.savez_compressed(path, times=motion.times, keypoints=motion.keypoints, rate_hz=np.float64(motion.rate_hz),
                            skeleton=np.array(motion.skeleton), **extra)
    except OSError as exc:
        raise DataError(f"cannot write operator motion to {path}: {exc}; check that the folder exists and is writable") from exc
    return path


def load_npz(path: str | os.PathLike) -> OperatorMotion:
    """Read an operator motion .npz (see the module docstring), validating shapes and values."""
    path = Path(path)
    fmt = "an operator motion .npz needs times (N,) and keypoints (N, 6 or 8, 3) in metres; see stlie/data/generated_motion.py"
    if not path.is_file():
        raise DataError(f"operator motion file {path} does not exist; check the path ({fmt})")
    try:
        z = np.load(path, allow_pickle=False)
        if not isinstance(z, np.lib.npyio.NpzFile):  # a plain .npy renamed .npz loads as one array
            raise DataError(f"{path} holds a single array, not an .npz archive of named arrays; {fmt}")
        with z:
            data = {k: z[k] for k in z.files}
    except DataError:
        raise
    except MemoryError:
        raise DataError(f"{path}: an array header claims more memory than this machine has; the file is damaged ({fmt})") from None
    except Exception as exc:  # noqa: BLE001 -- numpy and zipfile raise a dozen types on a damaged file (BadZipFile,
        # zlib.error, EOFError, tokenize.TokenError from a broken array header, NotImplementedError...)
        raise DataError(f"{path} is not a readable .npz file ({type(exc).__name__}: {exc}); it may be truncated or "
                        f"damaged: write it again with stlie.data.generated_motion.save_npz ({fmt})") from None
    for key in ("times", "keypoints"):
        if key not in data:
            raise DataError(f"{path} has no '{key}' array (found: {', '.join(data) or 'nothing'}); {fmt}")
    for key in ("times", "keypoints", "rate_hz"):
        if key in data and data[key].dtype.kind not in "biuf":  # text, complex, structured: not a number
            raise DataError(f"{path}: '{key}' holds {data[key].dtype} values, not real numbers; {fmt}")
    times, kp = data["times"].astype(float), data["keypoints"].astype(float)
    if times.ndim != 1 or kp.ndim != 3 or kp.shape[1:] not in ((6, 3), (8, 3)) or len(kp) != len(times) or len(times) < 2:
        raise DataError(f"{path}: times {times.shape} and keypoints {kp.shape} do not match; {fmt}")
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(kp))):
        raise PoseError(f"{path} contains NaN or infinite values; fill or drop those frames before streaming it")
    if np.any(np.diff(times) <= 0):
        raise DataError(f"{path}: times must be strictly increasing (seconds); sort the frames or fix the clock")
    skeleton = str(data["skeleton"]) if "skeleton" in data else ("arm" if kp.shape[1] == 6 else "arm_hands")
    if skeleton != ("arm" if kp.shape[1] == 6 else "arm_hands"):
        raise DataError(f"{path}: skeleton '{skeleton}' does not match {kp.shape[1]} keypoints (6: 'arm', 8: 'arm_hands')")
    nominal = 1.0 / float(np.median(np.diff(times)))
    if "rate_hz" in data and data["rate_hz"].size != 1:
        raise DataError(f"{path}: rate_hz must be one number (Hz), not an array of shape {data['rate_hz'].shape}; fix or drop it")
    rate = float(data["rate_hz"].reshape(())) if "rate_hz" in data else nominal
    if not (np.isfinite(rate) and rate > 0 and abs(rate - nominal) <= 0.05 * nominal):
        raise DataError(f"{path}: rate_hz {rate} disagrees with the frame times ({nominal:.3g} Hz); fix or drop rate_hz")
    moves: tuple[Movement, ...] = ()
    if all(f"movement_{k}" in data for k in _MOVE_FIELDS + ("t", "points")):
        cols = [data[f"movement_{k}"] for k in _MOVE_FIELDS]
        t, pts = data["movement_t"], data["movement_points"]
        m = len(t) if t.ndim else -1
        if (any(c.ndim != 1 or len(c) != m for c in cols) or t.shape != (m, 2) or pts.shape != (m, 3, 3)
                or t.dtype.kind not in "biuf" or pts.dtype.kind not in "biuf"):
            raise DataError(f"{path}: the movement_* arrays do not describe one list of movements (movement_t "
                            f"{t.shape}, movement_points {pts.shape}, names {[c.shape for c in cols]}; expected (M, 2), "
                            "(M, 3, 3) and (M,)); drop them or write the file again with save_npz")
        moves = tuple(Movement(str(a), str(k), str(tk), float(tt[0]), float(tt[1]), p[0], p[1], p[2])
                      for a, k, tk, tt, p in zip(*cols, t, pts))
    return OperatorMotion(times=times, keypoints=kp, rate_hz=rate, skeleton=skeleton, movements=moves)
