"""The DCT-MLP forecaster, the calibrated shrinkage toward holding, and the method registry."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from stlie import lie
from stlie.errors import PoseError
from stlie.models import shrinkage
from stlie.models.dctmlp import DCTMLP, DCTMLPConfig, NumpyDCTMLP, dct_matrix, parameters_for
from stlie.models.registry import METHODS, get_method, make_predictor, parse_methods


def _perturbed(cfg: DCTMLPConfig, seed: int = 0, scale: float = 0.1) -> DCTMLP:
    torch.manual_seed(seed)
    m = DCTMLP(cfg)
    with torch.no_grad():
        for p in m.parameters():
            p.add_(scale * torch.randn_like(p))
    return m.eval()


def test_dct_matrix_is_orthonormal_and_its_first_row_is_the_mean():
    m = dct_matrix(17)
    assert np.allclose(m @ m.T, np.eye(17), atol=1e-12)
    x = np.random.default_rng(0).normal(size=17)
    assert np.isclose((m @ x)[0], x.sum() / np.sqrt(17))


def test_untrained_dctmlp_holds_the_last_frame():
    m = DCTMLP(DCTMLPConfig(input_dim=18, window=6, horizon=5, width=8, blocks=2))
    x = torch.randn(3, 7, 18)
    y = m(x, 12)  # longer than one pass: rolled out
    assert y.shape == (3, 12, 18)
    assert torch.allclose(y, x[:, -1:].expand(-1, 12, -1), atol=1e-6)


def test_numpy_pass_equals_torch_and_rolls_out_the_same_way():
    cfg = DCTMLPConfig(input_dim=18, window=9, horizon=6, width=12, blocks=3, frozen_dims=[0, 3])
    m = _perturbed(cfg)
    x = torch.randn(2, 10, 18)
    with torch.no_grad():
        ref = m(x, 15).numpy()
    fast = NumpyDCTMLP(m)
    for b in range(2):
        assert np.allclose(fast(x[b].numpy(), 15), ref[b], atol=1e-5)
    assert m.num_parameters() == parameters_for(cfg)


def test_frozen_dims_keep_the_last_frame():
    cfg = DCTMLPConfig(input_dim=18, window=5, horizon=4, width=8, blocks=1, frozen_dims=[0, 3, 6])
    m = _perturbed(cfg)
    x = torch.randn(2, 6, 18)
    with torch.no_grad():
        y = m(x, 4)
    assert torch.allclose(y[..., [0, 3, 6]], x[:, -1:, [0, 3, 6]].expand(-1, 4, -1), atol=1e-6)
    assert not torch.allclose(y[..., 1], x[:, -1:, 1].expand(-1, 4))


def test_dctmlp_refuses_short_windows():
    m = DCTMLP(DCTMLPConfig(input_dim=18, window=9, horizon=3, width=4, blocks=1))
    with pytest.raises(PoseError, match="10 observed frames"):
        m(torch.zeros(1, 5, 18), 3)


def _noisy_windows(n: int, noise: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Windows of a still pose seen through tracker noise, and the (still) truth."""
    rng = np.random.default_rng(seed)
    base = rng.normal(scale=0.3, size=(n, 1, 6, 3))
    base[..., 0] = 0.0  # minimal rotations from x: no x component
    obs = base + noise * rng.normal(size=(n, 25, 6, 3)) * np.array([0, 1, 1])
    return obs.reshape(n, 25, 18), np.repeat(base.reshape(n, 1, 18), 8, axis=1)


def test_shrinkage_holds_on_noise_and_keeps_a_good_forecast():
    """Fitted on a mix: noisy still poses whose 'forecast' extrapolates the noise (harm), and smooth
    windows whose forecast is the truth. The noisy bin learns to hold, the quiet one to keep."""
    obs_n, truth_n = _noisy_windows(200, 0.08, 0)
    pred_n = obs_n[:, -1:] + np.arange(1, 9)[None, :, None] * (obs_n[:, -1:] - obs_n[:, -2:-1])  # velocity of the noise
    rng = np.random.default_rng(1)
    v = rng.normal(scale=0.02, size=(200, 1, 18))
    v[:, :, ::3] = 0.0
    ramp = rng.normal(scale=0.3, size=(200, 1, 18)) + np.arange(33)[None, :, None] * v
    obs_s, truth_s = ramp[:, :25], ramp[:, 25:]
    obs = np.concatenate([obs_n, obs_s])
    fitted = shrinkage.fit(obs, np.concatenate([pred_n, truth_s]), np.concatenate([truth_n, truth_s]), bins=2, amplitude_bins=1)
    assert fitted.factors.shape == (2, 8)
    assert np.all(fitted.factors[1] <= 0.1), fitted.factors  # noisy windows: hold
    assert np.all(fitted.factors[0] >= 0.9), fitted.factors  # smooth windows with a true forecast: keep it
    # Applying it: the noisy windows' forecasts come back to the last frame, on the group.
    out = fitted.apply(obs_n[:20], pred_n[:20])
    noisy = shrinkage.noise_level(obs_n[:20]) > fitted.noise_edges[0]
    moved = lambda f: np.linalg.norm(f - obs_n[:20, -1:], axis=-1).mean(-1)  # noqa: E731
    assert noisy.any() and np.all(moved(out)[noisy] <= 0.11 * moved(pred_n[:20])[noisy] + 1e-9)
    assert shrinkage.Shrinkage.from_dict(fitted.to_dict()).factors.tolist() == fitted.factors.tolist()


def test_source_balanced_shrinkage_does_no_harm_on_the_smaller_source():
    """One cell, two sources: many windows whose forecast is the truth, few whose forecast goes the
    wrong way. Pooled, the many outvote the few and the fit keeps the forecast, harming the small
    source; balanced by source (each by its squared error over its own holding error) it holds."""
    rng = np.random.default_rng(3)
    v = rng.normal(scale=0.01, size=(450, 1, 18))
    v[:, :, ::3] = 0.0
    ramp = rng.normal(scale=0.3, size=(450, 1, 18)) + np.arange(33)[None, :, None] * v
    obs, truth = ramp[:, :25], ramp[:, 25:]
    pred = truth.copy()
    pred[400:] = 2 * obs[400:, -1:] - truth[400:]  # the small source: mirrored about the last frame
    groups = np.array(["big"] * 400 + ["small"] * 50)
    pooled = shrinkage.fit(obs, pred, truth, bins=1, amplitude_bins=1)
    balanced = shrinkage.fit(obs, pred, truth, bins=1, amplitude_bins=1, groups=groups)
    rms = lambda f, sel: float(np.sqrt((shrinkage._position_error(f.apply(obs[sel], pred[sel]), _kp(truth[sel])) ** 2).mean()))  # noqa: E731
    hold = lambda sel: float(np.sqrt((shrinkage._position_error(np.broadcast_to(obs[sel, -1:], truth[sel].shape), _kp(truth[sel])) ** 2).mean()))  # noqa: E731
    small = groups == "small"
    assert rms(pooled, small) > 1.5 * hold(small)  # the pooled fit keeps the harmful forecast there
    assert rms(balanced, small) <= hold(small) * (1 + 1e-9), balanced.factors
    assert np.all(balanced.factors <= 0.05) and np.all(pooled.factors >= 0.95)
    with pytest.raises(ValueError, match="one label per window"):
        shrinkage.fit(obs, pred, truth, groups=groups[:10])


def test_shrinkage_holds_when_the_gain_is_within_its_margin_and_keeps_a_clear_one():
    """One cell: forecasts a little better than holding (0.5% lower error) and forecasts that are the truth.
    With the margin, the small gain goes to holding (factor 0) and the clear one is kept; with margin 0, the
    fit takes every gain, however small (the plain argmin)."""
    rng = np.random.default_rng(4)
    v = rng.normal(scale=0.01, size=(120, 1, 18))
    v[:, :, ::3] = 0.0
    ramp = rng.normal(scale=0.3, size=(120, 1, 18)) + np.arange(33)[None, :, None] * v
    obs, truth = ramp[:, :25], ramp[:, 25:]
    last = np.broadcast_to(obs[:, -1:], truth.shape)
    barely = last + 0.005 * (truth - last)  # 0.5% of the way: its error is 99.5% of holding's
    for pred, kept in ((barely, False), (truth, True)):
        with_margin = shrinkage.fit(obs, pred, truth, bins=1, amplitude_bins=1)
        plain = shrinkage.fit(obs, pred, truth, bins=1, amplitude_bins=1, margin=0.0)
        assert np.all(plain.factors == 1.0), plain.factors  # any gain at all: the whole forecast
        assert np.all(with_margin.factors == (1.0 if kept else 0.0)), with_margin.factors
        # balanced by source the objective is a mean square; the margin still reads on the RMS scale, so a
        # perfect forecast keeps all of it (on the square's scale 0.9 would be "within 1%")
        grouped = shrinkage.fit(obs, pred, truth, bins=1, amplitude_bins=1, groups=np.array(["a", "b"] * 60))
        assert np.all(grouped.factors == (1.0 if kept else 0.0)), grouped.factors


def _kp(frames: np.ndarray) -> np.ndarray:
    from stlie.features import arm_lie_to_torso_keypoints

    return arm_lie_to_torso_keypoints(frames)


def test_blend_toward_is_geodesic():
    a = np.zeros((1, 1, 3))
    b = np.array([[[0.0, 0.0, 2.0]]])
    half = shrinkage.blend_toward(a, b, np.array([[0.5]]))
    assert np.allclose(half, [[[0.0, 0.0, 1.0]]])
    # Off the identity it is the group's interpolation, not the vectors' average.
    r0 = np.array([[[0.0, 2.0, 0.0]]])
    mid = shrinkage.blend_toward(r0, b, np.array([[0.5]]))
    want = lie.log(lie.exp(r0[0, 0]) @ lie.exp(0.5 * lie.log(lie.exp(r0[0, 0]).T @ lie.exp(b[0, 0]))))
    assert np.allclose(mid[0, 0], want) and not np.allclose(mid[0, 0], 0.5 * (r0 + b)[0, 0])


def test_every_method_builds_from_the_table():
    for name, spec in METHODS.items():
        if spec.needs_truth:
            with pytest.raises(PoseError, match="true future"):
                make_predictor(name)
            p = make_predictor(name, truth=lambda t, h, r: np.zeros((h, 18)))
            assert p.predict_at(np.zeros((1, 18)), 4, 0.0).shape == (4, 18)
            continue
        p = make_predictor(name)
        assert p.name == name and p.min_window >= 1 and p.max_horizon >= 28
        assert p.holds == (name == "none")


def test_unknown_methods_are_named_errors():
    with pytest.raises(PoseError, match="unknown method 'sthnr'.*sthrn"):
        get_method("sthnr")
    with pytest.raises(PoseError, match="oracle"):
        parse_methods("none,oracle", allow_truth=False)
    assert parse_methods("zero_velocity, dctmlp") == ["none", "dctmlp"]


def test_learned_method_refuses_a_checkpoint_of_another_kind():
    from stlie.errors import CheckpointError

    with pytest.raises(CheckpointError, match="holds a 'sthrn' model"):
        make_predictor("dctmlp", checkpoint="arm_sthrn")


def test_short_history_augmentation_edge_pads_like_the_runtime():
    from stlie.models.predictor import pad_history
    from stlie.training.trainer import short_history

    obs = torch.randn(64, 25, 18)
    gen = torch.Generator().manual_seed(0)
    out = short_history(obs, 1.0, 5, gen)
    for b in range(64):
        first = 25 - int(((out[b] == obs[b]).all(-1)).sum())  # the untouched frames are the kept tail
        assert 5 <= 25 - first <= 24  # at least 5 real frames kept, at least one padded
        assert torch.equal(out[b], torch.from_numpy(pad_history(obs[b, first:].numpy(), 25)))
    assert torch.equal(short_history(obs, 0.0, 5, gen), obs)


def test_a_model_trained_on_short_histories_forecasts_from_a_padded_window():
    from stlie.data.normalization import NormStats
    from stlie.features import get_format
    from stlie.models.predictor import MIN_HISTORY, LearnedPredictor, pad_history
    from stlie.runtime.predictor_runner import forecast

    cfg = DCTMLPConfig(input_dim=18, window=24, horizon=8)
    fmt = get_format("arm_lie")
    norm = NormStats(np.zeros(18), np.full(18, 0.5), np.arange(18), np.array([], dtype=np.int64), 1e-4)
    make = lambda frames: LearnedPredictor(_perturbed(cfg, scale=0.02), fmt, norm, 25.0, 8, 32, "dctmlp", history_frames=frames)  # noqa: E731
    padded, full = make(MIN_HISTORY), make(None)
    rng = np.random.default_rng(0)
    short = 0.3 * rng.normal(size=(7, 18))
    short[:, ::3] = 0.0
    assert np.allclose(padded.predict(short, 8), full.predict(pad_history(short, 25), 8))
    with pytest.raises(PoseError, match="needs at least 25"):
        full.predict(short, 8)
    with pytest.raises(PoseError, match=f"needs at least {MIN_HISTORY}"):
        padded.predict(short[:3], 8)
    # The runtime forecasts from MIN_HISTORY frames with the padded model and holds without it.
    from stlie.features import arm_lie_to_torso_keypoints

    kp = arm_lie_to_torso_keypoints(short)
    assert forecast(padded, kp, 8)[0].shape == (9, 18)
    frames, _, fell_back, _ = forecast(full, kp, 8)
    assert fell_back and frames.shape == (1, 18)


def test_an_ensemble_forecasts_its_members_mean_in_torch_numpy_and_from_its_checkpoint(tmp_path):
    from stlie.checkpoint import save_checkpoint
    from stlie.data.normalization import NormStats
    from stlie.features import ARM_LIE
    from stlie.models.dctmlp import DCTMLPEnsemble, build_dctmlp
    from stlie.models.predictor import load_learned

    cfg = DCTMLPConfig(input_dim=18, window=9, horizon=6, width=12, blocks=2, members=3)
    ens = build_dctmlp(cfg)
    assert isinstance(ens, DCTMLPEnsemble) and isinstance(build_dctmlp(DCTMLPConfig(input_dim=18)), DCTMLP)
    torch.manual_seed(1)
    with torch.no_grad():
        for p in ens.parameters():
            p.add_(0.1 * torch.randn_like(p))
    ens.eval()
    x = torch.randn(2, 10, 18)
    with torch.no_grad():
        each = ens(x, 15, each=True)
        mean = ens(x, 15)
    assert each.shape == (3, 2, 15, 18)
    # one pass (H = 6 frames) is the members' mean; past it the mean forecast is fed back to every member
    assert torch.allclose(mean[:, :6], each.mean(0)[:, :6], atol=1e-6)
    with torch.no_grad():
        fed = torch.cat([x, mean[:, :6]], dim=1)
        assert torch.allclose(mean[:, 6:12], torch.stack([m.one_pass(fed) for m in ens.members]).mean(0), atol=1e-6)
        assert not torch.allclose(mean[:, 6:], each.mean(0)[:, 6:], atol=1e-6)  # not each member's own rollout
    assert not torch.allclose(each[0], each[1], atol=1e-3)  # the members differ: averaging does something
    assert ens.num_parameters() == parameters_for(cfg) == 3 * parameters_for(DCTMLPConfig(**{**cfg.to_dict(), "members": 1}))
    fast = NumpyDCTMLP(ens)
    assert np.allclose(fast(x[0].numpy(), 15), mean[0].numpy(), atol=1e-5)

    norm = NormStats(mean=np.zeros(18), std=np.ones(18), dims_used=np.arange(18), dims_ignored=np.array([], dtype=int))
    path = tmp_path / "ens.pt"
    save_checkpoint(path, {"model_kind": "dctmlp", "model_state": ens.state_dict(), "model_config": cfg.to_dict(),
                           "format": ARM_LIE.describe(), "norm": norm.to_dict(), "rate_hz": 25.0, "horizon": 6, "max_horizon": 24})
    p = load_learned(str(path), expect_kind="dctmlp")
    window = x[0].double().numpy()
    assert np.allclose(p.predict(window, 15), mean[0].numpy(), atol=1e-5)  # the runtime's NumPy path
    assert np.allclose(p.predict_batch(window[None], 15)[0], mean[0].numpy(), atol=1e-5)
    with pytest.raises(ValueError, match="members"):
        DCTMLPConfig(input_dim=18, members=0)


def test_ensemble_members_train_on_their_own_losses_and_batches(tmp_path):
    """An ensemble trains like independent runs in one: member i on its own share of the batch and its own
    position weight, the loss the mean of the members' losses, not the loss of their mean forecast (members
    that learn together stop erring independently). Validation scores the mean forecast."""
    from test_training import _synthetic_motion

    from stlie.errors import ConfigError
    from stlie.training.config import ModelConfig, TrainConfig
    from stlie.training.trainer import Trainer

    model = ModelConfig(kind="dctmlp", window=8, width=8, blocks=2, dropout=0.0, members=2)
    cfg = TrainConfig(name="ens", model=model, steps=3, batch_size=8, horizon=4, val_every=3, val_windows=16, out_dir=str(tmp_path),
                      position_weight=1.0, member_position_weights=[1.0, 30.0])
    tr = Trainer(cfg, tmp_path, motion=_synthetic_motion(), progress=False)
    assert len(tr.model.members) == 2
    tr.fit()  # members move off holding, differently
    batch = torch.from_numpy(tr.train_sampler.batch(np.random.default_rng(5), 16))
    n = cfg.model.window + 1
    target = batch[:, n : n + cfg.horizon]
    w = tr.horizon_w
    with torch.no_grad():
        each = tr.model(batch[:, :n], cfg.horizon, each=True)
        of_mean = float(tr._accuracy(each.mean(0), target, w))
        assert float(tr._loss(batch, tr.model, train=False)) == pytest.approx(of_mean, rel=1e-6)
        tr.cfg.input_noise = tr.cfg.input_dropout = tr.cfg.short_history = 0.0  # the training loss on the same clean windows
        own = [float(tr._accuracy(each[0, :8], target[:8], w, 1.0)), float(tr._accuracy(each[1, 8:], target[8:], w, 30.0))]
        train_loss = float(tr._loss(batch, tr.model, train=True))
    assert train_loss == pytest.approx(np.mean(own), rel=1e-6)
    assert abs(train_loss - of_mean) > 1e-4  # so the check above tells the two apart
    with pytest.raises(ConfigError, match="member_position_weights"):
        TrainConfig(name="x", model=model, member_position_weights=[1.0])
    with pytest.raises(ConfigError, match="ensemble"):
        TrainConfig(name="x", model=ModelConfig(kind="sthrn", members=2))
