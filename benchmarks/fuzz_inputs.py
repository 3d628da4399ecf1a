"""Fuzz the file loaders: mutated YAML configs and data files into the project's loaders.

    python benchmarks/fuzz_inputs.py [--inputs 100000] [--seed 0] [--targets robot_config,...] [--jobs 2]
                                     [--out runs/bench/fuzz_inputs.json]

The contract every loader keeps: an input either loads (and what it returns is usable: see the
checks below) or raises one of the project's own errors (:class:`stlie.errors.TeleopError`:
ConfigError, DataError, PoseError, ...) with a message. Anything else is a finding: another
exception type (KeyError, TypeError, UnicodeDecodeError, zipfile.BadZipFile, RecursionError...),
an empty message, an accepted input whose result breaks the checks, or an input that takes more
than ``--hang-s`` seconds (alarm-based).

Targets (seeds are written here, small and valid; nothing is read from the shared data):

- ``robot_config``: :func:`robots.config.load_robot_config` on mutated copies of configs/robots/*.yaml.
  Accepted: every number finite, the rate positive.
- ``train_config``: :func:`stlie.training.config.load_train_config` on mutated configs/models/*.yaml.
- ``read_table``: :func:`stlie.data.textfile.read_table` on mutated assembly (18 columns, whitespace,
  NaN allowed) and CMU (117 columns, commas) tables, plain and gzipped. Accepted: a 2-D float64
  table with the expected columns and no infinities (nor NaN where not allowed).
- ``source_npz`` / ``source_assembly`` / ``source_cmu``: :func:`stlie.runtime.sources.load_source` on
  mutated operator-motion .npz files, assembly text and CMU text. Accepted: a Recording of at least
  two frames, strictly increasing finite times, finite (N, 6, 3) keypoints.

Mutations: byte level (bit flips, edge bytes, deletions, insertions, truncation, line duplication,
swaps and indentation, invalid UTF-8, gzip damage) and structure level (YAML values set to edge
values, keys dropped, added, renamed or made non-text, lists resized, deep nesting, alias bombs,
tricky scalars such as bad timestamps; table tokens set to NaN/inf/huge/odd numerals, rows and
columns dropped or added; .npz arrays dropped, reshaped, retyped, emptied, filled with edge
values). Prints a table and writes JSON; exits 1 on any finding.
"""

from __future__ import annotations

import argparse
import copy
import datetime
import gzip
import io
import json
import os
import signal
import sys
import tempfile
import time
import traceback
import warnings
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from stlie.errors import TeleopError  # noqa: E402

TARGETS = ("robot_config", "train_config", "read_table", "source_npz", "source_assembly", "source_cmu")

# ----------------------------------------------------------------------------- byte mutations
_EDGE_BYTES = b"\x00\xff\x7f\x80\t\n\r :-[]{}#&*!|>'\",.%@`?"
_BAD_UTF8 = (b"\xff\xfe", b"\xc3\x28", b"\xe2\x82", b"\xed\xa0\x80", b"\xf0\x28\x8c\x28", b"\x80")


def mutate_bytes(r: np.random.Generator, data: bytes, ops: Counter) -> bytes:
    """One to three generic byte-level mutations."""
    b = bytearray(data)
    for _ in range(int(r.integers(1, 4))):
        op = ("flip", "edge", "delete", "insert", "dup_line", "drop_line", "swap_lines", "truncate", "indent",
              "bad_utf8", "random")[int(r.integers(11))]
        ops[f"bytes.{op}"] += 1
        if op == "random":
            return r.bytes(int(r.integers(0, 600)))
        if not b and op not in ("insert", "bad_utf8"):
            continue
        lines = bytes(b).split(b"\n")
        if op == "flip":
            for _ in range(int(r.integers(1, 8))):
                b[int(r.integers(len(b)))] ^= 1 << int(r.integers(8))
        elif op == "edge":
            for _ in range(int(r.integers(1, 5))):
                b[int(r.integers(len(b)))] = _EDGE_BYTES[int(r.integers(len(_EDGE_BYTES)))]
        elif op == "delete":
            i = int(r.integers(len(b)))
            del b[i:i + int(r.integers(1, 40))]
        elif op == "insert":
            i = int(r.integers(len(b) + 1))
            b[i:i] = r.bytes(int(r.integers(1, 20))) if r.random() < 0.5 else bytes(
                _EDGE_BYTES[int(k)] for k in r.integers(len(_EDGE_BYTES), size=int(r.integers(1, 6))))
        elif op in ("dup_line", "drop_line", "swap_lines", "indent"):
            i, j = int(r.integers(len(lines))), int(r.integers(len(lines)))
            if op == "dup_line":
                lines.insert(i, lines[j])
            elif op == "drop_line":
                del lines[i]
            elif op == "swap_lines":
                lines[i], lines[j] = lines[j], lines[i]
            else:
                lines[i] = (b" " * int(r.integers(1, 5)) + lines[i]) if r.random() < 0.6 else (
                    b"\t" + lines[i] if r.random() < 0.5 else lines[i].lstrip())
            b = bytearray(b"\n".join(lines))
        elif op == "truncate":
            b = b[: int(r.integers(len(b)))]
        elif op == "bad_utf8":
            i = int(r.integers(len(b) + 1))
            b[i:i] = _BAD_UTF8[int(r.integers(len(_BAD_UTF8)))]
    return bytes(b)


# ----------------------------------------------------------------------------- YAML mutations
_EDGE_VALUES = [None, True, False, 0, -1, 1, 3, 2**31, 2**64, -(2**63), 10**30, 0.0, -0.0, 1e-300, 1e300,
                float("nan"), float("inf"), float("-inf"), "", "x", "nan", "1e3", "none", [], {}, [None], [0.0] * 7,
                list(range(60)), {"a": 1}, {1: 2}, [[1, 2]], datetime.date(2020, 1, 1), b"\x00\xff", "\u0661\u0662",
                "a" * 300]
#: Scalars written into the text as they are: resolver edge cases and tags the safe loader must refuse.
_YAML_TOKENS = ["2001-13-45", "2001-02-30", "2001-12-14 25:61:61", "2001-12-14t21:59:43.10-99:00", ".nan", ".inf",
                "-.inf", "0x", "0o9", "0b102", "1_000", "0x_1", "~", "null", "yes", "no", "on", "=", "<<: *nope",
                "!!binary abc*", "!!binary", "!!python/object:os.system ls", "!!python/name:os.system",
                "!!int x", "!!float x", "!!bool maybe", "!!null x", "!!timestamp 2001-13-45", "!!set {a, b}",
                "!!omap [a, b]", "!!pairs [[a]]", "!!str", "!!map [1]", "!!seq {a: 1}", "*undefined", "&a", "[", "{",
                "]", "}", "\"unterminated", "'also", "|", ">", "? ", "- - -", "1e999", "-1e999",
                "99999999999999999999999999999", "0.0.0", "+", "-", ".", "1e", "!!merge <<", "{<<: [1]}",
                "[1, 2, [3, [4, [5]]]]", "{a: {b: {c: }}}", "\"\\x00\\uD800\"", "!<tag:yaml.org,2002:int> 1",
                "%YAML 1.1", "---", "...", "@reserved", "`reserved"]


def _paths(obj, prefix=()) -> list[tuple]:
    """Every key/index path inside a parsed YAML document."""
    out = [prefix]
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += _paths(v, prefix + (i,))
    return out


def _get(obj, path):
    for p in path:
        obj = obj[p]
    return obj


def mutate_yaml_tree(r: np.random.Generator, doc: dict, ops: Counter) -> bytes:
    """Structure-level: change the parsed document, then dump it (valid YAML, wrong contents)."""
    doc = copy.deepcopy(doc)
    for _ in range(int(r.integers(1, 4))):
        paths = [p for p in _paths(doc) if p]
        if not paths:
            break
        path = paths[int(r.integers(len(paths)))]
        parent, key = _get(doc, path[:-1]), path[-1]
        op = ("edge", "edge", "delete", "add", "rename", "nonstr_key", "resize", "nest", "swap", "retype")[int(r.integers(10))]
        ops[f"tree.{op}"] += 1
        value = parent[key]
        if op == "edge":
            parent[key] = copy.deepcopy(_EDGE_VALUES[int(r.integers(len(_EDGE_VALUES)))])
        elif op == "delete":
            del parent[key]
        elif op == "add" and isinstance(parent, dict):
            parent[f"unknown_{int(r.integers(100))}"] = copy.deepcopy(_EDGE_VALUES[int(r.integers(len(_EDGE_VALUES)))])
        elif op == "rename" and isinstance(parent, dict) and isinstance(key, str):
            parent[key[:-1] + key[-1].upper() if key else "x"] = parent.pop(key)
        elif op == "nonstr_key" and isinstance(parent, dict):
            parent[[1, None, True, 2.5, -3][int(r.integers(5))]] = parent.pop(key)
        elif op == "resize" and isinstance(value, list):
            if value and r.random() < 0.5:
                del value[int(r.integers(len(value))):]
            else:
                value += [copy.deepcopy(value[-1]) if value else 0.0] * int(r.integers(1, 4))
        elif op == "nest":
            parent[key] = [value] if r.random() < 0.5 else {"value": value}
        elif op == "swap":
            other = paths[int(r.integers(len(paths)))]
            try:
                o_parent = _get(doc, other[:-1])
                parent[key], o_parent[other[-1]] = o_parent[other[-1]], value
            except (KeyError, IndexError, TypeError):
                pass
        elif op == "retype":
            parent[key] = str(value) if not isinstance(value, str) else (len(value) if r.random() < 0.5 else [value])
    return yaml.safe_dump(doc, sort_keys=False, allow_unicode=r.random() < 0.5).encode("utf-8", errors="surrogatepass")


def mutate_yaml_text(r: np.random.Generator, text: bytes, ops: Counter) -> bytes:
    """Text-level YAML: tricky scalars in place of values, deep nesting, alias bombs."""
    lines = text.split(b"\n")
    # deep nesting is rare: each one costs the YAML reader a quarter of a second
    op = "deep" if r.random() < 0.03 else ("token", "token", "new_key", "alias_bomb", "duplicate_key")[int(r.integers(5))]
    ops[f"text.{op}"] += 1
    keyed = [i for i, ln in enumerate(lines) if b":" in ln and not ln.lstrip().startswith(b"#")]
    if not keyed:
        return text
    i = keyed[int(r.integers(len(keyed)))]
    head = lines[i].split(b":", 1)[0]
    token = _YAML_TOKENS[int(r.integers(len(_YAML_TOKENS)))].encode()
    if op == "token":
        lines[i] = head + b": " + token
    elif op == "new_key":
        lines.insert(i, head[: len(head) - len(head.lstrip())] + b"fuzz_key: " + token)
    elif op == "deep":  # the YAML composer recurses once per level (Python's limit: ~250 levels)
        depth = int(r.choice([50, 300, 1500]))
        lines[i] = head + b": " + b"[" * depth + b"]" * depth
    elif op == "alias_bomb":  # each level refers to the last ten times: 10**levels leaves, a few lines of text
        levels = int(r.integers(3, 8))
        defs = [b"&b0 [x, x, x, x, x, x, x, x, x, x]"] + [
            b"&b%d [" % k + b", ".join([b"*b%d" % (k - 1)] * 10) + b"]" for k in range(1, levels + 1)]
        # anchors on a top-level key the document sets again later (the last one wins), the bomb on another
        top = [k for k in keyed if not lines[k].startswith((b" ", b"\t", b"-"))]
        if not top:
            return text
        holder = lines[top[0]].split(b":", 1)[0]
        target = lines[top[int(r.integers(len(top)))]].split(b":", 1)[0]
        lines = [holder + b": [" + b", ".join(defs) + b"]"] + lines + [target + b": *b%d" % levels]
    elif op == "duplicate_key":
        lines.insert(i + 1, lines[i])
    return b"\n".join(lines)


def mutate_yaml(r: np.random.Generator, seed: "Seed", ops: Counter) -> bytes:
    x = r.random()
    if x < 0.4:
        return mutate_yaml_tree(r, seed.doc, ops)
    if x < 0.7:
        return mutate_yaml_text(r, seed.data, ops)
    return mutate_bytes(r, seed.data, ops)


# ----------------------------------------------------------------------------- table mutations
_TABLE_TOKENS = [b"nan", b"NaN", b"-nan", b"inf", b"-inf", b"Infinity", b"1e308", b"1e309", b"-1e309", b"1e-320",
                 b"-0", b"", b"1,2", b"0x1f", b"1_0", b"\xd9\xa1", b"+", b"-", b"e5", b"1e", b"--1", b".", b"1.2.3",
                 b"9" * 400, b"\x00", b" ", b"\t", b"1d5", b"0b1", b"True", b"(1+2j)"]


def mutate_table(r: np.random.Generator, data: bytes, delimiter: bytes | None, ops: Counter) -> bytes:
    """Table-aware: tokens set to edge values, rows and columns dropped or added, line endings changed."""
    lines = data.split(b"\n")
    rows = [i for i, ln in enumerate(lines) if ln.strip()]
    split = (lambda ln: ln.split(delimiter)) if delimiter else (lambda ln: ln.split())
    join = (lambda toks: delimiter.join(toks)) if delimiter else (lambda toks: b" ".join(toks))
    for _ in range(int(r.integers(1, 4))):
        op = ("token", "token", "drop_col", "add_col", "drop_rows", "keep_rows", "crlf", "bom", "delim", "blank")[int(r.integers(10))]
        ops[f"table.{op}"] += 1
        if not rows:
            break
        i = rows[int(r.integers(len(rows)))]
        toks = split(lines[i])
        if op == "token" and toks:
            toks[int(r.integers(len(toks)))] = _TABLE_TOKENS[int(r.integers(len(_TABLE_TOKENS)))]
            lines[i] = join(toks)
        elif op == "drop_col" and toks:
            del toks[int(r.integers(len(toks)))]
            lines[i] = join(toks)
        elif op == "add_col":
            toks.insert(int(r.integers(len(toks) + 1)), b"0.5")
            lines[i] = join(toks)
        elif op == "drop_rows":
            keep = set(rows[: int(r.integers(len(rows)))])
            lines = [ln for k, ln in enumerate(lines) if k in keep]
            rows = [k for k in range(len(lines)) if lines[k].strip()]
        elif op == "keep_rows":  # one, two or three frames: too short to be a recording
            n = int(r.integers(1, 4))
            lines = [lines[k] for k in rows[:n]]
            rows = list(range(len(lines)))
        elif op == "crlf":
            lines = [ln + b"\r" for ln in lines]
        elif op == "bom":
            lines[0] = b"\xef\xbb\xbf" + lines[0]
        elif op == "delim":
            lines[i] = lines[i].replace(delimiter or b" ", b"\t" if r.random() < 0.5 else b";")
        elif op == "blank":
            lines.insert(i, b"   ")
    return b"\n".join(lines)


def mutate_text_file(r: np.random.Generator, seed: "Seed", ops: Counter) -> tuple[bytes, bool]:
    """(bytes, gzipped) for a numeric table seed; a gzipped file may also be damaged after compression."""
    x = r.random()
    plain = mutate_table(r, seed.data, seed.delimiter, ops) if x < 0.6 else (
        mutate_bytes(r, seed.data, ops) if x < 0.85 else seed.data)
    if r.random() < 0.6:
        return plain, False
    packed = bytearray(gzip.compress(plain, mtime=0))
    if x >= 0.85 or r.random() < 0.3:  # damage the stream, not the text
        ops["gzip.damage"] += 1
        kind = int(r.integers(3))
        if kind == 0:
            packed = packed[: int(r.integers(len(packed)))]
        elif kind == 1:
            for _ in range(int(r.integers(1, 4))):
                packed[int(r.integers(len(packed)))] ^= 1 << int(r.integers(8))
        else:
            packed += r.bytes(int(r.integers(1, 30)))
    return bytes(packed), True


# ----------------------------------------------------------------------------- npz mutations
def _edge_array(r: np.random.Generator, like: np.ndarray) -> np.ndarray:
    choice = int(r.integers(12))
    if choice == 0:
        return np.zeros((0,) + like.shape[1:], like.dtype) if like.ndim else np.zeros(0)
    if choice == 1:
        return like.reshape(-1) if like.size else like
    if choice == 2:
        return like.T.copy() if like.ndim > 1 else like[..., None]
    if choice == 3:
        return like[:1].copy() if like.ndim else like
    if choice == 4:
        return like.astype(str) if like.dtype.kind in "fiu" else np.zeros(like.shape)
    if choice == 5:
        return like.astype(np.int8) if like.dtype.kind in "fiu" else like
    if choice == 6:
        return like.astype(np.complex128) if like.dtype.kind in "fiu" else like
    if choice == 7:
        return np.array([True, False])
    if choice == 8:
        return np.array("text")
    if choice == 9:
        return np.array(float(r.choice([np.nan, np.inf, -np.inf, 0.0, -1.0, 1e308])))
    if choice == 10:
        return np.concatenate([like, like]) if like.ndim else np.array([like, like])
    return like[::-1].copy() if like.ndim else like


def mutate_npz(r: np.random.Generator, seed: "Seed", ops: Counter) -> bytes:
    if r.random() < 0.2:  # damage the zip container itself
        ops["npz.bytes"] += 1
        b = bytearray(seed.data)
        kind = int(r.integers(4))
        if kind == 0:
            b = b[: int(r.integers(len(b)))]
        elif kind == 1:
            for _ in range(int(r.integers(1, 6))):
                b[int(r.integers(len(b)))] ^= 1 << int(r.integers(8))
        elif kind == 2:
            b[int(r.integers(len(b)))] = int(r.integers(256))
        else:
            return mutate_bytes(r, bytes(b), ops)
        return bytes(b)
    arrays = {k: v.copy() for k, v in seed.arrays.items()}
    for _ in range(int(r.integers(1, 4))):
        key = sorted(arrays)[int(r.integers(len(arrays)))] if arrays else None
        op = ("drop", "edge", "values", "values", "times", "extra", "rename")[int(r.integers(7))]
        ops[f"npz.{op}"] += 1
        if key is None:
            break
        a = arrays[key]
        if op == "drop":
            del arrays[key]
        elif op == "edge":
            arrays[key] = _edge_array(r, a)
        elif op == "values" and a.dtype.kind == "f" and a.size:
            flat = a.reshape(-1)
            idx = r.integers(a.size, size=int(r.integers(1, 4)))
            flat[idx] = r.choice([np.nan, np.inf, -np.inf, 1e308, -1e308, 0.0, 1e-310], size=len(idx))
        elif op == "times" and "times" in arrays and arrays["times"].size > 2:
            t = arrays["times"].astype(float, copy=True)
            k = int(r.integers(1, t.size))
            t[k] = t[k - 1] if r.random() < 0.5 else t[0] - 1.0  # repeated or backwards
            arrays["times"] = t
        elif op == "extra":
            arrays[f"extra_{int(r.integers(10))}"] = _edge_array(r, a)
        elif op == "rename":
            arrays[key.upper()] = arrays.pop(key)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


# ----------------------------------------------------------------------------- seeds
@dataclass
class Seed:
    name: str
    data: bytes
    doc: dict | None = None  #: YAML: the parsed document
    delimiter: bytes | None = None  #: tables
    columns: int = 0
    allow_nan: bool = False
    arrays: dict[str, np.ndarray] = field(default_factory=dict)  #: npz


def _yaml_seeds(folder: Path) -> list[Seed]:
    return [Seed(p.name, p.read_bytes(), doc=yaml.safe_load(p.read_text())) for p in sorted(folder.glob("*.yaml"))]


def _motion(seconds: float, rate_hz: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    from stlie.data.generated_motion import generate

    m = generate(seconds, rate_hz=rate_hz, seed=seed)
    return m.times - m.times[0], m.keypoints[:, :6]


def assembly_seed(frames: int = 45, seed: int = 3) -> bytes:
    """An 18-column assembly table: generated arm motion in the camera frame (y down, z forward), file order."""
    from stlie import lie
    from stlie.data import assembly

    _, kp = _motion(frames / 30.0 + 0.1, 30.0, seed)
    kp = kp[:frames]
    up = np.asarray(assembly.UP_AXIS_CAMERA, dtype=float)
    rot = lie.exp(lie.min_rotation(up, np.array([0.0, 0.0, 1.0])))  # camera -> z-up, as stlie.skeleton.to_z_up
    cam = kp @ rot + np.array([0.0, 0.0, 1.2])  # the inverse rotation, then in front of the camera
    order = [assembly.ARM_KEYPOINTS.index(k) for k in assembly.FILE_KEYPOINTS]
    table = cam[:, order].reshape(frames, 18)
    return "".join(" ".join(f"{v:.6f}" for v in row) + "\n" for row in table).encode()


def cmu_seed(frames: int = 30, seed: int = 4) -> bytes:
    """A 117-column CMU expmap table: small smooth joint rotations."""
    r = np.random.default_rng(seed)
    t = np.arange(frames)[:, None] / 120.0
    table = 0.2 * np.sin(2 * np.pi * r.uniform(0.2, 1.0, 117) * t + r.uniform(0, 6, 117)) * (r.random(117) < 0.5)
    table[:, :3] = 0.0
    return "".join(",".join(f"{v:.6f}" for v in row) + "\n" for row in table).encode()


def npz_seed(seconds: float = 1.0, seed: int = 5) -> tuple[bytes, dict[str, np.ndarray]]:
    from stlie.data.generated_motion import generate, save_npz

    with tempfile.TemporaryDirectory() as tmp:
        path = save_npz(generate(seconds, seed=seed), Path(tmp) / "seed.npz")
        data = path.read_bytes()
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    return data, arrays


# ----------------------------------------------------------------------------- checks of accepted results
def check_robot_config(cfg) -> None:
    numbers = list(cfg.lower_limits) + list(cfg.upper_limits) + list(cfg.home) + [cfg.control_rate_hz, cfg.actuation_lead_s]
    s, rt = cfg.safety, cfg.retarget
    numbers += list(s.max_velocity) + list(s.max_acceleration) + [s.max_step, s.hold_after_s, s.stop_after_s, s.startup_speed]
    numbers += list(rt.workspace_center) + list(rt.workspace_min) + list(rt.workspace_max) + list(rt.neutral_offset) + [rt.workspace_scale]
    assert all(np.isfinite(float(v)) for v in numbers), "a non-finite number was accepted"
    assert cfg.control_rate_hz > 0


def check_table(table: np.ndarray, seed: Seed) -> None:
    assert isinstance(table, np.ndarray) and table.dtype == np.float64 and table.ndim == 2, (type(table), getattr(table, "shape", None))
    assert table.shape[1] == seed.columns and len(table) >= 1, table.shape
    assert not np.isinf(table).any(), "infinite values accepted"
    assert seed.allow_nan or not np.isnan(table).any(), "NaN accepted where the dataset must not hold it"


def check_recording(rec) -> None:
    t, kp = np.asarray(rec.times), np.asarray(rec.keypoints)
    assert t.ndim == 1 and len(t) >= 2, f"{len(t)} frame(s): a recording needs two to be played"
    assert kp.shape == (len(t), 6, 3), kp.shape
    assert np.all(np.isfinite(t)) and np.all(np.diff(t) > 0), "times not finite and strictly increasing"
    assert np.all(np.isfinite(kp)), "non-finite keypoints accepted"
    rec.at(float(t[len(t) // 2]))  # the session samples it like this


# ----------------------------------------------------------------------------- the harness
class Hang(Exception):
    pass


def _alarm(signum, frame):
    raise Hang()


@dataclass
class Target:
    name: str
    seeds: list[Seed]
    mutate: Callable[[np.random.Generator, Seed, Counter], tuple[bytes, str]]  #: -> (file bytes, file name)
    load: Callable[[Path, Seed], object]
    check: Callable[[object, Seed], None]


def _where(exc: BaseException) -> str:
    """The innermost frame of this repository where the exception passed (the place to fix)."""
    frames = [f for f in traceback.extract_tb(exc.__traceback__) if str(REPO) in f.filename and "benchmarks" not in f.filename]
    f = frames[-1] if frames else (traceback.extract_tb(exc.__traceback__) or [None])[-1]
    return f"{Path(f.filename).relative_to(REPO) if str(REPO) in f.filename else Path(f.filename).name}:{f.lineno}" if f else "?"


def make_targets() -> dict[str, Target]:
    from robots.config import load_robot_config
    from stlie.data.textfile import read_table
    from stlie.runtime.sources import load_source
    from stlie.training.config import load_train_config

    robots = _yaml_seeds(REPO / "configs" / "robots")
    models = _yaml_seeds(REPO / "configs" / "models")
    asm = Seed("assembly.txt", assembly_seed(), delimiter=None, columns=18, allow_nan=True)
    cmu = Seed("cmu.txt", cmu_seed(), delimiter=b",", columns=117)
    npz_bytes, npz_arrays = npz_seed()
    npz = Seed("motion.npz", npz_bytes, arrays=npz_arrays)

    def yaml_mut(r, seed, ops):
        return mutate_yaml(r, seed, ops), "config.yaml"

    def table_mut(r, seed, ops):
        data, gz = mutate_text_file(r, seed, ops)
        return data, "table.txt.gz" if gz else "table.txt"

    def npz_mut(r, seed, ops):
        return mutate_npz(r, seed, ops), "motion.npz"

    return {
        "robot_config": Target("robot_config", robots, yaml_mut, lambda p, s: load_robot_config(str(p)),
                               lambda cfg, s: check_robot_config(cfg)),
        "train_config": Target("train_config", models, yaml_mut, lambda p, s: load_train_config(str(p)), lambda c, s: None),
        "read_table": Target("read_table", [asm, cmu], table_mut,
                             lambda p, s: read_table(p, s.columns, None if s.delimiter is None else s.delimiter.decode(),
                                                     allow_nan=s.allow_nan, cache=False), check_table),
        "source_npz": Target("source_npz", [npz], npz_mut, lambda p, s: load_source(str(p)), lambda rec, s: check_recording(rec)),
        "source_assembly": Target("source_assembly", [asm], table_mut, lambda p, s: load_source(str(p)),
                                  lambda rec, s: check_recording(rec)),
        "source_cmu": Target("source_cmu", [cmu], table_mut, lambda p, s: load_source(str(p)), lambda rec, s: check_recording(rec)),
    }


def fuzz_target(target: Target, n: int, seed: int = 0, hang_s: float = 5.0, workdir: Path | None = None,
                keep_findings: Path | None = None) -> dict:
    """``n`` mutated inputs into one loader; counts of accepted, rejected (by error class) and findings."""
    r = np.random.default_rng(seed)
    ops: Counter = Counter()
    rejected: Counter = Counter()
    findings: dict[str, dict] = {}  # signature -> first example and count
    accepted = 0
    slowest = 0.0
    old = signal.signal(signal.SIGALRM, _alarm)
    own_tmp = tempfile.TemporaryDirectory() if workdir is None else None
    folder = Path(own_tmp.name) if own_tmp else workdir
    t0 = time.perf_counter()
    try:
        # the seeds themselves must load: a fuzz from seeds that fail tests nothing behind the first check
        for s in target.seeds:
            p = folder / ("seed_" + s.name)
            p.write_bytes(s.data)
            target.check(target.load(p, s), s)
        for k in range(n):
            s = target.seeds[int(r.integers(len(target.seeds)))]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # casting NaN to int8 and the like, on purpose
                data, fname = target.mutate(r, s, ops)
            path = folder / fname
            path.write_bytes(data)
            signature = message = None
            start = time.perf_counter()
            signal.setitimer(signal.ITIMER_REAL, hang_s)
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    result = target.load(path, s)
                signal.setitimer(signal.ITIMER_REAL, 0)
                try:
                    target.check(result, s)
                    accepted += 1
                except AssertionError as exc:
                    signature = f"accepted but unusable: {exc}"
            except Hang:
                signature = f"no answer within {hang_s:g} s"
            except TeleopError as exc:
                signal.setitimer(signal.ITIMER_REAL, 0)
                if str(exc).strip():
                    rejected[type(exc).__name__] += 1
                else:
                    signature = f"{type(exc).__name__} without a message at {_where(exc)}"
            except BaseException as exc:  # noqa: BLE001 -- the failures this fuzz looks for (KeyboardInterrupt aside)
                signal.setitimer(signal.ITIMER_REAL, 0)
                if isinstance(exc, KeyboardInterrupt):
                    raise
                signature = f"{type(exc).__name__} at {_where(exc)}"
                message = f"{type(exc).__name__}: {str(exc)[:200]}"
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0)
            slowest = max(slowest, time.perf_counter() - start)
            if signature is not None:
                f = findings.setdefault(signature, {"count": 0, "input": k, "seed": s.name, "file": fname,
                                                    "example": message or signature,
                                                    "head": data[:120].decode("latin-1")})
                f["count"] += 1
                if keep_findings is not None and f["count"] == 1:
                    keep_findings.mkdir(parents=True, exist_ok=True)
                    (keep_findings / f"{target.name}-{k}-{fname}").write_bytes(data)
    finally:
        signal.signal(signal.SIGALRM, old)
        if own_tmp:
            own_tmp.cleanup()
    dt = time.perf_counter() - t0
    crashes = sum(f["count"] for f in findings.values())
    return {"inputs": n, "accepted": accepted, "rejected": sum(rejected.values()), "crashes": crashes,
            "rejected_by_error": dict(rejected.most_common()), "findings": findings, "seeds": [s.name for s in target.seeds],
            "mutations": dict(ops.most_common()), "slowest_input_s": slowest, "seconds": dt, "inputs_per_s": n / dt}


def _fuzz_one(job: tuple) -> tuple[str, dict]:
    name, n, seed, hang_s, keep_findings = job
    return name, run(n, seed, (name,), hang_s, keep_findings)[name]


def run(n: int, seed: int = 0, targets=TARGETS, hang_s: float = 5.0, keep_findings: Path | None = None,
        jobs: int = 1) -> dict:
    """Fuzz each target with ``n`` inputs (target i from seed ``seed + i``); ``jobs`` > 1 runs targets in
    that many processes, with the same inputs and results as one."""
    unknown = sorted(set(targets) - set(TARGETS))
    if unknown:
        raise SystemExit(f"unknown target(s) {unknown}; choose from {', '.join(TARGETS)}")
    if jobs > 1 and len(targets) > 1:
        import multiprocessing as mp

        work = [(name, n, seed, hang_s, keep_findings) for name in targets]
        with mp.get_context("spawn").Pool(min(jobs, len(work))) as pool:
            done = dict(pool.imap_unordered(_fuzz_one, work))
        return {name: done[name] for name in targets}
    before = os.environ.get("STLIE_CACHE")
    os.environ["STLIE_CACHE"] = "off"  # read_table would cache a parsed copy of every mutated file
    try:
        all_targets = make_targets()
        # a target's inputs depend on its own seed only, not on which other targets run
        return {name: fuzz_target(all_targets[name], n, seed + TARGETS.index(name), hang_s, keep_findings=keep_findings)
                for name in targets}
    finally:
        if before is None:
            del os.environ["STLIE_CACHE"]
        else:
            os.environ["STLIE_CACHE"] = before


def table(results: dict) -> str:
    lines = [f"{'target':16s} {'inputs':>8s} {'accepted':>9s} {'rejected':>9s} {'crashes':>8s} {'inputs/s':>9s}  rejected by error"]
    for name, r in results.items():
        lines.append(f"{name:16s} {r['inputs']:8d} {r['accepted']:9d} {r['rejected']:9d} {r['crashes']:8d} {r['inputs_per_s']:9.0f}  "
                     + ", ".join(f"{k} {v}" for k, v in r["rejected_by_error"].items()))
    for name, r in results.items():
        for sig, f in r["findings"].items():
            lines.append(f"FINDING {name}: {sig} ({f['count']}x; first: input {f['input']} from {f['seed']}: {f['example']})")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--inputs", type=int, default=100_000, help="mutated inputs per target")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--targets", default=",".join(TARGETS), help=f"comma-separated subset of {', '.join(TARGETS)}")
    ap.add_argument("--hang-s", type=float, default=5.0, help="an input taking longer than this is a finding")
    ap.add_argument("--out", default="runs/bench/fuzz_inputs.json")
    ap.add_argument("--keep-findings", default=None, help="folder to write the first input of each finding to")
    ap.add_argument("--jobs", type=int, default=1, help="targets fuzzed in parallel processes (same inputs and results)")
    args = ap.parse_args()
    targets = [t.strip() for t in args.targets.split(",") if t.strip()]
    results = run(args.inputs, args.seed, targets, args.hang_s, Path(args.keep_findings) if args.keep_findings else None, args.jobs)
    print(table(results))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2, default=str))
    print(f"wrote {out}")
    if any(r["crashes"] for r in results.values()):
        sys.exit(1)


if __name__ == "__main__":
    main()
