"""Evaluate predictors and write a Markdown table and JSON.

Examples::

    teleop eval --protocol h36m --checkpoint runs/h36m_paper/best.pt --out results/h36m
    teleop eval --protocol h36m --metric paper-compat --checkpoint runs/h36m_paper/best.pt
    teleop eval --protocol arm --checkpoint arm_sthrn --out results/arm
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

STRIDE = 5  #: frames between the arm protocol's windows


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--protocol", choices=["h36m", "arm"], default="arm",
                   help="h36m: the standard S5 windows (angle error); arm: held-out arm sequences (mm)")
    p.add_argument("--metric", choices=["euler", "paper-compat", "both"], default="euler",
                   help="h36m only: euler = every frame in Euler angles (correct); paper-compat = the official code's metric")
    p.add_argument("--checkpoint", action="append", default=[],
                   help="checkpoint (file or bundled name) for the learned method of its kind; repeat for several; "
                        "learned methods without one use their bundled model (arm protocol)")
    p.add_argument("--methods", default="none,constant_velocity,damped_velocity,sthrn,dctmlp", help="comma-separated methods (see teleop run --help)")
    p.add_argument("--no-raw", action="store_true", help="skip the learned models' rows without their shrinkage toward holding")
    p.add_argument("--cross-fit", action="store_true",
                   help="arm protocol: also score each learned model with its shrinkage refitted on the other half of the "
                        "validation recordings (two folds by recording), never on the windows it is scored on")
    p.add_argument("--data", help="recorded-motion folder (default: $STLIE_DATA or ../shared/data)")
    p.add_argument("--config", default="configs/models/arm_sthrn.yaml", help="arm protocol: the training config whose validation split to use")
    p.add_argument("--out", help="write <out>.md and <out>.json")


def _checkpoints_by_kind(paths: list[str]) -> dict[str, str]:
    from stlie.checkpoint import load_checkpoint

    return {load_checkpoint(p).get("model_kind", "sthrn"): p for p in paths}


def _methods(args, fmt: str):
    """Predictors for --methods; each learned one with and (unless --no-raw) without its shrinkage."""
    from stlie.models.registry import METHODS, make_predictor, parse_methods

    by_kind = _checkpoints_by_kind(args.checkpoint)
    out = []
    for m in parse_methods(args.methods, allow_truth=False):
        spec = METHODS[m]
        ck = by_kind.get(spec.kind) if spec.learned else None
        if spec.learned and ck is None and fmt != "arm_lie":
            continue  # the bundled models are arm models
        p = make_predictor(m, fmt, checkpoint=ck)
        out.append(p)
        if spec.learned and getattr(p, "shrinkage", None) is not None and not args.no_raw:
            out.append(p.without_shrinkage())
    return out


def _h36m(args, root) -> tuple[str, dict]:
    from stlie.evaluation import h36m
    from stlie.evaluation.report import markdown_table, paper_rows

    metrics = ["euler", "paper-compat"] if args.metric == "both" else [args.metric]
    paper = paper_rows()
    md, js = [], {"protocol": "h36m S5 SRNN windows (8 per action, seed 1234567890)", "horizons_ms": list(h36m.HORIZONS_MS), "results": {}}
    preds = _methods(args, "h36m_expmap")
    for metric in metrics:
        label = "Euler angle error (rad), every frame converted" if metric == "euler" else \
            "PAPER-COMPAT metric (official code: only the last frame in Euler angles; not a true angle error)"
        results = {p.name: h36m.evaluate(p, root, metric) for p in preds}
        header = ["action", "method"] + [f"{h} ms" for h in h36m.HORIZONS_MS]
        rows = []
        actions = list(next(iter(results.values())).per_action)
        for a in actions + ["average"]:
            for name, r in results.items():
                vals = r.average if a == "average" else r.per_action[a]
                rows.append([a, name] + [float(v) for v in vals])
            if a in paper:
                for key, label_row in (("sthrn", "paper ST-HRN (paper-compat)"), ("zero_velocity", "paper zero-velocity")):
                    if key in paper[a]:
                        rows.append([a, label_row] + [float(paper[a][key].get(str(h), float("nan"))) for h in h36m.HORIZONS_MS])
        md.append(f"### {label}\n\n" + markdown_table(header, rows))
        js["results"][metric] = {n: {"per_action": r.per_action, "average": r.average, "missing_actions": r.missing} for n, r in results.items()}
    return "\n\n".join(md), js


def _arm(args, root) -> tuple[str, dict]:
    from stlie.evaluation import arm
    from stlie.evaluation.report import markdown_table
    from stlie.training.config import load_train_config
    from stlie.training.sequences import validation_by_source

    cfg = load_train_config(args.config)
    sources = validation_by_source(root, cfg.data, 51)
    header = ["source", "method"] + [f"{h} ms" for h in arm.HORIZONS_MS]
    rows, js = [], {"protocol": "arm validation split, wrist position RMS error (mm), stride 5", "results": {}}
    preds = _methods(args, "arm_lie")
    # every method on the same windows: as long as the longest-reading model needs (each reads its own tail of it)
    observed = max([25] + [p.min_window for p in preds if hasattr(p, "min_window")])
    crossed = {}
    if args.cross_fit:
        from stlie.training.sequences import validation_takes

        takes = validation_takes(root, cfg.data, 51)
        crossed = {p.name: cross_fitted(p, takes, cfg.data.rate_hz, observed)
                   for p in preds if getattr(p, "shrinkage", None) is not None}
    for source, seqs in sources.items():
        for p in preds:
            r = arm.evaluate(p, seqs, cfg.data.rate_hz, observed=observed, stride=STRIDE)
            rows.append([source, p.name] + r.wrist_rms_mm)
            js["results"].setdefault(source, {})[p.name] = {"wrist_rms_mm": r.wrist_rms_mm, "wrist_mean_mm": r.wrist_mm, "windows": r.windows}
            if p.name in crossed and source in crossed[p.name]:
                rms, n = crossed[p.name][source]
                rows.append([source, f"{p.name}_crossfit"] + rms)
                js["results"][source][f"{p.name}_crossfit"] = {"wrist_rms_mm": rms, "windows": n}
    return "### Wrist position RMS error (mm) on the held-out arm sequences\n\n" + markdown_table(header, rows), js


def cross_fitted(p, takes: dict, rate_hz: float, observed: int) -> dict[str, tuple[list[float], int]]:
    """Wrist RMS (mm) per horizon and windows, per source, of learned predictor ``p`` with its shrinkage refitted
    on the other fold of recordings: source -> (rms per horizon, windows).

    Each source's recordings are dealt into two folds, longest first and alternating (so two long
    takes do not share a fold); each fold is scored with factors fitted on the other, and the two
    are pooled. The same windows as the other rows (a source's every recording is in one fold).
    A source with one recording (the generated validation minute) is cut into halves instead, each
    half holding half of its scored windows (the halves share the frames of one window length
    around the cut, the one place a fold sees frames of the other's windows).
    """
    from stlie.evaluation import arm
    from stlie.training.trainer import fit_shrinkage_for

    length = observed + max(arm.horizon_frames(rate_hz))  # the windows arm.evaluate scores
    folds: tuple[list, list] = ([], [])
    for source, items in takes.items():
        if len(items) == 1:
            halves: tuple[list, list] = ([], [])
            for x in items[0][1]:
                n = (len(x) - length) // STRIDE + 1  # windows scored from x
                mid = STRIDE * (n // 2)  # the first window of the second half starts here
                if n < 2:
                    halves[0].append(x)
                else:
                    halves[0].append(x[: mid + length - 1])
                    halves[1].append(x[mid:])
            items = [("first half", halves[0]), ("second half", halves[1])]
        for k, (_, pieces) in enumerate(sorted(items, key=lambda item: -sum(len(x) for x in item[1]))):
            folds[k % 2].append((source, pieces))
    pooled: dict[str, list] = {}
    raw = p.without_shrinkage()
    for f in (0, 1):
        other = folds[1 - f]
        got = fit_shrinkage_for(raw, [x for _, pieces in other for x in pieces], p.trained_horizon,
                                [s for s, pieces in other for _ in pieces])
        q = p.without_shrinkage()  # its own copy, to carry this fold's factors
        q.shrinkage, q.name = (got[0] if got is not None else None), f"{p.name}_crossfit"
        for source in takes:
            seqs = [x for s, pieces in folds[f] if s == source for x in pieces]
            try:
                r = arm.evaluate(q, seqs, rate_hz, observed=observed, stride=STRIDE)
            except ValueError:  # no window long enough in this fold
                continue
            acc = pooled.setdefault(source, [np.zeros(len(r.wrist_rms_mm)), 0])
            acc[0] += np.square(r.wrist_rms_mm) * r.windows
            acc[1] += r.windows
    return {s: (np.sqrt(sq / n).tolist(), int(n)) for s, (sq, n) in pooled.items()}


def _provenance(checkpoint: str) -> tuple[str, dict]:
    """Which run and step the evaluated checkpoint is, for the report's first line."""
    from stlie.checkpoint import load_checkpoint

    ck = load_checkpoint(checkpoint)
    cfg = ck.get("train_config") or {}
    info = {"checkpoint": str(checkpoint), "run": cfg.get("name"), "step": ck.get("step"), "init_step": ck.get("init_step"),
            "best_val": ck.get("best_val"), "val_horizon": cfg.get("val_horizon") or cfg.get("horizon")}
    steps = f"step {info['step']:,}" if info["step"] is not None else "step unknown"
    if info["init_step"]:
        steps += f" after a warm start from step {info['init_step']:,} ({info['step'] + info['init_step']:,} in all)"
    val = f"; validation loss {info['best_val']:.4f} over {info['val_horizon']} frames" if info["best_val"] is not None else ""
    checked = ck.get("validation") or {}
    if ck.get("select_by") == "wrist_vs_hold" and "val_score" in checked:  # chosen by the score: its own step's numbers
        info.update(val_score=checked["val_score"], val_score_by_source=checked.get("val_score_by_source"))
        by = ", ".join(f"{s} {r:.3f}" for s, r in (checked.get("val_score_by_source") or {}).items())
        val = (f"; chosen by wrist error against holding on validation (score {checked['val_score']:.4f}: {by}), "
               f"validation loss {checked['val_loss']:.4f} there")
    return f"Checkpoint `{checkpoint}`: run `{info['run']}`, {steps}{val}.", info


def main(args: argparse.Namespace) -> int:
    from stlie.data.paths import find_data_root

    root = find_data_root(args.data)
    md, js = _h36m(args, root) if args.protocol == "h36m" else _arm(args, root)
    provenance = [_provenance(ck) for ck in args.checkpoint]
    if provenance:
        md = "\n\n".join(line for line, _ in provenance) + "\n\n" + md
        js = {"checkpoints": [info for _, info in provenance], **js}
    print(md)
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.with_suffix(".md").write_text(md + "\n")
        out.with_suffix(".json").write_text(json.dumps(js, indent=1, default=lambda o: float(o) if isinstance(o, np.floating) else str(o)))
        print(f"wrote {out.with_suffix('.md')} and {out.with_suffix('.json')}")
    return 0
