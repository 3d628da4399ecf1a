"""Operator sources: the bundled generated motion, or a recording from a file.

Every source becomes a ``Recording``: times (s) and arm keypoints (N, 6, 3) in
ARM_KEYPOINTS order, metres, in a world frame with z up. Supported files:

* ``.npz`` in the format of ``stlie.data.generated_motion.save_npz``;
* an assembly-data recording (18 whitespace-separated columns, camera frame, y down),
  cleaned as ``stlie.data.assembly`` does, longest clean segment, at ``--source-rate``
  (default 30 Hz, an assumption: the rate is not stated upstream);
* a CMU expmap file (117 comma-separated columns, 120 Hz): arm keypoints by forward kinematics.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stlie.errors import DataError


@dataclass(frozen=True)
class Recording:
    name: str
    times: np.ndarray  #: (N,) seconds from 0
    keypoints: np.ndarray  #: (N, 6, 3) z-up world, metres

    @property
    def duration_s(self) -> float:
        return float(self.times[-1] - self.times[0])

    def at(self, t: float) -> np.ndarray:
        """Keypoints at time t (s from the start), linearly interpolated, clamped at the ends."""
        return interp_row(self.times, self.keypoints, t)

    def at_many(self, t: np.ndarray) -> np.ndarray:
        """:meth:`at` for each of the times ``t`` at once: (len(t), 6, 3), the same arithmetic per time."""
        times = self.times
        t = np.asarray(t, dtype=float)
        k = np.clip(np.searchsorted(times, t) - 1, 0, len(times) - 2)
        t0, t1 = times[k], times[k + 1]
        a = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)[:, None, None]
        return (1 - a) * self.keypoints[k] + a * self.keypoints[k + 1]


def interp_row(times: np.ndarray, values: np.ndarray, t: float) -> np.ndarray:
    """values[k] (any shape per row) linearly interpolated at time t over increasing ``times``, clamped at the ends."""
    k = min(max(int(np.searchsorted(times, t)) - 1, 0), len(times) - 2)  # scalar clamps: np.clip costs ~3 us each
    t0, t1 = times[k], times[k + 1]
    a = min(max(float((t - t0) / (t1 - t0)), 0.0), 1.0)
    return (1 - a) * values[k] + a * values[k + 1]


def _assembly(path: Path, rate_hz: float) -> Recording:
    from stlie.data import assembly
    from stlie.data.textfile import read_table
    from stlie.skeleton import to_z_up

    table = read_table(path, 18, None, allow_nan=True)
    kp = assembly.to_arm_order(table)
    segments, report = assembly.clean_keypoints(kp, assembly.CleaningConfig(rate_hz=rate_hz), source=str(path))
    segments = [s for s in segments if np.all(np.isfinite(s.keypoints))]
    if not segments:
        raise DataError(f"{path}: no clean stretch with all six keypoints tracked ({report})")
    seg = max(segments, key=len)
    return Recording(f"{path.name} (assembly, {rate_hz:g} Hz assumed)", np.arange(len(seg)) / rate_hz, to_z_up(seg.keypoints, assembly.UP_AXIS_CAMERA))


def _cmu(path: Path) -> Recording:
    from stlie.data.textfile import read_table
    from stlie.skeleton import CMU, arm_keypoints_from_body, forward_kinematics

    frames = read_table(path, 117, ",")[::2]  # 120 Hz -> 60 Hz is plenty for the link
    with np.errstate(over="ignore", invalid="ignore"):  # overflow is caught below, with the row named
        pos, _ = forward_kinematics(CMU, frames)
        kp = arm_keypoints_from_body(CMU, pos)
    bad = np.flatnonzero(~np.isfinite(kp).all(axis=(1, 2)))
    if len(bad):  # rotations of ~1e155 rad and more overflow inside the exponential map
        row = 2 * int(bad[0]) + 1
        raise DataError(f"{path}: data row {row} holds joint rotations too large to be angles (up to {np.abs(frames[bad[0]]).max():.3g} rad) "
                        "and gives no finite pose; the file is corrupt: restore it from the original copy")
    return Recording(f"{path.name} (CMU mocap)", np.arange(len(kp)) / 60.0, kp)


def load_source(spec: str | None, source_rate_hz: float = 30.0) -> Recording:
    """``None``/"bundled" -> the generated demo motion; otherwise a file (see the module docstring)."""
    if spec in (None, "bundled"):
        from stlie.data.generated_motion import bundled_motion

        m = bundled_motion()
        return Recording("bundled generated motion (60 s)", m.times - m.times[0], m.keypoints[:, :6])
    path = Path(spec)
    if not path.is_file():
        raise DataError(f"operator source {path} does not exist; pass an .npz recording, an assembly or CMU text file, or omit --source for the bundled motion")
    if path.suffix == ".npz":
        from stlie.data.generated_motion import load_npz

        m = load_npz(path)
        return Recording(path.name, m.times - m.times[0], m.keypoints[:, :6])
    text = _first_line(path)
    cols = len(text.split(",")) if "," in text else len(text.split())
    if cols == 18:
        rec = _assembly(path, source_rate_hz)
    elif cols == 117:
        rec = _cmu(path)
    else:
        raise DataError(f"{path}: {cols} columns; supported recordings have 18 (assembly xyz) or 117 (CMU expmap) columns, or are .npz")
    if len(rec.times) < 2:  # Recording.at interpolates between two frames; one cannot be played
        raise DataError(f"{path}: only {len(rec.times)} usable frame(s); a recording to stream needs at least two")
    return rec


def _first_line(path: Path) -> str:
    """The file's first line (gzipped or not) to tell the formats apart; damage is a DataError naming the file."""
    import gzip
    import zlib

    try:
        with path.open("rb") as fh:
            gz = fh.read(2) == b"\x1f\x8b"
        with (gzip.open(path, "rb") if gz else path.open("rb")) as fh:
            line = fh.readline()
    except (OSError, EOFError, zlib.error) as exc:
        raise DataError(f"operator source {path} cannot be read ({exc}); it may be truncated or corrupt: "
                        "restore it from the original copy") from exc
    # undecodable bytes are left for the table reader, which names the line and column
    return line.decode("utf-8", errors="replace").strip()
