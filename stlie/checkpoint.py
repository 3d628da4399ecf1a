"""One checkpoint file holds everything needed to use a model.

Weights, model config, motion format (skeleton and layout), normalisation statistics,
a description of the training data, the trained rate/window/horizon and the package
version. ``load_checkpoint`` needs no other argument; loading against the wrong skeleton
or layout fails with a message saying what differs.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from stlie import __version__
from stlie.errors import CheckpointError

FORMAT_VERSION = 1
BUNDLED_DIR = Path(__file__).resolve().parent / "checkpoints"
#: Name -> file of the checkpoints shipped inside the package.
BUNDLED = {"arm_sthrn": "arm_sthrn.pt"}


def save_checkpoint(path: str | os.PathLike, payload: dict[str, Any]) -> None:
    """Write atomically (temp file + rename) so a kill mid-write never leaves a broken file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"format_version": FORMAT_VERSION, "package_version": __version__, **payload}
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)


def resolve(name_or_path: str | os.PathLike) -> Path:
    s = str(name_or_path)
    if s in BUNDLED:
        p = BUNDLED_DIR / BUNDLED[s]
        if not p.is_file():
            raise CheckpointError(f"the bundled checkpoint '{s}' is missing from {BUNDLED_DIR}; reinstall the package or train it: teleop train configs/models/arm_sthrn.yaml")
        return p
    p = Path(s)
    if not p.is_file():
        raise CheckpointError(f"checkpoint {p} does not exist; pass a file written by `teleop train` or a bundled name ({', '.join(BUNDLED)})")
    return p


def load_checkpoint(name_or_path: str | os.PathLike) -> dict[str, Any]:
    path = resolve(name_or_path)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # torch raises many kinds for a corrupt file
        raise CheckpointError(f"{path} is not a readable checkpoint ({type(exc).__name__}: {exc}); retrain or re-download it") from exc
    if not isinstance(payload, dict) or "model_state" not in payload or "format" not in payload:
        raise CheckpointError(f"{path} is not an stlie-teleop model checkpoint (no model_state/format); was it written by `teleop train`?")
    if payload.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path} has checkpoint format {payload.get('format_version')}, this version reads {FORMAT_VERSION}")
    return payload
