"""Baselines, the predictor interface, loss weights and checkpoints."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from stlie import lie
from stlie.checkpoint import load_checkpoint, save_checkpoint
from stlie.errors import CheckpointError, PoseError
from stlie.features import ARM_LIE
from stlie.models import baselines
from stlie.models.loss import bone_weights, chain_dim_weights, joint_weights, weighted_l2
from stlie.models.predictor import make_predictor
from stlie.skeleton import ARM, H36M


def _constant_rate_motion(n: int, bones: int = 6, seed: int = 0) -> np.ndarray:
    """Each bone rotates at a fixed body-frame rate: R_k = R_0 exp(k v)."""
    rng = np.random.default_rng(seed)
    r0 = lie.exp(rng.normal(scale=0.5, size=(bones, 3)))
    v = rng.normal(scale=0.05, size=(bones, 3))
    frames = [lie.log(r0 @ lie.exp(k * v)) for k in range(n)]
    return np.stack(frames).reshape(n, -1)


def test_zero_velocity_holds_the_last_frame():
    w = np.random.default_rng(0).normal(size=(10, 18))
    out = baselines.zero_velocity(w, 4)
    assert out.shape == (4, 18) and np.allclose(out, w[-1])


def test_constant_velocity_is_exact_on_constant_rate_rotations():
    motion = _constant_rate_motion(30)
    pred = baselines.constant_velocity(motion[:20], 10)
    assert np.allclose(pred, motion[20:], atol=1e-9)
    # Adding axis-angle vectors instead would be wrong off the identity: check it differs.
    naive = motion[19] + np.arange(1, 11)[:, None] * (motion[19] - motion[18])
    assert not np.allclose(naive, motion[20:], atol=1e-4)


def test_damped_velocity_travels_less_and_stops():
    motion = _constant_rate_motion(30)
    cv = baselines.damped_velocity(motion[:20], 40, 1.0)
    damped = baselines.damped_velocity(motion[:20], 40, 0.5)
    last = motion[19]
    assert np.linalg.norm(damped[-1] - last) < np.linalg.norm(cv[-1] - last)
    assert np.allclose(damped[-1], damped[-2], atol=1e-9)


@pytest.mark.parametrize("method", ["none", "constant_velocity", "damped_velocity"])
def test_predictors_reject_bad_windows(method):
    p = make_predictor(method, "arm_lie")
    good = _constant_rate_motion(10)
    assert p.predict(good, 5).shape == (5, ARM_LIE.dim)
    bad = good.copy()
    bad[3, 2] = np.nan
    with pytest.raises(PoseError, match="NaN"):
        p.predict(bad, 5)
    with pytest.raises(PoseError, match="shape"):
        p.predict(good[:, :10], 5)
    if method != "none":
        with pytest.raises(PoseError, match="at least"):
            p.predict(good[:1], 5)


def test_unknown_method_names_the_choices():
    with pytest.raises(PoseError, match="constant_velocity"):
        make_predictor("magic")


def test_bone_weights_accumulate_down_each_chain():
    w = dict(zip(ARM.bone_joints, bone_weights(ARM)))
    seg = dict(zip(ARM.bone_joints, ARM.segment_lengths))
    # Upper arm moves the forearm too; the forearm only itself; the clavicle its whole arm.
    assert np.isclose(w[2] / w[3], (seg[2] + seg[3]) / seg[3])
    assert np.isclose(w[1] / w[2], (seg[1] + seg[2] + seg[3]) / (seg[2] + seg[3]))
    assert np.isclose(max(w.values()), 1.0)
    jw = joint_weights(H36M)
    assert jw[0] == 1.0 and jw[19] < jw[18] < jw[17]  # hand < forearm < upper arm
    assert np.isclose(jw[24], jw[16], rtol=0.1)  # near-symmetric (Martinez offsets differ by a hand site), unlike the official single-chain weights


# Human3.6M's 54 moving dims (the reference file, section 2.1): root position and rotation, then the joints.
H36M_DIMS = [*range(6), 6, 7, 8, 9, 12, 13, 14, 15, 21, 22, 23, 24, 27, 28, 29, 30, *range(36, 48),
             51, 52, 53, 54, 55, 56, 57, 60, 61, 62, 75, 76, 77, 78, 79, 80, 81, 84, 85, 86]


def _eq15(lengths: list[float]) -> list[float]:
    """Theta_j = sum_{k=j..K} (K+1-k) l_k, 1-based, rotation j moving bones j..K."""
    K = len(lengths)
    return [sum((K + 1 - k) * lengths[k - 1] for k in range(j, K + 1)) for j in range(1, K + 1)]


def test_paper_loss_weights_are_eq_15_per_chain():
    rotations = {(d - 3) // 3 for d in H36M_DIMS[3:]}
    paper, ours = joint_weights(H36M, "paper", rotations), joint_weights(H36M)
    ln = H36M.bone_lengths
    # Right leg: hip, knee, ankle and toe rotations move the thigh, shin, foot and toe bones.
    want = np.array(_eq15([ln[2], ln[3], ln[4], ln[5]]))
    np.testing.assert_allclose(paper[[1, 2, 3, 4]] / paper[1], want / want[0], rtol=1e-9)
    np.testing.assert_allclose(paper[[1, 2, 3, 4]] / paper[1], [1, 0.50, 0.11, 0.02], atol=0.005)  # the review's figures
    assert ours[2] / ours[1] > 0.6  # "subtree" drops the factor: 1 : 0.61 : 0.21 : 0.066
    # The spine does not carry the limbs: the neck (4th of the spine's 5 rotations: root,
    # Spine, Spine1, Neck, Head) weighs the head bones only, against the hip's whole leg.
    spine = _eq15([ln[11], ln[12], ln[13], ln[14], ln[15]])
    assert np.isclose(paper[13] / paper[1], spine[3] / want[0])
    assert paper[24] == pytest.approx(paper[16], rel=0.1) and paper[6] == pytest.approx(paper[1])
    # Bone vectors (the arm format): a bone's rotation moves itself and the bones below it.
    seg = dict(zip(ARM.bone_joints, ARM.segment_lengths))
    w = dict(zip(ARM.bone_joints, bone_weights(ARM, "paper")))
    upper, fore = _eq15([seg[2], seg[3]])
    assert np.isclose(w[2] / w[3], upper / fore) and np.isclose(w[5] / w[6], upper / fore)
    assert np.isclose(w[1], w[4]) and np.isclose(w[1] / w[3], seg[1] / fore)  # clavicles side by side, symmetric


def test_loss_weights_per_dim_match_the_training_layout():
    from stlie.data.normalization import NormStats
    from stlie.features import H36M_EXPMAP
    from stlie.training.sequences import layout_and_weights

    for fmt, used in ((ARM_LIE, list(range(ARM_LIE.dim))), (H36M_EXPMAP, H36M_DIMS)):
        ignored = sorted(set(range(fmt.dim)) - set(used))
        norm = NormStats(np.zeros(fmt.dim), np.ones(fmt.dim), np.array(used), np.array(ignored, dtype=np.int64))
        _, per_dim = layout_and_weights(fmt, norm)
        np.testing.assert_allclose(chain_dim_weights(fmt, norm.dims_used, "subtree"), per_dim)
        paper = chain_dim_weights(fmt, norm.dims_used, "paper")
        assert paper.shape == per_dim.shape and not np.allclose(paper, per_dim)
        assert (paper[: fmt.rot_start] == 0).all() and (paper[fmt.rot_start :] >= 0).all()


def test_norm_error_is_the_weighted_norm_of_each_rotation():
    groups = torch.tensor([-1, 0, 0, 0, 1, 1])  # a root position dim, then two rotations
    w = torch.tensor([0.0, 2.0, 2.0, 0.0, 1.0, 1.0])  # dim 3 masked (constant): not in the norm
    pred = torch.zeros(1, 1, 6, requires_grad=True)
    target = torch.tensor([[[9.0, 3.0, 4.0, 50.0, 0.0, 0.0]]])
    loss = weighted_l2(pred, target, w, groups=groups)
    assert torch.isclose(loss, torch.tensor((2.0 * 5.0 + 1.0 * 0.0) / 3.0))
    loss.backward()  # an exact rotation (zero error) must not give NaN gradients
    assert torch.isfinite(pred.grad).all() and pred.grad[0, 0, 4:].eq(0).all()
    assert torch.isclose(weighted_l2(pred, target, w), torch.tensor(2.0 * 25.0 / 6.0))  # squared form


def test_weighted_l2_ignores_masked_dims():
    pred, target = torch.zeros(2, 3, 4), torch.ones(2, 3, 4)
    target[..., 3] = 100.0
    w = torch.tensor([1.0, 1.0, 1.0, 0.0])
    assert torch.isclose(weighted_l2(pred, target, w), torch.tensor(1.0))


def test_checkpoint_errors_are_clear(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "nope.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(bad)
    other = tmp_path / "other.pt"
    save_checkpoint(other, {"weights": 1})
    with pytest.raises(CheckpointError, match="not an stlie-teleop model checkpoint"):
        load_checkpoint(other)


def test_bundled_checkpoint_loads_by_name_and_refuses_the_wrong_layout(tmp_path):
    from stlie.models.predictor import load_sthrn

    p = load_sthrn("arm_sthrn")  # no other argument: weights, config, norm, format all inside
    window = np.tile(p.norm.mean, (p.min_window, 1))
    out = p.predict(window, 5)
    assert out.shape == (5, ARM_LIE.dim) and np.all(np.isfinite(out))
    assert p.info["kind"] == "arm" and "licences" in p.info  # the data description travels with it
    with pytest.raises(CheckpointError, match="h36m_expmap"):
        load_sthrn("arm_sthrn", expect_format="h36m_expmap")
    ck = load_checkpoint("arm_sthrn")
    ck["format"]["bones"] = ck["format"]["bones"][::-1]
    bad = tmp_path / "bad_layout.pt"
    save_checkpoint(bad, {k: v for k, v in ck.items() if k not in ("format_version", "package_version")})
    with pytest.raises(CheckpointError, match="bones"):
        load_sthrn(str(bad))
    with pytest.raises(PoseError, match="horizon"):
        p.predict(window, p.max_horizon + 1)
    with pytest.raises(PoseError, match="at least"):
        p.predict(window[:3], 5)


def test_methods_sharing_a_window_get_what_their_own_conversion_gives():
    """The runner converts a shared (read-only) window to so(3) once and slices it per method: every
    method's forecast must equal the one from a private copy of the window, and a bad frame only an
    older part of the window holds must not cost a method that does not look that far back."""
    from stlie.models.registry import make_predictor as make_method
    from stlie.runtime.predictor_runner import forecast
    from stlie.runtime.sources import load_source

    kp = np.array(load_source(None, 30.0).keypoints[200:250])
    methods = [make_method(m, "arm_lie") for m in ("none", "constant_velocity", "dctmlp")]
    shared = kp.copy()
    shared.flags.writeable = False
    for p in methods:
        own = forecast(p, kp.copy(), 10)
        got = forecast(p, shared, 10)
        for x, y in zip(own, got):
            np.testing.assert_array_equal(x, y)
    broken = kp.copy()
    broken[0, 1] = broken[0, 0]  # the oldest frame's torso collapses: that frame cannot be converted
    broken.flags.writeable = False
    frames, _, _, failed = forecast(methods[0], broken, 10)
    assert not failed and frames is not None  # holding needs the newest frame only
