"""Bad data gets errors that name the file and the problem (all on temporary files)."""

from __future__ import annotations

import gzip
import os
from pathlib import Path

import numpy as np
import pytest

from stlie.data import h36m, paths
from stlie.data.paths import find_data_root
from stlie.data.textfile import read_table
from stlie.errors import ConfigError, DataError


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("STLIE_CACHE", str(tmp_path / "cache"))


@pytest.fixture
def files(tmp_path) -> Path:
    """Where test tables go: beside the cache folder (a cache inside a data folder is refused)."""
    (tmp_path / "files").mkdir()
    return tmp_path / "files"


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.name.endswith(".gz"):
        with gzip.open(path, "wt") as fh:
            fh.write(text)
    else:
        path.write_text(text)
    return path


# --- finding the data folder ---

def test_missing_cli_folder_names_it_and_the_fix(tmp_path):
    with pytest.raises(DataError) as err:
        find_data_root(str(tmp_path / "nowhere"))
    msg = str(err.value)
    assert str(tmp_path / "nowhere") in msg and "does not exist" in msg
    assert "--data" in msg and "STLIE_DATA" in msg


def test_env_folder_without_datasets_is_rejected(tmp_path, monkeypatch):
    (tmp_path / "empty").mkdir()
    monkeypatch.setenv("STLIE_DATA", str(tmp_path / "empty"))
    with pytest.raises(DataError, match="STLIE_DATA.*holds none of"):
        find_data_root(None)


def test_nothing_found_lists_every_place_tried(tmp_path, monkeypatch):
    monkeypatch.delenv("STLIE_DATA", raising=False)
    monkeypatch.setattr(paths, "REPO_ROOT", tmp_path / "repo")
    (tmp_path / "cwd").mkdir()
    monkeypatch.chdir(tmp_path / "cwd")
    with pytest.raises(DataError) as err:
        find_data_root(None)
    msg = str(err.value)
    assert str((tmp_path / "repo" / ".." / "shared" / "data").resolve()) in msg
    assert str((tmp_path / "cwd" / ".." / "shared" / "data").resolve()) in msg
    assert "--data" in msg and "STLIE_DATA" in msg


def test_cli_value_wins_over_env(tmp_path, monkeypatch):
    (tmp_path / "a" / "cmu_mocap_expmap").mkdir(parents=True)
    (tmp_path / "b" / "h36m_expmap").mkdir(parents=True)
    monkeypatch.setenv("STLIE_DATA", str(tmp_path / "b"))
    assert find_data_root(str(tmp_path / "a")) == (tmp_path / "a").resolve()
    assert find_data_root(None) == (tmp_path / "b").resolve()


def test_missing_dataset_folder_names_it(tmp_path):
    (tmp_path / "cmu_mocap_expmap").mkdir()
    with pytest.raises(DataError, match="h36m_expmap does not exist"):
        h36m.load_sequence(tmp_path, 5, "walking", 1)


# --- reading tables ---

def test_missing_file(files):
    with pytest.raises(DataError) as err:
        read_table(files / "absent.txt.gz", 3)
    assert "absent.txt.gz" in str(err.value) and "does not exist" in str(err.value)


@pytest.mark.parametrize("name", ["empty.txt", "empty.txt.gz"])
def test_empty_file(files, name):
    path = _write(files / name, "\n\n")
    with pytest.raises(DataError) as err:
        read_table(path, 3)
    assert name in str(err.value) and "empty" in str(err.value)


@pytest.mark.parametrize("name", ["bad.txt", "bad.txt.gz"])
def test_wrong_column_count_names_line_and_counts(files, name):
    path = _write(files / name, "1,2,3\n4,5,6\n7,8\n")
    with pytest.raises(DataError) as err:
        read_table(path, 3)
    msg = str(err.value)
    assert name in msg and "line 3 has 2 values" in msg and "expected 3" in msg


def test_uniform_but_wrong_width(files):
    path = _write(files / "narrow.txt", "1,2\n3,4\n")
    with pytest.raises(DataError, match=r"narrow.txt: line 1 has 2 values, expected 99"):
        read_table(path, 99)


def test_inconsistent_width_without_expected(files):
    path = _write(files / "ragged.txt", "1 2 3\n4 5 6 7\n")
    with pytest.raises(DataError, match="line 2 has 4 values, line 1 has 3"):
        read_table(path, None, None)


def test_wrong_delimiter_gets_a_hint(files):
    path = _write(files / "spaces.txt", "1 2 3\n4 5 6\n")
    with pytest.raises(DataError, match="line 1 has 1 values.*delimiter ','"):
        read_table(path, 3, ",")


def test_non_numeric_names_line_and_column(files):
    path = _write(files / "text.txt.gz", "1,2,3\n4,abc,6\n")
    with pytest.raises(DataError) as err:
        read_table(path, 3)
    msg = str(err.value)
    assert "text.txt.gz" in msg and "line 2, column 2" in msg and "'abc' is not a number" in msg


def test_nan_rejected_unless_allowed(files):
    path = _write(files / "holes.txt", "1 2 3\n4 nan 6\n")
    with pytest.raises(DataError, match="line 2, column 2 is NaN"):
        read_table(path, 3, None)
    table = read_table(path, 3, None, allow_nan=True)
    assert table.shape == (2, 3) and np.isnan(table[1, 1]) and np.isnan(table).sum() == 1


def test_infinity_always_rejected(files):
    path = _write(files / "inf.txt", "1 2 3\n4 5 inf\n")
    with pytest.raises(DataError, match="line 2, column 3 is infinite"):
        read_table(path, 3, None, allow_nan=True)


def test_corrupt_gzip(files):
    path = files / "broken.txt.gz"
    path.write_bytes(gzip.compress(b"1,2,3\n" * 1000)[:50])
    with pytest.raises(DataError, match="broken.txt.gz cannot be read.*truncated or corrupt"):
        read_table(path, 3)


def test_good_table_values(files):
    path = _write(files / "ok.txt.gz", "1.5,-2,3e-3\n\n4,5,6\n")
    np.testing.assert_array_equal(read_table(path, 3), [[1.5, -2, 3e-3], [4, 5, 6]])


# --- the parse cache ---

def test_cache_is_used_and_invalidated(tmp_path, files):
    cache = tmp_path / "cache"
    path = _write(files / "t.txt", "1,2\n3,4\n")
    read_table(path, 2)
    entries = list((cache / "tables").glob("*.npy"))
    assert len(entries) == 1
    # A cached entry is what comes back: prove it by planting a different array in it.
    np.save(entries[0], np.full((2, 2), 7.0))
    np.testing.assert_array_equal(read_table(path, 2), np.full((2, 2), 7.0))
    # Changing the file (size and mtime) makes a new key, so stale entries are not reused.
    _write(path, "1,2\n3,4\n5,6\n")
    os.utime(path, ns=(10**18, 10**18))
    np.testing.assert_array_equal(read_table(path, 2), [[1, 2], [3, 4], [5, 6]])


def test_cache_off(tmp_path, files, monkeypatch):
    monkeypatch.setenv("STLIE_CACHE", "off")
    path = _write(files / "t.txt", "1,2\n")
    read_table(path, 2)
    assert not (tmp_path / "cache").exists()


def test_cache_inside_repository_is_refused(files, monkeypatch):
    monkeypatch.setenv("STLIE_CACHE", str(paths.REPO_ROOT / "cache"))
    path = _write(files / "t.txt", "1,2\n")
    with pytest.raises(ConfigError, match="outside the repository"):
        read_table(path, 2)


def test_cache_inside_data_folder_is_refused(tmp_path, monkeypatch):
    data = tmp_path / "data"
    path = _write(data / "h36m_expmap" / "t.txt", "1,2\n")
    monkeypatch.setenv("STLIE_DATA", str(data))
    monkeypatch.setenv("STLIE_CACHE", str(data / ".cache"))
    with pytest.raises(ConfigError, match="STLIE_CACHE"):
        read_table(path, 2)
