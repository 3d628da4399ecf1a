"""Plot the generated operator motion and measure it: a PNG, a table on stdout and a JSON file.

    python benchmarks/plot_operator_motion.py [--seconds 60] [--seed 0] [--style mixed] [--out out/operator_motion.png]

The PNG shows wrist x, y, z over time for both arms (task phases shaded), wrist speed, the
torso sway, and side/front stick figures at a few instants. The JSON (same name, .json)
holds the generation time of :func:`bundled_motion` (target < 0.5 s) and the kinematic
statistics printed in the table.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from stlie.data.generated_motion import OperatorMotion, bundled_motion, elbow_flexion, generate  # noqa: E402

_ARMS = {"left": (0, 1, 2), "right": (3, 4, 5)}
_TASK_COLOURS = {"reach": "tab:blue", "pick_place": "tab:green", "wave": "tab:red", "idle": "0.8", "assist": "tab:purple"}


def statistics(motion: OperatorMotion, still: OperatorMotion) -> dict[str, float]:
    """Kinematic numbers of ``motion``; ``still`` is the same motion without tremor."""
    out: dict[str, float] = {}
    t, kp = motion.times, motion.keypoints
    for arm, (s, e, w) in _ARMS.items():
        v = np.gradient(kp[:, w], t, axis=0)
        speed = np.linalg.norm(v, axis=1)
        acc = np.linalg.norm(np.gradient(v, t, axis=0), axis=1)
        v0 = np.gradient(still.keypoints[:, w], t, axis=0)
        acc0 = np.linalg.norm(np.gradient(v0, t, axis=0), axis=1)
        flex = np.degrees(elbow_flexion(kp[:, s], kp[:, e], kp[:, w]))
        reach = np.linalg.norm(kp[:, w] - kp[:, s], axis=1)
        out[f"{arm}_peak_speed_m_s"] = float(speed.max())
        out[f"{arm}_mean_abs_acc_m_s2"] = float(acc.mean())
        out[f"{arm}_mean_abs_acc_no_tremor_m_s2"] = float(acc0.mean())
        out[f"{arm}_flexion_min_deg"], out[f"{arm}_flexion_max_deg"] = float(flex.min()), float(flex.max())
        out[f"{arm}_reach_max_m"] = float(reach.max())
        peaks = [speed[(t >= m.t0) & (t <= m.t1)].max() for m in motion.movements if m.arm == arm and m.kind == "reach"]
        if peaks:
            out[f"{arm}_reach_peak_speed_min_m_s"], out[f"{arm}_reach_peak_speed_max_m_s"] = float(min(peaks)), float(max(peaks))
    mid = 0.5 * (kp[:, 0] + kp[:, 3])
    side = kp[:, 0] - kp[:, 3]
    out["sway_range_xy_m"] = float(np.max(mid[:, :2].max(0) - mid[:, :2].min(0)))
    out["yaw_max_deg"] = float(np.degrees(np.abs(np.arctan2(-side[:, 0], side[:, 1]))).max())
    return out


def plot(motion: OperatorMotion, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, kp = motion.times, motion.keypoints
    fig = plt.figure(figsize=(15, 10))
    grid = fig.add_gridspec(4, 3, width_ratios=(3, 1, 1))
    axes = [fig.add_subplot(grid[i, 0]) for i in range(4)]
    for ax, arm in zip(axes[:2], ("right", "left")):
        w = _ARMS[arm][2]
        for m in motion.movements:
            if m.arm == arm:
                ax.axvspan(m.t0, m.t1, color=_TASK_COLOURS.get(m.task, "0.9"), alpha=0.15, lw=0)
        for k, name in enumerate("xyz"):
            ax.plot(t, kp[:, w, k], label=f"{arm} wrist {name}")
        ax.set_ylabel("m")
        ax.legend(loc="upper right", fontsize=7, ncol=3)
        ax.set_title(f"{arm} wrist (shading: blue reach, green pick-place, red wave, grey idle, purple assist)", fontsize=9)
    for arm in _ARMS:
        axes[2].plot(t, np.linalg.norm(np.gradient(kp[:, _ARMS[arm][2]], t, axis=0), axis=1), label=f"{arm} wrist speed")
    axes[2].set_ylabel("m/s")
    axes[2].legend(loc="upper right", fontsize=7)
    mid = 0.5 * (kp[:, 0] + kp[:, 3])
    for k, name in enumerate("xyz"):
        axes[3].plot(t, 100 * (mid[:, k] - mid[:, k].mean()), label=f"shoulder midpoint {name} (cm)")
    side = kp[:, 0] - kp[:, 3]
    axes[3].plot(t, np.degrees(np.arctan2(-side[:, 0], side[:, 1])), "k--", label="torso yaw (deg)")
    axes[3].set_xlabel("time (s)")
    axes[3].legend(loc="upper right", fontsize=7, ncol=2)
    # Stick figures at evenly spaced instants: side view (x-z) and front view (y-z).
    frames = np.linspace(0, len(t) - 1, 8).astype(int)
    for col, (i, j, title) in enumerate(((0, 2, "side view x-z"), (1, 2, "front view y-z"))):
        ax = fig.add_subplot(grid[:, 1 + col])
        for n, f in enumerate(frames):
            c = plt.cm.viridis(n / len(frames))
            for arm, idx in _ARMS.items():
                ax.plot(kp[f, list(idx), i], kp[f, list(idx), j], "-o", color=c, ms=3, lw=1.5 if arm == "right" else 0.8)
            ax.plot(kp[f, [0, 3], i], kp[f, [0, 3], j], "-", color=c, lw=0.8)
        ax.set_aspect("equal")
        ax.set_title(f"{title}, t = {t[frames[0]]:.0f}..{t[frames[-1]]:.0f} s", fontsize=9)
        ax.set_xlabel("x (m)" if i == 0 else "y (m)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--style", default="mixed")
    parser.add_argument("--out", type=Path, default=Path("out/operator_motion.png"))
    args = parser.parse_args(argv)

    runs = []
    for _ in range(5):
        start = time.perf_counter()
        bundled_motion()
        runs.append(time.perf_counter() - start)
    motion = generate(args.seconds, seed=args.seed, style=args.style)
    still = generate(args.seconds, seed=args.seed, style=args.style, tremor_mm=0.0)
    stats = {"bundled_motion_s_median": float(np.median(runs)), "bundled_motion_s_max": float(max(runs)), **statistics(motion, still)}
    plot(motion, args.out)
    print(f"{'measure':<40} {'value':>10}")
    for k, v in stats.items():
        print(f"{k:<40} {v:>10.4g}")
    json_path = args.out.with_suffix(".json")
    json_path.write_text(json.dumps({"seconds": args.seconds, "seed": args.seed, "style": args.style, **stats}, indent=2))
    print(f"wrote {args.out} and {json_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
