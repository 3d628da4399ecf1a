"""A robust, fast reader for the numeric text tables the datasets ship (``.txt`` / ``.txt.gz``).

Fast path: numpy's C ``loadtxt`` on the decompressed bytes (about 4 s for all 457 MB of
H3.6M text on one core). Slow path, taken only when the fast path fails or the result is
wrong: a line-by-line scan that names the line and column at fault. Parsed arrays are
cached as ``.npy`` files outside the repository and the data folder (see
:func:`stlie.data.paths.cache_dir`), keyed by the file's path, size and mtime and the
parse options, so a repeated load is one ``.npy`` read.
"""

from __future__ import annotations

import gzip
import hashlib
import io
import math
import os
import tempfile
import warnings
import zlib
from pathlib import Path

import numpy as np

from stlie.data.paths import cache_dir
from stlie.errors import DataError

#: Bumped whenever parsing changes, so stale cache entries are never reused.
_CACHE_VERSION = 1


def _describe_delimiter(delimiter: str | None) -> str:
    return "whitespace" if delimiter is None else repr(delimiter)


def _read_bytes(path: Path) -> bytes:
    if not path.exists():
        raise DataError(f"data file {path} does not exist; check the data folder (pass --data or set STLIE_DATA)")
    if not path.is_file():
        raise DataError(f"data path {path} is not a file")
    try:
        if path.name.endswith(".gz"):
            with gzip.open(path, "rb") as fh:
                return fh.read()
        return path.read_bytes()
    except (OSError, EOFError, zlib.error) as exc:
        raise DataError(f"data file {path} cannot be read ({exc}); it may be truncated or corrupt: "
                        "restore it from the original copy") from exc


def _diagnose(path: Path, raw: bytes, expected_columns: int | None, delimiter: str | None,
              allow_nan: bool) -> DataError:
    """Scan line by line and return the error for the first bad line."""
    text = raw.decode("utf-8", errors="replace")
    width = expected_columns
    first = None
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        tokens = line.split(delimiter) if delimiter is not None else line.split()
        if width is None:
            width, first = len(tokens), lineno
        if len(tokens) != width:
            source = f"expected {width}" if first is None else f"line {first} has {width}"
            hint = "" if len(tokens) > 1 else f" (is the delimiter {_describe_delimiter(delimiter)} right?)"
            return DataError(f"{path}: line {lineno} has {len(tokens)} values, {source}{hint}; "
                             "the file is malformed or not this dataset's format")
        for col, token in enumerate(tokens, start=1):
            try:
                value = float(token)
            except ValueError:
                return DataError(f"{path}: line {lineno}, column {col}: {token.strip()!r} is not a number; "
                                 "the file is malformed or not this dataset's format")
            if math.isnan(value) and not allow_nan:
                return DataError(f"{path}: line {lineno}, column {col} is NaN, which this dataset must not hold; "
                                 "the file is corrupt: restore it from the original copy")
            if math.isinf(value):
                return DataError(f"{path}: line {lineno}, column {col} is infinite ({token.strip()!r}); "
                                 "the file is corrupt: restore it from the original copy")
    return DataError(f"{path}: could not be parsed as a numeric table with {_describe_delimiter(delimiter)} "
                     "delimiters, for a reason not found line by line")


def _parse(path: Path, expected_columns: int | None, delimiter: str | None, allow_nan: bool) -> np.ndarray:
    raw = _read_bytes(path)
    if not raw.strip():
        raise DataError(f"data file {path} is empty; restore it from the original copy")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            table = np.loadtxt(io.BytesIO(raw), dtype=np.float64, delimiter=delimiter, comments=None, ndmin=2)
    except ValueError:
        raise _diagnose(path, raw, expected_columns, delimiter, allow_nan) from None
    if expected_columns is not None and table.shape[1] != expected_columns:
        raise _diagnose(path, raw, expected_columns, delimiter, allow_nan)
    finite = np.isfinite(table)
    if not finite.all() and (not allow_nan or np.isinf(table).any()):
        raise _diagnose(path, raw, expected_columns, delimiter, allow_nan)
    return table


def _cache_file(path: Path, expected_columns: int | None, delimiter: str | None, allow_nan: bool) -> Path | None:
    folder = cache_dir(path)
    if folder is None:
        return None
    st = path.stat()
    key = (f"{_CACHE_VERSION}|{path.resolve()}|{st.st_size}|{st.st_mtime_ns}|"
           f"{expected_columns}|{delimiter!r}|{allow_nan}")
    digest = hashlib.sha1(key.encode()).hexdigest()[:20]
    stem = path.name.split(".")[0]
    return folder / "tables" / f"{stem}-{digest}.npy"


def _load_cached(cached: Path) -> np.ndarray | None:
    try:
        table = np.load(cached, allow_pickle=False)
    except (OSError, ValueError, EOFError):
        return None  # missing or half-written: parse again
    return table if table.ndim == 2 and table.dtype == np.float64 else None


def _store_cached(cached: Path, table: np.ndarray) -> None:
    try:
        cached.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=cached.parent, suffix=".tmp")
        with os.fdopen(fd, "wb") as fh:
            np.save(fh, table, allow_pickle=False)
        os.replace(tmp, cached)  # atomic, so parallel readers never see half a file
    except OSError as exc:
        warnings.warn(f"could not write the parse cache {cached} ({exc}); loading goes on uncached", stacklevel=3)


def read_table(path: str | os.PathLike, expected_columns: int | None, delimiter: str | None = ",", *,
               allow_nan: bool = False, cache: bool = True) -> np.ndarray:
    """Read a numeric text table (``.txt`` or ``.txt.gz``) into a float64 ``(rows, columns)`` array.

    ``delimiter=None`` splits on whitespace. ``expected_columns=None`` accepts any width that
    is the same on every line. NaN tokens are rejected unless ``allow_nan`` (for the camera
    keypoint data); infinities are always rejected. Blank lines are skipped.

    Raises :class:`DataError` naming the file and the problem: missing, empty, corrupt gzip,
    wrong column count (with the line and the count found), or non-numeric text (line and column).
    """
    path = Path(path)
    cached = _cache_file(path, expected_columns, delimiter, allow_nan) if cache and path.is_file() else None
    if cached is not None:
        table = _load_cached(cached)
        if table is not None and (expected_columns is None or table.shape[1] == expected_columns):
            return table
    table = _parse(path, expected_columns, delimiter, allow_nan)
    if cached is not None:
        _store_cached(cached, table)
    return table
