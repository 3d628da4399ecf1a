"""Typed config dataclasses loaded from YAML, with errors that name the file and key."""

from __future__ import annotations

import dataclasses
import math
import os
import reprlib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

from stlie.errors import ConfigError

T = TypeVar("T")

def _config_dir() -> Path:
    """``STLIE_CONFIG_DIR``; else the installed package's copy (``stlie/configs``, a wheel); else the checkout's ``configs/``."""
    env = os.environ.get("STLIE_CONFIG_DIR")
    if env:
        return Path(env)
    here = Path(__file__).resolve().parent
    installed, checkout = here / "configs", here.parent / "configs"
    return installed if (installed / "robots").is_dir() else checkout


#: The robot and model configs: shipped inside the package (pyproject maps ``configs/`` to ``stlie.configs``).
CONFIG_DIR = _config_dir()


_short = reprlib.Repr()
_short.maxlevel, _short.maxlist, _short.maxdict, _short.maxstring, _short.maxother = 2, 6, 6, 60, 60


def show(value: Any) -> str:
    """A bounded repr for error messages: a YAML alias bomb (a few lines that expand to millions of
    items) must not turn one error message into gigabytes."""
    return _short.repr(value)


def load_yaml(path: str | os.PathLike) -> dict[str, Any]:
    """Read a YAML mapping, raising :class:`ConfigError` naming the file on any problem."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file {path} does not exist; check the path (configs live in {CONFIG_DIR})")
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise ConfigError(f"config file {path} cannot be read ({exc.strerror or exc}); check its permissions") from exc
    except UnicodeDecodeError as exc:
        line = exc.object[: exc.start].count(b"\n") + 1
        raise ConfigError(f"{path} is not UTF-8 text (byte {exc.object[exc.start]:#04x} on line {line}); "
                          "save it as UTF-8 (it may be a binary file or damaged)") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path} is not valid YAML: {exc}") from exc
    except RecursionError:
        raise ConfigError(f"{path} nests lists or mappings too deeply for the YAML reader; "
                          "a config needs only a few levels: fix or restore the file") from None
    except Exception as exc:  # noqa: BLE001 -- the constructors raise plain errors: 2001-13-45, "!!int x", "!!bool maybe"
        raise ConfigError(f"{path} holds a value YAML cannot convert ({type(exc).__name__}: {exc}); quote it if it "
                          "is text, or write a valid number, date or true/false") from None
    if data is None:
        raise ConfigError(f"{path} is empty; it should hold a YAML mapping of settings")
    if not isinstance(data, dict):
        raise ConfigError(f"{path} must hold a YAML mapping at the top level, not {type(data).__name__}")
    return data


def _coerce(value: Any, tp: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, where)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if errors else f"{where}: bad value {show(value)}")
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping for {tp.__name__}, got {show(value)}")
        return from_dict(tp, value, where)
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {show(value)}")
        inner = args[0] if args else Any
        items = [_coerce(v, inner, f"{where}[{i}]") for i, v in enumerate(value)]
        return items if origin is list else tuple(items)
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping, got {show(value)}")
        vt = args[1] if len(args) == 2 else Any
        odd = [k for k in value if not isinstance(k, str)] if args and args[0] is str else []
        if odd:
            raise ConfigError(f"{where}: key(s) {', '.join(show(k) for k in odd)} are not names; quote them if they are")
        return {k: _coerce(v, vt, f"{where}.{k}") for k, v in value.items()}
    if typing.get_origin(tp) is typing.Literal:
        if value not in args:
            raise ConfigError(f"{where}: {show(value)} is not one of {list(args)}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {show(value)}")
        try:
            number = float(value)
        except OverflowError:  # an integer of hundreds of digits
            raise ConfigError(f"{where}: {show(value)} is too large for a number; check the value") from None
        if not math.isfinite(number):  # NaN passes every range check (comparisons are false) and spreads
            raise ConfigError(f"{where}: {value} is not a finite number; settings must be finite (.nan and .inf are not allowed)")
        return number
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {show(value)}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {show(value)}")
        return value
    if tp is str:
        if not isinstance(value, (str, int, float)) or isinstance(value, bool):
            raise ConfigError(f"{where}: expected text, got {show(value)}")
        return str(value)
    return value


def from_dict(cls: type[T], data: dict[str, Any], where: str = "config") -> T:
    """Build dataclass ``cls`` from ``data``; unknown keys and wrong types are errors."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    odd = [k for k in data if not isinstance(k, str)]
    if odd:  # YAML reads `1:`, `null:` and `true:` as non-text keys, which no setting has
        raise ConfigError(f"{where}: key(s) {', '.join(show(k) for k in odd)} are not names; valid keys are {sorted(fields)}")
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; valid keys are {sorted(fields)}")
    kwargs = {}
    for name, f in fields.items():
        if name in data:
            kwargs[name] = _coerce(data[name], hints[name], f"{where}.{name}")
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:  # type: ignore[misc]
            raise ConfigError(f"{where}: missing required key '{name}'")
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from exc


def load_dataclass(cls: type[T], path: str | os.PathLike) -> T:
    """Load a YAML file into dataclass ``cls``."""
    return from_dict(cls, load_yaml(path), where=str(path))
