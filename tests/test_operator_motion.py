"""The generated operator motion: determinism, kinematics, timing profile, tremor, sway, files."""

from __future__ import annotations

import numpy as np
import pytest

from stlie.data.generated_motion import (FOREARM, HAND, STYLES, UPPER_ARM, bundled_motion, elbow_flexion, generate,
                                 load_npz, min_jerk, save_npz, two_link_ik)
from stlie.errors import ConfigError, DataError, PoseError
from stlie.representation import lie_to_positions, positions_to_lie
from stlie.skeleton import ARM, ARM_HANDS, arm_keypoints_with_root

ARMS = {"left": (0, 1, 2), "right": (3, 4, 5)}
SEEDS = (0, 1, 2, 3, 4)


@pytest.fixture(scope="module")
def motions():
    return {seed: generate(60.0, seed=seed) for seed in SEEDS}


def right_tasks(motion):
    """Right-arm task names in order: a task starts with a reach, a raise or a first drift."""
    tasks, prev = [], None
    for m in motion.movements:
        if m.arm != "right":
            continue
        if m.kind in ("reach", "raise") or (m.kind == "drift" and prev != "drift"):
            tasks.append(m.task)
        prev = m.kind
    return tasks


def wrist_kinematics(motion, arm):
    w = ARMS[arm][2]
    v = np.gradient(motion.keypoints[:, w], motion.times, axis=0)
    a = np.gradient(v, motion.times, axis=0)
    return np.linalg.norm(v, axis=1), np.linalg.norm(a, axis=1)


def test_same_seed_gives_the_same_motion_and_seeds_differ(motions):
    again = generate(60.0, seed=0)
    assert np.array_equal(again.keypoints, motions[0].keypoints) and np.array_equal(again.times, motions[0].times)
    sequences = [tuple(right_tasks(motions[s])) for s in SEEDS]
    assert all(len(seq) >= 6 for seq in sequences)
    assert len(set(sequences)) == len(SEEDS), "different seeds must give different task orders"


def test_bundled_motion_is_the_seed0_minute():
    m = bundled_motion()
    assert m.keypoints.shape == (3000, 6, 3) and m.rate_hz == 50.0 and m.skeleton == "arm"
    assert np.isclose(m.times[1] - m.times[0], 0.02) and np.isclose(m.times[-1], 59.98)
    assert np.array_equal(m.keypoints, generate(60.0, 50.0, seed=0, style="mixed").keypoints)


def test_world_frame_layout(motions):
    kp = motions[0].keypoints
    mid = 0.5 * (kp[:, 0] + kp[:, 3])
    assert np.all(np.abs(mid[:, 2] - 1.40) < 0.02) and np.all(np.abs(mid[:, :2]) < 0.04)
    assert np.all(kp[:, 0, 1] > kp[:, 3, 1])  # left shoulder on +y: the operator faces +x
    right = [m for m in motions[0].movements if m.arm == "right" and m.kind in ("place", "descend")]
    assert right and all(m.end[0] > 0.2 for m in right)  # table points lie in front


@pytest.mark.parametrize("style", STYLES)
def test_style_selects_tasks(style):
    m = generate(40.0, seed=7, style=style)
    tasks = {t.task for t in m.movements if t.arm == "right"}
    if style == "mixed":
        assert tasks == {"reach", "pick_place", "wave", "idle"}
    else:
        assert style in tasks and tasks <= {style, "idle"}
    assert {t.task for t in m.movements if t.arm == "left"} <= {"idle", "assist"}


def test_bad_arguments_are_config_errors():
    with pytest.raises(ConfigError, match="style"):
        generate(5.0, style="dance")
    for kwargs in ({"duration_s": 0.0}, {"duration_s": float("nan")}, {"duration_s": 5.0, "rate_hz": 0.0},
                   {"duration_s": 5.0, "tremor_mm": -1.0}):
        with pytest.raises(ConfigError):
            generate(**kwargs)


@pytest.mark.parametrize("style", STYLES)
def test_bone_lengths_stay_constant(style):
    kp = generate(30.0, seed=3, style=style, with_hands=True).keypoints
    assert kp.shape[1:] == (8, 3)
    for (s, e, w), h in ((ARMS["left"], 6), (ARMS["right"], 7)):
        assert np.abs(np.linalg.norm(kp[:, e] - kp[:, s], axis=1) - UPPER_ARM).max() < 1e-6
        assert np.abs(np.linalg.norm(kp[:, w] - kp[:, e], axis=1) - FOREARM).max() < 1e-6
        assert np.abs(np.linalg.norm(kp[:, h] - kp[:, w], axis=1) - HAND).max() < 1e-6
        fore, hand = kp[:, w] - kp[:, e], kp[:, h] - kp[:, w]
        bend = np.degrees(np.arccos(np.clip(np.sum(fore * hand, 1) / (FOREARM * HAND), -1, 1)))
        assert bend.max() < 35.0  # the wrist bends, it does not fold back
    assert np.abs(np.linalg.norm(kp[:, 0] - kp[:, 3], axis=1) - 0.36).max() < 1e-6


def test_elbow_range_and_reach(motions):
    for m in motions.values():
        for s, e, w in ARMS.values():
            flex = np.degrees(elbow_flexion(m.keypoints[:, s], m.keypoints[:, e], m.keypoints[:, w]))
            reach = np.linalg.norm(m.keypoints[:, w] - m.keypoints[:, s], axis=1)
            assert flex.min() >= 0.0 and flex.max() <= 150.0
            # Strictly inside the IK clamp (145 deg, 0.5499 m): the planner alone keeps the wrist reachable.
            assert flex.max() < 144.0 and reach.max() <= 0.55 and reach.max() < 0.54


def test_two_link_ik_clamps_and_swivels():
    shoulder = np.zeros((4, 3))
    wrist = np.array([[1.0, 0, 0], [0.3, 0, -0.2], [0.01, 0, 0], [0.2, -0.1, -0.3]])
    ref = np.tile([-0.6, -0.25, -0.75], (4, 1))
    for swivel in (0.0, 0.5, -0.5):
        elbow, w = two_link_ik(shoulder, wrist, np.full(4, swivel), ref, "right")
        assert np.allclose(np.linalg.norm(elbow - shoulder, axis=1), UPPER_ARM)
        assert np.allclose(np.linalg.norm(w - elbow, axis=1), FOREARM)
        flex = np.degrees(elbow_flexion(shoulder, elbow, w))
        assert np.all((flex >= 0) & (flex <= 145.0 + 1e-9))
    assert np.isclose(np.linalg.norm(w[0]), UPPER_ARM + FOREARM, atol=1e-3)  # too far: clamped onto the sphere
    assert np.allclose(w[1], wrist[1]) and np.allclose(w[3], wrist[3])  # reachable: unchanged
    # Positive swivel turns the elbow outward (-y for the right arm, +y for the left).
    mirror = np.array([1.0, -1.0, 1.0])
    for side, sign, r in (("right", -1, ref), ("left", 1, ref * mirror)):
        wr = wrist[3] if side == "right" else wrist[3] * mirror
        e0, _ = two_link_ik(np.zeros(3), wr, np.array(0.0), r[0], side)
        e1, _ = two_link_ik(np.zeros(3), wr, np.array(0.4), r[0], side)
        assert sign * (e1[1] - e0[1]) > 0.01
    with pytest.raises(PoseError):
        two_link_ik(np.zeros(3), np.array([0.0, 0, -0.4]), np.array(0.0), np.array([0.0, 0, -1.0]), "left")


def test_reach_peak_speeds(motions):
    peaks = []
    for m in motions.values():
        speed, _ = wrist_kinematics(m, "right")
        for mv in m.movements:
            if mv.kind == "reach" and mv.t1 <= m.times[-1]:
                peaks.append(speed[(m.times >= mv.t0) & (m.times <= mv.t1)].max())
            if mv.kind != "stroke" and mv.t1 <= m.times[-1]:
                assert 0.6 - 1e-9 <= mv.t1 - mv.t0 <= 1.5 + 1e-9
    assert len(peaks) >= 20
    assert 0.5 <= min(peaks) and max(peaks) <= 1.2, (min(peaks), max(peaks))


def test_min_jerk_profile():
    tau = np.linspace(0, 1, 10001)
    s, ds, dds = min_jerk(tau)
    assert s[0] == 0 and s[-1] == 1 and np.all(np.diff(s) >= 0)
    assert ds[0] == ds[-1] == 0 and dds[0] == dds[-1] == 0
    assert np.isclose(ds.max(), 1.875) and np.allclose(s + s[::-1], 1.0)  # symmetric, textbook peak velocity
    h = tau[1]
    assert np.allclose(np.gradient(s, h)[1:-1], ds[1:-1], atol=1e-6)
    assert np.allclose(np.gradient(ds, h)[1:-1], dds[1:-1], atol=1e-5)


def test_movement_ends_have_zero_velocity_and_acceleration():
    """Without tremor the wrist is at rest at every movement start and end (min-jerk, C2 path)."""
    m = generate(20.0, rate_hz=1000.0, seed=1, tremor_mm=0.0)
    checked = 0
    for arm in ARMS:
        speed, acc = wrist_kinematics(m, arm)
        for mv in m.movements:
            if mv.arm != arm or mv.t1 > m.times[-1] - 0.01 or mv.t0 < 0.01:
                continue
            inside = (m.times >= mv.t0) & (m.times <= mv.t1)
            for t_end in (mv.t0, mv.t1):
                i = int(np.argmin(np.abs(m.times - t_end)))
                assert speed[i] < 2e-3, (arm, mv.kind, t_end, speed[i])
                assert acc[i] < 0.05 * acc[inside].max() + 1e-3, (arm, mv.kind, t_end, acc[i])
            checked += 1
    assert checked >= 12


def test_tremor_band_and_amplitude():
    base = generate(20.0, seed=2, tremor_mm=0.0)
    shaky = generate(20.0, seed=2, tremor_mm=0.8)
    assert np.array_equal(base.keypoints[:, [0, 3]], shaky.keypoints[:, [0, 3]])  # shoulders untouched
    for w in (2, 5):
        d = shaky.keypoints[:, w] - base.keypoints[:, w]
        amp_mm = 1e3 * np.sqrt(2) * d.std(axis=0)
        assert np.all((amp_mm > 0.6) & (amp_mm < 1.0)), amp_mm
        power = np.abs(np.fft.rfft(d - d.mean(0), axis=0)) ** 2
        f = np.fft.rfftfreq(len(d), 1 / base.rate_hz)
        band = (f >= 7.5) & (f <= 12.5)
        assert power[band].sum() / power.sum() > 0.95


def test_postural_sway():
    m = generate(60.0, seed=4)
    mid = 0.5 * (m.keypoints[:, 0] + m.keypoints[:, 3])
    side = m.keypoints[:, 0] - m.keypoints[:, 3]
    span = mid.max(0) - mid.min(0)
    assert 0.01 < span[:2].max() < 0.06 and span[2] < 0.02
    yaw = np.degrees(np.arctan2(-side[:, 0], side[:, 1]))
    assert 1.0 < np.abs(yaw).max() < 6.0
    spectrum = np.abs(np.fft.rfft(mid[:, 0] - mid[:, 0].mean()))
    assert np.fft.rfftfreq(len(mid), 1 / m.rate_hz)[np.argmax(spectrum)] < 0.5  # slow
    still = generate(10.0, seed=4, sway=0.0).keypoints
    assert np.allclose(still[:, 0], [0, 0.18, 1.40]) and np.allclose(still[:, 3], [0, -0.18, 1.40])


def test_mean_wrist_acceleration_is_realistic(motions):
    # A min-jerk reach of 0.3 m in 0.8 s averages 3.75 * D / T^2 = 1.8 m/s^2 while moving; with
    # dwells and rests in between a working hand averages about 0.5-2 m/s^2.
    for seed in SEEDS[:3]:
        still = generate(60.0, seed=seed, tremor_mm=0.0)
        _, acc_right = wrist_kinematics(still, "right")
        _, acc_left = wrist_kinematics(still, "left")
        assert 0.5 < acc_right.mean() < 2.0
        assert acc_left.mean() < 0.5 * acc_right.mean()  # the left arm mostly rests
        assert np.percentile(acc_right, 99.9) < 20.0
        _, acc = wrist_kinematics(motions[seed], "right")
        assert acc.mean() < 3.0


def test_npz_round_trip(tmp_path):
    for hands in (False, True):
        m = generate(8.0, seed=5, with_hands=hands)
        path = save_npz(m, tmp_path / f"motion_{hands}")
        assert path.suffix == ".npz" and path.exists()
        back = load_npz(path)
        assert np.array_equal(back.times, m.times) and np.array_equal(back.keypoints, m.keypoints)
        assert back.rate_hz == m.rate_hz and back.skeleton == ("arm_hands" if hands else "arm")
        assert [(x.arm, x.kind, x.task, x.t0, x.t1) for x in back.movements] == [(x.arm, x.kind, x.task, x.t0, x.t1) for x in m.movements]
        assert all(np.array_equal(a.via, b.via) for a, b in zip(back.movements, m.movements))


def test_npz_minimal_user_file_and_errors(tmp_path):
    kp = generate(2.0, seed=0).keypoints
    times = np.arange(len(kp)) / 50.0
    np.savez(tmp_path / "user.npz", times=times, keypoints=kp)
    m = load_npz(tmp_path / "user.npz")
    assert np.isclose(m.rate_hz, 50.0) and m.skeleton == "arm" and m.movements == ()
    with pytest.raises(DataError, match="does not exist"):
        load_npz(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_text("not a zip")
    with pytest.raises(DataError, match="readable"):
        load_npz(tmp_path / "junk.npz")
    np.savez(tmp_path / "nokp.npz", times=times)
    with pytest.raises(DataError, match="keypoints"):
        load_npz(tmp_path / "nokp.npz")
    bad = kp.copy()
    bad[3, 2, 0] = np.nan
    np.savez(tmp_path / "nan.npz", times=times, keypoints=bad)
    with pytest.raises(PoseError, match="NaN"):
        load_npz(tmp_path / "nan.npz")
    np.savez(tmp_path / "order.npz", times=times[::-1], keypoints=kp)
    with pytest.raises(DataError, match="increasing"):
        load_npz(tmp_path / "order.npz")
    np.savez(tmp_path / "skel.npz", times=times, keypoints=kp, skeleton="arm_hands")
    with pytest.raises(DataError, match="skeleton"):
        load_npz(tmp_path / "skel.npz")
    np.savez(tmp_path / "rate.npz", times=times, keypoints=kp, rate_hz=30.0)
    with pytest.raises(DataError, match="rate_hz"):
        load_npz(tmp_path / "rate.npz")
    np.savez(tmp_path / "shape.npz", times=times, keypoints=kp[:, :5])
    with pytest.raises(DataError, match="keypoints"):
        load_npz(tmp_path / "shape.npz")


@pytest.mark.parametrize("hands", [False, True])
def test_lie_representation_runs_on_the_motion(hands):
    m = generate(20.0, seed=6, with_hands=hands)
    skel = ARM_HANDS if hands else ARM
    joints = arm_keypoints_with_root(m.keypoints)
    omegas, lengths, frame = positions_to_lie(skel, joints)
    assert omegas.shape == (len(m.times), len(skel.bone_joints), 3)
    assert np.all(np.isfinite(omegas)) and np.all(np.isfinite(lengths))
    assert np.abs(lie_to_positions(skel, omegas, lengths, frame) - joints).max() < 1e-9
    # The bones move: the representation carries the task motion, not a constant.
    assert np.ptp(omegas, axis=0).max() > 1.0
