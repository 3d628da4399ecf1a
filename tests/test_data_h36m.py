"""Human3.6M loader: real-data checks against the README/MANIFEST and the SRNN protocol."""

from __future__ import annotations

import gzip
import warnings

import numpy as np
import pytest

from stlie.data import h36m
from stlie.errors import DataError

# The S5 seed draws of the SRNN protocol (sub-action 1 list, sub-action 2 list) as
# published: a hard copy of Martinez's find_indices_srnn output circulates in public
# motion-prediction repositories. Our draws are computed, these are only compared.
PUBLISHED_DRAWS = {
    "walking": ([1087, 1145, 660, 201], [955, 332, 304, 54]),
    "eating": ([1426, 1087, 1329, 1145], [374, 156, 955, 332]),
    "smoking": ([1426, 1087, 1329, 1145], [1398, 1180, 955, 332]),
    "greeting": ([402, 63, 305, 121], [1398, 1180, 955, 332]),
    "phoning": ([1426, 1087, 1329, 332], [374, 156, 121, 414]),
    "posing": ([402, 63, 835, 955], [374, 156, 305, 121]),
    "purchases": ([1087, 955, 332, 304], [1180, 1145, 660, 201]),
    "sitting": ([1426, 1087, 1329, 1145], [1398, 1180, 955, 332]),
    "takingphoto": ([1426, 1180, 1145, 1438], [1087, 955, 332, 660]),
    "walkingdog": ([402, 63, 305, 332], [374, 156, 121, 414]),
    "walkingtogether": ([1087, 1329, 1145, 660], [1180, 955, 332, 304]),
}
README_AVAILABLE = ("eating", "greeting", "phoning", "posing", "purchases", "sitting", "smoking", "takingphoto",
                    "walking", "walkingdog", "walkingtogether")
README_MISSING_S5 = {"directions": ["directions_1"], "discussion": ["discussion_1", "discussion_2"],
                     "sittingdown": ["sittingdown_1"], "waiting": ["waiting_1", "waiting_2"]}


def _manifest(data_root) -> dict[str, tuple[int, int]]:
    rows = (data_root / "h36m_expmap" / "MANIFEST.tsv").read_text().splitlines()[1:]
    return {r.split("\t")[0]: (int(r.split("\t")[1]), int(r.split("\t")[2])) for r in rows}


# --- real data ---

def test_available_actions_match_readme(data_root):
    report = h36m.available_actions(data_root)
    assert sorted(report.available) == sorted(README_AVAILABLE)
    assert {a: sorted(f.split("/")[1] for f in files) for a, files in report.missing.items()} == README_MISSING_S5
    assert "11 of 15" in str(report) and "waiting_2" in str(report)


def test_s5_lengths_and_downsampling_match_manifest(data_root):
    manifest = _manifest(data_root)
    for sub in (1, 2):
        frames, cols = manifest[f"dataset/S5/walking_{sub}.txt.gz"]
        full = h36m.load_sequence(data_root, "S5", "walking", sub, downsample=1)
        half = h36m.load_sequence(data_root, 5, "walking", sub)
        assert full.shape == (frames, cols) == (frames, 99)
        assert len(half) == (frames + 1) // 2
        np.testing.assert_array_equal(half, full[0::2])


def test_windows_match_published_srnn_draws(data_root):
    for action, (draws1, draws2) in PUBLISHED_DRAWS.items():
        w = h36m.test_windows(data_root, action)
        assert w.subactions.tolist() == [1, 2] * 4
        assert (w.starts - 50)[0::2].tolist() == draws1, action
        assert (w.starts - 50)[1::2].tolist() == draws2, action


def test_window_contents_and_reproducibility(data_root):
    w = h36m.test_windows(data_root, "eating")
    assert w.windows.shape == (8, 150, 99)
    assert w.encoder_inputs.shape == (8, 49, 99) and w.targets.shape == (8, 100, 99)
    seqs = {s: h36m.load_sequence(data_root, 5, "eating", s) for s in (1, 2)}
    for i in range(8):
        seq, start = seqs[int(w.subactions[i])], int(w.starts[i])
        np.testing.assert_array_equal(w.windows[i], seq[start - 50:start + 100])
        np.testing.assert_array_equal(w.decoder_seed[i], seq[start - 1])
        np.testing.assert_array_equal(w.targets[i, 0], seq[start])
    again = h36m.test_windows(data_root, "eating")
    np.testing.assert_array_equal(again.windows, w.windows)
    other = h36m.test_windows(data_root, "eating", seed=7)
    assert not np.array_equal(other.starts, w.starts)
    short = h36m.test_windows(data_root, "eating", target_len=10)  # same seeds at a shorter horizon
    np.testing.assert_array_equal(short.starts, w.starts)
    np.testing.assert_array_equal(short.windows, w.windows[:, :60])


def test_missing_test_action_names_the_file(data_root):
    with pytest.raises(DataError, match=r"S5/waiting_1\.txt\.gz is missing"):
        h36m.test_windows(data_root, "waiting")


def test_srnn_test_set_warns_about_left_out_actions(data_root):
    with pytest.warns(UserWarning, match="directions"):
        windows, report = h36m.srnn_test_set(data_root, target_len=10)
    assert sorted(windows) == sorted(README_AVAILABLE)
    assert all(w.windows.shape == (8, 60, 99) for w in windows.values())


def test_load_split_reports_missing_files(data_root):
    with pytest.warns(UserWarning, match=r"S5/directions_1.*S5/waiting_2"):
        test = h36m.load_split(data_root, "test")
    assert len(test) == 30 - 6
    assert all(k[0] == 5 and v.shape[1] == 99 for k, v in test.items())
    with pytest.raises(DataError, match="S11/sittingdown_1"):
        h36m.load_split(data_root, ["S11"], ["sittingdown"], on_missing="error")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        val = h36m.load_split(data_root, "validation", ["walking"], on_missing="ignore")
    assert sorted(val) == [(11, "walking", 1), (11, "walking", 2)]


# --- synthetic tree (runs without the data) ---

def _fake_tree(tmp_path, lengths: dict[int, int]):
    folder = tmp_path / "h36m_expmap" / "dataset" / "S5"
    folder.mkdir(parents=True)
    for sub, n in lengths.items():
        rows = np.arange(n)[:, None] + np.zeros(99)  # value = 50 Hz frame index
        with gzip.open(folder / f"walking_{sub}.txt.gz", "wt") as fh:
            fh.write("\n".join(",".join(f"{v:g}" for v in row) for row in rows))
    return tmp_path


def test_windows_follow_martinez_indexing_on_synthetic_sequences(tmp_path, monkeypatch):
    monkeypatch.setenv("STLIE_CACHE", "off")
    root = _fake_tree(tmp_path, {1: 900, 2: 1000})
    w = h36m.test_windows(root, "walking")
    rng = np.random.RandomState(1234567890)
    expected = [rng.randint(16, t - 150) for _ in range(4) for t in (450, 500)]
    assert (w.starts - 50).tolist() == expected
    # Each window holds 25-fps frames [start-50, start+100), i.e. 50-Hz frames 2*(start-50)...
    for i in range(8):
        np.testing.assert_array_equal(w.windows[i, :, 0], 2 * np.arange(w.starts[i] - 50, w.starts[i] + 100))


def test_too_short_sequence_is_an_error(tmp_path, monkeypatch):
    monkeypatch.setenv("STLIE_CACHE", "off")
    root = _fake_tree(tmp_path, {1: 300, 2: 1000})
    with pytest.raises(DataError, match="too short"):
        h36m.test_windows(root, "walking")


def test_bad_names_are_errors(tmp_path):
    with pytest.raises(DataError, match="unknown Human3.6M action 'jogging'"):
        h36m.load_sequence(tmp_path, 5, "jogging", 1)
    with pytest.raises(DataError, match="unknown Human3.6M subject 'S2'"):
        h36m.load_sequence(tmp_path, "S2", "walking", 1)
    with pytest.raises(DataError, match="unknown split"):
        h36m.load_split(tmp_path, "trian")
