"""ST-HRN model: shapes, the untrained "hold the last pose" start, wiring, options."""

from __future__ import annotations

import pytest
import torch

from stlie.errors import PoseError
from stlie.models.sthrn import STHRN, ChainLayout, STHRNConfig

ARM_LAYOUT = ChainLayout({"torso": list(range(6)), "left_arm": list(range(6, 12)), "right_arm": list(range(12, 18))}, "torso")


def _cfg(**kw) -> STHRNConfig:
    base = dict(input_dim=18, layout=ARM_LAYOUT, window=8, hidden_per_bone=6, recurrent_steps=3, dropout=0.0)
    base.update(kw)
    return STHRNConfig(**base)


def test_untrained_model_starts_near_the_last_pose():
    torch.manual_seed(0)
    model = STHRN(_cfg()).eval()
    x = torch.randn(4, 9, 18)
    y = model(x, 5)
    assert y.shape == (4, 5, 18)
    # Heads start near zero: each step adds a small residual to the seed frame.
    assert (y - x[:, -1:]).abs().max() < 0.5
    assert not torch.allclose(y[:, 0], x[:, -1])  # but it is not a stub


def test_every_parameter_receives_gradient():
    torch.manual_seed(0)
    model = STHRN(_cfg())
    x = torch.randn(3, 9, 18)
    model(x, 4).pow(2).sum().backward()
    dead = [n for n, p in model.named_parameters() if p.grad is None or p.grad.abs().sum() == 0]
    assert not dead, f"parameters not in the computation: {dead}"


def test_limb_lstms_read_the_spine_output():
    """The official code feeds the arms from the first layer; here limbs read the spine.

    With that wiring, changing the spine LSTM would leave the limbs' first predicted frame
    untouched (the spine only reaches them through later frames).
    """
    torch.manual_seed(0)
    model = STHRN(_cfg()).eval()
    x = torch.randn(2, 9, 18)
    limb_dims = [d for n, idx in model.cfg.layout.chains.items() if n != model.cfg.layout.spine for d in idx]
    with torch.no_grad():
        before = model(x, 1)[:, 0, limb_dims]
        model.decoder.spine.weight_ih.add_(0.5 * torch.randn_like(model.decoder.spine.weight_ih))
        after = model(x, 1)[:, 0, limb_dims]
    assert (after - before).abs().max() > 1e-4


def test_hidden_and_cell_states_carry_across_recurrent_steps():
    torch.manual_seed(0)
    model = STHRN(_cfg(recurrent_steps=1)).eval()
    x = torch.randn(2, 8, 18)
    h1, c1, _ = model.encoder(x)
    model.cfg.recurrent_steps = 2
    h2, c2, _ = model.encoder(x)
    # A second step that restarted from the embedding (the official bug) would give step-1 states again.
    assert not torch.allclose(h1, h2)


def test_per_frame_weights_fix_the_window_and_shared_weights_do_not():
    model = STHRN(_cfg(per_frame_weights=True))
    with pytest.raises(PoseError, match="per-frame weights"):
        model(torch.randn(1, 12, 18), 2)
    shared = STHRN(_cfg())
    assert shared(torch.randn(1, 12, 18), 2).shape == (1, 2, 18)
    assert model.num_parameters() > shared.num_parameters()


def test_normalised_gates_keep_the_cell_bounded_and_literal_gates_do_not():
    torch.manual_seed(0)
    x = torch.randn(2, 30, 18) * 3
    norm = STHRN(_cfg(recurrent_steps=10, normalise_gates=True)).encoder(x)[1].abs().max()
    torch.manual_seed(0)
    literal = STHRN(_cfg(recurrent_steps=10, normalise_gates=False)).encoder(x)[1].abs().max()
    assert norm < 5.0
    assert literal > 10 * norm


def test_bad_input_shapes_raise():
    model = STHRN(_cfg())
    with pytest.raises(PoseError, match="expects"):
        model(torch.randn(1, 9, 17), 2)
    with pytest.raises(PoseError, match="at least 3"):
        model(torch.randn(1, 2, 18), 2)


def test_config_round_trips_through_a_dict():
    cfg = _cfg(per_frame_weights=True)
    assert STHRNConfig.from_dict(cfg.to_dict()) == cfg


def _literal_encoder(enc, x: torch.Tensor):
    """Eq. 7-13 written out frame by frame, one gate matrix per frame, as the paper states them.

    The model fuses the frames into one batched product and the seven cell contributions into
    one expression; this slow form checks the neighbour shifts, the source order of the fused
    projection and the per-frame weight bookkeeping against the equations.
    """
    cfg = enc.cfg
    B, T, _ = x.shape
    J, H = cfg.bones, cfg.hidden_per_bone
    pad = torch.nn.functional.pad
    p = x.view(B, T, J, 3)
    h = enc.embed(x).view(B, T, J, H)
    c = h
    g_t, cg_t, g_s, cg_s = h.mean(1), c.mean(1), h.mean(2), c.mean(2)
    W, b = enc.gates.weight, enc.gates.bias
    for _ in range(cfg.recurrent_steps):
        prev, nxt, up = pad(h, (0, 0, 0, 0, 1, 0))[:, :-1], pad(h, (0, 0, 0, 0, 0, 1))[:, 1:], pad(h, (0, 0, 1, 0))[:, :, :-1]
        src = torch.cat([p, prev, h, nxt, up, g_t[:, None].expand(B, T, J, H), g_s[:, :, None].expand(B, T, J, H)], -1)
        a = torch.stack([src[:, t] @ (W[t] if cfg.per_frame_weights else W) + (b[t] if cfg.per_frame_weights else b) for t in range(T)], 1)
        a = a.view(B, T, J, 9, H)
        gate = torch.softmax(a[..., :7, :], -2) if cfg.normalise_gates else torch.sigmoid(a[..., :7, :])
        i, f = gate[..., 0, :], gate[..., 1:, :]
        cells = [pad(c, (0, 0, 0, 0, 1, 0))[:, :-1], c, pad(c, (0, 0, 0, 0, 0, 1))[:, 1:], pad(c, (0, 0, 1, 0))[:, :, :-1],
                 cg_t[:, None].expand(B, T, J, H), cg_s[:, :, None].expand(B, T, J, H)]
        c_new = sum(f[..., k, :] * cells[k] for k in range(6)) + i * torch.tanh(a[..., 8, :])
        h_new = torch.sigmoid(a[..., 7, :]) * torch.tanh(c_new)
        f_t = enc.gt_unit(torch.cat([h, g_t[:, None].expand(B, T, J, H)], -1))
        fg, og = enc.gt_glob(torch.cat([h.mean(1), g_t], -1)).chunk(2, -1)
        cg_t = enc._aggregate(f_t, c_new, fg, cg_t, axis=1)
        g_t_new = torch.sigmoid(og) * torch.tanh(cg_t)
        f_s = enc.gs_unit(torch.cat([h, g_s[:, :, None].expand(B, T, J, H)], -1))
        fg, og = enc.gs_glob(torch.cat([h.mean(2), g_s], -1)).chunk(2, -1)
        cg_s = enc._aggregate(f_s, c_new, fg, cg_s, axis=2)
        g_s = torch.sigmoid(og) * torch.tanh(cg_s)
        g_t, h, c = g_t_new, h_new, c_new
    return h, c, g_t


@pytest.mark.parametrize("per_frame", [False, True])
@pytest.mark.parametrize("normalise", [True, False])
def test_encoder_matches_the_equations_written_out(per_frame, normalise):
    torch.manual_seed(1)
    enc = STHRN(_cfg(per_frame_weights=per_frame, normalise_gates=normalise)).double().eval().encoder
    with torch.no_grad():
        for prm in enc.parameters():  # per-frame weights that differ from frame to frame
            prm.add_(0.2 * torch.randn_like(prm))
        x = torch.randn(2, 8, 18, dtype=torch.double)
        for got, want in zip(enc(x), _literal_encoder(enc, x)):
            assert torch.allclose(got, want, atol=1e-10), (got - want).abs().max()
