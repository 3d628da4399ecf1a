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
from stlie.models.loss import bone_weights, joint_weights, weighted_l2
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
