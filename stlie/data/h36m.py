"""Human3.6M exponential-map sequences (Martinez/S-RNN text files, 99 columns, 50 Hz).

Columns 0-2 are the root translation increment, 3-5 the root rotation, and joint j
(0-31) takes columns 3+3j..5+3j as an axis-angle rotation relative to its parent. The
loaders return raw arrays; skeleton tables and forward kinematics live elsewhere.

The shared copy lacks 21 of the 210 files (see ``h36m_expmap/README.md``); loaders report
what is missing instead of failing on it, except when a caller asks for one missing file.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Literal, Sequence

import numpy as np

from stlie.data.paths import dataset_dir
from stlie.data.textfile import read_table
from stlie.errors import DataError

FOLDER = "h36m_expmap"
COLUMNS = 99
RATE_HZ = 50.0
#: The 15 actions, in Martinez's order.
ACTIONS = ("walking", "eating", "smoking", "discussion", "directions", "greeting", "phoning", "posing",
           "purchases", "sitting", "sittingdown", "takingphoto", "waiting", "walkingdog", "walkingtogether")
SUBJECTS = (1, 5, 6, 7, 8, 9, 11)
SUBACTIONS = (1, 2)
#: The standard split: train S1,6,7,8,9; validate S11; test S5 (both sub-actions).
SPLITS = {"train": (1, 6, 7, 8, 9), "validation": (11,), "test": (5,)}
TEST_SUBJECT = 5

# Martinez's SRNN test protocol (``find_indices_srnn``/``get_batch_srnn``): the draws use
# the fixed prefix 50 and suffix 100 whatever the window lengths asked for, so shorter
# horizons (e.g. ST-HRN's 10-frame checkpoint selection) share the same seed frames.
SRNN_SEED = 1234567890
SRNN_PREFIX = 50
SRNN_SUFFIX = 100
SRNN_MIN_DRAW = 16
SRNN_WINDOWS = 8

Key = tuple[int, str, int]


def parse_subject(subject: int | str) -> int:
    """Accept 5, "5", "S5" or "s5"; raise :class:`DataError` for anything not in :data:`SUBJECTS`."""
    text = str(subject).strip()
    number = text[1:] if text[:1] in ("S", "s") else text
    if not number.isdigit() or int(number) not in SUBJECTS:
        raise DataError(f"unknown Human3.6M subject {subject!r}; valid subjects are "
                        f"{', '.join(f'S{s}' for s in SUBJECTS)}")
    return int(number)


def _check_action(action: str) -> str:
    if action not in ACTIONS:
        raise DataError(f"unknown Human3.6M action {action!r}; valid actions are {', '.join(ACTIONS)}")
    return action


def sequence_path(root: str | os.PathLike, subject: int | str, action: str, subaction: int) -> Path:
    """The file of one sequence (``.txt.gz``, or a plain ``.txt`` if that is what exists)."""
    subject = parse_subject(subject)
    _check_action(action)
    if subaction not in SUBACTIONS:
        raise DataError(f"Human3.6M sub-action must be 1 or 2, not {subaction!r}")
    folder = dataset_dir(root, FOLDER) / "dataset" / f"S{subject}"
    gz = folder / f"{action}_{subaction}.txt.gz"
    plain = folder / f"{action}_{subaction}.txt"
    return plain if not gz.exists() and plain.exists() else gz


def load_sequence(root: str | os.PathLike, subject: int | str, action: str, subaction: int,
                  downsample: int = 2) -> np.ndarray:
    """Load one sequence as ``(N, 99)`` float64, keeping every ``downsample``-th frame.

    The default 2 gives 25 fps starting at frame 0, as Martinez's loader does.
    """
    if isinstance(downsample, bool) or not isinstance(downsample, int) or downsample < 1:
        raise DataError(f"downsample must be a positive integer, not {downsample!r}")
    path = sequence_path(root, subject, action, subaction)
    if not path.exists():
        raise DataError(f"Human3.6M file {path} is missing; the shared copy lacks 21 of the 210 files "
                        f"(listed in {FOLDER}/README.md): choose another sequence or restore the file")
    return read_table(path, COLUMNS, ",")[::downsample]


@dataclass(frozen=True)
class TestSetAvailability:
    """Which actions have both S5 files (so their SRNN test windows can be rebuilt)."""

    available: tuple[str, ...]
    missing: dict[str, tuple[str, ...]] = field(default_factory=dict)

    def __str__(self) -> str:
        lines = [f"{len(self.available)} of {len(ACTIONS)} actions have both S5 files: {', '.join(self.available)}"]
        for action, files in self.missing.items():
            lines.append(f"  {action}: missing {', '.join(files)}")
        return "\n".join(lines)


def available_actions(root: str | os.PathLike) -> TestSetAvailability:
    """Report which actions can be tested (both S5 sub-actions present) and which files are missing."""
    available, missing = [], {}
    for action in ACTIONS:
        absent = tuple(f"S{TEST_SUBJECT}/{action}_{s}" for s in SUBACTIONS
                       if not sequence_path(root, TEST_SUBJECT, action, s).exists())
        if absent:
            missing[action] = absent
        else:
            available.append(action)
    return TestSetAvailability(tuple(available), missing)


@dataclass(frozen=True)
class SrnnWindows:
    """The 8 SRNN test windows of one action: ``windows[i]`` holds frames [start-source_len, start+target_len)."""

    action: str
    windows: np.ndarray  # (8, source_len + target_len, 99), raw (not normalised), 25 fps
    subactions: np.ndarray  # (8,) 1, 2, 1, 2, ...
    starts: np.ndarray  # (8,) index of the first target frame in its sub-action
    source_len: int
    target_len: int
    seed: int

    @property
    def encoder_inputs(self) -> np.ndarray:
        """The first ``source_len - 1`` frames of each window."""
        return self.windows[:, : self.source_len - 1]

    @property
    def decoder_seed(self) -> np.ndarray:
        """Frame ``source_len - 1`` of each window, the decoder's first input."""
        return self.windows[:, self.source_len - 1]

    @property
    def targets(self) -> np.ndarray:
        """The last ``target_len`` frames of each window."""
        return self.windows[:, self.source_len:]


def srnn_draws(lengths: Sequence[int], seed: int = SRNN_SEED) -> list[int]:
    """Martinez's 8 draws: alternately ``randint(16, T - 150)`` for sub-actions 1 and 2, one fresh RNG."""
    rng = np.random.RandomState(seed)
    draws = []
    for _ in range(SRNN_WINDOWS // 2):
        for length in lengths:
            high = length - SRNN_PREFIX - SRNN_SUFFIX
            if high <= SRNN_MIN_DRAW:
                raise DataError(f"a sequence of {length} frames is too short for the SRNN test windows "
                                f"(needs more than {SRNN_MIN_DRAW + SRNN_PREFIX + SRNN_SUFFIX})")
            draws.append(int(rng.randint(SRNN_MIN_DRAW, high)))
    return draws


def test_windows(root: str | os.PathLike, action: str, source_len: int = 50, target_len: int = 100,
                 seed: int = SRNN_SEED) -> SrnnWindows:
    """Rebuild the Martinez/SRNN test windows of ``action`` on S5 (25 fps).

    A fresh ``RandomState(seed)`` draws 4 times ``(randint(16, T1-150), randint(16, T2-150))``;
    window i uses sub-action 1 for even i and 2 for odd i, start = draw + 50, frames
    [start - source_len, start + target_len). With the defaults this is exactly Martinez's
    ``get_batch_srnn``: 49 encoder frames, the decoder seed at frame 49, 100 targets.
    """
    _check_action(action)
    if source_len < 1 or target_len < 1:
        raise DataError(f"source_len and target_len must be positive, not {source_len}, {target_len}")
    seqs = {s: load_sequence(root, TEST_SUBJECT, action, s) for s in SUBACTIONS}
    draws = srnn_draws([len(seqs[s]) for s in SUBACTIONS], seed)
    subactions = np.array([SUBACTIONS[i % 2] for i in range(SRNN_WINDOWS)])
    starts = np.array(draws) + SRNN_PREFIX
    windows = []
    for sub, start in zip(subactions, starts):
        seq = seqs[int(sub)]
        lo, hi = start - source_len, start + target_len
        if lo < 0 or hi > len(seq):
            raise DataError(f"SRNN window [{lo}, {hi}) of S5 {action}_{sub} falls outside its {len(seq)} frames; "
                            f"use source_len <= {SRNN_PREFIX + SRNN_MIN_DRAW} and target_len <= {SRNN_SUFFIX}")
        windows.append(seq[lo:hi])
    return SrnnWindows(action, np.stack(windows), subactions, starts, source_len, target_len, seed)


test_windows.__test__ = False  # type: ignore[attr-defined]  # not a pytest test despite its name


def srnn_test_set(root: str | os.PathLike, source_len: int = 50, target_len: int = 100,
                  seed: int = SRNN_SEED) -> tuple[dict[str, SrnnWindows], TestSetAvailability]:
    """Test windows for every action that has both S5 files; warns naming the actions left out."""
    report = available_actions(root)
    if report.missing:
        left_out = "; ".join(f"{a} (missing {', '.join(f)})" for a, f in report.missing.items())
        warnings.warn(f"Human3.6M test set incomplete, left out: {left_out}", stacklevel=2)
    return {a: test_windows(root, a, source_len, target_len, seed) for a in report.available}, report


def load_split(root: str | os.PathLike, subjects: Iterable[int | str] | str,
               actions: Iterable[str] = ACTIONS, downsample: int = 2,
               on_missing: Literal["warn", "error", "ignore"] = "warn") -> dict[Key, np.ndarray]:
    """Load ``{(subject, action, subaction): (N, 99)}`` for the given subjects (or a split name).

    Missing files are left out with one warning listing them (``on_missing="warn"``), raise
    :class:`DataError` (``"error"``), or are left out silently (``"ignore"``).
    """
    if isinstance(subjects, str):
        if subjects not in SPLITS:
            raise DataError(f"unknown split {subjects!r}; valid splits are {', '.join(SPLITS)}")
        subjects = SPLITS[subjects]
    if on_missing not in ("warn", "error", "ignore"):
        raise DataError(f"on_missing must be 'warn', 'error' or 'ignore', not {on_missing!r}")
    subjects = [parse_subject(s) for s in subjects]
    actions = [_check_action(a) for a in actions]
    out: dict[Key, np.ndarray] = {}
    missing = []
    for subject in subjects:
        for action in actions:
            for sub in SUBACTIONS:
                if sequence_path(root, subject, action, sub).exists():
                    out[(subject, action, sub)] = load_sequence(root, subject, action, sub, downsample)
                else:
                    missing.append(f"S{subject}/{action}_{sub}")
    if missing and on_missing == "error":
        raise DataError(f"Human3.6M files missing: {', '.join(missing)}; restore them or pass on_missing='warn'")
    if missing and on_missing == "warn":
        warnings.warn(f"Human3.6M: {len(missing)} files missing and left out: {', '.join(missing)}", stacklevel=2)
    return out
