"""Regression tests for what benchmarks/fuzz_inputs.py found: each input used to escape the loaders as
a non-project exception (or load as something unusable); now it is a project error naming the problem."""

from __future__ import annotations

import gzip
import io
import re
from pathlib import Path

import numpy as np
import pytest

from robots.config import RobotConfig, load_robot_config
from stlie.data.generated_motion import generate, load_npz, save_npz
from stlie.config import CONFIG_DIR
from stlie.errors import ConfigError, DataError
from stlie.runtime.sources import load_source
from stlie.training.config import load_train_config

SIM_YAML = (CONFIG_DIR / "robots" / "sim.yaml").read_text()
TRAIN_YAML = (CONFIG_DIR / "models" / "arm_sthrn.yaml").read_text()


def setting(text: str, key: str, value: str) -> str:
    """``text`` with the top-level ``key: ...`` line set to ``key: value``."""
    out, n = re.subn(rf"^{key}: .*$", f"{key}: {value}", text, count=1, flags=re.M)
    assert n == 1, key
    return out


def write(tmp_path: Path, name: str, data: bytes | str) -> Path:
    p = tmp_path / name
    p.write_bytes(data if isinstance(data, bytes) else data.encode())
    return p


# ----------------------------------------------------------------------------- YAML configs
def test_a_config_that_is_not_utf8_names_the_line(tmp_path):
    p = write(tmp_path, "r.yaml", SIM_YAML.encode().replace(b"name: sim", b"name: s\xc7m"))
    with pytest.raises(ConfigError, match=r"not UTF-8 text \(byte 0xc7 on line \d+\); save it as UTF-8"):
        load_robot_config(str(p))  # was UnicodeDecodeError


def test_deep_nesting_is_a_config_error_not_a_recursion_error(tmp_path):
    p = write(tmp_path, "r.yaml", setting(SIM_YAML, "model", "[" * 2000 + "]" * 2000))
    with pytest.raises(ConfigError, match="nests lists or mappings too deeply"):
        load_robot_config(str(p))


@pytest.mark.parametrize("value", ["2001-13-45", "!!int x", "!!float x", "!!bool maybe", "!!timestamp 2001-02-30"])
def test_values_the_yaml_constructors_cannot_convert(tmp_path, value):
    p = write(tmp_path, "t.yaml", setting(TRAIN_YAML, "steps", value))
    with pytest.raises(ConfigError, match="holds a value YAML cannot convert"):
        load_train_config(str(p))  # were ValueError / KeyError from inside PyYAML


def test_keys_that_are_not_names(tmp_path):
    p = write(tmp_path, "r.yaml", SIM_YAML + "\n1: x\nzzz: y\n")
    with pytest.raises(ConfigError, match=r"key\(s\) 1 are not names"):
        load_robot_config(str(p))  # was TypeError: '<' not supported between 'str' and 'int' (sorting the keys)
    p = write(tmp_path, "t.yaml", TRAIN_YAML.replace("data:\n", "data:\n  source_weights: {1: 2.0}\n", 1))
    with pytest.raises(ConfigError, match=r"source_weights: key\(s\) 1 are not names"):
        load_train_config(str(p))


def test_an_alias_bomb_gives_a_short_message(tmp_path):
    """Ten levels of ten aliases are 10**7 items in a few lines; the error quotes a bounded excerpt."""
    levels = ["&b0 [x, x, x, x, x, x, x, x, x, x]"] + [f"&b{k} [" + ", ".join([f"*b{k - 1}"] * 10) + "]" for k in range(1, 8)]
    text = "name: [" + ", ".join(levels) + "]\n" + SIM_YAML + "\nretarget: *b7\n"
    p = write(tmp_path, "r.yaml", text)
    with pytest.raises(ConfigError, match="expected a mapping for RetargetConfig") as info:
        load_robot_config(str(p))  # the message used to be the repr of all 10**7 items
    assert len(str(info.value)) < 1000


@pytest.mark.parametrize("value", [".nan", ".inf", "-.inf"])
def test_non_finite_numbers_are_refused_in_robot_and_training_configs(tmp_path, value):
    p = write(tmp_path, "r.yaml", setting(SIM_YAML, "control_rate_hz", value))
    with pytest.raises(ConfigError, match="control_rate_hz: .* is not a finite number"):
        load_robot_config(str(p))
    p = write(tmp_path, "t.yaml", setting(TRAIN_YAML, "lr", value))
    with pytest.raises(ConfigError, match=r"\.lr: .* is not a finite number"):
        load_train_config(str(p))


def test_a_nan_joint_limit_is_refused_before_it_reaches_the_safety_layer():
    """NaN compares false, so it passed the lower < upper and home-inside checks and made every
    clamped command NaN."""
    with pytest.raises(ConfigError, match="lower_limits holds nan; every limit, rate and distance must be a finite number"):
        RobotConfig(name="r", type="sim", joint_names=["a", "b"], lower_limits=[float("nan"), -1.0],
                    upper_limits=[1.0, 1.0], home=[0.0, 0.0])


def test_a_huge_integer_is_named(tmp_path):
    p = write(tmp_path, "r.yaml", setting(SIM_YAML, "control_rate_hz", "9" * 400))
    with pytest.raises(ConfigError, match="control_rate_hz: .* is too large for a number"):
        load_robot_config(str(p))  # was OverflowError


# ----------------------------------------------------------------------------- operator motion .npz
@pytest.fixture(scope="module")
def npz_bytes(tmp_path_factory) -> bytes:
    return save_npz(generate(1.0, seed=5), tmp_path_factory.mktemp("npz") / "m.npz").read_bytes()


def _arrays(npz_bytes: bytes) -> dict:
    with np.load(io.BytesIO(npz_bytes), allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _savez(tmp_path: Path, arrays: dict) -> Path:
    p = tmp_path / "m.npz"
    np.savez(p, **arrays)
    return p


@pytest.mark.parametrize("damage", ["truncated", "crc", "not_zip"])
def test_a_damaged_npz_is_a_data_error(tmp_path, npz_bytes, damage):
    b = bytearray(npz_bytes)
    if damage == "truncated":
        b = b[: len(b) // 2]
    elif damage == "crc":  # a flipped bit inside a member's compressed data: BadZipFile or zlib.error before
        b[200] ^= 0x10
    else:
        b[:4] = b"XXXX"
    p = write(tmp_path, "m.npz", bytes(b))
    with pytest.raises(DataError, match=r"is not a readable \.npz file .*write it again with stlie.data.generated_motion.save_npz"):
        load_source(str(p))


def test_a_plain_npy_named_npz_is_a_data_error(tmp_path):
    p = tmp_path / "m.npz"
    with open(p, "wb") as fh:
        np.save(fh, np.zeros((3, 6, 3)))
    with pytest.raises(DataError, match=r"holds a single array, not an \.npz archive"):
        load_npz(p)  # was TypeError: ndarray does not support the context manager protocol


def test_npz_arrays_of_the_wrong_kind_are_named(tmp_path, npz_bytes):
    a = _arrays(npz_bytes)
    with pytest.raises(DataError, match="'times' holds <U"):
        load_npz(_savez(tmp_path, {**a, "times": np.array(["a"] * len(a["times"]))}))  # was ValueError from astype
    with pytest.raises(DataError, match=r"rate_hz must be one number \(Hz\), not an array of shape \(2,\)"):
        load_npz(_savez(tmp_path, {**a, "rate_hz": np.array([50.0, 50.0])}))  # was TypeError from float()
    with pytest.raises(DataError, match="the movement_\\* arrays do not describe one list of movements"):
        load_npz(_savez(tmp_path, {**a, "movement_t": a["movement_t"].reshape(-1)}))  # was IndexError
    with pytest.raises(DataError, match="the movement_\\* arrays do not describe one list of movements"):
        load_npz(_savez(tmp_path, {**a, "movement_arm": np.array("left")}))  # was TypeError: iteration over a 0-d array


# ----------------------------------------------------------------------------- text recordings
def _cmu_rows(n: int) -> str:
    return "".join(",".join(["0.0"] * 117) + "\n" for _ in range(n))


def test_a_damaged_gzip_recording_is_a_data_error(tmp_path):
    packed = gzip.compress(_cmu_rows(40).encode())
    p = write(tmp_path, "rec.txt.gz", packed[: len(packed) // 2])
    with pytest.raises(DataError, match="cannot be read .*truncated or corrupt"):
        load_source(str(p))  # was EOFError from the format sniffing
    p = write(tmp_path, "rec2.txt.gz", b"\x1f\x8b" + b"\x00" * 40)
    with pytest.raises(DataError, match="cannot be read"):
        load_source(str(p))  # was gzip.BadGzipFile


def test_a_recording_whose_first_line_is_not_utf8_is_named_by_line_and_column(tmp_path):
    p = write(tmp_path, "rec.txt", b"\xbe" + _cmu_rows(40).encode())
    with pytest.raises(DataError, match=r"line 1, column 1: .* is not a number"):
        load_source(str(p))  # was UnicodeDecodeError


@pytest.mark.parametrize("rows", [1, 2])
def test_a_recording_of_one_frame_is_refused(tmp_path, rows):
    """CMU files are halved to 60 Hz, so one or two rows made a one-frame Recording that cannot be played."""
    p = write(tmp_path, "rec.txt", _cmu_rows(rows))
    with pytest.raises(DataError, match=r"only 1 usable frame\(s\); a recording to stream needs at least two"):
        load_source(str(p))


def test_joint_rotations_too_large_for_the_exponential_map_are_refused(tmp_path):
    rows = _cmu_rows(40).splitlines()
    rows[10] = ",".join(["0.0"] * 50 + ["1e200"] + ["0.0"] * 66)  # an arm joint, 11th data row (frame 6 at 60 Hz)
    p = write(tmp_path, "rec.txt", "\n".join(rows) + "\n")
    with pytest.raises(DataError, match=r"data row 11 holds joint rotations too large to be angles \(up to 1e\+200 rad\)"):
        load_source(str(p))  # loaded as a recording with NaN keypoints before
