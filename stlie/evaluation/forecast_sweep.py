"""Forecast-only latency sweep (`teleop sweep --forecast-only`): wrist error of the forecast alone, no arm.

For every latency L the predictors forecast the operator's arm L + lead ahead from held-out
motion, and the wrist position error (mm) is what the robot would be off by if it executed
that forecast perfectly. Needs the recorded-motion dataset unless ``--source`` names a file.
Writes <out>/forecast_sweep.json, .md and .png.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def _sequences(args) -> tuple[list[np.ndarray], str]:
    if args.source:
        from stlie.features import keypoints_to_arm_lie
        from stlie.runtime.sources import load_source
        from stlie.training.sequences import _resample_positions

        seqs, names = [], []
        for src in args.source:
            rec = load_source(src, args.source_rate)
            rate = (len(rec.times) - 1) / rec.duration_s
            seqs.append(keypoints_to_arm_lie(_resample_positions(rec.keypoints, rate, 25.0))[0])
            names.append(rec.name)
        return seqs, ", ".join(names)
    from stlie.data.paths import find_data_root
    from stlie.training.config import load_train_config
    from stlie.training.sequences import build

    cfg = load_train_config(args.config)
    return build(find_data_root(args.data), cfg.data, 60).val, "arm validation split"


def plot(latencies: list[float], results: dict[str, list[float]], labels: dict[str, str], title: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120)
    for name, errs in results.items():
        ax.plot(latencies, errs, marker="o", label=labels.get(name, name))
    ax.set_xlabel("one-way latency (ms)")
    ax.set_ylabel("forecast wrist position error (mm)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def run(args, methods: list[str], latencies: list[float]) -> int:
    from tqdm import tqdm

    from stlie.checkpoint import load_checkpoint
    from stlie.evaluation import arm
    from stlie.evaluation.report import markdown_table
    from stlie.models.registry import METHODS, make_predictor

    methods = [m for m in methods if not METHODS[m].needs_truth]
    kind = load_checkpoint(args.checkpoint).get("model_kind", "sthrn") if args.checkpoint else None
    seqs, name = _sequences(args)
    horizons_ms = [max(l, 1.0) + 1000 * args.lead for l in latencies]
    results, windows = {}, 0
    for method in tqdm(methods, desc="sweep"):
        p = make_predictor(method, "arm_lie", checkpoint=args.checkpoint if METHODS[method].kind == kind else None)
        r = arm.evaluate(p, seqs, 25.0, observed=25, stride=5, horizons_ms=horizons_ms)
        results[method], windows = r.wrist_mm, r.windows
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    title = f"Forecast-only sweep on {name[:60]} ({windows} windows, lead {args.lead * 1000:.0f} ms)"
    plot(latencies, results, {m: METHODS[m].label for m in methods}, title, out / "forecast_sweep.png")
    table = markdown_table(["method"] + [f"{l:g} ms" for l in latencies], [[METHODS[m].label] + v for m, v in results.items()])
    (out / "forecast_sweep.md").write_text(f"### {title}\n\nForecast wrist position error (mm) at each one-way latency (no arm).\n\n{table}\n")
    (out / "forecast_sweep.json").write_text(json.dumps({"source": name, "windows": windows, "lead_s": args.lead, "latencies_ms": latencies,
                                                         "wrist_mm": results}, indent=1))
    print(table)
    print(f"wrote {out / 'forecast_sweep.png'}, {out / 'forecast_sweep.md'}, {out / 'forecast_sweep.json'}")
    return 0
