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
    torch.manual_seed(0)
    model = STHRN(_cfg()).eval()
    seen: dict[str, list] = {"spine": [], "arm": []}
    model.decoder.spine.register_forward_hook(lambda m, i, o: seen["spine"].append(o[0].detach()))
    model.decoder.limbs["arm"].register_forward_hook(lambda m, i, o: seen["arm"].append(i[0].detach()))
    model(torch.randn(2, 9, 18), 3)
    assert len(seen["arm"]) == 3  # left and right arm share one cell, batched in one call
    for spine_out, arm_in in zip(seen["spine"], seen["arm"]):
        assert torch.equal(arm_in, spine_out.repeat(2, 1))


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
