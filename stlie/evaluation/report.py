"""Markdown tables and JSON for evaluation results, with the paper's rows beside ours."""

from __future__ import annotations

import json
from pathlib import Path

def reference_file() -> Path | None:
    """``paper_results.json`` beside the data folder (``<data root>/../reference``), if present."""
    from stlie.data.paths import find_data_root

    try:
        p = find_data_root(None).parent / "reference" / "paper_results.json"
    except Exception:
        return None
    return p if p.is_file() else None


def paper_rows(path: Path | None = None) -> dict:
    """Published ST-HRN and zero-velocity rows per action from paper_results.json, or {} if absent."""
    p = path or reference_file()
    if p is None:
        return {}
    if not p.is_file():
        return {}
    data = json.loads(p.read_text())
    return data.get("h36m", {})


def markdown_table(header: list[str], rows: list[list]) -> str:
    fmt = lambda v: f"{v:.3f}" if isinstance(v, float) else str(v)  # noqa: E731
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)
