"""Predictor benchmark: inference latency at batch 1 on one thread, parameters, training throughput.

    python benchmarks/bench_predictors.py --out runs/bench/predictors.json

Latency is measured at each model's full window (ST-HRN 25 frames, the DCT-MLP 50) for the horizons the
runtime asks for: 8 frames (200 ms latency + lead + margin) and 28 frames (1000 ms).
"sthrn" is the runtime's path (the NumPy forward pass, ``stlie.models.sthrn_numpy``);
"sthrn (torch)" the same model in torch.
Run it on an otherwise idle machine: p99 measures the scheduler as much as the model, so a
"fixed CPU work" row beside each learned model's row times plain matrix products of the same
median length with the same harness: its p99 is what the machine adds to any call that long.
All rows are timed round-robin (call i of every row back to back), so they share the machine's
slow spells and compare with each other.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
import torch


def _latency(fn, n: int) -> tuple[float, float]:
    return _latencies([fn], n)[0]


def _latencies(fns: list, n: int) -> list[tuple[float, float]]:
    """(p50, p99) ms of each call, timed round-robin: call i of every case runs back to back, so a slow
    spell of the machine (this VM's speed swings by several times over seconds) hits every case alike
    and the rows compare; timed one case after another, each row would measure its own spell."""
    for fn in fns:
        for _ in range(10):
            fn()
    ts = np.empty((n, len(fns)))
    for i in range(n):
        for k, fn in enumerate(fns):
            t = time.perf_counter()
            fn()
            ts[i, k] = time.perf_counter() - t
    return [(float(np.percentile(ts[:, k], 50) * 1e3), float(np.percentile(ts[:, k], 99) * 1e3)) for k in range(len(fns))]


def _fixed_work(ms: float):
    """A call doing a fixed amount of plain CPU work whose median takes ``ms``: the VM's own tail.

    Timed with the same harness as the models, its p99 shows what the scheduler adds to any
    call of that length (this VM loses ~10% of wall time in 1-25 ms gaps), so the model's p99
    can be read against it.
    """
    a = np.random.default_rng(1).normal(size=(64, 64))
    work = lambda k: [a @ a for _ in range(k)]  # noqa: E731
    k = 16
    while True:
        t = time.perf_counter()
        work(k)
        took = (time.perf_counter() - t) * 1e3
        if took >= ms / 4:
            break
        k *= 2
    for _ in range(3):  # refine on the median of short runs
        ts = []
        for _ in range(21):
            t = time.perf_counter()
            work(k)
            ts.append(time.perf_counter() - t)
        k = max(1, round(k * ms / (np.median(ts) * 1e3)))
    return lambda: work(k)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default="arm_sthrn")
    ap.add_argument("--dct-checkpoint", default="arm_dctmlp")
    ap.add_argument("--n", type=int, default=2000, help="timed calls per case")
    ap.add_argument("--train-steps", type=int, default=20)
    ap.add_argument("--out", default="runs/bench/predictors.json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    from stlie.models.predictor import make_predictor

    rng = np.random.default_rng(0)
    rows = []
    sthrn = make_predictor("sthrn", "arm_lie", checkpoint=args.checkpoint)
    dct = make_predictor("dctmlp", "arm_lie", checkpoint=args.dct_checkpoint)
    window = max(sthrn.min_window, dct.min_window)  # a full window for every model; each reads its own tail
    obs = sthrn.norm.mean + 0.1 * rng.normal(size=(window, sthrn.norm.dim))
    cases = [(m, make_predictor(m, "arm_lie")) for m in ("none", "constant_velocity", "damped_velocity")]
    cases += [("sthrn", sthrn),  # the runtime's path: NumPy at batch 1
              ("sthrn (torch)", make_predictor("sthrn", "arm_lie", checkpoint=args.checkpoint, engine="torch")),
              ("dctmlp", dct),  # NumPy, with its shrinkage
              ("dctmlp (torch)", make_predictor("dctmlp", "arm_lie", checkpoint=args.dct_checkpoint, engine="torch"))]
    timed = []  #: (row, call): every row is timed round-robin with the others at the end
    for method, p in cases:
        params = p.model.num_parameters() if hasattr(p, "model") else 0
        for horizon in (8, 28):
            call = lambda p=p, horizon=horizon: p.predict(obs, horizon)  # noqa: E731
            timed.append(({"method": method, "window": min(window, p.min_window), "horizon": horizon, "parameters": params}, call))
            if method in ("sthrn", "dctmlp"):
                timed.append(({"method": f"fixed work ({method})", "window": p.min_window, "horizon": horizon, "parameters": 0,
                               "note": "plain matrix products sized to the model's p50: the scheduler's share of p99"},
                              _fixed_work(_latency(call, 200)[0])))
    # The runtime's whole forecast for the default: tracker keypoints in (to so(3), the model,
    # its shrinkage), torso-frame keypoints of every forecast frame out, as the predictor thread runs it.
    from stlie.data.generated_motion import generate
    from stlie.features import arm_lie_to_torso_keypoints
    from stlie.runtime.predictor_runner import forecast

    kp = generate(4.0, rate_hz=25.0, seed=0).keypoints[:dct.min_window]

    def runtime_path(horizon):
        frames, lengths, _, failed = forecast(dct, kp, horizon)
        assert not failed
        return arm_lie_to_torso_keypoints(frames, lengths)

    for horizon in (8, 28):
        timed.append(({"method": "dctmlp (keypoints in/out)", "window": dct.min_window, "horizon": horizon, "parameters": dct.model.num_parameters(),
                       "note": "the runtime's forecast: keypoint window in, forecast keypoints out"}, lambda horizon=horizon: runtime_path(horizon)))
    for (row, _), (p50, p99) in zip(timed, _latencies([call for _, call in timed], args.n)):
        rows.append({**row, "p50_ms": p50, "p99_ms": p99})
    # Training throughput of the shipped architecture on random windows (forward + backward + Adam).
    model = sthrn.model.train()
    opt = torch.optim.Adam(model.parameters(), 1e-3)
    w = sthrn.min_window
    batch = torch.randn(32, w + 26, model.cfg.input_dim)
    torch.set_num_threads(2)
    t = time.perf_counter()
    for _ in range(args.train_steps):
        loss = (model(batch[:, :w], 26) - batch[:, w:]).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    train_wps = args.train_steps * 32 / (time.perf_counter() - t)
    result = {"machine": f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} torch threads for training, 1 for inference",
              "torch": torch.__version__, "latency": rows, "training_windows_per_s": train_wps}
    print(f"{'method':>26} {'window':>6} {'horizon':>7} {'p50 ms':>8} {'p99 ms':>8} {'params':>9}")
    for r in rows:
        print(f"{r['method']:>26} {r['window']:>6} {r['horizon']:>7} {r['p50_ms']:8.3f} {r['p99_ms']:8.3f} {r['parameters']:>9,}")
    print(f"training throughput (batch 32, horizon 26, 2 threads): {train_wps:.0f} windows/s")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
