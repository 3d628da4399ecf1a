"""Property tests of the SO(3)/so(3) layer, in numpy and torch."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from stlie import lie

finite = st.floats(-1.0, 1.0, allow_nan=False)
unit_axes = arrays(np.float64, 3, elements=finite).filter(lambda v: np.linalg.norm(v) > 1e-3).map(lambda v: v / np.linalg.norm(v))


def _angles():
    # Uniform angles plus the two hard ends: within 1e-6 of 0 and of pi.
    return st.one_of(
        st.floats(0.0, np.pi),
        st.floats(0.0, 1e-6),
        st.floats(np.pi - 1e-6, np.pi),
    )


@settings(max_examples=300, deadline=None)
@given(axis=unit_axes, angle=_angles())
def test_exp_log_exp_is_identity_on_rotations(axis, angle):
    r = lie.exp(axis * angle)
    assert np.allclose(lie.exp(lie.log(r)), r, atol=1e-9)


@settings(max_examples=300, deadline=None)
@given(axis=unit_axes, angle=st.one_of(st.floats(0.0, np.pi - 1e-3), st.floats(0.0, 1e-6)))
def test_log_inverts_exp_below_pi(axis, angle):
    w = axis * angle
    assert np.allclose(lie.log(lie.exp(w)), w, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(w=arrays(np.float64, (4, 3), elements=st.floats(-10, 10)))
def test_exp_is_orthonormal_with_det_one(w):
    r = lie.exp(w)
    assert np.allclose(r @ np.swapaxes(r, -1, -2), np.eye(3), atol=1e-10)
    assert np.allclose(np.linalg.det(r), 1.0, atol=1e-10)


def test_log_near_pi_does_not_break_like_eq5():
    # theta = pi exactly: sin(theta) = 0, the paper's eq. 5 divides by zero here.
    for axis in np.eye(3):
        w = lie.log(lie.exp(np.pi * axis))
        assert np.allclose(np.abs(w), np.pi * np.abs(axis), atol=1e-7)
        assert np.all(np.isfinite(w))
    # A round-off trace slightly above 3 (arccos argument > 1 in the official code).
    r = np.eye(3) * (1 + 1e-15)
    assert np.all(np.isfinite(lie.log(r)))


@pytest.mark.parametrize("shape", [(), (1,), (3, 1, 2)])
def test_batched_shapes_numpy_and_torch_agree(shape):
    rng = np.random.default_rng(0)
    w = rng.normal(size=shape + (3,))
    r_np = lie.exp(w)
    r_t = lie.exp(torch.from_numpy(w))
    assert r_np.shape == shape + (3, 3)
    assert np.allclose(r_np, r_t.numpy())
    assert np.allclose(lie.log(r_np), lie.log(r_t).numpy())
    assert np.allclose(lie.vee(lie.hat(w)), w)


@pytest.mark.parametrize("scale", [0.0, 1e-9, 1e-6, 1e-3, 1.0])
def test_gradients_finite_at_and_near_zero(scale):
    w = torch.tensor([0.3, -0.2, 0.5], dtype=torch.float64) * scale
    w.requires_grad_(True)
    lie.exp(w).sum().backward()
    assert torch.all(torch.isfinite(w.grad))
    r = lie.exp(w.detach()).clone().requires_grad_(True)
    lie.log(r).sum().backward()
    assert torch.all(torch.isfinite(r.grad))


def test_exp_gradient_matches_finite_differences():
    w = torch.tensor([0.4, -0.1, 0.7], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lie.exp, (w,))
    small = torch.tensor([1e-5, -2e-5, 1e-5], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lie.exp, (small,))


def test_log_gradient_matches_finite_differences():
    w = torch.tensor([0.4, -0.1, 0.7], dtype=torch.float64)
    r = lie.exp(w).requires_grad_(True)
    assert torch.autograd.gradcheck(lie.log, (r,))


def test_composition_and_inverse():
    rng = np.random.default_rng(1)
    a, b = lie.exp(rng.normal(size=3)), lie.exp(rng.normal(size=3))
    assert np.allclose(lie.compose(a, lie.inverse(a)), np.eye(3))
    assert np.allclose(lie.compose(a, b) @ np.array([1.0, 0, 0]), a @ (b @ np.array([1.0, 0, 0])))
    assert np.allclose(lie.exp(lie.between(a, b)), a.T @ b)


@settings(max_examples=300, deadline=None)
@given(u=unit_axes, v=unit_axes)
def test_min_rotation_takes_u_to_v(u, v):
    w = lie.min_rotation(u, v)
    assert np.allclose(lie.exp(w) @ u, v, atol=1e-9)
    # Minimal: the axis is perpendicular to both directions.
    assert abs(w @ u) < 1e-9 and abs(w @ v) < 1e-9


@pytest.mark.parametrize("u", [np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), np.array([0.6, 0.8, 0.0])])
def test_min_rotation_parallel_and_antiparallel(u):
    assert np.allclose(lie.min_rotation(u, 2 * u), 0.0)
    w = lie.min_rotation(u, -u)
    assert np.isclose(np.linalg.norm(w), np.pi)
    assert np.allclose(lie.exp(w) @ u, -u, atol=1e-12)
    near = -u + 1e-7 * lie._perpendicular(u, lie._Ops(u))
    assert np.allclose(lie.exp(lie.min_rotation(u, near)) @ u, near / np.linalg.norm(near), atol=1e-9)


def test_min_rotation_torch_gradient_finite_for_parallel_bones():
    u = torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64, requires_grad=True)
    v = torch.tensor([[0.0, 0.0, 2.0]], dtype=torch.float64, requires_grad=True)
    lie.min_rotation(u, v).sum().backward()
    assert torch.all(torch.isfinite(u.grad)) and torch.all(torch.isfinite(v.grad))


@pytest.mark.parametrize("scale", [1e-9, 1e-4, 0.01, 1.0, 3.0])
def test_geodesic_blend_is_the_matrix_route(scale):
    """The quaternion blend is log(R0 exp(s log(R0^T R1))) as a rotation, at every size of angle."""
    rng = np.random.default_rng(int(scale * 1e9) % 1000)
    w0, w1 = rng.normal(size=(400, 3)) * scale, rng.normal(size=(400, 3)) * scale
    s = np.concatenate([[0.0, 1.0], rng.random(398)])
    r0 = lie.exp(w0)
    want = r0 @ lie.exp(s[:, None] * lie.log(np.swapaxes(r0, -1, -2) @ lie.exp(w1)))
    got = lie.exp(lie.geodesic_blend(w0, w1, s))
    assert np.abs(got - want).max() < 1e-9
    assert np.allclose(lie.exp(lie.geodesic_blend(w0, w1, 1.0)), lie.exp(w1), atol=1e-12)
    # Off the identity it is not the vectors' average.
    if scale >= 1.0:
        assert not np.allclose(lie.geodesic_blend(w0, w1, 0.5), 0.5 * (w0 + w1), atol=1e-3)
