"""Human upper-limb keypoints in LEGO assembly (RealSense D415 + OpenPose), with cleaning.

Files hold 18 whitespace-separated columns per frame: left wrist, right wrist, left elbow,
right elbow, left shoulder, right shoulder (xyz each, metres, RealSense camera frame:
x right, y down, z forward). The loaders return them in the project's arm order
:data:`ARM_KEYPOINTS` as ``(N, 6, 3)``.

Frame rate: not stated upstream. The default :data:`DEFAULT_RATE_HZ` = 30 Hz is an
assumption: the D415 streams colour and depth at 30 fps, and the median wrist step of
4-5 mm per frame then means 0.12-0.15 m/s, a plausible hand speed for tabletop assembly.
Every rate-dependent setting is in seconds, so another rate is one option away.

What the data looks like (all 16 files): both shoulders are held at one position for the
whole recording and bone lengths are exactly constant (upstream appears to fit a rigid arm
to a fixed torso). Defects: NaNs, tracking jumps of 0.1-0.5 m lasting 1-3 frames, and in
Task3/Human2/trial2 a right shoulder at the camera origin (0, 0, 0) throughout.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stlie.data.paths import dataset_dir
from stlie.data.textfile import read_table
from stlie.errors import ConfigError, DataError, PoseError

FOLDER = "human_assembly_arm"
COLUMNS = 18
DEFAULT_RATE_HZ = 30.0
TASKS, HUMANS, TRIALS = (1, 2, 3, 4), (1, 2), (1, 2)
#: Keypoint order in the files.
FILE_KEYPOINTS = ("left_wrist", "right_wrist", "left_elbow", "right_elbow", "left_shoulder", "right_shoulder")
#: The project's arm order, used by everything this module returns.
ARM_KEYPOINTS = ("left_shoulder", "left_elbow", "left_wrist", "right_shoulder", "right_elbow", "right_wrist")
_FILE_TO_ARM = [FILE_KEYPOINTS.index(k) for k in ARM_KEYPOINTS]
#: Bones as (proximal, distal) indices into :data:`ARM_KEYPOINTS`.
BONES = ((0, 1), (1, 2), (3, 4), (4, 5))
#: World "up" in the RealSense camera frame (y points down), for building a torso frame.
#: Approximate: it assumes a level camera; tests check shoulders sit above elbows along it.
UP_AXIS_CAMERA = (0.0, -1.0, 0.0)

Recording = tuple[int, int, int]


def recording_path(root: str | os.PathLike, task: int, human: int, trial: int) -> Path:
    """``Task{task}/Human{human}/trial{trial}.txt.gz`` (or ``.txt``) under the dataset folder."""
    folder = dataset_dir(root, FOLDER) / f"Task{task}" / f"Human{human}"
    gz, plain = folder / f"trial{trial}.txt.gz", folder / f"trial{trial}.txt"
    return plain if not gz.exists() and plain.exists() else gz


def list_recordings(root: str | os.PathLike) -> list[Recording]:
    """All (task, human, trial) present."""
    found = [(t, h, r) for t in TASKS for h in HUMANS for r in TRIALS if recording_path(root, t, h, r).exists()]
    if not found:
        raise DataError(f"no assembly recordings under {dataset_dir(root, FOLDER)}; check the data folder")
    return found


def to_arm_order(table: np.ndarray) -> np.ndarray:
    """``(N, 18)`` in file order -> ``(N, 6, 3)`` in :data:`ARM_KEYPOINTS` order."""
    table = np.asarray(table, dtype=np.float64)
    if table.ndim != 2 or table.shape[1] != COLUMNS:
        raise PoseError(f"assembly keypoints must be (frames, {COLUMNS}), got {table.shape}")
    return table.reshape(len(table), 6, 3)[:, _FILE_TO_ARM]


def load_keypoints(root: str | os.PathLike, task: int, human: int, trial: int) -> np.ndarray:
    """Raw keypoints ``(N, 6, 3)`` in arm order, metres, camera frame; NaNs are kept."""
    path = recording_path(root, task, human, trial)
    if not path.exists():
        raise DataError(f"assembly recording {path} is missing; tasks {TASKS}, humans {HUMANS}, trials {TRIALS} "
                        "are expected (task 5 is not in the shared copy)")
    return to_arm_order(read_table(path, COLUMNS, None, allow_nan=True))


def rotation_to_z_up(up: tuple[float, float, float] = UP_AXIS_CAMERA) -> np.ndarray:
    """The smallest rotation matrix taking direction ``up`` to +z (apply as ``points @ R.T``)."""
    u = np.asarray(up, dtype=np.float64)
    u = u / np.linalg.norm(u)
    z = np.array([0.0, 0.0, 1.0])
    v, c = np.cross(u, z), float(u @ z)
    if c < -1 + 1e-12:  # up is -z: any half turn about a horizontal axis
        return np.diag([1.0, -1.0, -1.0])
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1 + c)


def fraction_shoulders_above_elbows(keypoints: np.ndarray, up: tuple[float, float, float] = UP_AXIS_CAMERA) -> float:
    """Share of valid (frame, side) pairs whose shoulder is higher than its elbow along ``up``."""
    up_v = np.asarray(up, dtype=np.float64)
    h = np.asarray(keypoints, dtype=np.float64) @ (up_v / np.linalg.norm(up_v))
    diffs = np.concatenate([h[:, 0] - h[:, 1], h[:, 3] - h[:, 4]])
    diffs = diffs[np.isfinite(diffs)]
    return float(np.mean(diffs > 0)) if diffs.size else float("nan")


@dataclass(frozen=True)
class CleaningConfig:
    """Thresholds for :func:`clean_keypoints`; durations in seconds, speeds in m/s."""

    rate_hz: float = DEFAULT_RATE_HZ
    max_speed_m_s: float = 3.0  # faster than a hand moves in assembly: a tracking jump
    max_island_s: float = 0.4  # a stretch bounded by jumps this short is a spike (or a frozen mis-track)
    max_gap_s: float = 0.2  # gaps up to this long are interpolated linearly, longer ones split
    min_segment_s: float = 0.5  # shorter clean stretches are dropped
    bone_tolerance: float = 0.25  # relative change of a bone length vs its median that marks a sample bad
    min_depth_m: float = 0.1  # RealSense depth cannot be this small: (0, 0, 0) means "not tracked"
    freeze_max_s: float = 0.3  # a wrist/elbow identical for longer is a frozen track (real runs: 1-4 frames)
    freeze_keypoints: tuple[str, ...] = ("left_elbow", "left_wrist", "right_elbow", "right_wrist")
    required: tuple[str, ...] = ARM_KEYPOINTS  # keypoints a frame must have to be kept

    def __post_init__(self) -> None:
        for name in ("rate_hz", "max_speed_m_s", "max_island_s", "max_gap_s", "min_segment_s", "bone_tolerance",
                     "freeze_max_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"CleaningConfig.{name} must be positive, got {getattr(self, name)!r}")
        for name in ("freeze_keypoints", "required"):
            bad = [k for k in getattr(self, name) if k not in ARM_KEYPOINTS]
            if bad:
                raise ConfigError(f"CleaningConfig.{name}: unknown keypoint(s) {bad}; valid: {list(ARM_KEYPOINTS)}")
        if not self.required:
            raise ConfigError("CleaningConfig.required must name at least one keypoint")

    def frames(self, seconds: float) -> int:
        """A duration in whole frames at :attr:`rate_hz` (at least 1)."""
        return max(1, int(round(seconds * self.rate_hz)))


@dataclass(frozen=True)
class Segment:
    """A clean stretch: ``keypoints[i]`` is frame ``start + i`` of the recording."""

    start: int
    keypoints: np.ndarray  # (n, 6, 3), arm order; keypoints not required may hold NaN
    valid: np.ndarray  # (n, 6) bool
    interpolated: np.ndarray  # (n, 6) bool, samples filled by linear interpolation
    rate_hz: float

    def __len__(self) -> int:
        return len(self.keypoints)

    @property
    def times(self) -> np.ndarray:
        """Seconds since the start of the recording."""
        return (self.start + np.arange(len(self))) / self.rate_hz

    @property
    def keypoints_z_up(self) -> np.ndarray:
        """The keypoints rotated so that :data:`UP_AXIS_CAMERA` is +z (minimal rotation; metres)."""
        return self.keypoints @ rotation_to_z_up(UP_AXIS_CAMERA).T


@dataclass(frozen=True)
class CleaningReport:
    """What :func:`clean_keypoints` found and did. Sample counts are (frame, keypoint) pairs."""

    source: str
    rate_hz: float
    frames_total: int
    nan_samples: int  # NaN/inf coordinates
    origin_samples: int  # at the camera origin or closer than min_depth_m
    frozen_samples: int  # wrist/elbow held identical too long
    bone_samples: int  # bone length off its median
    jump_samples: int  # spikes between implausible jumps
    discontinuities: int  # jumps between two long stretches (split there)
    gaps_interpolated: int
    samples_interpolated: int
    missing_runs: int  # stretches of frames still missing a required keypoint
    segments: int
    frames_kept: int
    frames_dropped: int
    held_keypoints: tuple[str, ...] = field(default_factory=tuple)  # constant for long, kept as is
    dead_keypoints: tuple[str, ...] = field(default_factory=tuple)  # never validly tracked

    def __str__(self) -> str:
        lines = [
            f"{self.source or 'recording'}: {self.frames_total} frames at {self.rate_hz:g} Hz (assumed rate)",
            f"  invalid samples: {self.nan_samples} NaN, {self.origin_samples} at camera origin, "
            f"{self.frozen_samples} frozen, {self.bone_samples} bone-length, {self.jump_samples} jump spikes",
            f"  {self.discontinuities} discontinuities; {self.gaps_interpolated} short gaps interpolated "
            f"({self.samples_interpolated} samples); {self.missing_runs} missing stretches",
            f"  {self.segments} segments, {self.frames_kept} frames kept, {self.frames_dropped} dropped",
        ]
        if self.held_keypoints:
            lines.append(f"  held constant (kept): {', '.join(self.held_keypoints)}")
        if self.dead_keypoints:
            lines.append(f"  never tracked (no valid sample): {', '.join(self.dead_keypoints)}")
        return "\n".join(lines)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of each run of True."""
    padded = np.concatenate([[False], mask, [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return list(zip(edges[0::2].tolist(), edges[1::2].tolist()))


def _identical_runs(points: np.ndarray, valid: np.ndarray) -> list[tuple[int, int]]:
    """Runs of frames whose value equals the previous frame's, as [first, stop) including the first frame."""
    same = np.zeros(len(points), dtype=bool)
    same[1:] = valid[1:] & valid[:-1] & np.all(points[1:] == points[:-1], axis=-1)
    return [(a - 1, b) for a, b in _runs(same)]


def _pieces(points: np.ndarray, valid: np.ndarray, limit: float) -> list[np.ndarray]:
    """Valid frame indices split wherever the step to the next valid frame beats ``limit`` m/frame."""
    idx = np.flatnonzero(valid)
    if idx.size < 2:
        return [idx]
    step = np.linalg.norm(points[idx[1:]] - points[idx[:-1]], axis=-1)
    return np.split(idx, np.flatnonzero(step > limit * np.diff(idx)) + 1)


def _remove_spikes(points: np.ndarray, valid: np.ndarray, cfg: CleaningConfig) -> tuple[int, set[int]]:
    """Drop short stretches bounded by implausible jumps (in place on ``valid``).

    Returns the samples removed and the frames where a stretch starts after a jump that
    remains (a discontinuity between two long stretches).
    """
    removed, island = 0, cfg.frames(cfg.max_island_s)
    limit = cfg.max_speed_m_s / cfg.rate_hz  # metres per frame
    for _ in range(50):  # removing a spike can merge its neighbours; a few passes settle it
        pieces = _pieces(points, valid, limit)
        short = [p for p in pieces if p.size and p[-1] - p[0] + 1 <= island]
        if not short or len(short) == len(pieces):  # nothing to drop, or nothing long to trust
            break
        for p in short:
            valid[p] = False
            removed += p.size
    return removed, {int(p[0]) for p in _pieces(points, valid, limit)[1:]}


def clean_keypoints(keypoints: np.ndarray, config: CleaningConfig | None = None,
                    source: str = "") -> tuple[list[Segment], CleaningReport]:
    """Clean ``(N, 6, 3)`` arm-order keypoints and cut them into segments.

    Steps, per keypoint: NaN/inf and positions at the camera origin are missing; wrists and
    elbows held identical longer than ``freeze_max_s`` are frozen tracks (missing after
    the first sample); a bone whose length is off its median by more than
    ``bone_tolerance`` marks its distal keypoint missing (the proximal one, nearer the
    torso, is the steadier OpenPose estimate); stretches no longer than ``max_island_s``
    bounded by jumps faster than ``max_speed_m_s`` are spikes and go missing, while a jump
    between two long stretches is a discontinuity the segments split at. Gaps no longer
    than ``max_gap_s`` inside a continuous stretch are filled linearly. Held shoulders are
    kept (the data holds every shoulder fixed per recording) and listed in the report.
    A segment is a run of frames where every ``required`` keypoint is valid, at least
    ``min_segment_s`` long.
    """
    cfg = config or CleaningConfig()
    kp = np.array(keypoints, dtype=np.float64)
    if kp.ndim != 3 or kp.shape[1:] != (6, 3):
        raise PoseError(f"keypoints must be (frames, 6, 3) in arm order {ARM_KEYPOINTS}, got {kp.shape}")
    n = len(kp)
    finite = np.isfinite(kp).all(axis=-1)
    valid = finite.copy()
    origin = finite & ((np.linalg.norm(kp, axis=-1) < 1e-9) | (kp[..., 2] < cfg.min_depth_m))
    valid &= ~origin
    dead = tuple(k for j, k in enumerate(ARM_KEYPOINTS) if not valid[:, j].any())

    frozen, held, freeze_len = 0, [], cfg.frames(cfg.freeze_max_s)
    for j, name in enumerate(ARM_KEYPOINTS):
        long_runs = [(a, b) for a, b in _identical_runs(kp[:, j], valid[:, j]) if b - a > freeze_len]
        if name in cfg.freeze_keypoints:
            for a, b in long_runs:
                valid[a + 1:b, j] = False
                frozen += b - a - 1
        elif long_runs:
            held.append(name)

    bone_bad = 0
    for p, d in BONES:
        both = valid[:, p] & valid[:, d]
        if both.sum() < 2:
            continue
        length = np.linalg.norm(kp[:, d] - kp[:, p], axis=-1)
        med = np.median(length[both])
        bad = both & (np.abs(length - med) > cfg.bone_tolerance * med)
        bone_bad += int(bad.sum())
        valid[bad, d] = False

    jumps, cuts, breaks = 0, [], set()
    for j, name in enumerate(ARM_KEYPOINTS):
        removed, kp_cuts = _remove_spikes(kp[:, j], valid[:, j], cfg)
        jumps += removed
        cuts.append(kp_cuts)
        if name in cfg.required:
            breaks |= kp_cuts

    interpolated = np.zeros((n, 6), dtype=bool)
    gaps, max_gap = 0, cfg.frames(cfg.max_gap_s)
    for j in range(6):
        for a, b in _runs(~valid[:, j]):
            if a == 0 or b == n or b - a > max_gap or b in cuts[j]:
                continue
            w = (np.arange(a, b) - (a - 1))[:, None] / (b - (a - 1))
            kp[a:b, j] = (1 - w) * kp[a - 1, j] + w * kp[b, j]
            valid[a:b, j] = interpolated[a:b, j] = True
            gaps += 1
    kp[~valid] = np.nan

    req = [ARM_KEYPOINTS.index(k) for k in cfg.required]
    ok = valid[:, req].all(axis=1)
    segments = []
    for a, b in _runs(ok):
        bounds = [a] + sorted(c for c in breaks if a < c < b) + [b]
        for s, e in zip(bounds[:-1], bounds[1:]):
            if e - s >= cfg.frames(cfg.min_segment_s):
                segments.append(Segment(s, kp[s:e].copy(), valid[s:e].copy(), interpolated[s:e].copy(), cfg.rate_hz))
    kept = sum(len(s) for s in segments)
    report = CleaningReport(
        source=source, rate_hz=cfg.rate_hz, frames_total=n, nan_samples=int((~finite).sum()),
        origin_samples=int(origin.sum()), frozen_samples=frozen, bone_samples=bone_bad, jump_samples=jumps,
        discontinuities=len(breaks), gaps_interpolated=gaps, samples_interpolated=int(interpolated.sum()),
        missing_runs=len(_runs(~ok)), segments=len(segments), frames_kept=kept, frames_dropped=n - kept,
        held_keypoints=tuple(held), dead_keypoints=dead)
    return segments, report


def load_clean(root: str | os.PathLike, task: int, human: int, trial: int,
               config: CleaningConfig | None = None) -> tuple[list[Segment], CleaningReport]:
    """Load one recording and clean it (see :func:`clean_keypoints`)."""
    kp = load_keypoints(root, task, human, trial)
    return clean_keypoints(kp, config, source=f"Task{task}/Human{human}/trial{trial}")


#: The same as :func:`load_clean` (the name tests/test_representation.py uses).
load_recording = load_clean
