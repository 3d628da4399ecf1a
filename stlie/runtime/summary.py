"""The run summary as text: what `teleop run` prints at the end."""

from __future__ import annotations

import numpy as np


def format_summary(s: dict) -> str:
    lines = [f"== teleop run summary: robot {s['robot']}, method {s['method']} =="]
    if "source" in s:
        lines.append(f"source: {s['source']}; emulated link {s['emulated_latency_ms']:.0f} ms +- {s['jitter_ms']:.0f} ms jitter, loss {s['loss']:.1%}; "
                     f"{s['duration_s']:.1f} s of operator motion")
    if s.get("latency_estimate_ms") is not None:
        lines.append(f"estimated one-way latency: {s['latency_estimate_ms']:.0f} ms")
    for name in ("compensated", "none"):
        e = s.get(name)
        if not e:
            continue
        if e.get("ee_rms_mm") is not None:
            lines.append(f"{name:>12}: end-effector error RMS {e['ee_rms_mm']:6.1f} mm, p95 {e['ee_p95_mm']:6.1f} mm; joint RMS {np.degrees(e['joint_rms_rad']):5.2f} deg "
                         f"over {e['scored_s']:.1f} s")
            if e.get("forecast_wrist_rms_mm") is not None:
                lines.append(f"{'':>12}  forecast wrist error at the sampled instant RMS {e['forecast_wrist_rms_mm']:6.1f} mm, p95 {e['forecast_wrist_p95_mm']:6.1f} mm")
        if e.get("predict_p50_ms") is not None:
            lines.append(f"{'':>12}  prediction {e['predict_p50_ms']:.2f} ms p50, {e['predict_p99_ms']:.2f} ms p99 over {e['predictions']} frames"
                         + (f"; {e['forecast_errors']} rejected forecasts held" if e.get("forecast_errors") else "")
                         + (f"; predictor restarted {e['predictor_restarts']}x" if e.get("predictor_restarts") else ""))
    if "ee_rms_reduction_pct" in s:
        lines.append(f"compensation reduces end-effector RMS error by {s['ee_rms_reduction_pct']:.1f}%")
    loop = s.get("loop", {})
    if loop:
        lines.append(f"control loop {s['control_rate_hz']:.0f} Hz: period p50 {loop['period_p50_ms']:.3f} ms, p99 {loop['period_p99_ms']:.3f} ms, "
                     f"jitter std {loop['jitter_std_ms']:.3f} ms, compute p99 {loop['compute_p99_ms']:.2f} ms, overruns {loop['overruns']}")
    link = s.get("link", {})
    if link:
        dropped = {k: v for k, v in link.items() if k.startswith("drop_") and v}
        lines.append(f"link: {link.get('accepted', 0)} frames accepted, {link.get('dropped', 0)} dropped {dropped if dropped else ''}")
    for note in s.get("notes", []):
        lines.append(f"note: {note}")
    for problem in s.get("problems", []):
        lines.append(f"PROBLEM: {problem}")
    return "\n".join(lines)
