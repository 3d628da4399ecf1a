"""Markdown tables and JSON for evaluation results, with the paper's rows beside ours."""

from __future__ import annotations

import json
from pathlib import Path

REFERENCE = Path(__file__).resolve().parents[2] / "../shared/reference/paper_results.json"


def paper_rows(path: Path | None = None) -> dict:
    """Published ST-HRN and zero-velocity rows per action from paper_results.json, or {} if absent."""
    p = path or REFERENCE
    if not p.is_file():
        return {}
    data = json.loads(p.read_text())
    return data.get("h36m", {})


def markdown_table(header: list[str], rows: list[list]) -> str:
    fmt = lambda v: f"{v:.3f}" if isinstance(v, float) else str(v)  # noqa: E731
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)
