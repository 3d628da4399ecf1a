"""Where the recorded motion data lives, and where parsed copies may be cached.

The data is never part of the repository: it is read from ``../shared/data`` (beside the
repository), from ``$STLIE_DATA``, or from a folder given on the command line.
"""

from __future__ import annotations

import os
from pathlib import Path

from stlie.errors import ConfigError, DataError

#: Environment variable naming the data folder.
DATA_ENV = "STLIE_DATA"
#: Environment variable naming the cache folder for parsed arrays ("off" disables the cache).
CACHE_ENV = "STLIE_CACHE"
#: The repository root (the folder holding ``stlie/``).
REPO_ROOT = Path(__file__).resolve().parents[2]
#: The dataset folders a data root may hold.
DATASET_FOLDERS = ("h36m_expmap", "cmu_mocap_expmap", "human_assembly_arm")

_FIX = f"pass --data /path/to/shared/data or set {DATA_ENV}=/path/to/shared/data"


def _looks_like_data(path: Path) -> bool:
    """A data root holds at least one dataset folder, or is one itself."""
    if path.name in DATASET_FOLDERS:
        return True
    return any((path / name).is_dir() for name in DATASET_FOLDERS)


def _default_candidates() -> list[Path]:
    return [REPO_ROOT / ".." / "shared" / "data", Path.cwd() / ".." / "shared" / "data"]


def find_data_root(cli_value: str | os.PathLike | None) -> Path:
    """Return the recorded-motion folder (the one holding ``h36m_expmap/`` etc.).

    Order: ``cli_value``, then ``$STLIE_DATA``, then ``../shared/data`` relative to the
    repository root and to the current directory. A folder named explicitly (CLI or
    environment) that is missing is an error rather than a silent fall-back to another copy.
    Raises :class:`DataError` naming every place tried and how to fix it.
    """
    tried: list[str] = []
    explicit = [("--data", cli_value), (f"${DATA_ENV}", os.environ.get(DATA_ENV) or None)]
    for label, value in explicit:
        if value is None:
            continue
        path = Path(value).expanduser()
        if path.is_dir() and _looks_like_data(path):
            return path.resolve()
        why = "does not exist" if not path.exists() else (
            "is not a folder" if not path.is_dir() else f"holds none of {', '.join(DATASET_FOLDERS)}")
        raise DataError(f"data folder {path} (from {label}) {why}; {_FIX}")
    for path in _default_candidates():
        tried.append(str(path.resolve()))
        if path.is_dir() and _looks_like_data(path):
            return path.resolve()
    raise DataError(
        "recorded motion data not found; tried --data (not given), "
        f"${DATA_ENV} (not set), {', '.join(tried)}; {_FIX}")


def dataset_dir(root: str | os.PathLike, folder: str) -> Path:
    """Resolve one dataset's folder: ``root/folder``, or ``root`` itself if it is that folder."""
    root = Path(root)
    if root.name == folder and root.is_dir():
        return root
    path = root / folder
    if not path.is_dir():
        raise DataError(f"dataset folder {path} does not exist; check the data root ({_FIX})")
    return path


def _inside(path: Path, parent: Path) -> bool:
    try:
        path.relative_to(parent)
        return True
    except ValueError:
        return False


def cache_dir(source: Path | None = None) -> Path | None:
    """The folder for cached parsed arrays, or ``None`` when caching is off.

    ``$STLIE_CACHE`` overrides the default ``$XDG_CACHE_HOME/stlie`` (``~/.cache/stlie``);
    ``STLIE_CACHE=off`` disables it. The cache must lie outside the repository and outside
    the data folder (which is read-only and shared): a cache there is a :class:`ConfigError`.
    """
    value = os.environ.get(CACHE_ENV, "").strip()
    if value.lower() in ("off", "0", "none", "false"):
        return None
    if value:
        path = Path(value).expanduser().resolve()
    else:
        base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
        path = (Path(base) / "stlie").resolve()
    forbidden = [REPO_ROOT]
    forbidden += [p.resolve() for p in _default_candidates() if p.is_dir()]
    if os.environ.get(DATA_ENV):
        forbidden.append(Path(os.environ[DATA_ENV]).expanduser().resolve())
    if source is not None:
        forbidden.append(source.resolve().parent)
    for bad in forbidden:
        if _inside(path, bad):
            raise ConfigError(
                f"cache folder {path} lies inside {bad}; the cache must stay outside the repository "
                f"and the data folder: set {CACHE_ENV} to another folder (e.g. ~/.cache/stlie) or to 'off'")
    return path
